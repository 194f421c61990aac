"""The companion flying the tri-rotor through real ArduCopter 4.6.3 and the Lua route, the plant as
ArduCopter's JSON physics; the companion SIGKILLed mid-flight, the release measured at the physics.

The plant (:class:`JsonPhysicsServer` in a thread, instance 2: 127.0.0.1:9022) records the
PWM of every servo packet with its wall time. ArduCopter (``--model JSON``, ``-I 2``,
speedup 1) runs the exported tri-rotor script and ``.parm``; its serial0 goes to the
companion (``udpin:127.0.0.1:14752``), its serial1 to a ground station here
(127.0.0.1:14753), which arms it and waits for LOCAL_POSITION_NED (ArduCopter sends it
once its EKF uses GPS). Then ``ffb companion --profile autopilot --output ardupilot_lua
--vehicle trirotor --trajectory helix`` runs with ArduCopter's EKF as its state, and is
SIGKILLed once its commands have reached the physics for 2 s.
"""

from __future__ import annotations

import os
import signal
import time

import pytest

from sitl_plant.backends.ardupilot_json import (
    JsonPhysics,
)
from sitl_plant.plant import PlantConfig
from sitl_plant.sensors import SensorConfig
from tests.utils.arducopter import JSON_HOME, companion_process, json_physics_rig
from tests.utils.firmware import needs_arducopter

pytestmark = needs_arducopter

COMPANION_PORT = 14752
TIMEOUT_MS = 100.0
CENTRED = (1500, 1500, 1500)  # the servos' release PWM (centre of 1000..2000)


class RecordingPhysics(JsonPhysics):
    """The JSON physics, keeping (wall time, PWM of channels 1..6) of every servo packet."""

    def __post_init__(self) -> None:
        super().__post_init__()
        self.seen: list[tuple[float, tuple[int, ...]]] = []

    def handle(self, data: bytes) -> bytes | None:
        reply = super().handle(data)
        if self.last_pwm is not None:
            self.seen.append((time.monotonic(), tuple(self.last_pwm[:6])))
        return reply


@pytest.fixture(scope="module")
def flight(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("ardupilot_lua_flight")
    physics = RecordingPhysics(PlantConfig(vehicle="trirotor"), SensorConfig(home=JSON_HOME))
    log = tmp / "companion.out"
    companion = None
    with json_physics_rig(tmp, physics, "trirotor", need_position=True) as gcs:
        try:
            companion = companion_process(
                log, COMPANION_PORT, "--vehicle", "trirotor", "--trajectory", "helix",
                "--duration", "60",
            )  # fmt: skip
            started = time.monotonic()

            def driven_for(seconds: float) -> bool:
                """The companion's servo commands (not 0, not the release) at the physics that long."""
                first = next(
                    (
                        t
                        for t, p in physics.seen
                        if t > started and p[3:6] not in ((0, 0, 0), CENTRED)
                    ),
                    None,
                )
                return first is not None and time.monotonic() - first >= seconds

            assert gcs.pump(60.0, lambda: driven_for(2.0) or companion.poll() is not None)
            assert companion.poll() is None, log.read_text()[-3000:]
            killed_at = time.monotonic()
            os.killpg(companion.pid, signal.SIGKILL)
            companion.wait(10)
            gcs.pump(1.5)
            yield {"physics": physics, "gcs": gcs, "log": log, "killed_at": killed_at}
        finally:
            if companion is not None and companion.poll() is None:
                os.killpg(companion.pid, signal.SIGKILL)
                companion.wait(10)


def test_the_companion_s_commands_reached_the_physics_through_the_script(flight):
    seen = flight["physics"].seen
    killed = flight["killed_at"]
    driven = [p for t, p in seen if killed - 1.0 <= t < killed]
    assert len(driven) > 500  # about 1200 frames per second
    assert all(p[3:6] != (0, 0, 0) for p in driven)
    assert len({p for p in driven}) > 20  # commands changing with the trajectory


def test_sigkill_releases_the_outputs_at_the_physics_within_the_timeout(flight):
    """Measured from the SIGKILL (the companion's last command left before it): the motors
    go back to ArduPilot when the timed write runs out, the servos are centred by the
    script's first update past the timeout."""
    seen = flight["physics"].seen
    killed = flight["killed_at"]
    at_kill = next(p for t, p in reversed(seen) if t < killed)
    servos = next(t for t, p in seen if t >= killed and p[3:6] == CENTRED)
    # after the kill no new command comes (one may still be applied within a script period)
    steady = next(p for t, p in seen if t >= killed + 0.010)
    motors = next(t for t, p in seen if t >= killed + 0.010 and p[0:3] != steady[0:3])
    servos_ms, motors_ms = 1e3 * (servos - killed), 1e3 * (motors - killed)
    print(
        f"after the SIGKILL: motors back with ArduPilot at the physics in {motors_ms:.1f} ms "
        f"(PWM {at_kill[0:3]} -> {next(p for t, p in seen if t >= motors)[0:3]}), servos "
        f"centred in {servos_ms:.1f} ms"
    )
    script_period_ms, loop_ms, frame_ms = 5.3, 2.5, 1.0  # ~190 updates/s, 400 Hz, 1200 Hz
    slack_ms = 5.0  # a loaded 2-core machine
    assert 0.0 < motors_ms <= TIMEOUT_MS + script_period_ms + loop_ms + frame_ms + slack_ms
    assert 0.0 < servos_ms <= TIMEOUT_MS + 2 * script_period_ms + loop_ms + frame_ms + slack_ms
    texts = [t for at, t in flight["gcs"].texts if at >= killed]
    assert "ffb: companion silent, outputs released" in texts, texts
