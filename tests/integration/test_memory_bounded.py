"""The companion's memory stays flat over a long lockstep flight (the summary is streamed).

Flies the trainer (the cheaper plant) for 4 simulated minutes in lockstep
against ``ffb-sitl`` and reads this process's resident memory (the companion
runs here) at 1 minute and at the end. The bound is 1.5 MB of growth after the
first minute: 3 minutes are 45 000 steps, so an in-memory record of every
sample (about 600 bytes per step) would grow by about 26 MB, and even a leak of
35 bytes per step fails it (over 10 minutes with a 5 MB bound, 39 bytes per step
did). Measured over 9 minutes after the first: 0.11 MB.
"""

from __future__ import annotations

import ctypes
from pathlib import Path
from typing import Any

import pytest

from companion.runtime.config import FailsafeConfig, LinkConfig, LoopConfig
from companion.runtime.plant_process import PlantOptions, PlantProcess
from companion.runtime.run import CompanionRun
from companion.telemetry.bus import NullTelemetry
from companion.trajectories import make_trajectory

pytestmark = [pytest.mark.slow, pytest.mark.timeout(600)]

FLIGHT_S = 240.0
BASELINE_S = 60.0


def _rss_bytes() -> int:
    """Resident memory after handing the allocator's free pages back (glibc ``malloc_trim``).

    Without the trim, memory freed earlier (the design's) is reused without
    touching new pages and hides growth of up to tens of MB.
    """
    ctypes.CDLL("libc.so.6").malloc_trim(0)
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) * 1024
    raise RuntimeError("no VmRSS in /proc/self/status")


class _RssProbe(NullTelemetry):
    """Telemetry stand-in that reads the resident memory at plant times ``marks``."""

    enabled = True  # the loop publishes to it every step, as to a live bus

    def __init__(self, marks: list[float]) -> None:
        self.marks = list(marks)
        self.rss: dict[float, int] = {}

    def publish(self, topic: str, plant_time_s: float, /, **fields: Any) -> None:
        if topic == "loop" and self.marks and plant_time_s >= self.marks[0]:
            self.rss[self.marks.pop(0)] = _rss_bytes()


@pytest.mark.skipif(not Path("/proc/self/status").exists(), reason="needs Linux /proc")
def test_ten_thousands_of_steps_leave_the_companion_memory_flat():
    probe = _RssProbe([BASELINE_S, FLIGHT_S - 1.0])
    cfg = LoopConfig(
        vehicle="quadrotor",
        duration_s=FLIGHT_S,
        lockstep=True,
        record=False,
        first_state_timeout_s=60.0,  # the plant's start-up on a loaded machine
        failsafe=FailsafeConfig(state_timeout_s=2.0),
    )
    with PlantProcess(PlantOptions(vehicle="quadrotor", lockstep=True)) as plant:
        res = CompanionRun(
            cfg,
            LinkConfig(connection=plant.connection),
            make_trajectory("square", "quadrotor"),
            telemetry=probe,
        ).run()
    assert res.stats.last_t == FLIGHT_S and res.summary["loop"]["steps"] > FLIGHT_S * 250
    assert res.log is None
    growth = probe.rss[FLIGHT_S - 1.0] - probe.rss[BASELINE_S]
    print(
        f"companion RSS growth from {BASELINE_S:.0f} s to {FLIGHT_S:.0f} s: {growth / 2**20:.2f} MB"
    )
    assert growth < 1.5 * 2**20, (
        f"companion RSS grew by {growth / 2**20:.1f} MB after the first minute"
    )
