"""Discretise a continuous controller at the loop rate (pure: no I/O, no clocks).

Method: Tustin (bilinear), optionally with frequency prewarping,

    s = a (z - 1) / (z + 1),   a = 2 / T   (prewarped: a = w_p / tan(w_p T / 2)),

in the balanced state-space form (``Q = (a I - A)^-1``)::

    Ad = Q (a I + A)     Bd = sqrt(2a) Q B
    Cd = sqrt(2a) C Q    Dd = D + C Q B

whose transfer function is exactly ``H(a (z - 1)/(z + 1))``. Tustin maps the
left half plane onto the unit disc (a stable controller stays stable) and keeps
the DC gain. The default is plain Tustin: prewarping at ``w_p`` makes the map
exact there but scales every low frequency by ``a T / 2`` (0.8 % at a tenth of
Nyquist), which costs more than it gains for controllers whose dynamics lie far
below Nyquist, as here.

Hold compensation (:func:`discretise_controller`, the runtime's method): the
zero-order hold in front of the plant delays the loop by half a sample. Before
the Tustin step the controller's outputs get the lead
``(1 + s T/2) / (1 + s T/10)``, which cancels that delay to first order
(phase ``~ w T / 2``) up to well past a tenth of Nyquist. With it, the sampled
loops of the paper's tri-rotor and trainer designs at 250 Hz agree with the
continuous ones within 0.07 dB up to a tenth of Nyquist (0.27 dB without it,
for the trainer; see tests/unit/test_discretise.py).

:class:`DiscreteStateSpace` holds the result's matrices and the state the runtime
updates (:mod:`companion.vehicles.controller_kernel` is the update that flies).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from companion.design._blas import one_blas_thread
from companion.design._matrices import Matrices, append, series

if TYPE_CHECKING:
    import control

HOLD_LEAD_POLE_RATIO = 10.0


@dataclass
class DiscreteStateSpace:
    """The matrices of ``x[k+1] = A x[k] + B u[k]``, ``y[k] = C x[k] + D u[k]``, sample
    time ``dt`` s, and the state ``x`` (the runtime's compiled update,
    :mod:`companion.vehicles.controller_kernel`, advances it in place).

    Attributes:
        A, B, C, D: discrete matrices.
        dt: sample time, s.
        x: current state (mutable; :meth:`reset` zeroes it).
    """

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    dt: float

    def __post_init__(self) -> None:
        self.A = np.ascontiguousarray(self.A, dtype=float)
        self.B = np.ascontiguousarray(self.B, dtype=float)
        self.C = np.ascontiguousarray(self.C, dtype=float)
        self.D = np.ascontiguousarray(self.D, dtype=float)
        n = self.A.shape[0]
        if self.A.shape != (n, n) or self.B.shape[0] != n or self.C.shape[1] != n:
            raise ValueError(
                f"inconsistent discrete matrices: A {self.A.shape}, B {self.B.shape}, C {self.C.shape}"
            )
        if self.D.shape != (self.C.shape[0], self.B.shape[1]):
            raise ValueError(
                f"D has shape {self.D.shape}, expected {(self.C.shape[0], self.B.shape[1])}"
            )
        self.x = np.zeros(n)

    @property
    def ninputs(self) -> int:
        return self.B.shape[1]

    @property
    def noutputs(self) -> int:
        return self.C.shape[0]

    def reset(self) -> None:
        """Zero the state."""
        self.x[:] = 0.0

    def to_statespace(self) -> control.StateSpace:
        """The same system as a python-control discrete ``StateSpace``."""
        import control

        return control.ss(self.A, self.B, self.C, self.D, self.dt)


def zero_order_hold(A: np.ndarray, B: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact discretisation of ``x' = A x + B u`` with ``u`` held over ``dt`` s:
    ``(Ad, Bd)`` with ``x[k+1] = Ad x[k] + Bd u[k]``, from the exponential of
    ``[[A, B], [0, 0]] dt`` (for step and other piecewise-constant responses)."""
    from scipy.linalg import expm

    n, m = B.shape
    Md = expm(np.block([[A, B], [np.zeros((m, n + m))]]) * dt)
    return Md[:n, :n], Md[:n, n:]


@one_blas_thread
def discretise(
    sys: control.StateSpace | Matrices, dt: float, prewarp_rad_s: float | None = None
) -> DiscreteStateSpace:
    """Tustin discretisation of continuous ``sys`` at sample time ``dt`` s.

    Parameters
    ----------
    sys : StateSpace or Matrices
        Continuous python-control ``StateSpace`` (proper), or its plain matrices
        (continuous by definition: no python-control import).
    dt : float
        Sample time, s (> 0).
    prewarp_rad_s : float, optional
        Prewarping frequency, rad/s, below Nyquist; ``None`` or ``0`` means
        plain Tustin (``a = 2 / dt``).

    Returns
    -------
    DiscreteStateSpace
        The discrete matrices, with a zero state.

    Raises
    ------
    ValueError
        Non-positive ``dt``, discrete input system, prewarp at or above
        Nyquist, or non-finite matrices.

    See Also
    --------
    discretise_controller : with the zero-order-hold lead, as the runtime uses it.

    Examples
    --------
    Tustin keeps the DC gain:

    >>> import control as ct
    >>> from companion.design import discretise
    >>> d = discretise(ct.ss(ct.tf(2, [1, 1])), 0.004)
    >>> round(float(ct.dcgain(d.to_statespace())), 12)
    2.0
    """
    if not (dt > 0 and math.isfinite(dt)):
        raise ValueError(f"sample time must be positive and finite, got {dt}")
    if getattr(sys, "dt", None) not in (0, None):
        raise ValueError("discretise needs a continuous-time system")
    A, B, C, D = (np.asarray(m, dtype=float) for m in (sys.A, sys.B, sys.C, sys.D))
    for name, m in zip("ABCD", (A, B, C, D)):
        if not np.all(np.isfinite(m)):
            raise ValueError(f"system matrix {name} has non-finite entries")
    if prewarp_rad_s is None:
        prewarp_rad_s = 0.0
    nyquist = math.pi / dt
    if prewarp_rad_s < 0 or prewarp_rad_s >= nyquist:
        raise ValueError(
            f"prewarp frequency {prewarp_rad_s} rad/s must be in [0, Nyquist = {nyquist:.1f})"
        )
    a = 2.0 / dt if prewarp_rad_s == 0 else prewarp_rad_s / math.tan(prewarp_rad_s * dt / 2.0)
    n = A.shape[0]
    if n == 0:
        return DiscreteStateSpace(
            np.zeros((0, 0)), np.zeros((0, B.shape[1])), np.zeros((C.shape[0], 0)), D, dt
        )
    Q = np.linalg.inv(a * np.eye(n) - A)
    k = math.sqrt(2.0 * a)
    return DiscreteStateSpace(Q @ (a * np.eye(n) + A), k * Q @ B, k * C @ Q, D + C @ Q @ B, dt)


def hold_compensation(
    sys: control.StateSpace | Matrices, dt: float
) -> control.StateSpace | Matrices:
    """``sys`` followed, on every output, by the lead ``(1 + s dt/2) / (1 + s dt/10)`` (continuous).

    Computed on plain matrices as python-control's ``append(*[ss(lead)] * p) * sys``
    computes it (the same realisation of the lead, the same series form: bit for bit);
    a ``StateSpace`` in gives a ``StateSpace`` out, :class:`Matrices` in gives
    :class:`Matrices` out without importing python-control.
    """
    from companion.design.realisation import siso

    lead = siso([dt / 2.0, 1.0], [dt / HOLD_LEAD_POLE_RATIO, 1.0])
    if isinstance(sys, Matrices):
        return series(append(*([lead] * sys.noutputs)), sys)
    A, B, C, D = (np.asarray(m, dtype=float) for m in (sys.A, sys.B, sys.C, sys.D))
    return series(append(*([lead] * C.shape[0])), Matrices(A, B, C, D)).to_statespace()


@one_blas_thread
def discretise_controller(
    sys: control.StateSpace | Matrices, dt: float, prewarp_rad_s: float | None = None
) -> DiscreteStateSpace:
    """The runtime's discretisation of a controller driving a zero-order hold: lead, then Tustin."""
    return discretise(hold_compensation(sys, dt), dt, prewarp_rad_s)
