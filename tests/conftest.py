"""Shared pytest configuration."""

import os
from pathlib import Path

import matplotlib
import pytest
from hypothesis import settings

matplotlib.use("Agg")
# Every test keeps its generated MAVLink dialect in the default per-user cache;
# FFB_CACHE_DIR may point elsewhere.
os.environ.setdefault("MAVLINK20", "1")

# Property-based suites draw the same examples on every run, so a failure
# reproduces as it is; HYPOTHESIS_PROFILE=explore draws fresh random ones.
settings.register_profile("ci", derandomize=True, print_blob=True)
settings.register_profile("explore", derandomize=False)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))

_INTEGRATION = Path(__file__).parent / "integration"
#: Tests against the real PX4 and ArduCopter SITL builds (``tests/utils/firmware.py``).
_FIRMWARE = Path(__file__).parent / "firmware"
#: Integration tests whose assertions depend on wall-clock timing (real-time loops,
#: deadlines, timeouts, retries, paced publishers). The suite runs on two pytest-xdist
#: workers (``-n 2 --dist loadgroup`` in pyproject.toml): these run one after another
#: in one group, the lockstep closed loops (CPU-bound, timing-free) in the other, so
#: two timing-sensitive tests never share the machine; unit tests fill in beside them.
_WALL_CLOCK_FILES = frozenset(
    {
        "test_autopilot_closed_loop.py",
        "test_closed_loop_cli.py",
        "test_closed_loop_failsafe.py",
        "test_faults_closed_loop.py",
        "test_flood_load.py",
        "test_foxglove_live.py",
        "test_nothing_lost_mcap.py",
        "test_sitl_link_impairment.py",
        "test_telemetry_nothing_lost.py",
        "test_telemetry_zenoh.py",
        "test_tlog_replay.py",
    }
)


@pytest.hookimpl(tryfirst=True)
def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Everything under tests/integration (processes, sockets, real time) is ``slow``,
    in one of two pytest-xdist groups (see ``_WALL_CLOCK_FILES``); everything under
    tests/firmware (real autopilot SITL) is ``slow`` and in a third group of its own,
    one firmware test after another (fixed ports, real time), beside the other groups.

    Elsewhere a test longer than about 2 s carries ``@pytest.mark.slow`` itself, so
    ``pytest -m "not slow"`` is the quick run.
    """
    for item in items:
        if _FIRMWARE in item.path.parents:
            # Real autopilot SITL processes: real time, fixed ports, one after another.
            item.add_marker(pytest.mark.slow)
            item.add_marker(pytest.mark.xdist_group("firmware"))
        elif _INTEGRATION in item.path.parents:
            item.add_marker(pytest.mark.slow)
            group = "wall-clock" if item.path.name in _WALL_CLOCK_FILES else "lockstep"
            item.add_marker(pytest.mark.xdist_group(group))


def pytest_sessionstart(session: pytest.Session) -> None:
    """Compile (or load) the numba kernels once, before any test or xdist worker starts.

    On a fresh checkout the plant's and the companion's kernels take about 15 s
    of CPU to compile. Done here, in the controlling process, the workers load
    them from numba's cache instead of compiling them twice, in the middle of
    tests whose timing bounds assume an otherwise quiet machine.
    """
    if hasattr(session.config, "workerinput"):  # an xdist worker: the controller did it
        return
    from companion.runtime.controller import build_law
    from sitl_plant.launcher import warm

    warm()  # every bundled vehicle's plant, nominal and with the paper's model error
    for vehicle in ("trirotor", "quadrotor"):
        for mode in ("ffb", "fb"):
            build_law(vehicle, mode, 1 / 250)
