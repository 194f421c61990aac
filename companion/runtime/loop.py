"""The companion's closed loop: link in, failsafe, control step, link out, telemetry.

Timing model:

* **Lockstep** (``LoopConfig.lockstep``): the plant waits for each answer; every
  state frame is answered in order, echoing its ``time_usec``. The run is a
  pure function of the options (deterministic): the failsafe's clock (state
  timeout, safe-output schedule) is plant time, so a gap in the frames' stamps
  longer than the timeout enters it on the frame after the gap, and a slow
  machine (which slows the plant's clock too) changes nothing.
* **Real time**: the companion keeps its own monotonic clock. It steps once per
  fresh state frame, always on the newest (older frames still queued are
  dropped and counted as deadline misses), so the state-to-actuator latency is
  one control step, not a sampling period. A step that ends more than one loop
  period after its state arrived is also a deadline miss. Heartbeat, state
  timeout and the failsafe output (sent at the loop rate while no state
  arrives) run on the same clock.

The trajectory runs on plant time (``time_usec`` of the frames, relative to the
first frame), so lockstep and real-time runs follow the same reference.
Telemetry is published after each step (decimation is the bus's job).

Engagements: a run starts its trajectory at t = 0 once the first state has come
and the vehicle is ready (:attr:`MavlinkLink.engaged`: always on the sitl
profile; an autopilot armed and in its mode). A restarted plant or autopilot
(its time going back, :meth:`Loop._plant_restart`) is a new engagement by the
same rule: the loop waits for the restarted vehicle's state and readiness, then
restarts the controller from that state and the trajectory at t = 0. The run's
own time (summary, duration, telemetry stamps) goes on across engagements.
"""

from __future__ import annotations

import gc
import logging
import math
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, NamedTuple, Protocol

import numpy as np

from companion.runlog import RunLog, RunLogBuilder, Sample
from companion.runtime.config import LoopConfig
from companion.runtime.failsafe import USABLE, Failsafe, FailsafeCause, Transition
from companion.runtime.link import LinkError, MavlinkLink, StateFrame
from companion.runtime.px4_zenoh import Px4ZenohLink
from companion.runtime.script_watch import REPORT_NAME as SCRIPT_REPORT_NAME
from companion.runtime.script_watch import ScriptWatch
from companion.runtime.summary import RunStatistics, summarize
from companion.telemetry.bus import NullTelemetry
from companion.trajectories.template import Trajectory
from companion.vehicles.law_template import ControlLaw, ControlLawError, StepResult

_log = logging.getLogger(__name__)

#: A plant time stepping back by more than this (s) is a restarted plant (see ``Loop._plant_restart``).
RESTART_BACKSTEP_S = 0.25
#: While state flows but the vehicle is not armed or not in its mode: say why every this many s.
WAITING_REPORT_S = 5.0
#: A gap between two frames counts as ``floor(gap / dt + CATCH_UP_SLACK)`` control periods
#: (``Loop._catch_up``): a gap shorter than 1.75 periods is one, so the jitter of the time
#: stamps (an autopilot's are whole milliseconds: a quarter period at 250 Hz) makes no
#: skipped period, and a lost frame's gap (two periods) makes one.
CATCH_UP_SLACK = 0.25

#: On the ArduPilot Lua route: how often (s) the script's liveness is checked when the vehicle
#: says nothing (:class:`~companion.runtime.script_watch.ScriptWatch`).
SCRIPT_CHECK_S = 0.25

#: The failsafe transitions a run keeps for its result (the oldest are dropped beyond this).
MAX_EVENTS = 10_000


#: How a run can end (the summary's ``ended``): its ``--duration`` of plant time flown (or the
#: real-time run's wall-time guard), a stop request (SIGINT, SIGTERM, a stop event), the link
#: lost (no state for ``lost_link_abort_s``, or no first state within
#: ``first_state_timeout_s``), the output route refused before anything was sent, or an
#: exception inside the run.
ENDINGS = ("duration", "signal", "link_lost", "refused", "error")
_RESULT_ATTRIBUTE = "run_result"


class LinkLost(LinkError):
    """No state: none within the first-state timeout, or none for ``lost_link_abort_s``."""


class RouteRefused(LinkError):
    """The identified firmware ignores the chosen output route: the run stops before sending."""


class StopRequest(threading.Event):
    """A stop event that says who asked (``reason``, e.g. ``SIGTERM``): the summary's reason."""

    def __init__(self) -> None:
        super().__init__()
        self.reason = ""

    def request(self, reason: str) -> None:
        """Ask the run to stop, for ``reason`` (the first reason given is kept)."""
        if not self.is_set():
            self.reason = reason
        self.set()


class SummarySink(Protocol):
    """Where the loop hands its summary so far during a run (see
    :class:`companion.runtime.summary_file.PeriodicSummaryWriter`)."""

    def due(self, now: float) -> bool:
        """Whether a summary is wanted at ``now`` (the loop's monotonic s)."""
        ...

    def offer(self, summary: dict[str, Any]) -> None:
        """Take the summary so far (the loop does not touch it afterwards)."""
        ...


@dataclass
class RunResult:
    """What a run returns: the summary, the streamed statistics, optionally the time series.

    ``log``, ``step_us`` and ``latency_us`` hold every sample only when the run
    was asked to record (``LoopConfig.record``); otherwise ``log`` is ``None``
    and the arrays are empty, and ``stats`` (bounded memory) has the figures.
    """

    summary: dict[str, Any]
    log: RunLog | None
    step_us: np.ndarray
    latency_us: np.ndarray
    events: list[Transition]
    counters: dict[str, int]
    stats: RunStatistics | None = None
    summary_error: str | None = None
    """Why the summary could not be written to its file, if it could not."""


def result_of(exc: BaseException) -> RunResult | None:
    """The result of the run that ``exc`` ended (:meth:`Loop.run`), or ``None`` if it ended none."""
    result = getattr(exc, _RESULT_ATTRIBUTE, None)
    return result if isinstance(result, RunResult) else None


class _Output(NamedTuple):
    """What goes to the actuators this step: physical units, normalised, clamped flags."""

    command: np.ndarray
    normalised: np.ndarray
    saturated: np.ndarray


class _Timing(NamedTuple):
    """One step's timing, us: compute cost, state-to-command latency, time since the last step."""

    step_us: float
    latency_us: float
    period_us: float


class Loop:
    """One closed-loop run of ``law`` along ``trajectory`` over ``link``.

    Constructing it collects and freezes the garbage collector's heap (the
    design's and the set-up's objects never need scanning again: shorter
    collector pauses in the loop); build it before the link sends its first
    HEARTBEAT, so that no collection pause falls after the plant heard us.
    :meth:`run` unfreezes it at its end, so a process that flies run after run
    (a campaign worker) can still collect what each run leaves behind.
    """

    def __init__(
        self,
        cfg: LoopConfig,
        link: MavlinkLink | Px4ZenohLink,
        law: ControlLaw,
        trajectory: Trajectory,
        telemetry=None,
        stop_event: threading.Event | None = None,
        clock=time.monotonic,
        label: str = "nominal",
        summary_sink: SummarySink | None = None,
    ) -> None:
        if tuple(trajectory.channels) != tuple(law.channels):
            raise ValueError(
                f"trajectory channels {trajectory.channels} do not match the vehicle's {law.channels}"
            )
        self.cfg = cfg
        self.link = link
        self.law = law
        self.traj = trajectory
        # tracking is measured against the trajectory itself; a preview reference feeds r != r_d
        self._desired = getattr(trajectory, "desired", None)
        self.tel = telemetry if telemetry is not None else NullTelemetry()
        # telemetry off (``--no-telemetry``, campaigns): the per-step topics are not even built
        self._telemetry_on = getattr(self.tel, "enabled", True)
        # per run, not per step: the lists every step's messages carry, and whether the bus
        # says which messages it would decimate (the ``loop`` topic's fields are built only then)
        self._tel_channels = list(law.channels)
        self._tel_names = list(law.actuator_names)
        self._tel_wants = getattr(self.tel, "wants", None)
        self.stop_event = stop_event or threading.Event()
        self.clock = clock
        self.label = label
        self.summary_sink = summary_sink
        self.failsafe = Failsafe(cfg.failsafe, law.profile)
        #: on the ArduPilot Lua route: whether the script that applies the commands still runs
        self.script_watch = ScriptWatch() if link.cfg.output == "ardupilot_lua" else None
        self._script_checked_at = -np.inf
        p, m = len(law.channels), len(law.actuator_names)
        limits = np.column_stack([law.lower, law.upper])
        self.stats = RunStatistics(law.channels, limits, trajectory.steps, settle_s=cfg.settle_s)
        self.series = RunLogBuilder(p, m) if cfg.record else None
        self._no_nominal = np.full(p, np.nan)
        self._no_actuator_state = np.full(m, np.nan)
        self.events: deque[Transition] = deque(maxlen=MAX_EVENTS)
        self.saturated_steps = 0
        self.saturation_episodes = 0  # unsaturated -> saturated transitions
        self._saturated_before = False
        self._saturation_unreported = False  # an episode began since the last saturation event
        self._saturation_event_at = -np.inf
        self.deadline_misses = 0
        self.steps = 0
        self._t0_us: int | None = None
        self._last_us = -1
        self._last_cmd_norm: np.ndarray | None = None
        self._last_step_start: float | None = None
        self._last_safe_send = -np.inf
        self._last_frame_wall: float | None = None
        self._last_ctrl_us: int | None = None
        #: law steps run for skipped control periods (:meth:`_catch_up`), and their bound per gap
        self.catch_up_steps = 0
        self._max_catch_up = max(1, math.ceil(cfg.failsafe.state_timeout_s / cfg.dt))
        self.plant_restarts = 0
        #: engagements so far: the first start and one per restarted plant that was re-engaged
        self.engagements = 0
        #: run time (s) at which the current engagement's trajectory started (its t = 0)
        self._trajectory_t0 = 0.0
        #: a restarted plant was seen and is not engaged yet (no control step until it is)
        self._awaiting_engagement = False
        self._waiting_said_at = -np.inf
        #: a step back of plant time beyond this (us) is a restarted plant (:meth:`_plant_restart`)
        self._restart_back_us = 1e6 * max(RESTART_BACKSTEP_S, cfg.dt)
        self._warm_lockstep_way()
        #: the lockstep way's compiled answer for this law's family, and its "not counted"
        #: (set by :meth:`_lockstep_way`)
        self._answer: Callable[..., tuple[int, int, int]] | None = None
        self._not_counted = -1
        self._no_rows = np.zeros((0, 1))  # the recording's rows when not recording
        # the objects made so far move out of the collector's sight for the run, so that its
        # collections in flight do not walk them: a real-time loop collects first (no pause
        # of a full collection mid-run, and nothing garbage kept); a lockstep one does not
        # (the plant waits for it, so a pause costs nothing, while a full collection of a
        # campaign worker's heap costs about 80 ms of CPU per run: 136,000 objects, as much
        # as 3,000 frames); what was garbage then is collected after the run
        if not cfg.lockstep:
            gc.collect()
        gc.freeze()

    # -- helpers ----------------------------------------------------------------------------
    def _plant_time(self, frame: StateFrame) -> float:
        assert self._t0_us is not None, "plant time before the first frame"
        return (frame.time_usec - self._t0_us) / 1e6

    def _failsafe_clock(self, now: float, time_usec: int) -> float:
        """The failsafe's clock (its state timeout, the safe output's hover hold and descent):
        plant time (s) of the frame ``time_usec`` in lockstep, so that a run's outcome does
        not depend on the machine's speed; else ``now`` (monotonic s)."""
        if self.cfg.lockstep and self._t0_us is not None and time_usec >= 0:
            return (time_usec - self._t0_us) / 1e6
        return now

    def _event(self, transition: Transition | None, plant_t: float) -> None:
        if transition is None:
            return
        self.events.append(transition)
        kind, reason = transition.kind, transition.reason
        text = f"FFB {kind.replace('failsafe_', 'failsafe ')}: {reason}"
        self.link.statustext(text, severity=4 if kind == "failsafe_enter" else 6)
        self.tel.publish("events", plant_t, kind=kind, detail=reason, count=self.failsafe.entries)

    def _report_timeout(self, transition: Transition | None, plant_t: float) -> None:
        """A state-timeout entry (if any) as a failsafe event and a ``link_lost`` event."""
        if transition is None:
            return
        self._event(transition, plant_t)
        self.tel.publish(
            "events",
            plant_t,
            kind="link_lost",
            detail=transition.reason,
            count=self.failsafe.entries,
        )

    def _resumable(self, frame: StateFrame) -> bool:
        """After a timeout-only failsafe, the plant did not move on (lockstep): keep the controller state."""
        return (
            self.failsafe.cause is FailsafeCause.NO_STATE
            and self._last_ctrl_us is not None
            and frame.time_usec - self._last_ctrl_us <= 1.5e6 * self.cfg.dt
        )

    def _plant_restart(self, frames: list[StateFrame]) -> list[StateFrame]:
        """Detect a restarted plant in ``frames``; return the frames still to consider.

        A plant whose ``time_usec`` goes back by more than :data:`RESTART_BACKSTEP_S`
        (and more than one period) has restarted (a new process, a new simulator
        run, a rebooted autopilot). From its first frame on, the plant clock is
        re-anchored so that the run's time (duration, summary, telemetry stamps)
        continues where it was plus the wall time of the outage, and a
        ``plant_restart`` event goes to telemetry. The restarted vehicle is a new
        engagement (:meth:`_engage`): nothing of the old one is kept (controller
        state, last command), and no control step runs until it is engaged; the
        trajectory then starts again at t = 0. Smaller steps back (reordered or
        delayed datagrams) are old frames and are ignored as before.
        """
        if self._t0_us is None or self._last_us < 0:
            return frames
        back_us = self._restart_back_us
        for i, frame in enumerate(frames):  # noqa: B007 (i slices below)
            if frame.time_usec < self._last_us - back_us:
                break
        else:
            return frames
        frame = frames[i]
        now = self.clock()
        gap = now - self._last_step_start if self._last_step_start is not None else 0.0
        t_cont = (self._last_us - self._t0_us) / 1e6 + self.cfg.dt + max(0.0, gap)
        old_us = self._last_us
        self._t0_us = frame.time_usec - int(round(t_cont * 1e6))
        self._last_us = frame.time_usec - 1
        self._last_ctrl_us = None  # never resume the old controller state
        self._last_cmd_norm = None  # never answer the new plant with the old plant's command
        self._awaiting_engagement = True
        self._waiting_said_at = -np.inf
        self.plant_restarts += 1
        detail = (
            f"plant time went back from {old_us / 1e6:.3f} s to {frame.time_usec / 1e6:.3f} s: "
            f"plant restarted, a new engagement (the trajectory starts again at 0 once the "
            f"vehicle is ready); run time continues at {t_cont:.3f} s"
        )
        _log.warning("%s", detail)
        self.tel.publish(
            "events", t_cont, kind="plant_restart", detail=detail, count=self.plant_restarts
        )
        return frames[i:]

    def _engage(self, frame: StateFrame) -> None:
        """Start an engagement on ``frame``: the controller from this state, the trajectory
        at t = 0 from this frame's run time."""
        self._awaiting_engagement = False
        self.engagements += 1
        self._trajectory_t0 = self._plant_time(frame)  # 0 at the first start
        self.law.reset(frame)
        if self.engagements > 1:
            self.stats.engage(self._trajectory_t0)
            detail = (
                f"engagement {self.engagements}: the restarted vehicle's state taken as the "
                f"start, trajectory at t = 0 from run time {self._trajectory_t0:.3f} s"
            )
            _log.warning("%s", detail)
            self.tel.publish(
                "events", self._trajectory_t0, kind="engaged", detail=detail, count=self.engagements
            )

    def _await_engagement(self, frame: StateFrame, now: float) -> None:
        """A fresh ``frame`` of a restarted vehicle that is not ready yet (autopilot: not armed,
        or not in its mode): no control step, as before a first start. The frame counts as
        fresh state for the failsafe (a valid one leaves a failsafe that was in force: the
        link is back, and the restarted vehicle is waited for as at a first start; an invalid
        one enters it); the safe output is streamed while the vehicle takes commands (PX4's
        offboard order), and why the loop waits is said every :data:`WAITING_REPORT_S`."""
        fs = self.failsafe
        at = self._failsafe_clock(now, frame.time_usec)
        t = self._plant_time(frame)
        reason = fs.validate(frame)
        if reason is None:
            fs.mark_fresh(at)
            self._report_transition(fs.leave(at), t)
        else:
            self._event(fs.enter(at, reason, FailsafeCause.INVALID_STATE), t)
        self._last_us = frame.time_usec
        if now - self._waiting_said_at >= WAITING_REPORT_S:
            self._waiting_said_at = now
            why = self.link.waiting_for() or "waiting for the restarted vehicle"
            _log.warning("%s", why)
            self.tel.publish("events", t, kind="waiting", detail=why, count=self.plant_restarts)
        if self.link.may_send_actuators:
            self.link.send_actuators(self.law.normalise(fs.safe_output(at)), frame.time_usec)
        self._forward_vehicle_reports(t)

    # -- one frame --------------------------------------------------------------------------
    def _process(self, frame: StateFrame, refused: ControlLawError | None = None) -> None:
        """One control step on a fresh ``frame``: each concern is one call, in this order.

        ``refused``: the law's refusal of this frame, when its step was run already (the
        lockstep way, :meth:`_lockstep_frame`): taken as the step's answer."""
        clock = self.clock
        start = clock()
        t = self._plant_time(frame)
        t_traj = t - self._trajectory_t0
        r_fed = self.traj.reference(t_traj)
        r = self._desired(t_traj) if self._desired is not None else r_fed
        res, transition = self._control(frame, r_fed, start, t_traj, refused)
        out = (
            _Output(res.command, res.normalised, res.saturated)
            if res is not None
            else self._output(res, start, frame)
        )
        computed = clock()
        self._send(out, frame)
        sent = clock()
        timing = self._timing(frame.rx_time, start, computed, sent)
        self._count_saturation(out.saturated)
        if transition is not None:
            self._report_transition(transition, t)
        self._accumulate(t, r, frame, res, out, timing)
        self._publish(t, frame, r, res, out, timing, r_fed)

    def _control(
        self,
        frame: StateFrame,
        r: np.ndarray,
        now: float,
        t_traj: float,
        refused: ControlLawError | None = None,
    ) -> tuple[StepResult | None, Transition | None]:
        """Validate ``frame``, step the law on it, move the failsafe.

        ``r`` is the reference at ``t_traj`` (s, trajectory time), the frame's time.
        ``refused``: the law's refusal of this frame, its step run already.
        Returns the law's result (``None``: the safe output is due) and the
        failsafe transition, if any.
        """
        fs = self.failsafe
        at = self._failsafe_clock(now, frame.time_usec)
        if self.cfg.lockstep:
            # plant time only moves with the frames: a gap is seen on the frame after it
            timeout = fs.tick(at)
            if timeout is not None:
                self._report_timeout(timeout, at)
        reason = fs.validate(frame)
        if reason is not None:
            return None, fs.enter(at, reason, FailsafeCause.INVALID_STATE)
        fs.mark_fresh(at)
        reset = fs.active and not self._resumable(frame)
        if self.script_watch is not None and self.script_watch.take_restart():
            reset = True  # the Lua script is back: its outputs went nowhere while it was lost
        if reset:
            self.law.reset(frame)  # restart from this state; the reference resumes through N
        try:
            if not reset:
                self._catch_up(frame, t_traj)
            if refused is not None:
                raise refused
            res = self.law.step(r, frame)
        except ControlLawError as exc:
            reason = f"control law refused: {exc}"
            return None, fs.enter(at, reason, FailsafeCause.CONTROL_FAILED)
        self._last_ctrl_us = frame.time_usec
        return res, fs.leave(at)

    def _catch_up(self, frame: StateFrame, t_traj: float) -> None:
        """Step the law once for each control period ``frame`` comes after the last step's
        frame by more than one (states lost on the link, or dropped by a late real-time
        loop), so that the discrete controller and its nominal model keep the plant's time.

        A gap counts ``floor(gap / dt + CATCH_UP_SLACK)`` periods (:data:`CATCH_UP_SLACK`:
        the time stamps' jitter makes no period of its own). Each skipped period ``k`` is
        stepped on the trajectory's reference at its time and on ``frame`` (the newest
        state: the skipped ones never came); its command is not sent (the vehicle held the
        last one). At most the failsafe's state timeout of periods is caught up: a longer
        gap has entered the failsafe, which restarts the law from the state. A law refusal
        propagates as on the real step.
        """
        if self._last_ctrl_us is None:
            return
        dt = self.cfg.dt
        periods = self._periods_since_last_step(frame.time_usec)
        if periods <= 1:
            return
        skipped = min(periods - 1, self._max_catch_up)
        for k in range(skipped, 0, -1):
            self.law.step(self.traj.reference(t_traj - k * dt), frame)
        self.catch_up_steps += skipped

    def _periods_since_last_step(self, time_usec: int) -> int:
        """Control periods from the last step's frame to frame ``time_usec`` (us), counted as
        ``floor(gap / dt + CATCH_UP_SLACK)``; the last step must have been taken."""
        assert self._last_ctrl_us is not None
        gap_us = time_usec - self._last_ctrl_us
        return math.floor(gap_us / (1e6 * self.cfg.dt) + CATCH_UP_SLACK)

    def _output(self, res: StepResult | None, now: float, frame: StateFrame) -> _Output:
        """The law's command, or the failsafe's safe output when there is no result (on
        the clock of :meth:`_failsafe_clock`)."""
        if res is not None:
            return _Output(res.command, res.normalised, res.saturated)
        cmd = self.failsafe.safe_output(self._failsafe_clock(now, frame.time_usec))
        return _Output(cmd, self.law.normalise(cmd), np.zeros(len(cmd), dtype=bool))

    def _send(self, out: _Output, frame: StateFrame) -> None:
        """Send the command as the answer to ``frame`` (its ``time_usec`` echoed); the release
        instead while the ArduPilot Lua script is lost (:meth:`ScriptWatch.withhold`)."""
        if self.script_watch is not None and self.script_watch.withhold():
            self.link.release_outputs(frame.time_usec)
            self._answered(frame.time_usec, None)  # withheld: a re-sent frame gets none either
        else:
            self.link.send_actuators(out.normalised, frame.time_usec)
            self._answered(frame.time_usec, out.normalised)

    def _answered(self, time_usec: int, normalised: np.ndarray | None) -> None:
        """Frame ``time_usec`` answered (a step counted); ``normalised`` the command a re-sent
        frame gets again (``None``: no command)."""
        self._last_cmd_norm = normalised
        self._last_us = time_usec
        self.steps += 1

    def _timing(self, rx_time: float, start: float, computed: float, sent: float) -> _Timing:
        """Step cost, latency from the state's receive (``rx_time``) and period (monotonic s
        in, us out); counts a real-time deadline miss."""
        period_us = (
            (start - self._last_step_start) * 1e6 if self._last_step_start is not None else 0.0
        )
        self._last_step_start = start
        if not self.cfg.lockstep and sent - rx_time > self.cfg.dt:
            self.deadline_misses += 1
        return _Timing((computed - start) * 1e6, (sent - rx_time) * 1e6, period_us)

    def _count_saturation(self, saturated: np.ndarray) -> None:
        """Saturated steps and episodes (unsaturated -> saturated transitions)."""
        now_saturated = any(saturated.tolist())  # plain bools: cheaper than ndarray.any
        if now_saturated:
            self.saturated_steps += 1
            if not self._saturated_before:
                self.saturation_episodes += 1
                self._saturation_unreported = True
        self._saturated_before = now_saturated

    def _report_transition(self, transition: Transition | None, t: float) -> None:
        """A failsafe transition to the vehicle (STATUSTEXT) and telemetry (``events``)."""
        self._event(transition, t)
        if (
            transition is not None
            and transition.kind == "failsafe_leave"
            and transition.cause is FailsafeCause.NO_STATE
        ):
            self.tel.publish(
                "events",
                t,
                kind="link_restored",
                detail=transition.reason,
                count=self.failsafe.entries,
            )

    def _accumulate(
        self,
        t: float,
        r: np.ndarray,
        frame: StateFrame,
        res: StepResult | None,
        out: _Output,
        timing: _Timing,
    ) -> None:
        """The step into the streamed statistics and, when recording, the time series."""
        in_failsafe = self.failsafe.active
        if res is not None:
            y = res.output
            y_nominal = res.nominal
        else:
            y, y_nominal = self.law.measured_output(frame), self._no_nominal
        sample = Sample(
            t,
            r,
            y,
            y_nominal,
            out.command,
            out.saturated,
            self._actuator_state(frame),
            in_failsafe,
            timing.step_us,
            timing.latency_us,
        )
        self.stats.add(sample, self.series)  # and into the recording, when recording

    def _actuator_state(self, frame: StateFrame) -> np.ndarray:
        """The actuator states the plant reported, NaN where it reported none."""
        a = frame.actuators
        return (
            a
            if a is not None and len(a) == len(self._no_actuator_state)
            else self._no_actuator_state
        )

    def _publish(
        self,
        t: float,
        frame: StateFrame,
        r: np.ndarray,
        res: StepResult | None,
        out: _Output,
        timing: _Timing,
        r_fed: np.ndarray | None = None,
    ) -> None:
        """The step to telemetry (``state``, ``reference``, ``error``, ``actuators``, ``loop``).

        With telemetry off only the vehicle's reports are forwarded (their log lines).
        """
        if not self._telemetry_on:
            self._forward_vehicle_reports(t)
            return
        tel = self.tel
        ch = self._tel_channels
        tel.publish(
            "state",
            t,
            attitude=frame.attitude.tolist(),
            rates=frame.rates.tolist(),
            position=frame.position.tolist(),
            velocity=frame.velocity.tolist(),
            actuator_state=(frame.actuators.tolist() if frame.actuators is not None else []),
        )
        extra = {"fed": r_fed.tolist()} if r_fed is not None and r_fed is not r else {}
        tel.publish("reference", t, channels=ch, r=r.tolist(), **extra)
        if res is not None:
            tel.publish(
                "error",
                t,
                channels=ch,
                e=(r - res.output).tolist(),
                model_match=(res.output - res.nominal).tolist(),
            )
        sat = out.saturated
        tel.publish(
            "actuators",
            t,
            names=self._tel_names,
            command=np.asarray(out.command).tolist(),
            normalised=np.asarray(out.normalised).tolist(),
            saturated=np.asarray(sat, dtype=bool).tolist(),
            saturated_steps=self.saturated_steps,
        )
        if self._tel_wants is None or self._tel_wants("loop", t):
            c = self.link.counters
            period_us = timing.period_us
            tel.publish(
                "loop",
                t,
                steps=self.steps,
                step_us=timing.step_us,
                period_us=period_us,
                jitter_us=abs(period_us - 1e6 * self.cfg.dt) if period_us else 0.0,
                deadline_misses=self.deadline_misses,
                rx_messages=c.rx_messages,
                tx_messages=c.tx_messages,
                failsafe=self.failsafe.active,
                **c.rejections(),
            )
        for reason, count in self.link.rejection_events(self.clock()):  # at most 1/s per reason
            tel.publish("events", t, kind="packet_rejected", detail=reason, count=count)
        if (
            self._saturation_unreported and self.clock() - self._saturation_event_at >= 1.0
        ):  # at most 1/s
            self._saturation_unreported = False
            self._saturation_event_at = self.clock()
            names = [n for n, s in zip(self.law.actuator_names, sat) if s] or ["none now"]
            tel.publish(
                "events",
                t,
                kind="saturation",
                detail=f"at a limit: {', '.join(names)}; {self.saturated_steps} saturated steps so far",
                count=self.saturation_episodes,
            )
        self._forward_vehicle_reports(t)

    def _forward_vehicle_reports(self, t: float) -> None:
        """The vehicle's FFB_PLANT_STATUS (topic ``vehicle``) and STATUSTEXTs (``vehicle_statustext`` events),
        and the link's autopilot events (stream requests, acks, arming, reboots)."""
        for ev in self.link.take_link_events():
            self.tel.publish("events", t, kind=ev.kind, detail=ev.detail, count=1)
        status, texts = self.link.take_vehicle_reports()
        if status is not None:
            self.tel.publish("vehicle", t, **status)
        for severity, text in texts:
            _log.log(logging.WARNING if severity <= 4 else logging.INFO, "vehicle says: %s", text)
            self.tel.publish(
                "events",
                t,
                kind="vehicle_statustext",
                detail=f"severity {severity}: {text}",
                count=self.link.counters.vehicle_texts,
            )
        if self.script_watch is not None:
            self._watch_script(t, texts)

    def _watch_script(self, t: float, texts: list[tuple[int, str]]) -> None:
        """The ArduPilot script's liveness (:class:`ScriptWatch`), checked when the vehicle
        said something and every :data:`SCRIPT_CHECK_S` otherwise; each change logged, sent
        to the vehicle (STATUSTEXT) and published (``events``)."""
        watch = self.script_watch
        assert watch is not None
        now = self.clock()
        if not texts and now - self._script_checked_at < SCRIPT_CHECK_S:
            return
        self._script_checked_at = now
        reports = getattr(self.link, "named_values", {}).get(SCRIPT_REPORT_NAME)
        for notice in watch.check(now, reports[-1][0] if reports else None, texts):
            back = notice.kind == "script_back"
            _log.log(logging.INFO if back else logging.WARNING, "%s", notice.detail)
            self.link.statustext(f"FFB {notice.detail}", severity=6 if back else 4)
            self.tel.publish(
                "events", t, kind=notice.kind, detail=notice.detail, count=watch.losses
            )

    def _no_state(self, now: float) -> None:
        """No fresh frame this poll: timeout check and the failsafe output at the loop rate."""
        fs = self.failsafe
        at = self._failsafe_clock(now, self._last_us)
        t = (self._last_us - self._t0_us) / 1e6 if self._t0_us is not None else 0.0
        self._forward_vehicle_reports(t)
        if not self.cfg.lockstep:  # in lockstep plant time stands still without frames
            self._report_timeout(fs.tick(at), t)
        if fs.active and now - self._last_safe_send >= self.cfg.dt:
            self._last_safe_send = now
            self.link.send_actuators(self.law.normalise(fs.safe_output(at)), max(self._last_us, 0))

    # -- the run ----------------------------------------------------------------------------
    def _wait_first(self) -> StateFrame:
        start = self.clock()
        said_at = start  # the first "waiting" report after WAITING_REPORT_S
        streamed: int | None = None  # stamp of the last safe output streamed while waiting
        while not self.stop_event.is_set():
            now = self.clock()
            if now - start > self.cfg.first_state_timeout_s:
                heard = (
                    "heard the vehicle but got no state frame"
                    if self.link.vehicle_heard
                    else "heard nothing"
                )
                raise LinkLost(
                    f"no state from {self.link.cfg.connection} (system {self.link.cfg.target_system}) within "
                    f"{self.cfg.first_state_timeout_s:.0f} s: {heard}. Is the vehicle/plant running there?"
                )
            self.link.heartbeat_if_due(now)
            frames = self.link.poll(0.05, self.clock)
            self._forward_vehicle_reports(0.0)
            refusal = self.link.route_refusal()
            if refusal is not None:
                raise RouteRefused(
                    f"{refusal}: refusing to send (override with --force-output); "
                    "no actuator command was sent"
                )
            if frames and self.link.engaged:
                return frames[-1]
            if frames:
                start = now  # state flows: wait for arming and mode as long as it takes
                if now - said_at >= WAITING_REPORT_S:
                    said_at = now
                    why = self.link.waiting_for()
                    _log.warning("%s", why)
                    self.tel.publish("events", 0.0, kind="waiting", detail=why, count=1)
                if self.link.may_send_actuators:  # armed, mode not yet active (PX4 offboard order)
                    safe = self.law.normalise(
                        self.failsafe.safe_output(self._failsafe_clock(now, self._last_us))
                    )
                    streamed = frames[-1].time_usec
                    self.link.send_actuators(safe, streamed)
        if streamed is not None:  # stopped while streaming the safe output: release too
            self.link.release_outputs(streamed)
        raise KeyboardInterrupt

    def _send_stop_output(self) -> None:
        """On every stop: the safe output (then, on the ArduPilot route, the release) before closing."""
        if self._last_us < 0 or self.link.cfg.profile == "sitl" and self.cfg.lockstep:
            return  # nothing was commanded yet / lockstep: the plant stops with the companion
        now = self.clock()
        try:
            if getattr(self.link, "safe_output_on_stop", True):  # PX4 Zenoh: hand over instead
                self.link.send_actuators(
                    self.law.normalise(
                        self.failsafe.safe_output(self._failsafe_clock(now, self._last_us))
                    ),
                    self._last_us,
                )
            self.link.release_outputs(self._last_us)
        except Exception as exc:  # the link may be the reason for the stop
            _log.warning("could not send the safe output on stop: %s", exc)
        else:
            _log.info("stop: safe output sent")

    def run(self) -> RunResult:
        """Run until ``duration_s`` of plant time, a stop request, or a lost link; return the result.

        The result's summary says how the run ended (``ended``, one of :data:`ENDINGS`, and
        ``reason``). A run that ends by an exception keeps its result too: it is attached
        to the exception (:func:`result_of`) before it propagates.

        Raises:
            LinkLost: no first state within ``first_state_timeout_s``, or no state
                at all for ``lost_link_abort_s`` (after the failsafe output was sent).
            RouteRefused: the identified firmware ignores the output route (nothing sent).
            Exception: whatever failed inside the run (``ended`` is ``error``).
        """
        try:
            return self._run()
        finally:
            gc.unfreeze()  # the objects frozen at construction can be collected again

    def _run(self) -> RunResult:
        """:meth:`run`, with the collector still frozen."""
        failure: BaseException | None = None
        try:
            ended, reason = self._fly()
        except KeyboardInterrupt:  # while waiting for the first state
            ended, reason = "signal", self._stop_reason()
        except RouteRefused as exc:
            ended, reason, failure = "refused", str(exc), exc
        except LinkError as exc:
            ended, reason, failure = "link_lost", str(exc), exc
        except Exception as exc:
            _log.exception("the run failed")
            ended, reason, failure = "error", f"{type(exc).__name__}: {exc}", exc
        _log.info("run ended (%s): %s", ended, reason)
        try:
            self._flush_rejection_events()
            result = self._result(ended, reason)
        except Exception:
            if failure is None:
                raise
            _log.exception("no summary for the failed run")
            raise failure from None
        if failure is not None:
            setattr(failure, _RESULT_ATTRIBUTE, result)
            raise failure
        return result

    def _stop_reason(self) -> str:
        """What asked the run to stop: the stop event's ``reason`` (:class:`StopRequest`), else
        ``stop requested`` (the event set) or ``SIGINT`` (a KeyboardInterrupt)."""
        if not self.stop_event.is_set():
            return "SIGINT"
        return getattr(self.stop_event, "reason", "") or "stop requested"

    def _fly(self) -> tuple[str, str]:
        """The run itself: wait for the first state, then step every fresh one.

        Returns how it ended (``duration`` or ``signal``) and why; raises for the others.
        """
        cfg = self.cfg
        if self.link.cfg.profile == "autopilot":
            self.link.request_streams(cfg.rate_hz)
        first = self._wait_first()
        self._t0_us = first.time_usec
        self._engage(first)
        self._last_frame_wall = self.clock()
        wall_start = self.clock()
        pending = [first]
        aborted: str | None = None
        ended = ("signal", "")
        flush_telemetry = getattr(self.tel, "flush", lambda: None)
        # lockstep: the loop may wait for the telemetry's publisher thread (the plant waits for
        # the loop) rather than let the bus's queue overflow and drop messages
        make_room = (
            getattr(self.tel, "make_room", None) if cfg.lockstep and self._telemetry_on else None
        )
        lockstep_way = self._lockstep_way()
        try:
            while not self.stop_event.is_set():
                if pending:
                    frames, pending = pending, []
                else:
                    flush_telemetry()  # the step's telemetry to its thread, as the loop waits
                    if make_room is not None and not make_room():
                        make_room = None  # the publisher thread is stuck: drop, as in real time
                        _log.warning(
                            "telemetry: the publisher thread does not keep up; its queue drops "
                            "messages from now on (counted)"
                        )
                    taken = self._lockstep_frame() if lockstep_way else None
                    if taken is None:
                        frames = self.link.poll(cfg.dt, self.clock)
                    elif not taken:  # taken and flown the lockstep way
                        if self.summary_sink is not None:
                            self._offer_summary()
                        continue
                    else:
                        frames = taken
                now = self.clock()
                self.link.heartbeat_if_due(now)
                if frames:
                    self._last_frame_wall = now
                    frames = self._plant_restart(frames)
                    fresh = [f for f in frames if f.time_usec > self._last_us]
                    if (
                        len(fresh) < len(frames)
                        and self._last_cmd_norm is not None
                        and not self.failsafe.active
                    ):
                        # the plant re-sent a frame we answered (lockstep start-up): answer it again
                        self.link.send_actuators(self._last_cmd_norm, self._last_us)
                    if not fresh:
                        self._no_state(
                            now
                        )  # only old frames: no state, as far as the failsafe is concerned
                    if not cfg.lockstep and len(fresh) > 1:
                        self.deadline_misses += len(fresh) - 1
                        fresh = fresh[-1:]
                    done = False
                    for frame in fresh:
                        if frame.time_usec <= self._last_us:
                            continue  # the same frame twice in one batch (a lockstep re-send)
                        if (
                            cfg.duration_s is not None
                            and self._plant_time(frame) > cfg.duration_s + 1e-9
                        ):
                            done = True
                            break
                        if self._awaiting_engagement:
                            if not self.link.engaged:
                                self._await_engagement(frame, now)
                                continue
                            self._engage(frame)
                        self._process(frame)
                    if done:
                        ended = ("duration", f"{cfg.duration_s:g} s of plant time flown")
                        break
                else:
                    self._no_state(now)
                    if now - self._last_frame_wall > cfg.lost_link_abort_s:
                        aborted = f"no state for {cfg.lost_link_abort_s:.0f} s: link lost"
                        break
                if (
                    not cfg.lockstep
                    and cfg.duration_s is not None
                    and now - wall_start > 1.5 * cfg.duration_s + 5.0
                ):
                    _log.warning("real-time run exceeded its wall-time guard; stopping")
                    ended = (
                        "duration",
                        f"wall-time guard: {now - wall_start:.1f} s of wall time (1.5 x "
                        f"{cfg.duration_s:g} s + 5 s) before {cfg.duration_s:g} s of plant time",
                    )
                    break
                if self.summary_sink is not None:
                    self._offer_summary()
        except KeyboardInterrupt:
            _log.info("stopped by the user")
        finally:
            self._send_stop_output()
        if aborted:
            raise LinkLost(aborted)
        if ended[0] == "signal":
            return "signal", self._stop_reason()
        return ended

    def _lockstep_way(self) -> bool:
        """Whether this run's frames may take the lockstep way (:meth:`_lockstep_frame`): a
        lockstep run on the sitl profile with HIL commands packed by the link (the
        in-memory link decides per datagram), a law with a compiled answer
        (:data:`companion.runtime.frame_kernel.ANSWERS` of its ``step_family``)."""
        link = self.link
        if not (
            self.cfg.lockstep
            and isinstance(link, MavlinkLink)
            and link.session is None
            and link.cfg.output == "hil"
            and link.packs_commands
            and self.script_watch is None
            and callable(getattr(self.law, "step_arguments", None))
        ):
            return False
        from companion.runtime import frame_kernel  # numba: only this way needs it

        self._answer = frame_kernel.ANSWERS.get(getattr(self.law, "step_family", ""))
        self._not_counted = frame_kernel.NOT_COUNTED
        return self._answer is not None

    def _warm_lockstep_way(self) -> None:
        """A lockstep run that may take the lockstep way: its compiled answer loaded (or
        compiled) now, as the law's and the link's kernels are when they are built."""
        law, family = self.law, getattr(self.law, "step_family", "")
        scratch = getattr(law, "scratch_step_arguments", None)
        if not (self.cfg.lockstep and isinstance(self.link, MavlinkLink) and scratch):
            return
        from companion.runtime import frame_kernel  # numba: only this way needs it

        if family in frame_kernel.ANSWERS:
            frame_kernel.warm_up(family, scratch(), len(law.channels), len(law.actuator_names))

    def _lockstep_frame(self) -> list[StateFrame] | None:
        """The plain lockstep frame in fewer calls, or hand it to the general way.

        :meth:`MavlinkLink.lockstep_frame` reads the one datagram waiting and judges its
        state in one compiled call. A frame that is fresh, usable, within the run, in
        nominal operation, not after a gap (no timeout, no period to catch up) and not
        awaiting an engagement is then flown here: the same calls as :meth:`_process`
        makes for it, in the same order, on the frame's parsed vector (the law's
        :meth:`step_state`, no frame, result or output objects unless telemetry is on),
        so the same command goes out and the same figures are counted.

        Returns ``[]`` when the frame was flown here, ``[frame]`` (the datagram taken as
        :meth:`MavlinkLink.poll` takes it) for anything else, which the general way then
        handles as if the poll had returned it, and ``None`` when no datagram was taken.
        """
        link, law, answer = self.link, self.law, self._answer
        assert isinstance(link, MavlinkLink) and answer is not None
        fs, clock = self.failsafe, self.clock
        got = link.lockstep_frame(fs.limits(), clock)
        if got is None:
            return None
        x, n, t_us, problem, rx_time = got
        t0_us = self._t0_us
        duration_s = self.cfg.duration_s
        t = (t_us - t0_us) / 1e6 if t0_us is not None else math.nan
        if (
            problem != USABLE
            or t_us <= self._last_us
            or t != t  # before the first frame (not reached: that one is the general way's)
            or (duration_s is not None and t > duration_s + 1e-9)
            or self._awaiting_engagement
            or fs.active
            or fs.timed_out(t)
            or self._last_ctrl_us is None
            or self._periods_since_last_step(t_us) > 1
        ):
            return [link.frame_of(x, n, t_us, rx_time)]
        now = clock()
        link.heartbeat_if_due(now)
        self._last_frame_wall = now
        t_traj = t - self._trajectory_t0
        r_fed = self.traj.reference(t_traj)
        r = self._desired(t_traj) if self._desired is not None else r_fed
        fs.mark_fresh(t)
        actuators = x[12 : 12 + n] if n == len(self._no_actuator_state) else self._no_actuator_state
        series, stats = self.series, self.stats
        rows, row = series.next_row() if series is not None else (self._no_rows, -1)
        step_args = law.step_arguments(r_fed, x, n)  # type: ignore[attr-defined]
        status, nbytes, counted = answer(
            *step_args, *link.command_arguments(t_us), t, r, actuators, rows, row, *stats.figures()
        )
        try:
            cmd, normalised, sat, y, virtual, nominal = law.stepped(status, step_args)  # type: ignore[attr-defined]
        except ControlLawError as exc:
            self._process(link.frame_of(x, n, t_us, rx_time), refused=exc)
            return []
        self._last_ctrl_us = t_us
        fs.leave(t)  # nominal: the state's time noted, no transition
        computed = clock()
        if nbytes:
            link.send_packed(nbytes)
        else:  # a command the compiled packer leaves to the general way
            link.send_actuators(normalised, t_us)
        self._answered(t_us, normalised)
        timing = self._timing(rx_time, now, computed, clock())
        step_us, latency_us = timing.step_us, timing.latency_us
        self._count_saturation(sat)
        if counted == self._not_counted:
            sample = Sample(t, r, y, nominal, cmd, sat, actuators, False, step_us, latency_us)
            stats.add(sample, series)
        else:
            stats.add_counted(counted, t, y, step_us, latency_us, series)
        if self._telemetry_on:  # the objects its topics are built from
            self._publish(
                t, link.frame_of(x, n, t_us, rx_time), r,
                StepResult(cmd, normalised, sat, y, virtual, nominal),
                _Output(cmd, normalised, sat), timing, r_fed,
            )  # fmt: skip
        # telemetry off: no vehicle report to forward (none came: the general way reads them)
        return []

    def _offer_summary(self) -> None:
        """The summary so far to :attr:`summary_sink`, when it is due (after the step's send)."""
        sink = self.summary_sink
        assert sink is not None
        if sink.due(self.clock()):
            sink.offer(self._summary(None, "running: the summary so far"))

    def _flush_rejection_events(self) -> None:
        """At the end of a run: the rejection totals not yet reported (the 1/s limit waived)."""
        t = self.stats.last_t if self.stats.last_t is not None else 0.0
        for reason, count in self.link.rejection_events(self.clock(), min_interval_s=0.0):
            self.tel.publish("events", t, kind="packet_rejected", detail=reason, count=count)

    def _duration(self) -> float:
        """The run's length in plant time, s: ``duration_s``, or where it ended if earlier."""
        cfg, last_t = self.cfg, self.stats.last_t
        if last_t is None:
            return 0.0  # ended before the first step
        if cfg.duration_s is None:
            return float(last_t)
        if last_t < cfg.duration_s - 2 * cfg.dt:
            return float(last_t)
        return cfg.duration_s

    def _summary(self, ended: str | None, reason: str) -> dict[str, Any]:
        """The run's summary now; ``ended`` (``None`` while it runs) and ``reason`` say how it ended."""
        cfg = self.cfg
        summary = summarize(
            self.stats,
            vehicle=cfg.vehicle,
            mode=cfg.mode,
            actuator_names=self.law.actuator_names,
            duration_s=self._duration(),
            lockstep=cfg.lockstep,
            rate_hz=cfg.rate_hz,
            saturated_steps=self.saturated_steps,
            deadline_misses=self.deadline_misses,
            failsafe_events=self.failsafe.entries,
            link=self.link.counters.rejections(),
        )
        summary["loop"]["catch_up_steps"] = self.catch_up_steps
        summary["failsafe_exits"] = self.failsafe.exits
        summary["plant_restarts"] = self.plant_restarts
        summary["engagements"] = self.engagements
        if self.script_watch is not None:
            summary["script_losses"] = self.script_watch.losses
            summary["script_withheld_steps"] = self.script_watch.withheld
        summary["ended"] = ended
        summary["reason"] = reason
        return summary

    def _result(self, ended: str, reason: str) -> RunResult:
        cfg = self.cfg
        c = self.link.counters
        summary = self._summary(ended, reason)
        counters = {
            "rx_messages": c.rx_messages,
            "tx_messages": c.tx_messages,
            "rx_echo": c.rx_echo,
            "frames": c.frames,
            "frames_inconsistent": c.frames_inconsistent,
            "positions_unpaired": c.positions_unpaired,
            **c.rejections(),
            "vehicle_texts": c.vehicle_texts,
            "vehicle_texts_dropped": c.vehicle_texts_dropped,
            "saturated_steps": self.saturated_steps,
            "saturation_episodes": self.saturation_episodes,
        }
        if self.link.signing is not None:
            counters.update(
                {f"signing_{k}": v for k, v in self.link.signing.counters.as_dict().items()}
            )
        log = None
        step_us = latency_us = np.zeros(0)
        if self.series is not None:
            log = self.series.build(
                vehicle=cfg.vehicle,
                mode=cfg.mode,
                channels=list(self.law.channels),
                actuator_names=list(self.law.actuator_names),
                actuator_limits=np.column_stack([self.law.lower, self.law.upper]),
                label=self.label,
            )
            step_us, latency_us = log.extra["step_us"], log.extra["latency_us"]
        return RunResult(summary, log, step_us, latency_us, list(self.events), counters, self.stats)
