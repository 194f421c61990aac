"""Reference trajectories: replaceable objects with ``reference(t) -> r``.

See :mod:`companion.trajectories.template` for the interface. :func:`make_trajectory`
builds one from a command-line name.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, cast

from companion.trajectories.helix import DEFAULT_START, Helix
from companion.trajectories.hold import Hold
from companion.trajectories.square import PAPER_AMPLITUDES, SquareWaves
from companion.trajectories.takeoff import TakeOff
from companion.trajectories.template import TRAINER_CHANNELS, TRIROTOR_CHANNELS, Step, Trajectory
from companion.trajectories.waypoints import WaypointFileError, Waypoints, load_waypoints

__all__ = [
    "DEFAULT_START",
    "PAPER_AMPLITUDES",
    "Helix",
    "Hold",
    "SquareWaves",
    "Step",
    "TakeOff",
    "Trajectory",
    "Waypoints",
    "WaypointFileError",
    "TRAINER_CHANNELS",
    "TRIROTOR_CHANNELS",
    "load_waypoints",
    "make_trajectory",
    "default_trajectory_name",
]


def default_trajectory_name(vehicle: str) -> str:
    """``helix`` for the tri-rotor, ``square`` for the trainer."""
    return "helix" if vehicle == "trirotor" else "square"


def make_trajectory(
    name: str,
    vehicle: str,
    *,
    square: dict[str, float] | None = None,
    interpolation: str = "linear",
) -> Trajectory:
    """``helix``, ``square``, ``hold`` or a path to a waypoint CSV, for ``vehicle``.

    ``hold`` keeps the vehicle at its start (tri-rotor: :data:`DEFAULT_START`,
    level; trainer: level). ``square``: :class:`SquareWaves` fields to override
    (``roll_amplitude``, ``pitch_period``, ...; rad, s). ``interpolation``: of a
    waypoint CSV, ``linear`` or ``minsnap``.

    Raises:
        ValueError: unknown name, a trajectory that does not fit the vehicle, or
            square-wave options for another trajectory.
    """
    if vehicle not in ("trirotor", "quadrotor"):
        raise ValueError(f"unknown vehicle {vehicle!r} (trirotor or quadrotor)")
    if square and name != "square":
        raise ValueError(
            f"square-wave options ({', '.join(sorted(square))}) need the square trajectory, not {name!r}"
        )
    if name == "helix":
        if vehicle != "trirotor":
            raise ValueError(
                "the helix is a tri-rotor trajectory (the trainer's pivot is fixed); use square or hold"
            )
        return Helix()
    if name == "square":
        if vehicle != "quadrotor":
            raise ValueError(
                "the square waves are the trainer's trajectory; use helix or hold for the tri-rotor"
            )
        return SquareWaves(**cast(dict[str, Any], square or {}))  # keys checked by the caller
    if name == "hold":
        if vehicle == "trirotor":
            return Hold(values=(0.0, 0.0, 0.0, *DEFAULT_START), channels=TRIROTOR_CHANNELS)
        return Hold(values=(0.0, 0.0, 0.0), channels=TRAINER_CHANNELS)
    if name.lower().endswith(".csv") or Path(name).exists():
        return load_waypoints(name, vehicle, interpolation)
    raise ValueError(f"unknown trajectory {name!r}: helix, square, hold or a waypoint .csv file")
