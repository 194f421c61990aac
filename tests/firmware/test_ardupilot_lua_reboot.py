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


def _boots(gcs: GroundLink, name: str) -> list[list[float]]:
    """The script's reports of counter ``name`` per ArduCopter boot, in order: a new boot
    starts where the reports' ``time_boot_ms`` went back (the receive time cannot tell: a
    report of the killed ArduCopter still in the socket's buffer is read after the kill)."""
    boots: list[list[float]] = []
    last_ms = None
    for _, m in gcs.seen.get("NAMED_VALUE_FLOAT", []):
        if m.name != name:
            continue
        if last_ms is None or m.time_boot_ms < last_ms:
            boots.append([])
        boots[-1].append(m.value)
        last_ms = m.time_boot_ms
    return boots


def _reports(gcs: GroundLink, name: str, boot: int) -> list[float]:
    """The reports of counter ``name`` of boot ``boot`` (0: the first; [] before any)."""
    boots = _boots(gcs, name)
    return boots[boot] if len(boots) > boot else []


def _accepted(gcs: GroundLink, boot: int) -> list[float]:
    """The accepted-commands counter's reports of boot ``boot``."""
    return _reports(gcs, "ffb_acc", boot)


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
        # commands accepted, and three reports of the script's updates (ffb_upd counts its
        # runs since it started, in ArduCopter's clock: about 170-190 a second)
        assert gcs.pump(
            30.0,
            lambda: (
                max(_accepted(gcs, 0), default=0.0) > 250.0
                and len(_reports(gcs, "ffb_upd", 0)) >= 3
            ),
        ), log.read_text()[-2000:]
        sitl.kill()
        time.sleep(1.0)
        restarted = time.monotonic()
        sitl.start(wipe=False)  # the same eeprom.bin, as a power cycle
        assert gcs.pump(
            40.0,
            lambda: any(t >= restarted and "script running" in text for t, text in gcs.texts),
        ), gcs.texts[-5:]

        # the restarted script's counter starts from 0 and grows with the companion's commands
        def resumed() -> bool:
            return max(_accepted(gcs, 1), default=0.0) > 250.0 and bool(_reports(gcs, "ffb_upd", 1))

        assert gcs.pump(20.0, resumed), (
            _boots(gcs, "ffb_acc"),
            log.read_text()[-3000:],
        )
        # a new boot's count, not the old one: the restarted script's first report counts its
        # updates of one second of ArduCopter's clock, fewer than the old boot's three or more
        # seconds (the accepted commands are no measure of it: the companion sends at 250 Hz
        # of the wall's clock, and the restarted ArduCopter's first second of its own clock
        # may take more of the wall's: 255 commands seen)
        updates = _boots(gcs, "ffb_upd")
        assert len(updates) == 2, updates
        print(
            f"script updates reported: {updates[0][-1]:.0f} at the kill, {updates[1][0]:.0f} in "
            f"the restarted script's first report (commands accepted then: "
            f"{_accepted(gcs, 1)[0]:.0f})"
        )
        assert updates[1][0] < updates[0][-1], updates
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
