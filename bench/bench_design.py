"""Benchmark of the design core as a user meets it, before and after side by side.

    python bench/bench_design.py [--before REF] [--rounds 5] [--repeat 15]
                                 [--threads default|pinned|both] [--tables]

Each figure is measured in a new interpreter that imports the design core the
way a user's script does (``from companion.design import loopshape,
ffb_controller, hinf_norm``), with OpenBLAS's default threads (``default``: no
``OPENBLAS_NUM_THREADS``; ``pinned``: ``OPENBLAS_NUM_THREADS=1``, as the ``ffb``
command sets). "before" is the design core of the git revision ``--before``
(exported with ``git archive`` into a temporary directory), "after" this tree;
the two are run in turn, ``--rounds`` times each, alternating which goes first,
and every figure is the median over the rounds. Printed per side:

* the tri-rotor's whole design (synthesis, both controllers, the eight
  H-infinity norms of ``T_ry`` and ``T_ru``, shaped and physical), the first call
  of the process and the median of ``--repeat`` calls after it (target < 30 ms);
  the tri-rotor synthesis alone, and the trainer's whole design;
* ``control.hinfsyn`` (SLICOT ``sb10ad``) on the tri-rotor's four-block
  generalised plant against the synthesis (target >= 200x, one ``hinfsyn`` call
  per process: about 2.5 s);
* per closed loop of the three examples, ``hinf_norm`` against python-control's
  ``norm(G, "inf")`` (SLICOT ``ab13dd``) at the same tolerance, called
  alternately: the ratio of the medians (target <= 1 on every loop), and the
  worst loop.

Times are CPU time of the measuring process (``time.process_time``: BLAS threads
spinning for work count, as they cost a shared machine), wall time beside the
whole design. Beside each figure, the machine's speed: the fixed pure-Python
reference workload of ``bench/machine_speed.py`` (as ``bench_lockstep.py``),
timed before and after the measurement, the slower of the two (ms of the
measuring thread's CPU, so that BLAS threads still spinning in the process do
not count; a larger value marks a slower period of a shared machine). The load average is printed.
The "after" side also prints the cost of the design core's BLAS thread limit
(``companion/design/_blas.py``) per call. ``OPENBLAS_CORETYPE``, where set, is
left as it is and printed.

``--tables`` prints instead this tree's detailed tables in this process: design
and norms per example, ``hinf_norm`` against ``ab13dd`` per loop, the whole
design, nu-gap and gap, synthesis against ``hinfsyn``.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import tempfile
import time
from pathlib import Path

import control as ct
import numpy as np
from machine_speed import machine_reference_ms
from revisions import export_revision, run_worker

from companion.design import ffb_controller, gap, hinf_norm, loopshape, nugap
from companion.design._matrices import series
from companion.design.analysis import loop_norms, split_closed_loop
from companion.design.compare import PAPER_DELTA2
from companion.design.loopshaping import shape_plant
from companion.design.validate import as_matrices
from companion.vehicles.paper_examples import EXAMPLES

TOL = 1e-10
REPO = Path(__file__).resolve().parents[1]
#: the last revision before the design core's one-BLAS-thread calls and shared decoupled parts
BEFORE = "f0d47a8415425546e57ce6411d7212aded508faf"


def _timeit(fn, repeat: int) -> tuple[float, object]:
    """Median CPU time (s) of ``repeat`` calls of ``fn`` and its last result."""
    times, out = [], None
    for _ in range(repeat):
        t0 = time.process_time()
        out = fn()
        times.append(time.process_time() - t0)
    return statistics.median(times), out


def _timeit_pair(fn_a, fn_b, repeat: int) -> tuple[float, float, object, object]:
    """Median CPU times (s) of ``fn_a`` and ``fn_b`` called alternately, and their last results."""
    times_a, times_b, out_a, out_b = [], [], None, None
    for _ in range(repeat):
        t0 = time.process_time()
        out_a = fn_a()
        t1 = time.process_time()
        out_b = fn_b()
        t2 = time.process_time()
        times_a.append(t1 - t0)
        times_b.append(t2 - t1)
    return statistics.median(times_a), statistics.median(times_b), out_a, out_b


def four_block_plant(Ps: ct.StateSpace) -> ct.StateSpace:
    A, B, C, D = (np.asarray(x) for x in (Ps.A, Ps.B, Ps.C, Ps.D))
    n, m, p = A.shape[0], B.shape[1], C.shape[0]
    Bg = np.hstack([np.zeros((n, p)), B, B])
    Cg = np.vstack([C, np.zeros((m, n)), C])
    Dg = np.block(
        [[np.eye(p), D, D], [np.zeros((m, p)), np.zeros((m, m)), np.eye(m)], [np.eye(p), D, D]]
    )
    return ct.ss(A, Bg, Cg, Dg)


def whole_design(ex) -> None:
    design = loopshape(ex.plant, ex.W1, ex.W2)
    ctrls = (ffb_controller(design), ffb_controller(design, mode="fb"))
    return [loop_norms(c, co) for c in ctrls for co in ("shaped", "physical")]


def bench_examples(repeat: int) -> None:
    print(f"{'example':<13}{'synthesis ms':>13}{'+ffb ms':>9}{'+8 norms ms':>13}{'total ms':>10}")
    for name, ex in EXAMPLES.items():
        t_syn, design = _timeit(lambda: loopshape(ex.plant, ex.W1, ex.W2), repeat)
        t_ctrl, ctrls = _timeit(
            lambda: (ffb_controller(design), ffb_controller(design, mode="fb")), repeat
        )
        t_norm, _ = _timeit(
            lambda: [loop_norms(c, co) for c in ctrls for co in ("shaped", "physical")], repeat
        )
        total = (t_syn + t_ctrl + t_norm) * 1e3
        print(
            f"{name:<13}{t_syn * 1e3:>13.2f}{t_ctrl * 1e3:>9.2f}{t_norm * 1e3:>13.1f}{total:>10.1f}"
        )


def bench_norms(repeat: int) -> float:
    """Per-loop table; returns the worst time ratio."""
    print(
        f"\n{'loop':<34}{'states':>7}{'hinf_norm ms':>14}{'ab13dd ms':>11}{'ratio':>7}"
        f"{'hinf_norm':>20}{'ab13dd':>20}"
    )
    worst = 0.0
    for label, states, Gs in _loops():
        t_ours, t_ref, (ours, _), ref = _timeit_pair(
            lambda: hinf_norm(Gs, TOL), lambda: ct.norm(Gs, "inf", tol=TOL), repeat
        )
        ratio = t_ours / t_ref
        worst = max(worst, ratio)
        print(
            f"{label:<34}{states:>7}{t_ours * 1e3:>14.2f}{t_ref * 1e3:>11.2f}{ratio:>7.2f}"
            f"{ours:>20.12g}{float(ref):>20.12g}"
        )
    print(f"worst ratio hinf_norm / ab13dd: {worst:.3f} (target <= 1)")
    return worst


def bench_gap(repeat: int) -> None:
    """nu-gap and gap between ``Ps`` and ``W2 P Delta^2 W1`` (``Delta^2`` on every input)."""
    print(
        f"\n{'example':<13}{'states':>8}{'nugap ms':>10}{'gap ms':>9}{'nugap':>14}{'gap':>14}{'b_max':>9}"
    )
    for name, delta2 in PAPER_DELTA2.items():
        ex = EXAMPLES[name]
        design = loopshape(ex.plant, ex.W1, ex.W2)
        m = design._P.ninputs
        D = as_matrices(ct.append(*([ct.ss(delta2)] * m)) if m > 1 else ct.ss(delta2), "Delta^2")
        perturbed = shape_plant(series(design._P, D), design._W1, design._W2).to_statespace()
        t_nu, (nu, _) = _timeit(lambda: nugap(design.Ps, perturbed), repeat)
        t_gap, value = _timeit(lambda: gap(design.Ps, perturbed), max(1, repeat // 3))
        states = f"{design.Ps.nstates}/{perturbed.nstates}"
        print(
            f"{name:<13}{states:>8}{t_nu * 1e3:>10.1f}{t_gap * 1e3:>9.1f}"
            f"{nu:>14.9f}{value:>14.9f}{design.b_max:>9.4f}"
        )


def bench_synthesis(repeat: int) -> None:
    ex = EXAMPLES["trirotor"]
    t_syn, design = _timeit(lambda: loopshape(ex.plant, ex.W1, ex.W2), repeat)
    G = four_block_plant(design.Ps)
    t_peer, (_, _, gam, _) = _timeit(lambda: ct.hinfsyn(G, 6, 6), max(1, repeat // 3))
    print("\ntri-rotor synthesis, 30-state shaped plant, four-block problem")
    print(
        f"  loopshape (closed form)   {t_syn * 1e3:9.2f} ms   gamma_min = {design.gamma_min:.10f}"
    )
    print(f"  control.hinfsyn (sb10ad)  {t_peer * 1e3:9.2f} ms   gamma     = {gam:.10f}")
    print(f"  speed-up                  {t_peer / t_syn:9.1f} x   (target >= 200 x)")
    rel = abs(gam - design.gamma_min) / design.gamma_min
    print(f"  relative gamma difference {rel:9.2e}     (target <= 1e-6)")


def _reference_around(fn):
    """``fn()`` with the machine reference timed before and after: (result, slower reference ms)."""
    before = machine_reference_ms(clock=time.thread_time)
    out = fn()
    return out, max(before, machine_reference_ms(clock=time.thread_time))


def _cpu_median(fn, repeat: int) -> tuple[float, float]:
    """Median CPU and wall ms of ``repeat`` calls of ``fn``."""
    cpu, wall = [], []
    for _ in range(repeat):
        c0, w0 = time.process_time(), time.perf_counter()
        fn()
        cpu.append(time.process_time() - c0)
        wall.append(time.perf_counter() - w0)
    return statistics.median(cpu) * 1e3, statistics.median(wall) * 1e3


def _loops():
    """``(label, states, StateSpace)`` of every closed loop of the three examples."""
    out = []
    for name, ex in EXAMPLES.items():
        design = loopshape(ex.plant, ex.W1, ex.W2)
        for mode in ("ffb", "fb"):
            ctrl = ffb_controller(design, mode=mode)
            for co in ("shaped", "physical"):
                cl = ctrl.closed_loop_matrices(co)
                for label, G in zip(("T_ry", "T_ru"), split_closed_loop(cl, ctrl.noutputs)):
                    out.append((f"{name} {mode} {co} {label}", G.nstates, G.to_statespace()))
    return out


def _thread_limit_cost() -> dict[str, float] | None:
    """us per call of the design core's BLAS thread limit (None where the tree has none)."""
    try:
        from companion.design import _blas
    except ImportError:
        return None
    from threadpoolctl import threadpool_limits

    def per_call(fn, n: int = 2000) -> float:
        t0 = time.perf_counter()
        for _ in range(n):
            fn()
        return (time.perf_counter() - t0) / n * 1e6

    noop = _blas.one_blas_thread(lambda: None)
    nested = _blas.one_blas_thread(lambda: noop())
    out = {"outermost_us": per_call(noop), "nested_extra_us": per_call(nested) - per_call(noop)}
    with threadpool_limits(limits=1, user_api="blas"):
        out["already_one_thread_us"] = per_call(noop)
    out["counts"] = _blas.blas_thread_counts()
    return out


def worker(repeat: int) -> dict:
    """All figures of one process (the code under test comes from ``PYTHONPATH``)."""
    import companion.design

    tri, trainer = EXAMPLES["trirotor"], EXAMPLES["quadrotor"]
    rows: dict[str, dict] = {}
    c0, w0 = time.process_time(), time.perf_counter()
    whole_design(tri)
    rows["whole_first"] = {
        "cpu_ms": (time.process_time() - c0) * 1e3,
        "wall_ms": (time.perf_counter() - w0) * 1e3,
    }
    for key, fn in (
        ("whole", lambda: whole_design(tri)),
        ("loopshape", lambda: loopshape(tri.plant, tri.W1, tri.W2)),
        ("trainer_whole", lambda: whole_design(trainer)),
    ):
        (cpu, wall), ref = _reference_around(lambda: _cpu_median(fn, repeat))
        rows[key] = {"cpu_ms": cpu, "wall_ms": wall, "reference_ms": ref}
    G = four_block_plant(loopshape(tri.plant, tri.W1, tri.W2).Ps)
    (cpu, _), ref = _reference_around(lambda: _cpu_median(lambda: ct.hinfsyn(G, 6, 6), 1))
    rows["hinfsyn"] = {"cpu_ms": cpu, "reference_ms": ref}

    def norm_table():
        table = {}
        for label, states, Gs in _loops():
            ours, peer = [], []
            for _ in range(repeat):
                t0 = time.process_time()
                value = hinf_norm(Gs, TOL)[0]
                t1 = time.process_time()
                ref_value = float(ct.norm(Gs, "inf", tol=TOL))
                t2 = time.process_time()
                ours.append(t1 - t0)
                peer.append(t2 - t1)
            table[label] = {
                "states": states,
                "ours_ms": statistics.median(ours) * 1e3,
                "peer_ms": statistics.median(peer) * 1e3,
                "value": value,
                "peer_value": ref_value,
            }
        return table

    norms, ref = _reference_around(norm_table)
    return {
        "code": str(Path(companion.design.__file__).resolve().parents[2]),
        "rows": rows,
        "norms": norms,
        "norms_reference_ms": ref,
        "thread_limit": _thread_limit_cost(),
    }


def _run_worker(tree: Path, pinned: bool, repeat: int) -> dict:
    env = {k: v for k, v in os.environ.items() if k != "OPENBLAS_NUM_THREADS"}
    env["PYTHONPATH"] = str(tree)
    if pinned:
        env["OPENBLAS_NUM_THREADS"] = "1"
    return run_worker(__file__, tree, ["--repeat", str(repeat)], env, timeout=900)


def _median(results: list[dict], *keys: str) -> float:
    values = []
    for r in results:
        for k in keys:
            r = r[k]
        values.append(r)
    return statistics.median(values)


def _side(results: list[dict]) -> dict[str, float]:
    """The medians over rounds of one side's figures."""
    m = {}
    for row in ("whole_first", "whole", "loopshape", "trainer_whole", "hinfsyn"):
        m[row] = _median(results, "rows", row, "cpu_ms")
        if row != "hinfsyn":
            m[row + "_wall"] = _median(results, "rows", row, "wall_ms")
        if row != "whole_first":
            m[row + "_ref"] = _median(results, "rows", row, "reference_ms")
    m["speedup"] = statistics.median(
        r["rows"]["hinfsyn"]["cpu_ms"] / r["rows"]["loopshape"]["cpu_ms"] for r in results
    )
    m["norms_ref"] = _median(results, "norms_reference_ms")
    return m


def _loop_ratios(results: list[dict]) -> dict[str, float]:
    """Per loop, the median over rounds of ``hinf_norm`` / ``norm(G, "inf")`` (CPU time)."""
    labels = results[0]["norms"]
    return {
        label: statistics.median(
            r["norms"][label]["ours_ms"] / r["norms"][label]["peer_ms"] for r in results
        )
        for label in labels
    }


def compare(args: argparse.Namespace) -> None:
    print(
        f"load average: {' '.join(f'{x:.2f}' for x in os.getloadavg())}, {os.cpu_count()} cores, "
        f"OPENBLAS_CORETYPE={os.environ.get('OPENBLAS_CORETYPE', 'unset')}; before = {args.before}, "
        f"after = this tree; {args.rounds} rounds, {args.repeat} calls per figure"
    )
    modes = {"default": (False,), "pinned": (True,), "both": (False, True)}[args.threads]
    with tempfile.TemporaryDirectory(prefix="bench_design_before_") as tmp:
        before_tree = export_revision(args.before, Path(tmp))
        for pinned in modes:
            sides: dict[str, list[dict]] = {"before": [], "after": []}
            for k in range(args.rounds):
                order = ("before", "after") if k % 2 == 0 else ("after", "before")
                for side in order:
                    tree = before_tree if side == "before" else REPO
                    sides[side].append(_run_worker(tree, pinned, args.repeat))
            _print_comparison(sides, pinned)
    print(f"load average at the end: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")


def _print_comparison(sides: dict[str, list[dict]], pinned: bool) -> None:
    threads = "OPENBLAS_NUM_THREADS=1" if pinned else "OpenBLAS's default threads"
    b, a = _side(sides["before"]), _side(sides["after"])
    print(f"\n{threads}: CPU ms, medians over rounds (machine reference ms beside)")
    print(f"{'':44}{'before':>20}{'after':>20}   target")

    def row(label: str, key: str, target: str, fmt: str = "{:.1f} ms") -> None:
        cells = []
        for m in (b, a):
            ref = m.get(key + "_ref")
            cells.append(fmt.format(m[key]) + (f" ({ref:.1f})" if ref is not None else ""))
        print(f"{label:<44}{cells[0]:>20}{cells[1]:>20}   {target}")

    row("tri-rotor whole design, first call", "whole_first", "")
    row("tri-rotor whole design", "whole", "< 30 ms")
    print(f"{'  wall':<44}{b['whole_wall']:>17.1f} ms{a['whole_wall']:>17.1f} ms")
    row("tri-rotor synthesis (loopshape)", "loopshape", "")
    row("trainer whole design", "trainer_whole", "")
    row("control.hinfsyn, tri-rotor four-block", "hinfsyn", "")
    print(
        f"{'speed-up hinfsyn / loopshape':<44}{b['speedup']:>19.0f}x{a['speedup']:>19.0f}x   >= 200x"
    )
    rb, ra = _loop_ratios(sides["before"]), _loop_ratios(sides["after"])
    worst_b, worst_a = max(rb, key=rb.get), max(ra, key=ra.get)
    print(
        f"{'hinf_norm / norm(G, inf), worst loop':<44}{rb[worst_b]:>14.2f} ({b['norms_ref']:.1f})"
        f"{ra[worst_a]:>14.2f} ({a['norms_ref']:.1f})   <= 1 on every loop"
    )
    print(f"  worst before: {worst_b}; worst after: {worst_a}")
    last = sides["after"][-1]["norms"]
    print(
        f"\n{'loop':<34}{'states':>7}{'before':>8}{'after':>8}{'hinf_norm (after)':>20}{'ab13dd':>20}"
    )
    for label, r in last.items():
        print(
            f"{label:<34}{r['states']:>7}{rb[label]:>8.2f}{ra[label]:>8.2f}"
            f"{r['value']:>20.12g}{r['peer_value']:>20.12g}"
        )
    limit = sides["after"][-1]["thread_limit"]
    if limit is not None:
        print(
            f"\nBLAS thread limit per public call (after): outermost {limit['outermost_us']:.1f} us, "
            f"nested +{limit['nested_extra_us']:.1f} us, every library already at one thread "
            f"{limit['already_one_thread_us']:.1f} us; thread counts outside the calls {limit['counts']}"
        )


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--before", default=BEFORE, help="git revision of the 'before' side")
    parser.add_argument("--rounds", type=int, default=5, help="processes per side (median)")
    parser.add_argument("--repeat", type=int, default=15, help="calls per figure in a process")
    parser.add_argument("--threads", choices=("default", "pinned", "both"), default="default")
    parser.add_argument("--tables", action="store_true", help="this tree's detailed tables instead")
    parser.add_argument(
        "--skip-hinfsyn", action="store_true", help="--tables: leave out the hinfsyn comparison"
    )
    parser.add_argument(
        "--norms-only", action="store_true", help="--tables: the per-loop table only"
    )
    parser.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.worker:
        print(json.dumps(worker(args.repeat)))
        return
    if not args.tables:
        compare(args)
        return
    print(
        f"load average: {' '.join(f'{x:.2f}' for x in os.getloadavg())}, {os.cpu_count()} cores, "
        f"OPENBLAS_NUM_THREADS={os.environ.get('OPENBLAS_NUM_THREADS', 'unset')}"
    )
    if args.norms_only:
        bench_norms(args.repeat)
        return
    bench_examples(args.repeat)
    bench_norms(args.repeat)
    t_whole, _ = _timeit(lambda: whole_design(EXAMPLES["trirotor"]), args.repeat)
    print(
        f"\ntri-rotor whole design (synthesis, both controllers, 8 norms): {t_whole * 1e3:.1f} ms"
        " (target < 30 ms)"
    )
    bench_gap(args.repeat)
    if not args.skip_hinfsyn:
        bench_synthesis(args.repeat)


if __name__ == "__main__":
    main()
