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
anew.

Cost (``bench/bench_design.py`` prints it): the first call finds the libraries
(a few ms, once per process); after that a get and two sets per library per
outermost call (about 4 us each on this project's 2-core machine), a counter per
nested call, only the gets where every library already runs one thread
(``OPENBLAS_NUM_THREADS=1``, as the ``ffb`` command sets).
"""

from __future__ import annotations

import ctypes
import functools
import itertools
import threading
from collections.abc import Callable
from typing import Any, TypeVar

_F = TypeVar("_F", bound=Callable[..., Any])

_lock = threading.Lock()
_owner: int | None = None  # the thread whose call limited the counts
_owner_depth = 0  # its nesting depth
_libraries: list[_Library] | None = None  # found once
_restore: list[
    tuple[_Library, int]
] = []  # (library, thread count) to set back when the owner leaves


class _Library:
    """Get and set the thread count of one BLAS library.

    An OpenBLAS built with its own pthreads pool is called directly (its
    ``openblas_get_num_threads`` and ``openblas_set_num_threads``, with the
    library's symbol prefix and suffix: about 1 us); any other library through
    threadpoolctl, which is slower but knows each library's own interface.
    """

    def __init__(self, controller: Any) -> None:
        self.controller = controller
        self.get, self.set = controller.get_num_threads, controller.set_num_threads
        self.direct = False
        dynlib = getattr(controller, "dynlib", None)
        if controller.internal_api == "openblas" and controller.threading_layer == "pthreads":
            for prefix, suffix in itertools.product(("", "scipy_"), ("", "64_", "_64")):
                get = getattr(dynlib, f"{prefix}openblas_get_num_threads{suffix}", None)
                set_ = getattr(dynlib, f"{prefix}openblas_set_num_threads{suffix}", None)
                if get is not None and set_ is not None:
                    get.restype, get.argtypes = ctypes.c_int, []
                    set_.restype, set_.argtypes = None, [ctypes.c_int]
                    self.get, self.set, self.direct = get, set_, True
                    break

    def release(self) -> None:
        """Let other threads set the count through threadpoolctl again (it lets one thread
        at a time set a process-wide OpenBLAS count, the first to set it, until released)."""
        release = getattr(self.controller, "clear_controlling_thread", None)
        if not self.direct and release is not None:
            release()


def _blas_libraries() -> list[_Library]:
    """The BLAS libraries loaded in this process (found on the first call, then kept)."""
    global _libraries
    if _libraries is None:
        from threadpoolctl import ThreadpoolController

        controllers = ThreadpoolController().select(user_api="blas").lib_controllers
        _libraries = [_Library(c) for c in controllers]
    return _libraries


def _enter() -> None:
    global _owner, _owner_depth
    me = threading.get_ident()
    with _lock:
        if _owner is None:
            for lib in _blas_libraries():
                count = lib.get()
                if count is not None and count != 1:
                    lib.set(1)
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
                lib.set(count)
                lib.release()
            _owner = None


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
    return [lib.get() for lib in _blas_libraries()]
