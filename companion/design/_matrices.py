"""Internal state-space matrices ``(A, B, C, D)`` and block operations on them (no I/O).

The public API of :mod:`companion.design` takes and returns python-control
``StateSpace`` objects. Inside, the design core works on the plain
:class:`Matrices` tuple: it needs only a handful of block operations and calls
them many times (in the bandwidth search, the benchmarks), without
python-control's checks and bookkeeping on every call. They are wrapped into a
``StateSpace`` at the public boundary (:meth:`Matrices.to_statespace`).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, NamedTuple, TypeVar

import numpy as np

if TYPE_CHECKING:
    import control as ct


class Matrices(NamedTuple):
    """Matrices of a continuous-time realisation ``x' = A x + B u, y = C x + D u`` (internal)."""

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
        # imported here, not with the module: python-control takes about a second to import
        # (scipy.signal, matplotlib) and the computations on Matrices never need it
        import control as ct

        return ct.ss(self.A, self.B, self.C, self.D)


def from_statespace(sys: ct.StateSpace) -> Matrices:
    """Matrices of a python-control ``StateSpace`` with consistent empty shapes."""
    A = np.asarray(sys.A, dtype=float)
    B = np.asarray(sys.B, dtype=float)
    C = np.asarray(sys.C, dtype=float)
    D = np.asarray(sys.D, dtype=float)
    n, m, p = A.shape[0], D.shape[1], D.shape[0]
    return Matrices(A.reshape(n, n), B.reshape(n, m), C.reshape(p, n), D.reshape(p, m))


def static(D: np.ndarray) -> Matrices:
    """A static gain ``y = D u``."""
    D = np.atleast_2d(np.asarray(D, dtype=float))
    p, m = D.shape
    return Matrices(np.zeros((0, 0)), np.zeros((0, m)), np.zeros((p, 0)), D)


def series(second: Matrices, first: Matrices) -> Matrices:
    """``second * first``: the output of ``first`` drives ``second``."""
    if first.noutputs != second.ninputs:
        raise ValueError(f"series: {first.noutputs} outputs cannot drive {second.ninputs} inputs")
    n1, n2 = first.nstates, second.nstates
    A = np.block([[first.A, np.zeros((n1, n2))], [second.B @ first.C, second.A]])
    B = np.vstack([first.B, second.B @ first.D])
    C = np.hstack([second.D @ first.C, second.C])
    D = second.D @ first.D
    return Matrices(A, B, C, D)


def append(*systems: Matrices) -> Matrices:
    """Block diagonal: inputs and outputs stacked, no coupling."""
    A = _blkdiag(*[s.A for s in systems])
    B = _blkdiag(*[s.B for s in systems])
    C = _blkdiag(*[s.C for s in systems])
    D = _blkdiag(*[s.D for s in systems])
    return Matrices(A, B, C, D)


def expand_scalar(sys: Matrices, size: int) -> Matrices:
    """A 1x1 system repeated on the diagonal to ``size`` x ``size``; other systems unchanged."""
    if sys.ninputs == sys.noutputs == 1 and size > 1:
        return append(*([sys] * size))
    return sys


def vstack(*systems: Matrices) -> Matrices:
    """Same input, outputs stacked."""
    m = systems[0].ninputs
    if any(s.ninputs != m for s in systems):
        raise ValueError("vstack: systems have different input counts")
    app = append(*systems)
    return series(app, static(np.vstack([np.eye(m)] * len(systems))))


def scale_input(sys: Matrices, gain: np.ndarray) -> Matrices:
    """``sys * gain`` for a constant matrix ``gain``."""
    return Matrices(sys.A, sys.B @ gain, sys.C, sys.D @ gain)


#: Frequencies solved per batched call of :func:`freqresp` (bounds its work array to
#: ``FREQRESP_CHUNK n^2`` complex numbers: 4 MB for 90 states).
FREQRESP_CHUNK = 32


def freqresp(sys: Matrices, omega: np.ndarray) -> np.ndarray:
    """Frequency response ``G(j w)`` as an array of shape ``(len(omega), p, m)``.

    ``(j w I - A) X = B`` is solved for a chunk of frequencies in one batched
    LAPACK call (the same ``gesv`` per frequency as one solve at a time, so the
    same numbers, without a Python round trip per frequency).
    """
    omega = np.asarray(omega, dtype=float).reshape(-1)
    n = sys.nstates
    out = np.empty((len(omega), sys.noutputs, sys.ninputs), dtype=complex)
    if not n:
        out[:] = sys.D
        return out
    minus_a = -sys.A.astype(complex)
    diag = np.arange(n)
    for start in range(0, len(omega), FREQRESP_CHUNK):
        w = omega[start : start + FREQRESP_CHUNK]
        M = np.broadcast_to(minus_a, (len(w), n, n)).copy()
        M[:, diag, diag] += 1j * w[:, None]
        X = np.linalg.solve(M, np.broadcast_to(sys.B, (len(w), n, sys.ninputs)))
        out[start : start + len(w)] = sys.C @ X + sys.D
    return out


def dcgain(sys: Matrices) -> np.ndarray:
    """``G(0)``; raises ValueError if ``A`` is singular (a pole at the origin)."""
    if not sys.nstates:
        return sys.D.copy()
    try:
        return sys.D - sys.C @ np.linalg.solve(sys.A, sys.B)
    except np.linalg.LinAlgError as exc:
        raise ValueError("DC gain undefined: the system has a pole at s = 0") from exc


def components(sys: Matrices) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """Decoupled parts of a realisation: ``(states, inputs, outputs)`` index arrays.

    Connected components of the graph whose nodes are the states, inputs and
    outputs and whose edges are the exactly nonzero entries of ``A``, ``B``,
    ``C`` and ``D``. The system is the direct sum of the parts (after a
    permutation): block-diagonal problems, such as several identical
    decoupled channels, are solved part by part. Only exact zeros count, so
    the decomposition is exact.
    """
    n, m, p = sys.nstates, sys.ninputs, sys.noutputs
    size = n + m + p
    pattern = np.zeros((size, size), dtype=bool)
    pattern[:n, :n] = sys.A != 0
    pattern[:n, n : n + m] = sys.B != 0
    pattern[n + m :, :n] = sys.C != 0
    pattern[n + m :, n : n + m] = sys.D != 0
    count, labels = _connected_components(pattern)
    if count == 1:
        return [(np.arange(n), np.arange(m), np.arange(p))]
    members = np.argsort(labels, kind="stable")  # by component, ascending within each
    # in each component's run of members: its states, then its inputs, then its outputs
    counts = zip(
        np.bincount(labels[:n], minlength=count).tolist(),
        np.bincount(labels[n : n + m], minlength=count).tolist(),
        np.bincount(labels[n + m :], minlength=count).tolist(),
    )
    parts = []
    start = 0
    for n_k, m_k, p_k in counts:
        i, j, end = start + n_k, start + n_k + m_k, start + n_k + m_k + p_k
        parts.append((members[start:i], members[i:j] - n, members[j:end] - n - m))
        start = end
    return parts


def _connected_components(pattern: np.ndarray) -> tuple[int, np.ndarray]:
    """Connected components of the undirected graph with adjacency ``pattern | pattern.T``.

    Returns ``(count, labels)``; components are numbered in the order of their
    lowest node. Every node starts with its own index as its label and takes the
    smallest label among its neighbours, and the label of its label (pointer
    jumping), until nothing changes: then each node holds the lowest node of its
    component. A few vectorised passes (on a chain their number grows with the
    logarithm of its length), no loop over the nodes.
    """
    size = pattern.shape[0]
    one_way = np.divmod(np.flatnonzero(pattern), size)  # as np.nonzero, faster on 2-D
    rows, cols = np.concatenate(one_way), np.concatenate(one_way[::-1])
    labels = np.arange(size)
    while True:
        lowest = labels.copy()
        np.minimum.at(lowest, rows, labels[cols])
        lowest = lowest[lowest]
        if np.array_equal(lowest, labels):
            break
        labels = lowest
    if not labels.any():  # every node reached node 0: one component (the usual case)
        return (1 if size else 0), labels
    roots = labels == np.arange(size)
    return int(roots.sum()), (np.cumsum(roots) - 1)[labels]


PartKey = tuple[tuple[int, ...], bytes]


def part_key(*arrays: np.ndarray) -> PartKey:
    """A key equal for equal arrays (same shapes, same values bit for bit)."""
    shapes = tuple(d for a in arrays for d in a.shape)
    return shapes, b"".join(np.ascontiguousarray(a).tobytes() for a in arrays)


_T = TypeVar("_T")


def solve_parts(
    sys: Matrices,
    parts: list[tuple[np.ndarray, np.ndarray, np.ndarray]],
    solve: Callable[[Matrices], _T],
) -> list[_T]:
    """``solve(subsystem(sys, *part))`` for each part of ``parts`` (see :func:`components`).

    Parts whose realisations are equal bit for bit (identical decoupled
    channels, as the tri-rotor's six) are solved once and each of them gets
    that result: what a part would have got from its own solve, up to the last
    bit (which optimised BLAS kernels may move with the data's alignment in
    memory).
    """
    done: dict[PartKey, _T] = {}
    out = []
    for states, inputs, outputs in parts:
        sub = subsystem(sys, states, inputs, outputs)
        key = part_key(*sub)
        if key not in done:
            done[key] = solve(sub)
        out.append(done[key])
    return out


def subsystem(
    sys: Matrices, states: np.ndarray, inputs: np.ndarray, outputs: np.ndarray
) -> Matrices:
    """The realisation restricted to the given states, inputs and outputs."""
    return Matrices(
        sys.A[states[:, None], states],  # as np.ix_, without its per-call checks
        sys.B[states[:, None], inputs],
        sys.C[outputs[:, None], states],
        sys.D[outputs[:, None], inputs],
    )


def assemble(parts: list[tuple[Matrices, np.ndarray, np.ndarray]], m: int, p: int) -> Matrices:
    """Direct sum of ``(part, inputs, outputs)``: each part reads its inputs and writes its outputs."""
    A = _blkdiag(*[part.A for part, _, _ in parts])
    n = A.shape[0]
    B, C, D = np.zeros((n, m)), np.zeros((p, n)), np.zeros((p, m))
    row = 0
    for part, inputs, outputs in parts:
        k = part.nstates
        B[row : row + k, inputs] = part.B
        C[outputs, row : row + k] = part.C
        D[outputs[:, None], inputs] = part.D
        row += k
    return Matrices(A, B, C, D)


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
