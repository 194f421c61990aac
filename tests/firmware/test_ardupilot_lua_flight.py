"""The companion flying the tri-rotor through real ArduCopter 4.6.3 and the Lua route, the plant as
ArduCopter's JSON physics; the companion SIGKILLed mid-flight, the release measured at the physics.

The plant (:class:`JsonPhysicsServer` in a thread, instance 2: 127.0.0.1:9022) records the
PWM of every servo packet with its wall and physics time. ArduCopter (``--model JSON``, ``-I 2``,
speedup 1) runs the exported tri-rotor script and ``.parm``; its serial0 goes to the
companion (``udpin:127.0.0.1:14752``), its serial1 to a ground station here
(127.0.0.1:14753), which arms it and waits for LOCAL_POSITION_NED (ArduCopter sends it
once its EKF uses GPS). Then ``ffb companion --profile autopilot --output ardupilot_lua
--vehicle trirotor --trajectory helix`` runs with ArduCopter's EKF as its state, and is
SIGKILLed once its commands have reached the physics for 2 s of ArduPilot's clock; the
release is measured in that clock too (the physics time: the wall's at real time, slower
on a loaded machine).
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
    """The JSON physics, keeping (wall time, PWM of channels 1..6) of every servo packet, and
    in :attr:`clock` its physics time (s, ArduPilot's clock) at each."""

    def __post_init__(self) -> None:
        super().__post_init__()
        self.seen: list[tuple[float, tuple[int, ...]]] = []
        self.clock: list[float] = []

    def handle(self, data: bytes) -> bytes | None:
        reply = super().handle(data)
        if self.last_pwm is not None:
            self.seen.append((time.monotonic(), tuple(self.last_pwm[:6])))
            self.clock.append(self.time_s)
        return reply

    def at(self, wall: float) -> int:
        """Index of the first packet at or after wall time ``wall``."""
        return next(i for i, (t, _) in enumerate(self.seen) if t >= wall)


@pytest.fixture(scope="module")
def flight(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("ardupilot_lua_flight")
    physics = RecordingPhysics(PlantConfig(vehicle="trirotor"), SensorConfig(home=JSON_HOME))
    log = tmp / "companion.out"
    companion = None
    # booted at speedup 1 throughout (the rig's fast boot is left off here: with it 3 of 8 runs
    # missed the release bounds below, ArduCopter's clock running 1.16-1.76x the wall's
    # around the kill; none of 5 without it; the cause is not known)
    with json_physics_rig(tmp, physics, "trirotor", need_position=True) as gcs:
        try:
            companion = companion_process(
                log, COMPANION_PORT, "--vehicle", "trirotor", "--trajectory", "helix",
                "--duration", "60",
            )  # fmt: skip
            started = time.monotonic()

            def driven_for(seconds: float) -> bool:
                """The companion's servo commands (not 0, not the release) at the physics that
                long, in ArduPilot's clock (the physics time)."""
                first = next(
                    (
                        c
                        for (t, p), c in zip(physics.seen, physics.clock)
                        if t > started and p[3:6] not in ((0, 0, 0), CENTRED)
                    ),
                    None,
                )
                return first is not None and physics.time_s - first >= seconds

            assert gcs.pump(120.0, lambda: driven_for(2.0) or companion.poll() is not None)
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
    physics = flight["physics"]
    seen, clock = physics.seen, physics.clock
    k = physics.at(flight["killed_at"])
    # the last second of ArduPilot's clock before the kill (on a loaded machine that clock
    # runs slower than the wall's: counted in it, a second holds its 1200 frames)
    driven = [p for (_, p), c in zip(seen[:k], clock[:k]) if c >= clock[k] - 1.0]
    assert len(driven) > 500  # about 1200 frames per second
    assert all(p[3:6] != (0, 0, 0) for p in driven)
    assert len({p for p in driven}) > 20  # commands changing with the trajectory


def test_sigkill_releases_the_outputs_at_the_physics_within_the_timeout(flight):
    """Measured from the SIGKILL (the companion's last command left before it) in ArduPilot's
    clock, the one its timeout counts in (the physics time of the packets; the same as the
    wall's at real time, slower on a loaded machine): the motors go back to ArduPilot when
    the timed write runs out, the servos are centred by the script's first update past the
    timeout."""
    physics = flight["physics"]
    seen, clock = physics.seen, physics.clock
    killed = flight["killed_at"]
    k = physics.at(killed)
    at_kill = seen[k - 1][1]
    servos = next(i for i in range(k, len(seen)) if seen[i][1][3:6] == CENTRED)
    # after the kill no new command comes (one may still be applied within a script period)
    k10 = next(i for i in range(k, len(seen)) if clock[i] >= clock[k] + 0.010)
    steady = seen[k10][1]
    motors = next(i for i in range(k10, len(seen)) if seen[i][1][0:3] != steady[0:3])
    # the last command the script applied: the physics' last change of all six outputs
    # before the release (a command still queued in the script at the kill is applied after
    # it, and the timeout counts from that write)
    last = next(i for i in range(motors - 1, 0, -1) if seen[i - 1][1] != seen[i][1])
    servos_ms, motors_ms = 1e3 * (clock[servos] - clock[k]), 1e3 * (clock[motors] - clock[k])
    last_ms = 1e3 * (clock[last] - clock[k])
    print(
        f"after the SIGKILL: motors back with ArduPilot at the physics in {motors_ms:.1f} ms "
        f"of ArduPilot's clock ({1e3 * (seen[motors][0] - killed):.1f} ms wall; PWM "
        f"{at_kill[0:3]} -> {seen[motors][1][0:3]}), servos centred in {servos_ms:.1f} ms "
        f"({1e3 * (seen[servos][0] - killed):.1f} ms wall); the last command applied "
        f"{last_ms:.1f} ms after the kill"
    )
    script_period_ms, loop_ms, frame_ms = 5.3, 2.5, 1.0  # ~190 updates/s, 400 Hz, 1200 Hz
    slack_ms = 5.0  # a loaded 2-core machine
    assert -10.0 < last_ms <= 30.0  # nothing stale applied long after the companion died
    motors_after_last = motors_ms - last_ms
    servos_after_last = servos_ms - last_ms
    assert 0.0 < motors_after_last <= TIMEOUT_MS + script_period_ms + loop_ms + frame_ms + slack_ms
    assert (
        0.0 < servos_after_last <= TIMEOUT_MS + 2 * script_period_ms + loop_ms + frame_ms + slack_ms
    )
    texts = [t for at, t in flight["gcs"].texts if at >= killed]
    assert "ffb: companion silent, outputs released" in texts, texts
