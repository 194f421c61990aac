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
(about 1.5 ms, once per process: the dynamic linker's list of loaded libraries;
threadpoolctl's search, 10-20 ms, only where that list is not available or a
BLAS other than a pthreads OpenBLAS is loaded); after that a get and two sets
per library per outermost call (a few us each), a counter per nested call,
only the gets where every library already runs one thread
(``OPENBLAS_NUM_THREADS=1``, as the ``ffb`` command sets).
"""

from __future__ import annotations

import ctypes
import functools
import itertools
import os
import sys
import threading
from collections.abc import Callable
from typing import Any, TypeVar

_F = TypeVar("_F", bound=Callable[..., Any])

_lock = threading.Lock()
_owner: int | None = None  # the thread whose call limited the counts
_owner_depth = 0  # its nesting depth
_libraries: list[_Library] | None = None  # found once
#: (library, thread count) to set back when the owner leaves
_restore: list[tuple[_Library, int]] = []


class _OpenBLAS:
    """An OpenBLAS with its own pthreads pool, called directly (about 1 us a call).

    Its ``openblas_get_num_threads`` and ``openblas_set_num_threads``, with the
    library's symbol prefix and suffix (``scipy_openblas_..._64_`` and the like,
    as the wheels of numpy, scipy and slycot build it).
    """

    def __init__(self, path: str, get: Any, set_: Any) -> None:
        self.path, self.get, self.set = path, get, set_

    @classmethod
    def open(cls, path: str) -> _OpenBLAS | None:
        """The library at ``path`` if it is a pthreads OpenBLAS already loaded, else None."""
        try:
            dynlib = ctypes.CDLL(path, mode=os.RTLD_NOLOAD | os.RTLD_LAZY)
        except OSError:
            return None
        for prefix, suffix in itertools.product(("", "scipy_"), ("", "64_", "_64")):
            get = getattr(dynlib, f"{prefix}openblas_get_num_threads{suffix}", None)
            set_ = getattr(dynlib, f"{prefix}openblas_set_num_threads{suffix}", None)
            parallel = getattr(dynlib, f"{prefix}openblas_get_parallel{suffix}", None)
            if get is None or set_ is None or parallel is None:
                continue
            get.restype, get.argtypes = ctypes.c_int, []
            set_.restype, set_.argtypes = None, [ctypes.c_int]
            parallel.restype, parallel.argtypes = ctypes.c_int, []
            return cls(path, get, set_) if parallel() == _OPENBLAS_PTHREADS else None
        return None

    def release(self) -> None:
        pass


#: ``openblas_get_parallel()`` of a build with its own pthreads pool (0 sequential, 2 OpenMP)
_OPENBLAS_PTHREADS = 1


class _ThreadpoolctlLibrary:
    """Any other BLAS library, through threadpoolctl (slower, knows each library's interface)."""

    def __init__(self, controller: Any) -> None:
        self.controller = controller
        self.path = controller.filepath
        self.get, self.set = controller.get_num_threads, controller.set_num_threads

    def release(self) -> None:
        """Let other threads set the count again (threadpoolctl lets one thread at a time set
        a process-wide OpenBLAS count, the first to set it, until it is released)."""
        release = getattr(self.controller, "clear_controlling_thread", None)
        if release is not None:
            release()


_Library = _OpenBLAS | _ThreadpoolctlLibrary


def _blas_libraries() -> list[_Library]:
    """The BLAS libraries loaded in this process (found on the first call, then kept)."""
    global _libraries
    if _libraries is None:
        _libraries = _find_libraries()
    return _libraries


#: file name beginnings of BLAS libraries other than OpenBLAS (threadpoolctl handles those)
_OTHER_BLAS = ("libmkl", "libblis", "libflexiblas", "libblas", "libcblas", "libarmpl")


def _find_libraries() -> list[_Library]:
    """Every OpenBLAS loaded, read from the dynamic linker's list (Linux); where the list is
    not available, or a BLAS of another kind (or an OpenMP OpenBLAS) is loaded, threadpoolctl's
    search, which handles every kind but takes 10-20 ms (it resolves every loaded library)."""
    paths = _loaded_libraries()
    if paths is not None:
        found: list[_Library] = []
        for path in paths:
            name = os.path.basename(path).lower()
            if "openblas" in name:
                lib = _OpenBLAS.open(path)
                if lib is None:
                    break
                found.append(lib)
            elif name.startswith(_OTHER_BLAS):
                break
        else:
            return found
    from threadpoolctl import ThreadpoolController

    controllers = ThreadpoolController().select(user_api="blas").lib_controllers
    return [_ThreadpoolctlLibrary(c) for c in controllers]


class _PhdrInfo(ctypes.Structure):
    """The leading fields of glibc's ``struct dl_phdr_info``."""

    _fields_ = [
        ("dlpi_addr", ctypes.c_void_p),
        ("dlpi_name", ctypes.c_char_p),
        ("dlpi_phdr", ctypes.c_void_p),
        ("dlpi_phnum", ctypes.c_uint16),
    ]


def _loaded_libraries() -> list[str] | None:
    """Paths of the shared libraries loaded in this process (``dl_iterate_phdr``), or None
    where the call is not available."""
    if not sys.platform.startswith("linux"):
        return None
    iterate = getattr(ctypes.CDLL(None), "dl_iterate_phdr", None)
    if iterate is None:
        return None
    paths: list[str] = []

    def visit(info: Any, _size: int, _data: Any) -> int:
        name = info.contents.dlpi_name
        if name:
            paths.append(os.fsdecode(name))
        return 0

    callback = ctypes.CFUNCTYPE(
        ctypes.c_int, ctypes.POINTER(_PhdrInfo), ctypes.c_size_t, ctypes.c_char_p
    )(visit)
    iterate(callback, None)
    return paths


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
