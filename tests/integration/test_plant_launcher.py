"""The warm plant launcher: forked plants fly the same loop as started ones, and end with it."""

from __future__ import annotations

import os
import signal
import time

import pytest

from companion.runtime.config import LinkConfig, LoopConfig
from companion.runtime.plant_launcher import LauncherError, PlantLauncher
from companion.runtime.plant_process import PlantOptions, PlantProcess
from companion.runtime.run import CompanionRun
from companion.trajectories import DEFAULT_START, make_trajectory

pytestmark = pytest.mark.slow


def _fly(launcher: PlantLauncher | None, tmp_path, name: str) -> tuple[dict, str]:
    cfg = LoopConfig(vehicle="trirotor", duration_s=1.0, lockstep=True)
    opts = PlantOptions(
        vehicle="trirotor",
        lockstep=True,
        uncertainty="paper",
        disturbance="paper",
        seed=3,
        initial_position=DEFAULT_START,
        extra=["--log-level", "INFO", "--frame-datagram"],
    )
    log = str(tmp_path / f"{name}.log")
    traj = make_trajectory("helix", "trirotor")
    with PlantProcess(opts, log_path=log, launcher=launcher) as plant:
        res = CompanionRun(cfg, LinkConfig(connection=plant.connection), traj).run()
    return res.summary, open(log).read()


def test_a_forked_plant_flies_the_same_loop_as_a_started_one(tmp_path):
    started, _ = _fly(None, tmp_path, "started")
    with PlantLauncher() as launcher:
        forked, log = _fly(launcher, tmp_path, "forked")
        again, _ = _fly(launcher, tmp_path, "again")
    assert "plant stopped" in log and "us CPU per frame" in log  # its own log, to the file
    assert forked["loop"]["steps"] == started["loop"]["steps"] == 251
    for name, channel in started["channels"].items():
        for key in ("rms_error", "max_error", "overshoot_pct", "model_match_max"):
            assert forked["channels"][name][key] == channel[key], (name, key)
            assert again["channels"][name][key] == channel[key], (name, key)


def test_bad_options_exit_at_once_and_the_launcher_serves_on(tmp_path):
    with PlantLauncher() as launcher:
        bad = launcher.start(["--vehicle", "no-such-vehicle"])
        assert bad.wait(10.0) == 2  # argparse's refusal
        with pytest.raises(LauncherError, match="start needs argv"):
            launcher._request({"op": "start", "argv": "--lockstep"})
        good = launcher.start(["--mavlink", "udpin:127.0.0.1:0", "--lockstep"])
        time.sleep(1.0)  # in its wait for a companion: SIGTERM is then a clean stop
        assert good.poll() is None
        good.terminate()
        assert good.wait(10.0) == 0  # SIGTERM: a clean stop


def _running(pid: int) -> bool:
    """True while ``pid`` runs (an exited child not yet reaped by init counts as ended)."""
    try:
        with open(f"/proc/{pid}/stat") as fh:
            return fh.read().rsplit(")", 1)[1].split()[0] not in ("Z", "X")
    except FileNotFoundError:
        return False


def test_closing_the_launcher_ends_its_plants():
    launcher = PlantLauncher()
    plant = launcher.start(["--mavlink", "udpin:127.0.0.1:0", "--lockstep"])
    launcher.close()
    deadline = time.monotonic() + 10.0
    while time.monotonic() < deadline and _running(plant.pid):
        time.sleep(0.02)
    if _running(plant.pid):
        os.kill(plant.pid, signal.SIGKILL)
        pytest.fail("a plant outlived its launcher")
