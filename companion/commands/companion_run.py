"""``ffb companion``: run the companion alone against any MAVLink endpoint.

Also holds the option and output helpers ``ffb demo`` shares.
"""

from __future__ import annotations

import argparse
import logging
import signal
from contextlib import contextmanager
from typing import Any

from companion.commands import px4_zenoh_options
from companion.commands.argtypes import positive_float
from companion.commands.config_file import add_config_argument
from companion.runtime.config import VEHICLES, FailsafeConfig, LinkConfig, LoopConfig
from companion.runtime.link import LinkError
from companion.runtime.loop import RunResult, StopRequest, result_of
from companion.runtime.px4_zenoh import (
    close_route_session,
    open_route_session,
    shared_telemetry_session,
)
from companion.runtime.realtime import RealtimeError, apply_realtime_priority
from companion.runtime.run import CompanionRun
from companion.runtime.summary import format_table
from companion.runtime.summary_file import write_summary
from companion.telemetry import config as tel_config
from companion.telemetry.bus import TelemetryBus
from companion.trajectories import (
    SquareWaves,
    TakeOff,
    WaypointFileError,
    default_trajectory_name,
    make_trajectory,
)
from companion.vehicles.design_file import load_design
from companion.vehicles.profile import VehicleProfile, load_profile
from mavlink_defs.signing import SigningConfig, config_from_options

_log = logging.getLogger(__name__)


#: The default state timeout (ms): a link without a fresh state for 25 control periods at
#: 250 Hz is lost. Counted in monotonic wall time in real time, in plant time in lockstep
#: (where a machine too busy to keep up slows the plant's clock too, and is no lost link).
STATE_TIMEOUT_MS = 100.0


def add_loop_arguments(p: argparse.ArgumentParser, duration_default: float | None) -> None:
    """Options common to ``ffb companion`` and ``ffb demo``."""
    p.add_argument(
        "--vehicle",
        choices=VEHICLES,
        default=None,
        help="bundled vehicle: the tri-rotor or the hinged quadrotor trainer (default trirotor; "
        "with --vehicle-file: the file's family)",
    )
    p.add_argument(
        "--vehicle-file",
        metavar="FILE.toml",
        default=None,
        help="the vehicle file of the companion's nominal model and limits (start from "
        "`ffb vehicles show trirotor`); default: the bundled --vehicle",
    )
    p.add_argument(
        "--design",
        metavar="DESIGN.json",
        default=None,
        help="fly a saved design (`ffb design synthesize --out`) made for this vehicle file "
        "instead of synthesising the paper's design at start-up",
    )
    p.add_argument(
        "--mode",
        choices=("ffb", "fb"),
        default="ffb",
        help="ffb: combined feedforward/feedback (default); fb: feedback only with the same K",
    )
    p.add_argument(
        "--rate-hz", type=positive_float, default=250.0, help="control loop rate, Hz (default 250)"
    )
    p.add_argument(
        "--duration",
        type=positive_float,
        default=duration_default,
        metavar="S",
        help="run length in plant seconds"
        + (f" (default {duration_default:g})" if duration_default else " (default: until Ctrl-C)"),
    )
    p.add_argument(
        "--lockstep",
        action="store_true",
        help="the plant runs in lockstep: answer every state in order (deterministic)",
    )
    p.add_argument(
        "--state-timeout-ms",
        type=positive_float,
        default=None,
        help=f"failsafe after this long without a fresh state, ms (default {STATE_TIMEOUT_MS:.0f}): "
        "monotonic wall time in real time, plant time with --lockstep",
    )
    p.add_argument(
        "--model-match-after",
        type=positive_float,
        default=2.0,
        metavar="S",
        help="the summary's model match is measured from this plant time on, s (default 2)",
    )
    p.add_argument(
        "--loop-delay-ms",
        type=float,
        default=0.0,
        metavar="MS",
        help="ffb mode: the loop's delay (ms, measurement behind command; fractions of a step "
        "interpolated) the feedback's nominal output is matched to, so the feedback does not "
        "push against the delay during a transient (default 0: the designed wiring)",
    )
    p.add_argument(
        "--actuator-state",
        choices=("measured", "estimate"),
        default="measured",
        help="tri-rotor feedback linearisation: measured actuator states (FFB_ACTUATOR_STATE, "
        "default) or the companion's own estimate from its commands",
    )
    p.add_argument(
        "--connect-timeout",
        type=positive_float,
        default=10.0,
        metavar="S",
        help="give up if no state arrives within S seconds of the start (default 10)",
    )
    p.add_argument(
        "--signing-key-file",
        metavar="FILE",
        help="MAVLink 2 signing key, 64 hex characters (give the plant/vehicle the same file); "
        "default: no signing",
    )
    p.add_argument(
        "--signing-mode",
        choices=("required", "optional"),
        default=None,
        help="with a key: required (default) rejects unsigned packets; optional accepts them but "
        "still rejects forged and replayed ones",
    )
    p.add_argument(
        "--realtime-priority",
        type=int,
        default=None,
        metavar="N",
        help="run the control loop under SCHED_FIFO priority N (1-99; needs root or CAP_SYS_NICE): "
        "shorter tail latency on a busy computer (default: the normal scheduler)",
    )
    add_trajectory_arguments(p)
    p.add_argument(
        "--json",
        metavar="PATH",
        help="write the run summary as JSON: rewritten every second during the run and on every "
        "stop, never half-written (ffb demo --compare: the summaries, at the end)",
    )
    p.add_argument("--no-telemetry", action="store_true", help="do not publish telemetry on Zenoh")
    p.add_argument("--vehicle-id", default=None, help="telemetry vehicle id (default <vehicle>-1)")
    tel_config.add_arguments(p)
    add_config_argument(p)


_SQUARE_OPTIONS = ("roll_amplitude", "roll_period", "pitch_amplitude", "pitch_period")


def add_trajectory_arguments(p: argparse.ArgumentParser) -> None:
    """Preview feedforward and trajectory shape options (``ffb companion`` and ``ffb demo``)."""
    p.add_argument(
        "--preview",
        action="store_true",
        help="preview feedforward (beyond the paper): feed the Ff/Fb the reference (N_s F)^-1 r_d "
        "computed from the known trajectory's derivatives, so the nominal output follows the "
        "trajectory itself (helix, hold, or waypoints with --interpolation minsnap; ffb mode only)",
    )
    p.add_argument(
        "--preview-startup",
        type=positive_float,
        default=None,
        metavar="S",
        help="preview: seconds over which the nominal output is blended from rest onto the "
        "trajectory (default 2)",
    )
    p.add_argument(
        "--takeoff",
        type=positive_float,
        default=None,
        metavar="S",
        help="tri-rotor on the ground (an autopilot's vehicle): a smooth take-off of S seconds "
        "from z 0 below the trajectory's start onto it, before the trajectory's own clock starts "
        "(the reference has no step; --duration counts the take-off)",
    )
    p.add_argument(
        "--interpolation",
        choices=("linear", "minsnap"),
        default="linear",
        help="waypoint CSV: straight segments (default) or minimum-snap splines (needed for --preview)",
    )
    for field_name in _SQUARE_OPTIONS:
        name = field_name.replace("_", "-")
        unit = "rad" if name.endswith("amplitude") else "s"
        default = SquareWaves.__dataclass_fields__[field_name].default
        p.add_argument(
            f"--{name}",
            type=float,
            default=None,
            metavar="RAD" if unit == "rad" else "S",
            help=f"trainer square waves: {name.replace('-', ' ')}, {unit} (default {default:g})",
        )


def trajectory_from_args(args: argparse.Namespace, name: str | None = None):
    """The trajectory of the options (``name`` or ``--trajectory`` or the vehicle's default).

    With ``--preview`` it is wrapped in a :class:`~companion.runtime.preview.PreviewReference`
    for the loop period. Raises ``ValueError`` (including ``PreviewError``) for bad options.
    """
    square = {k: getattr(args, k) for k in _SQUARE_OPTIONS if getattr(args, k, None) is not None}
    name = name or getattr(args, "trajectory", None) or default_trajectory_name(args.vehicle)
    traj = make_trajectory(
        name, args.vehicle, square=square, interpolation=getattr(args, "interpolation", "linear")
    )
    takeoff = getattr(args, "takeoff", None)
    if takeoff is not None:
        traj = TakeOff(traj, takeoff)
    if getattr(args, "preview", False):
        traj = preview_of(traj, args)
    return traj


def preview_of(traj, args: argparse.Namespace):
    """``traj`` wrapped in the preview reference of the design flown (vehicle, design, rate)."""
    from companion.runtime.preview import DEFAULT_STARTUP_S, make_preview

    startup = getattr(args, "preview_startup", None)
    design_file = getattr(args, "design", None)
    return make_preview(
        traj,
        vehicle_profile(args),
        getattr(args, "mode", "ffb"),
        1.0 / args.rate_hz,
        startup_s=DEFAULT_STARTUP_S if startup is None else startup,
        design=load_design(design_file) if design_file is not None else None,
    )


def realtime_priority(args: argparse.Namespace, telemetry: Telemetry) -> None:
    """Apply ``--realtime-priority`` to this process, once ``telemetry`` exists.

    Threads and child processes started afterwards inherit the policy (the loop,
    the signing thread, ``ffb demo``'s plant); Zenoh's threads, started with the
    telemetry, keep the normal scheduler. Raises ``ValueError`` (bad number) or
    :class:`RealtimeError` (no privilege) after closing ``telemetry``, before
    anything else starts.
    """
    if args.realtime_priority is None:
        return
    try:
        apply_realtime_priority(args.realtime_priority)
    except (ValueError, RealtimeError):
        telemetry.close()
        raise


def signing_config(args: argparse.Namespace) -> SigningConfig | None:
    """The :class:`SigningConfig` of ``--signing-key-file``/``--signing-mode`` (the key file is read now)."""
    return config_from_options(args.signing_key_file, args.signing_mode)


def vehicle_profile(args: argparse.Namespace) -> VehicleProfile:
    """The profile of ``--vehicle``/``--vehicle-file``; sets ``args.vehicle`` to its family and
    checks ``--design`` against it (ValueError, before anything starts)."""
    profile = load_profile(args.vehicle, args.vehicle_file)
    args.vehicle = profile.family
    if args.design is not None:
        load_design(args.design).check_vehicle(profile.vehicle)
    return profile


def state_timeout_ms(args: argparse.Namespace) -> float:
    """``--state-timeout-ms``, or its default (ms; the clock is the run's, see :data:`STATE_TIMEOUT_MS`)."""
    if args.state_timeout_ms is not None:
        return float(args.state_timeout_ms)
    return STATE_TIMEOUT_MS


def loop_config(args: argparse.Namespace, record: bool = False) -> LoopConfig:
    """The :class:`LoopConfig` from parsed options (ValueError on bad combinations).

    ``record`` keeps the run's full time series in memory (for plots); the
    summary is streamed either way, in bounded memory.
    """
    vehicle_profile(args)
    return LoopConfig(
        vehicle=args.vehicle,
        vehicle_file=args.vehicle_file,
        design_file=args.design,
        mode=args.mode,
        rate_hz=args.rate_hz,
        duration_s=args.duration,
        lockstep=args.lockstep,
        actuator_source=args.actuator_state,
        first_state_timeout_s=args.connect_timeout,
        failsafe=FailsafeConfig(state_timeout_s=state_timeout_ms(args) / 1000.0),
        record=record,
        settle_s=args.model_match_after,
        loop_delay_s=getattr(args, "loop_delay_ms", 0.0) / 1000.0,
    )


class Telemetry:
    """The Zenoh bus (and optional in-process MCAP recorder), or a null object."""

    def __init__(
        self,
        args: argparse.Namespace,
        vehicle: str,
        record: str | None = None,
        session: Any = None,
    ) -> None:
        self.bus: Any = None
        self.recorder: Any = None
        if getattr(args, "no_telemetry", False):
            if record:
                raise ValueError("--record needs telemetry: drop --no-telemetry")
            return
        vid = getattr(args, "vehicle_id", None) or f"{vehicle}-1"
        self.bus = TelemetryBus(vehicle_id=vid, config=tel_config.from_args(args), session=session)
        if record:
            from companion.telemetry.recorder import Recorder  # mcap: imported only to record

            self.recorder = Recorder(record, session=self.bus.session)
            self.recorder.start()

    def close(self) -> str | None:
        """Close the bus (flushing it) and stop the recorder; returns the recorder's report."""
        report = None
        try:
            if self.bus is not None:
                self.bus.close()
        finally:  # a second Ctrl-C during the close still finishes the recording
            if self.recorder is not None:
                report = self.recorder.stop().report()
        return report


@contextmanager
def stop_on_signals():
    """A :class:`StopRequest` set by SIGINT/SIGTERM (its reason: the signal's name) for a
    clean stop (exit code 0)."""
    ev = StopRequest()

    def _handler(signum, frame):
        ev.request(signal.Signals(signum).name)

    old = {s: signal.signal(s, _handler) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield ev
    finally:
        for s, h in old.items():
            signal.signal(s, h)


def write_json(path: str, summary: dict) -> None:
    """Write the summary (without internal keys) to ``path``, whole or not at all."""
    write_summary(path, summary)


def finish_run(prog: str, result: RunResult | None, summary_path: str | None, code: int) -> int:
    """After a run however it ended: print its summary (if it has one) and say where it was
    written; the exit code is ``code``, or 1 if the summary could not be written."""
    if result is None:
        return code
    print(format_table(result.summary))
    if result.summary_error is not None:
        print(f"{prog}: error: {result.summary_error}")
        return code or 1
    if summary_path is not None:
        print(f"summary written to {summary_path}")
    return code


def _run(args: argparse.Namespace) -> int:
    px4_zenoh = args.output == px4_zenoh_options.ROUTE
    try:
        if px4_zenoh and args.profile != "autopilot":
            raise ValueError("--output px4_zenoh needs --profile autopilot")
        if not args.mavlink and not px4_zenoh:
            raise ValueError(
                '--mavlink CONNECTION is required (or `mavlink = "..."` in the --config file)'
            )
        cfg = loop_config(args)
        profile = vehicle_profile(args)
        traj = trajectory_from_args(args, args.trajectory or profile.default_trajectory)
        output = args.output or ("hil" if args.profile == "sitl" else "set_actuator_control_target")
        route = px4_zenoh_options.options(args, profile) if px4_zenoh else None
        link = LinkConfig(
            connection=args.zenoh_router if px4_zenoh else args.mavlink,
            target_system=args.target_system,
            target_component=args.target_component,
            profile=args.profile,
            output=output,
            require_position=profile.require_position,
            signing=signing_config(args),
            **autopilot_link_options(args),
        )
    except (ValueError, WaypointFileError) as exc:
        print(f"ffb companion: error: {exc}")
        return 2
    if args.check:
        return _check(link, args, route)
    route_session = None
    try:
        if route is not None:  # the route's router first: telemetry may share it (same locator)
            route_session = open_route_session(route)
        tel = Telemetry(
            args,
            args.vehicle,
            record=args.record,
            session=shared_telemetry_session(args, route, route_session),
        )
    except LinkError as exc:
        print(f"ffb companion: error: {exc}")
        return 1
    except Exception as exc:
        print(f"ffb companion: error: telemetry: {exc}")
        close_route_session(route_session)
        return 2
    try:
        realtime_priority(args, tel)
    except (ValueError, RealtimeError) as exc:
        tel.close()
        print(f"ffb companion: error: {exc}")
        close_route_session(route_session)
        return 2
    run = CompanionRun(
        cfg,
        link,
        traj,
        telemetry=tel.bus,
        summary_path=args.json,
        px4_zenoh=route,
        route_session=route_session,
    )
    result, code = None, 0
    try:
        with stop_on_signals() as stop:
            result = run.run(stop_event=stop)
    except LinkError as exc:  # link lost, no first state, route refused
        print(f"ffb companion: error: {exc}")
        result, code = result_of(exc), 1
    except Exception as exc:  # a fatal error inside the run (logged with its traceback)
        print(f"ffb companion: error: the run failed: {type(exc).__name__}: {exc}")
        result, code = result_of(exc), 1
    finally:
        report = tel.close()
        if report:
            print(report, flush=True)
        close_route_session(route_session)
    return finish_run("ffb companion", result, args.json, code)


def autopilot_link_options(args: argparse.Namespace) -> dict[str, Any]:
    """The :class:`LinkConfig` fields of ``--bench``, ``--force-output`` and the stream rate."""
    if (args.bench or args.force_output or args.check) and args.profile != "autopilot":
        raise ValueError("--check, --bench and --force-output need --profile autopilot")
    return {
        "stream_rate_hz": args.rate_hz,
        "bench": args.bench,
        "force_output": args.force_output,
    }


def _check(link: LinkConfig, args: argparse.Namespace, route: Any = None) -> int:
    """``--check``: identify, request the streams, measure, report; no actuator command."""
    if route is not None:
        from companion.runtime.px4_zenoh_check import check_main

        return check_main(link, route, args)
    from companion.runtime.check import run_check

    try:
        report = run_check(link, connect_timeout_s=args.connect_timeout)
    except LinkError as exc:
        print(f"ffb companion: error: {exc}")
        return 1
    for line in report.lines():
        print(line)
    if not report.heard:
        print(
            f"ffb companion: error: no HEARTBEAT from {link.connection} within {args.connect_timeout:g} s"
        )
        return 1
    return 0


def add_autopilot_arguments(p: argparse.ArgumentParser) -> None:
    """``--check``, ``--bench``, ``--force-output`` (autopilot profile)."""
    p.add_argument(
        "--check",
        action="store_true",
        help="connect, identify the autopilot, request the streams, print their measured rates, "
        "the arming state and what would be sent, then exit without commanding anything",
    )
    p.add_argument(
        "--bench",
        action="store_true",
        help="propellers off: send actuator commands even while the vehicle is disarmed",
    )
    p.add_argument(
        "--force-output",
        action="store_true",
        help="send on an output route the identified firmware is known to ignore (a warning "
        "instead of a refusal)",
    )


def register(sub: argparse._SubParsersAction) -> None:
    """Add ``ffb companion``."""
    p = sub.add_parser(
        "companion",
        help="run the companion against a MAVLink endpoint",
        description="Close the Ff/Fb loop over MAVLink against any endpoint: the bundled plant (ffb-sitl), "
        "a router such as MAVProxy, or an autopilot link. On every stop (Ctrl-C, SIGTERM, the end of "
        "--duration, a lost link, a fatal error) the safe output is sent before the link closes, and the "
        "run summary is printed and written (--json; its 'ended' says how the run ended).",
    )
    add_loop_arguments(p, duration_default=None)
    p.add_argument(
        "--mavlink",
        metavar="CONNECTION",
        help="pymavlink connection string, e.g. udpout:127.0.0.1:14560, udpin:127.0.0.1:14550, "
        "tcp:127.0.0.1:5760, /dev/ttyACM0 (required, here or in the --config file)",
    )
    p.add_argument(
        "--profile",
        choices=("sitl", "autopilot"),
        default="sitl",
        help="sitl: HIL_ACTUATOR_CONTROLS + FFB_ACTUATOR_STATE (default); autopilot: request "
        "ATTITUDE/LOCAL_POSITION_NED at the loop rate and send actuator outputs",
    )
    p.add_argument(
        "--output",
        choices=("set_actuator_control_target", "do_set_actuator", "ardupilot_lua", "px4_zenoh"),
        default=None,
        help="autopilot profile: actuator message (default set_actuator_control_target; "
        "ardupilot_lua: SET_ACTUATOR_CONTROL_TARGET for the script of `ffb export ardupilot-lua`; "
        "px4_zenoh: PX4's Zenoh bridge, OffboardControlMode + ActuatorMotors/Servos, no --mavlink)",
    )
    add_autopilot_arguments(p)
    px4_zenoh_options.add_arguments(p)
    p.add_argument(
        "--target-system",
        type=int,
        default=1,
        help="the vehicle's MAVLink system id; messages from other systems are ignored and counted "
        "(default 1)",
    )
    p.add_argument(
        "--target-component",
        type=int,
        default=1,
        help="the vehicle's component id, 0 = any; messages from other components are ignored and "
        "counted (default 1, the autopilot)",
    )
    p.add_argument(
        "--trajectory",
        default=None,
        help="helix (tri-rotor default), square (trainer default), hold, or a waypoint FILE.csv",
    )
    p.add_argument(
        "--record",
        metavar="RUN.mcap",
        default=None,
        help="record the run's telemetry to MCAP in this process (every message, on every stop)",
    )
    p.set_defaults(func=_run)
