"""Input checks of the design core: clear ValueErrors that name the problem."""

from __future__ import annotations

import math

import numpy as np

from companion.design._matrices import Matrices, components, from_statespace, solve_parts, static


def as_matrices(sys: object, name: str) -> Matrices:
    """Check ``sys`` (StateSpace, TransferFunction, scalar, matrix or :class:`Matrices`) and
    return its matrices.

    python-control is imported only for its own types: realisations already held
    as :class:`Matrices` (the design core's, the vehicle profiles') and constant
    gains are checked without it.

    Raises:
        ValueError: improper transfer function, discrete-time system, non-finite
            entries, or an unsupported type; the message names ``name``.
    """
    if isinstance(sys, Matrices):
        for label, mat in zip("ABCD", sys):
            _check_finite(mat, name, label)
        return sys
    if isinstance(sys, (int, float, np.ndarray, list)):
        mat = np.atleast_2d(np.asarray(sys, dtype=float))
        _check_finite(mat, name, "gain")
        return static(mat)
    import control as ct

    if isinstance(sys, ct.TransferFunction):
        num, den = sys.num, sys.den
        for i, row in enumerate(num):
            for j, coeffs in enumerate(row):
                n_deg = len(np.trim_zeros(np.atleast_1d(coeffs), "f")) - 1
                d_deg = len(np.trim_zeros(np.atleast_1d(den[i][j]), "f")) - 1
                if n_deg > d_deg:
                    raise ValueError(
                        f"{name} is improper (numerator degree {n_deg} > denominator degree {d_deg})"
                    )
        sys = ct.ss(sys)
    if not isinstance(sys, ct.StateSpace):
        raise ValueError(
            f"{name} must be a control.StateSpace, TransferFunction or constant matrix, got {type(sys).__name__}"
        )
    if sys.dt not in (0, None):
        raise ValueError(
            f"{name} is discrete-time (dt={sys.dt}); the design works in continuous time"
        )
    mats = from_statespace(sys)
    if not math.isfinite(sum(float(mat.sum()) for mat in mats)):  # NaN and inf carry to the sum
        for label, mat in zip("ABCD", mats):
            _check_finite(mat, name, label)
    return mats


def _check_finite(mat: np.ndarray, name: str, label: str) -> None:
    if not np.all(np.isfinite(mat)):
        raise ValueError(f"{name} has non-finite entries in its {label} matrix")


def check_weight(weight: Matrices, name: str, size: int) -> None:
    """A loop-shaping weight must be square of the given size with poles in the closed left half-plane.

    Poles on the imaginary axis (integral action, ``(s + a)/s``) are allowed: what
    the synthesis needs is a stabilisable and detectable shaped plant, checked there.
    """
    if weight.noutputs != size or weight.ninputs != size:
        raise ValueError(
            f"{name} must be {size}x{size} to match the plant, got {weight.noutputs}x{weight.ninputs}"
        )
    if weight.nstates:
        poles = np.linalg.eigvals(weight.A)
        bad = poles.real > 1e-9 * np.maximum(1.0, np.abs(poles))
        if np.any(bad):
            raise ValueError(
                f"{name} has poles in the open right half-plane ({np.round(poles[bad], 6)}); "
                "weights must have their poles in the closed left half-plane"
            )


def _uncontrollable_modes(A: np.ndarray, B: np.ndarray, tol: float, scale: float) -> list[complex]:
    """Eigenvalues of ``A`` in the closed right half plane that ``B`` cannot move (PBH test).

    A mode counts as immovable when the smallest singular value of
    ``[A - lam I, B]`` is at most ``1e-9 scale``; repeated eigenvalues (equal
    to the last bit) are tested once.
    """
    n = A.shape[0]
    bad = []
    tested: dict[complex, bool] = {}
    for lam in np.linalg.eigvals(A):
        if lam.real < -tol * max(1.0, abs(lam)):
            continue
        key = complex(lam)
        if key not in tested:
            pbh = np.hstack([A - lam * np.eye(n), B])
            sv = np.linalg.svd(pbh, compute_uv=False)
            tested[key] = bool(sv[-1] <= 1e-9 * scale)
        if tested[key]:
            bad.append(key)
    return bad


def _pbh_scale(A: np.ndarray, B: np.ndarray) -> float:
    return max(1.0, float(np.linalg.norm(A, 1)), float(np.linalg.norm(B, 1)))


def check_stabilisable_detectable(sys: Matrices, name: str, tol: float = 1e-9) -> None:
    """Raise ValueError if ``sys`` has an unstabilisable or undetectable mode.

    The PBH test runs on each decoupled part (:func:`components`; equal parts
    once), with the whole realisation's scale: the rank of ``[A - lam I, B]``
    is the sum of the parts' ranks, so the verdict is the whole system's.
    """
    if not sys.nstates:
        return
    parts = [part for part in components(sys) if part[0].size]
    A, B, C = sys.A, sys.B, sys.C
    control_scale, observe_scale = _pbh_scale(A, B), _pbh_scale(A.T, C.T)

    def immovable(part: Matrices) -> tuple[list[complex], list[complex]]:
        return (
            _uncontrollable_modes(part.A, part.B, tol, control_scale),
            _uncontrollable_modes(part.A.T, part.C.T, tol, observe_scale),
        )

    found = solve_parts(sys, parts, immovable)
    bad = [lam for uncontrollable, _ in found for lam in uncontrollable]
    if bad:
        raise ValueError(
            f"{name} is not stabilisable: modes {np.round(bad, 6)} cannot be moved by the input"
        )
    bad = [lam for _, unobservable in found for lam in unobservable]
    if bad:
        raise ValueError(
            f"{name} is not detectable: modes {np.round(bad, 6)} are invisible at the output"
        )
