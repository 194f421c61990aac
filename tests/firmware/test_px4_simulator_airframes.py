"""The exported PX4 airframes on the real PX4 SITL, each flying the plant as its simulator.

Per vehicle one PX4 start (instance 1) with the airframe ``ffb export px4-airframe`` writes
added to a copy of PX4's ``etc/``: every parameter it sets exists and holds its value, the
simulated outputs carry the functions of the vehicle file's map, control allocation runs
the airframe's geometry; the hinged trainer's estimator converges on its fixed point and
it stays armed past PX4's pre-take-off auto-disarm time.
"""

from __future__ import annotations

import re
import time

import pytest

from companion.px4_airframe import AUTOSTART, airframe_name, airframe_params, render_airframe
from sitl_plant.plant import PlantConfig
from tests.firmware.px4_rig import Px4Rig
from tests.utils.firmware import needs_px4
from vehicle_defs import bundled

pytestmark = needs_px4

EXPECTED_ALLOCATION = {
    "trirotor": ("MC Tilt", 6),
    "quadrotor": ("Multirotor", 4),
}


def _shown(text: str) -> dict[str, float]:
    """``param show`` lines ``x   NAME [a,b] : VALUE`` as {NAME: VALUE}."""
    return {
        m.group(1): float(m.group(2))
        for m in re.finditer(r"^\S*\s+(\w+) \[\d+,\d+\] : (\S+)$", text, re.M)
    }


@pytest.fixture(scope="module", params=["trirotor", "quadrotor"])
def booted(request):
    family = request.param
    vehicle = bundled(family)
    rig = Px4Rig(
        PlantConfig(vehicle=family),
        autostart=AUTOSTART[family],
        airframes={airframe_name(vehicle): render_airframe(vehicle)},
    )
    rig.start()
    try:
        assert rig.px4.wait_for_log("Startup script returned successfully", 40), rig.px4.log()[
            -3000:
        ]
        yield family, vehicle, rig
    finally:
        rig.stop()


def test_every_airframe_parameter_exists_and_holds_its_value(booted) -> None:
    family, vehicle, rig = booted
    params = airframe_params(vehicle)
    log = rig.px4.log()
    missing = [p.name for p in params if f"Parameter {p.name} not found" in log]
    assert missing == [], f"{family}: PX4 does not know {missing}"
    assert f"SYS_AUTOSTART: curr: 0 -> new: {AUTOSTART[family]}" in log
    shown: dict[str, float] = {}
    for prefix in sorted({p.name.split("_")[0] + "_" for p in params}):
        shown.update(_shown(rig.px4.shell("param", "show", prefix + "*")))
    wrong = {
        p.name: (p.value, shown.get(p.name))
        for p in params
        if shown.get(p.name) is None
        or abs(shown[p.name] - float(p.value)) > 1e-4 * max(1.0, abs(float(p.value)))
    }
    assert wrong == {}, f"{family}: (set, shown) {wrong}"
    print(f"\n{family}: {len(params)} airframe parameters, all present with their values")


def test_px4_reports_the_output_functions_and_the_allocation_of_the_airframe(booted) -> None:
    family, vehicle, rig = booted
    status = rig.px4.shell("pwm_out_sim", "status")
    funcs = {int(c): int(f) for c, f in re.findall(r"Channel\s+(\d+): func:\s+(\d+)", status)}
    expected = {
        o.channel - 1: (100 if o.px4_group == "motor" else 200) + o.px4_index
        for o in vehicle.outputs
    }
    assert {c: funcs.get(c) for c in expected} == expected, status
    assert all(f == 0 for c, f in funcs.items() if c not in expected)
    alloc = rig.px4.shell("control_allocator", "status")
    source, count = EXPECTED_ALLOCATION[family]
    assert f"Effectiveness Source: {source}" in alloc, alloc
    assert f"Configured actuators: {count}" in alloc, alloc


def test_the_estimator_converges_and_px4_arms_the_vehicle(booted) -> None:
    family, vehicle, rig = booted
    lpn = None
    end = time.monotonic() + 30
    while lpn is None and time.monotonic() < end:
        lpn = rig.recv(["LOCAL_POSITION_NED"], 1.0)
    assert lpn is not None, f"{family}: no valid local position\n{rig.px4.log()[-2000:]}"
    ack = rig.arm()
    assert ack is not None and ack.result == 0, (
        f"{family}: arming refused {ack}\n{rig.px4.log()[-2000:]}"
    )
    assert rig.armed()
    if family == "quadrotor":  # hinged: no auto-disarm before a take-off that never comes
        time.sleep(11.0)  # COM_DISARM_PRFLT's default is 10 s
        assert rig.armed(), f"the trainer was disarmed\n{rig.px4.log()[-2000:]}"
        print("\nquadrotor trainer still armed 11 s after arming (COM_DISARM_PRFLT -1)")
    rig.command(400, 0.0)
