"""``ffb-sitl --autopilot px4-1.15`` beside the real PX4 SITL (1.18.0 dev, SIH), on the same exchanges.

The same probe runs against each side as the companion (system 1 component 191) on the
link a companion uses (the real PX4's offboard/API link: it sends to 127.0.0.1:14540):
arming right after boot, HEARTBEAT fields, default stream rates on a fresh link, stream
rates after SET_MESSAGE_INTERVAL (50 Hz asked), the ACKs of SET_MESSAGE_INTERVAL and
REQUEST_MESSAGE (and their edge cases), mode changes with the HEARTBEAT after each,
arming and disarming, AUTOPILOT_VERSION. One table of what PX4 answers (measured on the
binary) is asserted for both sides; the differences kept on purpose are asserted as they
are on each side (docs/autopilot.md, "Emulated vs real PX4"), so a change on either side
shows here. The emulated side runs without the firmware; the real one is skipped then,
with the firmware marker's reason. One PX4 start for the module; the two sides are probed at
the same time.
"""

from __future__ import annotations

import tempfile
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import pytest

from tests.utils.arducopter import GroundLink, M
from tests.utils.firmware import needs_px4, px4_dir
from tests.utils.mavlink_probe import early_arm, emulation, probe, px4_exchanges
from tests.utils.ports import quiet_udp_port

pytestmark = pytest.mark.timeout(180)

RATE_HZ = 50.0
#: PX4 sends its offboard/API link (instance 0) to this port.
PX4_API_PORT = 14540
HOLD = 0x03040000  # main mode AUTO (4) << 16 | sub mode LOITER (3) << 24
POSCTL = 0x00030000
UNINIT, STANDBY, ACTIVE = M.MAV_STATE_UNINIT, M.MAV_STATE_STANDBY, M.MAV_STATE_ACTIVE
ACCEPTED = M.MAV_RESULT_ACCEPTED


def _exchanges(gcs: GroundLink) -> dict[str, Any]:
    found = {"early": early_arm(gcs)}
    found["probe"] = probe(gcs, rate_hz=RATE_HZ)
    found.update(px4_exchanges(gcs))
    return found


def _real() -> dict[str, Any]:
    from tests.utils.px4_sih import Px4Sih

    with tempfile.TemporaryDirectory(prefix="px4_side_by_side_") as tmp:
        gcs = GroundLink(PX4_API_PORT, system=1, component=191)
        try:
            with Px4Sih(Path(tmp)):
                return _exchanges(gcs)
        finally:
            gcs.close()


def _emulated() -> dict[str, Any]:
    port = quiet_udp_port()
    gcs = GroundLink(port, system=1, component=191)
    try:
        with emulation(port, "px4-1.15"):
            return _exchanges(gcs)
    finally:
        gcs.close()


@pytest.fixture(scope="module")
def probed() -> dict[str, dict[str, Any]]:
    """Both sides probed at once, each in a thread of its own on its own port (the probe is
    a fixed sequence of windows and settling waits, about 17 s of waiting on either side,
    so one after the other it took twice that); the real side only with the firmware."""
    sides = {"emulated": _emulated}
    if px4_dir() is not None:
        sides["real"] = _real
    with ThreadPoolExecutor(max_workers=len(sides)) as pool:
        running = {name: pool.submit(run) for name, run in sides.items()}
        return {name: future.result() for name, future in running.items()}


@pytest.fixture(scope="module", params=["emulated", pytest.param("real", marks=needs_px4)])
def side(request, probed) -> tuple[str, dict[str, Any]]:
    found = probed[request.param]
    print(request.param, found)
    return request.param, found


def test_heartbeat_fields_and_rate(side):
    _, found = side
    p = found["probe"]
    assert p["heartbeat"] == {
        "type": M.MAV_TYPE_QUADROTOR,
        "autopilot": M.MAV_AUTOPILOT_PX4,
        "base_mode": 29,  # custom mode | auto | guided | stabilize: Hold, disarmed
        "custom_mode": HOLD,
        "system_status": STANDBY,
        "mavlink_version": 3,
    }
    assert 0.5 <= p["heartbeat_hz"] <= 1.5  # 1 Hz, counted over a 2 s window


def test_default_rates_on_a_fresh_link_then_the_rate_asked(side):
    _, found = side
    p = found["probe"]
    assert p["rates_before_hz"]["ATTITUDE"] == pytest.approx(100.0, rel=0.2)
    assert p["rates_before_hz"]["LOCAL_POSITION_NED"] == pytest.approx(30.0, rel=0.2)
    companion = {"result": ACCEPTED, "target_system": 1, "target_component": 191}
    assert p["set_interval_ack"] == {"ATTITUDE": companion, "LOCAL_POSITION_NED": companion}
    for name in ("ATTITUDE", "LOCAL_POSITION_NED"):
        assert p["rates_after_hz"][name] == pytest.approx(RATE_HZ, rel=0.1)


def test_set_message_interval_edge_cases(side):
    name, found = side
    iv = found["interval"]
    assert iv["unknown_message"] == M.MAV_RESULT_FAILED
    assert (iv["-5"], iv["-1"], iv["0"]) == (ACCEPTED, ACCEPTED, ACCEPTED)
    assert iv["-5_attitude_hz"] == iv["-1_attitude_hz"] == 0.0  # any negative interval: off
    # 0: the stream back at its default; the real one measured 91-152 Hz in the first second
    if name == "real":
        assert iv["0_attitude_hz"] >= 80.0
    else:
        assert iv["0_attitude_hz"] == pytest.approx(100.0, rel=0.2)


def test_request_message_answers(side):
    name, found = side
    p = found["probe"]
    assert p["request_message"]["AUTOPILOT_VERSION"] == {
        "ack": {"result": ACCEPTED, "target_system": 1, "target_component": 191},
        "answered": 1,
    }
    req = found["request"]
    streams = (req["ATTITUDE"], req["LOCAL_POSITION_NED"])
    if name == "real":  # ACCEPTED when it had a new sample to send, DENIED when not (both seen)
        for stream in ("ATTITUDE", "LOCAL_POSITION_NED"):
            answers = req[f"{stream}_answers"]
            assert set(answers) <= {ACCEPTED, M.MAV_RESULT_DENIED}, (stream, answers)
            assert answers[-1] == ACCEPTED, (stream, answers)  # once it had a new sample
    else:
        assert streams == (ACCEPTED, ACCEPTED)
    assert req["WIND_COV"] == req["FFB_47000"] == M.MAV_RESULT_DENIED  # messages it has not
    home = p["request_message"]["HOME_POSITION"]
    if name == "real":  # documented difference: HOME_POSITION is not emulated
        assert home["ack"]["result"] == ACCEPTED and home["answered"] >= 1
    else:
        assert home["ack"]["result"] == M.MAV_RESULT_DENIED and home["answered"] == 0


def test_autopilot_version_is_each_side_s_own(side):
    name, found = side
    # documented difference: the emulation reports the version it emulates
    want = 0x01120000 if name == "real" else 0x010F04FF  # 1.18.0 dev / 1.15.4 official
    assert found["probe"]["flight_sw_version"] == want


def test_mode_changes_and_their_heartbeats(side):
    name, found = side
    mode = found["mode"]
    results = {k: v["result"] for k, v in mode.items()}
    assert (results["posctl"], results["hold"]) == (ACCEPTED, ACCEPTED)
    # an unknown main mode: the emulation accepts it (mode unchanged, a STATUSTEXT); the
    # real PX4 answers ACCEPTED or, in some runs, TEMPORARILY_REJECTED (seen in CI)
    unknown_ok = {ACCEPTED, M.MAV_RESULT_TEMPORARILY_REJECTED} if name == "real" else {ACCEPTED}
    assert results["unknown_99"] in unknown_ok
    posctl = mode["posctl"]["heartbeat"]
    assert (posctl["base_mode"], posctl["custom_mode"]) == (81, POSCTL)  # manual | stabilize
    # documented difference: the real one is not armable in POSCTL without a pilot's input
    assert posctl["system_status"] == (UNINIT if name == "real" else STANDBY)
    hold = {"base_mode": 29, "custom_mode": HOLD, "system_status": STANDBY}
    assert mode["hold"]["heartbeat"] == hold
    assert mode["unknown_99"]["heartbeat"] == hold  # the mode unchanged
    if results["unknown_99"] == ACCEPTED:
        assert any(t.startswith("Unsupported main mode") for t in mode["unknown_99"]["texts"])


def test_arming_and_the_other_commands(side):
    name, found = side
    p = found["probe"]
    companion = {"result": ACCEPTED, "target_system": 1, "target_component": 191}
    assert p["arm_ack"] == p["disarm_ack"] == companion
    assert (found["arm"], found["arm_again"], found["disarm"], found["disarm_again"]) == (
        ACCEPTED,
    ) * 4
    assert found["armed_heartbeat"] == {
        "base_mode": 29 | 128,
        "custom_mode": HOLD,
        "system_status": ACTIVE,
    }
    assert found["do_set_actuator"] == ACCEPTED
    assert found["unknown_command"] == M.MAV_RESULT_UNSUPPORTED
    # documented difference: no take-off in the emulation (it has no position controller)
    assert found["nav_takeoff"] == (ACCEPTED if name == "real" else M.MAV_RESULT_UNSUPPORTED)


def test_arming_right_after_boot(side):
    name, found = side
    early = found["early"]
    assert early["standby_after_s"] is not None, "never STANDBY within 30 s of the first HEARTBEAT"
    if name == "emulated":  # documented difference: the emulation is ready at once
        assert (early["result"], early["system_status_first"]) == (ACCEPTED, STANDBY)
    elif early["system_status_first"] == UNINIT:  # the real one, still in its checks
        assert early["result"] == M.MAV_RESULT_TEMPORARILY_REJECTED
        assert any(t.startswith("Arming denied") for t in early["texts"]), early["texts"]
    else:  # pragma: no cover - a machine slow enough that its checks passed first
        assert early["result"] == ACCEPTED
