"""Campaign specification: a TOML file loaded into frozen dataclasses, and the per-run sample.

A spec names the vehicle and loop, the trajectory and its duration, the factors
(each a constant, a grid or a distribution), the pass criteria and a master
seed. :func:`run_params` turns ``(spec, index)`` into the :class:`RunParams` of
one run: a pure function, so any run can be recomputed from the spec alone.

Pairing of modes: the ``mode`` factor is crossed with the samples, run
``index`` uses sample ``index // len(modes)`` and mode ``modes[index % len(modes)]``,
so Ff/Fb and feedback-only fly the same uncertainty, disturbance and noise.

Grid factors are crossed (mixed radix over the sample number, first factor
fastest); distribution factors are drawn from a generator seeded by
``(seed, sample, crc32(factor name))``, so adding a factor never changes the
draws of the others.

Frames and units: initial offsets in the paper's earth NWU frame (m, z up);
noise standard deviations in rad, rad/s, m, m/s; disturbance hold in s of plant
time; the disturbance scale multiplies the paper's amplitude (tri-rotor
+-10 % of the thrust vector's deviation from trim, trainer +-1 V). Link loss
is a probability per packet (``link_loss`` both directions, or
``link_loss_command`` / ``link_loss_state`` one each, not mixed); link delay
in whole control frames or whole ms of plant time (one of the two); the
``plant_*_scale`` factors multiply the plant's vehicle parameters while the
companion keeps the nominal vehicle (dimensionless, > 0).
"""

from __future__ import annotations

import math
import tomllib
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from vehicle_defs.scaling import SCALABLE

VEHICLES = ("trirotor", "quadrotor")
MODES = ("ffb", "fb")
DISTRIBUTIONS = ("uniform", "loguniform", "normal", "choice", "grid")

#: Factor name -> (kind, default). ``kind`` "float" or "str".
FACTORS: dict[str, tuple[str, Any]] = {
    "uncertainty": ("str", "none"),  # none | paper | family (Delta = 1 + a/(s+b)) | NUM/DEN
    "delta_a": ("float", 0.0),  # the family's a (1/s), used when uncertainty = family
    "delta_b": ("float", 1.0),  # the family's b (1/s), > 0
    "disturbance_scale": ("float", 0.0),  # times the paper's amplitude; 0 = no disturbance
    "disturbance_hold_s": ("float", 1.0),
    "noise_attitude_rad": ("float", 0.0),
    "noise_rate_rad_s": ("float", 0.0),
    "noise_position_m": ("float", 0.0),
    "noise_velocity_m_s": ("float", 0.0),
    "offset_x_m": ("float", 0.0),
    "offset_y_m": ("float", 0.0),
    "offset_z_m": ("float", 0.0),
    "link_loss": ("float", 0.0),  # probability per packet, both directions
    "link_loss_command": ("float", 0.0),  # companion -> plant only
    "link_loss_state": ("float", 0.0),  # plant -> companion only
    "link_delay_frames": ("float", 0.0),  # whole control periods of plant time
    "link_delay_ms": ("float", 0.0),  # whole ms of plant time
    "plant_mass_scale": ("float", 1.0),  # the plant's mass / the nominal (tri-rotor)
    "plant_inertia_scale": ("float", 1.0),  # all three axes
    "plant_arm_scale": ("float", 1.0),
    "plant_kf_scale": ("float", 1.0),  # rotor thrust coefficient
    "plant_kt_scale": ("float", 1.0),  # rotor drag-torque coefficient
}

#: Scale factors, by the vehicle parameter they multiply (:mod:`vehicle_defs.scaling`).
SCALE_FACTORS = {f"plant_{n}_scale": n for n in SCALABLE}
#: Bounded factors: name -> (low, high, low excluded, whole numbers only). Every value
#: (a continuous distribution's two bounds) must lie within; ``normal`` is unbounded, so refused.
BOUNDS: dict[str, tuple[float, float, bool, bool]] = {
    "link_loss": (0.0, 1.0, False, False),
    "link_loss_command": (0.0, 1.0, False, False),
    "link_loss_state": (0.0, 1.0, False, False),
    "link_delay_frames": (0.0, 1000.0, False, True),
    "link_delay_ms": (0.0, 10000.0, False, True),
    **{f: (0.0, math.inf, True, False) for f in SCALE_FACTORS},
}

EXAMPLE_SPEC = """\
# ffb campaign spec: many lockstep closed loops over the uncertainty set.
# Every run is a pure function of this file and its index.

[campaign]
name = "trirotor-helix-robustness"
runs = 200                  # default number of runs (--runs overrides)
seed = 2017                 # master seed: factor draws and the plant's random streams

[vehicle]
name = "trirotor"           # trirotor | quadrotor (the trainer)
rate_hz = 250               # control rate (Hz); the plant integrates at 1 kHz

[trajectory]
name = "helix"              # the vehicle's ffb demo trajectory: helix (tri-rotor), square (trainer)
duration_s = 25.0           # flight length, s of plant time

[factors]
# mode is crossed with the samples: run i flies sample i // 2 in mode ["ffb", "fb"][i % 2]
mode = ["ffb", "fb"]
# each other factor: a constant, {grid = [...]}, {choice = [...]},
# {uniform = [lo, hi]}, {loguniform = [lo, hi]} or {normal = [mean, sd]}
uncertainty = "family"      # none | paper | family (Delta = 1 + a/(s+b)) | "NUM/DEN" Delta^2
delta_a = {uniform = [0.0, 2.5]}    # 1/s; Delta(0) = 1 + a/b (the paper's sample: Delta(0)^2 = 3.33)
delta_b = {uniform = [0.3, 1.5]}    # 1/s, > 0
disturbance_scale = {choice = [0.0, 1.0, 2.0]}   # x the paper's +-10 % (0 = none)
disturbance_hold_s = {uniform = [0.5, 2.0]}      # s of plant time per disturbance value
noise_position_m = {uniform = [0.0, 0.005]}      # sd on the published position, m
noise_attitude_rad = 0.0
offset_z_m = {uniform = [-0.1, 0.1]}             # initial offset, earth NWU, m
# Uncomment to add them (off in this example, whose measured results are in docs/campaigns.md):
# the link: the plant loses and delays packets in plant time, seeded from the run's seed
# link_loss = {uniform = [0.0, 0.05]}      # probability per packet, both directions
#                                          # (or link_loss_command / link_loss_state: one each)
# link_delay_frames = {choice = [0, 1, 2]} # whole control periods (or link_delay_ms: whole ms)
# the plant's parameters against the nominal ones the companion flies with (factors > 0)
# plant_mass_scale = {uniform = [0.9, 1.1]}
# plant_inertia_scale = {uniform = [0.8, 1.2]}     # all three axes
# plant_kf_scale = {uniform = [0.95, 1.05]}        # rotor thrust coefficient
# (also plant_arm_scale, plant_kt_scale: arm length, rotor drag-torque coefficient)

[criteria]
model_match_max_m = 0.10    # largest |y - y_nominal| over x, y, z after settle_s (m)
model_match_max_rad = 0.2   # same over roll, pitch, yaw (rad)
settle_s = 2.0              # s
no_failsafe = true
no_saturation = false
"""


@dataclass(frozen=True)
class Factor:
    """One factor: a constant (``dist = "const"``), a grid, or a distribution.

    ``args`` holds the constant, the grid or choice values, or the distribution's
    two parameters.
    """

    name: str
    dist: str
    args: tuple

    @property
    def grid_size(self) -> int:
        """Number of grid points (1 unless a grid)."""
        return len(self.args) if self.dist == "grid" else 1


@dataclass(frozen=True)
class Criteria:
    """Pass criteria of one run.

    Attributes:
        model_match_max_m: bound on ``|y - y_nominal|`` of x, y, z after ``settle_s`` (m).
        model_match_max_rad: bound on the same for the angles (rad).
        settle_s: figures are measured after this many seconds (s).
        no_failsafe: a run that entered the companion's failsafe fails.
        no_saturation: a run with a saturated actuator step fails.
    """

    model_match_max_m: float = 0.05
    model_match_max_rad: float = 0.2
    settle_s: float = 2.0
    no_failsafe: bool = True
    no_saturation: bool = False


@dataclass(frozen=True)
class CampaignSpec:
    """A whole campaign (see the module docstring and ``ffb campaign --example``)."""

    name: str = "campaign"
    runs: int = 8
    seed: int = 0
    vehicle: str = "trirotor"
    rate_hz: float = 250.0
    trajectory: str = ""
    duration_s: float = 25.0
    modes: tuple[str, ...] = ("ffb",)
    factors: tuple[Factor, ...] = ()
    criteria: Criteria = field(default_factory=Criteria)

    def __post_init__(self) -> None:
        if self.vehicle not in VEHICLES:
            raise ValueError(f"vehicle must be one of {', '.join(VEHICLES)}, got {self.vehicle!r}")
        if not self.modes or any(m not in MODES for m in self.modes):
            raise ValueError(f"factors.mode must be a non-empty list of {MODES}, got {self.modes}")
        if not (isinstance(self.runs, int) and self.runs > 0):
            raise ValueError(f"campaign.runs must be a positive integer, got {self.runs!r}")
        if not (isinstance(self.seed, int) and self.seed >= 0):
            raise ValueError(f"campaign.seed must be an integer >= 0, got {self.seed!r}")
        if not (math.isfinite(self.duration_s) and 0 < self.duration_s <= 3600):
            raise ValueError(f"trajectory.duration_s must be in (0, 3600] s, got {self.duration_s}")
        if not (self.rate_hz > 0 and float(1e6 / self.rate_hz).is_integer()):
            raise ValueError(f"vehicle.rate_hz must divide 10^6, got {self.rate_hz}")
        default = "helix" if self.vehicle == "trirotor" else "square"
        if self.trajectory not in ("", default):
            raise ValueError(
                f"trajectory.name: a campaign flies the {self.vehicle}'s trajectory of ffb demo "
                f"({default!r}), got {self.trajectory!r}"
            )
        if 1000 % int(self.rate_hz):
            raise ValueError(
                f"vehicle.rate_hz must divide the 1 kHz physics rate, got {self.rate_hz}"
            )

    @property
    def trajectory_name(self) -> str:
        """The trajectory (the vehicle's default when unset)."""
        if self.trajectory:
            return self.trajectory
        return "helix" if self.vehicle == "trirotor" else "square"

    @property
    def grid_points(self) -> int:
        """Product of the grid sizes: samples per full sweep of the grid."""
        return math.prod(f.grid_size for f in self.factors)

    def factor(self, name: str) -> Factor | None:
        """The factor called ``name``, if the spec has it."""
        return next((f for f in self.factors if f.name == name), None)


@dataclass(frozen=True)
class RunParams:
    """Everything one run needs, derived from ``(spec, index)``.

    ``plant_seed`` seeds the plant's disturbance and noise streams. Units as in
    the module docstring.
    """

    index: int
    sample: int
    mode: str
    plant_seed: int
    values: dict[str, Any]

    def uncertainty_option(self, vehicle: str) -> str:
        """The ``--uncertainty`` option of ``ffb-sitl`` / ``ffb demo`` for this run."""
        u = str(self.values["uncertainty"])
        if u == "family":
            a, b = float(self.values["delta_a"]), float(self.values["delta_b"])
            return f"{a!r},{b!r}"
        return u

    @property
    def initial_offset(self) -> tuple[float, float, float]:
        """Initial position offset from the trajectory's start, earth NWU (m)."""
        v = self.values
        return (float(v["offset_x_m"]), float(v["offset_y_m"]), float(v["offset_z_m"]))

    @property
    def link_loss(self) -> tuple[float, float]:
        """Loss probability per packet: commands (companion to plant), state frames."""
        v = self.values  # the spec gives either link_loss or the per-direction factors
        both = float(v["link_loss"])
        return both + float(v["link_loss_command"]), both + float(v["link_loss_state"])

    @property
    def plant_scale(self) -> dict[str, float]:
        """The plant's vehicle-parameter factors (parameter name -> factor), ones left out."""
        out = {p: float(self.values[f]) for f, p in SCALE_FACTORS.items()}
        return {p: k for p, k in out.items() if k != 1.0}

    @property
    def noise(self) -> tuple[float, float, float, float]:
        """Sensor noise sds: attitude (rad), rates (rad/s), position (m), velocity (m/s)."""
        v = self.values
        return tuple(
            float(v[k])
            for k in (
                "noise_attitude_rad",
                "noise_rate_rad_s",
                "noise_position_m",
                "noise_velocity_m_s",
            )
        )  # type: ignore[return-value]


def _factor(name: str, raw: Any) -> Factor:
    kind = FACTORS[name][0]

    def check(v: Any) -> Any:
        if kind == "float":
            if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
                raise ValueError(f"factor {name}: values must be finite numbers, got {v!r}")
            return float(v)
        if not isinstance(v, str):
            raise ValueError(f"factor {name}: values must be strings, got {v!r}")
        return v

    if isinstance(raw, dict):
        if len(raw) != 1 or next(iter(raw)) not in DISTRIBUTIONS:
            raise ValueError(
                f"factor {name}: give one of {', '.join(DISTRIBUTIONS)} as the key, got {raw!r}"
            )
        dist, args = next(iter(raw.items()))
        if not isinstance(args, list) or not args:
            raise ValueError(f"factor {name}: {dist} needs a non-empty list, got {args!r}")
        args = tuple(check(a) for a in args)
        if dist in ("uniform", "loguniform", "normal"):
            if kind != "float" or len(args) != 2:
                raise ValueError(f"factor {name}: {dist} needs two numbers, got {list(args)}")
            lo, hi = args
            if dist == "uniform" and not lo <= hi:
                raise ValueError(f"factor {name}: uniform needs lo <= hi, got {list(args)}")
            if dist == "loguniform" and not 0 < lo <= hi:
                raise ValueError(f"factor {name}: loguniform needs 0 < lo <= hi, got {list(args)}")
            if dist == "normal" and hi < 0:
                raise ValueError(f"factor {name}: normal needs sd >= 0, got {list(args)}")
        return _bounded(Factor(name, dist, args))
    if isinstance(raw, list):
        raise ValueError(f"factor {name}: write a list as {{grid = [...]}} or {{choice = [...]}}")
    return _bounded(Factor(name, "const", (check(raw),)))


def _bounded(f: Factor) -> Factor:
    """``f`` if its values stay within :data:`BOUNDS` (a ValueError naming the factor otherwise)."""
    if f.name not in BOUNDS:
        return f
    lo, hi, open_low, whole = BOUNDS[f.name]
    if f.dist == "normal":
        raise ValueError(f"factor {f.name}: normal is unbounded; use uniform or loguniform")
    if whole and f.dist in ("uniform", "loguniform"):
        raise ValueError(f"factor {f.name}: whole numbers only; use a constant, grid or choice")
    for v in f.args:
        inside = (lo < v if open_low else lo <= v) and v <= hi
        if not inside or (whole and not float(v).is_integer()):
            what = "whole numbers" if whole else "numbers"
            where = f"{'(' if open_low else '['}{lo:g}, {hi:g}]"
            raise ValueError(f"factor {f.name}: {what} in {where} expected, got {v!r}")
    return f


def _table(doc: dict, key: str, allowed: set[str]) -> dict:
    t = doc.get(key, {})
    if not isinstance(t, dict):
        raise ValueError(f"[{key}] must be a table")
    unknown = set(t) - allowed
    if unknown:
        raise ValueError(
            f"unknown key(s) in [{key}]: {', '.join(sorted(unknown))} (known: {', '.join(sorted(allowed))})"
        )
    return t


def spec_from_dict(doc: dict) -> CampaignSpec:
    """Build and validate a :class:`CampaignSpec` from a parsed TOML document.

    Raises:
        ValueError: naming the table and key of the problem.
    """
    unknown = set(doc) - {"campaign", "vehicle", "trajectory", "factors", "criteria"}
    if unknown:
        raise ValueError(f"unknown table(s): {', '.join(sorted(unknown))}")
    c = _table(doc, "campaign", {"name", "runs", "seed"})
    v = _table(doc, "vehicle", {"name", "rate_hz"})
    t = _table(doc, "trajectory", {"name", "duration_s"})
    f = _table(doc, "factors", set(FACTORS) | {"mode"})
    k = _table(doc, "criteria", set(Criteria.__dataclass_fields__))
    modes = f.get("mode", ["ffb"])
    if isinstance(modes, str):
        modes = [modes]
    factors = tuple(_factor(n, f[n]) for n in FACTORS if n in f)
    u = next((x for x in factors if x.name == "uncertainty"), None)
    if u is not None:
        for val in u.args if u.dist in ("grid", "choice", "const") else ():
            if val not in ("none", "paper", "family") and "/" not in val:
                raise ValueError(
                    f"factor uncertainty: none, paper, family or NUM/DEN coefficients, got {val!r}"
                )
    given = {x.name for x in factors}
    for pair in (
        ("link_loss", "link_loss_command"),
        ("link_loss", "link_loss_state"),
        ("link_delay_frames", "link_delay_ms"),
    ):
        if set(pair) <= given:
            raise ValueError(f"factors {pair[0]} and {pair[1]}: give one of the two")
    if v.get("name", "trirotor") == "quadrotor" and "plant_mass_scale" in given:
        raise ValueError("factor plant_mass_scale: the quadrotor trainer has no mass parameter")
    try:
        criteria = Criteria(**k)
    except TypeError as exc:
        raise ValueError(f"[criteria]: {exc}") from None
    return CampaignSpec(
        name=str(c.get("name", "campaign")),
        runs=c.get("runs", 8),
        seed=c.get("seed", 0),
        vehicle=v.get("name", "trirotor"),
        rate_hz=float(v.get("rate_hz", 250.0)),
        trajectory=str(t.get("name", "")),
        duration_s=float(t.get("duration_s", 25.0)),
        modes=tuple(modes),
        factors=factors,
        criteria=criteria,
    )


def load_spec(path: str | Path) -> CampaignSpec:
    """Read a spec file (TOML). Raises ``ValueError`` with the file name on any problem."""
    p = Path(path)
    try:
        doc = tomllib.loads(p.read_text())
    except FileNotFoundError:
        raise ValueError(f"campaign spec {p} does not exist") from None
    except tomllib.TOMLDecodeError as exc:
        raise ValueError(f"campaign spec {p} is not valid TOML: {exc}") from None
    try:
        return spec_from_dict(doc)
    except ValueError as exc:
        raise ValueError(f"campaign spec {p}: {exc}") from None


def _draw(f: Factor, rng: np.random.Generator) -> Any:
    if f.dist == "choice":
        return f.args[int(rng.integers(len(f.args)))]
    lo, hi = f.args
    if f.dist == "uniform":
        return float(rng.uniform(lo, hi))
    if f.dist == "loguniform":
        return float(math.exp(rng.uniform(math.log(lo), math.log(hi))))
    return float(rng.normal(lo, hi))


def run_params(spec: CampaignSpec, index: int) -> RunParams:
    """The parameters of run ``index`` (0-based): pure, deterministic, independent of other runs."""
    if not (isinstance(index, int) and index >= 0):
        raise ValueError(f"run index must be an integer >= 0, got {index!r}")
    n_modes = len(spec.modes)
    sample, mode = divmod(index, n_modes)
    mode_name = spec.modes[mode]
    values: dict[str, Any] = {name: default for name, (_, default) in FACTORS.items()}
    radix = sample
    for f in spec.factors:
        if f.dist == "const":
            values[f.name] = f.args[0]
        elif f.dist == "grid":
            radix, pos = divmod(radix, len(f.args))
            values[f.name] = f.args[pos]
        else:
            seq = np.random.SeedSequence([spec.seed, sample, zlib.crc32(f.name.encode())])
            values[f.name] = _draw(f, np.random.default_rng(seq))
    plant_seed = int(np.random.SeedSequence([spec.seed, sample]).generate_state(1)[0])
    return RunParams(
        index=index, sample=sample, mode=mode_name, plant_seed=plant_seed, values=values
    )
