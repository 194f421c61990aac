"""``ffb companion --output px4_zenoh --check`` against the real PX4 SITL build (SIH).

Without the reliable-publisher fix the check sees the best-effort topics arrive but
VehicleStatus hardly at all, says so with the fix and exits 1; with the fix it
reports the route honoured, PX4's version (AUTOPILOT_VERSION over MAVLink), the
keys and the measured rates, and exits 0. A PX4 that does not declare a route
topic gives an error naming it. Each test has a PX4 start of its own.
"""

from __future__ import annotations

import os
import re
import signal
import subprocess
import tempfile
from pathlib import Path

import pytest
from px4_zenoh_helpers import (
    apply_reliable_fix,
    companion_command,
    wait_router,
    write_bridge_files,
)

from tests.utils.firmware import needs_px4
from tests.utils.px4_sih import Px4Sih

pytestmark = [needs_px4, pytest.mark.timeout(240)]

PORT = 17448
ENDPOINT = f"tcp/127.0.0.1:{PORT}"


@pytest.fixture
def px4():
    """A PX4 of the test's own, its bridge's files written, the bridge not started: a start
    takes about a second, less than stopping a started bridge again (its stop waits out a
    timeout of its own, 4-6 s), so each test's check meets a fresh bridge."""
    with tempfile.TemporaryDirectory(prefix="ffb-px4z-check-") as tmp:
        p = Px4Sih(Path(tmp), zenoh_port=PORT)
        p.start()
        try:
            p.shell("logger", "stop")
            write_bridge_files(p)  # zenoh/*.csv; net.txt for PORT
            yield p
        finally:
            p.stop()


def run_check(px4: Px4Sih) -> tuple[int, str]:
    """The check as a user runs it; PX4's bridge started once the router listens (and left
    running: the test's PX4 ends with the test)."""
    cmd = companion_command(
        ENDPOINT,
        "quadrotor",
        "--check",
        "--mavlink",
        "udpin:127.0.0.1:14540",
        "--connect-timeout",
        "20",
    )
    proc = subprocess.Popen(
        cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, start_new_session=True
    )
    try:
        wait_router(PORT, proc, 30.0)
        px4.shell("zenoh", "start")
        out, _ = proc.communicate(timeout=60)
        return proc.returncode, out
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(5)


def rate(out: str, topic: str) -> float:
    m = re.search(rf"^topic {topic}: ([0-9.]+) Hz$", out, re.M)
    assert m, out
    return float(m.group(1))


def test_check_without_the_fix_names_the_reliable_publisher_problem(px4):
    rc, out = run_check(px4)
    print(out)
    assert rc == 1
    assert "version: 1.18.0" in out
    assert rate(out, "vehicle_attitude") > 100  # best effort: arrives
    samples = int(re.search(r"^VehicleStatus samples: (\d+) in 3 s$", out, re.M).group(1))
    assert samples < 4  # PX4 publishes it at 2 Hz: most are lost
    assert "PX4's reliable publishers lose samples" in out
    assert "ZENOH_PUB_REL 1" in out and "rel=best_effort" in out


def test_check_with_the_fix_reports_the_route_honoured(px4):
    apply_reliable_fix(px4)  # ZENOH_PUB_REL 1, rel=best_effort in zenoh/pub.csv
    rc, out = run_check(px4)
    print(out)
    assert rc == 0, out
    assert "route px4_zenoh: honoured" in out
    assert "version: 1.18.0" in out
    assert "message definitions of PX4 main 92fa89d" in out
    assert rate(out, "vehicle_attitude") > 100
    assert rate(out, "vehicle_local_position") > 50
    samples = int(re.search(r"^VehicleStatus samples: (\d+) in 3 s$", out, re.M).group(1))
    assert samples >= 5
    assert "command RUN_PREARM_CHECKS (ack probe): accepted" in out
    assert re.search(
        r"^key actuator_motors: 0/fmu/in/actuator_motors/px4_msgs::msg::dds_::ActuatorMotors_/RIHS01_[0-9a-f]{64}$",
        out,
        re.M,
    )
    assert "armed: no" in out and "would send: nothing while disarmed" in out


def test_a_topic_px4_does_not_declare_is_named(px4):
    apply_reliable_fix(px4)  # so that the missing topic is the one thing the check refuses
    sub = px4.rootfs / "zenoh" / "sub.csv"
    original = sub.read_text()
    sub.write_text(
        "".join(line for line in original.splitlines(True) if "actuator_servos" not in line)
    )
    try:
        rc, out = run_check(px4)
    finally:
        sub.write_text(original)
    print(out)
    assert rc == 1
    assert "PX4 declares no key for topic fmu/in/actuator_servos (ActuatorServos)" in out
