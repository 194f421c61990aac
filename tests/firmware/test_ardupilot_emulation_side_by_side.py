"""``ffb-sitl --autopilot ardupilot-4.6`` beside the real ArduCopter 4.6.3 SITL, on the same exchanges.

The same probe (:func:`tests.utils.mavlink_probe.probe`, as the companion: system 1
component 191) runs against each, both at once (the real one on port 14752, the emulation
on a free port): HEARTBEAT fields, STATUSTEXT at start, stream rates before and after
SET_MESSAGE_INTERVAL (50 Hz asked), the ACKs of SET_MESSAGE_INTERVAL, REQUEST_MESSAGE and
arming. What must match is
asserted equal; the differences kept on purpose are asserted as they are, so a change on
either side shows here (docs/autopilot.md lists them).
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest

from tests.utils.arducopter import ArduCopterSitl, GroundLink, M
from tests.utils.firmware import needs_arducopter
from tests.utils.mavlink_probe import emulation, probe
from tests.utils.ports import quiet_udp_port

pytestmark = needs_arducopter

PORT = 14752
RATE_HZ = 50.0


def _real(workdir: Path) -> dict:
    gcs = GroundLink(PORT, system=1, component=191)
    sitl = ArduCopterSitl(workdir, PORT)
    sitl.start()
    try:
        return probe(gcs, rate_hz=RATE_HZ)
    finally:
        sitl.stop()
        gcs.close()


def _emulated() -> dict:
    port = quiet_udp_port()
    gcs = GroundLink(port, system=1, component=191)
    try:
        with emulation(port, "ardupilot-4.6"):
            return probe(gcs, rate_hz=RATE_HZ)
    finally:
        gcs.close()


@pytest.fixture(scope="module")
def both(tmp_path_factory):
    """The two probed at once, each in a thread of its own on its own port (the probe's
    windows and settling waits are most of its time, so one after the other took twice it)."""
    workdir = tmp_path_factory.mktemp("arducopter_probe")
    with ThreadPoolExecutor(max_workers=2) as pool:
        real, emulated = pool.submit(_real, workdir), pool.submit(_emulated)
        found = {"real": real.result(), "emulated": emulated.result()}
    print(found)
    return found["real"], found["emulated"]


def test_heartbeat_fields_match(both):
    real, emu = both
    assert (
        real["heartbeat"]
        == emu["heartbeat"]
        == {
            "type": M.MAV_TYPE_QUADROTOR,
            "autopilot": M.MAV_AUTOPILOT_ARDUPILOTMEGA,
            "base_mode": 81,  # custom mode, stabilize and manual input enabled; disarmed
            "custom_mode": 0,  # STABILIZE
            "system_status": M.MAV_STATE_STANDBY,
            "mavlink_version": 3,
        }
    )


def test_no_stream_before_a_request_then_the_rate_asked(both):
    real, emu = both
    assert (
        real["rates_before_hz"]
        == emu["rates_before_hz"]
        == {
            "ATTITUDE": 0.0,
            "LOCAL_POSITION_NED": 0.0,
        }
    )
    for side in (real, emu):
        assert side["rates_after_hz"]["ATTITUDE"] == pytest.approx(RATE_HZ, rel=0.1)


def test_set_message_interval_and_autopilot_version_are_answered_alike(both):
    real, emu = both
    accepted = {"result": M.MAV_RESULT_ACCEPTED, "target_system": 1, "target_component": 191}
    assert (
        real["set_interval_ack"]
        == emu["set_interval_ack"]
        == {
            "ATTITUDE": accepted,
            "LOCAL_POSITION_NED": accepted,
        }
    )
    assert (
        real["request_message"]["AUTOPILOT_VERSION"]
        == emu["request_message"]["AUTOPILOT_VERSION"]
        == {"ack": accepted, "answered": 1}
    )
    assert real["flight_sw_version"] == emu["flight_sw_version"] == 0x040603FF  # 4.6.3 official
    assert real["disarm_ack"] == emu["disarm_ack"] == accepted


def test_the_differences_kept_on_purpose_are_as_documented(both):
    real, emu = both
    # the real one sends LOCAL_POSITION_NED only once it has a home (not yet, seconds after boot)
    assert real["rates_after_hz"]["LOCAL_POSITION_NED"] == 0.0
    assert emu["rates_after_hz"]["LOCAL_POSITION_NED"] == pytest.approx(RATE_HZ, rel=0.1)
    # the real one refuses to arm until its pre-arm checks pass, and says why
    assert real["arm_ack"]["result"] == M.MAV_RESULT_FAILED
    assert any(t.startswith(("Arm:", "PreArm:")) for t in real["arm_texts"]), real["arm_texts"]
    assert emu["arm_ack"]["result"] == M.MAV_RESULT_ACCEPTED
    # REQUEST_MESSAGE of another message: real ACCEPTED (sent when it has it), emulation UNSUPPORTED
    assert real["request_message"]["HOME_POSITION"]["ack"]["result"] == M.MAV_RESULT_ACCEPTED
    assert emu["request_message"]["HOME_POSITION"]["ack"]["result"] == M.MAV_RESULT_UNSUPPORTED
    # STATUSTEXT at start: ArduPilot's boot messages (once it heard a HEARTBEAT) vs the plant's
    assert "ArduPilot Ready" in real["texts_at_start"]
    assert "ArduPilot Ready" not in emu["texts_at_start"]
