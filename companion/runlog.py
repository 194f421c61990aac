"""The record of one closed-loop run, as plotted and summarised.

Both ``ffb demo --plots`` (from the live loop) and ``ffb plot RUN.mcap`` (from a
recording) produce a :class:`RunLog` and hand it to the same plotting code, so
the figures are the same whichever way they were obtained.

Frames: outputs and references are in the paper's frames (earth NWU, z up;
Euler angles ZYX); see :mod:`mavlink_defs.frames`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np


@dataclass
class RunLog:
    """Time series of one run. ``n`` samples, ``p`` outputs, ``m`` actuators.

    Attributes:
        vehicle: ``"trirotor"`` or ``"quadrotor"``.
        mode: ``"ffb"`` (feedforward/feedback) or ``"fb"`` (feedback only).
        channels: output names, e.g. ``["roll", "pitch", "yaw"]`` (rad) or
            ``["roll", "pitch", "yaw", "x", "y", "z"]`` (rad, m).
        t: plant time of each sample, s, shape ``(n,)``.
        reference: reference ``r`` per channel, shape ``(n, p)``.
        output: measured output ``y`` per channel, shape ``(n, p)``.
        nominal: designed nominal response (``N_s F`` filtered reference, in
            physical units), shape ``(n, p)``.
        actuator_names: e.g. ``["motor1", ..., "servo3"]`` or ``["V1", ..., "V4"]``.
        actuators: commanded actuator setpoints in physical units (rad/s, rad,
            V), shape ``(n, m)``.
        actuator_limits: ``(m, 2)`` lower and upper limit of each actuator.
        label: scenario label, e.g. ``"nominal"``, ``"uncertainty"``, ``"disturbance"``.
    """

    vehicle: str
    mode: str
    channels: list[str]
    t: np.ndarray
    reference: np.ndarray
    output: np.ndarray
    nominal: np.ndarray
    actuator_names: list[str]
    actuators: np.ndarray
    actuator_limits: np.ndarray
    label: str = "nominal"
    extra: dict[str, np.ndarray] = field(default_factory=dict)

    def __post_init__(self) -> None:
        n = len(self.t)
        p = len(self.channels)
        m = len(self.actuator_names)
        for name, arr, shape in (
            ("reference", self.reference, (n, p)),
            ("output", self.output, (n, p)),
            ("nominal", self.nominal, (n, p)),
            ("actuators", self.actuators, (n, m)),
            ("actuator_limits", self.actuator_limits, (m, 2)),
        ):
            if np.shape(arr) != shape:
                raise ValueError(f"RunLog.{name} has shape {np.shape(arr)}, expected {shape}")


class Sample(NamedTuple):
    """One control step's figures (units and frames as in :class:`RunLog`).

    ``y_nominal`` is NaN and ``failsafe`` True when the safe output was sent;
    ``actuator_state`` is NaN where the plant reported none.
    """

    t: float
    r: np.ndarray
    y: np.ndarray
    y_nominal: np.ndarray
    command: np.ndarray
    saturated: np.ndarray
    actuator_state: np.ndarray
    failsafe: bool
    step_us: float
    latency_us: float


class RunLogBuilder:
    """Collects a run's samples into preallocated arrays (grown by doubling) for a :class:`RunLog`.

    Kept only when the full time series is asked for (plots): about
    ``8 (4 + 3 p + 3 m)`` bytes per sample, against the several hundred bytes
    per sample of a list of small arrays.
    """

    def __init__(self, p: int, m: int, capacity: int = 4096) -> None:
        self.p, self.m = p, m
        # columns: t | r (p) | y (p) | y_nominal (p) | u (m) | saturated (m) | actuator state (m)
        #          | failsafe | step_us | latency_us
        self._width = 1 + 3 * p + 3 * m + 3
        self._rows = np.empty((capacity, self._width))
        from companion.runlog_kernel import write_sample  # numba: only a recording loop needs it

        self._write = write_sample
        self.n = 0

    def add(self, s: Sample) -> None:
        """Append one sample (units as in :class:`RunLog`; one compiled call).

        Raises:
            ValueError: a vector whose length is not ``p`` (``r``, ``y``, ``y_nominal``)
                or ``m`` (``command``, ``saturated``, ``actuator_state``).
        """
        rows, n = self.next_row()
        if not self._write(
            rows, n, s.t, s.r, s.y, s.y_nominal, s.command, s.saturated,
            s.actuator_state, s.failsafe, s.step_us, s.latency_us,
        ):  # fmt: skip
            raise self.refusal(s)
        self.n += 1

    def next_row(self) -> tuple[np.ndarray, int]:
        """The row storage and the index of the next sample's row (storage grown if full);
        a writer fills that row, then counts it (``n += 1``)."""
        if self.n == len(self._rows):
            self._rows = np.concatenate([self._rows, np.empty_like(self._rows)])
        return self._rows, self.n

    def refusal(self, s: Sample) -> ValueError:
        """The error for a sample whose vectors do not fit a row."""
        return ValueError(
            f"sample does not fit a row of p={self.p} outputs and m={self.m} actuators: "
            f"r {len(s.r)}, y {len(s.y)}, y_nominal {len(s.y_nominal)}, "
            f"command {len(s.command)}, saturated {len(s.saturated)}, "
            f"actuator_state {len(s.actuator_state)}"
        )

    def build(self, **meta) -> RunLog:
        """The :class:`RunLog` of the samples so far; ``meta`` gives its other fields."""
        a = self._rows[: self.n]
        p, m = self.p, self.m
        k = 1 + 3 * p
        return RunLog(
            t=a[:, 0].copy(),
            reference=a[:, 1 : 1 + p].copy(),
            output=a[:, 1 + p : 1 + 2 * p].copy(),
            nominal=a[:, 1 + 2 * p : k].copy(),
            actuators=a[:, k : k + m].copy(),
            extra={
                "saturated": a[:, k + m : k + 2 * m].astype(bool),
                "actuator_state": a[:, k + 2 * m : k + 3 * m].copy(),
                "failsafe": a[:, k + 3 * m].astype(bool),
                "step_us": a[:, k + 3 * m + 1].copy(),
                "latency_us": a[:, k + 3 * m + 2].copy(),
            },
            **meta,
        )
