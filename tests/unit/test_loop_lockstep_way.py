"""The loop's lockstep way (:meth:`Loop._lockstep_frame`) flies what the general way flies.

A scripted plant at the other end of an in-memory pipe answers every command with the
next state-frame datagram of a script (packed by pymavlink): plain frames, which take
the lockstep way, and every kind it must hand to the general way: a non-finite state, a
datagram with a bad CRC, a frame sent twice, a gap longer than the state timeout, a
state the tri-rotor's law refuses, a frame from another system. The reference is the
same run with the lockstep way switched off: every datagram the companion sends (bytes),
the failsafe's transitions (kinds and reasons), the summary's figures, the recorded
series and the link's counters must be the same, and the frames the way must refuse
must not have taken it.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.runtime import loop as loop_module
from companion.runtime.config import FailsafeConfig, LinkConfig, LoopConfig
from companion.runtime.controller import build_law
from companion.runtime.link import MavlinkLink
from companion.runtime.loop import Loop
from companion.trajectories import make_trajectory
from mavlink_defs import connect, load_dialect, memory

pytestmark = pytest.mark.timeout(60)

D = load_dialect()
PERIOD_US = 4000
HIL_ID = D.MAVLink_hil_actuator_controls_message.id


def _datagram(t_us: int, roll: float = 0.0, sysid: int = 1, vehicle: str = "trirotor") -> bytes:
    """A state frame of a vehicle hovering at the helix's start (NED: z = -1 m)."""
    mav = D.MAVLink(None, sysid, 1)
    ms = t_us // 1000
    hover = [400.0, 400.0, 400.0, 0.0, 0.0, 0.0] if vehicle == "trirotor" else [0.0] * 4
    values = hover + [0.0] * (8 - len(hover))
    msgs = [
        D.MAVLink_attitude_message(ms, roll, 0.01, -0.02, 0.001, -0.002, 0.003),
        D.MAVLink_local_position_ned_message(ms, 0.01, -0.02, -1.0, 0.001, 0.002, -0.003),
        D.MAVLink_ffb_actuator_state_message(t_us, values, 1, len(hover), 3),
    ]
    return b"".join(m.pack(mav) for m in msgs)


def _script(vehicle: str) -> list[bytes]:
    """The datagrams, one per command; which of them the lockstep way must not take."""
    frames = [_datagram(k * PERIOD_US, vehicle=vehicle) for k in range(12)]
    k = 12
    nan = _datagram(k * PERIOD_US, roll=math.nan, vehicle=vehicle)  # failsafe: non-finite
    frames.append(nan)
    k += 1
    frames += [_datagram((k + i) * PERIOD_US, vehicle=vehicle) for i in range(5)]  # leaves it
    k += 5
    bad_crc = bytearray(_datagram(k * PERIOD_US, vehicle=vehicle))
    bad_crc[-1] ^= 0xFF
    frames.append(bytes(bad_crc))  # counted as bad data; no frame (the plant re-sends below)
    frames += [_datagram(k * PERIOD_US, vehicle=vehicle)] * 2  # the same frame twice
    k += 1
    frames += [_datagram((k + i) * PERIOD_US, vehicle=vehicle) for i in range(5)]
    k += 5
    frames.append(_datagram(k * PERIOD_US, sysid=2, vehicle=vehicle))  # another system
    frames.append(_datagram(k * PERIOD_US, vehicle=vehicle))
    k += 1 + 60  # 0.24 s later: beyond the 0.1 s state timeout
    frames += [_datagram((k + i) * PERIOD_US, vehicle=vehicle) for i in range(5)]
    k += 5
    if vehicle == "trirotor":  # tilt within the envelope, beyond the law's bound
        frames.append(_datagram(k * PERIOD_US, roll=1.3, vehicle=vehicle))
        k += 1
    frames += [_datagram((k + i) * PERIOD_US, vehicle=vehicle) for i in range(10)]
    return frames


class _ScriptedPlant:
    """The plant's end of the pipe: the first datagram it hears, every command, and every
    wait of the companion on an empty inbox (after a datagram that was no frame) are
    answered with the next datagram of the script (nothing when it is used up)."""

    def __init__(self, name: str, script: list[bytes]) -> None:
        self.end = connect(f"memin:{name}", 1, 1)
        self.script = list(script)
        self.received: list[bytes] = []
        self.end.on_receive = self._on_receive
        self.end.on_idle = self._on_idle
        self._started = False

    def _on_idle(self, timeout_s: float) -> None:
        if self._started and self.script:
            self.end.write(self.script.pop(0))

    def _on_receive(self) -> None:
        while self.end.inbox:
            data = self.end.inbox.popleft()
            self.received.append(data)
            command = data[7] | data[8] << 8 | data[9] << 16 == HIL_ID
            if (command or not self._started) and self.script:
                self._started = True
                self.end.write(self.script.pop(0))


class _Recorder:
    """A telemetry bus that keeps what is published (the ``loop`` topic not asked for: its
    figures are the machine's timing)."""

    enabled = True

    def __init__(self) -> None:
        self.messages: list[tuple] = []

    def wants(self, topic: str, t: float) -> bool:
        return topic != "loop"

    def publish(self, topic: str, t: float, **fields) -> None:
        self.messages.append((topic, t, fields))


def _fly(
    vehicle: str, lockstep_way: bool, monkeypatch, telemetry: _Recorder | None = None
) -> tuple[dict, _ScriptedPlant, list]:
    name = memory.new_pipe_name()
    script = _script(vehicle)
    plant = _ScriptedPlant(name, script)
    link = MavlinkLink(LinkConfig(connection=f"memout:{name}"))
    cfg = LoopConfig(
        vehicle=vehicle,
        duration_s=(len(script) + 60) * PERIOD_US / 1e6,
        lockstep=True,
        record=True,
        lost_link_abort_s=0.5,
        failsafe=FailsafeConfig(state_timeout_s=0.1, max_tilt_rad=1.5),
    )
    law, _ = build_law(vehicle, "ffb", cfg.dt)
    traj = make_trajectory("helix" if vehicle == "trirotor" else "square", vehicle)
    taken: list[int] = []  # stamps of the frames flown the lockstep way
    original = Loop._lockstep_frame

    def spy(self):
        before = self._last_us
        got = original(self)
        if got == []:
            if self._last_us != before:
                taken.append(self._last_us)
        return got

    monkeypatch.setattr(Loop, "_lockstep_frame", spy)
    if not lockstep_way:
        monkeypatch.setattr(Loop, "_lockstep_way", lambda self: False)
    link.open()
    try:
        loop = Loop(cfg, link, law, traj, telemetry=telemetry)
        try:
            res = loop.run()
        except loop_module.LinkLost as exc:
            res = loop_module.result_of(exc)
            assert res is not None
    finally:
        link.close()
        plant.end.close()
        monkeypatch.undo()
    return {"res": res, "taken": taken}, plant, script


def _sent(datagrams: list[bytes]) -> list[bytes]:
    """What the companion sent but its wall-clock HEARTBEATs: each message's ids and payload
    (the sequence numbers and CRCs count the HEARTBEATs in between)."""
    out = []
    for data in datagrams:
        i = 0
        while i + 12 <= len(data) and data[i] == 0xFD:
            n = data[i + 1]
            if data[i + 7 : i + 10] != b"\0\0\0":  # HEARTBEAT is message 0
                out.append(data[i + 5 : i + 10] + data[i + 10 : i + 10 + n])
            i += 12 + n
    return out


def _figures(res) -> dict:
    s = dict(res.summary)
    s["loop"] = {k: v for k, v in s["loop"].items() if "us" not in k}
    return s


@pytest.mark.parametrize("vehicle", ["trirotor", "quadrotor"])
def test_lockstep_way_flies_the_general_flight(vehicle: str, monkeypatch) -> None:
    fast, fast_plant, script = _fly(vehicle, True, monkeypatch)
    general, general_plant, _ = _fly(vehicle, False, monkeypatch)
    a, b = fast["res"], general["res"]
    assert _sent(fast_plant.received) == _sent(general_plant.received)
    assert [(e.kind, e.reason) for e in a.events] == [(e.kind, e.reason) for e in b.events]
    assert _figures(a) == _figures(b)
    # tx_messages counts the wall-clock HEARTBEATs too (compared above without them)
    assert {k: v for k, v in a.counters.items() if k != "tx_messages"} == {
        k: v for k, v in b.counters.items() if k != "tx_messages"
    }
    for name in ("t", "reference", "output", "nominal", "actuators"):
        assert np.array_equal(getattr(a.log, name), getattr(b.log, name), equal_nan=True), name
    for name in ("saturated", "actuator_state", "failsafe"):
        assert np.array_equal(a.log.extra[name], b.log.extra[name], equal_nan=True), name
    assert general["taken"] == []
    # the failsafe saw what it must: the non-finite state, the timeout, the law's refusal
    reasons = [e.reason for e in a.events if e.kind == "failsafe_enter"]
    assert reasons[0] == "non-finite state"
    assert "no state for 100 ms" in reasons
    if vehicle == "trirotor":
        assert any(r.startswith("control law refused: tilt") for r in reasons)
    assert a.counters["bad_data"] == 1 and a.counters["rx_foreign"] >= 3
    # the plain frames took the lockstep way, the others did not
    stamps = sorted(set(a.log.t.tolist()))
    assert len(fast["taken"]) >= len(stamps) - 2 * len(reasons) - 12
    t_nan = 12 * PERIOD_US
    assert t_nan not in fast["taken"]  # the non-finite state
    assert (t_nan + PERIOD_US) not in fast["taken"]  # the frame after it leaves the failsafe
    assert len(a.log.t) == len(script) - 3  # bad CRC, the duplicate, the foreign one: no step
    # the loop's warm-up compiled (or loaded) the one specialisation the flight used
    from companion.runtime import frame_kernel

    answer = frame_kernel.ANSWERS[vehicle]
    assert len(getattr(answer, "signatures", [()])) == 1


def test_lockstep_way_publishes_the_general_telemetry(monkeypatch) -> None:
    """Telemetry on (``ffb demo`` as typed): every step's topics and the events are the
    general way's (the events that are at most once per wall-clock second left out)."""
    tel_fast, tel_general = _Recorder(), _Recorder()
    fast, _, _ = _fly("trirotor", True, monkeypatch, tel_fast)
    _fly("trirotor", False, monkeypatch, tel_general)
    assert len(fast["taken"]) > 30

    def kept(messages):
        once_a_second = ("packet_rejected", "saturation")
        return [m for m in messages if not (m[0] == "events" and m[2]["kind"] in once_a_second)]

    a, b = kept(tel_fast.messages), kept(tel_general.messages)
    assert len(a) == len(b) > 4 * len(fast["taken"])
    assert repr(a) == repr(b)  # every number to the bit (NaN included: a non-finite state)
    assert {m[0] for m in a} >= {"state", "reference", "error", "actuators", "events"}
