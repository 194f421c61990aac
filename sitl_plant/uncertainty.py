"""Model error the plant applies to itself: input uncertainty, input disturbances, sensor noise.

* Multiplicative uncertainty ``Delta^2(s)`` on a trim-relative signal, each
  channel filtered separately (docs/CONTRACTS.md): on the trainer's voltages
  (:class:`InputFilter`, discretised exactly with a zero-order hold at the
  physics step, its output held over each sub-step), on the tri-rotor's thrust
  vector ``rho`` (:meth:`UncertaintySpec.companion_form`, a continuous
  realisation integrated with the rigid body by the model's RK4).
  ``Delta = 1 + a/(s + b)`` or explicit ``Delta^2`` coefficients; the paper's
  samples are the presets.
* Input disturbances: piecewise-constant offsets, uniform in ``+-amplitude`` per
  channel, redrawn every ``hold_s`` seconds of plant time from a seeded RNG.
* Sensor noise: zero-mean Gaussian on the published state only (the true state
  is never perturbed), from its own seeded RNG stream (:class:`SensorNoise`);
  the instruments a physics backend serves an autopilot (accelerometer,
  barometer, magnetometer, :mod:`sitl_plant.sensors`) take theirs from a third
  stream of the same seed (:class:`InstrumentNoise`), so enabling them never
  changes the published state's noise.

All randomness comes from ``numpy.random.Generator`` streams spawned from one
seed, and every draw is tied to plant time, so a run is reproducible.
"""

from __future__ import annotations

import math
import operator
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

#: The paper's uncertainty samples, ``Delta^2`` as (num, den), descending powers of s.
PAPER_DELTA2 = {
    "trirotor": ((1.0, 3.504, 3.07), (1.0, 1.1919, 0.9206)),
    # quadrotor: Delta = (s + 1.721)/(s + 0.9058), applied squared
    "quadrotor": (
        tuple(np.polymul([1.0, 1.721], [1.0, 1.721])),
        tuple(np.polymul([1.0, 0.9058], [1.0, 0.9058])),
    ),
}


@dataclass(frozen=True)
class UncertaintySpec:
    """Multiplicative input uncertainty ``Delta^2(s) = num(s)/den(s)`` (s in 1/s).

    Coefficients in descending powers of ``s``; the filter must be proper with a
    stable denominator.
    """

    num: tuple[float, ...]
    den: tuple[float, ...]

    def __post_init__(self) -> None:
        num, den = np.asarray(self.num, float), np.asarray(self.den, float)
        if (
            num.size == 0
            or den.size == 0
            or not (np.all(np.isfinite(num)) and np.all(np.isfinite(den)))
        ):
            raise ValueError(
                f"uncertainty coefficients must be finite and non-empty, got {self.num}/{self.den}"
            )
        if den[0] == 0.0:
            raise ValueError(f"uncertainty denominator's leading coefficient is 0: {self.den}")
        if num.size > den.size:
            raise ValueError(
                f"uncertainty filter must be proper (deg num <= deg den), got {self.num}/{self.den}"
            )
        if den.size > 1 and np.any(np.roots(den).real >= 0.0):
            raise ValueError(
                f"uncertainty filter must be stable, denominator roots {np.roots(den)}"
            )

    @classmethod
    def from_ab(cls, a: float, b: float) -> UncertaintySpec:
        """``Delta^2`` for ``Delta = 1 + a/(s + b) = (s + a + b)/(s + b)``; needs ``b > 0``, ``a + b > 0``."""
        if not (math.isfinite(a) and math.isfinite(b) and b > 0.0 and a + b > 0.0):
            raise ValueError(
                f"Delta = 1 + a/(s+b) needs finite a, b with b > 0 and a + b > 0, got a={a}, b={b}"
            )
        return cls(num=(1.0, 2.0 * (a + b), (a + b) ** 2), den=(1.0, 2.0 * b, b * b))

    @classmethod
    def paper(cls, vehicle: str) -> UncertaintySpec:
        """The paper's sample for ``vehicle`` ('trirotor' or 'quadrotor')."""
        try:
            num, den = PAPER_DELTA2[vehicle]
        except KeyError:
            raise ValueError(f"no paper uncertainty preset for vehicle {vehicle!r}") from None
        return cls(num=tuple(float(c) for c in num), den=tuple(float(c) for c in den))

    @property
    def dc_gain(self) -> float:
        """``Delta^2(0)``."""
        return float(self.num[-1] / self.den[-1])

    def companion_form(self) -> CompanionForm:
        """The continuous controllable-canonical realisation of ``Delta^2`` (see :class:`CompanionForm`)."""
        den = np.asarray(self.den, float)
        num = np.asarray(self.num, float)
        num = np.concatenate([np.zeros(den.size - num.size), num]) / den[0]
        den = den / den[0]
        d = float(num[0])
        return CompanionForm(
            a=tuple((den[1:]).tolist()), c=tuple((num[1:] - d * den[1:]).tolist()), d=d
        )


@dataclass(frozen=True)
class CompanionForm:
    """``Delta^2(s) = d + (c_1 s^(n-1) + ... + c_n)/(s^n + a_1 s^(n-1) + ... + a_n)`` as a state space.

    For one channel with input ``e`` and state ``z`` (n entries)::

        z_1' = e - (a_1 z_1 + ... + a_n z_n),   z_k' = z_(k-1)  (k = 2..n)
        y    = c_1 z_1 + ... + c_n z_n + d e

    ``z = 0`` is the rest state for ``e = 0``. Time in s.
    """

    a: tuple[float, ...]
    c: tuple[float, ...]
    d: float

    @property
    def order(self) -> int:
        """Number of states per channel."""
        return len(self.a)


def parse_uncertainty(text: str, vehicle: str) -> UncertaintySpec | None:
    """Parse ``paper``, ``none``, ``a,b`` or ``n0,n1,.../d0,d1,...`` (explicit ``Delta^2``)."""
    t = text.strip().lower()
    if t == "none":
        return None
    if t == "paper":
        return UncertaintySpec.paper(vehicle)
    try:
        if "/" in t:
            num_s, den_s = t.split("/", 1)
            return UncertaintySpec(
                tuple(float(c) for c in num_s.split(",")), tuple(float(c) for c in den_s.split(","))
            )
        parts = [float(c) for c in t.split(",")]
    except ValueError:
        raise ValueError(
            f"--uncertainty must be paper, none, a,b or num/den coefficients, got {text!r}"
        ) from None
    if len(parts) != 2:
        raise ValueError(f"--uncertainty a,b needs exactly two numbers, got {text!r}")
    return UncertaintySpec.from_ab(parts[0], parts[1])


class InputFilter:
    """``Delta^2`` for the inputs, discretised exactly with a zero-order hold at step ``dt`` (s).

    Per channel with trim-relative input ``e`` held over a step and state ``z``
    (``order`` entries, at rest at the start): ``y = C z + D e``, then
    ``z <- A z + B e``. The plant's model applies it
    (:func:`sitl_plant.dynamics.quadrotor_kernel.applied_input_into`); this class
    holds the discretisation (:attr:`matrices`).
    """

    def __init__(self, spec: UncertaintySpec, channels: int, dt: float) -> None:
        if channels < 1 or not (dt > 0):
            raise ValueError(f"InputFilter needs channels >= 1 and dt > 0, got {channels}, {dt}")
        from scipy import signal  # lazy: importing scipy.signal costs ~1 s of ffb-sitl start-up

        a, b, c, d = signal.tf2ss(np.asarray(spec.num, float), np.asarray(spec.den, float))
        if a.size:
            ad, bd, cd, dd, _ = signal.cont2discrete((a, b, c, d), dt, method="zoh")
        else:
            ad, bd, cd, dd = a, b, c, d
        self.channels = channels
        n = ad.shape[0]
        #: ``(A (n x n), B (n), C (n), D)`` of one channel
        self.matrices: tuple[np.ndarray, np.ndarray, np.ndarray, float] = (
            np.asarray(ad, float).reshape(n, n),
            np.asarray(bd, float).reshape(n),
            np.asarray(cd, float).reshape(n),
            float(np.asarray(dd).reshape(-1)[0]),
        )

    @property
    def order(self) -> int:
        """Number of states per channel."""
        return int(self.matrices[1].size)


@dataclass(frozen=True)
class DisturbanceSpec:
    """Piecewise-constant input disturbance: each channel uniform in ``+-amplitude[i]``,
    redrawn every ``hold_s`` seconds of plant time.

    ``relative=False``: an additive offset in the channel's physical unit (trainer: +-1 V).
    ``relative=True``: a fraction of the input itself, ``u (1 + d)`` (tri-rotor: +-10 %
    of each motor-speed and servo-angle input, the paper's "+-10 % of the input").
    """

    amplitude: tuple[float, ...]
    hold_s: float = 1.0
    relative: bool = False

    def __post_init__(self) -> None:
        if not all(math.isfinite(a) and a >= 0 for a in self.amplitude):
            raise ValueError(
                f"disturbance amplitudes must be finite and >= 0, got {self.amplitude}"
            )
        if not (math.isfinite(self.hold_s) and self.hold_s > 0):
            raise ValueError(f"disturbance hold_s must be > 0 s, got {self.hold_s}")


class InputDisturbance:
    """Draws the disturbance of physics step ``k`` (step length ``dt`` s) deterministically."""

    def __init__(self, spec: DisturbanceSpec, rng: np.random.Generator, dt: float) -> None:
        self._amp = np.asarray(spec.amplitude, float)
        self._steps_per_segment = max(1, round(spec.hold_s / dt))
        self._rng = rng
        self._segment = -1
        self._value: list[float] = [0.0] * len(spec.amplitude)

    def at_step(self, k: int) -> list[float]:
        """Offsets for physics step ``k`` (steps are visited in increasing order): a new
        list at each redraw, the same list object until the next one."""
        seg = k // self._steps_per_segment
        while self._segment < seg:
            self._value = (self._rng.uniform(-1.0, 1.0, self._amp.size) * self._amp).tolist()
            self._segment += 1
        return self._value

    def steps_left(self, k: int) -> int:
        """Physics steps from step ``k`` (included) to the next redraw: the steps
        ``k .. k + steps_left(k) - 1`` share the offsets of :meth:`at_step` ``(k)``."""
        return self._steps_per_segment - k % self._steps_per_segment


@dataclass(frozen=True)
class SensorNoiseSpec:
    """Standard deviations of the sensor noise.

    On the published state (paper frames): ``attitude_rad``, ``rate_rad_s`` (also the
    gyro of a physics backend), ``position_m``, ``velocity_m_s``. On the instruments a
    physics backend serves (:mod:`sitl_plant.sensors`): ``accel_m_s2`` (each axis of the
    specific force), ``baro_pa`` (static pressure), ``mag_gauss`` (each axis of the field).
    """

    attitude_rad: float = 0.0
    rate_rad_s: float = 0.0
    position_m: float = 0.0
    velocity_m_s: float = 0.0
    accel_m_s2: float = 0.0
    baro_pa: float = 0.0
    mag_gauss: float = 0.0

    def __post_init__(self) -> None:
        for name in SENSOR_NOISE_FIELDS:
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"sensor noise {name} must be finite and >= 0, got {value!r}")

    @property
    def enabled(self) -> bool:
        """Whether any standard deviation of the published state is non-zero."""
        return any((self.attitude_rad, self.rate_rad_s, self.position_m, self.velocity_m_s))

    @property
    def instruments_enabled(self) -> bool:
        """Whether any standard deviation of the instruments (accel, baro, mag) is non-zero."""
        return any((self.accel_m_s2, self.baro_pa, self.mag_gauss))


#: The fields of :class:`SensorNoiseSpec` in the order ``--sensor-noise`` takes them.
SENSOR_NOISE_FIELDS = (
    "attitude_rad",
    "rate_rad_s",
    "position_m",
    "velocity_m_s",
    "accel_m_s2",
    "baro_pa",
    "mag_gauss",
)


def parse_sensor_noise(text: str) -> SensorNoiseSpec:
    """Parse ``--sensor-noise``: ``none``, ``A,R,P,V`` (published state: attitude rad,
    rates rad/s, position m, velocity m/s) or ``A,R,P,V,ACC,BARO,MAG`` (plus the
    instruments: accel m/s^2, static pressure Pa, magnetic field gauss).

    Raises:
        ValueError: naming the option and what it needs.
    """
    if text.strip().lower() == "none":
        return SensorNoiseSpec()
    try:
        sig = [float(v) for v in text.split(",")]
    except ValueError:
        raise ValueError(
            f"--sensor-noise must be none, A,R,P,V or A,R,P,V,ACC,BARO,MAG, got {text!r}"
        ) from None
    if len(sig) not in (4, 7):
        raise ValueError(
            f"--sensor-noise needs four numbers A,R,P,V or seven A,R,P,V,ACC,BARO,MAG, got {text!r}"
        )
    return SensorNoiseSpec(*sig)


#: rows of 12 normal draws :class:`SensorNoise` takes from its generator at a time
NOISE_BLOCK = 256


class SensorNoise:
    """Adds the noise of :class:`SensorNoiseSpec` to a published 12-vector
    ``(attitude 3, rates 3, position 3, velocity 3)``.

    The generator's normal draws are taken :data:`NOISE_BLOCK` rows of 12 at a time
    and scaled once per block: numpy's ``Generator`` fills an array draw by draw, so
    these are the numbers, in the order, of one draw of 12 per call, and each sum is
    the same IEEE operation as ``y + standard_normal(12) * sigma`` (tested bit for bit).
    """

    def __init__(self, spec: SensorNoiseSpec, rng: np.random.Generator) -> None:
        self._sigma = np.repeat(
            [spec.attitude_rad, spec.rate_rad_s, spec.position_m, spec.velocity_m_s], 3
        )
        self._rng = rng
        self._block = np.zeros((0, 12))  # scaled draws of the current block
        self._rows: list[list[float]] = []  # ... as lists
        self._next = 0

    def apply(self, y: Sequence[float]) -> list[float]:
        """``y + N(0, sigma^2)`` (one row of 12 draws per call).

        Raises:
            ValueError: ``y`` is not a 12-vector.
        """
        if len(y) != 12:
            raise ValueError(f"sensor noise needs the published 12-vector, got {len(y)} values")
        i = self._take()  # first: it may draw a new block
        return list(map(operator.add, y, self._rows[i]))

    def apply_into(self, y: np.ndarray, out: np.ndarray) -> None:
        """:meth:`apply` of the 12-vector array ``y`` into the array ``out`` (the same sums,
        the same draw)."""
        i = self._take()  # first: it may draw a new block
        np.add(y, self._block[i], out=out)

    def _take(self) -> int:
        """The index of the next row of draws in the block (a new block when it is used up)."""
        if self._next == len(self._rows):
            self._block = self._rng.standard_normal((NOISE_BLOCK, 12)) * self._sigma
            self._rows = self._block.tolist()
            self._next = 0
        self._next += 1
        return self._next - 1


#: index of :class:`InstrumentNoise`'s stream among :func:`rng_streams` of the plant's seed
#: (0: disturbance, 1: published-state noise)
INSTRUMENT_STREAM = 2


class InstrumentNoise:
    """Gaussian noise of the instruments of :class:`SensorNoiseSpec` (accelerometer,
    barometer, magnetometer), drawn from one seeded generator in a fixed order per
    reading: 3 accel, 1 pressure, 3 magnetic draws (7 per call of :meth:`draw`,
    whether or not a deviation is zero, so a reading's noise depends only on its index).
    """

    def __init__(self, spec: SensorNoiseSpec, rng: np.random.Generator) -> None:
        self._sigma = np.array([spec.accel_m_s2] * 3 + [spec.baro_pa] + [spec.mag_gauss] * 3)
        self._rng = rng

    def draw(self) -> list[float]:
        """One reading's noise: accel x, y, z (m/s^2), pressure (Pa), field x, y, z (gauss)."""
        return (self._rng.standard_normal(7) * self._sigma).tolist()


def rng_streams(seed: int, count: int) -> list[np.random.Generator]:
    """``count`` independent generators spawned from one integer ``seed``."""
    if seed < 0:
        raise ValueError(f"seed must be >= 0, got {seed}")
    return [np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(count)]
