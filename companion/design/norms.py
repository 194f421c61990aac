"""H-infinity norm: SLICOT ``ab13dd`` for stable systems, exact Hamiltonian iteration near the axis.

``||G||_inf = sup_w sigma_max(G(jw))`` for a stable continuous-time ``G``; an
unstable (or marginally stable) realisation has norm ``inf`` (H-infinity, not
L-infinity).

Stable realisations go to SLICOT's ``ab13dd`` (through slycot, the routine
python-control's ``norm(G, "inf")`` calls), at the same relative tolerance,
after a diagonal balancing of ``A``: on a badly scaled realisation ``ab13dd``
can return a lower local peak instead of the global one (a retuned loop of the
paper's illustration, with ``A`` entries from 1e-2 to 2e3, gave 0.0018 dB for a
0.0432 dB peak; balanced, it gives the peak to 5e-8). From ``SCHUR_MIN_STATES``
states on, the balanced realisation is brought to real Schur coordinates first:
one ``dgees`` gives both the poles for the stability check and a realisation on
which ``ab13dd`` skips its own eigenvalue iteration. Realisations with a pole
closer to the imaginary axis than ``NEAR_AXIS`` (relative), and any ``ab13dd``
failure, use this module's own
Hamiltonian iteration (Bruinsma & Steinbuch, 1990), which is exact for those
too. The iteration is quadratically convergent: ``gamma`` is a
singular value of ``G(jw)`` exactly when ``jw`` is an eigenvalue of the
Hamiltonian below, so the imaginary eigenvalues bracket the frequency bands
where ``sigma_max > gamma``, and their midpoints raise the lower bound.
Discrete-time systems are mapped exactly to continuous time by the bilinear
transform (which maps the unit circle onto the imaginary axis).
"""

from __future__ import annotations

import logging
import math
from typing import TYPE_CHECKING, Literal

import numpy as np
import scipy.linalg as sla
from slycot import ab13dd as _ab13dd

from companion.design._blas import one_blas_thread
from companion.design._matrices import Matrices, components, freqresp, solve_parts
from companion.design._search import golden_section_max
from companion.design.validate import as_matrices

if TYPE_CHECKING:
    import control as ct

_log = logging.getLogger(__name__)

Method = Literal["auto", "hamiltonian"]

#: A pole with ``-Re(p) <= NEAR_AXIS * max(1, |p|)`` sends the norm to the Hamiltonian iteration.
NEAR_AXIS = 1e-6

#: Smaller realisations are not searched for decoupled parts (the search costs more than it saves).
DECOMPOSE_MIN_STATES = 16

#: From this many states ab13dd gets the realisation in Schur coordinates (:func:`_real_schur`);
#: below, the eigenvalues alone and the balanced realisation cost less (8 states: dgeev 32 us,
#: dgees 59 us, ab13dd 180 us).
SCHUR_MIN_STATES = 16


def _sigma_max(sys: Matrices, w: float) -> float:
    """``sigma_max(G(jw))`` at one frequency ``w`` (rad/s): one complex solve, one SVD."""
    A, B, C, D = sys
    n = A.shape[0]
    if not n:
        return _sigma_max_matrix(D)
    if w == 0.0:
        return _sigma_max_matrix(D - C @ np.linalg.solve(A, B))  # real arithmetic at DC
    M = A * -1.0 + 0j
    M.flat[:: n + 1] += 1j * w
    return _sigma_max_matrix(C @ np.linalg.solve(M, B) + D)


def _sigma_max_grid(sys: Matrices, omega: np.ndarray) -> np.ndarray:
    """``sigma_max(G(jw))`` at each frequency of ``omega`` (rad/s), in batched calls."""
    G = freqresp(sys, omega)
    if not G.size:
        return np.zeros(len(omega))
    return np.linalg.svd(G, compute_uv=False)[:, 0]


def _sigma_max_matrix(G: np.ndarray) -> float:
    """Largest singular value of a matrix (0 for an empty one)."""
    if not G.size:
        return 0.0
    return float(np.linalg.svd(G, compute_uv=False)[0])


def _eigenvalues(A: np.ndarray) -> np.ndarray:
    """Eigenvalues of a real square matrix (LAPACK ``dgeev`` without eigenvectors)."""
    wr, wi, _, _, info = sla.lapack.dgeev(A, compute_vl=0, compute_vr=0)
    if info != 0:  # QR iteration did not converge (never seen); numpy raises LinAlgError
        return np.linalg.eigvals(A)
    return wr + 1j * wi if wi.any() else wr


#: Poles with ``_axis_margin`` at or below this are unstable (on or right of the axis).
UNSTABLE_MARGIN = 1e-12


def _axis_margin(poles: np.ndarray) -> float:
    """``min -Re(p) / max(1, |p|)`` over the (non-empty) poles: the relative distance of the
    closest pole to the imaginary axis; ``<= UNSTABLE_MARGIN`` unstable, ``<= NEAR_AXIS`` near it."""
    return float(np.min(-poles.real / np.maximum(1.0, np.abs(poles))))


def _imag_axis_frequencies(sys: Matrices, gamma: float) -> np.ndarray:
    """Positive frequencies ``w`` where ``gamma`` is a singular value of ``G(jw)``."""
    A, B, C, D = sys
    m, p = B.shape[1], C.shape[0]
    R = D.T @ D - gamma**2 * np.eye(m)
    S = D @ D.T - gamma**2 * np.eye(p)
    Ri = np.linalg.inv(R)
    Si = np.linalg.inv(S)
    H = np.block(
        [
            [A - B @ Ri @ D.T @ C, -gamma * B @ Ri @ B.T],
            [gamma * C.T @ Si @ C, -A.T + C.T @ D @ Ri @ B.T],
        ]
    )
    lam = np.linalg.eigvals(H)
    # Loose on purpose: a spurious candidate costs one evaluation of sigma_max,
    # a missed crossing would stop the iteration early. Rounding moves the
    # eigenvalues of a stiff H off the axis by about eps ||H|| times their
    # condition number.
    tol = 1e-4 * np.abs(lam) + 1e-10 * float(np.linalg.norm(H, 1))
    on_axis = lam[np.abs(lam.real) <= tol]
    w = np.unique(np.round(np.abs(on_axis.imag), 12))
    return w


@one_blas_thread
def hinf_norm_matrices(
    sys: Matrices, rtol: float = 1e-10, method: Method = "auto"
) -> tuple[float, float]:
    """``(||G||_inf, peak frequency in rad/s)`` of a realisation; see :func:`hinf_norm`.

    A direct sum of decoupled parts (exact zeros, :func:`components`) is the
    largest of its parts' norms, each computed on its own (smaller) realisation
    (equal parts once, :func:`companion.design._matrices.solve_parts`).
    ``method="hamiltonian"`` always uses the Hamiltonian iteration (results that
    do not depend on SLICOT's tolerance handling, as in the retuning search).
    """
    if method == "hamiltonian":
        return _hamiltonian_or_inf(sys, rtol)
    if method != "auto":
        raise ValueError(f"method must be 'auto' or 'hamiltonian', got {method!r}")
    parts = components(sys) if sys.nstates >= DECOMPOSE_MIN_STATES else []
    if len(parts) <= 1:
        return _norm_of_part(sys, rtol)
    best = (0.0, 0.0)
    for value, w in solve_parts(sys, parts, lambda part: _norm_of_part(part, rtol)):
        if not math.isfinite(value):
            return math.inf, math.nan
        if value > best[0]:
            best = (value, w)
    return best


def _norm_of_part(sys: Matrices, rtol: float) -> tuple[float, float]:
    A, B, C, D = sys
    if sys.nstates == 0:
        return _sigma_max_matrix(D), math.inf
    # Both routes get the balanced realisation: on a badly scaled one ab13dd can miss the
    # global peak and return a lower local one (entries of A spread over 1e-2..1e3).
    balanced = _balanced(sys)
    schur = _real_schur(balanced) if sys.nstates >= SCHUR_MIN_STATES else None
    poles = schur[1] if schur is not None else _eigenvalues(A)
    margin = _axis_margin(poles)
    if margin <= UNSTABLE_MARGIN:
        return math.inf, math.nan
    if not B.any() or not C.any():
        return _sigma_max_matrix(D), math.inf
    if margin > NEAR_AXIS:
        result = _slicot_norm(schur[0] if schur is not None else balanced, rtol)
        if result is not None:
            return result
    # near the axis (or ab13dd failed): the poles as the Hamiltonian iteration has always had them
    return _hamiltonian_norm(balanced, rtol, _eigenvalues(A), _sigma_max_matrix(D))


def _real_schur(sys: Matrices) -> tuple[Matrices, np.ndarray] | None:
    """The realisation in real Schur coordinates and its poles; ``None`` if LAPACK fails.

    ``A = Z T Z'`` with ``Z`` orthogonal and ``T`` upper quasi-triangular (LAPACK
    ``dgees``): ``(T, Z'B, CZ, D)`` has the same transfer function, its poles are
    the diagonal blocks' eigenvalues, and ``ab13dd`` skips its own eigenvalue
    iteration on it (its permutation step isolates the triangular part). One
    Schur decomposition costs little more than the eigenvalues alone, so the
    stability check and the norm share it instead of each computing the poles.
    """
    A, B, C, D = sys
    n = A.shape[0]
    T, _sdim, wr, wi, Z, _work, info = sla.lapack.dgees(
        _no_sorting, A, compute_v=1, sort_t=0, lwork=_SCHUR_LWORK_PER_STATE * max(n, 1)
    )
    if info != 0:
        return None
    poles = wr + 1j * wi if wi.any() else wr
    return Matrices(T, Z.T @ B, C @ Z, D), poles


#: ``dgees`` workspace per state (its blocked Hessenberg reduction and QR iteration).
_SCHUR_LWORK_PER_STATE = 64


def _no_sorting(wr: float, wi: float) -> bool:  # dgees's ``select`` (unused: no sorting)
    return False


def _hamiltonian_or_inf(sys: Matrices, rtol: float) -> tuple[float, float]:
    sys = _balanced(sys)
    A, B, C, D = sys
    sd = _sigma_max_matrix(D)
    if sys.nstates == 0:
        return sd, math.inf
    poles = _eigenvalues(A)
    if _axis_margin(poles) <= UNSTABLE_MARGIN:
        return math.inf, math.nan
    if not B.any() or not C.any():
        return sd, math.inf
    return _hamiltonian_norm(sys, rtol, poles, sd)


def _slicot_norm(sys: Matrices, rtol: float) -> tuple[float, float] | None:
    """``ab13dd`` on a (balanced) stable realisation; ``None`` if it fails."""
    A, B, C, D = sys
    n, m, p = A.shape[0], B.shape[1], C.shape[0]
    try:
        jobd = "D" if D.any() else "Z"
        gpeak, fpeak = _ab13dd("C", "I", "S", jobd, n, m, p, A, np.eye(n), B, C, D, rtol)
    except Exception as exc:  # slycot raises its own error classes (SlycotArithmeticError, ...)
        _log.debug("ab13dd failed (%s); using the Hamiltonian iteration", exc)
        return None
    gpeak, fpeak = float(gpeak), float(fpeak)
    if not math.isfinite(gpeak):
        _log.debug("ab13dd returned %r for a stable realisation", gpeak)
        return None
    return gpeak, fpeak


def _hamiltonian_norm(
    sys: Matrices, rtol: float, poles: np.ndarray, sd: float, max_iter: int = 60
) -> tuple[float, float]:
    """Exact norm of a stable realisation by the Bruinsma-Steinbuch iteration (module docstring)."""
    # Initial lower bound: D (w = inf), DC, every pole's natural and damped
    # frequency, and a log grid over the poles' range, with the best local maxima
    # refined. The Hamiltonian iteration below then raises it to the norm; this
    # start makes it robust for stiff realisations, whose Hamiltonian eigenvalues
    # near the origin lose accuracy.
    mags = np.abs(poles)
    mags = mags[mags > 0]
    lo = float(mags.min()) if mags.size else 1e-3
    hi = float(mags.max()) if mags.size else 1e3
    grid = np.logspace(math.log10(lo) - 2, math.log10(hi) + 1, 160)
    candidates = np.concatenate([[0.0], mags, np.abs(poles.imag[poles.imag != 0]), grid])
    values = _sigma_max_grid(sys, candidates)
    gamma_lb, w_peak = sd, math.inf
    order = np.argsort(values)[::-1]
    for k in order[:3]:
        g_k, w_k = _polish(sys, float(values[k]), float(candidates[k]))
        if g_k > gamma_lb:
            gamma_lb, w_peak = g_k, w_k
    if gamma_lb == 0.0:
        return 0.0, 0.0
    for _ in range(max_iter):
        gamma = (1.0 + 2.0 * rtol) * gamma_lb
        freqs = _imag_axis_frequencies(sys, gamma)
        if freqs.size == 0:
            break
        # Bands where sigma_max > gamma lie between consecutive crossings. w = 0
        # is always a band edge candidate: a crossing close to DC can appear as
        # a real eigenvalue pair after rounding (the eigenvalues of a near-double
        # root at 0 split by the square root of the perturbation).
        edges = np.concatenate([[0.0], freqs[freqs > 0]])
        if edges.size < 2:
            break
        mids = 0.5 * (edges[:-1] + edges[1:])
        values = _sigma_max_grid(sys, mids)
        k = int(np.argmax(values))
        if values[k] <= gamma_lb * (1.0 + rtol):
            break
        gamma_lb, w_peak = values[k], float(mids[k])
    return _polish(sys, gamma_lb, w_peak)


def _balanced(sys: Matrices) -> Matrices:
    """Diagonal similarity that balances ``A`` (same transfer function, better rounding)."""
    if sys.nstates == 0:
        return sys
    # LAPACK dgebal, scaling only (scipy's matrix_balance calls it too, with more overhead):
    # A_b = S^-1 A S with S = diag(scale), powers of 2, so the scaling itself is exact.
    A, _lo, _hi, scale, info = sla.lapack.dgebal(sys.A, scale=1, permute=0)
    if info != 0:
        raise ValueError(f"dgebal failed (info={info})")
    return Matrices(A, sys.B / scale[:, None], sys.C * scale[None, :], sys.D)


def _polish(sys: Matrices, gamma: float, w_peak: float) -> tuple[float, float]:
    """Golden-section refinement of an interior peak (only ever raises the lower bound)."""
    if not math.isfinite(w_peak) or w_peak <= 0.0:
        return gamma, w_peak
    lo, hi = math.log(w_peak) - 0.05, math.log(w_peak) + 0.05
    best = max(golden_section_max(lambda x: _sigma_max(sys, math.exp(x)), lo, hi, 60))
    if best[0] > gamma:
        return best[0], math.exp(best[1])
    return gamma, w_peak


@one_blas_thread
def hinf_norm(G: ct.StateSpace, rtol: float = 1e-10) -> tuple[float, float]:
    """H-infinity norm of ``G`` and the frequency where it is attained.

    Parameters
    ----------
    G : StateSpace or TransferFunction
        Continuous- or discrete-time system.
    rtol : float, optional
        Relative tolerance of the result (default 1e-10), as ``ab13dd``'s ``tol``.

    Returns
    -------
    norm : float
        ``sup_w sigma_max(G(jw))`` (absolute gain, not dB); ``inf`` for an
        unstable or marginally stable ``G`` (H-infinity, not L-infinity).
    peak_frequency : float
        rad/s (for discrete ``G`` the physical frequency, below Nyquist);
        ``nan`` for an unstable ``G``, ``inf`` where the supremum is
        approached at infinite frequency.

    Raises
    ------
    ValueError
        Non-finite data or an unsupported type.

    See Also
    --------
    stability_margin : ``b(P, K)``, the inverse of a closed-loop H-infinity norm.

    Notes
    -----
    Stable systems use SLICOT's ``ab13dd`` (as python-control's
    ``norm(G, "inf")``); decoupled parts are computed one by one, systems with
    poles near the imaginary axis by the exact Hamiltonian iteration.

    Examples
    --------
    >>> import control as ct
    >>> from companion.design import hinf_norm
    >>> value, w = hinf_norm(ct.tf(49, [1, 0.14, 49]))  # zeta = 0.01, wn = 7
    >>> round(value, 6), round(w, 4)
    (50.0025, 6.9993)
    >>> hinf_norm(ct.tf(1, [1, -1]))
    (inf, nan)
    """
    import control as ct

    if isinstance(G, (ct.StateSpace, ct.TransferFunction)) and G.dt not in (0, None):
        return _hinf_norm_discrete(G, rtol)
    return hinf_norm_matrices(as_matrices(G, "G"), rtol)


def _hinf_norm_discrete(G: ct.LTI, rtol: float) -> tuple[float, float]:
    import control as ct

    sys = ct.ss(G)
    dt = float(sys.dt) if sys.dt is not True else 1.0
    A = np.asarray(sys.A, float)
    n = A.shape[0]
    if n and np.any(np.abs(np.linalg.eigvals(A)) >= 1.0 - 1e-12):
        return math.inf, math.nan
    if n == 0:
        return float(np.linalg.norm(np.asarray(sys.D, float), 2)), math.inf
    # Inverse bilinear map z = (1 + s)/(1 - s): continuous realisation with the same
    # gain on the imaginary axis as G on the unit circle (nu = tan(w dt / 2)).
    B, C, D = (np.asarray(x, float) for x in (sys.B, sys.C, sys.D))
    I = np.eye(n)
    inv = np.linalg.inv(I + A)
    Ac = inv @ (A - I)
    Bc = np.sqrt(2.0) * inv @ B
    Cc = np.sqrt(2.0) * C @ inv
    Dc = D - C @ inv @ B
    value, nu = hinf_norm_matrices(Matrices(Ac, Bc, Cc, Dc), rtol)
    w = 2.0 / dt * math.atan(nu) if math.isfinite(nu) else math.pi / dt
    return value, w
