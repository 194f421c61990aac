"""The Lua script stopped under a flying companion in real ArduCopter 4.6.3: the companion says so.

The trainer on the plant as ArduCopter's JSON physics (instance 4: 127.0.0.1:9042), its
serial0 to the companion (``udpin:127.0.0.1:14782``), serial1 to a ground station here
(127.0.0.1:14783), which arms it after a fast boot. ``ffb companion --profile autopilot
--output ardupilot_lua --vehicle quadrotor`` flies; once its commands drive the physics the
ground station stops ArduPilot's scripts (MAV_CMD_SCRIPTING, SCRIPTING_CMD_STOP), as a Lua
error would end the script: the commands then go nowhere. The companion must say so from the
script's missing once-a-second reports (``ArduPilot script silent``, 3.5 s after the last
report), then, once the ground station has restarted the scripts
(SCRIPTING_CMD_STOP_AND_RESTART), that the script reports again; its summary counts one loss.
"""

from __future__ import annotations

import json
import time

from companion.runtime.script_watch import SILENT_AFTER_S
from sitl_plant.backends.ardupilot_json import JsonPhysics
from sitl_plant.plant import PlantConfig
from sitl_plant.sensors import SensorConfig
from tests.firmware.test_ardupilot_json_reboot import DrivenWatch
from tests.utils.arducopter import (
    JSON_HOME,
    M,
    companion_process,
    json_physics_rig,
    stop_companion,
)
from tests.utils.firmware import needs_arducopter

pytestmark = needs_arducopter

INSTANCE = 4
COMPANION_PORT = 14782
GCS_PORT = 14783
SILENT = "ArduPilot script silent"
BACK = "ArduPilot script reporting again"


def test_a_stopped_script_is_reported_by_the_companion_and_its_return_too(tmp_path):
    physics = JsonPhysics(PlantConfig(vehicle="quadrotor"), SensorConfig(home=JSON_HOME))
    log, summary = tmp_path / "companion.out", tmp_path / "summary.json"
    companion = None
    rig = json_physics_rig(
        tmp_path, physics, "quadrotor", COMPANION_PORT, GCS_PORT, instance=INSTANCE, fast_boot=True
    )
    with rig as gcs:
        try:
            companion = companion_process(
                log, COMPANION_PORT, "--vehicle", "quadrotor", "--no-telemetry",
                "--duration", "300", "--json", str(summary),
            )  # fmt: skip
            driven = DrivenWatch(physics)
            assert gcs.pump(120.0, lambda: driven() > 20), log.read_text()[-2000:]
            assert SILENT not in log.read_text()  # flying with the script running: quiet
            last_report = max(t for t, m in gcs.seen["NAMED_VALUE_FLOAT"] if m.name == "ffb_upd")
            assert gcs.command(M.MAV_CMD_SCRIPTING, M.SCRIPTING_CMD_STOP) == 0
            stopped = time.monotonic()
            assert gcs.pump(SILENT_AFTER_S + 5.0, lambda: SILENT in log.read_text()), (
                log.read_text()[-2000:]
            )
            said = time.monotonic()
            pwm_said = tuple(physics.last_pwm[:4])
            gcs.pump(1.0)
            pwm_later = tuple(physics.last_pwm[:4])
            disarmed = gcs.arm(False, force=True)
            gcs.pump(1.0)
            pwm_disarmed = tuple(physics.last_pwm[:4])
            print(f"disarm ack {disarmed}, rotor PWM 1 s after {pwm_disarmed}")
            reports = [t for t, m in gcs.seen["NAMED_VALUE_FLOAT"] if m.name == "ffb_upd"]
            assert max(reports) < stopped + 0.5  # the script did stop (a report in flight at most)
            print(
                f"script stopped {stopped - last_report:.2f} s after its last report seen here; "
                f"the companion said so {said - stopped:.2f} s after the stop; rotor PWM at the "
                f"physics then {pwm_said}, 1 s later {pwm_later} (centre, 0 V: 1500)"
            )
            # said after 3.5 s of silence, not before; polled here every few ms, the log
            # line within a check period (0.25 s) and a loaded machine's delay of it
            assert said - max(reports) >= SILENT_AFTER_S - 0.3
            assert said - max(reports) <= SILENT_AFTER_S + 2.0
            assert gcs.command(M.MAV_CMD_SCRIPTING, M.SCRIPTING_CMD_STOP_AND_RESTART) == 0
            assert gcs.pump(20.0, lambda: BACK in log.read_text()), log.read_text()[-2000:]
            assert companion.poll() is None, log.read_text()[-3000:]
        finally:
            stop_companion(companion)
    result = json.loads(summary.read_text())
    assert result["script_losses"] == 1, result
    assert log.read_text().count(SILENT) == 1
