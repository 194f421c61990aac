"""Small state-space helpers on plain matrices (no I/O).

python-control's interconnection functions are general; the design core only
needs a handful of block operations and calls them many times (in the
bandwidth search, the benchmarks), so they are written here directly on
``(A, B, C, D)`` tuples and wrapped into :class:`control.StateSpace` at the end.
"""

from __future__ import annotations

from typing import NamedTuple

import control as ct
import numpy as np


class SS(NamedTuple):
    """A continuous-time realisation ``x' = A x + B u, y = C x + D u``."""

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray

    @property
    def nstates(self) -> int:
        return self.A.shape[0]

    @property
    def ninputs(self) -> int:
        return self.B.shape[1] if self.B.size or self.D.size else self.D.shape[1]

    @property
    def noutputs(self) -> int:
        return self.D.shape[0]

    def to_statespace(self) -> ct.StateSpace:
        """Wrap as a python-control ``StateSpace`` (continuous time)."""
        return ct.ss(self.A, self.B, self.C, self.D)


def from_statespace(sys: ct.StateSpace) -> SS:
    """Matrices of a python-control ``StateSpace`` with consistent empty shapes."""
    A = np.asarray(sys.A, dtype=float)
    B = np.asarray(sys.B, dtype=float)
    C = np.asarray(sys.C, dtype=float)
    D = np.asarray(sys.D, dtype=float)
    n, m, p = A.shape[0], D.shape[1], D.shape[0]
    return SS(A.reshape(n, n), B.reshape(n, m), C.reshape(p, n), D.reshape(p, m))


def static(D: np.ndarray) -> SS:
    """A static gain ``y = D u``."""
    D = np.atleast_2d(np.asarray(D, dtype=float))
    p, m = D.shape
    return SS(np.zeros((0, 0)), np.zeros((0, m)), np.zeros((p, 0)), D)


def series(second: SS, first: SS) -> SS:
    """``second * first``: the output of ``first`` drives ``second``."""
    if first.noutputs != second.ninputs:
        raise ValueError(f"series: {first.noutputs} outputs cannot drive {second.ninputs} inputs")
    n1, n2 = first.nstates, second.nstates
    A = np.block([[first.A, np.zeros((n1, n2))], [second.B @ first.C, second.A]])
    B = np.vstack([first.B, second.B @ first.D])
    C = np.hstack([second.D @ first.C, second.C])
    D = second.D @ first.D
    return SS(A, B, C, D)


def parallel(a: SS, b: SS) -> SS:
    """``a + b``: same input, outputs added."""
    if a.ninputs != b.ninputs or a.noutputs != b.noutputs:
        raise ValueError("parallel: systems have different dimensions")
    A = _blkdiag(a.A, b.A)
    return SS(A, np.vstack([a.B, b.B]), np.hstack([a.C, b.C]), a.D + b.D)


def append(*systems: SS) -> SS:
    """Block diagonal: inputs and outputs stacked, no coupling."""
    A = _blkdiag(*[s.A for s in systems])
    B = _blkdiag(*[s.B for s in systems])
    C = _blkdiag(*[s.C for s in systems])
    D = _blkdiag(*[s.D for s in systems])
    return SS(A, B, C, D)


def vstack(*systems: SS) -> SS:
    """Same input, outputs stacked."""
    m = systems[0].ninputs
    if any(s.ninputs != m for s in systems):
        raise ValueError("vstack: systems have different input counts")
    app = append(*systems)
    return series(app, static(np.vstack([np.eye(m)] * len(systems))))


def scale_output(sys: SS, gain: np.ndarray) -> SS:
    """``gain * sys`` for a constant matrix ``gain``."""
    return SS(sys.A, sys.B, gain @ sys.C, gain @ sys.D)


def scale_input(sys: SS, gain: np.ndarray) -> SS:
    """``sys * gain`` for a constant matrix ``gain``."""
    return SS(sys.A, sys.B @ gain, sys.C, sys.D @ gain)


def rows(sys: SS, index: slice) -> SS:
    """The subsystem of the selected outputs."""
    return SS(sys.A, sys.B, sys.C[index], sys.D[index])


def freqresp(sys: SS, omega: np.ndarray) -> np.ndarray:
    """Frequency response ``G(j w)`` as an array of shape ``(len(omega), p, m)``."""
    n = sys.nstates
    out = np.empty((len(omega), sys.noutputs, sys.ninputs), dtype=complex)
    eye = np.eye(n)
    for k, w in enumerate(omega):
        if n:
            out[k] = sys.C @ np.linalg.solve(1j * w * eye - sys.A, sys.B) + sys.D
        else:
            out[k] = sys.D
    return out


def dcgain(sys: SS) -> np.ndarray:
    """``G(0)``; raises ValueError if ``A`` is singular (a pole at the origin)."""
    if not sys.nstates:
        return sys.D.copy()
    try:
        return sys.D - sys.C @ np.linalg.solve(sys.A, sys.B)
    except np.linalg.LinAlgError as exc:
        raise ValueError("DC gain undefined: the system has a pole at s = 0") from exc


def _blkdiag(*mats: np.ndarray) -> np.ndarray:
    rows_ = sum(m.shape[0] for m in mats)
    cols = sum(m.shape[1] for m in mats)
    out = np.zeros((rows_, cols))
    r = c = 0
    for m in mats:
        out[r : r + m.shape[0], c : c + m.shape[1]] = m
        r += m.shape[0]
        c += m.shape[1]
    return out
