"""Real ArduCopter 4.6.3 restarted under a running companion: reboot detected, streams asked again,
commands reach the restarted script.

ArduCopter ``--model quad`` (``-I 2``) with the trainer's script exported ``--allow-disarmed``
and its ``.parm``; serial0 to ``ffb companion --profile autopilot --output ardupilot_lua
--vehicle quadrotor --bench`` (propellers-off mode: commands while disarmed), serial1 to a
ground station here that reads the script's counters. After 8 s ArduCopter is killed
(SIGKILL) and started again on the same working directory.
"""

from __future__ import annotations

import time

from companion.cli import main
from tests.utils.arducopter import ArduCopterSitl, GroundLink, companion_process, stop_companion
from tests.utils.firmware import needs_arducopter

pytestmark = needs_arducopter

COMPANION_PORT = 14752
GCS_PORT = 14753


def _accepted(gcs: GroundLink, since: float) -> list[float]:
    return [
        m.value
        for t, m in gcs.seen.get("NAMED_VALUE_FLOAT", [])
        if t >= since and m.name == "ffb_acc"
    ]


def test_a_restarted_arducopter_is_detected_and_the_companion_resumes(tmp_path):
    out = tmp_path / "export"
    argv = ["export", "ardupilot-lua", "--vehicle", "quadrotor", "--allow-disarmed"]
    assert main([*argv, "--out", f"{out}/"]) == 0
    sitl = ArduCopterSitl(
        tmp_path / "run",
        COMPANION_PORT,
        defaults=[out / "ffb_actuators.parm"],
        scripts=[out / "ffb_actuators.lua"],
        serial1_port=GCS_PORT,
    )
    gcs = GroundLink(GCS_PORT)
    log = tmp_path / "companion.out"
    companion = None
    sitl.start()
    try:
        assert gcs.wait_text("ffb: actuator script running", 40.0), gcs.texts
        companion = companion_process(
            log, COMPANION_PORT, "--vehicle", "quadrotor", "--bench", "--duration", "60"
        )
        t0 = time.monotonic()
        assert gcs.pump(30.0, lambda: max(_accepted(gcs, t0), default=0.0) > 250.0), (
            log.read_text()[-2000:]
        )
        sitl.kill()
        time.sleep(1.0)
        restarted = time.monotonic()
        sitl.start(wipe=False)  # the same eeprom.bin, as a power cycle
        assert gcs.wait_text("ffb: actuator script running", 40.0)
        # the restarted script's counter starts from 0 and grows with the companion's commands
        assert gcs.pump(20.0, lambda: max(_accepted(gcs, restarted), default=0.0) > 250.0), (
            _accepted(gcs, restarted),
            log.read_text()[-3000:],
        )
        assert min(_accepted(gcs, restarted)) < 250.0  # a new boot's count, not the old one
        assert companion.poll() is None, log.read_text()[-3000:]

        def after_reboot() -> str:
            text = log.read_text()
            return text[text.index("vehicle rebooted (") :] if "vehicle rebooted (" in text else ""

        # the rates got after the re-request, said 2.5 s after it
        assert gcs.pump(6.0, lambda: "streams at ATTITUDE" in after_reboot()), log.read_text()[
            -3000:
        ]
        after = after_reboot()
        assert "at 250 Hz: vehicle rebooted" in after  # the streams asked again
        got = after[after.index("streams at ATTITUDE") :].split()[3]
        assert float(got) >= 200.0, after
    finally:
        stop_companion(companion)
        sitl.kill()
        gcs.close()
