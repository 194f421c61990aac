"""Flights through the real ArduCopter SITL and the Lua route, the plant as its JSON physics.

Prints the companion's summary (overshoot, rms and max error, model match, failsafe
events, deadline misses); asserts nothing. Needs ``FFB_FIRMWARE_DIR``. Usage::

    FFB_FIRMWARE_DIR=... python bench/bench_ardupilot_flight.py [--flight trainer-ffb] [--seconds 8]

* ``trainer-ffb`` / ``trainer-fb``: the trainer's square waves, combined or feedback only;
* ``helix``: the tri-rotor's helix from the ground, once ArduCopter sends LOCAL_POSITION_NED.

ArduCopter 4.6.3 ``--model JSON -I 2`` (speedup 1) on ``ffb-sitl``'s JSON physics in
this process, with ``ffb export ardupilot-lua``'s script and ``.parm``, armed by a
ground station on serial1; the companion (``--profile autopilot --output
ardupilot_lua``) on serial0 takes its state from ArduCopter's EKF.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from sitl_plant.backends.ardupilot_json import JsonPhysics  # noqa: E402
from sitl_plant.plant import PlantConfig  # noqa: E402
from sitl_plant.sensors import SensorConfig  # noqa: E402
from tests.utils.arducopter import JSON_HOME, json_physics_rig  # noqa: E402
from tests.utils.firmware import arducopter_dir  # noqa: E402

FLIGHTS = {
    "trainer-ffb": ("quadrotor", ["--mode", "ffb"]),
    "trainer-fb": ("quadrotor", ["--mode", "fb"]),
    "helix": ("trirotor", ["--trajectory", "helix", "--takeoff", "4"]),
}


def fly(flight: str, seconds: float, params: list[str]) -> None:
    vehicle, options = FLIGHTS[flight]
    tmp = Path(tempfile.mkdtemp(prefix="bench_ardupilot_flight_"))
    physics = JsonPhysics(PlantConfig(vehicle=vehicle), SensorConfig(home=JSON_HOME))
    extra = tmp / "extra.parm"
    extra.write_text("".join(f"{p.replace('=', ' ')}\n" for p in params))
    t0 = time.monotonic()
    with json_physics_rig(
        tmp, physics, vehicle, need_position=vehicle == "trirotor", defaults=[extra]
    ) as gcs:
        print(f"ArduCopter armed and ready after {time.monotonic() - t0:.1f} s")
        cmd = [
            sys.executable, "-m", "companion.cli", "companion",
            "--profile", "autopilot", "--output", "ardupilot_lua", "--vehicle", vehicle,
            "--mavlink", "udpin:127.0.0.1:14752", "--duration", f"{seconds:g}", "--no-telemetry",
            *options,
        ]  # fmt: skip
        flew_from = time.monotonic()
        out, err = tmp / "companion.out", tmp / "companion.err"
        with out.open("w") as fo, err.open("w") as fe:
            proc = subprocess.Popen(cmd, cwd=ROOT, stdout=fo, stderr=fe, text=True)
            try:  # the ground link keeps receiving (the script's reports) while it flies
                gcs.pump(seconds + 120.0, lambda: proc.poll() is not None)
            finally:
                if proc.poll() is None:
                    proc.kill()
                proc.wait(10)
        print(out.read_text())
        for line in err.read_text().splitlines():
            if "WARNING" in line or "ERROR" in line:
                print(line)
        print("ArduCopter says:", [t for _, t in gcs.texts[-6:]])
        print_script_reports(gcs, flew_from)
    print(physics.counters)
    print(f"load average (1, 5, 15 min) at the end: {os.getloadavg()}")


def print_script_reports(gcs, since: float) -> None:
    """The script's per-second reports during the flight: update rate, and the age of the
    commands it wrote (ffb_lagm mean, ffb_lagx largest; ms of ArduPilot's clock)."""
    named: dict[str, list[float]] = {}
    for t, m in gcs.seen.get("NAMED_VALUE_FLOAT", []):
        if t >= since:
            named.setdefault(m.name, []).append(float(m.value))
    upd = named.get("ffb_upd", [])
    rates = [b - a for a, b in zip(upd, upd[1:])]
    print(f"script updates per report (1 s of ArduPilot's clock): {rates}")
    lagm, lagx = named.get("ffb_lagm", []), named.get("ffb_lagx", [])
    if lagm:
        print(
            "age of the written commands (state time_boot_ms to the write), ms of ArduPilot's "
            f"clock: per-second means {[round(v, 1) for v in lagm]}, largest {max(lagx):.0f} "
            f"(per second {[round(v) for v in lagx]})"
        )


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--flight", choices=tuple(FLIGHTS), default="trainer-ffb")
    p.add_argument("--seconds", type=float, default=8.0, help="flight length, plant s")
    p.add_argument(
        "--param", action="append", default=[], help="NAME=VALUE, an ArduPilot parameter more"
    )
    args = p.parse_args()
    if arducopter_dir() is None:
        print("set FFB_FIRMWARE_DIR to the folder holding arducopter-sitl/")
        return
    fly(args.flight, args.seconds, args.param)


if __name__ == "__main__":
    main()
