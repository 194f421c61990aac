"""The companion flying the tri-rotor through real ArduCopter 4.6.3 and the Lua route, the plant as
ArduCopter's JSON physics; the companion SIGKILLed mid-flight, the release measured at the physics.

The plant (:class:`JsonPhysicsServer` in a thread, instance 2: 127.0.0.1:9022) records the
PWM of every servo packet with its wall and physics time. ArduCopter (``--model JSON``, ``-I 2``)
runs the exported tri-rotor script and ``.parm``; its serial0 goes to the companion
(``udpin:127.0.0.1:14752``), its serial1 to a ground station here (127.0.0.1:14753), which
waits for the pre-arm checks and LOCAL_POSITION_NED (ArduCopter sends it once its EKF uses
GPS) in a fast boot (SIM_SPEEDUP 8, then 1 and its clock measured back at real time) and
arms it. Then ``ffb companion --profile autopilot --output ardupilot_lua
--vehicle trirotor --trajectory helix`` runs with ArduCopter's EKF as its state, and is
SIGKILLed once its commands have reached the physics for 2 s of ArduPilot's clock; the
release is measured in that clock too (the physics time). Once armed, the physics paces
ArduCopter to real time (``physics_pace``: SIM_SPEEDUP :data:`PHYSICS_PACE`, each reply at
its step's wall time), so that clock is the wall's, frame by frame: paced by ArduCopter
itself it ran at 1.14-2.11x the wall's around the kill while it caught up after falling
behind, and a command queued before the kill was then applied up to 15 ms of its clock
after it.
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
from tests.utils.arducopter import JSON_HOME, PHYSICS_PACE, companion_process, json_physics_rig
from tests.utils.firmware import needs_arducopter

pytestmark = needs_arducopter

COMPANION_PORT = 14752
TIMEOUT_MS = 100.0
#: ms of ArduPilot's clock the companion's last command may have been written before the kill
KILL_GAP_MS = 10.0
#: ms of ArduPilot's clock after the kill by which the last command was written
STALE_MS = 30.0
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
    # the fast boot: 25-30 s for this fixture against 47 s at speedup 1 (load 6); then paced
    # by the physics, ArduCopter's clock stays the wall's around the kill
    with json_physics_rig(
        tmp, physics, "trirotor", need_position=True, fast_boot=True, physics_pace=PHYSICS_PACE
    ) as gcs:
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
            kill_clock = physics.time_s
            killed_at = time.monotonic()
            os.killpg(companion.pid, signal.SIGKILL)
            companion.wait(10)

            def released() -> bool:
                """Half a second of ArduPilot's clock after the kill (the release is due
                after 0.1 s) and the script's word for it."""
                said = any(at >= killed_at and "companion silent" in t for at, t in gcs.texts)
                return said and physics.time_s >= kill_clock + 0.5

            gcs.pump(5.0, released)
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
    """Counted in ArduPilot's clock, the one the script's timeout counts in (the physics time
    of the packets), from the kill: the motors go back to ArduPilot when the timed write runs
    out, the servos are centred by the script's first update past the timeout.

    The kill is a wall time; in ArduPilot's clock it is where the physics' pace puts it (each
    reply leaves at its step's wall time: an on-time frame's wall time minus its clock is
    constant), not the clock of the frame then served: ArduCopter may have been stalled at
    the kill, and then catches its clock up on that pace (seen in CI: frames 7 ms apart at the
    kill; counted from the frame then served, a command sent during the stall was written 15
    ms of ArduPilot's clock after the kill and the motors came back after 115 ms, 108 ms of
    the wall). From there the last command is written within a script period.

    The last write itself is not visible at the physics when the companion's last commands
    gave the same PWM (seen: 35 ms of unchanged outputs before the kill, the motors then
    back 102.5 ms after it): so the release is bounded above from the kill (the last
    command was applied at the latest one script period after it), and below from the
    physics' last change of the outputs (the last write was at or after it); and below from
    the frame served at the kill (the companion commanded until then)."""
    physics = flight["physics"]
    seen, clock = physics.seen, physics.clock
    killed = flight["killed_at"]
    k = physics.at(killed)
    at_kill = seen[k - 1][1]
    # the pace (wall minus ArduPilot's clock) of the frames on time in the 0.2 s before the
    # kill, and the kill in ArduPilot's clock on it (s)
    before = physics.at(killed - 0.2)
    pace = min(seen[i][0] - clock[i] for i in range(before, k))
    kill_clock = killed - pace
    stalled_ms = 1e3 * (kill_clock - clock[k - 1])  # ArduPilot behind its pace at the kill
    servos = next(i for i in range(k, len(seen)) if seen[i][1][3:6] == CENTRED)
    # after the kill no new command comes (one still queued is applied within a script
    # period or a stall; later than STALE_MS would fail the test below)
    settled = next(i for i in range(k, len(seen)) if clock[i] >= kill_clock + STALE_MS / 1e3)
    steady = seen[settled][1]
    motors = next(i for i in range(settled, len(seen)) if seen[i][1][0:3] != steady[0:3])
    # the physics' last change of the outputs before the release (of the motors or the
    # servos, whichever came first): the last write is at or after it (a command still
    # queued in the script at the kill is applied after the kill)
    released = min(motors, servos)
    last = next(i for i in range(released - 1, 0, -1) if seen[i - 1][1] != seen[i][1])
    servos_ms = 1e3 * (clock[servos] - kill_clock)
    motors_ms = 1e3 * (clock[motors] - kill_clock)
    last_ms = 1e3 * (clock[last] - kill_clock)
    changed = next(i for i in range(k - 1, 0, -1) if seen[i - 1][1] != seen[i][1])
    unchanged_ms = 1e3 * (kill_clock - clock[changed])
    window = (clock[motors] - clock[k - 1]) / max(seen[motors][0] - seen[k - 1][0], 1e-9)
    print(
        f"after the SIGKILL: motors back with ArduPilot at the physics in {motors_ms:.1f} ms "
        f"of ArduPilot's clock ({1e3 * (seen[motors][0] - killed):.1f} ms wall; PWM "
        f"{at_kill[0:3]} -> {seen[motors][1][0:3]}), servos centred in {servos_ms:.1f} ms "
        f"({1e3 * (seen[servos][0] - killed):.1f} ms wall); the outputs last changed "
        f"{last_ms:.1f} ms after the kill (unchanged for {unchanged_ms:.1f} ms at the kill); "
        f"ArduPilot's clock at {window:.2f}x the wall's from the kill to the release, "
        f"{stalled_ms:.1f} ms behind its pace at the kill"
    )
    script_period_ms, loop_ms, frame_ms = 5.3, 2.5, 1.0  # ~190 updates/s, 400 Hz, 1200 Hz
    slack_ms = 5.0  # a loaded 2-core machine
    assert last_ms <= STALE_MS  # nothing stale applied long after the companion died
    # released no later than the timeout after the last write, which was at the latest one
    # script period after the kill
    assert motors_ms <= TIMEOUT_MS + script_period_ms + loop_ms + frame_ms + slack_ms
    assert servos_ms <= TIMEOUT_MS + 2 * script_period_ms + loop_ms + frame_ms + slack_ms
    # held until the timeout: no sooner than TIMEOUT_MS after the last write (at or after the
    # last change seen; the write and the release each reach the physics within a loop)
    assert motors_ms - last_ms >= TIMEOUT_MS - loop_ms - frame_ms
    assert servos_ms - last_ms >= TIMEOUT_MS - loop_ms - frame_ms
    # the release came from the kill: the companion was still commanding within one
    # script period and a stall of the machine before it (else the motors would come back
    # sooner after the kill); counted from the frame served at the kill, since a command sent
    # while ArduCopter was stalled is written after that frame
    assert motors_ms + stalled_ms >= TIMEOUT_MS - KILL_GAP_MS
    texts = [t for at, t in flight["gcs"].texts if at >= killed]
    assert "ffb: companion silent, outputs released" in texts, texts
