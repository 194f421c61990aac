"""The tri-rotor right-hand side in one function: the Python plant's hot path.

:func:`sitl_plant.dynamics.trirotor.make_rhs` composes the model from small
closures (thrust map, uncertainty filter, disturbance gain, rigid body,
kinematics). The plant evaluates it four times per RK4 step, 4000 times per
simulated second, and in CPython the calls, tuple packing and per-channel loops
of that composition cost more than the arithmetic. :func:`make_fused_rhs`
returns the same function written out flat: the same expressions in the same
order, so every result is bit-identical to the composed form (checked by
tests/unit/test_sitl_dynamics.py); only the interpreter overhead is gone.
The compiled plant (:mod:`sitl_plant.dynamics.trirotor_kernel`) writes the
same expressions once more as numba kernels; this form serves
``Plant(config, compiled=False)`` and ``VehicleSpec.rhs``.

Covered: the nominal model, the paper's second-order ``Delta^2`` on ``rho``
(``rho_filter.order == 2``) and the relative disturbance gain on ``rho``, in
any combination. Other filter orders use the composed form. Frames, units and
state order: :mod:`sitl_plant.dynamics.trirotor`.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

_S32 = math.sqrt(3.0) / 2.0

Rhs = Callable[[Sequence[float], Sequence[float]], list[float]]


def make_fused_rhs(
    constants: tuple[float, ...],
    rho_trim: Sequence[float],
    filter2: tuple[float, float, float, float, float] | None,
    rho_gain: list[float] | None,
) -> Rhs:
    """The flat ``f(x, u) -> xdot`` of the tri-rotor.

    Args:
        constants: ``(g, kf / M, l kf, kt, ix, iy, iz, c_m, k_m, c_s, k_s)`` (SI units).
        rho_trim: ``rho`` at hover trim, (rad/s)^2 (six entries).
        filter2: ``(a_1, a_2, c_1, c_2, d)`` of the second-order ``Delta^2`` acting
            on each component of ``rho`` (:class:`sitl_plant.uncertainty.CompanionForm`),
            or ``None``: the state is then the 18 rigid-body and actuator states only.
        rho_gain: the disturbance's factors on ``rho``'s deviation from trim, read on
            every call (the plant updates the list in place), or ``None``.
    """
    g, kf_m, lkf, kt, ix, iy, iz, c_m, k_m, c_s, k_s = constants
    t1, t2, t3, t4, t5, t6 = rho_trim
    filtered = filter2 is not None
    fa1, fa2, f1, f2, fd = filter2 if filter2 is not None else (0.0,) * 5
    gain = rho_gain
    sin, cos = math.sin, math.cos

    def rhs(x: Sequence[float], u: Sequence[float]) -> list[float]:
        (vx, vy, vz, wx, wy, wz, ph, th, ps, _px, _py, _pz, m1, m2, m3, a1, a2, a3) = x[:18]
        # rho: the thrust vector of the actuator states
        q1, q2, q3 = m1 * m1, m2 * m2, m3 * m3
        h1, h2, h3 = q1 * sin(a1), q2 * sin(a2), q3 * sin(a3)
        c1, c2, c3 = q1 * cos(a1), q2 * cos(a2), q3 * cos(a3)
        if filtered:  # Delta^2 on each component: rho_trim + Delta^2 (rho - rho_trim)
            z11, z12, z21, z22, z31, z32, z41, z42, z51, z52, z61, z62 = x[18:30]
            e1, e2, e3, e4, e5, e6 = h1 - t1, h2 - t2, h3 - t3, c1 - t4, c2 - t5, c3 - t6
            h1 = t1 + f1 * z11 + f2 * z12 + fd * e1
            h2 = t2 + f1 * z21 + f2 * z22 + fd * e2
            h3 = t3 + f1 * z31 + f2 * z32 + fd * e3
            c1 = t4 + f1 * z41 + f2 * z42 + fd * e4
            c2 = t5 + f1 * z51 + f2 * z52 + fd * e5
            c3 = t6 + f1 * z61 + f2 * z62 + fd * e6
        if gain is not None:  # the disturbance: the deviation from trim scaled
            g1, g2, g3, g4, g5, g6 = gain
            h1 = t1 + g1 * (h1 - t1)
            h2 = t2 + g2 * (h2 - t2)
            h3 = t3 + g3 * (h3 - t3)
            c1 = t4 + g4 * (c1 - t4)
            c2 = t5 + g5 * (c2 - t5)
            c3 = t6 + g6 * (c3 - t6)
        # H_f rho and H_t rho
        fx = _S32 * (h3 - h2)
        fy = h1 - 0.5 * (h2 + h3)
        fz = c1 + c2 + c3
        tx = lkf * (_S32 * (c2 - c3)) - kt * fx
        ty = lkf * (0.5 * (c2 + c3) - c1) - kt * fy
        tz = lkf * (h1 + h2 + h3) - kt * fz
        sph, cph = sin(ph), cos(ph)
        sth, cth = sin(th), cos(th)
        sps, cps = sin(ps), cos(ps)
        # eta' = Psi(eta) w (ZYX)
        t = wy * sph + wz * cph
        out = [
            g * sth - (wy * vz - wz * vy) + kf_m * fx,
            -g * sph * cth - (wz * vx - wx * vz) + kf_m * fy,
            -g * cph * cth - (wx * vy - wy * vx) + kf_m * fz,
            (tx - (iz - iy) * wy * wz) / ix,
            (ty - (ix - iz) * wz * wx) / iy,
            (tz - (iy - ix) * wx * wy) / iz,
            wx + t * sth / cth,
            wy * cph - wz * sph,
            t / cth,
            # lambda' = R_b^e v
            cps * cth * vx
            + (cps * sth * sph - sps * cph) * vy
            + (cps * sth * cph + sps * sph) * vz,
            sps * cth * vx
            + (sps * sth * sph + cps * cph) * vy
            + (sps * sth * cph - cps * sph) * vz,
            -sth * vx + cth * sph * vy + cth * cph * vz,
            c_m * m1 + k_m * u[0],
            c_m * m2 + k_m * u[1],
            c_m * m3 + k_m * u[2],
            c_s * a1 + k_s * u[3],
            c_s * a2 + k_s * u[4],
            c_s * a3 + k_s * u[5],
        ]
        if filtered:
            out += (
                e1 - fa1 * z11 - fa2 * z12,
                z11,
                e2 - fa1 * z21 - fa2 * z22,
                z21,
                e3 - fa1 * z31 - fa2 * z32,
                z31,
                e4 - fa1 * z41 - fa2 * z42,
                z41,
                e5 - fa1 * z51 - fa2 * z52,
                z51,
                e6 - fa1 * z61 - fa2 * z62,
                z61,
            )
        return out

    return rhs
