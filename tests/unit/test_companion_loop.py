"""The companion's link and loop against a tiny fake plant written here (loopback UDP, lockstep).

The fake plant is the linear trainer (Eq. 32, exact zero-order-hold double
integrators) behind the MAVLink contract, with fault injection: silence (it
stops answering) and NaN states. It runs in a thread on 127.0.0.1 and is always
stopped by the test.
"""

from __future__ import annotations

import math
import threading
import time

import numpy as np
import pytest
from pymavlink import mavutil

from companion.runtime.config import FailsafeConfig, LinkConfig, LoopConfig
from companion.runtime.controller import build_law
from companion.runtime.link import LinkError, MavlinkLink, state_from_mavlink
from companion.runtime.loop import Loop, result_of
from companion.runtime.summary import SUMMARY_CHANNELS
from companion.trajectories import SquareWaves
from mavlink_defs import connect, load_dialect
from tests.utils.exact_summary import assert_summary_matches_exact

pytestmark = pytest.mark.timeout(60)

DT = 1 / 250
L_ARM, KF, KT, JX, JY, JZ = 0.197, 0.1188, 0.0036, 0.0552, 0.0552, 0.110
B = np.array(
    [
        [0, -L_ARM * KF / JX, 0, L_ARM * KF / JX],
        [-L_ARM * KF / JY, 0, L_ARM * KF / JY, 0],
        [-KT / JZ, KT / JZ, -KT / JZ, KT / JZ],
    ]
)


class FakeTrainerPlant(threading.Thread):
    """Lockstep linear trainer on udpin:127.0.0.1:<free port>."""

    def __init__(
        self,
        steps: int,
        silence_at: int | None = None,
        silence_s: float = 0.0,
        nan_steps: range = range(0),
        sysid: int = 1,
        twice: range = range(0),
        skip: range = range(0),
    ) -> None:
        super().__init__(daemon=True)
        self.conn = connect("udpin:127.0.0.1:0", sysid, 1)
        self.port = self.conn.port.getsockname()[1]
        self.steps, self.silence_at, self.silence_s, self.nan_steps = (
            steps,
            silence_at,
            silence_s,
            nan_steps,
        )
        self.twice = twice  # steps whose frame is sent twice back to back (a lockstep re-send)
        self.skip = skip  # steps whose frame the link loses: the plant holds the last command
        self.stop_event = threading.Event()
        self.answers: list[
            tuple[int, list[float]]
        ] = []  # (time_usec, controls[:4]) of accepted answers
        self.stale: list[tuple[int, list[float]]] = []  # commands not answering the current frame
        self.statustexts: list[str] = []
        self.heartbeats: list = []
        self.att = np.zeros(3)
        self.rate = np.zeros(3)
        self.error: BaseException | None = None

    def _send_frame(self, k: int) -> None:
        t_us = int(round(k * DT * 1e6))
        att, rate = self.att.copy(), self.rate.copy()
        if k in self.nan_steps:
            att[0] = math.nan
        m = self.conn.mav
        m.attitude_send(t_us // 1000, att[0], -att[1], -att[2], rate[0], -rate[1], -rate[2])
        m.local_position_ned_send(t_us // 1000, 0, 0, 0, 0, 0, 0)
        m.ffb_actuator_state_send(t_us, [0.0] * 8, 2, 4, 1)

    def _wait_answer(self, t_us: int) -> np.ndarray | None:
        deadline = time.monotonic() + 0.5
        while not self.stop_event.is_set() and time.monotonic() < deadline:
            msg = self.conn.recv_match(blocking=True, timeout=0.02)
            if msg is None:
                continue
            kind = msg.get_type()
            if kind == "HEARTBEAT":
                self.heartbeats.append(msg)
            elif kind == "STATUSTEXT":
                self.statustexts.append(msg.text)
            elif kind == "HIL_ACTUATOR_CONTROLS":
                entry = (int(msg.time_usec), list(msg.controls[:4]))
                if msg.time_usec == t_us:
                    self.answers.append(entry)
                    return np.array(msg.controls[:4]) * 24.0
                self.stale.append(entry)
        return None

    def run(self) -> None:
        try:
            # wait for the companion's first packet
            while not self.stop_event.is_set():
                msg = self.conn.recv_match(blocking=True, timeout=0.05)
                if msg is not None:
                    if msg.get_type() == "HEARTBEAT":
                        self.heartbeats.append(msg)
                    break
            k = 0
            u_last = np.zeros(4)
            while k < self.steps and not self.stop_event.is_set():
                if self.silence_at is not None and k == self.silence_at:
                    t_end = time.monotonic() + self.silence_s
                    while time.monotonic() < t_end and not self.stop_event.is_set():
                        msg = self.conn.recv_match(blocking=True, timeout=0.01)
                        if msg is not None and msg.get_type() == "HIL_ACTUATOR_CONTROLS":
                            self.stale.append((int(msg.time_usec), list(msg.controls[:4])))
                        elif msg is not None and msg.get_type() == "STATUSTEXT":
                            self.statustexts.append(msg.text)
                    self.silence_at = None
                if k in self.skip:
                    u_held = u_last
                    acc = B @ u_held
                    self.att = self.att + self.rate * DT + 0.5 * acc * DT**2
                    self.rate = self.rate + acc * DT
                    k += 1
                    continue
                self._send_frame(k)
                if k in self.twice:
                    self._send_frame(k)
                u = self._wait_answer(int(round(k * DT * 1e6)))
                if u is None:
                    continue  # re-send the same frame
                u_last = u
                acc = B @ u
                self.att = self.att + self.rate * DT + 0.5 * acc * DT**2
                self.rate = self.rate + acc * DT
                k += 1
        except BaseException as exc:  # surfaced by the test
            self.error = exc

    def close(self) -> None:
        self.stop_event.set()
        self.join(5)
        self.conn.close()


@pytest.fixture
def plant_factory():
    plants = []

    def make(**kw):
        p = FakeTrainerPlant(**kw)
        plants.append(p)
        p.start()
        return p

    yield make
    for p in plants:
        p.close()


def _run(plant, duration, trajectory=None, lockstep=True, **loop_kw):
    trajectory = trajectory or SquareWaves(roll_amplitude=0.02, pitch_amplitude=0.04)
    cfg = LoopConfig(vehicle="quadrotor", duration_s=duration, lockstep=lockstep, **loop_kw)
    law, _ = build_law("quadrotor", "ffb", cfg.dt)
    link = MavlinkLink(LinkConfig(connection=f"udpout:127.0.0.1:{plant.port}"))
    link.open()
    try:
        res = Loop(cfg, link, law, trajectory).run()
    finally:
        link.close()
    return res


def test_state_from_mavlink_converts_ned_frd_to_paper_frames():
    d = load_dialect()
    att = d.MAVLink_attitude_message(1000, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6)
    pos = d.MAVLink_local_position_ned_message(1000, 1.0, 2.0, -3.0, 4.0, 5.0, -6.0)
    act = d.MAVLink_ffb_actuator_state_message(1_000_000, [1, 2, 3, 4, 5, 6, 0, 0], 1, 6, 0)
    f = state_from_mavlink(att, pos, act, 12.5)
    np.testing.assert_allclose(f.attitude, [0.1, -0.2, -0.3])
    np.testing.assert_allclose(f.rates, [0.4, -0.5, -0.6])
    np.testing.assert_allclose(f.position, [1.0, -2.0, 3.0])  # 3 m up
    np.testing.assert_allclose(f.velocity, [4.0, -5.0, 6.0])  # climbing at 6 m/s
    np.testing.assert_allclose(f.actuators, [1, 2, 3, 4, 5, 6])
    assert f.time_usec == 1_000_000 and f.rx_time == 12.5
    g = state_from_mavlink(att, None, None, 0.0)  # autopilot profile without position yet
    assert g.time_usec == 1_000_000 and g.actuators is None
    np.testing.assert_allclose(g.position, 0.0)


@pytest.mark.slow
def test_lockstep_answers_every_frame_in_order_and_tracks(plant_factory):
    plant = plant_factory(steps=10_000)
    res = _run(plant, 3.0)
    assert plant.error is None
    times = [t for t, _ in plant.answers]
    assert times == [int(round(k * DT * 1e6)) for k in range(len(times))]
    assert len(times) == res.summary["loop"]["steps"] == 751  # t = 0 .. 3 s at 250 Hz
    hb = plant.heartbeats[0]
    assert hb.type == 18 and hb.get_srcComponent() == 191 and hb.get_srcSystem() == 1
    # the fake plant is the linear Eq. 32 model: the loop follows the designed response closely
    assert res.summary["channels"]["pitch"]["model_match_max"] < 0.002
    assert res.summary["channels"]["pitch"]["overshoot_pct"] < 2.0
    assert res.summary["failsafe_events"] == 0


def test_a_frame_received_twice_in_one_batch_is_one_step(plant_factory):
    """A lockstep plant re-sends a frame the companion is still working on: one step, not two."""
    plant = plant_factory(steps=10_000, twice=range(100, 700, 50))
    res = _run(plant, 3.0)
    assert plant.error is None
    times = [t for t, _ in plant.answers]
    assert times == [int(round(k * DT * 1e6)) for k in range(len(times))]
    assert res.summary["loop"]["steps"] == 751
    assert (res.summary["ended"], res.summary["reason"]) == ("duration", "3 s of plant time flown")


def test_nan_state_enters_failsafe_with_zero_volts_and_recovers(plant_factory):
    plant = plant_factory(steps=10_000, nan_steps=range(300, 310))
    res = _run(plant, 2.0)
    kinds = [(e.kind, e.reason) for e in res.events]
    assert kinds[0] == ("failsafe_enter", "non-finite state")
    assert kinds[1][0] == "failsafe_leave" and len(kinds) == 2
    answers = dict(plant.answers)
    for k in range(300, 310):  # every NaN frame answered with the safe output, 0 V
        assert answers[int(round(k * DT * 1e6))] == [0.0] * 4
    assert any(v != 0.0 for v in answers[int(round(310 * DT * 1e6))])  # control resumes at once
    assert any("failsafe" in t for t in plant.statustexts)
    fs = res.log.extra["failsafe"]
    assert fs[300:310].all() and not fs[:300].any() and not fs[310:].any()


def test_streamed_summary_equals_the_exact_figures_of_the_recorded_samples(plant_factory):
    """Square-wave steps (overshoot windows) and a failsafe episode (samples left out)."""
    plant = plant_factory(steps=10_000, nan_steps=range(600, 620))
    traj = SquareWaves(roll_amplitude=0.02, pitch_amplitude=0.04, roll_period=1.0, pitch_period=1.5)
    res = _run(plant, 4.0, traj)
    assert res.summary["failsafe_events"] == 1 and res.log.extra["failsafe"].sum() == 20
    steps = traj.steps(4.0)
    assert len(steps) > 8
    assert_summary_matches_exact(res.summary, res.log, steps, SUMMARY_CHANNELS["quadrotor"])


def test_silent_plant_enters_failsafe_sends_safe_output_and_leaves(plant_factory):
    """Real time: the state timeout counts monotonic wall time."""
    plant = plant_factory(steps=10_000, silence_at=200, silence_s=0.6)
    res = _run(plant, 1.5, lockstep=False, failsafe=FailsafeConfig(state_timeout_s=0.1))
    kinds = [e.kind for e in res.events]
    assert kinds == ["failsafe_enter", "failsafe_leave"]
    assert res.events[0].reason.startswith("no state for 100 ms")
    gap = res.events[1].time - res.events[0].time
    assert 0.3 < gap < 1.0  # left only when state returned (0.6 s silence - 0.1 s timeout)
    # during the silence the companion kept sending the safe output (0 V) at about the loop rate
    safe = [c for _, c in plant.stale if c == [0.0] * 4]
    assert len(safe) > 0.25 * 0.5 / DT
    assert res.summary["failsafe_events"] == 1
    assert plant.error is None


def test_lockstep_silent_plant_is_no_lost_state_the_run_is_unchanged(plant_factory):
    """Lockstep: a plant silent for 0.6 s of wall time has not moved in plant time: no
    failsafe, and every answer is the one of the same flight without the silence."""
    quiet = plant_factory(steps=10_000)
    ref = _run(quiet, 1.5, failsafe=FailsafeConfig(state_timeout_s=0.1))
    plant = plant_factory(steps=10_000, silence_at=200, silence_s=0.6)
    res = _run(plant, 1.5, failsafe=FailsafeConfig(state_timeout_s=0.1))
    assert res.events == [] and res.summary["failsafe_events"] == 0
    assert plant.answers == quiet.answers and len(plant.answers) == 376
    assert plant.error is None and quiet.error is None
    assert res.summary["channels"] == ref.summary["channels"]


def test_lockstep_gap_in_plant_time_enters_the_failsafe_on_the_frame_after_it(plant_factory):
    """Lockstep: the link loses the frames of 0.2 s of plant time while the plant goes on
    (frames 200..249); the frame after the gap (250) is 204 ms of plant time after the last
    one, beyond the 100 ms timeout: the failsafe enters on it and, the frame being valid,
    leaves on it (the controller restarts from that state), with the times in plant time."""
    plant = plant_factory(steps=10_000, skip=range(200, 250))
    res = _run(plant, 1.5, failsafe=FailsafeConfig(state_timeout_s=0.1))
    assert [(e.kind, e.reason) for e in res.events] == [
        ("failsafe_enter", "no state for 100 ms"),
        ("failsafe_leave", "fresh valid state (was: no state for 100 ms)"),
    ]
    assert [e.time for e in res.events] == [250 * DT, 250 * DT]
    assert res.summary["failsafe_events"] == 1
    times = [t for t, _ in plant.answers]
    assert int(round(249 * DT * 1e6)) not in times and int(round(250 * DT * 1e6)) in times
    assert not res.log.extra["failsafe"].any()  # the frame after the gap is flown by the law
    # a gap below the timeout (0.04 s) is no failsafe
    short = plant_factory(steps=10_000, skip=range(200, 210))
    assert _run(short, 1.5, failsafe=FailsafeConfig(state_timeout_s=0.1)).events == []


def test_messages_from_other_systems_are_rejected(plant_factory):
    plant = plant_factory(steps=10_000, sysid=7)
    cfg = LoopConfig(vehicle="quadrotor", duration_s=1.0, lockstep=True, first_state_timeout_s=1.0)
    law, _ = build_law("quadrotor", "ffb", cfg.dt)
    link = MavlinkLink(LinkConfig(connection=f"udpout:127.0.0.1:{plant.port}", target_system=1))
    link.open()
    try:
        with pytest.raises(LinkError, match="no state") as info:
            Loop(cfg, link, law, SquareWaves()).run()
    finally:
        link.close()
    assert link.counters.rx_rejected >= 3 and link.counters.frames == 0
    # the run that never got a state still has its summary, on the exception
    res = result_of(info.value)
    assert res is not None and res.summary["ended"] == "link_lost"
    assert res.summary["reason"] == str(info.value) and res.summary["loop"]["steps"] == 0
    assert res.summary["duration_s"] == 0.0 and res.summary["channels"]["roll"]["rms_error"] is None


@pytest.mark.parametrize("lockstep", [True, False])
def test_a_real_time_loop_collects_before_it_freezes_the_collector_a_lockstep_one_does_not(
    monkeypatch, lockstep
):
    """A full collection before the run keeps a real-time loop free of its pause mid-run;
    in lockstep nothing waits on the wall clock, so the loop only freezes the collector."""
    import gc

    import companion.runtime.loop as loop_module

    collections: list[tuple] = []
    monkeypatch.setattr(loop_module.gc, "collect", lambda *a: collections.append(a) or 0)
    cfg = LoopConfig(vehicle="quadrotor", duration_s=1.0, lockstep=lockstep)
    law, _ = build_law("quadrotor", "ffb", cfg.dt)
    link = MavlinkLink(LinkConfig(connection="udpout:127.0.0.1:9"))
    frozen_before = gc.get_freeze_count()
    try:
        Loop(cfg, link, law, SquareWaves())
        assert gc.get_freeze_count() > frozen_before
    finally:
        gc.unfreeze()
    assert len(collections) == (0 if lockstep else 1)


@pytest.mark.slow
def test_unreachable_link_is_a_clear_error():
    cfg = LoopConfig(vehicle="quadrotor", duration_s=1.0, first_state_timeout_s=0.3)
    law, _ = build_law("quadrotor", "ffb", cfg.dt)
    link = MavlinkLink(LinkConfig(connection="udpout:127.0.0.1:9"))  # discard port: nobody answers
    link.open()
    try:
        with pytest.raises(LinkError, match="heard nothing"):
            Loop(cfg, link, law, SquareWaves()).run()
    finally:
        link.close()
    with pytest.raises(LinkError, match="cannot open"):
        MavlinkLink(LinkConfig(connection="tcp:127.0.0.1:1")).open()


def test_autopilot_profile_requests_streams_on_the_first_heartbeat_and_sends_chosen_output():
    peer = connect("udpin:127.0.0.1:0", 1, 1)
    port = peer.port.getsockname()[1]
    got: dict[str, list] = {"COMMAND_LONG": [], "SET_ACTUATOR_CONTROL_TARGET": []}
    before_heard = 0
    try:
        for output in ("set_actuator_control_target", "do_set_actuator"):
            link = MavlinkLink(
                LinkConfig(
                    connection=f"udpout:127.0.0.1:{port}", profile="autopilot", output=output
                )
            )
            link.open()  # sends the companion's HEARTBEAT: the peer learns its address
            link.request_streams(250.0)
            link.send_actuators(np.array([0.5, -0.25, 0.0, 1.0]), 1_000)  # not heard: gated
            assert peer.recv_match(type="HEARTBEAT", blocking=True, timeout=2.0) is not None
            while (m := peer.recv_match(blocking=True, timeout=0.2)) is not None:
                before_heard += m.get_type() in got
            assert link.counters.tx_gated == 1
            armed = peer.mav.heartbeat_encode(
                2, 0, mavutil.mavlink.MAV_MODE_FLAG_SAFETY_ARMED, 0, 4
            )
            peer.mav.send(armed)
            t_end = time.monotonic() + 2.0
            while not link.may_send_actuators and time.monotonic() < t_end:
                link.poll(0.05)
            link.send_actuators(np.array([0.5, -0.25, 0.0, 1.0]), 123_000)
            t_end = time.monotonic() + 2.0
            while time.monotonic() < t_end:
                msg = peer.recv_match(blocking=True, timeout=0.05)
                if msg is not None and msg.get_type() in got:
                    got[msg.get_type()].append(msg)
                if len(got["COMMAND_LONG"]) >= (3 if output != "do_set_actuator" else 7):
                    if (
                        output != "set_actuator_control_target"
                        or got["SET_ACTUATOR_CONTROL_TARGET"]
                    ):
                        break
            link.close()
    finally:
        peer.close()
    assert before_heard == 0  # nothing but HEARTBEAT before the vehicle is heard
    intervals = [(int(m.param1), m.param2) for m in got["COMMAND_LONG"] if m.command == 511]
    assert (30, 4000.0) in intervals and (32, 4000.0) in intervals
    assert any(m.command == 512 and int(m.param1) == 148 for m in got["COMMAND_LONG"])
    sact = got["SET_ACTUATOR_CONTROL_TARGET"][0]
    assert sact.group_mlx == 0 and sact.target_system == 1
    np.testing.assert_allclose(sact.controls[:4], [0.5, -0.25, 0.0, 1.0])
    do = [m for m in got["COMMAND_LONG"] if m.command == 187][0]
    np.testing.assert_allclose([do.param1, do.param2, do.param3, do.param4], [0.5, -0.25, 0.0, 1.0])
    assert math.isnan(do.param5) and do.param7 == 0


def test_autopilot_profile_frames_close_on_attitude_after_a_position():
    peer = connect("udpin:127.0.0.1:0", 1, 1)
    port = peer.port.getsockname()[1]
    link = MavlinkLink(
        LinkConfig(
            connection=f"udpout:127.0.0.1:{port}",
            profile="autopilot",
            output="set_actuator_control_target",
            require_position=True,
        )
    )
    link.open()  # its HEARTBEAT tells the peer where we are
    try:
        assert peer.recv_match(type="HEARTBEAT", blocking=True, timeout=2.0) is not None
        peer.mav.attitude_send(1000, 0.1, 0.0, 0.0, 0, 0, 0)
        assert link.poll(0.3) == []  # no position yet: no tri-rotor frame
        peer.mav.local_position_ned_send(1004, 1.0, 2.0, -3.0, 0, 0, 0)
        peer.mav.attitude_send(1008, 0.2, 0.0, 0.0, 0, 0, 0)
        frames = link.poll(0.5)
        assert len(frames) == 1
        f = frames[0]
        assert f.time_usec == 1_008_000 and f.actuators is None
        np.testing.assert_allclose(f.attitude, [0.2, 0, 0])
        np.testing.assert_allclose(f.position, [1.0, -2.0, 3.0])
    finally:
        link.close()
        peer.close()
