"""Real ArduCopter 4.6.3 on the JSON physics restarted under a running companion: the physics sees
``frame_count`` go back and resets its plant, the companion detects the reboot, asks for its
streams again and, once a ground station has armed the restarted ArduCopter, drives the physics
again through the restarted script.

The plant (:class:`JsonPhysics` in a thread, instance 3: 127.0.0.1:9032) runs the trainer;
ArduCopter (``--model JSON``, ``-I 3``; each boot a fast one up to its pre-arm checks, then
speedup 1) the exported trainer script and ``.parm``, serial0 to ``ffb companion --profile
autopilot --output ardupilot_lua --vehicle quadrotor`` (square waves, state from ArduCopter's
EKF), serial1 to the ground station here, which arms it.
After the companion's commands have reached the physics, ArduCopter is killed (SIGKILL, a power
cut) and started again on the same working directory (its ``eeprom.bin``), as a power cycle.
"""

from __future__ import annotations

import time

from sitl_plant.backends.ardupilot_json import JsonPhysics
from sitl_plant.plant import PlantConfig
from sitl_plant.sensors import SensorConfig
from tests.utils.arducopter import (
    JSON_HOME,
    GroundLink,
    companion_process,
    json_physics_rig,
    stop_companion,
)
from tests.utils.firmware import needs_arducopter

pytestmark = needs_arducopter

INSTANCE = 3
COMPANION_PORT = 14762
GCS_PORT = 14763
CENTRE = 1500  # the trainer's reversible rotors at rest (Script outputs, centre of 1000..2000)


def _accepted(gcs: GroundLink, since: float) -> list[float]:
    return [
        m.value
        for t, m in gcs.seen.get("NAMED_VALUE_FLOAT", [])
        if t >= since and m.name == "ffb_acc"
    ]


class DrivenWatch:
    """Distinct rotor PWM tuples (channels 1..4) at the physics since ``since``: the companion's
    commands change with the square waves, ArduPilot alone leaves 0 or the centre."""

    def __init__(self, physics: JsonPhysics) -> None:
        self.physics = physics
        self.seen: set[tuple[int, ...]] = set()

    def __call__(self) -> int:
        pwm = tuple(self.physics.last_pwm[:4])
        if pwm and all(p not in (0, CENTRE) for p in pwm):
            self.seen.add(pwm)
        return len(self.seen)


def test_arducopter_restarted_on_the_json_physics_resets_it_and_the_companion_resumes(tmp_path):
    physics = JsonPhysics(PlantConfig(vehicle="quadrotor"), SensorConfig(home=JSON_HOME))
    log = tmp_path / "companion.out"
    companion = None
    rig = json_physics_rig(
        tmp_path, physics, "quadrotor", COMPANION_PORT, GCS_PORT, instance=INSTANCE, fast_boot=True
    )
    with rig as gcs:
        sitl = gcs.sitl
        assert sitl is not None
        try:
            companion = companion_process(
                log, COMPANION_PORT, "--vehicle", "quadrotor", "--no-telemetry", "--duration", "300"
            )
            before = DrivenWatch(physics)
            assert gcs.pump(120.0, lambda: before() > 20), log.read_text()[-2000:]
            frames_before = physics.last_frame
            logged_before = len(log.read_text())  # a loaded machine may log false reboots earlier
            sitl.kill()
            time.sleep(1.0)
            restarted = time.monotonic()
            sitl.start(wipe=False)
            assert gcs.wait_text("ffb: actuator script running", 40.0), gcs.texts[-5:]
            # the physics: frame_count went back, the plant was reset and steps again (the
            # script may start before the restarted firmware's first physics frame)
            assert gcs.pump(10.0, lambda: physics.counters.restarts >= 1), physics.counters
            assert physics.counters.restarts == 1, physics.counters
            assert physics.last_frame is not None and frames_before is not None
            assert physics.last_frame < frames_before
            assert physics.counters.malformed == 0

            def after_reboot() -> str:
                text = log.read_text()[logged_before:]
                at = text.find("vehicle rebooted (")
                return text[at:] if at >= 0 else ""

            assert gcs.pump(15.0, lambda: "at 250 Hz: vehicle rebooted" in after_reboot()), (
                log.read_text()[-3000:]
            )  # the streams asked again (a fresh boot sends nothing on this link until asked)
            # a ground station arms the restarted vehicle; the companion's commands drive the
            # physics again through the restarted script. On a loaded machine the restarted
            # SITL's two IMUs can fail the pre-arm consistency check for minutes ("Arm: Gyros
            # inconsistent", both fed by the one physics): then the station forces the arming
            # (its checks waited for at a higher speedup, its clock back at real time before
            # the arming, as on the first boot)
            passed, paces = gcs.fast_forward_to_prearm(30.0)
            print(f"restarted: pre-arm checks passed {passed}, then clock paces {paces}")
            armed = gcs.arm_when_ready(5.0) or gcs.arm(True, force=True) == 0
            assert armed, gcs.texts[-5:]
            armed_again = time.monotonic()
            again = DrivenWatch(physics)
            assert gcs.pump(20.0, lambda: again() > 20), log.read_text()[-3000:]
            print(
                f"commands at the physics again {time.monotonic() - restarted:.1f} s after the "
                f"restart ({time.monotonic() - armed_again:.1f} s after arming)"
            )
            assert gcs.pump(5.0, lambda: max(_accepted(gcs, armed_again), default=0.0) > 100.0)
            assert min(_accepted(gcs, restarted)) < 250.0  # a new boot's count, not the old one
            assert companion.poll() is None, log.read_text()[-3000:]
            # the companion steps on each ATTITUDE: driving again means the streams came back
            rates = [
                line.split("streams at ")[1]
                for line in after_reboot().splitlines()
                if "streams at ATTITUDE" in line
            ]
            print(f"rates the companion got after the restart (wall Hz): {rates}")
        finally:
            stop_companion(companion)
