"""``ffb export ardupilot-lua``: the ArduPilot Lua script with the vehicle's channel map and limits."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from companion.ardupilot import LuaConfig, render_script
from companion.px4_airframe import register as register_px4_airframe

#: Normalised range per control of each vehicle (the ffb wire contract, docs/CONTRACTS.md):
#: tri-rotor motor speeds in [0, 1], servo angles in [-1, 1]; trainer voltages in [-1, 1].
VEHICLE_RANGES = {
    "trirotor": ((0.0, 0.0, 0.0, -1.0, -1.0, -1.0), (1.0,) * 6),
    "quadrotor": ((-1.0,) * 4, (1.0,) * 4),
}


def _int_list(text: str) -> tuple[int, ...]:
    try:
        return tuple(int(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected comma-separated integers, got {text!r}"
        ) from None


def lua_config(args: argparse.Namespace) -> LuaConfig:
    """The :class:`LuaConfig` of the parsed options (ValueError on bad combinations)."""
    lo, hi = VEHICLE_RANGES[args.vehicle]
    n = len(lo)
    channels = args.channels or tuple(range(1, n + 1))
    if len(channels) != n:
        raise ValueError(
            f"--channels needs {n} SERVO numbers for the {args.vehicle}, got {len(channels)}"
        )

    def per_channel(values: tuple[int, ...], name: str) -> tuple[int, ...]:
        if len(values) == 1:
            return values * n
        if len(values) != n:
            raise ValueError(f"{name} needs 1 or {n} values, got {len(values)}")
        return values

    return LuaConfig(
        channels=channels,
        norm_min=lo,
        norm_max=hi,
        pwm_min=per_channel(args.pwm_min, "--pwm-min"),
        pwm_max=per_channel(args.pwm_max, "--pwm-max"),
        timeout_ms=args.timeout_ms,
        target_system=args.target_system,
        require_armed=not args.allow_disarmed,
    )


def _run(args: argparse.Namespace) -> int:
    try:
        text = render_script(lua_config(args))
    except ValueError as exc:
        print(f"ffb export: error: {exc}", file=sys.stderr)
        return 2
    if args.out:
        Path(args.out).write_text(text, encoding="utf-8")
    else:
        sys.stdout.write(text)
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    """Add ``ffb export ardupilot-lua``."""
    p = sub.add_parser("export", help="export files for an autopilot (the ArduPilot Lua script)")
    what = p.add_subparsers(dest="what", metavar="WHAT")
    lua = what.add_parser(
        "ardupilot-lua",
        help="the Lua script that writes the companion's setpoints to ArduPilot's outputs",
        description="Write the ArduPilot Lua script (copy it to APM/scripts/ on the vehicle, "
        "SCR_ENABLE=1) with the vehicle's channel map and limits. docs/autopilot.md.",
    )
    lua.add_argument(
        "--vehicle",
        choices=tuple(VEHICLE_RANGES),
        default="trirotor",
        help="vehicle whose controls are mapped (default trirotor: 3 motors, 3 servos)",
    )
    lua.add_argument("--out", metavar="FILE", help="write here (default: stdout)")
    lua.add_argument(
        "--channels",
        type=_int_list,
        default=None,
        metavar="N,N,...",
        help="SERVOn output per control, 1-based (default 1,2,...)",
    )
    for end, where, pwm in (("min", "bottom", 1000), ("max", "top", 2000)):
        lua.add_argument(
            f"--pwm-{end}",
            type=_int_list,
            default=(pwm,),
            metavar="US[,US...]",
            help=f"PWM at the {where} of each control's range, one or one per channel, us "
            f"(default {pwm})",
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
        "--allow-disarmed",
        action="store_true",
        help="write outputs while disarmed too (bench tests with propellers off)",
    )
    lua.set_defaults(func=_run)
    register_px4_airframe(what)
    p.set_defaults(func=lambda args: (p.print_help(), 2)[1])
