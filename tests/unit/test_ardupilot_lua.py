"""The ArduPilot Lua script, run in a real Lua 5.4 interpreter (lupa), on real packed MAVLink bytes.

The ArduPilot bindings the script uses are replaced at their documented API
boundary (``libraries/AP_Scripting/docs/docs.lua``), as the real 4.6.3 binary showed
them: ``mavlink:init(msg_queue_length, num_rx_msgid)`` (docs.lua swaps the names), ``mavlink:register_rx_msgid(msg_id)``, ``mavlink:receive_chan()``
(returns the raw ``mavlink_message_t`` bytes: checksum, header, payload),
``SRV_Channels:set_output_pwm_chan_timeout(chan, pwm, timeout_ms)`` (integers),
``arming:is_armed()``, ``millis()`` (a ``uint32_t_ud`` with ``toint``) and
``gcs:send_text(severity, text)``. The packets are packed by pymavlink.
"""

from __future__ import annotations

import math

import pytest

from companion.ardupilot import LuaConfig, render_script
from mavlink_defs import load_dialect

lupa = pytest.importorskip("lupa.lua54")
D = load_dialect()

STUBS = r"""
now_ms = 0
armed = true
queue = {}
writes = {}
texts = {}
registered = {}
mavlink = {}
queue_limit = 0
dropped = 0
-- as ArduPilot's lua_mavlink_init reads them: queue length, then the number of message ids
-- (docs.lua names them the other way round; on 4.6.3 init(1, 10) gave a queue of one)
function mavlink:init(msg_queue_length, num_rx_msgid)
  assert(math.type(num_rx_msgid) == "integer" and math.type(msg_queue_length) == "integer")
  assert(num_rx_msgid >= 1 and msg_queue_length <= 25, "ArduPilot allows 25 at most")
  queue_limit = msg_queue_length
end
function push(raw)  -- ArduPilot's handle_message: a full queue drops the message
  if #queue >= queue_limit then dropped = dropped + 1 else queue[#queue + 1] = raw end
end
function mavlink:register_rx_msgid(msg_id) registered[#registered + 1] = msg_id; return true end
function mavlink:receive_chan()
  if #queue == 0 then return nil end
  return table.remove(queue, 1), 0, {toint = function() return now_ms end}
end
SRV_Channels = {}
function SRV_Channels:set_output_pwm_chan_timeout(chan, pwm, timeout_ms)
  assert(math.type(chan) == "integer" and chan >= 0 and chan < 32, "bad channel")
  assert(math.type(pwm) == "integer", "pwm must be an integer")
  assert(math.type(timeout_ms) == "integer", "timeout must be an integer")
  writes[#writes + 1] = {chan = chan, pwm = pwm, timeout = timeout_ms, at = now_ms}
end
arming = {}
function arming:is_armed() return armed end
function millis() return {toint = function() return now_ms end} end
gcs = {}
function gcs:send_text(severity, text) texts[#texts + 1] = {severity = severity, text = text} end
named = {}
function gcs:send_named_float(name, value)
  assert(type(name) == "string" and #name <= 10, "NAMED_VALUE_FLOAT names hold 10 characters")
  named[#named + 1] = {name = name, value = value, at = now_ms}
end
collectgarbage = nil -- ArduPilot's Lua has none (the real binary stops a script calling it)
"""

TRAINER = LuaConfig(
    channels=(1, 2, 3, 4),
    norm_min=(-1.0,) * 4,
    norm_max=(1.0,) * 4,
    pwm_min=(1000,) * 4,
    pwm_max=(2000,) * 4,
    timeout_ms=100,
)


def raw_message(msg, system: int = 1, component: int = 191, garbage: bytes = b"\xaa") -> bytes:
    """What ``receive_chan`` hands the script for ``msg``: the packed frame as mavlink_message_t.

    pymavlink packs ``magic len incompat compat seq sysid compid msgid[3] payload crc[2]``;
    the struct starts with the checksum, then the 10 header bytes, then the payload
    buffer, whose bytes past ``len`` are not cleared (here filled with ``garbage``).
    """
    frame = msg.pack(D.MAVLink(None, system, component))
    n = frame[1]
    header, payload, crc = frame[:10], frame[10 : 10 + n], frame[10 + n : 12 + n]
    return crc + header + payload + garbage * (255 - n) + crc


def sact(controls, target=1, group=0, component=0, time_usec=123_000):
    values = list(controls) + [0.0] * (8 - len(controls))
    return D.MAVLink_set_actuator_control_target_message(
        time_usec, group, target, component, values
    )


class Script:
    def __init__(self, cfg: LuaConfig = TRAINER) -> None:
        self.lua = lupa.LuaRuntime()
        self.lua.execute(STUBS)
        self.g = self.lua.globals()
        self.update, period = self.lua.execute(render_script(cfg))
        assert self.g.queue_limit == 10
        assert period == cfg.period_ms
        assert list(self.g.registered.values()) == [139]

    def feed(self, raw: bytes) -> None:
        self.g.push(raw)

    def step(self, dt_ms: int = 2) -> None:
        self.g.now_ms += dt_ms
        self.update, _ = self.update()

    def writes(self) -> list[tuple[int, int, int]]:
        return [(w.chan, w.pwm, w.timeout) for w in self.g.writes.values()]

    def texts(self) -> list[str]:
        return [t.text for t in self.g.texts.values()]

    def named(self) -> list[tuple[str, float, int]]:
        return [(n.name, n.value, n.at) for n in self.g.named.values()]

    @property
    def stats(self):
        return self.g.stats


def test_decodes_real_packets_and_scales_to_pwm():
    s = Script()
    s.feed(raw_message(sact([0.5, -0.25, 0.0, 1.0])))
    s.step()
    # pwm = 1000 + (v + 1) / 2 * 1000, rounded
    assert s.writes() == [(0, 1750, 100), (1, 1375, 100), (2, 1500, 100), (3, 2000, 100)]
    assert s.stats.accepted == 1 and s.stats.rejected == 0


def test_the_channel_map_and_per_channel_limits_of_the_trirotor():
    cfg = LuaConfig(
        channels=(5, 6, 7, 1, 2, 3),
        norm_min=(0.0, 0.0, 0.0, -1.0, -1.0, -1.0),
        norm_max=(1.0,) * 6,
        pwm_min=(1100, 1100, 1100, 1000, 1000, 1000),
        pwm_max=(1900, 1900, 1900, 2000, 2000, 2000),
    )
    s = Script(cfg)
    s.feed(raw_message(sact([0.25, 1.0, 0.0, -1.0, 0.5, 0.0])))
    s.step()
    assert s.writes() == [
        (4, 1300, 100),  # 1100 + 0.25 * 800
        (5, 1900, 100),
        (6, 1100, 100),
        (0, 1000, 100),
        (1, 1750, 100),
        (2, 1500, 100),
    ]


def test_out_of_range_controls_are_clamped_to_the_limits():
    s = Script()
    s.feed(raw_message(sact([3.0, -5.0, 1.0001, -1.0])))
    s.step()
    assert [w[1] for w in s.writes()] == [2000, 1000, 2000, 1000]


def test_truncated_payload_is_zero_extended_and_bytes_past_len_are_never_read():
    # target component 0 and zero controls at the end: MAVLink 2 drops those trailing zero bytes
    msg = sact([0.5, 0.0, 0.0, 0.0], component=0)
    frame = msg.pack(D.MAVLink(None, 1, 191))
    assert frame[1] < 43  # really truncated
    s = Script()
    s.feed(raw_message(msg, garbage=b"\x7f"))  # 0x7f7f7f7f would be a huge float / target 127
    s.step()
    assert [w[1] for w in s.writes()] == [1750, 1500, 1500, 1500]


def test_only_the_newest_setpoint_of_an_update_is_written():
    s = Script()
    for v in (0.0, 0.2, 0.4):
        s.feed(raw_message(sact([v] * 4)))
    s.step()
    assert [w[1] for w in s.writes()] == [1700] * 4
    assert s.stats.accepted == 3


@pytest.mark.parametrize(
    "raw, reason",
    [
        (b"\x00" * 5, "short packet"),
        (raw_message(D.MAVLink_heartbeat_message(18, 8, 0, 0, 4, 3)), "message id 0"),
        (raw_message(sact([0.5] * 4), system=2), "source 2/191"),
        (raw_message(sact([0.5] * 4), component=1), "source 1/1"),
        (raw_message(sact([0.5] * 4, target=7)), "target system 7"),
        (raw_message(sact([0.5] * 4, group=1)), "group 1"),
        (raw_message(sact([0.5, math.nan, 0.5, 0.5])), "non-finite control"),
        (raw_message(sact([0.5, math.inf, 0.5, 0.5])), "non-finite control 2"),
    ],
)
def test_malformed_or_foreign_input_is_rejected_and_nothing_is_written(raw, reason):
    s = Script()
    s.feed(raw)
    s.step()
    assert s.writes() == []
    assert s.stats.rejected == 1 and s.stats.last_reason == reason


def test_a_bad_length_byte_is_rejected():
    raw = bytearray(raw_message(sact([0.5] * 4)))
    raw[3] = 200  # len beyond the message's 43 bytes
    s = Script()
    s.feed(bytes(raw))
    s.step()
    assert s.writes() == [] and s.stats.last_reason == "bad length 200"


def test_a_silent_companion_releases_the_outputs_within_the_timeout():
    s = Script()
    s.feed(raw_message(sact([0.5] * 4)))
    s.step()
    n = len(s.writes())
    assert all(w[2] == 100 for w in s.writes())  # each write expires 100 ms after it was made
    for _ in range(60):  # 120 ms of silence
        s.step()
    assert len(s.writes()) == n  # nothing refreshed the outputs: ArduPilot has them back
    assert s.texts()[-1] == "ffb: companion silent, outputs released"


def test_all_nan_is_the_release_and_disarmed_writes_nothing():
    s = Script()
    s.feed(raw_message(sact([0.5] * 4)))
    s.step()
    s.feed(raw_message(sact([math.nan] * 8)))
    s.step()
    n = len(s.writes())
    assert n == 4 and s.stats.released == 1
    assert "ffb: outputs released by the companion" in s.texts()
    s.g.armed = False
    s.feed(raw_message(sact([0.5] * 4)))
    s.step()
    assert len(s.writes()) == n and s.stats.accepted == 2


def test_config_errors_name_the_problem():
    with pytest.raises(ValueError, match="distinct SERVO numbers"):
        LuaConfig((1, 1), (-1.0, -1.0), (1.0, 1.0), (1000, 1000), (2000, 2000))
    with pytest.raises(ValueError, match="PWM range"):
        LuaConfig((1,), (-1.0,), (1.0,), (1500,), (1500,))
    with pytest.raises(ValueError, match="release PWM"):
        LuaConfig((1,), (-1.0,), (1.0,), (1000,), (2000,), release_pwm=(3000,))


def test_export_cli_writes_the_configured_script(tmp_path):
    from companion.cli import main

    out = tmp_path / "ffb.lua"
    assert (
        main(
            [
                "export",
                "ardupilot-lua",
                "--vehicle",
                "quadrotor",
                "--channels",
                "5,6,7,8",
                "--timeout-ms",
                "150",
                "--out",
                str(out),
            ]
        )
        == 0
    )
    text = out.read_text()
    assert "local CHANNELS = {4, 5, 6, 7}" in text and "local TIMEOUT_MS = 150" in text
    lua = lupa.LuaRuntime()
    lua.execute(STUBS)
    update, period = lua.execute(text)  # the exported file runs as it is
    assert period == 2
    assert main(["export", "ardupilot-lua", "--vehicle", "quadrotor", "--channels", "1,2"]) == 2


SERVOS = LuaConfig(
    channels=(1, 2, 3),
    norm_min=(0.0, -1.0, -1.0),
    norm_max=(1.0, 1.0, 1.0),
    pwm_min=(1100, 1000, 2000),  # the third one reversed
    pwm_max=(1900, 2000, 1000),
    release_pwm=(0, 1500, 1400),
)


def test_a_reversed_output_maps_the_bottom_of_the_range_to_the_higher_pwm():
    s = Script(SERVOS)
    s.feed(raw_message(sact([0.5, 0.5, 0.5])))
    s.step()
    # 1100 + 0.5 * 800; 1000 + 0.75 * 1000; 2000 - 0.75 * 1000
    assert s.writes() == [(0, 1500, 100), (1, 1750, 100), (2, 1250, 100)]


@pytest.mark.parametrize(
    "how, text",
    [
        ("silent", "ffb: companion silent, outputs released"),
        ("nan", "ffb: outputs released by the companion"),
        ("disarmed", "ffb: vehicle disarmed, outputs released"),
    ],
)
def test_stopping_writes_the_release_pwm_once_to_the_channels_that_have_one(how, text):
    s = Script(SERVOS)
    s.feed(raw_message(sact([0.5, 0.5, 0.5])))
    s.step()
    assert len(s.writes()) == 3
    if how == "nan":
        s.feed(raw_message(sact([math.nan] * 8)))
        s.step()
    elif how == "disarmed":
        s.g.armed = False
        s.feed(raw_message(sact([0.5, 0.5, 0.5])))
        s.step()
    for _ in range(60):  # 120 ms: past the timeout
        s.step()
    # the motor (release 0) is left to ArduPilot; the servos get their release PWM, once
    assert s.writes()[3:] == [(1, 1500, 100), (2, 1400, 100)]
    assert s.texts().count(text) == 1


def test_counters_are_reported_every_second_as_named_values():
    s = Script()
    for _ in range(3):
        s.feed(raw_message(sact([0.5] * 4)))
    s.feed(raw_message(sact([0.5] * 4), system=9))
    s.step()
    for _ in range(600):  # 1.2 s at 2 ms
        s.step()
    first = {n: v for n, v, at in s.named() if at == s.named()[0][2]}
    assert first == {
        "ffb_acc": 3,
        "ffb_rej": 1,
        "ffb_upd": 501,  # reports at the first update 1000 ms after the first one
        "ffb_full": 0,
        "ffb_app": 1,
        "ffb_most": 4,
        "ffb_qage": 0,  # the stub's queue stamps each message with the time it is read
    }
    assert "ffb: rejected 1 (last: source 9/191)" in s.texts()  # once, with the report


def test_the_age_of_the_written_commands_is_reported_in_the_autopilot_s_clock():
    """ffb_lagm / ffb_lagx: millis() at the write minus the command's time_usec (the state's
    time_boot_ms echoed), mean and largest since the last report; stamps of another clock
    (0, ahead, more than 1 s old) are not counted."""
    s = Script()
    s.g.now_ms = 10_000
    s.step()  # the first update schedules the first report (1000 ms later)
    start = int(s.g.now_ms)
    lags = [4, 9, 14]
    for lag in lags:
        s.feed(raw_message(sact([0.1] * 4, time_usec=(int(s.g.now_ms) + 2 - lag) * 1000)))
        s.step()  # the update runs 2 ms later: written at now_ms
    for bad in (0, (int(s.g.now_ms) + 50) * 1000, (int(s.g.now_ms) - 5000) * 1000):
        s.feed(raw_message(sact([0.1] * 4, time_usec=bad)))
        s.step()
    while int(s.g.now_ms) < start + 1000:
        s.step()
    report = {n: v for n, v, _ in s.named()}
    assert report["ffb_app"] == 6
    assert report["ffb_lagm"] == pytest.approx(9.0)
    assert report["ffb_lagx"] == pytest.approx(14.0)


def test_the_queue_holds_ten_and_an_update_that_finds_it_full_is_counted():
    s = Script()
    for _ in range(11):  # one more than the queue's length (mavlink:init(10, 1))
        s.feed(raw_message(sact([0.5] * 4)))
    s.step()
    for _ in range(9):
        s.feed(raw_message(sact([0.5] * 4)))
    s.step()
    assert s.g.dropped == 1
    assert s.stats.full == 1 and s.stats.accepted == 19


def _tri_file_with_map(tmp_path):
    from vehicle_defs import bundled_text

    text = bundled_text("trirotor") + "".join(
        f'\n[[outputs]]\nactuator = "{name}"\nchannel = {ch}\npwm_min_us = {lo}\n'
        f'pwm_max_us = {hi}\npx4_group = "{group}"\npx4_index = {idx}\n'
        for name, ch, lo, hi, group, idx in [
            ("motor1", 5, 1100, 1900, "motor", 1),
            ("motor2", 6, 1100, 1900, "motor", 2),
            ("motor3", 7, 1100, 1900, "motor", 3),
            ("servo1", 1, 1000, 2000, "servo", 1),
            ("servo2", 2, 2000, 1000, "servo", 2),
            ("servo3", 3, 1200, 1800, "servo", 3),
        ]
    )
    path = tmp_path / "tri_mapped.toml"
    path.write_text(text)
    return path


def test_export_takes_the_map_from_the_vehicle_file_and_writes_the_parm_beside(tmp_path):
    from companion.ardupilot.parameters import parse_parm
    from companion.cli import main

    vf = _tri_file_with_map(tmp_path)
    out = tmp_path / "out"
    out.mkdir()
    assert main(["export", "ardupilot-lua", "--vehicle-file", str(vf), "--out", str(out)]) == 0
    text = (out / "ffb_actuators.lua").read_text()
    assert "local CHANNELS = {4, 5, 6, 0, 1, 2}" in text
    assert "local PWM_MIN = {1100, 1100, 1100, 1000, 2000, 1200}" in text
    assert "local PWM_MAX = {1900, 1900, 1900, 2000, 1000, 1800}" in text
    assert "local RELEASE_PWM = {0, 0, 0, 1500, 1500, 1500}" in text
    parm = parse_parm((out / "ffb_actuators.parm").read_text())
    assert parm == {
        "SCR_ENABLE": 1,
        "SCR_HEAP_SIZE": 102400,
        "FRAME_CLASS": 7,
        "FRAME_TYPE": 0,
        "SERVO5_FUNCTION": 33,  # ArduPilot's Tri motors are 1, 2 and 4
        "SERVO6_FUNCTION": 34,
        "SERVO7_FUNCTION": 36,
        "SERVO1_FUNCTION": 135,  # Trim: ArduPilot's own centre once the script stops
        "SERVO2_FUNCTION": 135,
        "SERVO3_FUNCTION": 135,
        "SERVO1_TRIM": 1500,  # (1000 + 2000) / 2
        "SERVO2_TRIM": 1500,  # (2000 + 1000) / 2, reversed
        "SERVO3_TRIM": 1500,  # (1200 + 1800) / 2
        "DISARM_DELAY": 0,
        "ARMING_CHECK": 1,
        "SYSID_THISMAV": 1,
        "SERIAL2_PROTOCOL": 2,
        "SERIAL2_BAUD": 921,
    }
    # the exported script maps 0.5 of servo2 (reversed 2000..1000) to 1250 us
    s = Script.__new__(Script)
    s.lua = lupa.LuaRuntime()
    s.lua.execute(STUBS)
    s.g = s.lua.globals()
    s.update, _ = s.lua.execute(text)
    s.feed(raw_message(sact([0.0, 1.0, 0.5, -1.0, 0.5, 0.0])))
    s.step()
    assert s.writes() == [
        (4, 1100, 100),
        (5, 1900, 100),
        (6, 1500, 100),
        (0, 1000, 100),
        (1, 1250, 100),
        (2, 1500, 100),
    ]


def test_export_overrides_warn_and_the_parm_follows_the_overridden_channels(tmp_path, capsys):
    from companion.ardupilot.parameters import parse_parm
    from companion.cli import main

    script = tmp_path / "x.lua"
    args = ["export", "ardupilot-lua", "--vehicle", "quadrotor", "--out", str(script)]
    assert main([*args, "--channels", "5,6,7,8", "--pwm-min", "1100"]) == 0
    assert "differs from bundled:quadrotor" in capsys.readouterr().err
    assert "local PWM_MIN = {1100, 1100, 1100, 1100}" in script.read_text()
    parm = parse_parm((tmp_path / "x.parm").read_text())
    # the trainer's rotors are reversible: Trim at the overridden range's centre, where
    # ArduPilot keeps them once the script stops; ArduPilot's Quad motors on the first
    # spare channels (it does not arm without them)
    assert [parm[f"SERVO{c}_FUNCTION"] for c in (5, 6, 7, 8)] == [135] * 4
    assert [parm[f"SERVO{c}_TRIM"] for c in (5, 6, 7, 8)] == [1550] * 4  # (1100 + 2000) / 2
    assert [parm[f"SERVO{c}_FUNCTION"] for c in (1, 2, 3, 4)] == [33, 34, 35, 36]
    assert not any(f"SERVO{c}_TRIM" in parm for c in (1, 2, 3, 4))
    assert "local RELEASE_PWM = {1550, 1550, 1550, 1550}" in script.read_text()


def test_the_bundled_trainer_s_rotors_are_trim_outputs_at_1500_us_and_its_motors_spare(tmp_path):
    from companion.ardupilot.parameters import parse_parm
    from companion.cli import main

    out = tmp_path / "out"
    assert main(["export", "ardupilot-lua", "--vehicle", "quadrotor", "--out", f"{out}/"]) == 0
    parm = parse_parm((out / "ffb_actuators.parm").read_text())
    assert {k: v for k, v in parm.items() if k.startswith("SERVO")} == {
        "SERVO1_FUNCTION": 135,
        "SERVO2_FUNCTION": 135,
        "SERVO3_FUNCTION": 135,
        "SERVO4_FUNCTION": 135,
        "SERVO1_TRIM": 1500,  # 0 V: the centre of 1000..2000
        "SERVO2_TRIM": 1500,
        "SERVO3_TRIM": 1500,
        "SERVO4_TRIM": 1500,
        "SERVO5_FUNCTION": 33,  # Quad X's Motor1..4, connected to nothing
        "SERVO6_FUNCTION": 34,
        "SERVO7_FUNCTION": 35,
        "SERVO8_FUNCTION": 36,
    }
    assert "local RELEASE_PWM = {1500, 1500, 1500, 1500}" in (out / "ffb_actuators.lua").read_text()
    text = (out / "ffb_actuators.parm").read_text()
    assert "# rotor1: Trim, ArduPilot's at SERVO1_TRIM when the script stops\n" in text


def test_export_refuses_a_two_sided_output_whose_centre_arducopter_cannot_trim_to(tmp_path, capsys):
    from companion.cli import main

    script = tmp_path / "x.lua"
    args = ["export", "ardupilot-lua", "--vehicle", "quadrotor", "--out", str(script)]
    # centre (2400 + 2500) / 2 = 2450 us, above SERVOn_TRIM's 800..2200
    assert main([*args, "--pwm-min", "2400", "--pwm-max", "2500"]) == 2
    err = capsys.readouterr().err
    assert "rotor1: the centre of its PWM range (2450 us) is outside ArduPilot's SERVO1_TRIM" in err
    assert not script.exists()


def test_export_names_a_bad_vehicle(tmp_path, capsys):
    from companion.cli import main

    assert main(["export", "ardupilot-lua", "--vehicle", "hexacopter"]) == 2
    assert "unknown bundled vehicle 'hexacopter'" in capsys.readouterr().err
    assert main(["export", "ardupilot-lua", "--vehicle-file", str(tmp_path / "none.toml")]) == 2
    assert "cannot read the vehicle file" in capsys.readouterr().err
