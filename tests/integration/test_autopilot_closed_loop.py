"""Acceptance: the companion on ``udpin`` against emulated autopilots (``ffb-sitl --autopilot``).

The emulated firmware streams only at its low default rates until asked, applies
actuator commands only on its own route and only while armed, and acknowledges
commands as the firmware does. Loops are lockstep or a few seconds of real time.
"""

from __future__ import annotations

import logging
import signal
import subprocess
import threading
import time

import numpy as np
import pytest
from autopilot_helpers import (
    autopilot_link,
    emulated_autopilot,
    ffb_command,
    plant_thread,
)
from closed_loop_helpers import run_closed_loop

from companion.runtime.config import FailsafeConfig, LoopConfig
from companion.runtime.controller import build_law
from companion.runtime.link import LinkError, MavlinkLink
from companion.runtime.loop import Loop
from companion.runtime.plant_process import free_udp_port
from companion.runtime.run import CompanionRun
from companion.trajectories import DEFAULT_START, SquareWaves, make_trajectory
from mavlink_defs import connect

pytestmark = pytest.mark.timeout(120)


def test_udpin_lockstep_loop_against_emulated_ardupilot_tracks_as_against_the_plant():
    port = free_udp_port()
    cfg = LoopConfig(
        vehicle="quadrotor", duration_s=8.0, lockstep=True,
        failsafe=FailsafeConfig(state_timeout_s=2.0),
    )  # fmt: skip
    with emulated_autopilot(port, "ardupilot-4.6", "--lockstep", "--pilot-arm-s", "0.3"):
        res = CompanionRun(cfg, autopilot_link(port), SquareWaves()).run()
    ref = run_closed_loop("quadrotor", "ffb", 8.0)
    for name in ("pitch", "roll"):
        got = res.summary["channels"][name]["overshoot_pct"]
        want = ref.summary["channels"][name]["overshoot_pct"]
        assert abs(got - want) <= 0.5, (name, got, want)
        assert res.summary["channels"][name]["rms_error"] == pytest.approx(
            ref.summary["channels"][name]["rms_error"], rel=0.02
        )
    assert res.summary["failsafe_events"] == 0


@pytest.mark.slow
def test_a_rebooted_autopilot_gets_the_streams_again_and_the_loop_recovers():
    port = free_udp_port()
    cfg = LoopConfig(
        vehicle="quadrotor", duration_s=None, lost_link_abort_s=20.0,
        failsafe=FailsafeConfig(state_timeout_s=0.3),
    )  # fmt: skip
    law, _ = build_law("quadrotor", "ffb", cfg.dt)
    link = MavlinkLink(autopilot_link(port))
    link.open()
    stop = threading.Event()
    loop = Loop(cfg, link, law, SquareWaves(), stop_event=stop)
    args = ("--pilot-arm-s", "0")
    first = emulated_autopilot(port, "ardupilot-4.6", *args)
    first.__enter__()
    restarted: list[float] = []

    def reboot():
        t_end = time.monotonic() + 30
        while loop.steps < 700 and time.monotonic() < t_end:  # 2.8 s at 250 Hz
            time.sleep(0.01)
        first.__exit__(None, None, None)
        time.sleep(2 * cfg.failsafe.state_timeout_s)  # an outage longer than the state timeout
        second = emulated_autopilot(port, "ardupilot-4.6", *args)
        second.__enter__()
        restarted.append(loop.steps)
        holder.append(second)
        # however long the restart takes on a loaded machine: run 2.5 s past the recovery
        while time.monotonic() < t_end and not (
            link.session.reboots and link.session.stream_requests >= 2 and not loop.failsafe.active
        ):
            time.sleep(0.01)
        time.sleep(2.5)
        stop.set()

    holder: list = []
    th = threading.Thread(target=reboot, daemon=True)
    th.start()
    try:
        res = loop.run()
    finally:
        th.join(30)
        for cm in holder:
            cm.__exit__(None, None, None)
        link.close()
    s = link.session
    assert s.reboots >= 1 and s.stream_requests >= 2
    assert loop.plant_restarts == 1
    fs = res.log.extra["failsafe"]
    assert fs[-125:].sum() == 0  # the last half second runs nominal on the rebooted vehicle
    after = res.log.t > res.log.t[-1] - 1.0
    # the streams were asked for again: far above the 4 Hz default (250 Hz on an idle machine;
    # a loaded one drops frames, counted as deadline misses)
    assert after.sum() >= 100
    assert res.summary["failsafe_events"] >= 1  # the outage itself


def test_a_rebooted_autopilot_re_engages_the_trirotor_as_at_its_first_start():
    """The tri-rotor on the autopilot profile (no actuator states in its frames) across a
    reboot of the emulated ArduPilot: the rebooted vehicle streams its attitude before its
    position, and the companion must not pair that attitude with the position of the old
    boot, nor keep the old flight's actuator estimate. In lockstep with no noise the
    re-engaged flight then repeats the first start exactly (before: the controller restarted
    on the old position, about 1 m away, and tilted the vehicle past 1 rad within 2 s)."""
    port = free_udp_port()
    cfg = LoopConfig(
        vehicle="trirotor", duration_s=None, lockstep=True, record=True,
        actuator_source="estimate", lost_link_abort_s=30.0, first_state_timeout_s=60.0,
        failsafe=FailsafeConfig(state_timeout_s=0.3),
    )  # fmt: skip
    law, _ = build_law("trirotor", "ffb", cfg.dt, actuator_source="estimate")
    link = MavlinkLink(autopilot_link(port, require_position=True))
    link.open()
    stop = threading.Event()
    loop = Loop(cfg, link, law, make_trajectory("helix", "trirotor"), stop_event=stop)
    args = (
        "--lockstep", "--pilot-arm-s", "0", "--initial-position", ",".join(map(str, DEFAULT_START)),
    )  # fmt: skip
    first = emulated_autopilot(port, "ardupilot-4.6", *args, vehicle="trirotor")
    first.__enter__()
    holder: list = []
    steps_each = 1000  # 4 s at 250 Hz: the helix is then about 1 m from its start

    def reboot() -> None:
        t_end = time.monotonic() + 90
        while loop.steps < steps_each and time.monotonic() < t_end:
            time.sleep(0.01)
        first.__exit__(None, None, None)
        time.sleep(1.0)  # an outage longer than the state timeout
        second = emulated_autopilot(port, "ardupilot-4.6", *args, vehicle="trirotor")
        holder.append(second)
        second.__enter__()
        while loop.plant_restarts < 1 and time.monotonic() < t_end:
            time.sleep(0.01)
        steps_then = loop.steps
        while loop.steps < steps_then + steps_each and time.monotonic() < t_end:
            time.sleep(0.01)
        stop.set()

    th = threading.Thread(target=reboot, daemon=True)
    th.start()
    try:
        res = loop.run()
    finally:
        stop.set()
        th.join(30)
        for cm in holder:
            cm.__exit__(None, None, None)
        link.close()
    log = res.log
    assert loop.plant_restarts == 1 and res.summary["engagements"] == 2
    k = int(np.flatnonzero(np.diff(log.t) > 0.25)[-1]) + 1  # the re-engagement's first step
    n = min(len(log.t) - k, k)  # the steps of both engagements compared
    assert n >= steps_each - 1, (k, len(log.t))
    pos = [log.channels.index(c) for c in ("x", "y", "z")]
    np.testing.assert_allclose(log.output[k][pos], DEFAULT_START, atol=1e-3)
    tilt = float(np.max(np.abs(log.output[k:][:, [log.channels.index("roll"),
                                                   log.channels.index("pitch")]])))  # fmt: skip
    assert tilt < 0.05, f"tilt {tilt:.3f} rad after the reboot"
    assert not np.any(log.extra["failsafe"][k:]), "in failsafe after the re-engagement"
    replay = float(np.max(np.abs(log.output[k : k + n] - log.output[:n])))
    assert replay < 1e-6, f"the re-engaged flight differs from the first by {replay:.2e}"
    assert link.counters.positions_unpaired >= 1  # the old boot's position was not paired


def test_a_disarmed_vehicle_gets_no_actuator_commands():
    port = free_udp_port()
    cfg = LoopConfig(vehicle="quadrotor", duration_s=5.0)
    law, _ = build_law("quadrotor", "ffb", cfg.dt)
    stop = threading.Event()
    with plant_thread(port, "ardupilot-4.6", pilot_arm_s=None) as plant:
        link = MavlinkLink(autopilot_link(port, bench=False))
        link.open()
        loop = Loop(cfg, link, law, SquareWaves(), stop_event=stop)
        threading.Timer(2.0, stop.set).start()
        try:
            res = loop.run()  # stopped while waiting for arming: a summary of no steps
            assert res.summary["ended"] == "signal" and res.summary["loop"]["steps"] == 0
        finally:
            link.close()
        ap = plant.autopilot
        assert link.session.heard and not link.session.armed
        assert ap.requests  # the streams were asked for
        assert plant.applied == [] and ap.commands_ignored == 0  # nothing arrived at all
        assert plant.counters.accepted == 0


def test_sigterm_sends_the_safe_output_before_the_plant_timeout_and_releases_the_outputs():
    port = free_udp_port()
    with plant_thread(port, "ardupilot-4.6", pilot_arm_s=0.0) as plant:
        proc = subprocess.Popen(
            ffb_command() + [
                "companion", "--vehicle", "quadrotor", "--profile", "autopilot",
                "--output", "ardupilot_lua", "--mavlink", f"udpin:127.0.0.1:{port}",
                "--no-telemetry",
            ],
            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
        )  # fmt: skip
        t_end = time.monotonic() + 40
        while len(plant.applied) < 300 and time.monotonic() < t_end:
            time.sleep(0.05)
        assert len(plant.applied) >= 300, "the companion never flew the emulated vehicle"
        rejected_before = plant.counters.rejected
        proc.send_signal(signal.SIGTERM)
        out, _ = proc.communicate(timeout=20)
        time.sleep(0.2)
        assert proc.returncode == 0, out
        applied = list(plant.applied)
    (t_last, last), (t_prev, _) = applied[-1], applied[-2]
    assert last == (0.0, 0.0, 0.0, 0.0)  # the trainer's safe output: 0 V
    assert t_last - t_prev < 0.1  # before the plant's 100 ms command timeout
    assert plant.counters.rejected == rejected_before + 1  # the release (all NaN) after it
    assert "stop: safe output sent" in out


def test_check_reports_the_autopilot_version_rates_and_arming_and_exits_0():
    port = free_udp_port()
    with emulated_autopilot(port, "px4-1.15"):
        proc = subprocess.run(
            ffb_command() + [
                "companion", "--vehicle", "quadrotor", "--profile", "autopilot",
                "--mavlink", f"udpin:127.0.0.1:{port}", "--check", "--no-telemetry",
            ],
            capture_output=True, text=True, timeout=60,
        )  # fmt: skip
    out = proc.stdout
    assert proc.returncode == 0, out + proc.stderr
    assert "autopilot: PX4 1.15.4 (MAV_TYPE_QUADROTOR)" in out and "version: 1.15.4" in out
    assert "armed: no" in out and "mode: AUTO.HOLD" in out  # Hold (AUTO LOITER), as PX4 >= 1.14
    rate = float(out.split("stream ATTITUDE: ")[1].split(" Hz")[0])
    assert 200 <= rate <= 260  # asked for 250 Hz (default 100 Hz)
    assert "IGNORED by this firmware" in out and "20837" in out


def test_px4_1_15_with_set_actuator_control_target_is_refused_unless_forced(caplog):
    port = free_udp_port()
    cfg = LoopConfig(vehicle="quadrotor", duration_s=3.0, first_state_timeout_s=20.0)
    with plant_thread(port, "px4-1.15", pilot_arm_s=0.0) as plant:
        with pytest.raises(LinkError, match="PX4 1.15 ignores SET_ACTUATOR_CONTROL_TARGET"):
            CompanionRun(
                cfg, autopilot_link(port, output="set_actuator_control_target"), SquareWaves()
            ).run()
        assert plant.applied == []
    port = free_udp_port()
    stop = threading.Event()
    with plant_thread(port, "px4-1.15", pilot_arm_s=0.0) as plant:

        def stop_when_ignored():  # the design can take seconds on a loaded machine
            t_end = time.monotonic() + 40
            while plant.autopilot.commands_ignored <= 100 and time.monotonic() < t_end:
                time.sleep(0.05)
            stop.set()

        threading.Thread(target=stop_when_ignored, daemon=True).start()
        with caplog.at_level(logging.WARNING):
            link_cfg = autopilot_link(port, output="set_actuator_control_target", force_output=True)
            res = CompanionRun(cfg, link_cfg, SquareWaves()).run(stop_event=stop)
        assert res.summary["ended"] == "signal" and res.summary["loop"]["steps"] == 0  # no OFFBOARD
        assert "sending anyway (--force-output)" in caplog.text
        # armed: the setpoint stream went out and the firmware ignored every command
        assert plant.applied == [] and plant.autopilot.commands_ignored > 100


def test_px4_1_13_offboard_order_setpoints_first_then_offboard_then_the_trajectory():
    port = free_udp_port()
    # a 0.5 s state timeout: a busy machine descheduling the plant must not count as a failsafe
    cfg = LoopConfig(
        vehicle="quadrotor", duration_s=2.0, failsafe=FailsafeConfig(state_timeout_s=0.5)
    )
    with plant_thread(port, "px4-1.13", pilot_arm_s=0.2) as plant:
        res = CompanionRun(
            cfg, autopilot_link(port, output="set_actuator_control_target"), SquareWaves()
        ).run()
        ap = plant.autopilot
        assert ap.offboard  # entered once the setpoint stream arrived, and kept
        assert ap.commands_ignored >= 1  # the safe-output stream before OFFBOARD
    assert res.summary["failsafe_events"] == 0, [e.reason for e in res.events]
    assert np.isfinite(res.log.output).all() and res.log.t[-1] >= 1.9


def test_unanswered_commands_are_retried_with_backoff_then_reported():
    """A vehicle that sends HEARTBEAT but never acknowledges: four attempts, then given up."""
    port = free_udp_port()
    vehicle = connect(f"udpout:127.0.0.1:{port}", 1, 1)
    link = MavlinkLink(autopilot_link(port, output="ardupilot_lua"))
    link.open()
    seen: list[tuple[float, int, int]] = []
    events = []
    try:
        t0 = time.monotonic()
        next_hb = 0.0
        while time.monotonic() - t0 < 5.0:
            now = time.monotonic()
            if now >= next_hb:
                next_hb = now + 0.5
                vehicle.mav.heartbeat_send(2, 3, 0, 0, 3)
            link.heartbeat_if_due(now)
            link.poll(0.01)
            events += link.take_link_events()
            while (m := vehicle.recv_match(type="COMMAND_LONG", blocking=False)) is not None:
                if m.command == 511 and int(m.param1) == 30:
                    seen.append((time.monotonic() - t0, m.confirmation, m.command))
    finally:
        link.close()
        vehicle.close()
    # confirmation counts the resends; after the give-up a stall re-request starts over
    assert [c for _, c, _ in seen][:5] == [0, 1, 2, 3, 0]
    gaps = np.diff([t for t, _, _ in seen[:4]])
    # ack timeout 0.5 s + backoff 0.25, 0.5, 1 s: gaps of 0.75, 1.0, 1.5 s
    np.testing.assert_allclose(gaps, [0.75, 1.0, 1.5], atol=0.15)
    failed = [e for e in events if e.kind == "command_failed" and "ATTITUDE" in e.detail]
    assert failed and "after 4 attempts" in failed[0].detail
    assert "no COMMAND_ACK" in failed[0].detail


class _Events:
    """A telemetry stand-in keeping the ``events`` topic."""

    def __init__(self) -> None:
        self.events: list[dict] = []

    def publish(self, topic, plant_time_s, **fields):
        if topic == "events":
            self.events.append(fields)

    def serve_design(self, summary):
        pass

    def close(self):
        pass


def test_a_refused_actuator_route_is_reported_as_having_no_effect():
    port = free_udp_port()
    cfg = LoopConfig(vehicle="quadrotor", duration_s=2.0)
    tel = _Events()
    with plant_thread(port, "ardupilot-4.6", pilot_arm_s=0.0) as plant:
        link_cfg = autopilot_link(port, output="do_set_actuator", force_output=True)
        res = CompanionRun(cfg, link_cfg, SquareWaves(), telemetry=tel).run()
        assert plant.applied == []  # ArduPilot does not implement MAV_CMD_DO_SET_ACTUATOR
    assert res.summary["loop"]["steps"] > 100
    refused = [e for e in tel.events if e["kind"] == "route_refused"]
    assert len(refused) == 1  # said once, not at the loop rate
    assert refused[0]["detail"] == (
        "MAV_CMD_DO_SET_ACTUATOR refused with MAV_RESULT_UNSUPPORTED: the commands have no effect"
    )


@pytest.mark.slow
def test_trirotor_lockstep_against_emulated_ardupilot_tracks_as_against_the_plant():
    """No FFB_ACTUATOR_STATE from a firmware: both runs use the companion's actuator estimate."""
    port = free_udp_port()
    cfg = LoopConfig(
        vehicle="trirotor", duration_s=4.0, lockstep=True, actuator_source="estimate",
        failsafe=FailsafeConfig(state_timeout_s=2.0),
    )  # fmt: skip
    start = ",".join(map(str, DEFAULT_START))
    with emulated_autopilot(
        port, "ardupilot-4.6", "--lockstep", "--pilot-arm-s", "0.3",
        "--initial-position", start, vehicle="trirotor",
    ):  # fmt: skip
        link_cfg = autopilot_link(port, require_position=True)
        res = CompanionRun(cfg, link_cfg, make_trajectory("helix", "trirotor")).run()
    ref = run_closed_loop("trirotor", "ffb", 4.0, actuator_source="estimate")
    for name in ("x", "y", "z", "roll", "pitch", "yaw"):
        got = res.summary["channels"][name]["rms_error"]
        want = ref.summary["channels"][name]["rms_error"]
        assert got == pytest.approx(want, rel=0.01, abs=1e-4), (name, got, want)
    assert res.summary["failsafe_events"] == 0
