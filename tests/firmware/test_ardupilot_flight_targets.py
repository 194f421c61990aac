"""Flights through the real ArduCopter 4.6.3 and the Lua route held to their targets, the
plant as ArduCopter's JSON physics (the flights of ``bench/bench_ardupilot_flight.py``).

The trainer's flight runs on one ArduCopter start (``--model JSON``, ``-I 7``, speedup 1, the
exported script and ``.parm`` of the trainer; :func:`tests.utils.arducopter.json_physics_rig`
arms it from a ground station on serial1, which also asks ATTITUDE at 50 Hz). The companion
(``--profile autopilot --output ardupilot_lua``, state from ArduCopter's EKF) runs on serial0
and writes its summary (``--json``); the flight leaves ``record.npz`` in its ``tmp_path``
(the plant's true attitude, rates and PWM per physics step, ArduCopter's ATTITUDE of the
ground link) beside the companion's output.

* the trainer's square waves, feedback only: overshoot at least 5 % on roll and pitch
  (the feedforward is what removes it), no failsafe.

The Ff/Fb flight (``--loop-delay-ms 6``; target at most 2 % on roll and pitch) is not in
the suite: no set-up was found in which every run met it. Flown first on the fresh start
(the feedback-only flight second), 41 runs, load 0.7-5.2, pace 0.99-1.00x:

* on the normal scheduler, 1 of 7 past 2 % (6.04 / 16.94 %, 126 of 2003 states dropped at
  load 5.2). The companion stepped its controller once per state it processed, so a
  dropped state (a deadline miss) left the controller a step behind the plant's clock and
  stretched the feedforward's transient; the bundled trainer in lockstep with states lost
  (``ffb demo --lockstep --link-delay-ms 6 --link-loss 0,P``, five seeds) went up to
  3.56 / 4.78 % at 3 % lost and 11.31 % at 6 % (0.26 / 0.25 % with none). The companion
  now catches the skipped periods up (``Loop._catch_up``): on the normal scheduler 1 of 10
  runs went past 2 % (2.19 % roll; the others 0.27-1.98 % roll, 0.26-1.92 % pitch, load
  0.5-1.2), the route's pick of commands below being what is left;
* with the companion under ``--realtime-priority 20`` (SCHED_FIFO: 0-4 deadline misses per
  flight), 2 of 30 past 2 %: roll 6.54 % and 2.05 %, the other 28 at 0.28-2.00 % roll and
  0.10-1.81 % pitch. The 9 flights with a figure above 1.6 % each peaked 0.23-0.26 s after
  a step (the 7 s roll step, 25 to -25 mrad, in 7 of them, both failures among them), the
  truth too (1.5-3.8 mrad further than in the runs near 0 %). The script applies the
  newest command at each of its updates (about 190 a second against the companion's 250):
  in the 120 ms after the 7 s step 21-26 of the 30 commands reached the outputs, each held
  2.5-10 ms, a different choice each run, so the feedforward's torque pulse differs from
  run to run (``--rate-hz 200``: 3.65 % roll in one of four runs);
* the feedback-only flight, second, stayed at 7.94-28.84 % roll and 6.35-16.43 % pitch
  (all 41);
* a script writing every command in order (all reached the outputs, 0.998-1.000 per
  accepted, at about 0.7 ms more median lag) did not change that: under SCHED_FIFO 2 of
  18 flights past 2 % (0.15-2.73 % roll, 0.05-1.75 % pitch) against 1 of 14 for the
  newest-per-update script flown interleaved (0.12-2.20 / 0.06-2.11 %), and with
  ``--rate-hz 200`` 1 of 15 (0.27-1.31 % roll, 0.08-2.25 % pitch), load 2.3-6.8.

Flown second (after this flight on the same start) the Ff/Fb flight had gone past 2 % in
4 of 17 runs: it then started where the feedback-only flight left the trainer (about
-28 / -48 mrad roll / pitch, the waves' last levels: the trainer has no restoring torque
and the outputs stop at 0 V), later in ArduCopter's time, where the EKF's attitude is
further off the truth (0.4-3.8 mrad in the first flight, 2.1-5.4 mrad in the second,
growing with ArduCopter's time since boot), and across the EKF's switch to GPS (40.9 s of
ArduCopter's clock). ``bench/bench_ardupilot_flight.py --flight trainer-ffb
--loop-delay-ms 6`` flies it (docs/autopilot.md gives the measured runs).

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
    M,
    fly_companion,
    json_physics_rig,
)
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
#: ArduCopter's SIM_SPEEDUP while the physics paces it to real time (``physics_pace`` of
#: :func:`tests.utils.arducopter.json_physics_rig`): above 1, so that it never sleeps itself.
PHYSICS_PACE = 4.0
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
    pace = physics.pace(t0, t1)
    load = os.getloadavg()[0]
    missed, steps = s["loop"]["deadline_misses"], s["loop"]["steps"]
    over = {
        k: v["overshoot_pct"] for k, v in s["channels"].items() if v["overshoot_pct"] is not None
    }
    stalls = physics.stalls_between(t0, t1)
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
        "overshoot " + ", ".join(f"{k} {v:.2f} %" for k, v in over.items()) + "; "
        f"plant {s['duration_s']:.1f} s in {t1 - t0:.1f} s wall, ArduCopter's pace {pace:.2f}x, "
        f"load {load:.1f}; failsafe {s['failsafe_events']}; saturated steps "
        f"{s['actuators']['saturated_steps']}; deadline misses {missed} of "
        f"{steps}; plant restarts {s['plant_restarts']}; ended {s['ended']}; ArduCopter's "
        f"frames more than {STALL_NOTE_S * 1e3:g} ms apart {len(stalls)} times, longest "
        f"{max(stalls, default=0.0) * 1e3:.1f} ms; at the companion's start true roll / "
        f"pitch {start[2] * 1e3:.2f} / {start[3] * 1e3:.2f} mrad, rates {start[4] * 1e3:.2f} / "
        f"{start[5] * 1e3:.2f} mrad/s, PWM {start[6:10].tolist()}; command age per second mean "
        f"{min(age_mean):.1f}-{max(age_mean):.1f} ms, largest {max(age_max):.0f} ms"
    )
    if not pace >= MIN_PACE:
        pytest.skip(f"machine overloaded, ArduCopter below {MIN_PACE}x of real time: {figures}")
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
