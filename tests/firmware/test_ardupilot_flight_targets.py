"""Flights through the real ArduCopter 4.6.3 and the Lua route held to their targets, the
plant as ArduCopter's JSON physics (the flights of ``bench/bench_ardupilot_flight.py``).

The trainer's flights run on one ArduCopter start (``--model JSON``, ``-I 7``, the exported
script and ``.parm`` of the trainer; :func:`tests.utils.arducopter.json_physics_rig` arms
it from a ground station on serial1, which also asks ATTITUDE at 50 Hz). Once armed, the
physics paces ArduCopter to real time (``physics_pace``: ArduCopter at SIM_SPEEDUP
:data:`PHYSICS_PACE`, each reply at its step's wall time), instead of ArduCopter's own pace,
which at speedup 1 runs in bursts (1000-1400 gaps over 5 ms between frames in an 8 s
flight, the longest 9-16 ms) and made the command age at the physics differ from run to
run. The companion (``--profile autopilot --output ardupilot_lua``, state from
ArduCopter's EKF) runs on serial0 and writes its summary (``--json``); each flight leaves
``record.npz`` in its ``tmp_path`` (the plant's true attitude, rates and PWM per physics
step, ArduCopter's ATTITUDE of the ground link) beside the companion's output. In order:

* the trainer's square waves, Ff/Fb with the feedback's nominal output matched to the
  route's delay (``--loop-delay-ms 6``), on the fresh start: overshoot at most 2 % on roll
  and pitch, no failsafe. Paced by the physics: 0.12-1.26 % in 14 flights (docs/autopilot.md,
  "Paced by the physics"); paced by ArduCopter it went past 2 % in about one in ten.
  Flown second, after a feedback-only flight, it started where that flight left the
  trainer (the waves' last levels: no restoring torque) with ArduCopter's estimate further
  off the truth (2.1-5.4 mrad against 0.4-3.8 mrad): 4 of 17 past 2 % then, so it is first;
* the same square waves, feedback only: overshoot at least 5 % on roll and pitch (the
  feedforward is what removes it), no failsafe.

ArduCopter and the physics run in lockstep: on an overloaded machine ArduCopter's clock
falls behind the wall clock and the companion's wall-time loop then sees a slowed
vehicle; below :data:`MIN_PACE` of real time over the flight the test is skipped
with the measured figures, never passed.
"""

from __future__ import annotations

import os
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from sitl_plant.backends.ardupilot_json import JsonPhysics
from sitl_plant.plant import PlantConfig
from sitl_plant.sensors import SensorConfig
from tests.utils.arducopter import (
    JSON_HOME,
    PHYSICS_PACE,
    CompanionFlight,
    M,
    fly_companion,
    json_physics_rig,
)
from tests.utils.collector import GcPauses
from tests.utils.firmware import needs_arducopter

pytestmark = [needs_arducopter, pytest.mark.timeout(300)]

#: ArduCopter's ``-I`` (physics on 127.0.0.1:9072) and its serial0 / serial1 ports: apart
#: from the other ArduCopter tests' instance 2 (14752 / 14753), so that a second ArduCopter
#: on the machine cannot talk to this test's companion.
INSTANCE, COMPANION_PORT, GCS_PORT = 7, 14772, 14773
#: ArduCopter's clock over real time (physics s per wall s while the companion ran) below
#: which the machine is taken as overloaded and the flight's figures as not a real-time flight's.
MIN_PACE = 0.5
#: Feedback-only overshoot, at least, % (roll and pitch).
FB_MIN_PCT = 5.0
#: Ff/Fb overshoot, at most, % (roll and pitch), and the loop delay its nominal output is
#: matched to (``--loop-delay-ms``), ms.
FFB_MAX_PCT, LOOP_DELAY_MS = 2.0, 6.0
#: Plant seconds of the trainer flight (roll steps at 1 and 7 s, pitch at 1 and 5 s).
TRAINER_S = 8.0
#: Wall time between two of ArduCopter's physics frames above which the gap is kept, s
#: (lockstep: ArduCopter's clock stands still in it; at speedup 1 it paces itself in bursts,
#: measured 1000-1400 gaps over 5 ms in an 8 s flight, the longest 9-16 ms).
STALL_NOTE_S = 0.005


class PacedPhysics(JsonPhysics):
    """The JSON physics, keeping (monotonic wall time s, physics time s) every 12th step,
    every gap between two steps longer than :data:`STALL_NOTE_S` as (monotonic s
    before, monotonic s after, physics time s), and every step's truth in :attr:`truth`
    (monotonic s, physics time s, true roll, pitch rad, roll rate, pitch rate rad/s in
    body FLU / earth NWU, and the four PWM values of the step, us)."""

    def __post_init__(self) -> None:
        super().__post_init__()
        self.clock: list[tuple[float, float]] = []
        self.truth: list[tuple[float, ...]] = []
        self.stalls: list[tuple[float, float, float]] = []
        self._last_wall: float | None = None

    def handle(self, data: bytes) -> bytes | None:
        now = time.monotonic()
        if self._last_wall is not None and now - self._last_wall > STALL_NOTE_S:
            self.stalls.append((self._last_wall, now, self.time_s))
        self._last_wall = now
        steps = self.counters.steps
        reply = super().handle(data)
        if self.counters.steps != steps and self.plant is not None:
            y = self.plant.observe()
            self.truth.append((now, self.time_s, y[0], y[1], y[3], y[4], *self.last_pwm[:4]))
        if self.counters.steps % 12 == 0:
            self.clock.append((time.monotonic(), self.time_s))
        return reply

    def pace(self, t0: float, t1: float) -> float:
        """Physics s per wall s between monotonic times ``t0`` and ``t1`` (nan without samples)."""
        s = [c for c in self.clock if t0 <= c[0] <= t1]
        if len(s) < 2 or s[-1][0] <= s[0][0]:
            return float("nan")
        return (s[-1][1] - s[0][1]) / (s[-1][0] - s[0][0])

    def stalls_between(self, t0: float, t1: float) -> list[float]:
        """The kept gaps (s) that overlap monotonic times ``t0`` to ``t1``."""
        return [b - a for a, b, _ in self.stalls if t0 <= b and a <= t1]


@pytest.fixture(scope="class")
def trainer(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[PacedPhysics, Any]]:
    """The trainer's ArduCopter, started and armed once for :class:`TestTrainer`'s flights
    (stopped after them)."""
    physics = PacedPhysics(PlantConfig(vehicle="quadrotor"), SensorConfig(home=JSON_HOME))
    tmp = tmp_path_factory.mktemp("trainer_rig")
    with json_physics_rig(
        tmp, physics, "quadrotor", COMPANION_PORT, GCS_PORT, INSTANCE, physics_pace=PHYSICS_PACE
    ) as gcs:
        # ArduCopter's estimate on the ground link too, kept beside the truth (record.npz)
        gcs.set_interval(M.MAVLINK_MSG_ID_ATTITUDE, 50.0)
        yield physics, gcs


def flight_figures(
    physics: PacedPhysics, flight: CompanionFlight, collections: GcPauses | None
) -> tuple[str, float]:
    """What every flight here reports of itself, as one line: plant time in wall time,
    ArduCopter's pace, load, failsafe, saturated steps, deadline misses, plant restarts, how
    it ended, ArduCopter's stalls, this process's garbage collections in the flight (the
    rig's ``collections``: they stop the physics' thread); and the pace (physics s per wall
    s)."""
    s, t0, t1 = flight.summary, flight.t0, flight.t1
    pace = physics.pace(t0, t1)
    stalls = physics.stalls_between(t0, t1)
    collected = collections.overlapping(t0, t1) if collections is not None else []
    gc_longest_ms = 1e3 * max((b - a for a, b, _, _ in collected), default=0.0)
    line = (
        f"plant {s['duration_s']:.1f} s in {t1 - t0:.1f} s wall, ArduCopter's pace {pace:.2f}x, "
        f"load {os.getloadavg()[0]:.1f}; failsafe {s['failsafe_events']}; saturated steps "
        f"{s['actuators']['saturated_steps']}; deadline misses {s['loop']['deadline_misses']} "
        f"of {s['loop']['steps']}; plant restarts {s['plant_restarts']}; ended {s['ended']}; "
        f"ArduCopter's frames more than {STALL_NOTE_S * 1e3:g} ms apart {len(stalls)} times, "
        f"longest {max(stalls, default=0.0) * 1e3:.1f} ms; garbage collections {len(collected)}, "
        f"longest {gc_longest_ms:.1f} ms"
    )
    return line, pace


def skip_when_overloaded(pace: float, figures: str) -> None:
    """Skip (never pass) a flight whose ArduCopter ran below :data:`MIN_PACE` of real time."""
    if not pace >= MIN_PACE:
        pytest.skip(f"machine overloaded, ArduCopter below {MIN_PACE}x of real time: {figures}")


def fly(
    tmp: Path,
    physics: PacedPhysics,
    gcs: Any,
    vehicle: str,
    seconds: float,
    *options: str,
) -> tuple[dict[str, Any], str]:
    """One flight on an armed ArduCopter: the companion flown for ``seconds`` of plant time
    with ``options``; its summary and the figures line. Skips when the pace was below
    :data:`MIN_PACE`."""
    flight = fly_companion(tmp, gcs, COMPANION_PORT, vehicle, seconds, *options)
    s, t0, t1 = flight.summary, flight.t0, flight.t1
    common, pace = flight_figures(physics, flight, gcs.collections)
    over = {
        k: v["overshoot_pct"] for k, v in s["channels"].items() if v["overshoot_pct"] is not None
    }
    record = np.array([r for r in physics.truth if t0 <= r[0] <= t1])
    attitude = np.array(
        [(t, m.time_boot_ms * 1e-3, m.roll, -m.pitch, m.rollspeed, -m.pitchspeed)
         for t, m in gcs.seen.get("ATTITUDE", []) if t0 <= t <= t1]
    )  # fmt: skip
    np.savez(tmp / "record.npz", truth=record, attitude=attitude)
    named: dict[str, list[float]] = {}
    for t, m in gcs.seen.get("NAMED_VALUE_FLOAT", []):
        if t0 <= t <= t1:
            named.setdefault(m.name, []).append(float(m.value))
    age_mean, age_max = named.get("ffb_lagm", [float("nan")]), named.get("ffb_lagx", [float("nan")])
    start = record[0] if len(record) else np.full(10, np.nan)
    figures = (
        "overshoot " + ", ".join(f"{k} {v:.2f} %" for k, v in over.items()) + f"; {common}; "
        f"at the companion's start true roll / "
        f"pitch {start[2] * 1e3:.2f} / {start[3] * 1e3:.2f} mrad, rates {start[4] * 1e3:.2f} / "
        f"{start[5] * 1e3:.2f} mrad/s, PWM {start[6:10].tolist()}; command age per second mean "
        f"{min(age_mean):.1f}-{max(age_mean):.1f} ms, largest {max(age_max):.0f} ms"
    )
    skip_when_overloaded(pace, figures)
    return s, figures


class TestTrainer:
    """The trainer's square waves on one ArduCopter start paced by the physics: Ff/Fb first
    (on the fresh start), then feedback only."""

    def test_trainer_ffb_through_arducopter_does_not_overshoot(
        self, tmp_path: Path, trainer: tuple[PacedPhysics, Any]
    ) -> None:
        physics, gcs = trainer
        s, figures = fly(
            tmp_path, physics, gcs, "quadrotor", TRAINER_S, "--loop-delay-ms", f"{LOOP_DELAY_MS:g}"
        )
        over = {k: s["channels"][k]["overshoot_pct"] for k in ("roll", "pitch")}
        print(f"\ntrainer Ff/Fb through ArduCopter: {figures}")
        assert s["duration_s"] >= TRAINER_S - 0.1, figures
        assert all(v is not None and v <= FFB_MAX_PCT for v in over.values()), (over, figures)
        assert s["failsafe_events"] == 0, figures

    def test_trainer_feedback_only_through_arducopter_overshoots(
        self, tmp_path: Path, trainer: tuple[PacedPhysics, Any]
    ) -> None:
        physics, gcs = trainer
        s, figures = fly(tmp_path, physics, gcs, "quadrotor", TRAINER_S, "--mode", "fb")
        over = {k: s["channels"][k]["overshoot_pct"] for k in ("roll", "pitch")}
        print(f"\ntrainer fb through ArduCopter: {figures}")
        assert s["duration_s"] >= TRAINER_S - 0.1, figures
        assert all(v is not None and v >= FB_MIN_PCT for v in over.values()), (over, figures)
        assert s["failsafe_events"] == 0, figures
