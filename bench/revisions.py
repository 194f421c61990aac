"""Another git revision of this repository as a tree of files (for before/after benchmarks)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def export_revision(ref: str, into: Path) -> Path:
    """The tree of git revision ``ref`` of this repository, exported into ``into`` (returned)."""
    archive = subprocess.run(
        ["git", "-C", str(REPO), "archive", "--format=tar", ref],
        check=True,
        capture_output=True,
        timeout=120,
    ).stdout
    subprocess.run(["tar", "-x", "-C", str(into)], input=archive, check=True, timeout=120)
    return into


def run_worker(
    script: str, tree: Path, argv: list[str], env: dict[str, str], timeout: float
) -> dict:
    """``python SCRIPT --worker ARGV`` with ``env`` in ``tree``: the JSON of its last output line.

    The line's ``code`` (the tree the worker imported the product from) must be ``tree``.
    """
    out = subprocess.run(
        [sys.executable, str(Path(script).resolve()), "--worker", *argv],
        env=env,
        cwd=str(tree),
        check=True,
        capture_output=True,
        text=True,
        timeout=timeout,
    ).stdout
    result: dict = json.loads(out.strip().splitlines()[-1])
    if Path(result["code"]) != tree.resolve():
        raise SystemExit(f"the worker measured {result['code']}, not {tree}")
    return result


def side_trees(before: str, tmp: Path) -> tuple[dict[str, Path], dict[str, dict[str, str]]]:
    """The two sides of a before/after benchmark and a worker environment for each.

    ``before``: git revision ``before`` exported into ``tmp/before``; ``after``: this tree.
    Each side's environment has its tree first on ``PYTHONPATH`` and a numba cache of its
    own (``NUMBA_CACHE_DIR``, a new directory under ``tmp``), so neither loads the other's
    compiled kernels.
    """
    (tmp / "before").mkdir()
    trees = {"before": export_revision(before, tmp / "before"), "after": REPO}
    envs = {}
    for side, tree in trees.items():
        cache = tmp / f"numba-{side}"
        cache.mkdir()
        envs[side] = dict(os.environ, PYTHONPATH=str(tree), NUMBA_CACHE_DIR=str(cache))
    return trees, envs
