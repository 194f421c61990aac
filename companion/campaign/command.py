"""``ffb campaign``: robustness campaigns of lockstep closed loops on Dask, and their report.

    ffb campaign SPEC.toml [--runs N] [--scheduler ADDRESS] [--workers K] [--out RESULTS.parquet] [--resume]
    ffb campaign --example
    ffb campaign report RESULTS.parquet [--figures DIR] [--json PATH]

Exit codes: 0 done, 1 some runs could not run (error rows written), 2 bad
spec or options, 130 interrupted (finished rows kept; ``--resume`` continues).
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import sys

from companion.campaign import PLANT_HOSTS

_log = logging.getLogger(__name__)


def _positive_int(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}") from None
    if v <= 0:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {v}")
    return v


def _campaign(args: argparse.Namespace) -> int:
    from companion.campaign.spec import EXAMPLE_SPEC, load_spec

    if args.example:
        sys.stdout.write(EXAMPLE_SPEC)
        return 0
    if not args.spec:
        print(
            "ffb campaign: error: give SPEC.toml (or --example, or report RESULTS)", file=sys.stderr
        )
        return 2
    if args.spec == "report":
        return _report(args)
    if args.results or args.figures or args.json:
        print(
            "ffb campaign: error: RESULTS, --figures and --json belong to `ffb campaign report`",
            file=sys.stderr,
        )
        return 2
    try:
        spec = load_spec(args.spec)
    except ValueError as exc:
        print(f"ffb campaign: error: {exc}", file=sys.stderr)
        return 2
    from companion.campaign.driver import run_campaign

    out = args.out or f"{spec.name}.parquet"
    runs = args.runs or spec.runs
    where = args.scheduler or f"a LocalCluster ({args.workers or 'one worker per core'})"
    print(
        f"ffb campaign: {spec.name!r}, {runs} runs of {spec.duration_s:g} s on {where} -> {out}",
        flush=True,
    )
    try:
        outcome = run_campaign(
            spec,
            out,
            runs=runs,
            scheduler=args.scheduler,
            workers=args.workers,
            resume=args.resume,
            plant_host=args.plant_host,
        )
    except ValueError as exc:
        print(f"ffb campaign: error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:
        print(f"ffb campaign: error: cannot reach the cluster: {exc}", file=sys.stderr)
        return 2
    done = len(outcome.written)
    print(
        f"{done} runs written ({outcome.failed} not passed, {outcome.errors} errors) in "
        f"{outcome.wall_s:.1f} s"
        + (f", {done / outcome.wall_s * 60:.1f} runs/min" if outcome.wall_s > 0 and done else "")
        + (
            f"; {len(outcome.requested) - done} left: rerun with --resume"
            if outcome.interrupted
            else ""
        )
        + (" (nothing to do)" if not outcome.requested else "")
    )
    print(f"report: ffb campaign report {out} --figures {spec.name}-figures")
    if outcome.interrupted:
        return 130
    return 1 if outcome.errors else 0


def _report(args: argparse.Namespace) -> int:
    from companion.campaign.dataset import read_table
    from companion.campaign.report import analyse, format_report, write_figures

    if not args.results:
        print("ffb campaign report: error: give RESULTS.parquet", file=sys.stderr)
        return 2
    try:
        rows = read_table(args.results).to_pylist()
        analysis = analyse(rows)
    except (ValueError, OSError) as exc:
        print(f"ffb campaign report: error: {exc}", file=sys.stderr)
        return 2
    print(format_report(analysis))
    if args.figures:
        paths = write_figures(rows, analysis, args.figures)
        print(f"\n{len(paths)} figures written to {args.figures}")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(analysis, fh, indent=2, default=_json_default)
        print(f"analysis written to {args.json}")
    return 0


def _json_default(o):
    if isinstance(o, float) and not math.isfinite(o):
        return None
    return str(o)


def register(sub: argparse._SubParsersAction) -> None:
    """Add ``ffb campaign`` (and its ``report`` form)."""
    p = sub.add_parser(
        "campaign",
        help="run a robustness campaign of lockstep closed loops on Dask; `report` summarises one",
        description="Fly every run of SPEC.toml (a pure function of the spec and the run index) in lockstep "
        "on a Dask cluster, writing one Parquet part file per run as it completes. "
        "`ffb campaign report RESULTS.parquet` prints pass rates with 95 % intervals and writes figures.",
    )
    p.add_argument(
        "spec",
        nargs="?",
        metavar="SPEC.toml|report",
        help="the campaign spec (see --example), or report",
    )
    p.add_argument(
        "results",
        nargs="?",
        metavar="RESULTS.parquet",
        help="report: the campaign's results directory",
    )
    p.add_argument("--example", action="store_true", help="print a commented spec to start from")
    p.add_argument(
        "--runs", type=_positive_int, metavar="N", help="number of runs (default: the spec's)"
    )
    p.add_argument(
        "--scheduler",
        metavar="ADDRESS",
        help="an existing Dask scheduler, e.g. tcp://HOST:8786 (default: a LocalCluster on 127.0.0.1)",
    )
    p.add_argument(
        "--workers",
        type=_positive_int,
        metavar="K",
        help="LocalCluster worker processes, one thread each (default: one per core)",
    )
    p.add_argument(
        "--out",
        metavar="RESULTS.parquet",
        help="results directory, a Parquet dataset of part files (default NAME.parquet)",
    )
    p.add_argument("--resume", action="store_true", help="run only the indices missing from --out")
    p.add_argument(
        "--plant-host",
        choices=PLANT_HOSTS,
        default="memory",
        help="where each run's plant runs: in the worker behind an in-memory MAVLink pipe "
        "(memory, default, fastest) or as an ffb-sitl child process over UDP (process); "
        "the rows are the same",
    )
    p.add_argument("--figures", metavar="DIR", help="report: write the figures (PNG) into DIR")
    p.add_argument("--json", metavar="PATH", help="report: also write the analysis as JSON")
    p.set_defaults(func=_campaign)
