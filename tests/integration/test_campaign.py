"""An 8-run campaign on a 2-worker LocalCluster: the table, determinism, a killed worker, resume, report.

Short flights (4 s of the helix in lockstep) keep this within the suite's budget.
"""

from __future__ import annotations

import os
import shutil
import signal

import pytest

from companion.campaign.dataset import done_indices, part_path, read_table
from companion.campaign.driver import run_campaign
from companion.campaign.run import TIMING_COLUMNS
from companion.campaign.spec import spec_from_dict
from companion.cli import main

pytestmark = [pytest.mark.slow, pytest.mark.timeout(600)]  # bounded, with room for a loaded machine

SPEC = spec_from_dict(
    {
        "campaign": {"name": "suite", "runs": 8, "seed": 7},
        "trajectory": {"duration_s": 4.0},
        "factors": {
            "mode": ["ffb", "fb"],
            "uncertainty": "family",
            "delta_a": {"uniform": [0.0, 2.5]},
            "delta_b": {"uniform": [0.3, 1.5]},
            "disturbance_scale": {"choice": [0.0, 1.0]},
            "noise_position_m": {"uniform": [0.0, 0.002]},
        },
        "criteria": {"model_match_max_m": 0.1, "model_match_max_rad": 0.3, "settle_s": 1.0},
    }
)


def flight_columns(row: dict) -> dict:
    """A row without the figures that measure the machine (step cost, latency, wall time)."""
    return {k: v for k, v in row.items() if k not in TIMING_COLUMNS}


@pytest.fixture(scope="module")
def first(tmp_path_factory):
    out = tmp_path_factory.mktemp("campaign") / "a.parquet"
    outcome = run_campaign(SPEC, out, workers=2)
    return out, outcome


def test_eight_runs_give_eight_rows_each_index_once(first):
    out, outcome = first
    rows = read_table(out).to_pylist()
    assert [r["index"] for r in rows] == list(range(8))
    assert sorted(outcome.written) == list(range(8))
    assert all(r["status"] == "ok" for r in rows), [r["error"] for r in rows]
    assert all(r["steps"] == 1001 for r in rows)
    # the two modes fly the same samples
    assert rows[0]["f_delta_a"] == rows[1]["f_delta_a"] and rows[0]["mode"] != rows[1]["mode"]


def test_rerun_with_a_killed_worker_gives_identical_rows(first, tmp_path):
    out_a, _ = first
    out_b = tmp_path / "b.parquet"
    killed = []

    def kill_one_busy_worker(row, client):
        if killed:
            return
        pids = client.run(os.getpid)
        busy = [addr for addr, keys in client.processing().items() if keys]
        if busy:
            os.kill(pids[busy[0]], signal.SIGKILL)
            killed.append(pids[busy[0]])

    outcome = run_campaign(SPEC, out_b, workers=2, on_row=kill_one_busy_worker)
    assert killed, "no worker was busy when the first row arrived"
    rows_b = read_table(out_b).to_pylist()
    assert [r["index"] for r in rows_b] == list(range(8))
    assert sorted(outcome.written) == list(range(8)) and len(outcome.written) == 8
    rows_a = read_table(out_a).to_pylist()
    for a, b in zip(rows_a, rows_b):
        assert flight_columns(a) == flight_columns(b), a["index"]


def test_resume_runs_exactly_the_missing_indices(first, tmp_path):
    out_a, _ = first
    out_c = tmp_path / "c.parquet"
    shutil.copytree(out_a, out_c)
    for i in (1, 4, 6):
        part_path(out_c, i).unlink()
    assert done_indices(out_c) == {0, 2, 3, 5, 7}
    with pytest.raises(ValueError, match="--resume"):
        run_campaign(SPEC, out_c, workers=2)
    outcome = run_campaign(SPEC, out_c, workers=2, resume=True)
    assert sorted(outcome.requested) == [1, 4, 6]
    assert sorted(outcome.written) == [1, 4, 6]
    rows_a = read_table(out_a).to_pylist()
    rows_c = read_table(out_c).to_pylist()
    assert [flight_columns(r) for r in rows_c] == [flight_columns(r) for r in rows_a]


def test_report_prints_intervals_and_writes_figures(first, tmp_path, capsys):
    out_a, _ = first
    rows = read_table(out_a).to_pylist()
    figs = tmp_path / "figs"
    assert main(["campaign", "report", str(out_a), "--figures", str(figs)]) == 0
    text = capsys.readouterr().out
    for mode in ("ffb", "fb"):
        k = sum(r["passed"] for r in rows if r["mode"] == mode)
        line = next(ln for ln in text.splitlines() if ln.strip().startswith(f"{mode} "))
        assert f"{k:4d}/4" in line and "Wilson [" in line and "Clopper-Pearson [" in line
    assert "ffb demo --lockstep" in text  # the worst runs' replay commands
    names = {p.name for p in figs.iterdir()}
    assert "envelope.png" in names
    assert "cdf_model_match_max_x.png" in names
    assert any(n.startswith("pass_rate_") for n in names)
    assert all((figs / n).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" for n in names)


def test_a_run_hosted_in_the_worker_gives_the_row_of_a_plant_child(caplog):
    import logging

    from companion.campaign.run import RUN_LOGGERS, run

    levels = [logging.getLogger(n).level for n in RUN_LOGGERS]
    with caplog.at_level(logging.DEBUG):
        in_memory = run(SPEC, 5, plant_host="memory")
        child = run(SPEC, 5, plant_host="process")
    assert in_memory["status"] == child["status"] == "ok"

    def same(row: dict) -> dict:  # NaN (no overshoot figure) equal to NaN
        return {k: "nan" if v != v else v for k, v in flight_columns(row).items()}

    assert same(in_memory) == same(child)
    # the flight's own warnings stay out of the campaign's terminal (the row has them) ...
    assert not [
        r
        for r in caplog.records
        if r.name.split(".")[0] in RUN_LOGGERS and r.levelno < logging.ERROR
    ]
    assert [logging.getLogger(n).level for n in RUN_LOGGERS] == levels  # ... and only meanwhile
    with pytest.raises(ValueError, match="plant_host must be one of"):
        run(SPEC, 5, plant_host="thread")
