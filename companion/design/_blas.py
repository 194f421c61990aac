"""One BLAS thread inside the design core's public calls, the caller's setting outside them.

The design core works on small dense matrices (tens of states). On those a
multi-threaded BLAS costs more than it saves: OpenBLAS's worker threads spin
while they wait for work, and on a busy machine they wait for a core. The
tri-rotor's whole design took 79 ms of CPU with OpenBLAS's default threads on
2 cores against 41 ms with one.

:func:`one_blas_thread` wraps a public function: on entry every BLAS library
loaded in the process (numpy's, scipy's and slycot's OpenBLAS are three
separate libraries) is set to one thread, on exit each gets back the count it
had. Nested calls (a public function calling another) limit once, at the
outermost call. The count is process-wide, not per thread: the thread whose
call limited it restores it when that call ends, so a call from a second thread
that overlaps it runs on one BLAS thread while the first call lasts and on the
caller's count after it; a call that starts while no other is inside limits
anew. threadpoolctl lets one thread at a time set OpenBLAS's process-wide
count: while a thread of the caller holds a ``threadpool_limits`` of its own,
calls from other threads run on the caller's count, unchanged.

Cost (measured, ``bench/bench_design.py --threads``): the first call finds the
libraries (a few ms, once per process); after that about 10 us per outermost
call, 1 us per nested call, nothing where every library already runs one
thread (``OPENBLAS_NUM_THREADS=1``, as the ``ffb`` command sets).
"""

from __future__ import annotations

import functools
import threading
from collections.abc import Callable
from typing import Any, TypeVar

_F = TypeVar("_F", bound=Callable[..., Any])

_lock = threading.Lock()
_owner: int | None = None  # the thread whose call limited the counts
_owner_depth = 0  # its nesting depth
_libraries: list[Any] | None = None  # threadpoolctl's per-library controllers, found once
_restore: list[tuple[Any, int]] = []  # (library, thread count) to set back when the owner leaves


def _blas_libraries() -> list[Any]:
    """The BLAS libraries loaded in this process (found on the first call, then kept)."""
    global _libraries
    if _libraries is None:
        from threadpoolctl import ThreadpoolController

        _libraries = list(ThreadpoolController().select(user_api="blas").lib_controllers)
    return _libraries


def _enter() -> None:
    global _owner, _owner_depth
    me = threading.get_ident()
    with _lock:
        if _owner is None:
            for lib in _blas_libraries():
                count = lib.get_num_threads()
                if count is not None and count != 1:
                    lib.set_num_threads(1)
                    _restore.append((lib, count))
            _owner, _owner_depth = me, 0
        if _owner == me:
            _owner_depth += 1


def _exit() -> None:
    global _owner, _owner_depth
    with _lock:
        if _owner != threading.get_ident():
            return
        _owner_depth -= 1
        if _owner_depth == 0:
            while _restore:
                lib, count = _restore.pop()
                lib.set_num_threads(count)
            for lib in _blas_libraries():
                _release(lib)
            _owner = None


def _release(lib: Any) -> None:
    """Let other threads set ``lib``'s count again (threadpoolctl lets only one thread at a
    time set a process-wide OpenBLAS count, the first to set it, until it is released)."""
    release = getattr(lib, "clear_controlling_thread", None)
    if release is not None:
        release()


def one_blas_thread(fn: _F) -> _F:
    """Decorator: ``fn`` runs with one BLAS thread, the caller's counts restored afterwards."""

    @functools.wraps(fn)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        _enter()
        try:
            return fn(*args, **kwargs)
        finally:
            _exit()

    return wrapper  # type: ignore[return-value]


def blas_thread_counts() -> list[int | None]:
    """Current thread count of each BLAS library loaded (for tests and benchmarks)."""
    return [lib.get_num_threads() for lib in _blas_libraries()]
