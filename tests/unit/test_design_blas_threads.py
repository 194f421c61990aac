"""The design core's public calls run on one BLAS thread and give the caller's counts back."""

from __future__ import annotations

import importlib
import os
import threading

import numpy as np
import pytest
from threadpoolctl import OpenBLASController, threadpool_info, threadpool_limits

from companion.design import hinf_norm, loopshape
from companion.design._blas import _blas_libraries, blas_thread_counts, one_blas_thread
from companion.vehicles.paper_examples import EXAMPLES

# by name: the package's own ``ncf`` attribute is the function, not the module
ncf_module = importlib.import_module("companion.design.ncf")
blas_module = importlib.import_module("companion.design._blas")


@pytest.fixture
def two_threads():
    """Every BLAS library of the process at two threads for the test (as OpenBLAS's default
    on this 2-core machine), the previous counts restored after it."""
    with threadpool_limits(limits=2, user_api="blas"):
        OpenBLASController.clear_controlling_thread()  # any thread may set the count again
        if set(blas_thread_counts()) != {2}:
            pytest.skip(f"the BLAS libraries cannot be set to 2 threads: {blas_thread_counts()}")
        yield


def test_the_libraries_found_are_threadpoolctls() -> None:
    # numpy, scipy and slycot each ship their own OpenBLAS: all three must be limited. The
    # dynamic linker's list read directly must find what threadpoolctl's search finds.
    found = {os.path.realpath(lib.path) for lib in _blas_libraries()}
    reference = {
        os.path.realpath(info["filepath"])
        for info in threadpool_info()
        if info["user_api"] == "blas"
    }
    assert found == reference
    assert len(found) >= 3


def test_threadpoolctl_serves_where_the_linker_list_is_not_read(monkeypatch) -> None:
    monkeypatch.setattr(blas_module, "_loaded_libraries", lambda: None)
    libs = blas_module._find_libraries()
    assert libs and all(isinstance(lib, blas_module._ThreadpoolctlLibrary) for lib in libs)
    assert [lib.get() for lib in libs] == blas_thread_counts()


def test_loopshape_runs_on_one_thread_and_restores_the_count(two_threads, monkeypatch) -> None:
    seen: list[list[int | None]] = []
    solve = ncf_module._control_are

    def recording(P):
        seen.append(blas_thread_counts())
        return solve(P)

    monkeypatch.setattr(ncf_module, "_control_are", recording)
    ex = EXAMPLES["quadrotor"]
    loopshape(ex.plant, ex.W1, ex.W2)
    assert seen and all(set(counts) == {1} for counts in seen), seen
    assert set(blas_thread_counts()) == {2}


def test_a_count_of_one_is_left_alone() -> None:
    with threadpool_limits(limits=1, user_api="blas"):
        before = blas_thread_counts()
        hinf_norm(np.array([[2.0]]))
        assert blas_thread_counts() == before


def test_nested_calls_restore_once_at_the_outermost(two_threads) -> None:
    inner_counts: list[list[int | None]] = []

    @one_blas_thread
    def inner() -> None:
        inner_counts.append(blas_thread_counts())

    @one_blas_thread
    def outer() -> None:
        inner()
        inner_counts.append(blas_thread_counts())  # still limited after the inner call ended

    outer()
    assert all(set(c) == {1} for c in inner_counts)
    assert set(blas_thread_counts()) == {2}


def test_an_exception_restores_the_count(two_threads) -> None:
    with pytest.raises(ValueError, match="non-finite"):
        hinf_norm(np.array([[np.nan]]))
    assert set(blas_thread_counts()) == {2}


def test_overlapping_calls_restore_when_the_limiting_call_ends(two_threads) -> None:
    # A enters (limits), B enters (already limited), A leaves: restored by A's thread, B
    # still inside runs on the caller's count; B leaves: nothing left to restore.
    a_inside, b_inside, a_left, b_may_leave = (threading.Event() for _ in range(4))
    seen_in_b: list[list[int | None]] = []

    @one_blas_thread
    def call_a() -> None:
        a_inside.set()
        assert b_inside.wait(10)

    @one_blas_thread
    def call_b() -> None:
        seen_in_b.append(blas_thread_counts())
        b_inside.set()
        assert a_left.wait(10)
        seen_in_b.append(blas_thread_counts())
        assert b_may_leave.wait(10)

    ta = threading.Thread(target=call_a)
    tb = threading.Thread(target=lambda: (a_inside.wait(10), call_b()))
    ta.start()
    tb.start()
    ta.join(10)
    a_left.set()
    b_may_leave.set()
    tb.join(10)
    assert not ta.is_alive() and not tb.is_alive()
    assert [set(c) for c in seen_in_b] == [{1}, {2}]
    assert set(blas_thread_counts()) == {2}


def test_a_call_from_a_worker_thread_restores_the_count(two_threads) -> None:
    ex = EXAMPLES["trirotor"]
    seen: list[list[int | None]] = []
    worker = threading.Thread(target=lambda: seen.append(_design_then_counts(ex)))
    worker.start()
    worker.join(60)
    assert seen and set(seen[0]) == {2}
    assert set(blas_thread_counts()) == {2}


def _design_then_counts(ex) -> list[int | None]:
    loopshape(ex.plant, ex.W1, ex.W2)
    return blas_thread_counts()


def _design_bits() -> list[bytes]:
    out = []
    for name in ("trirotor", "quadrotor"):
        ex = EXAMPLES[name]
        design = loopshape(ex.plant, ex.W1, ex.W2)
        out += [np.ascontiguousarray(M).tobytes() for M in design._K]
        out.append(design.factors.X.tobytes())
    return out


def test_a_design_with_two_blas_threads_outside_is_bit_for_bit_the_one_thread_design(
    two_threads,
) -> None:
    # docs/campaigns.md: a session with OpenBLAS's default threads designs what ffb designs
    with_two = _design_bits()
    with threadpool_limits(limits=1, user_api="blas"):
        with_one = _design_bits()
    assert with_two == with_one
