"""Nothing lost: failsafe transitions, saturation and the vehicle's own reports reach the MCAP recording.

A real-time trainer run (ffb-sitl child on 127.0.0.1, the companion's Loop in
this process) through the loopback fault proxy, with a 0.5 s cut in both
directions 1.5 s in, publishing on a Zenoh session on loopback (multicast
scouting off) that an in-process recorder writes to MCAP. The paper's square
waves (``PAPER_AMPLITUDES``, not the defaults) saturate the trainer's 24 V
(docs/companion.md), so saturation happens
on its own, and the cut also engages the plant's actuator failsafe (its
command timeout is 0.1 s). The recording is compared with the run's own counts.
"""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest
from closed_loop_helpers import free_tcp_port, run_loop_with_action

from companion.runtime.config import FailsafeConfig, LinkConfig, LoopConfig
from companion.runtime.controller import build_law
from companion.runtime.link import MavlinkLink
from companion.runtime.loop import Loop
from companion.runtime.plant_process import PlantOptions, PlantProcess
from companion.telemetry import schema
from companion.telemetry.bus import TelemetryBus
from companion.telemetry.config import TelemetryConfig, open_session
from companion.telemetry.recorder import Recorder, read_mcap
from companion.trajectories import PAPER_AMPLITUDES, make_trajectory
from tests.utils.fault_proxy import FaultProxy

pytestmark = pytest.mark.timeout(90)
VID = "lost-1"


def test_failsafe_saturation_and_vehicle_reports_are_all_in_the_recording(tmp_path: Path) -> None:
    bus = TelemetryBus(VID, TelemetryConfig.loopback(free_tcp_port(), listen=True))
    mcap = tmp_path / "run.mcap"
    rec = Recorder(mcap, session=bus.session).start()
    try:
        with (
            PlantProcess(PlantOptions(vehicle="quadrotor", lockstep=False)) as plant,
            FaultProxy(upstream=("127.0.0.1", plant.port), max_duration_s=40.0) as proxy,
        ):
            cfg = LoopConfig(
                vehicle="quadrotor",
                duration_s=4.0,
                lockstep=False,
                failsafe=FailsafeConfig(state_timeout_s=0.1),
            )
            law, _ = build_law("quadrotor", "ffb", cfg.dt)
            link = MavlinkLink(LinkConfig(connection=f"udpout:127.0.0.1:{proxy.address[1]}"))
            link.open()
            loop = Loop(
                cfg,
                link,
                law,
                make_trajectory("square", "quadrotor", square=PAPER_AMPLITUDES),
                telemetry=bus,
            )
            res = run_loop_with_action(
                loop, link, at_step=375, action=lambda: proxy.cut(0.5)
            )  # 1.5 s in
    finally:
        bus.close()
        summary = rec.stop(design_wait_s=0.1)
    assert summary.invalid == 0
    back = read_mcap(mcap)
    events = back.of(VID, "events")
    kinds = [e["kind"] for e in events]
    # every failsafe transition of the run, in order, with its running count
    transitions = [
        (e["kind"], e["count"]) for e in events if e["kind"] in ("failsafe_enter", "failsafe_leave")
    ]
    expected = [(tr.kind, i // 2 + 1) for i, tr in enumerate(res.events)]
    assert res.summary["failsafe_events"] >= 1 and transitions == expected
    assert "link_lost" in kinds and "link_restored" in kinds
    # saturation: rate-limited events whose counts never exceed the run's episodes, and every step's total
    sat = [e for e in events if e["kind"] == "saturation"]
    assert loop.saturation_episodes >= 1 and 1 <= len(sat) <= loop.saturation_episodes
    assert [e["count"] for e in sat] == sorted(e["count"] for e in sat) and sat[-1][
        "count"
    ] <= loop.saturation_episodes
    actuators = back.of(VID, "actuators")
    assert actuators[-1]["saturated_steps"] == res.summary["actuators"]["saturated_steps"] > 0
    # the plant's own counters (FFB_PLANT_STATUS at 1 Hz) and its actuator-failsafe STATUSTEXT
    vehicle = back.of(VID, "vehicle")
    assert len(vehicle) >= 2 and vehicle[-1]["commands_accepted"] > vehicle[0]["commands_accepted"]
    assert [v["failsafe_entries"] for v in vehicle] == sorted(
        v["failsafe_entries"] for v in vehicle
    )
    assert (
        vehicle[-1]["failsafe_entries"] >= 1
    )  # the plant's actuator failsafe engaged during the cut
    texts = [e for e in events if e["kind"] == "vehicle_statustext"]
    # the "engaged" text is sent into the cut and lost with it; the "cleared" one arrives
    assert any("actuator failsafe cleared" in e["detail"] for e in texts)
    assert [e["count"] for e in texts] == list(range(1, len(texts) + 1))
    assert (
        len(texts) == res.counters["vehicle_texts"] and res.counters["vehicle_texts_dropped"] == 0
    )


# ------------------------------------------- every stop of ffb demo / ffb companion --record

FFB = [sys.executable, "-m", "companion.cli"]
_CLOSED = re.compile(r"telemetry (\S+) closed: (\d+) sent, (\d+) dropped")


def assert_recording_complete(path: Path, log: str) -> int:
    """The MCAP file opens (summary written) and holds every message the bus sent, per
    topic from sequence number 0 without a gap; the number of ``state`` messages."""
    closed = _CLOSED.findall(log)
    assert len(closed) == 1, log[-2000:]
    vid, sent, dropped = closed[0][0], int(closed[0][1]), int(closed[0][2])
    back = read_mcap(path)
    assert not back.truncated
    assert dropped == 0 and back.gaps.total == sent, log[-2000:]
    for (v, topic), tr in back.gaps.tracks.items():
        assert v == vid and (tr.first, tr.gaps, tr.out_of_order) == (0, [], 0), topic
    return back.gaps.tracks[(vid, "state")].count


class StateCounter:
    """A hub session on loopback that counts the ``state`` messages of every vehicle."""

    def __init__(self) -> None:
        self.port = free_tcp_port()
        self.n = 0
        self.session = open_session(TelemetryConfig.loopback(self.port, listen=True))
        self.sub = self.session.declare_subscriber(
            schema.subscription_key(None, "state"), self._count
        )

    def _count(self, _sample: object) -> None:
        self.n += 1

    def wait(self, n: int, proc: subprocess.Popen[str], timeout_s: float = 60.0) -> None:
        deadline = time.monotonic() + timeout_s
        while self.n < n and proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.05)
        assert self.n >= n, f"{self.n} state messages seen"

    def close(self) -> None:
        self.sub.undeclare()
        self.session.close()


def _run(args: list[str], until: Any, timeout_s: float = 60.0) -> tuple[int, str]:
    """Run an ``ffb`` command in a session of its own, ``until(proc)``, then wait for its end;
    (exit code, stdout + stderr). The process group is killed on the way out."""
    proc = subprocess.Popen(
        FFB + args,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        start_new_session=True,
    )
    try:
        until(proc)
        out, _ = proc.communicate(timeout=timeout_s)
        return proc.returncode, out
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(10)


def test_demo_lockstep_end_of_run_records_every_message(tmp_path: Path) -> None:
    mcap = tmp_path / "end.mcap"
    hub = StateCounter()
    try:
        code, out = _run(
            ["demo", "--lockstep", "--vehicle", "quadrotor", "--duration", "3",
             "--record", str(mcap), "--zenoh-endpoint", f"tcp/127.0.0.1:{hub.port}"],
            until=lambda proc: None,
        )  # fmt: skip
    finally:
        hub.close()
    assert code == 0, out[-2000:]
    assert assert_recording_complete(mcap, out) == 751  # t = 0, 4 ms, ... 3 s (250 Hz)


def test_demo_sigterm_mid_run_records_every_message(tmp_path: Path) -> None:
    mcap = tmp_path / "term.mcap"
    hub = StateCounter()

    def term_after_250_states(proc: subprocess.Popen[str]) -> None:
        hub.wait(250, proc)
        proc.send_signal(signal.SIGTERM)

    try:
        code, out = _run(
            ["demo", "--vehicle", "quadrotor", "--duration", "30", "--record", str(mcap),
             "--zenoh-endpoint", f"tcp/127.0.0.1:{hub.port}"],
            until=term_after_250_states,
        )  # fmt: skip
    finally:
        hub.close()
    assert code == 0, out[-2000:]
    assert 250 <= assert_recording_complete(mcap, out) < 30 * 250


@pytest.mark.parametrize("stop", ["sigint", "link_lost"])
def test_companion_record_keeps_every_message_on_ctrl_c_and_link_loss(
    tmp_path: Path, stop: str
) -> None:
    """``ffb companion --record`` against an ``ffb-sitl`` plant: Ctrl-C (exit 0), or the
    plant killed (no state for 10 s: link lost, exit 1)."""
    mcap = tmp_path / f"{stop}.mcap"
    hub = StateCounter()
    with PlantProcess(PlantOptions(vehicle="quadrotor", lockstep=False)) as plant:

        def stop_after_250_states(proc: subprocess.Popen[str]) -> None:
            hub.wait(250, proc)
            if stop == "sigint":
                proc.send_signal(signal.SIGINT)
            else:
                assert plant.proc is not None
                plant.proc.kill()

        try:
            code, out = _run(
                ["companion", "--vehicle", "quadrotor", "--mavlink", plant.connection,
                 "--record", str(mcap), "--zenoh-endpoint", f"tcp/127.0.0.1:{hub.port}"],
                until=stop_after_250_states,
            )  # fmt: skip
        finally:
            hub.close()
    if stop == "sigint":
        assert code == 0, out[-2000:]
    else:
        assert code == 1 and "link lost" in out, out[-2000:]
    assert assert_recording_complete(mcap, out) >= 250


def test_companion_record_keeps_every_message_when_the_run_fails(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    """A fatal error inside the run (here: the run itself raises after 500 steps of
    telemetry) ends ``ffb companion`` with exit 1, and the recording is complete."""
    from companion import cli
    from companion.commands import companion_run

    class FailingRun:
        def __init__(self, cfg: Any, link: Any, traj: Any, telemetry: Any, **_: Any) -> None:
            self.bus = telemetry

        def run(self, stop_event: Any) -> None:
            for k in range(500):
                self.bus.publish("state", k * 0.004, attitude=[0.0] * 3, rates=[0.0] * 3,
                                 position=[0.0] * 3, velocity=[0.0] * 3, actuator_state=[])  # fmt: skip
            raise RuntimeError("the run failed")

    monkeypatch.setattr(companion_run, "CompanionRun", FailingRun)
    mcap = tmp_path / "error.mcap"
    port = free_tcp_port()
    with caplog.at_level("INFO", logger="companion.telemetry"):
        code = cli.main(
            ["companion", "--vehicle", "quadrotor", "--mavlink", "udpout:127.0.0.1:9",
             "--record", str(mcap), "--zenoh-endpoint", f"tcp/127.0.0.1:{port}"]
        )  # fmt: skip
    assert code == 1
    assert assert_recording_complete(mcap, caplog.text) == 500
