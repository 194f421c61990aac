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

Meanwhile the rotors, read at the physics (each packet's PWM and ArduCopter's clock): the
exported ``.parm`` gives them ArduPilot's ``Trim`` function at 1500 us (0 V), so once the
stopped script's last write has timed out ArduPilot drives them to 1500 us by itself, within
:data:`CENTRED_WITHIN_S` of ArduCopter's clock after the stop was sent, armed, and they stay
there until the scripts restart, also after a forced disarm.
"""

from __future__ import annotations

import json
import time

from companion.runtime.script_watch import SILENT_AFTER_S
from sitl_plant.plant import PlantConfig
from sitl_plant.sensors import SensorConfig
from tests.firmware.test_ardupilot_json_reboot import CENTRE, DrivenWatch
from tests.firmware.test_ardupilot_lua_flight import RecordingPhysics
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
#: The bound on the rotors' return to 1500 us after the stop, s of ArduCopter's clock: the
#: script's 0.1 s output timeout, then ArduPilot writes its Trim outputs again within a second
#: (measured 0.68-0.79 s here), and margin.
CENTRED_WITHIN_S = 1.5


def _centred(physics: RecordingPhysics, i: int) -> bool:
    return all(p == CENTRE for p in physics.seen[i][1][:4])


def test_a_stopped_script_is_reported_and_arducopter_centres_the_rotors_by_itself(tmp_path):
    physics = RecordingPhysics(PlantConfig(vehicle="quadrotor"), SensorConfig(home=JSON_HOME))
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
            sent = time.monotonic()
            assert gcs.command(M.MAV_CMD_SCRIPTING, M.SCRIPTING_CMD_STOP) == 0
            stopped = time.monotonic()
            assert gcs.pump(SILENT_AFTER_S + 5.0, lambda: SILENT in log.read_text()), (
                log.read_text()[-2000:]
            )
            said = time.monotonic()
            pwm_said = tuple(physics.last_pwm[:4])
            gcs.pump(1.0)
            pwm_later = tuple(physics.last_pwm[:4])
            armed_until = time.monotonic()
            disarmed = gcs.arm(False, force=True)
            gcs.pump(1.0)
            pwm_disarmed = tuple(physics.last_pwm[:4])
            print(f"disarm ack {disarmed}, rotor PWM 1 s after {pwm_disarmed}")
            assert disarmed == M.MAV_RESULT_ACCEPTED
            restart = time.monotonic()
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
            # the rotors: driven up to the stop, then ArduPilot's 1500 us, armed and disarmed
            first = physics.at(sent)
            centred = next(i for i in range(first, len(physics.seen)) if _centred(physics, i))
            held_pwm = physics.seen[centred - 1][1][:4]  # the stopped script's last write
            last_write = centred - 1
            while physics.seen[last_write - 1][1][:4] == held_pwm:
                last_write -= 1
            t_sent = physics.clock[first]
            print(
                f"rotors centred {physics.clock[centred] - t_sent:.3f} s of ArduCopter's clock "
                f"after the stop was sent, {physics.clock[centred] - physics.clock[last_write]:.3f}"
                f" s after the script's last write ({held_pwm} us, held till then); armed for "
                f"{armed_until - physics.seen[centred][0]:.2f} s of wall time after"
            )
            assert physics.clock[centred] - t_sent <= CENTRED_WITHIN_S
            # the script drove them up to the stop (its commands change every step)
            assert sent - 0.5 <= physics.seen[last_write][0] <= stopped + 0.1
            # ArduCopter steps its physics in bursts: the first frame after ``restart`` may
            # still be on its way
            assert gcs.pump(2.0, lambda: physics.seen[-1][0] >= restart), "no physics frame"
            held = range(centred, physics.at(restart))
            assert armed_until - physics.seen[centred][0] >= 0.5  # armed at 1500 us for a while
            beats = [
                m for t, m in gcs.seen["HEARTBEAT"] if m.get_srcComponent() == 1 and t < armed_until
            ]
            assert beats[-1].base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED  # still armed then
            assert physics.seen[held[-1]][0] - physics.seen[centred][0] >= 1.5  # and disarmed
            assert all(_centred(physics, i) for i in held), next(
                physics.seen[i][1] for i in held if not _centred(physics, i)
            )
            assert gcs.command(M.MAV_CMD_SCRIPTING, M.SCRIPTING_CMD_STOP_AND_RESTART) == 0
            assert gcs.pump(20.0, lambda: BACK in log.read_text()), log.read_text()[-2000:]
            assert companion.poll() is None, log.read_text()[-3000:]
        finally:
            stop_companion(companion)
    result = json.loads(summary.read_text())
    assert result["script_losses"] == 1, result
    # from the loss to the restarted script's first report the companion sent the release
    # instead of its commands: at least the second armed after it said so (it steps at
    # 250 Hz while armed; half of them counted here, for a loaded machine's misses)
    assert result["script_withheld_steps"] >= 0.5 * 250, result
    print(f"steps sent as the release while the script was lost: {result['script_withheld_steps']}")
    assert log.read_text().count(SILENT) == 1
