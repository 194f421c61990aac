"""A recorded run (MCAP) as a :class:`companion.runlog.RunLog`, for ``ffb plot``.

Samples are the plant times at which ``reference``, ``error`` and
``actuators`` were all recorded (the loop publishes the three at every step).
The measured output is ``y = r - e`` and the designed nominal response is
``y - model_match`` (both from the ``error`` topic), so they are in the same
channel order and units as the reference (m, rad; paper frames).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from companion.runlog import RunLog
from companion.telemetry.recorder import Recording, read_mcap


def _by_time(payloads: list[dict[str, Any]]) -> dict[float, dict[str, Any]]:
    return {float(p["t"]): p for p in payloads}


def _matrix(rows: list[list[Any]], name: str, width: int) -> np.ndarray:
    try:
        arr = np.array([[np.nan if v is None else v for v in row] for row in rows], dtype=float)
    except ValueError as exc:
        raise ValueError(f"recording: field {name!r} changes length during the run") from exc
    if arr.shape[1:] != (width,):
        raise ValueError(f"recording: field {name!r} has {arr.shape[1:]} values per sample, expected {width}")
    return arr


def choose_vehicle(recording: Recording, vehicle: str | None) -> str:
    """The vehicle to convert: ``vehicle`` if given, else the only one recorded."""
    vehicles = recording.vehicles()
    if vehicle is not None:
        if vehicle not in vehicles:
            raise ValueError(f"vehicle {vehicle!r} is not in the recording; it holds {vehicles}")
        return vehicle
    if len(vehicles) != 1:
        raise ValueError(f"the recording holds vehicles {vehicles}; choose one with --vehicle")
    return vehicles[0]


def runlog_from_recording(recording: Recording, vehicle: str | None = None) -> RunLog:
    """Build the RunLog of one vehicle of a recording (ValueError if it lacks data)."""
    vid = choose_vehicle(recording, vehicle)
    ref = _by_time(recording.of(vid, "reference"))
    err = _by_time(recording.of(vid, "error"))
    act = _by_time(recording.of(vid, "actuators"))
    times = sorted(set(ref) & set(err) & set(act))
    if not times:
        raise ValueError(
            f"vehicle {vid!r}: no plant time has reference, error and actuators all recorded "
            f"({len(ref)}, {len(err)}, {len(act)} messages)"
        )
    channels = [str(c) for c in ref[times[0]]["channels"]]
    names = [str(n) for n in act[times[0]]["names"]]
    p, m = len(channels), len(names)
    r = _matrix([ref[t]["r"] for t in times], "reference.r", p)
    e = _matrix([err[t]["e"] for t in times], "error.e", p)
    mm = _matrix([err[t]["model_match"] for t in times], "error.model_match", p)
    u = _matrix([act[t]["command"] for t in times], "actuators.command", m)
    y = r - e
    design = recording.designs.get(vid, {})
    limits_raw = design.get("actuator_limits")
    limits = np.full((m, 2), np.nan) if limits_raw is None else _matrix(limits_raw, "design.actuator_limits", 2)
    extra = {
        "normalized": _matrix([act[t]["normalized"] for t in times], "actuators.normalized", m),
        "saturated": _matrix([act[t]["saturated"] for t in times], "actuators.saturated", m),
    }
    return RunLog(
        vehicle=str(design.get("vehicle", vid)),
        mode=str(design.get("mode", "ffb")),
        channels=channels,
        t=np.array(times, dtype=float),
        reference=r,
        output=y,
        nominal=y - mm,
        actuator_names=names,
        actuators=u,
        actuator_limits=limits,
        label=str(design.get("label", "nominal")),
        extra=extra,
    )


def runlog_from_mcap(path: str | Path, vehicle: str | None = None) -> RunLog:
    """Read ``path`` and build the RunLog of ``vehicle`` (or the only vehicle)."""
    return runlog_from_recording(read_mcap(path), vehicle)
