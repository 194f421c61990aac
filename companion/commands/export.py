"""``ffb export ardupilot-lua``: the ArduPilot Lua script and its ``.parm`` from a vehicle file.

Channels, normalised ranges, PWM limits and release PWM come from the vehicle file's
output map (``[[outputs]]``, :mod:`vehicle_defs.outputs`), the map the plant reads too;
``--channels``/``--pwm-min``/``--pwm-max`` override it (then the plant, which reads the
file, no longer agrees with the script: a warning says so).
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

from companion.ardupilot import SCRIPT_NAME, LuaConfig, lua_config_for, render_script
from companion.ardupilot.parameters import render_parm, route_parameters
from companion.px4_airframe import register as register_px4_airframe
from vehicle_defs import VehicleFile, VehicleFileError, bundled_names, resolve


def _int_list(text: str) -> tuple[int, ...]:
    try:
        return tuple(int(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected comma-separated integers, got {text!r}"
        ) from None


def export_vehicle(args: argparse.Namespace) -> VehicleFile:
    """The vehicle of ``--vehicle``/``--vehicle-file`` (VehicleFileError naming the problem)."""
    return resolve(args.vehicle, args.vehicle_file)


def lua_config(args: argparse.Namespace, vehicle: VehicleFile | None = None) -> LuaConfig:
    """The :class:`LuaConfig` of the parsed options (ValueError on bad combinations)."""
    vehicle = vehicle or export_vehicle(args)
    cfg = lua_config_for(
        vehicle,
        timeout_ms=args.timeout_ms,
        target_system=args.target_system,
        require_armed=not args.allow_disarmed,
    )
    n = len(cfg.channels)

    def per_channel(values: tuple[int, ...] | None, name: str) -> tuple[int, ...] | None:
        if values is None:
            return None
        if len(values) == 1:
            return values * n
        if len(values) != n:
            raise ValueError(f"{name} needs 1 or {n} values, got {len(values)}")
        return values

    if args.channels is not None and len(args.channels) != n:
        raise ValueError(
            f"--channels needs {n} SERVO numbers for the {vehicle.family}, got {len(args.channels)}"
        )
    overrides = {
        "channels": args.channels,
        "pwm_min": per_channel(args.pwm_min, "--pwm-min"),
        "pwm_max": per_channel(args.pwm_max, "--pwm-max"),
    }
    overrides = {k: v for k, v in overrides.items() if v is not None}
    if not overrides:
        return cfg
    cfg = dataclasses.replace(cfg, **overrides)
    # a two-sided output is released at the centre of its (overridden) PWM range
    release = tuple(
        0 if r == 0 else round(0.5 * (lo + hi))
        for r, lo, hi in zip(cfg.release_pwm, cfg.pwm_min, cfg.pwm_max)
    )
    return dataclasses.replace(cfg, release_pwm=release)


def _destinations(args: argparse.Namespace) -> tuple[Path | None, Path | None]:
    """Where the script and the ``.parm`` go (None: the script to stdout / no ``.parm``)."""
    script: Path | None = None
    parm: Path | None = Path(args.parm) if args.parm else None
    if args.out:
        out = Path(args.out)
        script = out / SCRIPT_NAME if out.is_dir() or args.out.endswith("/") else out
        if parm is None:
            parm = script.with_suffix(".parm")
    return script, parm


def _run(args: argparse.Namespace) -> int:
    try:
        vehicle = export_vehicle(args)
        cfg = lua_config(args, vehicle)
        text = render_script(cfg)
        parm_text = render_parm(route_parameters(vehicle, cfg, args.serial_port))
    except (ValueError, VehicleFileError) as exc:
        print(f"ffb export: error: {exc}", file=sys.stderr)
        return 2
    if args.channels or args.pwm_min or args.pwm_max:
        print(
            f"ffb export: warning: the script's map differs from {vehicle.source}'s [[outputs]] "
            "(the plant reads the file)",
            file=sys.stderr,
        )
    script, parm = _destinations(args)
    if script is not None:
        script.parent.mkdir(parents=True, exist_ok=True)
        script.write_text(text, encoding="utf-8")
    else:
        sys.stdout.write(text)
    if parm is not None:
        parm.parent.mkdir(parents=True, exist_ok=True)
        parm.write_text(parm_text, encoding="utf-8")
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    """Add ``ffb export ardupilot-lua``."""
    p = sub.add_parser("export", help="export files for an autopilot (the ArduPilot Lua script)")
    what = p.add_subparsers(dest="what", metavar="WHAT")
    lua = what.add_parser(
        "ardupilot-lua",
        help="the Lua script that writes the companion's setpoints to ArduPilot's outputs",
        description="Write the ArduPilot Lua script (copy it to APM/scripts/ on the vehicle) "
        "with the vehicle file's channel map and PWM limits, and the parameters it needs "
        "(a .parm: load it, reboot). docs/autopilot.md.",
    )
    lua.add_argument(
        "--vehicle",
        default=None,
        metavar="NAME",
        help=f"bundled vehicle ({', '.join(bundled_names())}; default trirotor, or with "
        "--vehicle-file the file's family)",
    )
    lua.add_argument(
        "--vehicle-file",
        metavar="FILE.toml",
        default=None,
        help="vehicle file whose [[outputs]] map is written (the map the plant reads)",
    )
    lua.add_argument(
        "--out",
        metavar="FILE|DIR/",
        help=f"write the script here (a directory: DIR/{SCRIPT_NAME}) and the .parm beside it "
        "(default: the script to stdout, no .parm)",
    )
    lua.add_argument(
        "--parm", metavar="FILE", help="write the parameters here (default: beside --out)"
    )
    lua.add_argument(
        "--channels",
        type=_int_list,
        default=None,
        metavar="N,N,...",
        help="override the file's SERVOn output per control, 1-based",
    )
    for end, where in (("min", "bottom"), ("max", "top")):
        lua.add_argument(
            f"--pwm-{end}",
            type=_int_list,
            default=None,
            metavar="US[,US...]",
            help=f"override the file's PWM at the {where} of each control's range, one or "
            "one per channel, us",
        )
    lua.add_argument(
        "--timeout-ms",
        type=int,
        default=100,
        help="each write holds this long; a silent companion releases the outputs "
        "after it, ms (default 100)",
    )
    lua.add_argument(
        "--target-system", type=int, default=1, help="the vehicle's SYSID_THISMAV (default 1)"
    )
    lua.add_argument(
        "--serial-port",
        type=int,
        default=2,
        metavar="N",
        help="SERIALn the companion is wired to, set to MAVLink 2 in the .parm (default 2, TELEM2)",
    )
    lua.add_argument(
        "--allow-disarmed",
        action="store_true",
        help="write outputs while disarmed too (bench tests with propellers off)",
    )
    lua.set_defaults(func=_run)
    register_px4_airframe(what)
    p.set_defaults(func=lambda args: (p.print_help(), 2)[1])
