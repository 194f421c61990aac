"""The Dask driver: send ``run(spec, index)`` for every missing index to a cluster, write rows as they come.

Default cluster: a ``distributed.LocalCluster`` on 127.0.0.1, one worker
process per core, one thread each, every socket (scheduler, nannies,
workers, their HTTP servers) on 127.0.0.1 with free ports (a run is one thread:
the companion and, behind an in-memory MAVLink pipe, the plant, taking turns in
lockstep; so one worker per core keeps every core busy). With ``scheduler`` the same runs
go to an existing cluster (``tcp://HOST:8786``); the workers there need this
package installed.

Nothing is lost:

* each finished run is written at once as its own part file
  (:mod:`companion.campaign.dataset`), so a crash or Ctrl-C keeps every
  finished row;
* a worker killed mid-run: its task is rescheduled on another worker by Dask;
  a run whose workers keep dying (Dask's ``allowed-failures``) and a run that
  raised both become rows with their error, never gaps;
* ``resume``: only the indices missing from the table are run.
"""

from __future__ import annotations

import logging
import os
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

from companion.campaign import PLANT_HOSTS
from companion.campaign.dataset import done_indices, part_files, write_row
from companion.campaign.run import parameter_columns, run
from companion.campaign.spec import CampaignSpec

_log = logging.getLogger(__name__)


@dataclass
class Outcome:
    """What a campaign call did.

    Attributes:
        requested: indices that were to run (missing from the table).
        written: indices written by this call, in completion order.
        failed: of ``written``, the runs that did not pass (errors included).
        errors: of ``written``, the runs that raised or whose worker kept dying.
        interrupted: stopped by Ctrl-C before all requested runs finished.
        wall_s: wall time of the call, s (cluster start-up included).
    """

    requested: list[int] = field(default_factory=list)
    written: list[int] = field(default_factory=list)
    failed: int = 0
    errors: int = 0
    interrupted: bool = False
    wall_s: float = 0.0


def error_row(spec: CampaignSpec, index: int, exc: BaseException) -> dict[str, Any]:
    """The row of a run whose task itself failed (e.g. ``KilledWorker``): parameters and the error."""
    row: dict[str, Any] = {
        **parameter_columns(spec, index),
        "status": "error",
        "error": f"{type(exc).__name__}: {exc}",
        "passed": False,
    }
    row["reason"] = f"error: {row['error']}"
    return row


class Progress:
    """One status line: runs done of total, failed, rate and time left (stderr)."""

    def __init__(self, total: int, stream: TextIO | None = None) -> None:
        self.total = total
        self.stream = stream if stream is not None else sys.stderr
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.t0 = time.monotonic()
        self.done = 0
        self.failed = 0
        self._last_line = -1.0

    def update(self, passed: bool) -> None:
        self.done += 1
        self.failed += 0 if passed else 1
        now = time.monotonic()
        last = self.done == self.total
        if self.tty or last or now - self._last_line >= 5.0:
            self._last_line = now
            self.stream.write(
                ("\r" if self.tty else "") + self.line() + ("\n" if last or not self.tty else "")
            )
            self.stream.flush()

    def line(self) -> str:
        el = time.monotonic() - self.t0
        rate = self.done / el * 60.0 if el > 0 else 0.0
        left = (self.total - self.done) / (rate / 60.0) if rate > 0 else float("nan")
        width = 24
        fill = int(width * self.done / max(self.total, 1))
        return (
            f"[{'#' * fill}{'.' * (width - fill)}] {self.done}/{self.total} runs, "
            f"{self.failed} failed, {rate:.1f} runs/min, {left:.0f} s left"
        )


def _client(scheduler: str | None, workers: int | None):
    from distributed import Client, LocalCluster

    logging.getLogger("distributed").setLevel(max(logging.WARNING, _log.getEffectiveLevel()))
    if scheduler:
        return Client(scheduler, timeout="30s"), None
    n = workers or os.cpu_count() or 1
    if n < 1:
        raise ValueError(f"--workers must be >= 1, got {n}")
    cluster = LocalCluster(
        n_workers=n,
        threads_per_worker=1,
        processes=True,
        host="127.0.0.1",
        dashboard_address="127.0.0.1:0",  # the scheduler's HTTP server: loopback, a free port
        worker_dashboard_address="127.0.0.1:0",
        scheduler_port=0,
        silence_logs=logging.ERROR,
    )
    return Client(cluster), cluster


def run_campaign(
    spec: CampaignSpec,
    out: str | Path,
    *,
    runs: int | None = None,
    scheduler: str | None = None,
    workers: int | None = None,
    resume: bool = False,
    stream: TextIO | None = None,
    on_row: Callable[[dict[str, Any], Any], None] | None = None,
    plant_host: str = "memory",
) -> Outcome:
    """Run the campaign's missing runs and write their rows under ``out``.

    Args:
        spec: the campaign.
        out: the results directory (a Parquet dataset of part files).
        runs: number of runs (indices ``0..runs-1``); default ``spec.runs``.
        scheduler: address of an existing Dask scheduler; default a LocalCluster.
        workers: LocalCluster worker processes (default: one per core).
        resume: run only the indices missing from ``out``; without it ``out`` must
            hold no results yet.
        stream: where the progress line goes (default stderr).
        on_row: called as ``on_row(row, client)`` after each row is written.
        plant_host: ``memory`` (the plant in the worker, behind an in-memory MAVLink
            pipe) or ``process`` (a child process over UDP); the rows are the same.

    Raises:
        ValueError: ``out`` already holds results and ``resume`` is not set.
    """
    if plant_host not in PLANT_HOSTS:
        raise ValueError(f"--plant-host must be one of {PLANT_HOSTS}, got {plant_host!r}")
    n = spec.runs if runs is None else runs
    if not (isinstance(n, int) and n > 0):
        raise ValueError(f"--runs must be a positive integer, got {n!r}")
    if part_files(out) and not resume:
        raise ValueError(f"{out} already holds campaign results: use --resume, or another --out")
    have = done_indices(out)
    todo = [i for i in range(n) if i not in have]
    outcome = Outcome(requested=todo)
    t0 = time.monotonic()
    if not todo:
        return outcome
    from distributed import as_completed

    progress = Progress(len(todo), stream)
    client, cluster = _client(scheduler, workers)
    futures = []
    try:
        futures = client.map(
            run,
            [spec] * len(todo),
            todo,
            plant_host=plant_host,
            key=[f"ffb-run-{spec.name}-{i}" for i in todo],
            pure=False,
        )
        index_of = {f.key: i for f, i in zip(futures, todo)}
        for fut in as_completed(futures):
            i = index_of[fut.key]
            if fut.status == "error":
                exc = fut.exception()
                _log.warning("run %d failed as a task: %s", i, exc)
                row = error_row(spec, i, exc)
            else:
                row = fut.result()
            write_row(out, row)
            fut.release()
            outcome.written.append(i)
            outcome.failed += 0 if row["passed"] else 1
            outcome.errors += row["status"] != "ok"
            progress.update(bool(row["passed"]))
            if on_row is not None:
                on_row(row, client)
    except KeyboardInterrupt:
        outcome.interrupted = True
        _log.warning(
            "interrupted: %d of %d runs written; --resume runs the rest",
            len(outcome.written),
            len(todo),
        )
        client.cancel(futures)
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
        outcome.wall_s = time.monotonic() - t0
    return outcome
