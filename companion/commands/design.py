"""``ffb design reproduce``: the paper's H-infinity table, figures and the retuning claim."""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path
from typing import Any

from companion.commands.design_compare import register_compare
from companion.commands.jsonable import write_json
from companion.vehicles.paper_data import EXAMPLE_NAMES


def register(sub: argparse._SubParsersAction) -> None:
    """Add ``ffb design`` with its subcommands ``reproduce`` and ``compare``."""
    design = sub.add_parser(
        "design",
        help="controller design: reproduce the paper's numbers, compare with 2-DOF loop shaping",
    )
    dsub = design.add_subparsers(dest="design_command", metavar="SUBCOMMAND")
    rep = dsub.add_parser(
        "reproduce",
        help="design the paper's three examples and compare with its H-infinity table",
        description=(
            "Designs the three examples of Kara-Mohamed (2017) with H-infinity loop shaping "
            "(optimal McFarlane-Glover controller) and the Ff/Fb controller, computes the exact "
            "H-infinity norms of T_ry and T_ru in shaped and physical coordinates, and tests the "
            "paper's retuning-bandwidth claim. Prints a table; optionally writes JSON and figures."
        ),
    )
    rep.add_argument("--json", type=Path, metavar="PATH", help="write the results as JSON")
    rep.add_argument(
        "--figures", type=Path, metavar="DIR", help="write the frequency-domain figures (PNG)"
    )
    rep.add_argument(
        "--example",
        choices=sorted(EXAMPLE_NAMES),
        action="append",
        help="only these examples (repeatable)",
    )
    rep.add_argument(
        "--skip-claims", action="store_true", help="skip the retuning-bandwidth search (about 20 s)"
    )
    rep.add_argument(
        "--gamma-factor",
        type=float,
        default=1.0,
        help="gamma = factor * gamma_min (default 1: the optimal controller; MATLAB's ncfsyn suboptimal default is 1.1)",
    )
    rep.set_defaults(func=run_reproduce)
    register_compare(dsub)
    from companion.commands import design_synthesize

    design_synthesize.register(dsub)
    design.set_defaults(func=lambda args: (design.print_help(), 2)[1])


def run_reproduce(args: argparse.Namespace) -> int:
    """Compute, print, and write what was asked."""
    from companion.design.claims import search_retune
    from companion.reports.design_table import format_table
    from companion.reports.reproduce import claims_block, design_example, reproduce_example
    from companion.vehicles.paper_examples import EXAMPLES

    if not math.isfinite(args.gamma_factor) or args.gamma_factor < 1.0:
        print(
            f"ffb design reproduce: --gamma-factor must be >= 1, got {args.gamma_factor}",
            file=sys.stderr,
        )
        return 2
    names = args.example or list(EXAMPLE_NAMES)
    results: dict[str, Any] = {"examples": {}}
    for name in names:
        print(f"designing {name} ...", file=sys.stderr)
        results["examples"][name] = reproduce_example(EXAMPLES[name], args.gamma_factor)
    if not args.skip_claims:

        def progress(i: int, n: int) -> None:
            if i % 50 == 0 or i == n:
                print(
                    f"\rretuning search (tri-rotor feedback-only family): {i}/{n} grid designs",
                    end="",
                    file=sys.stderr,
                )

        result = search_retune(progress=progress)
        print(file=sys.stderr)
        results["claims"] = claims_block(result)
    print(format_table(results))
    if args.json:
        write_json(args.json, results)
    if args.figures:
        from companion.reports.frequency_figures import write_figures

        for name in names:
            design, ffb, fb = design_example(EXAMPLES[name], args.gamma_factor)
            for path in write_figures(name, design, ffb, fb, args.figures):
                print(f"wrote {path}", file=sys.stderr)
    return 0
