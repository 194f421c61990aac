"""The summary file: written whole or not at all, rewritten during a run by a thread."""

from __future__ import annotations

import json
import math
import os
import threading
import time

import pytest

from companion.runtime import summary_file
from companion.runtime.summary_file import PeriodicSummaryWriter, write_summary


def test_write_is_whole_and_leaves_no_temporary(tmp_path):
    path = tmp_path / "sub" / "run.json"
    write_summary(path, {"a": 1, "b": [1.5, None]})
    assert json.loads(path.read_text()) == {"a": 1, "b": [1.5, None]}
    assert sorted(p.name for p in path.parent.iterdir()) == ["run.json"]


def test_a_write_that_fails_leaves_the_previous_summary(tmp_path, monkeypatch):
    path = tmp_path / "run.json"
    write_summary(path, {"steps": 1})
    with pytest.raises(ValueError):  # JSON has no NaN: refused before anything is written
        write_summary(path, {"steps": math.nan})
    assert json.loads(path.read_text()) == {"steps": 1}

    def crash(src, dst):  # the process dies between the temporary file and the rename
        raise OSError("killed before the rename")

    monkeypatch.setattr(summary_file.os, "replace", crash)
    with pytest.raises(OSError, match="killed"):
        write_summary(path, {"steps": 2})
    assert json.loads(path.read_text()) == {"steps": 1}  # the old one, complete
    assert json.loads((tmp_path / "run.json.tmp").read_text()) == {"steps": 2}


class _Clock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


def _wait(cond, timeout=5.0) -> None:
    t_end = time.monotonic() + timeout
    while not cond() and time.monotonic() < t_end:
        time.sleep(0.005)
    assert cond()


def test_periodic_writer_writes_the_newest_offer_and_the_final_one_last(tmp_path):
    path = tmp_path / "run.json"
    write_summary(path, {"from": "an earlier run"})
    (tmp_path / "run.json.tmp").write_text("{half")
    clock = _Clock()
    w = PeriodicSummaryWriter(path, period_s=1.0, extra={"design": "d"}, clock=clock)
    assert not path.exists() and not (tmp_path / "run.json.tmp").exists()  # not this run's
    assert not w.due(0.5)
    assert w.due(1.0) and not w.due(1.5) and w.due(2.0)  # re-armed from each due time
    w.offer({"steps": 10, "ended": None})
    _wait(lambda: w.writes == 1)
    assert json.loads(path.read_text()) == {"steps": 10, "ended": None, "design": "d"}
    w.close({"steps": 12, "ended": "duration"})
    assert json.loads(path.read_text()) == {"steps": 12, "ended": "duration", "design": "d"}
    assert w.failures == 0


def test_final_summary_is_never_replaced_by_a_periodic_write_under_way(tmp_path, monkeypatch):
    """A periodic write that is slow (a busy disk) finishes before the final one starts."""
    path = tmp_path / "run.json"
    started, release = threading.Event(), threading.Event()
    real = summary_file.write_summary

    def slow_write(p, doc):
        if doc.get("ended") is None:
            started.set()
            release.wait(5)
        real(p, doc)

    monkeypatch.setattr(summary_file, "write_summary", slow_write)
    w = PeriodicSummaryWriter(path, period_s=1.0)
    w.offer({"steps": 5, "ended": None})
    assert started.wait(5)
    threading.Timer(0.2, release.set).start()
    w.close({"steps": 7, "ended": "signal"}, timeout=0.05)  # gives up waiting for the thread
    assert json.loads(path.read_text())["ended"] == "signal"


def test_write_failures_are_counted_not_raised(tmp_path, caplog):
    blocker = tmp_path / "file"
    blocker.write_text("")
    w = PeriodicSummaryWriter(tmp_path / "run.json", period_s=1.0)
    w.path = blocker / "run.json"  # its directory is a file: every write fails
    w.offer({"steps": 1})
    _wait(lambda: w.failures == 1)
    assert "could not write the run summary" in caplog.text
    with pytest.raises(OSError):
        w.close({"steps": 2})
    assert not os.path.exists(blocker / "run.json")
    with pytest.raises(ValueError, match="positive"):
        PeriodicSummaryWriter(tmp_path / "x.json", period_s=0.0)
