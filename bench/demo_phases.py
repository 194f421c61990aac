"""Where ``ffb demo`` spends its time: one run in this process, its phases timed.

    python bench/demo_phases.py [DEMO OPTIONS]      # default: --lockstep

Runs ``companion.cli.main(["demo", ...])`` (whatever tree is first on ``PYTHONPATH``)
with timers around its phases and prints, per phase, its wall time and the CPU of
the whole process (all threads: the telemetry publisher and Zenoh's threads
included) in s:

* ``imports``: from this script's start to the command's parser (the ``ffb``
  console script pays the same imports);
* ``plant start``: the plant's start (in process: its imports and its compiled
  kernels, and numba's own start-up, the first kernel of the process);
* ``design``: the control law's construction (synthesis, discretisation, the
  companion's kernels);
* ``flight``: the loop, from the first state to the last step;
* ``telemetry close``: the bus's drain and its delivery barrier;
* ``other``: the rest of the command (argument checks, the telemetry session,
  the link, the summary), so that the phases add up to the whole.

The demo's printed ``(wall time)`` covers plant start, design and flight. A phase
the tree does not have (an older revision) is left out. Prints numbers; asserts
nothing. With the machine's speed beside them: the reference workload of
``bench/machine_speed.py`` (ms) and the load average.
"""

from __future__ import annotations

import functools
import os
import sys
import time

T0_WALL, T0_CPU = time.perf_counter(), time.process_time()

PHASES = (  # (module, attribute path, phase)
    ("companion.runtime.plant_process", "PlantProcess.__enter__", "plant start"),
    ("companion.runtime.run", "build_law", "design"),
    ("companion.runtime.loop", "Loop.run", "flight"),
    ("companion.telemetry.bus", "TelemetryBus.close", "telemetry close"),
    ("companion.cli", "build_parser", "imports end"),
)


def _instrument(spent: dict[str, list[float]]) -> None:
    """Wrap each phase's function so that its wall and process CPU are added to ``spent``."""
    import importlib

    for module_name, path, phase in PHASES:
        try:
            owner = importlib.import_module(module_name)
            *outer, name = path.split(".")
            for part in outer:
                owner = getattr(owner, part)
            original = getattr(owner, name)
        except (ImportError, AttributeError):
            continue

        def timed(*a, __original=original, __phase=phase, **k):
            w, c = time.perf_counter(), time.process_time()
            try:
                return __original(*a, **k)
            finally:
                acc = spent.setdefault(__phase, [0.0, 0.0])
                acc[0] += time.perf_counter() - w
                acc[1] += time.process_time() - c

        setattr(owner, name, functools.wraps(original)(timed))


def main(argv: list[str]) -> int:
    import contextlib
    import io

    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # as the ffb console script sets it
    spent: dict[str, list[float]] = {}
    import companion.cli as cli

    _instrument(spent)
    started: dict[str, float] = {}
    build_parser = cli.build_parser

    def parser_after_imports(*a, **k):
        started.setdefault("wall", time.perf_counter())
        started.setdefault("cpu", time.process_time())
        return build_parser(*a, **k)

    cli.build_parser = parser_after_imports
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        code = cli.main(["demo", *(argv or ["--lockstep"])])
    # the command module's imports happen inside build_parser: count them with the imports
    imports = (
        started["wall"] - T0_WALL + spent.get("imports end", [0.0, 0.0])[0],
        started["cpu"] - T0_CPU + spent.get("imports end", [0.0, 0.0])[1],
    )
    total = (time.perf_counter() - T0_WALL, time.process_time() - T0_CPU)
    wall_line = [line for line in out.getvalue().splitlines() if line.startswith("(wall time")]
    from bench.machine_speed import machine_reference_ms

    rows = [("imports", *imports)]
    rows += [(p, *spent[p]) for _, _, p in PHASES if p in spent and p != "imports end"]
    rows.append(
        (
            "other",
            total[0] - sum(r[1] for r in rows),
            total[1] - sum(r[2] for r in rows),
        )
    )
    print(f"ffb demo {' '.join(argv or ['--lockstep'])}: exit code {code}, {' '.join(wall_line)}")
    for phase, wall, cpu in rows:
        print(f"  {phase:16s} {wall:6.3f} s wall {cpu:6.3f} s CPU")
    print(
        f"  {'whole':16s} {total[0]:6.3f} s wall {total[1]:6.3f} s CPU (from this script's start)"
    )
    print(f"  machine reference {machine_reference_ms():.1f} ms, load {os.getloadavg()[0]:.2f}")
    return 0


if __name__ == "__main__":
    sys.path.append(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))  # bench.*
    sys.exit(main(sys.argv[1:]))
