"""The run summary (``--json`` and the printed table) on every way a run can end.

Each test runs ``ffb companion`` against ``ffb-sitl`` over UDP on 127.0.0.1: the
signals and SIGKILL against a companion process, the others with the command's
``main`` in this process (faster, and where a test needs to reach inside: a
shorter lost-link abort, an exception raised in the loop). Every child is
stopped by the test, also on failure.
"""

from __future__ import annotations

import dataclasses
import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from autopilot_helpers import emulated_autopilot

from companion.cli import main as ffb_main
from companion.commands import companion_run
from companion.runtime.loop import ENDINGS, Loop
from companion.runtime.plant_process import PlantOptions, PlantProcess, free_udp_port

pytestmark = pytest.mark.timeout(120)
FFB = (
    [str(Path(sys.executable).with_name("ffb"))]
    if Path(sys.executable).with_name("ffb").exists()
    else [sys.executable, "-m", "companion.cli"]
)
TRAINER = ["companion", "--vehicle", "quadrotor", "--no-telemetry"]


def _summary(path: Path) -> dict:
    """The summary file: it exists and is one complete JSON document."""
    doc = json.loads(path.read_text())
    assert isinstance(doc, dict) and "loop" in doc and "design" in doc
    return doc


def _assert_ended(doc: dict, ended: str, reason_part: str) -> None:
    assert ended in ENDINGS
    assert doc["ended"] == ended and reason_part in doc["reason"], (doc["ended"], doc["reason"])


def _wait_for(path: Path, proc: subprocess.Popen | None = None, timeout: float = 60.0) -> None:
    """Until ``path`` holds a summary of a run in flight (start-up can take seconds)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if proc is not None and proc.poll() is not None:
            raise AssertionError(f"the companion exited early with {proc.returncode}")
        if path.exists() and json.loads(path.read_text())["loop"]["steps"] > 0:
            return
        time.sleep(0.02)
    raise AssertionError(f"no summary at {path} within {timeout} s")


def _companion_process(plant: PlantProcess, out: Path, *extra: str) -> subprocess.Popen:
    return subprocess.Popen(
        FFB + TRAINER + ["--mavlink", plant.connection, "--json", str(out), *extra],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,  # its own process group, killed as one at the end
    )


def _end(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(10)


def _lockstep_companion(out: Path, duration: str, capsys) -> tuple[int, dict, str]:
    """``ffb companion --lockstep --duration DURATION --json OUT`` in this process against a
    lockstep ``ffb-sitl``: the exit code, the summary file and what was printed."""
    with PlantProcess(PlantOptions(vehicle="quadrotor", lockstep=True)) as plant:
        code = ffb_main(
            TRAINER + ["--lockstep", "--duration", duration, "--mavlink", plant.connection]
            + ["--json", str(out)]
        )  # fmt: skip
    return code, _summary(out), capsys.readouterr().out


def test_end_of_duration(tmp_path, capsys):
    code, doc, printed = _lockstep_companion(tmp_path / "run.json", "0.5", capsys)
    assert code == 0
    _assert_ended(doc, "duration", "0.5 s of plant time flown")
    assert doc["loop"]["steps"] == 126 and doc["duration_s"] == 0.5
    assert "ended: duration (0.5 s of plant time flown)" in printed
    assert not (tmp_path / "run.json.tmp").exists()


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_a_signal_stops_the_run_with_its_summary(tmp_path, sig):
    out = tmp_path / "run.json"
    with PlantProcess(PlantOptions(vehicle="quadrotor", lockstep=True)) as plant:
        proc = _companion_process(plant, out, "--lockstep")
        try:
            _wait_for(out, proc)  # the first periodic summary: the run is flying
            proc.send_signal(sig)
            stdout, stderr = proc.communicate(timeout=20)
        finally:
            _end(proc)
    assert proc.returncode == 0, stdout + stderr
    doc = _summary(out)
    _assert_ended(doc, "signal", sig.name)
    assert doc["loop"]["steps"] > 0
    assert f"ended: signal ({sig.name})" in stdout


def test_link_lost_when_the_plant_stops(tmp_path, capsys, monkeypatch):
    """The plant is stopped mid-run; the abort after no state at all is shortened from 10 s
    to 1 s for the test (the same code path and exit code)."""
    loop_config = companion_run.loop_config
    monkeypatch.setattr(
        companion_run,
        "loop_config",
        lambda args, **kw: dataclasses.replace(loop_config(args, **kw), lost_link_abort_s=1.0),
    )
    out = tmp_path / "run.json"
    plant = PlantProcess(PlantOptions(vehicle="quadrotor", lockstep=False)).start()
    stopper = threading.Thread(target=lambda: (_wait_for(out), plant.stop()), daemon=True)
    try:
        stopper.start()
        code = ffb_main(TRAINER + ["--mavlink", plant.connection, "--json", str(out)])
    finally:
        stopper.join(30)
        plant.stop()
    printed = capsys.readouterr().out
    assert code == 1
    doc = _summary(out)
    _assert_ended(doc, "link_lost", "no state for 1 s: link lost")
    assert doc["loop"]["steps"] > 0 and doc["failsafe_events"] >= 1  # the timeout came first
    assert "ffb companion: error: no state for 1 s: link lost" in printed
    assert "ended: link_lost (no state for 1 s: link lost)" in printed


def test_a_refused_route_stops_before_anything_is_sent(tmp_path, capsys):
    """PX4 1.15 ignores SET_ACTUATOR_CONTROL_TARGET: the companion refuses to send on it."""
    out = tmp_path / "run.json"
    port = free_udp_port()
    with emulated_autopilot(port, "px4-1.15", "--pilot-arm-s", "0"):
        code = ffb_main(
            TRAINER + ["--profile", "autopilot", "--output", "set_actuator_control_target"]
            + ["--mavlink", f"udpin:127.0.0.1:{port}", "--connect-timeout", "30"]
            + ["--json", str(out)]
        )  # fmt: skip
    printed = capsys.readouterr().out
    assert code == 1
    doc = _summary(out)
    _assert_ended(doc, "refused", "PX4 1.15 ignores SET_ACTUATOR_CONTROL_TARGET")
    assert "no actuator command was sent" in doc["reason"]
    assert doc["loop"]["steps"] == 0 and doc["duration_s"] == 0.0
    assert "ended: refused" in printed


def _fail_on_step_50(monkeypatch) -> None:
    """A control step that raises on the 50th frame (a fault injected into the loop), on
    the general way and on the lockstep way (an in-process plant's frames)."""
    process, lockstep_frame = Loop._process, Loop._lockstep_frame

    def failing(self, frame, refused=None):
        if self.steps == 50:
            raise RuntimeError("injected fault in the control step")
        process(self, frame, refused)

    def failing_lockstep(self):
        if self.steps == 50:
            raise RuntimeError("injected fault in the control step")
        return lockstep_frame(self)

    monkeypatch.setattr(Loop, "_process", failing)
    monkeypatch.setattr(Loop, "_lockstep_frame", failing_lockstep)


def test_an_exception_in_the_loop_ends_the_run_with_its_summary(tmp_path, capsys, monkeypatch):
    _fail_on_step_50(monkeypatch)
    code, doc, printed = _lockstep_companion(tmp_path / "run.json", "2", capsys)
    assert code == 1
    _assert_ended(doc, "error", "RuntimeError: injected fault in the control step")
    assert doc["loop"]["steps"] == 50
    assert "ffb companion: error: the run failed: RuntimeError" in printed


def test_demo_keeps_its_summary_on_a_fatal_error_too(tmp_path, capsys, monkeypatch):
    """``ffb demo`` shares the run: the same fault gives the same ending (plant in process)."""
    _fail_on_step_50(monkeypatch)
    out = tmp_path / "demo.json"
    code = ffb_main(
        ["demo", "--vehicle", "quadrotor", "--lockstep", "--in-process", "--no-telemetry"]
        + ["--duration", "2", "--json", str(out)]
    )  # fmt: skip
    printed = capsys.readouterr().out
    assert code == 1
    doc = _summary(out)
    _assert_ended(doc, "error", "RuntimeError: injected fault in the control step")
    assert doc["loop"]["steps"] == 50 and "ended: error" in printed


def test_sigkill_leaves_a_complete_summary_or_none(tmp_path):
    """SIGKILL at several moments of a run that rewrites its summary every second: the path
    is a complete JSON document each time (the last periodic summary, ``ended`` null)."""
    out = tmp_path / "run.json"
    seen = []
    with PlantProcess(PlantOptions(vehicle="quadrotor", lockstep=True)) as plant:
        for delay in (0.0, 0.37, 1.21):
            # the previous run's summary would satisfy the wait before this run writes its own
            out.unlink(missing_ok=True)
            proc = _companion_process(plant, out, "--lockstep")
            try:
                _wait_for(out, proc)
                time.sleep(delay)
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait(10)
            finally:
                _end(proc)
            doc = _summary(out)
            assert doc["ended"] is None and doc["reason"].startswith("running")
            seen.append(doc["loop"]["steps"])
            plant.stop()
            plant.start()  # a fresh lockstep plant for the next companion
    assert all(s > 0 for s in seen), seen


def test_demo_compare_reports_the_runs_so_far_and_the_failed_one(tmp_path, capsys, monkeypatch):
    """``ffb demo --compare``: the fault ends the first run; its summary is the document's."""
    _fail_on_step_50(monkeypatch)
    out = tmp_path / "compare.json"
    code = ffb_main(
        ["demo", "--vehicle", "quadrotor", "--lockstep", "--in-process", "--no-telemetry"]
        + ["--compare", "--duration", "1", "--json", str(out)]
    )  # fmt: skip
    assert code == 1
    doc = json.loads(out.read_text())
    assert "ffb demo: error: RuntimeError: injected fault" in capsys.readouterr().out
    assert list(doc["runs"]) == ["ffb"]  # the first run failed: fb was not flown
    _assert_ended(doc["runs"]["ffb"], "error", "RuntimeError: injected fault")
    assert doc["runs"]["ffb"]["loop"]["steps"] == 50
