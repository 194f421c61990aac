"""Telemetry as Foxglove well-known-schema messages: the 3D scene and per-channel plots (pure).

:class:`SceneBuilder` turns the decoded telemetry payloads of one vehicle
(``state``, ``reference``, ``error``, ``actuators``; :mod:`companion.telemetry.schema`)
into JSON messages on these channels (``<vid>`` the vehicle id):

``foxglove/<vid>/tf`` (``foxglove.FrameTransforms``)
    ``world -> <vid>/body`` (the measured pose), ``world -> <vid>/reference``
    (the trajectory's pose) and ``world -> <vid>/nominal`` (the designed nominal pose).
``foxglove/<vid>/scene`` (``foxglove.SceneUpdate``)
    a simple body model in each of those three frames (measured opaque, the
    others translucent) and the reference, nominal and measured paths as line
    strips in ``world``, sent as new segments (the earlier ones stay).
``foxglove/<vid>/plot`` (``ffb.plot``)
    per channel: reference, nominal, measured (``{"roll": {...}, ...}``).
``foxglove/<vid>/actuators`` (``ffb.actuator_plot``)
    per actuator: command, lower and upper limit (physical units).

Frames: ``world`` is the paper's earth NWU (x north, y west, z up), the body
frames FLU, which is what Foxglove's 3D panel draws (z up). Rotations are the
quaternion of the ZYX Euler angles (roll, pitch, yaw). Message timestamps are
the payload's ``wall`` time (s since the Unix epoch), so recorded transforms
line up with the recording's log times. Rates are in plant time. The channels'
JSON Schemas are in :mod:`companion.telemetry.foxglove_schemas`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

from mavlink_defs.frames import quaternion_from_euler

#: First segment of every Foxglove channel topic (never a telemetry key: ``ffb/...``).
TOPIC_PREFIX = "foxglove/"

WORLD_FRAME = "world"

#: Channel (last topic segment) -> schema name.
CHANNELS = {
    "tf": "foxglove.FrameTransforms",
    "scene": "foxglove.SceneUpdate",
    "plot": "ffb.plot",
    "actuators": "ffb.actuator_plot",
}


def topic_of(vehicle_id: str, channel: str) -> str:
    """``foxglove/<vehicle_id>/<channel>``."""
    return f"{TOPIC_PREFIX}{vehicle_id}/{channel}"


def quaternion_zyx(roll: float, pitch: float, yaw: float) -> dict[str, float]:
    """Unit quaternion (x, y, z, w) of ``R = Rz(yaw) Ry(pitch) Rx(roll)`` (body to world), as
    Foxglove's ``Quaternion`` fields: :func:`mavlink_defs.frames.quaternion_from_euler`."""
    w, x, y, z = quaternion_from_euler((roll, pitch, yaw))
    return {"x": x, "y": y, "z": z, "w": w}


def _stamp(wall: float) -> dict[str, int]:
    sec = int(math.floor(wall))
    return {"sec": sec, "nsec": int(round((wall - sec) * 1e9)) % 1_000_000_000}


def _color(r: float, g: float, b: float, a: float = 1.0) -> dict[str, float]:
    return {"r": r, "g": g, "b": b, "a": a}


_PATH_COLOURS = {
    "reference": _color(0.1, 0.1, 0.1),
    "nominal": _color(0.17, 0.63, 0.17),
    "measured": _color(0.12, 0.47, 0.71),
}


def _entity(frame: str, eid: str, stamp: dict[str, int], **prims: list) -> dict[str, Any]:
    ent: dict[str, Any] = {
        "timestamp": stamp,
        "frame_id": frame,
        "id": eid,
        "lifetime": {"sec": 0, "nsec": 0},
        "frame_locked": True,
        "metadata": [],
    }
    for kind in (
        "arrows",
        "cubes",
        "spheres",
        "cylinders",
        "lines",
        "triangles",
        "texts",
        "models",
    ):
        ent[kind] = prims.get(kind, [])
    return ent


def _pose(x: float, y: float, z: float, yaw: float = 0.0) -> dict[str, Any]:
    return {
        "position": {"x": x, "y": y, "z": z},
        "orientation": quaternion_zyx(0.0, 0.0, yaw),
    }


def body_model(arms: int, alpha: float) -> dict[str, list]:
    """A simple rotorcraft: ``arms`` arms (cubes) of 0.3 m with a rotor disc (cylinder) each.

    In the body frame (FLU); the first arm points forward.
    """
    cubes, cylinders = [], []
    colour = _color(0.2, 0.2, 0.25, alpha)
    for k in range(arms):
        a = 2 * math.pi * k / arms
        cubes.append(
            {
                "pose": _pose(0.15 * math.cos(a), 0.15 * math.sin(a), 0.0, a),
                "size": {"x": 0.3, "y": 0.03, "z": 0.02},
                "color": colour,
            }
        )
        cylinders.append(
            {
                "pose": _pose(0.3 * math.cos(a), 0.3 * math.sin(a), 0.02),
                "size": {"x": 0.2, "y": 0.2, "z": 0.01},
                "bottom_scale": 1.0,
                "top_scale": 1.0,
                "color": _color(0.85, 0.3, 0.1, 0.6 * alpha) if k == 0 else colour,
            }
        )
    return {"cubes": cubes, "cylinders": cylinders}


@dataclass
class SceneBuilder:
    """Builds the Foxglove messages of one vehicle from its telemetry (see the module docstring).

    Attributes:
        vehicle_id: the telemetry vehicle id.
        tf_hz, plot_hz, scene_hz: output rates, Hz of plant time.
        actuator_limits: ``[[lower, upper], ...]`` per actuator (from the design
            summary, :meth:`set_design`); ``None`` until known.
    """

    vehicle_id: str
    tf_hz: float = 50.0
    plot_hz: float = 50.0
    scene_hz: float = 5.0
    actuator_limits: list[list[float]] | None = None
    _ref: tuple[float, list[str], list[float]] | None = field(default=None, repr=False)
    _last: dict[str, float] = field(default_factory=dict, repr=False)
    _paths: dict[str, list[dict[str, float]]] = field(default_factory=dict, repr=False)
    _segment: int = 0
    _t_last: float = -math.inf

    def set_design(self, summary: dict[str, Any]) -> None:
        """Take the actuator limits from a design summary."""
        limits = summary.get("actuator_limits")
        if isinstance(limits, list):
            self.actuator_limits = [[float(lo), float(hi)] for lo, hi in limits]

    def _due(self, what: str, t: float, hz: float) -> bool:
        last = self._last.get(what, -math.inf)
        if t >= last + 1.0 / hz - 1e-9 or t < last:
            self._last[what] = t
            return True
        return False

    def _restart_if_time_went_back(self, t: float) -> list[tuple[str, dict[str, Any]]]:
        """A new run (plant time back): clear the paths in the scene."""
        out = []
        if t < self._t_last - 0.5:
            self._paths.clear()
            self._last.clear()
            out.append(
                (
                    "scene",
                    {
                        "deletions": [{"timestamp": {"sec": 0, "nsec": 0}, "type": 1, "id": ""}],
                        "entities": [],
                    },
                )
            )
        self._t_last = t
        return out

    def feed(self, topic: str, payload: dict[str, Any]) -> list[tuple[str, dict[str, Any]]]:
        """The messages one telemetry payload gives: ``[(channel, message), ...]``.

        ``channel`` is a key of :data:`CHANNELS` (topic: :func:`topic_of`).
        """
        t = payload.get("t")
        wall = payload.get("wall")
        if not isinstance(t, (int, float)) or not isinstance(wall, (int, float)):
            return []
        out = self._restart_if_time_went_back(float(t))
        stamp = _stamp(float(wall))
        if topic == "reference":
            self._ref = (float(t), list(payload["channels"]), list(payload["r"]))
        elif topic == "state":
            if self._due("tf", t, self.tf_hz):
                att = payload["attitude"]
                out.append(
                    (
                        "tf",
                        {"transforms": [self._transform("body", stamp, payload["position"], att)]},
                    )
                )
        elif topic == "error" and self._ref is not None and self._ref[0] == t:
            out += self._error(float(t), stamp, payload)
        elif topic == "actuators" and self._due("actuators", t, self.plot_hz):
            out.append(("actuators", self._actuators(float(t), payload)))
        return out

    def _transform(self, child: str, stamp, position, attitude) -> dict[str, Any]:
        x, y, z = (float(v) for v in (list(position) + [0.0, 0.0, 0.0])[:3])
        return {
            "timestamp": stamp,
            "parent_frame_id": WORLD_FRAME,
            "child_frame_id": f"{self.vehicle_id}/{child}",
            "translation": {"x": x, "y": y, "z": z},
            "rotation": quaternion_zyx(*(float(a) for a in attitude[:3])),
        }

    def _error(self, t: float, stamp, payload) -> list[tuple[str, dict[str, Any]]]:
        _, names, r = self._ref  # type: ignore[misc]
        e, mm = payload["e"], payload["model_match"]
        measured = [ri - ei for ri, ei in zip(r, e)]
        nominal = [yi - mi for yi, mi in zip(measured, mm)]
        series = {"reference": r, "nominal": nominal, "measured": measured}
        out: list[tuple[str, dict[str, Any]]] = []
        if self._due("plot", t, self.plot_hz):
            out.append(
                (
                    "plot",
                    {
                        "t": t,
                        **{
                            n: {k: float(v[i]) for k, v in series.items()}
                            for i, n in enumerate(names)
                        },
                    },
                )
            )
        pos = [names.index(c) for c in ("x", "y", "z")] if {"x", "y", "z"} <= set(names) else None
        att = [names.index(c) for c in ("roll", "pitch", "yaw")]
        for kind in ("reference", "nominal", "measured"):
            v = series[kind]
            if pos is not None:
                self._paths.setdefault(kind, []).append(
                    {"x": float(v[pos[0]]), "y": float(v[pos[1]]), "z": float(v[pos[2]])}
                )
        if self._due("ghosts", t, self.tf_hz):
            transforms = []
            for kind in ("reference", "nominal"):
                v = series[kind]
                p = [v[i] for i in pos] if pos is not None else [0.0, 0.0, 0.0]
                transforms.append(self._transform(kind, stamp, p, [v[i] for i in att]))
            out.append(("tf", {"transforms": transforms}))
        if self._due("scene", t, self.scene_hz):
            out.append(("scene", self._scene(stamp)))
        return out

    def _scene(self, stamp) -> dict[str, Any]:
        entities = []
        # the body models go with every update (they replace themselves by id): a viewer that
        # connects late sees them at once
        arms = 3 if self._ref is not None and len(self._ref[1]) == 6 else 4
        for kind, alpha in (("body", 1.0), ("reference", 0.25), ("nominal", 0.25)):
            entities.append(
                _entity(
                    f"{self.vehicle_id}/{kind}", f"{kind}_model", stamp, **body_model(arms, alpha)
                )
            )
        for kind, pts in self._paths.items():
            if len(pts) < 2:
                continue
            line = {
                "type": 0,  # LINE_STRIP
                "pose": _pose(0.0, 0.0, 0.0),
                "thickness": 0.01,
                "scale_invariant": False,
                "points": list(pts),
                "color": _PATH_COLOURS[kind],
                "colors": [],
                "indices": [],
            }
            entities.append(
                _entity(WORLD_FRAME, f"{kind}_path_{self._segment}", stamp, lines=[line])
            )
            self._paths[kind] = [pts[-1]]  # the next segment starts where this one ends
        self._segment += 1
        return {"deletions": [], "entities": entities}

    def _actuators(self, t: float, payload) -> dict[str, Any]:
        out: dict[str, Any] = {"t": t}
        limits = self.actuator_limits
        for i, name in enumerate(payload["names"]):
            entry = {"command": float(payload["command"][i])}
            if limits is not None and i < len(limits):
                entry["lower"], entry["upper"] = limits[i]
            entry["saturated"] = bool(payload["saturated"][i])
            out[name] = entry
        return out


class Scenes:
    """One :class:`SceneBuilder` per vehicle: ``feed(vid, topic, payload)`` gives ``(topic, schema, msg)``."""

    def __init__(self) -> None:
        self.builders: dict[str, SceneBuilder] = {}

    def builder(self, vehicle_id: str) -> SceneBuilder:
        b = self.builders.get(vehicle_id)
        if b is None:
            b = self.builders[vehicle_id] = SceneBuilder(vehicle_id)
        return b

    def set_design(self, vehicle_id: str, summary: dict[str, Any]) -> None:
        """The vehicle's design summary (actuator limits)."""
        self.builder(vehicle_id).set_design(summary)

    def feed(
        self, vehicle_id: str, topic: str, payload: dict[str, Any]
    ) -> list[tuple[str, str, dict[str, Any]]]:
        """``[(foxglove topic, schema name, message), ...]`` for one telemetry payload.

        A payload that does not fit its topic's fields gives nothing.
        """
        try:
            msgs = self.builder(vehicle_id).feed(topic, payload)
        except (KeyError, IndexError, TypeError, ValueError):
            return []
        return [(topic_of(vehicle_id, name), CHANNELS[name], msg) for name, msg in msgs]
