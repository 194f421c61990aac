"""The plant's scenario options, written once for ``ffb-sitl`` and for ``ffb demo``.

``ffb demo`` starts the plant and forwards these options to it, so both command
lines offer them with the same names, defaults, value checks and help: each
parser adds them from :data:`PLANT_OPTIONS` with :func:`add_plant_options`.
They describe the simulated world the two sides agree on (uncertainty,
disturbance, sensor noise, seed, link impairment), so they live beside the other
contracts, not in either side.

Units: seconds of plant time, milliseconds of plant time, probabilities per
packet; the noise standard deviations in rad, rad/s, m and m/s.
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Any


def nonneg_float(text: str) -> float:
    """An argparse type: a finite number >= 0."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not (math.isfinite(value) and value >= 0):
        raise argparse.ArgumentTypeError(f"expected a finite number >= 0, got {text!r}")
    return value


@dataclass(frozen=True)
class PlantOption:
    """One command-line option of the plant (the arguments of ``add_argument``)."""

    flag: str
    help: str
    default: Any = None
    metavar: str | None = None
    type: Callable[[str], Any] | None = None
    choices: tuple[str, ...] | None = None

    @property
    def dest(self) -> str:
        """The attribute name argparse gives the option (``--link-loss`` -> ``link_loss``)."""
        return self.flag.lstrip("-").replace("-", "_")


#: Every option ``ffb demo`` forwards to ``ffb-sitl``, in help order.
PLANT_OPTIONS: tuple[PlantOption, ...] = (
    PlantOption(
        "--uncertainty",
        "multiplicative uncertainty Delta^2 (trainer: on every voltage; tri-rotor: on every "
        "thrust-vector component w^2 sin a, w^2 cos a): the paper's sample, none, "
        "Delta = 1 + a/(s+b), or explicit Delta^2 coefficients like 1,3.504,3.07/1,1.1919,0.9206 "
        "(default none)",
        default="none",
        metavar="paper|none|a,b|NUM/DEN",
    ),
    PlantOption(
        "--disturbance",
        "input disturbance: paper = tri-rotor +-10%% of the thrust vector's deviation from trim "
        "(rho_trim + (1 + d)(rho - rho_trim), |d| <= 0.1, per component), "
        "trainer +-1 V, piecewise constant (default none)",
        default="none",
        choices=("paper", "none"),
    ),
    PlantOption(
        "--disturbance-hold",
        "seconds of plant time each disturbance value is held (default 1)",
        default=1.0,
        metavar="S",
        type=nonneg_float,
    ),
    PlantOption(
        "--disturbance-scale",
        "with --disturbance paper: multiply the paper's amplitude by K (default 1)",
        default=1.0,
        metavar="K",
        type=nonneg_float,
    ),
    PlantOption(
        "--sensor-noise",
        "std devs on the published attitude (rad), rates (rad/s, also the gyro), position (m), "
        "velocity (m/s); for an autopilot's physics (ffb-sitl --ardupilot-json, "
        "--px4-simulator) also accel (m/s^2), static pressure (Pa), magnetic field (gauss)",
        default="none",
        metavar="none|A,R,P,V[,ACC,BARO,MAG]",
    ),
    PlantOption(
        "--seed",
        "seed of every random stream of the plant (default 0)",
        default=0,
        metavar="N",
        type=int,
    ),
    PlantOption(
        "--link-loss",
        "probability per packet that the link loses it: one number for both directions, "
        "or commands,state frames (default 0; lockstep: a lost command holds the last one)",
        default="0",
        metavar="P|PC,PS",
    ),
    PlantOption(
        "--link-delay-frames",
        "apply every command N control periods of plant time later (default 0)",
        default=0,
        metavar="N",
        type=int,
    ),
    PlantOption(
        "--link-delay-ms",
        "apply every command MS ms of plant time later, a whole number of physics steps "
        "(default 0; not with --link-delay-frames)",
        default=0.0,
        metavar="MS",
        type=nonneg_float,
    ),
    PlantOption(
        "--link-seed",
        "seed of the link's loss decisions (default: --seed)",
        default=None,
        metavar="S",
        type=int,
    ),
)


def add_plant_options(
    parser: argparse.ArgumentParser | argparse._ArgumentGroup,
    options: Iterable[PlantOption] = PLANT_OPTIONS,
) -> None:
    """Add ``options`` (default: all of :data:`PLANT_OPTIONS`) to ``parser``."""
    for opt in options:
        kwargs: dict[str, Any] = {"default": opt.default, "help": opt.help}
        if opt.metavar is not None:
            kwargs["metavar"] = opt.metavar
        if opt.type is not None:
            kwargs["type"] = opt.type
        if opt.choices is not None:
            kwargs["choices"] = opt.choices
        parser.add_argument(opt.flag, **kwargs)
