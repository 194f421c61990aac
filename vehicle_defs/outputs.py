"""The output map of a vehicle file: where each actuator sits on an autopilot.

The companion sends every actuator setpoint normalised (the wire contract,
``docs/CONTRACTS.md``): tri-rotor motor speeds in ``[0, 1]`` (of
``motors.speed_max_rpm``), servo angles in ``[-1, 1]`` (of ``servos.angle_max_rad``);
trainer rotor voltages in ``[-1, 1]`` (of ``rotors.voltage_max_v``). An autopilot
drives outputs, not setpoints, so the vehicle file says, per actuator in wire order:

* ``channel``: the autopilot output (ArduPilot ``SERVOn``, 1-based) and the PWM
  (us) at the bottom and the top of the actuator's normalised range
  (``pwm_min_us``, ``pwm_max_us``), mapped linearly;
* ``px4_group`` and ``px4_index``: PX4's ``ActuatorMotors`` (``"motor"``,
  ``control[px4_index - 1]``) or ``ActuatorServos`` (``"servo"``) entry. PX4's motor
  controls are in ``[0, 1]`` (``[-1, 1]`` for a reversible motor), its servo
  controls in ``[-1, 1]``; the normalised setpoint is passed as it is, so a motor
  whose range is ``[-1, 1]`` (the trainer's reversible rotors) needs PX4's
  reversible-motor setting on that output.

One ``[[outputs]]`` table per actuator, in wire order::

    [[outputs]]
    actuator = "motor1"      # the family's actuator name (ACTUATOR_NAMES)
    channel = 1              # SERVOn on ArduPilot, 1-based
    pwm_min_us = 1100        # PWM at the bottom of the normalised range
    pwm_max_us = 1900        # PWM at the top
    px4_group = "motor"      # "motor" (ActuatorMotors) or "servo" (ActuatorServos)
    px4_index = 1            # 1-based entry of that message

The table is optional: without it every actuator takes :func:`default_outputs`.
Plant, Lua exporter and PX4 route all read this one map, so they cannot disagree.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

#: Actuator names per family, in wire order (the order of the normalised setpoints).
ACTUATOR_NAMES: dict[str, tuple[str, ...]] = {
    "trirotor": ("motor1", "motor2", "motor3", "servo1", "servo2", "servo3"),
    "quadrotor": ("rotor1", "rotor2", "rotor3", "rotor4"),
}

#: The normalised range of each actuator of each family, in wire order.
NORMALISED_RANGE: dict[str, tuple[tuple[float, float], ...]] = {
    "trirotor": ((0.0, 1.0),) * 3 + ((-1.0, 1.0),) * 3,
    "quadrotor": ((-1.0, 1.0),) * 4,
}

#: Keys of one ``[[outputs]]`` table.
OUTPUT_KEYS = ("actuator", "channel", "pwm_min_us", "pwm_max_us", "px4_group", "px4_index")

PX4_GROUPS = ("motor", "servo")
#: Entries of PX4's ActuatorMotors (``control[12]``) and ActuatorServos (``control[8]``).
PX4_GROUP_SIZE = {"motor": 12, "servo": 8}
#: PWM accepted in a vehicle file, us.
PWM_RANGE_US = (500, 2500)
#: ArduPilot's SERVOn outputs.
CHANNEL_MAX = 32


class OutputMapError(ValueError):
    """An output map that cannot be used (the message names the file, the actuator and the key)."""


@dataclass(frozen=True)
class Output:
    """Where one actuator sits on an autopilot.

    Attributes:
        actuator: the family's actuator name (``motor1``, ``servo2``, ``rotor3``, ...).
        channel: autopilot output, 1-based (ArduPilot ``SERVOn``).
        pwm_min_us: PWM at the bottom of the normalised range, us.
        pwm_max_us: PWM at the top of the normalised range, us.
        px4_group: ``"motor"`` (ActuatorMotors) or ``"servo"`` (ActuatorServos).
        px4_index: 1-based entry of that PX4 message.
        norm_min: bottom of the actuator's normalised range (wire contract).
        norm_max: top of the actuator's normalised range.
    """

    actuator: str
    channel: int
    pwm_min_us: int
    pwm_max_us: int
    px4_group: str
    px4_index: int
    norm_min: float
    norm_max: float

    def pwm(self, normalised: float) -> float:
        """PWM (us) of a normalised setpoint, clamped to the normalised range first."""
        u = min(max(normalised, self.norm_min), self.norm_max)
        frac = (u - self.norm_min) / (self.norm_max - self.norm_min)
        return self.pwm_min_us + frac * (self.pwm_max_us - self.pwm_min_us)

    def normalised(self, pwm_us: float) -> float:
        """The normalised setpoint of a PWM value (us), clamped to the normalised range."""
        frac = (pwm_us - self.pwm_min_us) / (self.pwm_max_us - self.pwm_min_us)
        frac = min(max(frac, 0.0), 1.0)
        return self.norm_min + frac * (self.norm_max - self.norm_min)


def default_outputs(family: str) -> tuple[Output, ...]:
    """The map used when a vehicle file has no ``[[outputs]]``: channels 1..n in wire
    order, PWM 1000-2000 us, motors (rotors) on PX4's ActuatorMotors 1..m, servos on
    ActuatorServos 1..k."""
    out: list[Output] = []
    counts = {"motor": 0, "servo": 0}
    for name, (lo, hi) in zip(ACTUATOR_NAMES[family], NORMALISED_RANGE[family], strict=True):
        group = "servo" if name.startswith("servo") else "motor"
        counts[group] += 1
        out.append(Output(name, len(out) + 1, 1000, 2000, group, counts[group], lo, hi))
    return tuple(out)


def _int(value: object) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def parse_outputs(tables: Any, family: str, source: str) -> tuple[Output, ...]:
    """Check and convert the ``[[outputs]]`` array of a vehicle file.

    Every actuator of the family must appear exactly once; channels and PX4 entries may
    not be shared; PWM limits must be integers in ``PWM_RANGE_US`` with
    ``pwm_min_us != pwm_max_us`` (``pwm_min_us > pwm_max_us`` reverses an output).

    Raises:
        OutputMapError: naming ``source``, the actuator and the key.
    """
    names = ACTUATOR_NAMES[family]
    if not isinstance(tables, list) or not all(isinstance(t, dict) for t in tables):
        raise OutputMapError(f"{source}: 'outputs' must be an array of tables ([[outputs]])")
    by_name: dict[str, Output] = {}
    channels: dict[int, str] = {}
    px4: dict[tuple[str, int], str] = {}
    for i, table in enumerate(tables):
        where = f"{source}: outputs[{i}]"
        unknown = [k for k in table if k not in OUTPUT_KEYS]
        if unknown:
            raise OutputMapError(
                f"{where}: unknown key {unknown[0]!r} (expected: {', '.join(OUTPUT_KEYS)})"
            )
        missing = [k for k in OUTPUT_KEYS if k not in table]
        if missing:
            raise OutputMapError(f"{where}: missing key {missing[0]!r}")
        name = table["actuator"]
        if name not in names:
            raise OutputMapError(
                f"{where}: key 'actuator' must be one of {', '.join(names)} for family "
                f"{family!r}, got {name!r}"
            )
        where = f"{source}: output of {name}"
        if name in by_name:
            raise OutputMapError(f"{where}: appears twice")
        channel = table["channel"]
        if not _int(channel) or not 1 <= channel <= CHANNEL_MAX:
            raise OutputMapError(
                f"{where}: key 'channel' must be an integer in 1..{CHANNEL_MAX}, got {channel!r}"
            )
        if channel in channels:
            raise OutputMapError(f"{where}: channel {channel} is already {channels[channel]}'s")
        lo_pwm, hi_pwm = table["pwm_min_us"], table["pwm_max_us"]
        for key, value in (("pwm_min_us", lo_pwm), ("pwm_max_us", hi_pwm)):
            if not _int(value) or not PWM_RANGE_US[0] <= value <= PWM_RANGE_US[1]:
                raise OutputMapError(
                    f"{where}: key {key!r} must be an integer PWM in "
                    f"{PWM_RANGE_US[0]}..{PWM_RANGE_US[1]} us, got {value!r}"
                )
        if lo_pwm == hi_pwm:
            raise OutputMapError(f"{where}: pwm_min_us and pwm_max_us are equal ({lo_pwm} us)")
        group, index = table["px4_group"], table["px4_index"]
        if group not in PX4_GROUPS:
            raise OutputMapError(
                f"{where}: key 'px4_group' must be 'motor' or 'servo', got {group!r}"
            )
        size = PX4_GROUP_SIZE[group]
        if not _int(index) or not 1 <= index <= size:
            raise OutputMapError(
                f"{where}: key 'px4_index' must be an integer in 1..{size} for PX4's "
                f"{group} controls, got {index!r}"
            )
        if (group, index) in px4:
            raise OutputMapError(f"{where}: PX4 {group} {index} is already {px4[(group, index)]}'s")
        lo, hi = NORMALISED_RANGE[family][names.index(name)]
        if group == "motor" and lo < 0.0 and not math.isclose(lo, -1.0):
            raise OutputMapError(f"{where}: a motor's normalised range must start at 0 or -1")
        channels[channel] = name
        px4[(group, index)] = name
        by_name[name] = Output(name, channel, lo_pwm, hi_pwm, group, index, lo, hi)
    unassigned = [n for n in names if n not in by_name]
    if unassigned:
        raise OutputMapError(
            f"{source}: [[outputs]] leaves {', '.join(unassigned)} unassigned (every actuator "
            f"of a {family} needs an output: {', '.join(names)})"
        )
    return tuple(by_name[n] for n in names)
