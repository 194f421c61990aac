"""The run summary on disk: written whole or not at all, and rewritten during the run.

:func:`write_summary` writes to a temporary name in the same directory
(``PATH.tmp``), flushes and fsyncs it, then renames it over ``PATH``
(``os.replace``, atomic on POSIX) and fsyncs the directory. A process killed at
any moment (SIGKILL, power loss after the rename) leaves ``PATH`` either absent
or holding a complete document; at worst a stale ``PATH.tmp`` beside it, which
the next write replaces.

:class:`PeriodicSummaryWriter` keeps the operator's copy current while the run
flies: the loop offers it the summary so far every :data:`SUMMARY_PERIOD_S` of
wall time, right after a step's command is sent, and a background thread (which
looks for it every quarter period) does the JSON encoding and the file system
work, so the loop never waits on the disk.
"""

from __future__ import annotations

import json
import logging
import os
import threading
import time
from pathlib import Path
from typing import Any

_log = logging.getLogger(__name__)

#: Wall time (s) between two summaries written during a run.
SUMMARY_PERIOD_S = 1.0


def write_summary(path: str | os.PathLike[str], summary: dict[str, Any]) -> None:
    """Write ``summary`` as JSON to ``path`` atomically (parents created).

    Raises:
        ValueError: a non-finite number in the summary (JSON has none); nothing is written.
        OSError: the directory or the file could not be written; ``path`` is unchanged.
    """
    target = Path(path)
    text = json.dumps(summary, indent=2, allow_nan=False) + "\n"
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = target.with_name(target.name + ".tmp")
    with open(tmp, "w", encoding="utf-8") as f:
        f.write(text)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, target)
    try:
        fd = os.open(target.parent, os.O_RDONLY)
    except OSError:
        return  # a directory that cannot be opened (some file systems): the rename stands
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


class PeriodicSummaryWriter:
    """Writes the newest summary offered to it to ``path``, from a thread of its own.

    ``extra`` is merged into every summary written (e.g. the design's figures). An
    earlier file at ``path`` is removed at once: until the first summary of this run,
    ``path`` does not exist.
    The loop calls :meth:`due` (a comparison) and, when it is due, :meth:`offer`;
    a summary offered while the thread is still writing the previous one replaces
    the waiting one (only the newest is written). Write failures are logged and
    counted (``failures``), never raised into the loop. :meth:`close` stops the
    thread and writes the final summary after any write under way, so no summary
    of the run in flight can replace it.
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        period_s: float = SUMMARY_PERIOD_S,
        extra: dict[str, Any] | None = None,
        clock=time.monotonic,
    ) -> None:
        if not period_s > 0:
            raise ValueError(f"the summary period must be positive, got {period_s} s")
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        for old in (self.path, self.path.with_name(self.path.name + ".tmp")):
            old.unlink(missing_ok=True)  # an earlier run's summary is not this run's
        self.period_s = float(period_s)
        self.extra = dict(extra or {})
        self.writes = 0
        self.failures = 0
        self._clock = clock
        self._next = clock() + self.period_s
        self._pending: dict[str, Any] | None = None
        self._wake = threading.Condition()
        self._io = threading.Lock()  # one write at a time: the thread's or the final one
        self._closed = False
        self._thread = threading.Thread(target=self._run, name="summary-writer", daemon=True)
        self._thread.start()

    def due(self, now: float) -> bool:
        """Whether a summary is wanted at ``now`` (monotonic s); re-arms the period when it is."""
        if now < self._next:
            return False
        self._next = now + self.period_s
        return True

    def offer(self, summary: dict[str, Any]) -> None:
        """Hand over the summary so far (not to be changed by the caller afterwards).

        Only a reference is stored: the thread is not woken (it looks every quarter
        period), so the loop thread does not hand it the interpreter right after a step.
        """
        with self._wake:
            self._pending = summary

    def _run(self) -> None:
        while True:
            with self._wake:
                while self._pending is None and not self._closed:
                    self._wake.wait(self.period_s / 4)
                summary, self._pending = self._pending, None
                closed = self._closed
            if summary is not None and not closed:
                with self._io:
                    if self._closed:
                        return  # the final summary is being written: this one is older
                    try:
                        write_summary(self.path, {**summary, **self.extra})
                        self.writes += 1
                    except (OSError, ValueError) as exc:
                        # logged before it is counted: a reader of ``failures`` finds the log
                        _log.error("could not write the run summary to %s: %s", self.path, exc)
                        self.failures += 1
            if closed:
                return

    def close(self, final: dict[str, Any] | None = None, timeout: float = 5.0) -> None:
        """Stop the thread (a summary still waiting is dropped) and write ``final``, if given,
        after any write under way.

        Raises:
            OSError, ValueError: as :func:`write_summary`, for the final summary.
        """
        with self._wake:
            self._closed = True
            self._wake.notify()
        self._thread.join(timeout)
        if final is not None:
            with self._io:
                write_summary(self.path, {**final, **self.extra})
