"""The hinged quadrotor trainer compiled with numba: input pipeline, RK4 step, multi-step advance.

The same model as :mod:`sitl_plant.dynamics.quadrotor` (the readable
reference) and the same per-step input pipeline as
:meth:`sitl_plant.plant.Plant.applied_input`: the paper's ``Delta^2`` on the
trim-relative voltages (:class:`sitl_plant.uncertainty.InputFilter`, its
second-order zero-order-hold form), the additive or relative disturbance, the
saturation clamp. Written as ``@numba.njit`` kernels on float64 numpy arrays,
so that one call advances every physics step of a control period.

Bit-identical to the Python forms: the same expressions in the same order,
compiled without ``fastmath`` (no reassociation, no fused multiply-add), with
``sin`` and ``cos`` from the same C library (checked by
tests/unit/test_quadrotor_kernel.py). Filters of another order use the Python
plant.

State ``x = (phi, theta, psi (rad), p, q, r (body rates, rad/s))``, inputs the
four rotor voltages (V). Parameters travel as one float64 array ``par``::

    par = (l kf, kt, jx, jy, jz,                               # SI units
           a00, a01, a10, a11, b0, b1, c0, c1, d)              # discrete Delta^2 (zeros if none)

and the per-channel vectors as the rows of ``vec = (u_trim, offsets, u_min, u_max)`` (V).
The kernels compile on their first call and are cached on disk (``cache=True``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numba
import numpy as np

#: |cos(theta)| below this counts as the Euler singularity (as in :mod:`sitl_plant.plant`).
COS_THETA_MIN = 1e-6
#: Outcomes (the values of :mod:`sitl_plant.dynamics.compiled`, written out: numba's cache
#: of this module would not see a change there).
OK, DIVERGED = 0, 1
N_STATES = 6
N_INPUTS = 4
#: Disturbance modes of :func:`advance`.
NO_DISTURBANCE, ADDITIVE, RELATIVE = 0, 1, 2


@numba.njit(cache=True)
def rhs_into(
    x: np.ndarray, u: np.ndarray, par: np.ndarray, out: np.ndarray
) -> None:  # pragma: no cover - compiled
    """``out = f(x, u)`` of the trainer (Euler's equations and ZYX kinematics)."""
    lkf, kt, jx, jy, jz = par[0], par[1], par[2], par[3], par[4]
    ph, th, wx, wy, wz = x[0], x[1], x[3], x[4], x[5]
    v1, v2, v3, v4 = u[0], u[1], u[2], u[3]
    tx = lkf * (v4 - v2)
    ty = lkf * (v3 - v1)
    tz = kt * (v2 + v4 - v1 - v3)
    sph, cph, sth, cth = math.sin(ph), math.cos(ph), math.sin(th), math.cos(th)
    t = wy * sph + wz * cph
    out[0] = wx + t * sth / cth
    out[1] = wy * cph - wz * sph
    out[2] = t / cth
    out[3] = (tx - (jz - jy) * wy * wz) / jx
    out[4] = (ty - (jx - jz) * wz * wx) / jy
    out[5] = (tz - (jy - jx) * wx * wy) / jz


@numba.njit(cache=True)
def rk4_into(
    x: np.ndarray, u: np.ndarray, h: float, par: np.ndarray, work: np.ndarray, out: np.ndarray
) -> None:  # pragma: no cover - compiled
    """``out`` = one RK4 step of ``h`` s from ``x`` holding ``u``, the same arithmetic as
    :func:`sitl_plant.dynamics.integrate.rk4_step`; ``work`` is scratch of shape (5, 6)."""
    k1, k2, k3, k4, xt = work[0], work[1], work[2], work[3], work[4]
    h2 = 0.5 * h
    rhs_into(x, u, par, k1)
    for i in range(N_STATES):
        xt[i] = x[i] + h2 * k1[i]
    rhs_into(xt, u, par, k2)
    for i in range(N_STATES):
        xt[i] = x[i] + h2 * k2[i]
    rhs_into(xt, u, par, k3)
    for i in range(N_STATES):
        xt[i] = x[i] + h * k3[i]
    rhs_into(xt, u, par, k4)
    h6 = h / 6.0
    for i in range(N_STATES):
        out[i] = x[i] + h6 * (k1[i] + 2.0 * (k2[i] + k3[i]) + k4[i])


@numba.njit(cache=True)
def applied_input_into(
    io: np.ndarray,
    par: np.ndarray,
    vec: np.ndarray,
    z: np.ndarray,
    filtered: bool,
    mode: int,
) -> bool:  # pragma: no cover - compiled
    """One step of the input pipeline: ``io[1]`` = the applied input of command ``io[0]``;
    advances the filter states ``z`` (2 x 4). Returns whether the clamp acted."""
    a00, a01, a10, a11 = par[5], par[6], par[7], par[8]
    b0, b1, c0, c1, d = par[9], par[10], par[11], par[12], par[13]
    saturated = False
    for i in range(N_INPUTS):
        u = io[0, i]
        if filtered:  # Delta^2 on the trim-relative input (InputFilter.step)
            t = vec[0, i]
            e = u - t
            x0, x1 = z[0, i], z[1, i]
            y = c0 * x0 + c1 * x1 + d * e
            z[0, i] = a00 * x0 + a01 * x1 + b0 * e
            z[1, i] = a10 * x0 + a11 * x1 + b1 * e
            u = t + y
        if mode == RELATIVE:
            u = u * (1.0 + vec[1, i])
        elif mode == ADDITIVE:
            u = u + vec[1, i]
        lo, hi = vec[2, i], vec[3, i]
        saturated = saturated or u < lo or u > hi
        io[1, i] = lo if u < lo else hi if u > hi else u
    return saturated


@numba.njit(cache=True)
def advance(
    x: np.ndarray,
    io: np.ndarray,
    n: int,
    h: float,
    frozen: bool,
    par: np.ndarray,
    vec: np.ndarray,
    z: np.ndarray,
    filtered: bool,
    mode: int,
    work: np.ndarray,
    x_new: np.ndarray,
) -> tuple[int, int, bool, bool]:  # pragma: no cover - compiled
    """``n`` steps of ``h`` s holding command ``io[0]`` (V), in place, as
    :meth:`sitl_plant.plant.Plant.step`: the input pipeline (every step, also when
    ``frozen``), one RK4 step, then the checks (non-finite state or
    ``|cos(theta)| < COS_THETA_MIN``: ``DIVERGED``). The first rejected step stops the
    integration (``x`` stays the state before it, ``x_new`` is the rejected one); the
    inputs go on. Returns (steps accepted, outcome, any step saturated, last saturated)."""
    accepted = 0 if frozen else n
    outcome = OK
    any_sat = False
    sat = False
    for k in range(n):
        sat = applied_input_into(io, par, vec, z, filtered, mode)
        any_sat = any_sat or sat
        if frozen:
            continue
        rk4_into(x, io[1], h, par, work, x_new)
        s = 0.0  # a NaN or an infinity makes the sum non-finite (as vehicles.is_finite)
        for i in range(N_STATES):
            s += x_new[i]
        if not math.isfinite(s) or abs(math.cos(x_new[1])) < COS_THETA_MIN:
            accepted, outcome, frozen = k, DIVERGED, True
            continue
        for i in range(N_STATES):
            x[i] = x_new[i]
    return accepted, outcome, any_sat, sat


class QuadrotorKernel:
    """The compiled trainer of one plant (:class:`sitl_plant.dynamics.compiled.PlantKernel`).

    With ``filter2`` (:meth:`sitl_plant.uncertainty.InputFilter.unrolled`) the
    filter states are the :class:`~sitl_plant.uncertainty.InputFilter`'s own: read
    in :meth:`load`, written back in :meth:`store` (``filter_states``, the filter's
    two lists of four).
    """

    def __init__(
        self,
        params: Sequence[float],
        u_trim: Sequence[float],
        u_min: Sequence[float],
        u_max: Sequence[float],
        filter2: Sequence[float] | None,
        filter_states: tuple[list[float], list[float]] | None,
        disturbance_mode: int,
    ) -> None:
        if len(params) != 5:
            raise ValueError(f"QuadrotorKernel needs (l kf, kt, jx, jy, jz), got {params!r}")
        f = (0.0,) * 9 if filter2 is None else tuple(filter2)
        if len(f) != 9 or (filter2 is None) != (filter_states is None):
            raise ValueError("QuadrotorKernel needs the nine filter coefficients with its states")
        self.par = np.array([*params, *f], dtype=np.float64)
        self.vec = np.array([u_trim, [0.0] * N_INPUTS, u_min, u_max], dtype=np.float64)
        self._io = np.zeros((2, N_INPUTS))
        self.u_cmd = self._io[0]
        self.u_applied = self._io[1]
        self.z = np.zeros((2, N_INPUTS))
        self._filter_states = filter_states
        self.mode = disturbance_mode
        self.x = np.zeros(N_STATES)
        self.x_new = np.zeros(N_STATES)
        self._work = np.zeros((5, N_STATES))

    def load(self, x: Sequence[float], x_filter: Sequence[float]) -> None:
        """Take the six states (the trainer has no in-model filter states) and the
        input filter's states."""
        self.x[:] = x
        if self._filter_states is not None:
            self.z[0] = self._filter_states[0]
            self.z[1] = self._filter_states[1]

    def set_disturbance(self, offsets: Sequence[float]) -> None:
        """The disturbance per channel (V, or the fraction ``d`` when relative)."""
        self.vec[1] = offsets

    def advance(self, n: int, h: float, frozen: bool) -> tuple[int, int, bool, bool]:
        """:func:`advance` on the loaded state with the command ``u_cmd``."""
        return advance(  # type: ignore[no-any-return]
            self.x,
            self._io,
            n,
            h,
            frozen,
            self.par,
            self.vec,
            self.z,
            self._filter_states is not None,
            self.mode,
            self._work,
            self.x_new,
        )

    def store(self) -> tuple[list[float], list[float]]:
        """The six states after the accepted steps (and the filter's states written back)."""
        if self._filter_states is not None:
            self._filter_states[0][:] = self.z[0].tolist()
            self._filter_states[1][:] = self.z[1].tolist()
        return self.x.tolist(), []

    def rejected(self) -> list[float]:
        """The six states of the rejected step."""
        return self.x_new.tolist()  # type: ignore[no-any-return]

    def warm_up(self) -> None:
        """Compile :func:`advance` for these argument types (or load it from the disk cache)."""
        self.advance(0, 1e-3, True)
