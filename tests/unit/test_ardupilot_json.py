"""ArduPilot's JSON physics (sitl_plant/backends/ardupilot_json.py), without firmware."""

from __future__ import annotations

import json
import math
import socket
import struct
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from sitl_plant.backends.ardupilot_json import (
    MAGIC_16,
    MAGIC_32,
    JsonPhysics,
    JsonPhysicsServer,
    JsonServerConfig,
    MalformedPacket,
    RealTimePacer,
    ServoPacket,
    decode_servo_packet,
    encode_servo_packet,
    json_port,
)
from sitl_plant.cli import build_parser, configs_from_args
from sitl_plant.cli import main as ffb_sitl
from sitl_plant.plant import PlantConfig
from sitl_plant.uncertainty import SensorNoiseSpec, UncertaintySpec
from tests.utils.mavlink_fuzz import (
    JUNK_KINDS,
    FrameFactory,
    any_datagram,
    assert_receive_path_survives,
    non_finite_paths,
    random_bytes,
)

RATE = 1200
TRAINER_REST = [1500] * 4 + [0] * 12  # default map: 1000..2000 us is -24..24 V, 1500 = 0 V


def packet(k: int, pwm: list[int] = TRAINER_REST, rate: int = RATE) -> bytes:
    """ArduPilot's 16-channel servo packet, packed here by hand."""
    return struct.pack("<HHI16H", 18458, rate, k, *pwm)


def reply(data: bytes | None) -> dict[str, Any]:
    assert data is not None and data.startswith(b"\n{") and data.endswith(b"}\n")
    assert b" " not in data  # compact separators
    return json.loads(data)


def physics(vehicle: str = "quadrotor", **kw: Any) -> JsonPhysics:
    return JsonPhysics(PlantConfig(vehicle=vehicle, **kw))


def test_decode_both_magics_and_refuse_the_rest() -> None:
    p16 = decode_servo_packet(packet(7, list(range(1000, 1016))))
    assert p16 == ServoPacket(RATE, 7, tuple(range(1000, 1016)))
    raw32 = struct.pack("<HHI32H", 29569, 400, 2**32 - 1, *range(1100, 1132))
    p32 = decode_servo_packet(raw32)
    assert (p32.frame_rate, p32.frame_count, p32.pwm) == (400, 2**32 - 1, tuple(range(1100, 1132)))
    assert encode_servo_packet(p32) == raw32 and encode_servo_packet(p16) == packet(
        7, list(range(1000, 1016))
    )
    assert (MAGIC_16, MAGIC_32) == (18458, 29569)
    with pytest.raises(MalformedPacket, match="41-byte"):
        decode_servo_packet(packet(1) + b"\0")
    with pytest.raises(MalformedPacket, match="magic 29569 in a 40-byte"):
        decode_servo_packet(struct.pack("<HHI16H", 29569, RATE, 1, *TRAINER_REST))
    with pytest.raises(MalformedPacket, match="magic 18458 in a 72-byte"):
        decode_servo_packet(struct.pack("<HHI32H", 18458, RATE, 1, *([0] * 32)))
    with pytest.raises(MalformedPacket, match="frame_rate 0"):
        decode_servo_packet(packet(1, rate=0))


def test_instance_ports_follow_ardupilots_offset() -> None:
    assert json_port(9002, 0) == 9002
    assert json_port(9002, 1) == 9012  # ArduPilot's -I 1
    assert json_port(9002, 2) == 9022
    with pytest.raises(ValueError, match="instance"):
        json_port(9002, -1)
    with pytest.raises(ValueError, match="not a UDP port"):
        json_port(65530, 1)


def test_one_step_per_new_frame_count_and_the_same_answer_on_a_repeat() -> None:
    ph = physics()
    answers = [ph.handle(packet(k)) for k in range(5)]
    assert ph.plant is not None and ph.plant.steps == 5 and ph.counters.steps == 5
    times = [reply(a)["timestamp"] for a in answers]
    assert times == pytest.approx([(k + 1) / RATE for k in range(5)], abs=1e-15)
    again = ph.handle(packet(4))
    assert again == answers[-1]  # byte for byte, no step
    assert ph.plant.steps == 5 and ph.counters.repeats == 1
    r = reply(ph.handle(packet(5)))
    assert r["timestamp"] == pytest.approx(6 / RATE)
    assert set(r) == {"timestamp", "imu", "position", "velocity", "quaternion"}
    assert set(r["imu"]) == {"gyro", "accel_body"}
    assert r["imu"]["accel_body"] == pytest.approx([0.0, 0.0, -9.80665])
    assert r["quaternion"] == pytest.approx([1.0, 0.0, 0.0, 0.0])


def test_frame_count_jump_forward_is_one_step_and_counted() -> None:
    ph = physics()
    ph.handle(packet(10))
    ph.handle(packet(13))
    assert ph.plant is not None and ph.plant.steps == 2
    assert ph.counters.skipped_frames == 2


def test_frame_count_going_back_is_a_restart_that_resets_the_plant(
    caplog: pytest.LogCaptureFixture,
) -> None:
    ph = physics()
    roll = [1500, 1500, 1500, 1800] + [0] * 12  # V4 > V2: positive roll torque
    for k in range(600):
        last = reply(ph.handle(packet(k, roll)))
    assert abs(last["imu"]["gyro"][0]) > 0.1  # it rolls
    with caplog.at_level("WARNING"):
        first = reply(ph.handle(packet(0)))
    assert ph.counters.restarts == 1
    assert "ArduPilot restarted (frame_count 0 after 599)" in caplog.text
    assert first["timestamp"] == pytest.approx(1 / RATE)
    assert first["quaternion"] == pytest.approx([1.0, 0.0, 0.0, 0.0])
    assert first["imu"]["gyro"] == pytest.approx([0.0, 0.0, 0.0])


def test_frame_rate_change_rebuilds_at_the_new_rate_keeping_the_state() -> None:
    ph = physics()
    roll = [1500, 1500, 1500, 1700] + [0] * 12
    for k in range(100):
        before = reply(ph.handle(packet(k, roll)))
    after = reply(ph.handle(packet(100, roll, rate=1201)))
    assert ph.counters.rate_changes == 1 and ph.rate_hz == 1201
    assert after["timestamp"] == pytest.approx(100 / RATE + 1 / 1201, abs=1e-12)
    # the motion continued: roll rate grew by one step's worth, no jump back to rest
    assert after["imu"]["gyro"][0] > before["imu"]["gyro"][0] > 0.0


def _vehicle_file(tmp_path: Path, family: str, outputs: str) -> str:
    from vehicle_defs import bundled

    text = bundled(family).text + "\n" + outputs
    path = tmp_path / f"{family}_mapped.toml"
    path.write_text(text)
    return str(path)


def test_pwm_to_setpoints_through_the_output_map(tmp_path: Path) -> None:
    # trainer: rotor1 on channel 3 with 1100..1900 us, rotor2 reversed on channel 1, ...
    rows = [
        ("rotor1", 3, 1100, 1900, 1),
        ("rotor2", 1, 1900, 1100, 2),
        ("rotor3", 20, 1000, 2000, 3),
        ("rotor4", 2, 1000, 2000, 4),
    ]
    text = "".join(
        f'[[outputs]]\nactuator = "{a}"\nchannel = {c}\npwm_min_us = {lo}\npwm_max_us = {hi}\n'
        f'px4_group = "motor"\npx4_index = {i}\n'
        for a, c, lo, hi, i in rows
    )
    ph = JsonPhysics(
        PlantConfig(vehicle="quadrotor", vehicle_file=_vehicle_file(tmp_path, "quadrotor", text))
    )
    pwm = [0] * 16
    pwm[2], pwm[0], pwm[1] = 1700, 1300, 1250
    # closed form: V = 24 (-1 + 2 (pwm - lo) / (hi - lo)); channel 20 is outside 16: not driven, 0 V
    expected = [
        24 * (-1 + 2 * (1700 - 1100) / 800),
        24 * (-1 + 2 * (1300 - 1900) / (1100 - 1900)),
        0.0,
        24 * (-1 + 2 * (1250 - 1000) / 1000),
    ]
    assert ph.setpoints(pwm) == pytest.approx(expected, abs=1e-12)
    pwm32 = pwm + [0] * 16
    pwm32[19] = 2000
    assert ph.setpoints(pwm32)[2] == pytest.approx(24.0)
    # a packet drives the plant with them: the plant applied these voltages
    ph.handle(struct.pack("<HHI32H", 29569, RATE, 0, *pwm32))
    assert ph.plant is not None
    assert ph.plant.u_applied == pytest.approx(expected[:2] + [24.0] + expected[3:])


def test_pwm_zero_is_motor_stopped_and_servo_neutral() -> None:
    ph = physics("trirotor")
    p = ph.plant_config
    assert p.vehicle == "trirotor"
    assert ph.setpoints([0] * 16) == [0.0] * 6  # motors 0 rad/s, servos 0 rad (neutral)
    spec_scale = ph._scale  # motor speed max (rad/s), servo angle max (rad)
    u = ph.setpoints([2000, 1000, 1500, 2000, 1000, 1500] + [0] * 10)
    assert u == pytest.approx(
        [spec_scale[0], 0.0, 0.5 * spec_scale[2], spec_scale[3], -spec_scale[4], 0.0]
    )
    # the trainer's reversible rotors: PWM 0 is 0 V, not the bottom of the range (-24 V)
    assert physics().setpoints([0] * 16) == [0.0] * 4


def test_driven_pwm_outside_the_range_is_dropped_unused_channels_are_not_checked() -> None:
    ph = physics()
    bad = [1500, 1500, 3000, 1500] + [0] * 12
    assert ph.handle(packet(0, bad)) is None
    assert ph.counters.malformed == 1 and "PWM 3000 us on channel 3 (rotor3)" in ph.last_drop_reason
    assert ph.plant is not None and ph.plant.steps == 0  # nothing stepped
    odd_unused = [1500] * 4 + [65535] * 12
    assert reply(ph.handle(packet(0, odd_unused)))["timestamp"] == pytest.approx(1 / RATE)


def test_uncertainty_and_sensor_noise_apply() -> None:
    roll = [1500, 1500, 1500, 1800] + [0] * 12
    nominal, uncertain = physics(), physics(uncertainty=UncertaintySpec.paper("quadrotor"))
    for k in range(300):
        a, b = reply(nominal.handle(packet(k, roll))), reply(uncertain.handle(packet(k, roll)))
    assert a["imu"]["gyro"][0] != pytest.approx(b["imu"]["gyro"][0], rel=1e-3)
    noisy = physics(noise=SensorNoiseSpec(rate_rad_s=0.01, accel_m_s2=0.1), seed=2)
    gyros = [reply(noisy.handle(packet(k)))["imu"]["gyro"][0] for k in range(400)]
    accels = [reply(noisy.handle(packet(400 + k)))["imu"]["accel_body"][2] for k in range(400)]
    mean_g = sum(gyros) / len(gyros)
    assert math.sqrt(sum((g - mean_g) ** 2 for g in gyros) / len(gyros)) == pytest.approx(
        0.01, rel=0.15
    )
    mean_a = sum(accels) / len(accels)
    assert mean_a == pytest.approx(-9.80665, abs=0.02)
    assert math.sqrt(sum((x - mean_a) ** 2 for x in accels) / len(accels)) == pytest.approx(
        0.1, rel=0.15
    )


def _survives(ph: JsonPhysics, data: Any) -> None:
    c = ph.counters

    def handler(d: bytes) -> Any:
        out = ph.handle(d)
        return None if out is None else reply(out)

    def state() -> Any:
        return ph.plant.x if ph.plant is not None else []

    assert_receive_path_survives(
        handler, data, state=state, accounted=lambda: c.steps + c.repeats + c.malformed
    )


def test_every_fuzz_corpus_datagram_is_counted_and_dropped() -> None:
    ph = physics()
    factory = FrameFactory(seed=11)
    corpus = [factory.valid() for _ in range(200)]
    corpus += [factory.valid(hostile=True) for _ in range(200)]
    corpus += [factory.foreign_target() for _ in range(50)]
    corpus += [factory.junk(kind) for kind in JUNK_KINDS for _ in range(100)]
    corpus = [d for d in corpus if d]
    _survives(ph, corpus)
    assert ph.counters.malformed == len(corpus)  # none is a servo packet
    assert reply(ph.handle(packet(0)))["timestamp"] == pytest.approx(1 / RATE)  # alive


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=st.lists(st.one_of(any_datagram(), random_bytes()), min_size=1, max_size=8))
def test_random_datagrams_never_crash_or_answer_non_finite(data: list[bytes]) -> None:
    ph = physics("trirotor")
    _survives(ph, [d for d in data if d] or [b"\0"])


@settings(max_examples=150, deadline=None)
@given(
    frames=st.lists(
        st.tuples(
            st.sampled_from((MAGIC_16, MAGIC_32)),
            st.integers(0, 65535),
            st.integers(0, 2**32 - 1),
            st.lists(st.integers(0, 65535), min_size=32, max_size=32),
        ),
        min_size=1,
        max_size=6,
    )
)
def test_random_servo_packets_never_answer_non_finite(
    frames: list[tuple[int, int, int, list[int]]],
) -> None:
    ph = physics("trirotor")
    data = [
        struct.pack("<HHI16H", m, r, k, *pwm[:16])
        if m == MAGIC_16
        else struct.pack("<HHI32H", m, r, k, *pwm)
        for m, r, k, pwm in frames
    ]
    _survives(ph, data)


@contextmanager
def serving(
    ph: JsonPhysics, config: JsonServerConfig, timeout_s: float = 2.0
) -> Iterator[tuple[JsonPhysicsServer, threading.Thread, socket.socket]]:
    """``ph`` served by a :class:`JsonPhysicsServer` of ``config`` in a thread, and the
    ArduPilot side's socket on 127.0.0.1 (receive timeout ``timeout_s``); both stopped."""
    server = JsonPhysicsServer(ph, config)
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    ap = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        ap.bind(("127.0.0.1", 0))
        ap.settimeout(timeout_s)
        yield server, thread, ap
    finally:
        server.stop.set()
        thread.join(5.0)
        ap.close()


def test_the_udp_server_answers_at_the_source_and_survives_junk() -> None:
    ph = physics()
    with (
        serving(ph, JsonServerConfig(port=0), timeout_s=5.0) as (server, thread, ap),
        socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as other,
    ):
        port = server.address[1]
        assert server.address[0] == "127.0.0.1"
        other.bind(("127.0.0.1", 0))
        other.settimeout(0.3)
        factory = FrameFactory(seed=5)
        for k in range(50):
            other.sendto(factory.junk(), ("127.0.0.1", port))
            ap.sendto(packet(k), ("127.0.0.1", port))
            r = reply(ap.recv(4096))
            assert r["timestamp"] == pytest.approx((k + 1) / RATE)
            assert not non_finite_paths(r)
        with pytest.raises(socket.timeout):
            other.recv(4096)  # junk is never answered
        assert (
            ph.counters.steps == 50 and ph.counters.malformed >= 45
        )  # a junk datagram may be empty
    assert not thread.is_alive()


def test_cli_builds_the_json_physics_options() -> None:
    args = build_parser().parse_args(
        [
            "--vehicle",
            "trirotor",
            "--ardupilot-json",
            "--instance",
            "1",
            "--sensor-noise",
            "0,0.01,0,0,0.1,2,0.001",
            "--uncertainty",
            "paper",
            "--home=-35.36,149.16,584",
        ]
    )
    plant, _ = configs_from_args(args)
    assert args.ardupilot_json and json_port(args.json_port, args.instance) == 9012
    assert args.home == (-35.36, 149.16, 584.0)
    assert plant.noise == SensorNoiseSpec(
        rate_rad_s=0.01, accel_m_s2=0.1, baro_pa=2.0, mag_gauss=0.001
    )
    assert plant.uncertainty == UncertaintySpec.paper("trirotor")


def test_write_sitl_parm_turns_ardupilots_gyro_drift_off(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "ffb_sitl.parm"
    assert ffb_sitl(["--write-sitl-parm", str(out)]) == 0
    assert f"wrote {out}" in capsys.readouterr().out
    # ArduPilot's parameter file: NAME VALUE per line, "#" comments
    rows = [ln.split() for ln in out.read_text().splitlines() if ln and not ln.startswith("#")]
    assert rows == [["SIM_DRIFT_SPEED", "0"]]


def test_write_sitl_parm_names_an_unwritable_path(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    missing = tmp_path / "no such folder" / "ffb_sitl.parm"
    assert ffb_sitl(["--write-sitl-parm", str(missing)]) == 1
    assert f"cannot write {missing}" in capsys.readouterr().err


def _trirotor_pwm(motor_pwm: int) -> list[int]:
    """Motors at ``motor_pwm``, servos at the hover-trim tilt, through the default map."""
    from sitl_plant.vehicles import vehicle_spec

    spec = vehicle_spec("trirotor")
    pwm = [0] * 16
    for o, u, s in zip(spec.vehicle.outputs, spec.u_trim, spec.scale):
        pwm[o.channel - 1] = motor_pwm if o.px4_group == "motor" else round(o.pwm(u / s))
    return pwm


def test_trirotor_stands_on_the_ground_while_disarmed_and_lifts_off_with_thrust() -> None:
    ph = physics("trirotor")
    assert ph.plant is not None and ph.plant_config.ground_contact
    g = ph.plant.spec.params.g  # type: ignore[union-attr]
    for k in range(2 * RATE):  # 2 s of a disarmed ArduCopter: motors at their minimum PWM
        r = reply(ph.handle(packet(k, _trirotor_pwm(1000))))
    assert not ph.plant.crashed and ph.plant.on_ground
    assert r["position"] == [0.0, 0.0, 0.0] and r["velocity"] == [0.0, 0.0, 0.0]
    assert r["imu"]["accel_body"] == pytest.approx([0.0, 0.0, -g])  # the ground carries it
    assert r["quaternion"] == pytest.approx([1.0, 0.0, 0.0, 0.0], abs=1e-5)  # level
    for k in range(2 * RATE, 3 * RATE):  # 1 s of full motor speed at the trim tilt
        r = reply(ph.handle(packet(k, _trirotor_pwm(2000))))
    assert not ph.plant.crashed and not ph.plant.on_ground
    assert r["position"][2] < -0.5 and r["velocity"][2] < 0.0  # climbing (NED: up is -D)


def test_a_hard_touchdown_is_still_a_crash() -> None:
    ph = physics("trirotor", initial_position=(0.0, 0.0, 3.0))  # falls 3 m: about 7.7 m/s
    for k in range(2 * RATE):
        r = reply(ph.handle(packet(k, _trirotor_pwm(1000))))
    assert ph.plant is not None and ph.plant.crashed
    assert "hit the ground" in (ph.plant.crash_reason or "")
    assert r["imu"]["accel_body"][2] == pytest.approx(-ph.plant.spec.params.g)  # type: ignore[union-attr]


def test_ground_contact_is_the_same_compiled_and_python_and_in_one_advance() -> None:
    pwm_low, pwm_high = _trirotor_pwm(1000), _trirotor_pwm(1900)
    runs = []
    for compiled in (True, False):
        ph = JsonPhysics(
            PlantConfig(vehicle="trirotor", initial_position=(0.0, 0.0, 0.02)), compiled=compiled
        )
        for k in range(1200):
            ph.handle(packet(k, pwm_low if k < 600 else pwm_high))
        assert ph.plant is not None and not ph.plant.crashed
        runs.append(ph.plant.x)
    assert runs[0] == pytest.approx(runs[1], abs=1e-9)
    # the MAVLink plant's path: many steps in one call, the ground carrying it in between
    from sitl_plant.plant import Plant

    cfg = PlantConfig(
        vehicle="trirotor",
        initial_position=(0.0, 0.0, 0.0),
        ground_contact=True,
        physics_rate_hz=RATE,
    )
    one, each = Plant(cfg), Plant(cfg, compiled=False)
    u_low = JsonPhysics(cfg).setpoints(pwm_low)
    u_high = JsonPhysics(cfg).setpoints(pwm_high)
    one.advance(u_low, 600)
    one.advance(u_high, 600)
    for u in [u_low] * 600 + [u_high] * 600:
        each.step(u)
    assert one.steps == each.steps == 1200
    assert one.x == pytest.approx(each.x, abs=1e-9) and one.x[11] > 0.0


def test_a_map_leaving_an_actuator_unassigned_is_refused_with_its_name(tmp_path: Path) -> None:
    from vehicle_defs import VehicleFileError

    text = "".join(
        f'[[outputs]]\nactuator = "rotor{i}"\nchannel = {i}\npwm_min_us = 1000\npwm_max_us = 2000\n'
        f'px4_group = "motor"\npx4_index = {i}\n'
        for i in (1, 2, 3)
    )
    path = _vehicle_file(tmp_path, "quadrotor", text)
    with pytest.raises(VehicleFileError, match="rotor4 unassigned"):
        JsonPhysics(PlantConfig(vehicle="quadrotor", vehicle_file=path))


def test_the_server_stops_at_its_duration_of_physics_time() -> None:
    ph = physics()
    config = JsonServerConfig(port=0, duration_s=0.01)  # 12 steps
    with serving(ph, config) as (server, thread, ap):
        port = server.address[1]
        for k in range(12):
            ap.sendto(packet(k), ("127.0.0.1", port))
            reply(ap.recv(4096))
        thread.join(2.0)
        assert not thread.is_alive()  # returned at 12 / 1200 s of physics time
        assert ph.counters.steps == 12 and ph.time_s == pytest.approx(0.01)


def test_the_real_time_pacer_holds_each_step_to_its_wall_time_and_never_bursts_to_catch_up():
    pacer = RealTimePacer(behind_s=0.05)
    assert pacer.wait_s(0.0, now=100.0) == 0.0  # the first step anchors: wall = 100 + t
    assert pacer.wait_s(0.0025, now=100.001) == pytest.approx(0.0015)  # early: held
    assert pacer.wait_s(0.005, now=100.0051) == 0.0  # 0.1 ms late: sent at once
    assert (pacer.held, pacer.late, pacer.reanchored) == (1, 2, 0)
    # 0.2 s late (a stalled machine): the anchor moves, the next step is due 2.5 ms later
    assert pacer.wait_s(0.0075, now=100.2075) == 0.0 and pacer.reanchored == 1
    assert pacer.wait_s(0.01, now=100.2075) == pytest.approx(0.0025)
    pacer.reset()  # a restarted ArduPilot: its time at 0 again
    assert pacer.wait_s(0.0, now=200.0) == 0.0
    assert pacer.wait_s(0.0025, now=200.0) == pytest.approx(0.0025)


@pytest.mark.wall_clock
def test_the_real_time_server_answers_each_step_at_its_wall_time() -> None:
    """An ArduPilot sending as fast as it is answered (a speedup above 1) is held to real
    time: 120 steps of 1/1200 s take 0.1 s of wall time, each reply at or after its step's
    wall time; without real_time they take far less."""
    walls = {}
    for real_time in (False, True):
        with serving(physics(), JsonServerConfig(port=0, real_time=real_time)) as (server, _, ap):
            port = server.address[1]
            arrivals = []
            for k in range(121):
                ap.sendto(packet(k), ("127.0.0.1", port))
                reply(ap.recv(4096))
                arrivals.append(time.monotonic())
        walls[real_time] = arrivals[-1] - arrivals[0]
        if real_time:
            late = [a - (arrivals[0] + k / RATE) for k, a in enumerate(arrivals)]
            assert min(late) >= -1e-4, "a reply before its step's wall time"
            assert server.pacer is not None and server.pacer.reanchored == 0
    assert walls[True] == pytest.approx(0.1, abs=0.03)
    assert walls[False] < 0.5 * walls[True]
