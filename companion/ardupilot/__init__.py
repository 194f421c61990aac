"""The ArduPilot route: a Lua script (package data) that writes the companion's setpoints to outputs.

:func:`render_script` fills the script's configuration block (channel map,
normalised limits per control, PWM limits, release PWM, timeout) for a vehicle;
:func:`lua_config_for` takes them from a vehicle file's output map
(:mod:`vehicle_defs.outputs`), so the plant and the script read one map;
:mod:`companion.ardupilot.parameters` writes the parameters the script needs
(``.parm``). ``ffb export ardupilot-lua`` writes both. The script itself is
``ffb_actuators.lua`` beside this module; docs/autopilot.md says how to install it.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from importlib import resources

from vehicle_defs import Output, VehicleFile

SCRIPT_NAME = "ffb_actuators.lua"
_BEGIN, _END = "-- BEGIN CONFIG\n", "-- END CONFIG\n"


def script_template() -> str:
    """The packaged script (with its example configuration block)."""
    return resources.files(__package__).joinpath(SCRIPT_NAME).read_text(encoding="utf-8")


@dataclass(frozen=True)
class LuaConfig:
    """The script's configuration.

    Attributes:
        channels: output channel per control, 1-based as ``SERVOn`` (``SERVO1`` = 1).
        norm_min, norm_max: normalised range of each control (the ffb wire contract).
        pwm_min, pwm_max: PWM (us) at the bottom and the top of the range, per channel
            (``pwm_min > pwm_max`` reverses the output).
        release_pwm: PWM (us) the script writes once when it stops driving the outputs
            (companion silent, the companion's release, vehicle disarmed), per channel;
            0: none, the channel goes back to its ArduPilot motor function when the
            timeout runs out (one-way motors). For two-sided outputs (servos, reversible
            rotors), whose ``SERVOn_FUNCTION`` is ``Trim`` with this PWM as
            ``SERVOn_TRIM`` (:mod:`companion.ardupilot.parameters`): written at once here,
            and ArduPilot's own value when the script itself has stopped.
        timeout_ms: each output write holds this long; a silent companion releases
            the outputs after it (ms).
        period_ms: the script's update period (ms).
        target_system: the vehicle's system id (``SYSID_THISMAV``).
        companion_system, companion_component: the only accepted sender.
        require_armed: write nothing while the vehicle is disarmed.
    """

    channels: tuple[int, ...]
    norm_min: tuple[float, ...]
    norm_max: tuple[float, ...]
    pwm_min: tuple[int, ...]
    pwm_max: tuple[int, ...]
    timeout_ms: int = 100
    period_ms: int = 2
    target_system: int = 1
    companion_system: int = 1
    companion_component: int = 191
    require_armed: bool = True
    release_pwm: tuple[int, ...] = ()

    def __post_init__(self) -> None:
        n = len(self.channels)
        if not 1 <= n <= 8:
            raise ValueError(f"1 to 8 channels (SET_ACTUATOR_CONTROL_TARGET has 8), got {n}")
        if not self.release_pwm:
            object.__setattr__(self, "release_pwm", (0,) * n)
        for name in ("norm_min", "norm_max", "pwm_min", "pwm_max", "release_pwm"):
            if len(getattr(self, name)) != n:
                raise ValueError(f"{name} needs {n} values (one per channel)")
        if len(set(self.channels)) != n or not all(1 <= c <= 32 for c in self.channels):
            raise ValueError(f"channels must be distinct SERVO numbers 1..32, got {self.channels}")
        for lo, hi in zip(self.norm_min, self.norm_max):
            if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
                raise ValueError(f"normalised range must be finite with min < max, got {lo}..{hi}")
        for lo, hi in zip(self.pwm_min, self.pwm_max):
            if not (500 <= lo <= 2500 and 500 <= hi <= 2500 and lo != hi):
                raise ValueError(
                    f"PWM range must be within 500..2500 us with min != max, got {lo}..{hi}"
                )
        for pwm in self.release_pwm:
            if pwm != 0 and not 500 <= pwm <= 2500:
                raise ValueError(f"release PWM must be 0 (none) or 500..2500 us, got {pwm}")
        if not 10 <= self.timeout_ms <= 2000:
            raise ValueError(f"timeout must be 10..2000 ms, got {self.timeout_ms}")
        if not 1 <= self.period_ms < self.timeout_ms:
            raise ValueError(f"period must be >= 1 ms and below the timeout, got {self.period_ms}")


def _lua_list(values: Sequence[float | int]) -> str:
    return (
        "{"
        + ", ".join(repr(float(v)) if isinstance(v, float) else str(int(v)) for v in values)
        + "}"
    )


def render_script(cfg: LuaConfig) -> str:
    """The script with ``cfg`` in its configuration block."""
    text = script_template()
    head, rest = text.split(_BEGIN, 1)
    _, tail = rest.split(_END, 1)
    block = "\n".join(
        [
            "local MSG_ID = 139",
            f"local TARGET_SYSTEM = {cfg.target_system}",
            f"local COMPANION_SYSTEM = {cfg.companion_system}",
            f"local COMPANION_COMPONENT = {cfg.companion_component}",
            f"local CHANNELS = {_lua_list([c - 1 for c in cfg.channels])}",
            f"local NORM_MIN = {_lua_list([float(v) for v in cfg.norm_min])}",
            f"local NORM_MAX = {_lua_list([float(v) for v in cfg.norm_max])}",
            f"local PWM_MIN = {_lua_list(cfg.pwm_min)}",
            f"local PWM_MAX = {_lua_list(cfg.pwm_max)}",
            f"local RELEASE_PWM = {_lua_list(cfg.release_pwm)}",
            f"local TIMEOUT_MS = {cfg.timeout_ms}",
            f"local PERIOD_MS = {cfg.period_ms}",
            "local MAX_PER_UPDATE = 16",
            "local QUEUE_LENGTH = 10",
            "local REPORT_MS = 1000",
            f"local REQUIRE_ARMED = {'true' if cfg.require_armed else 'false'}",
        ]
    )
    return head + _BEGIN + block + "\n" + _END + tail


def release_pwm(output: Output) -> int:
    """The PWM a released output is left at: 0 (none: back to ArduPilot's motor library)
    for a one-way motor, the PWM of the range's centre for any output whose range is
    two-sided (servos, reversible rotors at 0 V: ArduPilot's minimum PWM would be full
    deflection or full reverse); also that output's ``SERVOn_TRIM``, where ArduPilot
    keeps it once the script has stopped."""
    if output.px4_group == "motor" and output.norm_min >= 0.0:
        return 0
    return round(output.pwm(0.5 * (output.norm_min + output.norm_max)))


def lua_config_for(
    vehicle: VehicleFile,
    timeout_ms: int = 100,
    target_system: int = 1,
    require_armed: bool = True,
) -> LuaConfig:
    """The script's configuration from the vehicle file's output map (channels, normalised
    ranges, PWM limits, release PWM), in wire order."""
    outs = vehicle.outputs
    return LuaConfig(
        channels=tuple(o.channel for o in outs),
        norm_min=tuple(o.norm_min for o in outs),
        norm_max=tuple(o.norm_max for o in outs),
        pwm_min=tuple(o.pwm_min_us for o in outs),
        pwm_max=tuple(o.pwm_max_us for o in outs),
        release_pwm=tuple(release_pwm(o) for o in outs),
        timeout_ms=timeout_ms,
        target_system=target_system,
        require_armed=require_armed,
    )


__all__ = [
    "SCRIPT_NAME",
    "LuaConfig",
    "lua_config_for",
    "release_pwm",
    "render_script",
    "script_template",
]
