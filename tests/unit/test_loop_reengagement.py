"""The loop's re-engagement after a restarted vehicle, over a scripted link (no sockets).

A scripted autopilot link hands the loop frames in lockstep (the failsafe's clock is plant
time, so nothing here depends on the machine's speed): 2 s of flight, then the vehicle's
time starts again at 0 (a rebooted autopilot) while it is disarmed for 0.4 s, then armed.
The loop must run no control step and send nothing while the restarted vehicle is not
engaged, then start the trajectory again at t = 0; a ramp reference tells t = 0 from any
later time. The session's own part (a reboot disarms until the next HEARTBEAT) is checked
on :class:`AutopilotSession` directly.
"""

from __future__ import annotations

import numpy as np
from pymavlink import mavutil

from companion.runtime.autopilot_session import AutopilotSession
from companion.runtime.config import FailsafeConfig, LinkConfig, LoopConfig
from companion.runtime.controller import build_law
from companion.runtime.link import LinkCounters, StateFrame
from companion.runtime.loop import Loop
from companion.trajectories.template import TRAINER_CHANNELS, Step
from mavlink_defs import load_dialect

D = load_dialect()
M = mavutil.mavlink
PERIOD_US = 4000  # 250 Hz


class Ramp:
    """Roll reference ``0.01 + 0.02 t`` rad (pitch, yaw 0): its value gives the time it was asked at."""

    channels = TRAINER_CHANNELS

    def reference(self, t: float) -> np.ndarray:
        return np.array([0.01 + 0.02 * t, 0.0, 0.0])

    def steps(self, duration: float) -> list[Step]:
        return []


class ScriptedLink:
    """The link interface the loop uses, fed from a script of ``(time_usec, engaged)`` frames."""

    def __init__(self, script: list[tuple[int, bool]]) -> None:
        self.cfg = LinkConfig(
            connection="udpout:127.0.0.1:9",
            profile="autopilot",
            output="set_actuator_control_target",
        )
        self.counters = LinkCounters()
        self.signing = None
        self.vehicle_heard = True
        self.script = list(script)
        self.engaged = script[0][1]
        self.sent: list[tuple[int, np.ndarray]] = []  # (time_usec answered, normalised)

    @property
    def may_send_actuators(self) -> bool:
        return self.engaged

    def poll(self, timeout: float, clock) -> list[StateFrame]:
        if not self.script:
            raise KeyboardInterrupt  # the script is over: stop the run
        t_us, self.engaged = self.script.pop(0)
        z = np.zeros(3)
        return [StateFrame(t_us, z.copy(), z.copy(), z.copy(), z.copy(), None, clock())]

    def send_actuators(self, normalised: np.ndarray, time_usec: int) -> None:
        if self.may_send_actuators:
            self.sent.append((time_usec, np.array(normalised, dtype=float)))

    def waiting_for(self) -> str:
        return "" if self.engaged else "waiting for the vehicle to be armed"

    def request_streams(self, rate_hz: float) -> None:
        pass

    def heartbeat_if_due(self, now: float) -> None:
        pass

    def take_link_events(self) -> list:
        return []

    def take_vehicle_reports(self):
        return None, []

    def route_refusal(self) -> None:
        return None

    def rejection_events(self, now: float, min_interval_s: float = 1.0) -> list:
        return []

    def statustext(self, text: str, severity: int = 4) -> None:
        pass

    def release_outputs(self, time_usec: int) -> None:
        pass


def test_a_rebooted_autopilot_is_re_engaged_only_once_armed_with_the_trajectory_at_zero():
    first = [(k * PERIOD_US, True) for k in range(500)]  # 2 s flown
    disarmed = [(k * PERIOD_US, False) for k in range(100)]  # rebooted: time from 0, disarmed
    armed = [(k * PERIOD_US, True) for k in range(100, 350)]  # armed again: 1 s
    link = ScriptedLink(first + disarmed + armed)
    cfg = LoopConfig(
        vehicle="quadrotor",
        duration_s=None,
        lockstep=True,
        record=True,
        failsafe=FailsafeConfig(state_timeout_s=0.1),
    )
    law, _ = build_law("quadrotor", "ffb", cfg.dt)
    loop = Loop(cfg, link, law, Ramp())
    engaged_at: list[float] = []
    stats_engage = loop.stats.engage
    loop.stats.engage = lambda t0: (engaged_at.append(t0), stats_engage(t0))[-1]
    res = loop.run()
    assert res.summary["ended"] == "signal"
    assert loop.plant_restarts == 1 and loop.engagements == 2
    assert res.summary["engagements"] == 2 and res.summary["plant_restarts"] == 1
    # a control step for every engaged frame, none for the 100 disarmed ones
    assert res.summary["loop"]["steps"] == 500 + 250
    # nothing sent to the disarmed vehicle; the answers after it are to the armed frames,
    # then the stop's safe output (stamped with the last frame)
    answered = [t for t, _ in link.sent]
    assert answered[:500] == [t for t, _ in first]
    assert answered[500:] == [t for t, _ in armed] + [armed[-1][0]]
    log = res.log
    assert log is not None and np.all(np.diff(log.t) > 0)
    roll = log.channels.index("roll")
    # the first engagement's reference runs from t = 0 ...
    assert log.reference[0, roll] == Ramp().reference(0.0)[0]
    assert log.reference[499, roll] == Ramp().reference(499 * PERIOD_US / 1e6)[0]
    # ... and so does the second's, from the first armed frame on
    for j in range(250):
        assert abs(log.reference[500 + j, roll] - Ramp().reference(j * PERIOD_US / 1e6)[0]) < 1e-12
    # the run's time went on: the second engagement starts after the first ended, and the
    # run's statistics were told (their step windows and settling time start again there)
    assert log.t[500] > log.t[499]
    assert engaged_at == [log.t[500]]
    # the failsafe was never needed: frames kept coming; none is left active
    assert res.summary["failsafe_events"] == res.summary["failsafe_exits"]
    assert not loop.failsafe.active
    assert np.all(np.isfinite(np.array([u for _, u in link.sent])))


def _hb(armed: bool, custom_mode: int = 6 << 16):
    base = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (M.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0)
    return D.MAVLink_heartbeat_message(2, M.MAV_AUTOPILOT_PX4, base, custom_mode, 3, 3)


def test_a_reboot_seen_in_the_attitude_time_disarms_the_session_until_the_next_heartbeat():
    s = AutopilotSession(lambda *a: None, 250.0)
    s.on_message(_hb(armed=True), 0.0)
    sw = D.MAVLink_autopilot_version_message(
        0, (1 << 24) | (13 << 16) | (3 << 8) | 255, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0, 0
    )
    s.on_message(sw, 0.1)
    s.on_message(D.MAVLink_attitude_message(5000, 0, 0, 0, 0, 0, 0), 0.2)
    assert s.engaged
    s.on_message(D.MAVLink_attitude_message(100, 0, 0, 0, 0, 0, 0), 0.3)  # back 4.9 s: rebooted
    assert s.reboots == 1
    assert not s.engaged and not s.may_send_actuators  # a rebooted vehicle is disarmed
    s.on_message(_hb(armed=True), 0.9)  # its HEARTBEAT says armed (in OFFBOARD) again
    assert s.engaged
