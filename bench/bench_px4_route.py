"""The PX4 Zenoh route's latency through the real PX4: command published -> output at the plant.

Prints numbers; asserts nothing. Needs ``FFB_FIRMWARE_DIR`` (the folder holding
``px4-sitl/``). Usage::

    FFB_FIRMWARE_DIR=... python bench/bench_px4_route.py [--seconds 10] [--speed 1 2]
        [--flights 1 2 4]

The plant serves PX4 as its simulator (simulator_mavlink, lockstep, the hinged trainer
with the airframe of ``ffb export px4-airframe --vehicle quadrotor``; instance 4); a
ground station arms PX4 and switches it to OFFBOARD. The route's own link
(:class:`companion.runtime.px4_zenoh.Px4ZenohLink`, the companion's code path: the
router, CDR, declared publishers) publishes ActuatorMotors at 250 Hz, all four rotors at
one value that changes every command (10 values 0.04 apart: a command is recognised
among the last 10, 40 ms). Printed per ``--speed`` (the plant's pace, plant s per wall s):

* commands seen at the plant per command published;
* the latency from ``publish`` to the first HIL_ACTUATOR_CONTROLS that carries the
  command (PX4's bridge, its clock, its output module, simulator_mavlink): p50/p99/max,
  in wall ms, and in PX4's clock (plant steps of 4 ms between publish and arrival).

``--flights``: the trainer's Ff/Fb square waves (8 s, ``ffb companion --output px4_zenoh``)
at each pace asked, with the pace reached (PX4's clock per wall s in OFFBOARD: PX4
answers a step only when the companion's ActuatorMotors arrive, on wall time), the
overshoot, the failsafe count and the deadline misses; then a table and the fastest
pace up to which every flight's figures are those of the slowest within :data:`SAME_PCT`. Usage for the
paces 1, 2, 4 alone: ``--speed --flights 1 2 4``.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests" / "firmware"))
os.environ.setdefault("PYTHONPATH", str(ROOT))

from companion.runtime.config import LinkConfig  # noqa: E402
from companion.runtime.px4_zenoh import Px4ZenohLink, Px4ZenohOptions  # noqa: E402
from sitl_plant.backends import px4_simulator  # noqa: E402
from tests.utils.firmware import px4_dir  # noqa: E402
from vehicle_defs import bundled  # noqa: E402

INSTANCE, PORT = 4, 17464
#: PX4's output equals the command within 15 us of 1000 us (0.015), measured: 10 values
#: 0.04 apart are told apart; a command is recognised among the last 10 (40 ms at 250 Hz).
VALUES = 10
STEP = 0.04


def _value(k: int) -> float:
    return -0.2 + STEP * (k % VALUES)


def measure(speed: float, seconds: float) -> None:
    from px4_flight import Px4Flight

    seen: list[tuple[float, float]] = []  # wall time, rotor-1 control of each answer
    orig = px4_simulator._Session.answer

    def answer(self, msg):  # the plant's receive path, timed
        orig(self, msg)
        seen.append((time.monotonic(), float(self.setpoints[0])))

    px4_simulator._Session.answer = answer  # type: ignore[method-assign]
    flight = Px4Flight("quadrotor", instance=INSTANCE, zenoh_port=PORT, speed=speed)
    link = Px4ZenohLink(
        LinkConfig(connection="", profile="autopilot", output="px4_zenoh"),
        Px4ZenohOptions(router=flight.endpoint, outputs=bundled("quadrotor").outputs),
    )
    try:
        flight.start()
        link.open()
        flight.rig.px4.zenoh_restart(best_effort=True)
        end = time.monotonic() + 60
        while link.keys is None and time.monotonic() < end:
            link.poll(0.1)
        flight.wait_position()
        assert flight.rig.arm() is not None
        published: list[tuple[float, int]] = []
        k = 0
        t_off = None
        next_t = time.monotonic()
        stop_at = None
        while stop_at is None or time.monotonic() < stop_at:
            link.poll(max(0.0, next_t - time.monotonic()))
            if time.monotonic() < next_t:
                continue
            next_t += 0.004
            before = link.actuator_samples
            link.send_actuators(np.full(4, _value(k)), 0)
            if link.actuator_samples > before:
                published.append((time.monotonic(), k))
                k += 1
                if stop_at is None:
                    stop_at = time.monotonic() + seconds
            elif t_off is None and link.ocm_samples > 50:
                t_off = time.monotonic()
                flight.rig.command(176, 1.0, 6.0)  # OFFBOARD, once the stream flows
            elif t_off is not None and time.monotonic() - t_off > 2.0:
                t_off = time.monotonic()
                flight.rig.command(176, 1.0, 6.0)
        # match: each answer's value to the newest command with that value published before it
        lat_ms: list[float] = []
        hit = set()
        j = 0
        for t_seen, v in seen:
            while j < len(published) and published[j][0] <= t_seen:
                j += 1
            for t_pub, kk in reversed(published[max(0, j - VALUES) : j]):
                if abs(_value(kk) - v) < STEP / 2:
                    if kk not in hit:
                        hit.add(kk)
                        lat_ms.append((t_seen - t_pub) * 1e3)
                    break
        lat = np.array(lat_ms)
        print(
            f"speed {speed:g}: {len(published)} ActuatorMotors published in {seconds:g} s, "
            f"{len(hit)} seen at the plant ({len(hit) / max(1, len(published)):.2f}); latency "
            + (
                f"p50 {np.percentile(lat, 50):.1f} ms, p99 {np.percentile(lat, 99):.1f} ms, "
                f"max {lat.max():.1f} ms"
                if lat.size
                else "-"
            )
            + f"; load {os.getloadavg()[0]:.1f}"
        )
    finally:
        px4_simulator._Session.answer = orig  # type: ignore[method-assign]
        link.close()
        flight.stop()


#: A pace's flight gives "the same figures" as pace 1's when each overshoot (roll, pitch)
#: is within this many percentage points of pace 1's, it has no more companion failsafe
#: entries and it flew the whole run.
SAME_PCT = 0.5
FLIGHT_S = 8.0


def fly(speed: float) -> dict[str, float]:
    """The trainer's Ff/Fb square waves (``FLIGHT_S``) at the plant pace ``speed`` asked;
    the figures and the pace reached (PX4's clock, i.e. the plant's steps, per wall s
    from the switch to OFFBOARD until PX4's clock passed the run's plant time)."""
    from px4_flight import Px4Flight

    flight = Px4Flight("quadrotor", instance=INSTANCE, zenoh_port=PORT, speed=speed)
    try:
        flight.start()
        flight.serve_router()
        flight.start_companion("--duration", str(FLIGHT_S))
        flight.wait_position()
        t_off = flight.arm_and_offboard()
        flight.wait_companion(120)
        t_end = time.monotonic()
        s = flight.summary()
        steps = [(t, t_us) for t, t_us, _pose, _sp in list(flight.rig.truth) if t_off <= t <= t_end]
        w0, us0 = steps[0]
        # the flight itself: until PX4's clock passed the run's plant time (or the end)
        w1, us1 = next(((t, us) for t, us in steps if us >= us0 + s["duration_s"] * 1e6), steps[-1])
        ch = s["channels"]
        fig = {
            "asked": speed,
            "reached": (us1 - us0) / 1e6 / (w1 - w0),
            "roll": ch["roll"]["overshoot_pct"],
            "pitch": ch["pitch"]["overshoot_pct"],
            "failsafe": s["failsafe_events"],
            "plant_s": s["duration_s"],
            "misses": s["loop"]["deadline_misses"],
            "steps": s["loop"]["steps"],
            "load": os.getloadavg()[0],
        }
        print(
            f"flight at pace {speed:g}: reached {fig['reached']:.2f} (plant s per wall s), Ff/Fb "
            f"overshoot roll {fig['roll']:.2f} % pitch {fig['pitch']:.2f} %, failsafe "
            f"{fig['failsafe']}, plant {fig['plant_s']:.1f} s, deadline misses {fig['misses']} "
            f"of {fig['steps']}; load {fig['load']:.1f}",
            flush=True,
        )
        return fig
    finally:
        flight.stop()


def same_figures(fig: dict[str, float], ref: dict[str, float]) -> bool:
    """Whether ``fig`` gives the same figures as ``ref`` (see :data:`SAME_PCT`)."""
    return (
        abs(fig["roll"] - ref["roll"]) <= SAME_PCT
        and abs(fig["pitch"] - ref["pitch"]) <= SAME_PCT
        and fig["failsafe"] <= ref["failsafe"]
        and fig["plant_s"] >= FLIGHT_S - 0.1
    )


def report(figs: list[dict[str, float]]) -> None:
    """The table of the flights (slowest pace first) and the verdict against the first:
    the fastest pace asked up to which no flight's figures differed from it."""
    ref = figs[0]
    print(
        f"\n| pace asked | pace reached | roll / pitch overshoot | failsafe | plant s | "
        f"same as pace {ref['asked']:g} (+-{SAME_PCT} pt, no more failsafe) | load |"
    )
    print("|---|---|---|---|---|---|---|")
    fastest = None  # the fastest pace up to which every flight gave the same figures
    differs = False
    for fig in figs:
        same = same_figures(fig, ref)
        differs = differs or not same
        if not differs:
            fastest = fig
        print(
            f"| {fig['asked']:g} | {fig['reached']:.2f} | {fig['roll']:.2f} / {fig['pitch']:.2f} % "
            f"| {fig['failsafe']} | {fig['plant_s']:.1f} | {'yes' if same else 'no'} "
            f"| {fig['load']:.1f} |"
        )
    assert fastest is not None
    print(
        f"\nfastest pace with the same figures (it and every slower one): asked "
        f"{fastest['asked']:g}, reached {fastest['reached']:.2f} plant s per wall s"
    )


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--seconds", type=float, default=10.0, help="wall s of commands per pace")
    p.add_argument("--speed", type=float, nargs="*", default=[1.0], help="plant paces to measure")
    p.add_argument("--flights", type=float, nargs="*", default=[], help="paces to fly the trainer")
    args = p.parse_args()
    if px4_dir() is None:
        print("set FFB_FIRMWARE_DIR to the folder holding px4-sitl/")
        return
    for speed in args.speed:
        measure(speed, args.seconds)
    figs = [fly(speed) for speed in sorted(args.flights)]
    if figs:
        report(figs)


if __name__ == "__main__":
    main()
