"""Link faults in the real-time closed loop: loss, a cut, a restarted plant, a restarted companion.

The plant is the bundled ``ffb-sitl`` trainer (``quadrotor``) as a child
process in real time (not lockstep), the companion's :class:`Loop` runs in the
test process, and where the link is damaged the traffic goes through the
loopback :class:`FaultProxy`. Every run is short (5-8 s of plant time). The
bound each test checks is in its docstring.

Times of failsafe transitions (``Transition.time``) and of the faults are both
``time.monotonic()`` seconds of this process.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest
from closed_loop_helpers import run_loop_with_action

from companion.runtime.config import FailsafeConfig, LinkConfig, LoopConfig
from companion.runtime.controller import build_law
from companion.runtime.link import MavlinkLink
from companion.runtime.loop import Loop, RunResult
from companion.runtime.plant_process import PlantOptions, PlantProcess
from companion.trajectories import SquareWaves
from tests.utils.event_recorder import EventRecorder
from tests.utils.fault_proxy import FaultConfig, FaultProxy

pytestmark = pytest.mark.timeout(60)

RATE_HZ = 250.0
STATE_TIMEOUT_S = 0.1  # the companion's default failsafe timeout
#: Allowance for scheduling on a loaded 2-core machine (s) on top of a protocol bound.
MARGIN_S = 0.15
TRAJ = SquareWaves(
    roll_amplitude=0.03, roll_period=3.0, pitch_amplitude=0.06, pitch_period=2.0, delay=0.5
)


def _make_loop(connection: str, duration_s: float, tel: EventRecorder | None = None):
    """A real-time trainer loop on a fresh link; returns (loop, link, sends).

    ``sends`` collects ``(monotonic s, normalised command)`` for every command
    the companion sends (the link's method is wrapped, the wire is unchanged).
    """
    cfg = LoopConfig(
        vehicle="quadrotor",
        mode="ffb",
        rate_hz=RATE_HZ,
        duration_s=duration_s,
        lockstep=False,
        failsafe=FailsafeConfig(state_timeout_s=STATE_TIMEOUT_S),
    )
    law, _ = build_law("quadrotor", "ffb", cfg.dt)
    link = MavlinkLink(LinkConfig(connection=connection))
    sends: list[tuple[float, np.ndarray]] = []
    original = link.send_actuators

    def send(normalised, time_usec):
        sends.append((time.monotonic(), np.array(normalised, dtype=float)))
        original(normalised, time_usec)

    link.send_actuators = send  # type: ignore[method-assign]
    link.open()
    return Loop(cfg, link, law, TRAJ, telemetry=tel), link, sends


def _rms_error(res: RunResult, after_s: float = 0.5) -> float:
    """RMS of reference - output over roll and pitch (rad), from ``after_s`` on, samples outside failsafe."""
    log = res.log
    sel = (log.t >= after_s) & ~log.extra["failsafe"]
    cols = [log.channels.index("roll"), log.channels.index("pitch")]
    e = log.reference[sel][:, cols] - log.output[sel][:, cols]
    return float(np.sqrt(np.mean(e**2)))


def _tracking_tail(res: RunResult, seconds: float = 0.5) -> float:
    """Largest |output - nominal model| in roll/pitch over the last ``seconds`` (rad)."""
    log = res.log
    tail = log.t > log.t[-1] - seconds
    cols = [log.channels.index("roll"), log.channels.index("pitch")]
    return float(np.max(np.abs(log.output[tail][:, cols] - log.nominal[tail][:, cols])))


def _enters(res: RunResult):
    return [e for e in res.events if e.kind == "failsafe_enter"]


def _leaves(res: RunResult):
    return [e for e in res.events if e.kind == "failsafe_leave"]


#: A failsafe shorter than this (s) is a scheduling stall of one of the two processes on a busy machine.
STALL_S = 0.3


def _episodes(res: RunResult) -> list[tuple[float, float, str]]:
    """``(enter time, leave time or inf, reason)`` of each failsafe episode (monotonic s)."""
    out = []
    for ev in res.events:
        if ev.kind == "failsafe_enter":
            out.append([ev.time, np.inf, ev.reason])
        elif ev.kind == "failsafe_leave" and out:
            out[-1][1] = ev.time
    return [tuple(e) for e in out]


def _fault_episode(res: RunResult, t_fault: float) -> tuple[float, float, str]:
    """The one failsafe episode caused by the fault at ``t_fault``; any other is a short stall.

    Other episodes are allowed only as what they are when a loaded machine
    deschedules the plant or the companion past the 100 ms timeout: reason
    ``no state``, left within :data:`STALL_S`, and not overlapping the fault.
    """
    eps = _episodes(res)
    caused = [
        e
        for e in eps
        if e[0] >= t_fault - 1 / RATE_HZ and e[0] - t_fault <= STATE_TIMEOUT_S + MARGIN_S
    ]
    assert len(caused) == 1, eps
    for e in eps:
        if e is not caused[0]:
            assert e[2] == "no state for 100 ms" and e[1] - e[0] < STALL_S, (e, eps)
    return caused[0]


def test_ten_percent_loss_both_ways_keeps_tracking_without_failsafe():
    """10 % datagram loss to and from the plant, 5 s real time at 250 Hz.

    Bounds: no failsafe entry at all; RMS roll/pitch error within 1.10 x the
    same run through the same proxy without loss, plus 1 mrad (measured: 1.00-1.02 x,
    the error is dominated by the square-wave steps).

    Why no failsafe: the companion's timeout needs > 100 ms without a state,
    i.e. 25 consecutive lost frames (a frame is lost when its closing
    FFB_ACTUATOR_STATE is, p = 0.1): 0.1**25 = 1e-25 per frame, ~1e-22 over the
    1,250 frames. The plant holds the last command (zero-order hold); its own
    actuator failsafe needs 25 periods without a command, each missing with
    p = 1 - 0.9 * 0.9 = 0.19: 0.19**25 = 1e-18. Why the error bound: a lost
    frame skips one control update (the plant keeps the previous command for
    8 ms instead of 4 ms) and a lost ATTITUDE makes one frame 4 ms stale; at
    10 % this is a small perturbation of a loop whose crossover is a few rad/s.
    """
    results = {}
    for name, drop in (("clean", 0.0), ("loss", 0.10)):
        with PlantProcess(PlantOptions(vehicle="quadrotor", lockstep=False)) as plant:
            with FaultProxy(
                upstream=("127.0.0.1", plant.port),
                to_upstream=FaultConfig(drop=drop),
                seed=6,
                max_duration_s=30.0,
            ) as proxy:
                loop, link, _ = _make_loop(f"udpout:127.0.0.1:{proxy.address[1]}", 5.0)
                res = run_loop_with_action(loop, link)
                counters = proxy.counters
        results[name] = (res, counters)
    clean, loss = results["clean"][0], results["loss"][0]
    pc = results["loss"][1]
    # the proxy really dropped about 10 % each way (binomial, thousands of datagrams: +-3 points is > 5 sigma)
    for c in (pc.to_upstream, pc.to_client):
        assert c.received > 1000
        assert 0.07 < c.dropped / c.received < 0.13
    assert results["clean"][1].to_client.dropped == 0
    assert _enters(clean) == [] and _enters(loss) == [], [(e.reason, e.time) for e in _enters(loss)]
    # about 10 % fewer control steps (frames lost), not fewer by much more
    assert loss.summary["loop"]["steps"] > 0.8 * clean.summary["loop"]["steps"]
    e_clean, e_loss = _rms_error(clean), _rms_error(loss)
    assert e_loss <= 1.10 * e_clean + 0.001, (e_clean, e_loss)


def test_one_second_cut_one_failsafe_entry_safe_output_and_clean_recovery():
    """A 1 s cut (both directions) 1.4 s into a 6 s real-time run.

    The cut starts on a settled plateau of the square waves (steps at 0.5 s,
    then 1.5/2.0 s): a trainer cut while it swings into a step goes on moving
    at 0 V for the whole second (seen: roll from -0.014 to +0.097 rad over the
    cut) and once left the tilt envelope (a second entry, ``tilt beyond 1.0
    rad``): the failsafe working, but not this test's scenario.

    Bounds: exactly one failsafe entry, reason ``no state for 100 ms``, within
    state_timeout (0.1 s, less one period) + 0.15 s of the cut start; during the failsafe every
    command the companion sent is the trainer's safe output (0 V) and they go
    out at the loop rate (>= 150/s of the 250/s, allowing a loaded machine);
    the plant's applied voltages in the first frame after the cut are 0 V
    (its own actuator failsafe: nothing reached it); failsafe left within
    0.1 s + 0.15 s of the cut end (the first fresh state); at the end the
    trainer tracks its nominal model within 0.05 rad.
    """
    with PlantProcess(PlantOptions(vehicle="quadrotor", lockstep=False)) as plant:
        with FaultProxy(upstream=("127.0.0.1", plant.port), max_duration_s=30.0) as proxy:
            loop, link, sends = _make_loop(f"udpout:127.0.0.1:{proxy.address[1]}", 6.0)
            cut_at: list[float] = []

            def cut():
                cut_at.append(time.monotonic())
                proxy.cut(1.0)

            res = run_loop_with_action(loop, link, at_step=int(1.4 * RATE_HZ), action=cut)
    t_cut = cut_at[0]
    enters, leaves = _enters(res), _leaves(res)
    assert len(enters) == 1, [(e.kind, e.reason, e.time - t_cut) for e in res.events]
    enter = enters[0]
    assert enter.reason == "no state for 100 ms"
    # the timeout runs from the last state, which arrived up to one period before the cut
    assert STATE_TIMEOUT_S - 1 / RATE_HZ <= enter.time - t_cut <= STATE_TIMEOUT_S + MARGIN_S
    assert len(leaves) == 1 and leaves[0].time > enter.time
    leave = leaves[0]
    assert 1.0 <= leave.time - t_cut <= 1.0 + STATE_TIMEOUT_S + MARGIN_S
    during = [u for (t, u) in sends if enter.time <= t < leave.time]
    assert len(during) >= 150 * (leave.time - enter.time)
    assert all(np.all(u == 0.0) for u in during)
    # the plant's applied voltages in the first frame after the cut (the one after the gap in plant time): 0 V
    log = res.log
    gap = int(np.argmax(np.diff(log.t)))
    assert 0.9 < log.t[gap + 1] - log.t[gap] < 1.0 + STATE_TIMEOUT_S + MARGIN_S
    first_after = gap + 1
    v = log.extra["actuator_state"][first_after]
    assert np.all(np.isfinite(v)) and np.max(np.abs(v)) < 1e-9, v
    # before the cut the trainer was driven (not 0 V), so the check above is not vacuous
    assert np.max(np.abs(log.extra["actuator_state"][:first_after])) > 0.1
    assert not loop.failsafe.active
    assert _tracking_tail(res) < 0.05


def test_plant_restarted_mid_run_companion_recovers_by_itself(tmp_path: Path):
    """The plant is killed (SIGKILL) 2.5 s into an 8 s real-time run; a new one starts on the same port.

    Bounds: one failsafe entry (``no state for 100 ms``) within 0.1 s + 0.15 s
    of the kill (other entries only as scheduling stalls, see
    :func:`_fault_episode`: seen once in four runs right after the new plant
    started); exactly one ``plant_restart`` event on telemetry (the new
    plant's time starts again near 0); failsafe left within 2.5 s of the new
    plant's start (it waits for the companion's first accepted packet: the
    companion's 1 Hz HEARTBEAT, since its failsafe commands still carry the
    old plant's time stamps and are rejected by the new plant; plus the
    plant's start-up); the run time stays monotonic; at the end the trainer
    tracks its nominal model within 0.05 rad.
    """
    opts = PlantOptions(vehicle="quadrotor", lockstep=False)
    tel = EventRecorder()
    first = PlantProcess(opts, log_path=str(tmp_path / "plant1.log")).start()
    second = PlantProcess(opts, port=first.port, log_path=str(tmp_path / "plant2.log"))
    times: dict[str, float] = {}
    try:
        loop, link, _ = _make_loop(first.connection, 8.0, tel)

        def restart():
            times["kill"] = time.monotonic()
            first.proc.kill()
            first.proc.wait(5)
            second.start()
            times["start"] = time.monotonic()

        res = run_loop_with_action(loop, link, at_step=int(2.5 * RATE_HZ), action=restart)
    finally:
        first.stop()
        second.stop()
    enter, leave, reason = _fault_episode(res, times["kill"])
    assert reason == "no state for 100 ms"
    assert STATE_TIMEOUT_S - 1 / RATE_HZ <= enter - times["kill"] <= STATE_TIMEOUT_S + MARGIN_S
    assert tel.kinds().count("plant_restart") == 1 and loop.plant_restarts == 1
    assert 0 < leave - times["start"] <= 2.5
    assert np.all(np.diff(res.log.t) > 0)
    assert res.log.t[-1] > 7.5  # the run went on to its end
    assert not loop.failsafe.active
    assert _tracking_tail(res) < 0.05


def test_companion_restarted_mid_run_plant_failsafe_then_new_companion_takes_over(tmp_path: Path):
    """A companion runs 3 s and exits; 0.5 s later a new one (new link, new UDP port) runs 4 s; the plant runs on.

    Bounds: the plant's actuator failsafe engaged exactly once during the gap
    (its log: ``no command for 100 ms: actuator failsafe``, then ``actuator
    failsafe cleared``); the plant learned the new companion's address (its
    log names it); the new companion entered no failsafe of its own and, from
    the plant's time at which it joined, tracks its nominal model within
    0.05 rad at the end.
    """
    log_path = tmp_path / "plant.log"
    opts = PlantOptions(vehicle="quadrotor", lockstep=False, extra=["--log-level", "INFO"])
    with PlantProcess(opts, log_path=str(log_path)) as plant:
        loop_a, link_a, _ = _make_loop(plant.connection, 3.0)
        res_a = run_loop_with_action(loop_a, link_a)
        time.sleep(0.5)
        loop_b, link_b, _ = _make_loop(plant.connection, 4.0)
        port_b = link_b.local_address()[1]
        res_b = run_loop_with_action(loop_b, link_b)
    text = log_path.read_text()
    assert _enters(res_a) == [] and _enters(res_b) == []
    assert text.count("actuator failsafe cleared") == 1, text
    assert text.count("no command for 100 ms: actuator failsafe") == 1, text
    assert f"companion at ('127.0.0.1', {port_b})" in text, text
    assert res_b.log.t[-1] > 3.5
    assert _tracking_tail(res_b) < 0.05
