"""The hinged quadrotor trainer's equations and input pipeline, written once.

Plain Python functions on float64 arrays that numba compiles (``@numba.njit``):
the plant advances every physics step of a control period in one compiled call
(:func:`advance`), and the same functions run interpreted through
:func:`sitl_plant.dynamics.compiled.interpreted` (``Plant(config, compiled=False)``,
:func:`sitl_plant.dynamics.quadrotor.rhs`) or with ``NUMBA_DISABLE_JIT=1``.

The model (frames: earth NWU, body FLU, Euler angles ZYX; the pivot at the centre
of mass, so gravity exerts no torque)::

    x   = (phi, theta, psi (rad), p, q, r (body rates, rad/s)),  u = (V1 .. V4) (V)
    tau = (l kf (V4 - V2),  l kf (V3 - V1),  kt (-V1 + V2 - V3 + V4))   (N m)
    eta' = Psi(eta) w,   J w' = tau - w x J w

and per physics step the input pipeline of the plant: the paper's ``Delta^2`` on
the trim-relative voltages (discretised exactly with a zero-order hold at the
physics step, :class:`sitl_plant.uncertainty.InputFilter`, its output held over
the step), the additive or relative disturbance, the saturation clamp.

Parameters travel as one float64 array ``par`` (:func:`pack_params`)::

    par = (l kf, kt, jx, jy, jz,                          # SI units
           n (the filter's order, -1 without), D, A (n x n, by rows), B (n), C (n))

and the per-channel vectors as the rows of ``vec = (u_trim, offsets, u_min, u_max)``
(V). Compiled without ``fastmath``: the compiled and the interpreted form compute
the same bits. Cached on disk (``cache=True``); numba's cache sees a change of this
file only, so everything a kernel calls is in it.
"""

from __future__ import annotations

import math
import sys
from collections.abc import Sequence

import numba
import numpy as np
from numpy.typing import ArrayLike

#: |cos(theta)| below this counts as the Euler singularity.
COS_THETA_MIN = 1e-6
#: Outcomes (the values of :mod:`sitl_plant.dynamics.compiled`, written out: numba's cache
#: of this module would not see a change there).
OK, DIVERGED = 0, 1
N_STATES = 6
N_INPUTS = 4
#: Disturbance modes of :func:`advance`.
NO_DISTURBANCE, ADDITIVE, RELATIVE = 0, 1, 2
#: Indices into ``par``.
ORDER, D, A = 5, 6, 7


def pack_params(
    constants: Sequence[float],
    input_filter: tuple[np.ndarray, np.ndarray, np.ndarray, float] | None,
) -> np.ndarray:
    """``par`` of the kernels.

    Args:
        constants: ``(l kf, kt, jx, jy, jz)`` (SI units).
        input_filter: the discrete ``Delta^2`` ``(A (n x n), B (n), C (n), D)`` per channel
            (:attr:`sitl_plant.uncertainty.InputFilter.matrices`), or None.
    """
    if len(constants) != 5:
        raise ValueError(f"the trainer needs (l kf, kt, jx, jy, jz), got {constants!r}")
    if input_filter is None:
        return np.array([*constants, -1.0, 0.0], dtype=np.float64)
    a, b, c, d = (np.asarray(m, dtype=np.float64) for m in input_filter)
    n = b.size
    if a.shape != (n, n) or c.size != n:
        raise ValueError(
            f"the input filter needs A (n x n), B (n), C (n), got {a.shape}, {n}, {c.size}"
        )
    return np.array(
        [*constants, float(n), float(d), *a.ravel(), *b.ravel(), *c.ravel()], dtype=np.float64
    )


@numba.njit(cache=True)
def rhs_into(x: np.ndarray, u: np.ndarray, par: np.ndarray, out: np.ndarray) -> None:
    """``out = f(x, u)`` of the trainer (Euler's equations and ZYX kinematics)."""
    lkf, kt, jx, jy, jz = par[0], par[1], par[2], par[3], par[4]
    ph, th, wx, wy, wz = x[0], x[1], x[3], x[4], x[5]
    v1, v2, v3, v4 = u[0], u[1], u[2], u[3]
    tx = lkf * (v4 - v2)
    ty = lkf * (v3 - v1)
    tz = kt * (v2 + v4 - v1 - v3)
    sph, cph, sth, cth = math.sin(ph), math.cos(ph), math.sin(th), math.cos(th)
    # eta' = Psi(eta) w (ZYX)
    t = wy * sph + wz * cph
    out[0] = wx + t * sth / cth
    out[1] = wy * cph - wz * sph
    out[2] = t / cth
    # w' = J^-1 (tau - w x J w)
    out[3] = (tx - (jz - jy) * wy * wz) / jx
    out[4] = (ty - (jx - jz) * wz * wx) / jy
    out[5] = (tz - (jy - jx) * wx * wy) / jz


@numba.njit(cache=True)
def rk4_into(
    x: np.ndarray, u: np.ndarray, h: float, par: np.ndarray, work: np.ndarray, out: np.ndarray
) -> None:
    """``out`` = one classical Runge-Kutta step of ``h`` s from ``x`` holding ``u``;
    ``work`` is scratch of shape (5, 6)."""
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
    io: np.ndarray, par: np.ndarray, vec: np.ndarray, z: np.ndarray, zt: np.ndarray, mode: int
) -> bool:
    """One step of the input pipeline: ``io[1]`` = the applied input of command ``io[0]``
    (V). ``Delta^2`` per channel ``i`` on ``e = u - u_trim``: ``y = C z + D e``, then
    ``z <- A z + B e`` (``z[:, i]``, ``zt`` scratch of n); the disturbance; the clamp.
    Returns whether the clamp acted."""
    n = int(par[ORDER])
    d = par[D]
    b0, c0 = A + n * n, A + n * n + n
    saturated = False
    for i in range(N_INPUTS):
        u = io[0, i]
        if n >= 0:
            t = vec[0, i]
            e = u - t
            if n == 0:
                y = d * e
            else:
                y = par[c0] * z[0, i]
                for j in range(1, n):
                    y = y + par[c0 + j] * z[j, i]
                y = y + d * e
            for r in range(n):
                acc = par[A + n * r] * z[0, i]
                for j in range(1, n):
                    acc = acc + par[A + n * r + j] * z[j, i]
                zt[r] = acc + par[b0 + r] * e
            for r in range(n):
                z[r, i] = zt[r]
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
    zt: np.ndarray,
    mode: int,
    work: np.ndarray,
    x_new: np.ndarray,
) -> tuple[int, int, bool, bool]:
    """``n`` steps of ``h`` s holding command ``io[0]`` (V), in place: the input pipeline
    (every step, also when ``frozen``), one RK4 step, then the checks (non-finite state
    or ``|cos(theta)| < COS_THETA_MIN``: ``DIVERGED``). The first rejected step stops
    the integration (``x`` stays the state before it, ``x_new`` is the rejected one);
    the inputs go on. Returns (steps accepted, outcome, any step saturated, last saturated)."""
    accepted = 0 if frozen else n
    outcome = OK
    any_sat = False
    sat = False
    for k in range(n):
        sat = applied_input_into(io, par, vec, z, zt, mode)
        any_sat = any_sat or sat
        if frozen:
            continue
        rk4_into(x, io[1], h, par, work, x_new)
        s = 0.0  # a NaN or an infinity makes the sum non-finite
        for i in range(N_STATES):
            s += x_new[i]
        if not math.isfinite(s) or abs(math.cos(x_new[1])) < COS_THETA_MIN:
            accepted, outcome, frozen = k, DIVERGED, True
            continue
        for i in range(N_STATES):
            x[i] = x_new[i]
    return accepted, outcome, any_sat, sat


class QuadrotorKernel:
    """The trainer of one plant (:class:`sitl_plant.dynamics.compiled.PlantKernel`), run
    compiled or interpreted; it holds the input filter's states (``z``, n x 4, at rest
    at the start).

    Args:
        par: :func:`pack_params`.
        u_trim, u_min, u_max: per channel (V).
        disturbance_mode: :data:`NO_DISTURBANCE`, :data:`ADDITIVE` or :data:`RELATIVE`.
        compiled: numba's compiled functions, or the same source interpreted.
    """

    def __init__(
        self,
        par: np.ndarray,
        u_trim: Sequence[float],
        u_min: Sequence[float],
        u_max: Sequence[float],
        disturbance_mode: int,
        compiled: bool,
    ) -> None:
        from sitl_plant.dynamics.compiled import kernel_functions

        f = kernel_functions(sys.modules[__name__], compiled)
        self._advance, self._rhs = f["advance"], f["rhs_into"]
        self.par = par
        order = max(0, int(par[ORDER]))
        self.vec = np.array([u_trim, [0.0] * N_INPUTS, u_min, u_max], dtype=np.float64)
        self._io = np.zeros((2, N_INPUTS))
        self.u_cmd = self._io[0]
        self.u_applied = self._io[1]
        self.z = np.zeros((order, N_INPUTS))
        self._zt = np.zeros(max(order, 1))
        self.mode = disturbance_mode
        self.x = np.zeros(N_STATES)
        self.x_new = np.zeros(N_STATES)
        self._work = np.zeros((5, N_STATES))
        #: the trainer's published vector is its state (:meth:`VehicleSpec.outputs`)
        self.y = None

    def load(self, x: Sequence[float], x_filter: Sequence[float]) -> None:
        """Take the six states (the trainer has no in-model filter states)."""
        self.x[:] = x

    def set_disturbance(self, offsets: Sequence[float]) -> None:
        """The disturbance per channel (V, or the fraction ``d`` when relative)."""
        self.vec[1] = offsets

    def advance(self, n: int, h: float, frozen: bool) -> tuple[int, int, bool, bool]:
        """:func:`advance` on the loaded state with the command ``u_cmd``."""
        accepted, outcome, any_sat, sat = self._advance(
            self.x,
            self._io,
            n,
            h,
            frozen,
            self.par,
            self.vec,
            self.z,
            self._zt,
            self.mode,
            self._work,
            self.x_new,
        )
        return accepted, outcome, bool(any_sat), bool(sat)  # interpreted: numpy's bools

    def published(self) -> list[float] | None:
        """None: the trainer's published vector is its state (:meth:`VehicleSpec.outputs`)."""
        return None

    def store(self) -> tuple[list[float], list[float]]:
        """The six states after the accepted steps."""
        return self.x.tolist(), []

    def rejected(self) -> list[float]:
        """The six states of the rejected step."""
        return self.x_new.tolist()  # type: ignore[no-any-return]

    def derivative(self, x: ArrayLike, x_filter: ArrayLike, u: ArrayLike) -> list[float]:
        """``xdot`` of the six states at ``x`` with the applied voltages ``u``."""
        out = np.zeros(N_STATES)
        self._rhs(np.array(x, dtype=np.float64), np.array(u, dtype=np.float64), self.par, out)
        return out.tolist()  # type: ignore[no-any-return]

    def warm_up(self) -> None:
        """Compile the kernels for these argument types (or load them from the disk cache)."""
        self.advance(0, 1e-3, True)
        self.derivative(self.x, (), self.u_cmd)
