"""The tri-rotor flown through the real PX4: plant <-> PX4 (simulator_mavlink) <-> companion.

One PX4 start for the module (instance 2, the airframe ``ffb export px4-airframe --vehicle
trirotor`` writes), the plant as its simulator (lockstep, paced to real time), the
companion on the Zenoh route with the state from PX4's estimator (VehicleAttitude,
VehicleLocalPosition). A ground station arms PX4 and switches it to OFFBOARD once the
companion streams, as an operator would. The Zenoh router is the test's own (the companions
connect to it, ``--zenoh-router-connect``), as on a vehicle that runs a router beside the
companion: with the companion as the router, a SIGKILLed companion takes PX4's router with
it (measured: PX4 then stayed in OFFBOARD for the 4.2 s of its clock the test waited). In
order:

1. the helix, preceded by a 4 s climb from the ground (``--takeoff 4``): the vehicle starts
   on the ground at the home point and the helix 1 m up; the model match (the companion's
   measured state against the model's response to the same joined reference, from 2 s
   on) within 5 cm on x, y, z, no failsafe, no saturated step, PX4 in OFFBOARD throughout;
2. PX4 restarted under a running companion (the plant serves the new PX4 from the ground
   again): the companion sees it go and come back, and waits for arming again;
3. that companion flies (a 3 s climb, then hold 1 m up) and is SIGKILLed in the air: PX4
   leaves OFFBOARD (its VehicleStatus ``nav_state``) within ``COM_OF_LOSS_T`` + 0.5 s of
   PX4's clock after the last OffboardControlMode, and not before ``COM_OF_LOSS_T``; what
   the vehicle then did (modes, altitude) is reported;
4. a new companion beside PX4 in that failsafe streams nothing, so PX4 does not go back
   to OFFBOARD by itself.

Figures are printed (``-s``) for the record. PX4's clock is the plant's lockstep clock:
on a loaded machine it runs slower than the wall clock, so times are given in both.
"""

from __future__ import annotations

import math
import os
import signal
import time

import pytest
from px4_flight import (
    QUIET_LOAD,
    Px4Flight,
    longest_sim_stall,
    require_flown,
    stall_report,
)
from px4_zenoh_helpers import PX4_MAIN_OFFBOARD

from companion.runtime.px4_zenoh_session import NAV_STATE_OFFBOARD, nav_state_name
from tests.utils.firmware import needs_px4

pytestmark = [needs_px4, pytest.mark.timeout(420)]

#: PX4's offboard loss timeout (the airframe's COM_OF_LOSS_T), s of PX4 time.
COM_OF_LOSS_T = 1.0
#: Plant seconds the helix flight is asked for: 4 s climb + 6 s of helix.
HELIX_S = 10.0
#: Height (m) above which the SIGKILL counts as mid-flight.
AIRBORNE_M = 0.3
#: Wall time after the SIGKILL is sent in which the companion's last OffboardControlMode may
#: still arrive, s: the signal lands on a process that may be sending on the other core, and
#: a message already on its way crosses the router (seen 0.26 ms after it in CI).
KILL_IN_FLIGHT_S = 0.05
#: The least plant time a flight must have flown to count (2 s start-up + 4 s matched).
MIN_FLOWN_S = 6.0


@pytest.fixture(scope="module")
def flight():
    """PX4 + plant, the router served by the test (the companions connect to it: a killed
    companion does not take PX4's router away; see the SIGKILL test)."""
    with Px4Flight("trirotor") as f:
        f.serve_router()
        yield f


def test_helix_through_px4_matches_the_model(flight: Px4Flight) -> None:
    t0 = time.monotonic()
    flight.start_companion("--takeoff", "4", "--duration", str(HELIX_S))
    flight.wait_position()
    t_off = flight.arm_and_offboard()
    rc = flight.wait_companion(3 * HELIX_S + 60)
    t_end = time.monotonic()
    s = flight.summary()
    ch = s["channels"]
    match = {k: ch[k]["model_match_max"] for k in ("x", "y", "z")}
    modes = flight.modes_after(t_off)
    # PX4 in OFFBOARD from the switch until the companion ended (then it hands over to Hold)
    left = [m for m in modes if m[0] < t_end - 1.0 and (m[2] != PX4_MAIN_OFFBOARD or not m[1])]
    truth = list(flight.rig.truth)
    z_top = max(-pose[2] for _t, _us, pose, _sp in truth)
    stall = longest_sim_stall(truth, t_off, t_end)
    print(
        f"\nhelix through PX4: plant {s['duration_s']:.1f} s in {t_end - t_off:.1f} s wall "
        f"(test {t_end - t0:.1f} s); model match x {match['x']:.4f} y {match['y']:.4f} "
        f"z {match['z']:.4f} m; rms error x {ch['x']['rms_error']:.3f} y {ch['y']['rms_error']:.3f}"
        f" z {ch['z']['rms_error']:.3f} m; failsafe {s['failsafe_events']}; saturated steps "
        f"{s['actuators']['saturated_steps']}; deadline misses {s['loop']['deadline_misses']} of "
        f"{s['loop']['steps']}; top {z_top:.2f} m; ended {s['ended']} ({s.get('reason')}); "
        f"load {os.getloadavg()[0]:.1f}; longest simulation stall {stall * 1e3:.0f} ms"
    )
    report = stall_report(flight, t_off, t_end)
    print(report)
    assert rc == 0, flight.log()[-3000:]
    require_flown(s, t_end - t_off, MIN_FLOWN_S)
    assert all(v is not None and v <= 0.05 for v in match.values()), match
    assert s["actuators"]["saturated_steps"] == 0
    if s["failsafe_events"] and os.getloadavg()[0] > QUIET_LOAD:
        pytest.skip(
            f"{s['failsafe_events']} failsafe entries on a machine too loaded for a real-time "
            f"flight (load {os.getloadavg()[0]:.1f}): {report}"
        )
    assert s["failsafe_events"] == 0, report
    assert left == [], f"PX4 left OFFBOARD during the flight: {left[:3]}"
    assert z_top > 0.9, f"the vehicle climbed only to {z_top:.2f} m"


def test_px4_restart_the_companion_sees_it_go_and_come_back(flight: Px4Flight) -> None:
    """PX4 stopped and started again under a running companion (the plant serves the new
    PX4 from the ground again): the companion says PX4 left, finds it again and waits."""
    flight.start_companion("--takeoff", "3", "--trajectory", "hold", "--duration", "120")
    mark = flight.mark
    flight.stop_px4()
    flight.wait_log("PX4 left", 30, after=mark)
    t_left = time.monotonic()
    flight.start_px4_again()
    back = flight.log().rindex("PX4 left")
    flight.wait_log("PX4 heard on Zenoh", 60, after=back)
    flight.wait_log("PX4 route keys", 30, after=back)
    flight.wait_position()
    text = flight.log()[back:]
    assert flight.companion is not None and flight.companion.poll() is None, text[-2000:]
    assert "commands follow the trajectory" not in text  # waits: not armed
    lines = [ln for ln in text.splitlines() if "px4_zenoh" in ln and "route keys" not in ln]
    print(f"\ncompanion across a PX4 restart ({time.monotonic() - t_left:.1f} s):")
    print("\n".join(ln.split(": ", 1)[-1] for ln in lines[:6]))


def test_companion_sigkill_mid_flight_px4_leaves_offboard(flight: Px4Flight) -> None:
    """The companion of the restart test flies (a 3 s climb to 1 m, then hold) and is
    SIGKILLed in the air: no hand-over, PX4 must notice the lost offboard signal itself.

    Measured on PX4's clock: from the last OffboardControlMode that reached the router
    (its arrival mapped to PX4's clock through the plant's lockstep steps, exact to one
    4 ms step) to the ``nav_state_timestamp`` of PX4's first VehicleStatus whose
    ``nav_state`` is no longer OFFBOARD (PX4's own stamp of the switch)."""
    assert flight.companion is not None and flight.companion.poll() is None
    watch = flight.watch_offboard()
    try:
        t_off = flight.arm_and_offboard()
        end = time.monotonic() + 30.0  # mid-flight: in the air, climbing
        while time.monotonic() < end and -flight.rig.latest_truth()[2] < AIRBORNE_M:
            time.sleep(0.05)
        assert -flight.rig.latest_truth()[2] >= AIRBORNE_M, "the vehicle did not take off"
        assert flight.companion.poll() is None, flight.log()[-2000:]
        t_kill = flight.kill_companion(signal.SIGKILL)
        end = t_kill + 20.0
        left = None  # (arrival, VehicleStatus) of the first one not in OFFBOARD
        while time.monotonic() < end and left is None:
            left = next(
                (st for st in watch.status(t_kill) if st[1]["nav_state"] != NAV_STATE_OFFBOARD),
                None,
            )
            time.sleep(0.05)
        time.sleep(4.0)  # what the vehicle does next
        statuses = watch.status(t_off)
        t_ocm = watch.last_ocm_before(time.monotonic())
    finally:
        watch.close()
    seen: list[tuple[bool, int, int]] = []
    for _ht, armed, main, sub in flight.modes_after(t_kill):
        if not seen or seen[-1] != (armed, main, sub):
            seen.append((armed, main, sub))
    truth = list(flight.rig.truth)
    alt_kill = next((-p[2] for t, _us, p, _sp in truth if t >= t_kill), math.nan)
    alt_now = -truth[-1][2][2]
    px4_after = flight.px4_time_at(time.monotonic()) - flight.px4_time_at(t_kill)
    assert left is not None, (
        f"PX4 still in OFFBOARD 24 s after the SIGKILL (VehicleStatus): {seen}; "
        f"{len(statuses)} VehicleStatus since OFFBOARD; PX4's clock advanced {px4_after:.3f} s; "
        f"plant answers missed {flight.rig.server.counters.answers_missed}"
    )
    assert t_ocm is not None and t_ocm <= t_kill + KILL_IN_FLIGHT_S, (t_ocm, t_kill)
    t_left_status, status = left
    px4_ocm = flight.px4_time_at(t_ocm)
    px4_left = status["nav_state_timestamp"] / 1e6
    px4_dt = px4_left - px4_ocm
    # the VehicleStatus before it (still OFFBOARD): how finely PX4's samples bound the switch
    offboard_before = [
        st["timestamp"] / 1e6
        for ta, st in statuses
        if ta < t_left_status and st["nav_state"] == NAV_STATE_OFFBOARD
    ]
    gap = status["timestamp"] / 1e6 - offboard_before[-1] if offboard_before else math.nan
    print(
        f"\nSIGKILL {t_kill - t_off:.1f} s after OFFBOARD, {t_kill - t_ocm:.3f} s wall after the "
        f"last OffboardControlMode: PX4 left OFFBOARD for {nav_state_name(status['nav_state'])} "
        f"{px4_dt:.3f} s of PX4 time after that OffboardControlMode (its nav_state_timestamp "
        f"{px4_left:.3f} s; the sample {status['timestamp'] / 1e6 - px4_left:.3f} s later, "
        f"{gap:.3f} s after the last OFFBOARD one; {t_left_status - t_kill:.3f} s wall after the "
        f"kill); then (armed, main mode, sub mode) {seen}; altitude {alt_kill:.2f} m at the kill, "
        f"{alt_now:.2f} m 4 s after; plant: {flight.rig.server.plant.crash_reason or 'no crash'}; "
        f"load {os.getloadavg()[0]:.1f}"
    )
    # PX4 waits COM_OF_LOSS_T from the last OffboardControlMode (its clock) before it acts
    assert COM_OF_LOSS_T - 0.01 <= px4_dt <= COM_OF_LOSS_T + 0.5, px4_dt


def test_a_new_companion_does_not_pull_px4_out_of_its_failsafe(flight: Px4Flight) -> None:
    """After the SIGKILL PX4 is in its offboard-loss failsafe; a new companion must stream
    nothing, so PX4 does not go back to OFFBOARD by itself."""
    modes = flight.modes_after(time.monotonic() - 2.0)
    if not modes or not modes[-1][1]:
        pytest.skip(f"PX4 is not armed after its failsafe (last HEARTBEAT {modes[-1:]})")
    flight.start_companion("--trajectory", "hold", "--duration", "60")
    t0 = time.monotonic()
    flight.wait_log("PX4 in a failsafe", 15, after=flight.mark)
    time.sleep(3.0)
    later = flight.modes_after(t0)
    assert later and all(m[2] != PX4_MAIN_OFFBOARD for m in later), later
    print(f"\nnew companion beside PX4 in its failsafe: {len(later)} HEARTBEATs, none OFFBOARD")
