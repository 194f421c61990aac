"""``ffb-sitl``: run the SITL plant (tri-rotor or quadrotor trainer) over MAVLink.

Nothing is printed on stdout; log lines go to stderr. Exits 0 on SIGINT,
SIGTERM and at ``--duration``; 2 on bad options; 1 when the link cannot be opened.
"""

from __future__ import annotations

import argparse
import logging
import math
import signal
import sys
import threading
from collections.abc import Sequence
from pathlib import Path

from mavlink_defs.plant_options import add_plant_options
from mavlink_defs.plant_options import nonneg_float as _nonneg_float
from mavlink_defs.signing import config_from_options
from sitl_plant.autopilots import AUTOPILOT_NAMES
from sitl_plant.link_impairment import ImpairmentSpec, cut_steps, delay_steps
from sitl_plant.plant import PlantConfig
from sitl_plant.server import PlantServer, ServerConfig
from sitl_plant.uncertainty import DisturbanceSpec, parse_sensor_noise, parse_uncertainty
from sitl_plant.vehicles import VEHICLES, vehicle_spec
from vehicle_defs.scaling import parse_scales

_EPILOG = """\
protocol (MAVLink 2, dialect ffb; docs/CONTRACTS.md, docs/sitl_plant.md):
  The plant (system 1, component 1) binds CONNECTION and waits for the
  companion's first packet (default system 1, component 191, e.g. its
  HEARTBEAT); from then on it sends only to that address. Plant time starts
  at that packet. Every control period it sends one state frame:
    ATTITUDE            roll, pitch, yaw and body rates (NED/FRD), time_boot_ms
    LOCAL_POSITION_NED  position and velocity (NED; zeros for the trainer)
    FFB_ACTUATOR_STATE  time_usec = plant time (us) of the frame; values =
                        tri-rotor motor speeds (rad/s) and servo angles (rad),
                        trainer applied voltages (V); flags
  plus HEARTBEAT (MAV_TYPE_TRICOPTER / MAV_TYPE_QUADROTOR) and
  FFB_PLANT_STATUS (counters) at 1 Hz, STATUSTEXT on events and bad input.
  Commands: HIL_ACTUATOR_CONTROLS or SET_ACTUATOR_CONTROL_TARGET (group 0,
  target system 1), time_usec echoing the FFB_ACTUATOR_STATE answered.
  Normalisation: tri-rotor controls[0..2] = motor-speed setpoint / 10^4 RPM
  (1047.2 rad/s) in [0, 1], controls[3..5] = servo angle / (pi/2) in [-1, 1];
  trainer controls[0..3] = rotor voltage / 24 V in [-1, 1]. Out-of-range
  entries are clamped, non-finite ones rejected (both counted and reported).
  --lockstep: frame t_k, wait for the command stamped t_k (frame re-sent every
  0.5 s), apply it for one period, frame t_k+1; bit-identical for equal options.
  Real time: newest command held (zero-order hold); after --command-timeout-ms
  without one the actuator failsafe engages (tri-rotor: hover-trim setpoints
  for --failsafe-hold s, then motor cut; trainer: 0 V).
signing: --signing-key-file FILE (32-byte key as 64 hex characters, the same
  file as the companion's) signs every frame and checks every received one;
  --signing-mode required (default) rejects unsigned packets, optional accepts
  them but still rejects forged and replayed ones. Rejections count in
  FFB_PLANT_STATUS.commands_rejected. The own signing timestamp is kept in
  FILE.ts-1-1 so a restart never reuses one. A bad key file: exit code 2.
autopilot emulation: --autopilot px4-1.13|px4-1.15|ardupilot-4.6 keeps the
  physics and speaks as that firmware: its HEARTBEAT and AUTOPILOT_VERSION,
  ATTITUDE/LOCAL_POSITION_NED at its default rates until SET_MESSAGE_INTERVAL
  (acknowledged), arming by MAV_CMD_COMPONENT_ARM_DISARM (or --pilot-arm-s),
  and only the actuator route it honours: px4-1.13 SET_ACTUATOR_CONTROL_TARGET
  in OFFBOARD (left after 1 s without setpoints), px4-1.15 none, ardupilot-4.6
  SET_ACTUATOR_CONTROL_TARGET through the ffb Lua script, while armed. Point it
  at a listening companion with --mavlink udpout:127.0.0.1:14550.
link impairment (sitl_plant/link_impairment.py): --link-loss loses state
  frames and commands with that probability per packet (P: both directions;
  PC,PS: commands, state frames), decided by a hash of (--link-seed, direction,
  step), so equal options lose the same packets; --link-cut START,LENGTH loses
  every packet of that window of plant time (s); --link-delay-frames N or
  --link-delay-ms MS applies every command that much plant time later. In
  lockstep a lost frame or command is never waited for: the actuators hold the
  last delivered command for that period (the trim before the first).
vehicle scaling: --vehicle-scale mass=1.2,inertia=1.3,kf=0.9 multiplies the
  vehicle file's parameters (vehicle_defs/scaling.py names the keys); the
  companion keeps its own, nominal file.
frames: --initial-position and --initial-attitude are in the paper's frames
  (earth NWU: x north, y west, z up; angles ZYX roll, pitch, yaw), not NED.
ArduPilot's JSON physics: --ardupilot-json serves ArduPilot SITL started with
  --model JSON:127.0.0.1 (-I N: --instance N) on UDP 127.0.0.1:(--json-port +
  10 N). Each servo packet (16 or 32 channels) is answered at its source with
  the state after one physics step of 1/frame_rate s (repeat: same answer,
  frame_count back: plant reset); PWM through the vehicle file's output map
  (PWM 0: motor stopped, servo neutral); reply timestamp, imu.gyro,
  imu.accel_body (FRD), position, velocity (NED from home), quaternion.
  ArduPilot paces it (its --speedup), or with --json-real-time the physics does
  (each reply at its step's wall time; ArduPilot then at --speedup above 1, which
  keeps its clock on the wall's frame by frame instead of in bursts); --mavlink,
  --lockstep and the rates do not apply. Give ArduPilot the same home (--home LAT,LON,ALT,YAW) as the plant's
  --home, which places the sensor model's GPS and barometer, and the parameters of
  --write-sitl-parm FILE (its simulated gyro drift off: the IMU's errors are the
  sensor model's)."""


def _triple(text: str, what: str) -> tuple[float, float, float]:
    try:
        vals = tuple(float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"{what} must be three comma-separated numbers, got {text!r}"
        ) from None
    if len(vals) != 3 or not all(map(math.isfinite, vals)):
        raise argparse.ArgumentTypeError(
            f"{what} must be three finite comma-separated numbers, got {text!r}"
        )
    return vals  # type: ignore[return-value]


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}") from None
    if value <= 0:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {value}")
    return value


def build_parser() -> argparse.ArgumentParser:
    """The ``ffb-sitl`` argument parser."""
    p = argparse.ArgumentParser(
        prog="ffb-sitl",
        description="SITL plant: the nonlinear tri-rotor or the hinged quadrotor trainer, "
        "speaking MAVLink over UDP in real time or in lockstep.",
        epilog=_EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument(
        "--vehicle",
        choices=VEHICLES,
        default=None,
        help="bundled vehicle model (default trirotor; with --vehicle-file: the file's family)",
    )
    p.add_argument(
        "--vehicle-file",
        metavar="FILE.toml",
        default=None,
        help="simulate the vehicle described by this vehicle file (see `ffb vehicles show`)",
    )
    p.add_argument(
        "--mavlink",
        metavar="CONNECTION",
        default="udpin:127.0.0.1:14560",
        help="pymavlink connection string the plant opens (default udpin:127.0.0.1:14560)",
    )
    p.add_argument(
        "--lockstep", action="store_true", help="lockstep with the companion instead of real time"
    )
    p.add_argument(
        "--control-rate-hz",
        type=_positive_int,
        default=250,
        metavar="N",
        help="state frames per second of plant time (default 250; must divide 10^6)",
    )
    p.add_argument(
        "--physics-rate-hz",
        type=_positive_int,
        default=1000,
        metavar="N",
        help="RK4 rate, a multiple of the control rate (default 1000)",
    )
    add_plant_options(p)
    p.add_argument(
        "--initial-position",
        metavar="X,Y,Z",
        type=lambda t: _triple(t, "--initial-position"),
        help="tri-rotor start in the paper's earth NWU frame, z up, m (default 0,0,1: hovering in trim)",
    )
    p.add_argument(
        "--initial-attitude",
        metavar="R,P,Y",
        type=lambda t: _triple(t, "--initial-attitude"),
        default=(0.0, 0.0, 0.0),
        help="initial roll, pitch, yaw in rad, paper frame (default 0,0,0)",
    )
    p.add_argument(
        "--duration", type=_nonneg_float, metavar="S", help="stop after S seconds of plant time"
    )
    p.add_argument(
        "--command-timeout-ms",
        type=_nonneg_float,
        default=100.0,
        metavar="MS",
        help="real time: command timeout before the actuator failsafe (default 100)",
    )
    p.add_argument(
        "--failsafe-hold",
        type=_nonneg_float,
        default=1.0,
        metavar="S",
        help="tri-rotor failsafe: seconds of hover-trim setpoints before motor cut (default 1)",
    )
    p.add_argument(
        "--companion-system",
        type=int,
        default=1,
        metavar="ID",
        help="accepted command source system",
    )
    p.add_argument(
        "--companion-component",
        type=int,
        default=191,
        metavar="ID",
        help="accepted command source component (default 191, MAV_COMP_ID_ONBOARD_COMPUTER)",
    )
    p.add_argument(
        "--frame-datagram",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="send each state frame's three messages in one UDP datagram (default; "
        "--no-frame-datagram: one datagram per message; an emulated --autopilot always "
        "sends one per message)",
    )
    p.add_argument(
        "--signing-key-file",
        metavar="FILE",
        help="MAVLink 2 signing key (64 hex characters); default: no signing",
    )
    p.add_argument(
        "--signing-mode",
        choices=("required", "optional"),
        default=None,
        help="with a key: required (default) rejects unsigned packets, optional accepts them",
    )
    p.add_argument(
        "--autopilot",
        choices=AUTOPILOT_NAMES,
        default=None,
        help="emulate that autopilot's MAVLink surface around the same physics (default: the "
        "plain plant)",
    )
    p.add_argument(
        "--pilot-arm-s",
        type=_nonneg_float,
        default=None,
        metavar="S",
        help="with --autopilot: an emulated pilot arms the vehicle S wall seconds after start "
        "(PX4: then asks for OFFBOARD until it is granted); default: only MAV_CMD_COMPONENT_ARM_DISARM arms",
    )
    p.add_argument(
        "--link-cut",
        default=None,
        metavar="START,LENGTH",
        help="the link loses every packet (both directions) of the control steps stamped in "
        "[START, START + LENGTH) s of plant time (default: none)",
    )
    p.add_argument(
        "--vehicle-scale",
        default="",
        metavar="NAME=K,...",
        help="multiply the vehicle file's parameters, e.g. mass=1.2,inertia=1.3,kf=0.9 "
        "(names: mass, inertia, arm, kf, kt; default none)",
    )
    _add_ardupilot_json_options(p)
    p.add_argument(
        "--log-level",
        default="WARNING",
        choices=("DEBUG", "INFO", "WARNING", "ERROR"),
        help="stderr log level (default WARNING)",
    )
    _add_px4_simulator_options(p)
    return p


def _add_ardupilot_json_options(p: argparse.ArgumentParser) -> None:
    """The options of ArduPilot's JSON physics backend (:mod:`sitl_plant.backends.ardupilot_json`)."""
    g = p.add_argument_group("ArduPilot JSON physics")
    g.add_argument(
        "--ardupilot-json",
        action="store_true",
        help="be ArduPilot SITL's physics (--model JSON) instead of the MAVLink plant",
    )
    g.add_argument(
        "--json-port",
        type=_positive_int,
        default=9002,
        metavar="PORT",
        help="UDP port of instance 0 on 127.0.0.1 (default 9002, ArduPilot's)",
    )
    g.add_argument(
        "--instance",
        type=int,
        default=0,
        metavar="N",
        help="ArduPilot's -I N: listen on --json-port + 10 N (default 0)",
    )
    g.add_argument(
        "--json-real-time",
        action="store_true",
        help="pace ArduPilot to the wall clock from the physics: each reply waits for its "
        "step's wall time; start ArduPilot with --speedup above 1 (default: ArduPilot paces, "
        "in bursts at --speedup 1)",
    )
    g.add_argument(
        "--write-sitl-parm",
        type=Path,
        metavar="FILE",
        help="write the ArduPilot SITL parameters of a run on this physics to FILE (for "
        "ArduPilot's --defaults, after its own and the exported .parm: SIM_DRIFT_SPEED 0, "
        "the IMU's errors being the sensor model's) and exit",
    )
    g.add_argument(
        "--home",
        metavar="LAT,LON,ALT",
        type=lambda t: _triple(t, "--home"),
        default=None,
        help="home of the sensor model (ArduPilot's JSON physics and PX4's simulator): "
        "latitude, longitude (deg), altitude AMSL (m) "
        "(default 47.397742,8.545594,488; a southern latitude as --home=-35.36,149.17,584)",
    )


def _write_sitl_parm(path: Path) -> int:
    """Write :func:`sitl_plant.backends.ardupilot_json.sitl_parameter_file` to ``path``."""
    from sitl_plant.backends.ardupilot_json import sitl_parameter_file

    try:
        path.write_text(sitl_parameter_file())
    except OSError as exc:
        print(f"ffb-sitl: cannot write {path}: {exc}", file=sys.stderr)
        return 1
    print(f"wrote {path}")
    return 0


def _run_ardupilot_json(
    args: argparse.Namespace, parser: argparse.ArgumentParser, plant_cfg: PlantConfig
) -> int:
    """Serve ArduPilot's JSON physics until SIGINT/SIGTERM or --duration."""
    from sitl_plant.backends.ardupilot_json import (
        JsonPhysics,
        JsonPhysicsServer,
        JsonServerConfig,
        json_port,
    )
    from sitl_plant.sensors import SensorConfig

    try:
        sensor_cfg = SensorConfig() if args.home is None else SensorConfig(home=args.home)
        port = json_port(args.json_port, args.instance)
        physics = JsonPhysics(plant_cfg, sensor_cfg)
    except ValueError as exc:
        parser.error(str(exc))
    stop = threading.Event()
    try:
        server = JsonPhysicsServer(
            physics,
            JsonServerConfig(port, args.duration, real_time=args.json_real_time),
            stop,
        )
    except OSError as exc:
        print(f"ffb-sitl: cannot bind udp 127.0.0.1:{port}: {exc}", file=sys.stderr)
        return 1
    _stop_on_signals(stop)
    return server.run()


# ---- PX4's simulator (simulator_mavlink over TCP) ---------------------------------------


def _add_px4_simulator_options(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group(
        "PX4's simulator",
        "serve PX4 SITL as its simulator_mavlink physics (TCP, lockstep, paced to real time) "
        "instead of the companion-facing MAVLink server (docs/sitl_plant.md)",
    )
    g.add_argument(
        "--px4-simulator",
        action="store_true",
        help="listen for PX4 SITL's simulator connection (HIL_SENSOR/HIL_GPS out, "
        "HIL_ACTUATOR_CONTROLS in, through the vehicle file's output map)",
    )
    g.add_argument(
        "--px4-port",
        type=int,
        default=4560,
        metavar="PORT",
        help="TCP port PX4 connects to: 4560 + its instance (default 4560)",
    )
    g.add_argument(
        "--px4-host", default="127.0.0.1", metavar="ADDR", help="listen address (default 127.0.0.1)"
    )
    g.add_argument(
        "--px4-gps-rate-hz",
        type=float,
        default=10.0,
        metavar="HZ",
        help="HIL_GPS rate in plant time, a divisor of 250 Hz (default 10)",
    )


def _run_px4_simulator(args: argparse.Namespace, plant_cfg: PlantConfig) -> int:
    """``--px4-simulator``: serve PX4 until SIGINT/SIGTERM; ValueError on bad options."""
    from sitl_plant.backends.px4_simulator import Px4SimulatorConfig, Px4SimulatorServer

    if args.autopilot is not None or args.lockstep:
        raise ValueError(
            "--px4-simulator is its own lockstep with PX4: no --autopilot, no --lockstep"
        )
    home = {} if args.home is None else {"home": args.home}
    cfg = Px4SimulatorConfig(
        host=args.px4_host,
        port=args.px4_port,
        gps_rate_hz=args.px4_gps_rate_hz,
        duration_s=args.duration,
        **home,
    )
    stop = threading.Event()
    server = Px4SimulatorServer(plant_cfg, cfg, stop=stop)
    _stop_on_signals(stop)
    return server.run()


def _stop_on_signals(stop: threading.Event) -> None:
    def _stop(signum: int, _frame: object) -> None:
        logging.getLogger("sitl_plant").info("signal %d: stopping", signum)
        stop.set()

    signal.signal(signal.SIGINT, _stop)
    signal.signal(signal.SIGTERM, _stop)


def impairment_from_args(args: argparse.Namespace) -> ImpairmentSpec | None:
    """The link impairment of ``--link-*`` (``None`` when the link is perfect).

    Raises:
        ValueError: a malformed loss, both delay options, or a delay that is not a whole
            number of physics steps.
    """
    try:
        loss = [float(v) for v in str(args.link_loss).split(",")]
    except ValueError:
        raise ValueError(
            f"--link-loss must be P or PC,PS (probabilities), got {args.link_loss!r}"
        ) from None
    if len(loss) not in (1, 2):
        raise ValueError(f"--link-loss needs one or two probabilities, got {args.link_loss!r}")
    if args.link_delay_frames and args.link_delay_ms:
        raise ValueError("give --link-delay-frames or --link-delay-ms, not both")
    if args.control_rate_hz <= 0 or args.physics_rate_hz % args.control_rate_hz:
        return None  # the server reports the rates
    steps = delay_steps(
        args.link_delay_frames,
        args.link_delay_ms,
        args.physics_rate_hz // args.control_rate_hz,
        args.physics_rate_hz,
    )
    seed = args.seed if args.link_seed is None else args.link_seed
    cut = (0, 0)
    if args.link_cut is not None:
        try:
            start, length = (float(v) for v in str(args.link_cut).split(","))
        except ValueError:
            raise ValueError(
                f"--link-cut must be START,LENGTH (s of plant time), got {args.link_cut!r}"
            ) from None
        cut = cut_steps(start, length, args.control_rate_hz)
    spec = ImpairmentSpec(loss[0], loss[-1], steps, seed, *cut)
    return spec if spec.enabled else None


def configs_from_args(args: argparse.Namespace) -> tuple[PlantConfig, ServerConfig]:
    """Turn parsed options into the two config dataclasses (ValueError on bad combinations)."""
    scale = parse_scales(args.vehicle_scale)
    spec = vehicle_spec(args.vehicle, args.vehicle_file, scale)
    family = spec.name
    disturbance = None
    if args.disturbance == "paper":
        disturbance = DisturbanceSpec(
            tuple(args.disturbance_scale * a for a in spec.paper_disturbance),
            hold_s=args.disturbance_hold,
            relative=spec.paper_disturbance_relative,
        )
    noise = parse_sensor_noise(args.sensor_noise)
    plant = PlantConfig(
        vehicle=family,
        vehicle_file=args.vehicle_file,
        vehicle_scale=tuple(scale.items()),
        physics_rate_hz=args.physics_rate_hz,
        uncertainty=parse_uncertainty(args.uncertainty, family),
        disturbance=disturbance,
        noise=noise,
        seed=args.seed,
        initial_position=args.initial_position,
        initial_attitude=args.initial_attitude,
        failsafe_hold_s=args.failsafe_hold,
    )
    spec.initial_state(plant.initial_position, plant.initial_attitude)  # validate early
    timeout = args.command_timeout_ms / 1e3
    if timeout <= 0:
        raise ValueError("--command-timeout-ms must be > 0")
    server = ServerConfig(
        connection=args.mavlink,
        lockstep=args.lockstep,
        control_rate_hz=args.control_rate_hz,
        duration_s=args.duration,
        command_timeout_s=timeout,
        companion_system=args.companion_system,
        companion_component=args.companion_component,
        frame_datagram=args.frame_datagram,
        signing=config_from_options(args.signing_key_file, args.signing_mode),
        autopilot=args.autopilot,
        pilot_arm_s=args.pilot_arm_s,
        impairment=impairment_from_args(args),
    )
    if args.pilot_arm_s is not None and args.autopilot is None:
        raise ValueError("--pilot-arm-s needs --autopilot")
    return plant, server


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``ffb-sitl`` console script."""
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(
        level=getattr(logging, args.log_level),
        stream=sys.stderr,
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
    )
    try:
        plant_cfg, server_cfg = configs_from_args(args)
    except ValueError as exc:
        parser.error(str(exc))
    if args.write_sitl_parm is not None:
        return _write_sitl_parm(args.write_sitl_parm)
    if args.ardupilot_json:
        return _run_ardupilot_json(args, parser, plant_cfg)
    if args.px4_simulator:
        try:
            return _run_px4_simulator(args, plant_cfg)
        except ValueError as exc:
            parser.error(str(exc))
        except OSError as exc:
            print(
                f"ffb-sitl: cannot listen on {args.px4_host}:{args.px4_port}: {exc}",
                file=sys.stderr,
            )
            return 1
    stop = threading.Event()
    try:
        server = PlantServer(plant_cfg, server_cfg, stop=stop)  # binds the link now
    except ValueError as exc:
        parser.error(str(exc))
    except OSError as exc:
        print(f"ffb-sitl: cannot open {server_cfg.connection}: {exc}", file=sys.stderr)
        return 1
    _stop_on_signals(stop)
    return server.run()


if __name__ == "__main__":
    sys.exit(main())
