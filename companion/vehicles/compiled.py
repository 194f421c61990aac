"""Kernels written once as plain Python, compiled with numba on demand.

A kernel module marks its hot functions with :func:`kernel` (a marker, no
numba): importing and calling them runs plain Python, which is how a reader
reads them and how the design path uses them without importing numba.
:func:`compiled` returns the same module with every marked function compiled
(``numba.njit``): each compiled function is built from the very code object of
the plain one, with the module's globals in which the other kernels are their
compiled forms, so kernels call each other compiled. Nothing is written twice:
``.py_func.__code__`` of a compiled kernel is the plain function's code object
(and with ``NUMBA_DISABLE_JIT=1`` the "compiled" module runs interpreted).
"""

from __future__ import annotations

import types
from collections.abc import Callable
from functools import cache
from typing import Any, TypeVar

F = TypeVar("F", bound=Callable[..., Any])

_MARK = "__compiled_kernel__"


def kernel(fn: F) -> F:
    """Mark ``fn`` (numba's subset of Python) for :func:`compiled`; ``fn`` itself is unchanged."""
    setattr(fn, _MARK, True)
    return fn


@cache
def compiled(module: types.ModuleType) -> types.SimpleNamespace:
    """``module``'s public and private names, its :func:`kernel` functions compiled.

    Compiled once per process with ``numba.njit(cache=True)`` (the machine code
    is cached in ``__pycache__`` beside the module's source, so a later process
    loads it instead of compiling). Imports numba.
    """
    import numba

    namespace = dict(vars(module))
    for name, fn in vars(module).items():
        if isinstance(fn, types.FunctionType) and getattr(fn, _MARK, False):
            twin = types.FunctionType(
                fn.__code__, namespace, fn.__name__, fn.__defaults__, fn.__closure__
            )
            twin.__qualname__, twin.__doc__ = fn.__qualname__, fn.__doc__
            twin.__module__, twin.__kwdefaults__ = fn.__module__, fn.__kwdefaults__
            namespace[name] = numba.njit(cache=True)(twin)
    return types.SimpleNamespace(
        **{k: v for k, v in namespace.items() if not (k.startswith("__") and k.endswith("__"))}
    )
