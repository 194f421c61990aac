"""Shared pytest configuration."""

import functools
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
#: deadlines, timeouts, retries, paced publishers): one group, one after another, so two
#: of them never share the machine.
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
#: On three or more workers: the real-time groups, in the order the workers take them.
LONG_GROUPS = ("firmware-px4", "firmware-ardupilot", "wall-clock")
#: The PX4 modules that run first in their group, beside the other real-time groups only
#: (their Zenoh bridge tests miss samples when CPU-bound tests share the two cores).
_PX4_FIRST_FILES = (
    "test_px4_zenoh_route.py",
    "test_px4_zenoh_security.py",
    "test_px4_zenoh_check.py",
)
#: The lockstep integration modules that take longest (about 10-55 s each), handed out
#: first among those that fill in once a real-time group is done, so that none of them
#: starts last and holds one worker while the others idle.
_LONG_LOCKSTEP_FILES = (
    "test_memory_bounded.py",
    "test_campaign.py",
    "test_summary_on_every_stop.py",
    "test_closed_loop_trainer.py",
    "test_mavsdk_ground_station.py",
    "test_preview_tracking.py",
    "test_plant_launcher.py",
    "test_lockstep_failsafe_clock.py",
    "test_closed_loop_trirotor.py",
)


#: The niceness of each group's tests and of the processes they start, on a machine with
#: fewer cores than workers: the real firmware first (its clock and timeouts are its own,
#: and a firmware falling behind real time runs fast to catch up), then the wall-clock
#: loops (some of which load the machine on purpose), then everything else (unit tests,
#: lockstep closed loops: CPU-bound, no wall-clock bound), which takes what is left.
GROUP_NICENESS = {
    "firmware": -5,
    "firmware-px4": -5,
    "firmware-ardupilot": -5,
    "wall-clock": 0,
}
#: The niceness of a test in no group of :data:`GROUP_NICENESS`.
CPU_BOUND_NICE = 15


def _workers() -> int:
    """The number of pytest-xdist workers of this run (1 without xdist or with ``-n 0``)."""
    return int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1"))


def xdist_group_of(path: Path, workers: int = 2) -> str | None:
    """The pytest-xdist group of the tests in ``path`` (None: none, any worker).

    On three or more workers (``-n auto`` in pyproject.toml gives four where each group's
    niceness, :data:`GROUP_NICENESS`, can be set):

    * ``firmware-px4`` / ``firmware-ardupilot``: each stack one test after another, the two
      beside each other (they share no port: PX4 instances 0-2 on 14540-14542, 14550,
      18570-18572, 4560-4562, its Zenoh routers on 17447-17462; ArduCopter instances 1-4,
      6 and 7 on 14651, 14752-14773, 9012-9072).
    * ``wall-clock``: the integration modules of ``_WALL_CLOCK_FILES``.
    * ``lockstep:<module>``: each other integration module a group of its own (its module
      fixtures set up once); these and the unit tests fill in on any free worker.

    On two (what ``-n auto`` gives where the niceness cannot be set, docs/testing.md):

    * ``firmware``: the real PX4 and ArduCopter tests, one after another (fixed ports,
      real time).
    * ``wall-clock`` as above.
    * ``lockstep``: every other integration module (lockstep closed loops: CPU-bound, no
      wall-clock bound). The unit tests fill in beside the groups.
    """
    if _FIRMWARE in path.parents:
        if workers < 3:
            return "firmware"
        return "firmware-ardupilot" if path.name.startswith("test_ardupilot") else "firmware-px4"
    if _INTEGRATION in path.parents:
        if path.name in _WALL_CLOCK_FILES:
            return "wall-clock"
        return "lockstep" if workers < 3 else f"lockstep:{path.stem}"
    return None


def _schedule_rank(path: Path) -> tuple[int, int, int]:
    """Where a test comes in the collection, and so in pytest-xdist's queue: the real-time
    groups first (the Zenoh PX4 modules first in theirs), then the long lockstep modules,
    then everything else in its collected order."""
    group = xdist_group_of(path, workers=3)
    if group in LONG_GROUPS:
        first = _PX4_FIRST_FILES.index(path.name) if path.name in _PX4_FIRST_FILES else 99
        return (0, LONG_GROUPS.index(group), first)
    if path.name in _LONG_LOCKSTEP_FILES and _INTEGRATION in path.parents:
        return (1, _LONG_LOCKSTEP_FILES.index(path.name), 0)
    return (2, 0, 0)


@pytest.hookimpl(tryfirst=True)
def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Everything under tests/integration (processes, sockets, real time) and tests/firmware
    (real autopilot SITL) is ``slow`` and in a pytest-xdist group (:func:`xdist_group_of`,
    ``--dist loadgroup`` in pyproject.toml); on three or more workers the items are
    ordered by :func:`_schedule_rank` (a stable sort: a module's tests stay together).

    Elsewhere a test longer than about 2 s carries ``@pytest.mark.slow`` itself, so
    ``pytest -m "not slow"`` is the quick run.
    """
    workers = _workers()
    for item in items:
        group = xdist_group_of(item.path, workers)
        if group is not None:
            item.add_marker(pytest.mark.slow)
            item.add_marker(pytest.mark.xdist_group(group))
    if workers >= 3:
        items.sort(key=lambda item: _schedule_rank(item.path))


@functools.cache
def _can_set_niceness() -> bool:
    """Whether this process may lower its niceness below the normal priority and raise it
    again (root, or CAP_SYS_NICE); otherwise every test keeps the worker's priority."""
    now = os.getpriority(os.PRIO_PROCESS, 0)
    try:
        os.setpriority(os.PRIO_PROCESS, 0, now - 1)
        os.setpriority(os.PRIO_PROCESS, 0, now)
    except PermissionError:
        return False
    return True


def pytest_xdist_auto_num_workers(config: pytest.Config) -> int:
    """The workers of ``-n auto`` (pyproject.toml): four where each group's niceness can be
    set (:data:`GROUP_NICENESS`), two where it cannot (the real-time groups would share
    the cores with the CPU-bound tests at the same priority)."""
    return 4 if _can_set_niceness() else 2


@pytest.hookimpl(tryfirst=True)
def pytest_runtest_setup(item: pytest.Item) -> None:
    """Before a test's fixtures: its group's niceness (:data:`GROUP_NICENESS`; a unit test
    marked ``wall_clock`` gets the wall-clock group's), on xdist workers where the priority
    can be set both ways (the worker's thread; the processes a test starts inherit it)."""
    if not hasattr(item.config, "workerinput") or not _can_set_niceness():
        return
    group = xdist_group_of(item.path, _workers())
    if group is None and item.get_closest_marker("wall_clock") is not None:
        group = "wall-clock"  # a unit test that bounds wall-clock time
    os.setpriority(os.PRIO_PROCESS, 0, GROUP_NICENESS.get(group or "", CPU_BOUND_NICE))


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
