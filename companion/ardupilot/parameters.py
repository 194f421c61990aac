"""The ArduPilot parameters the Lua route needs, as a ``.parm`` file (``NAME VALUE`` lines).

What each one is for, as measured on ArduCopter 4.6.3 SITL (``tests/firmware``):

* ``SCR_ENABLE 1`` starts Lua scripting (read at boot: set it, then reboot);
  ``SCR_HEAP_SIZE`` gives the scripts their memory.
* ``SERVOn_FUNCTION`` of each used channel decides what the output does when the
  script stops writing (the companion silent, and also the script itself stopped: a
  Lua error, heap exhaustion, ``MAV_CMD_SCRIPTING`` stop). ``set_output_pwm_chan_timeout``
  wins over a motor function (``Motor1``.. = 33..) armed and disarmed, and when its
  timeout runs out the motor library has the output again (its minimum PWM disarmed,
  ArduPilot's mixer armed). It wins over ``Trim`` (135) too, and when the timeout has
  run out ArduPilot drives the output to its ``SERVOn_TRIM`` again by itself, armed and
  disarmed (its servo code, not its mixer: mode, throttle and RC input do not enter):
  measured on the trainer's rotors and the tri-rotor's servos
  0.68-0.93 s after the stop, at most the timeout (0.1 s) and a second after the
  script's last write (ArduPilot writes its Trim outputs once a second). Over
  ``RCPassThru`` (1) and ``RCINn`` (51..) it does not win at all. The other functions
  tried (aileron, elevator, MotorTilt, ``Script1``..) take the script's PWM and then
  *hold the last value* after the timeout (``Script1``.. also for good once the script
  had stopped, armed and disarmed: nothing else writes them); a channel
  at 0 ("disabled") is taken by the frame's motor library at boot when the frame misses
  a motor. So one-way motors get ArduPilot's motor functions in its frame's motor
  order, and every output whose normalised range is two-sided (servos, the trainer's
  reversible rotors, for which ArduPilot's minimum PWM would be full deflection or
  full reverse) gets ``Trim`` with ``SERVOn_TRIM`` at the range's centre
  (:func:`companion.ardupilot.release_pwm`; 0 V for a reversible rotor), which the
  script also writes at once when it stops driving itself. (The trainer's rotors as
  Quad X motors with ``MOT_PWM_MIN`` 1500 and ``MOT_SPIN_ARM`` 0 went to 1500 us within
  0.1 s, but only while ArduCopter's own throttle is zero: its mixer, a pilot's throttle
  or a failsafe mode would drive them forward.) Frame motors that no used channel
  carries go on the first spare channels (ArduCopter refuses to arm without them;
  connect nothing there).
* ``FRAME_CLASS``/``FRAME_TYPE``: the ArduCopter frame whose motor functions those
  are (Tri for the tri-rotor: motors 1, 2, 4; Quad X for the quadrotor).
* ``DISARM_DELAY 0``: ArduCopter disarms a landed vehicle after 10 s at zero
  throttle of its own; the companion's outputs are not ArduPilot's throttle, so
  without this the vehicle disarms under the companion.
* ``ARMING_CHECK 1`` (all checks): nothing of this route needs a check off; the
  real firmware arms with every check once its EKF has an origin (about 20 s
  after boot in SITL).
* ``SYSID_THISMAV``: the system the companion's commands are addressed to.
* ``SERIALn_PROTOCOL 2`` (MAVLink 2) and ``SERIALn_BAUD`` for the companion's serial
  port (TELEM2 = ``SERIAL2`` by default): the script registers
  SET_ACTUATOR_CONTROL_TARGET, which is MAVLink 2 only at 250 Hz's frame size.
"""

from __future__ import annotations

from dataclasses import dataclass

from companion.ardupilot import LuaConfig
from vehicle_defs import VehicleFile
from vehicle_defs.outputs import CHANNEL_MAX

#: ArduPilot's SERVOn_FUNCTION of Motor1 (Motor n is 32 + n).
MOTOR1_FUNCTION = 33
#: ArduPilot's SERVOn_FUNCTION "Trim": ArduPilot keeps the output at its SERVOn_TRIM.
TRIM_FUNCTION = 135
#: SERVOn_TRIM range ArduPilot accepts, us.
TRIM_RANGE_US = (800, 2200)
#: FRAME_CLASS, FRAME_TYPE and ArduPilot's motor numbers (in order) of each family's motors.
FRAMES: dict[str, tuple[int, int, tuple[int, ...]]] = {
    "trirotor": (7, 0, (1, 2, 4)),  # Tri: motors 1, 2 and 4 (its yaw servo is Motor7)
    "quadrotor": (1, 1, (1, 2, 3, 4)),  # Quad X
}
#: SCR_HEAP_SIZE written, bytes.
HEAP_SIZE_BYTES = 102400
#: SERIALn_BAUD 921 = 921600 baud.
COMPANION_BAUD = 921


@dataclass(frozen=True)
class Parameter:
    """One ArduPilot parameter: name, value and why it is set."""

    name: str
    value: float
    why: str


def route_parameters(vehicle: VehicleFile, cfg: LuaConfig, serial_port: int = 2) -> list[Parameter]:
    """The parameters for ``vehicle`` driven by a script exported with ``cfg``."""
    frame_class, frame_type, motor_numbers = FRAMES[vehicle.family]
    params = [
        Parameter("SCR_ENABLE", 1, "Lua scripting on (read at boot: reboot after setting it)"),
        Parameter("SCR_HEAP_SIZE", HEAP_SIZE_BYTES, "memory for the scripts, bytes"),
        Parameter("FRAME_CLASS", frame_class, "the frame whose motor functions are used below"),
        Parameter("FRAME_TYPE", frame_type, "the frame's layout"),
    ]
    motors = list(motor_numbers)
    for output, channel, release in zip(vehicle.outputs, cfg.channels, cfg.release_pwm):
        if release == 0 and motors:
            n = motors.pop(0)
            why = f"{output.actuator}: Motor{n}, ArduPilot's when the script stops"
            params.append(Parameter(f"SERVO{channel}_FUNCTION", MOTOR1_FUNCTION + n - 1, why))
            continue
        if not TRIM_RANGE_US[0] <= release <= TRIM_RANGE_US[1]:
            raise ValueError(
                f"{output.actuator}: the centre of its PWM range ({release} us) is outside "
                f"ArduPilot's SERVO{channel}_TRIM range {TRIM_RANGE_US[0]}..{TRIM_RANGE_US[1]} us"
            )
        why = f"{output.actuator}: Trim, ArduPilot's at SERVO{channel}_TRIM when the script stops"
        params.append(Parameter(f"SERVO{channel}_FUNCTION", TRIM_FUNCTION, why))
        params.append(
            Parameter(
                f"SERVO{channel}_TRIM",
                release,
                f"{output.actuator}: the centre of its range, us (0 V for a reversible rotor)",
            )
        )
    spare = (c for c in range(1, CHANNEL_MAX + 1) if c not in cfg.channels)
    for n in motors:
        params.append(
            Parameter(
                f"SERVO{next(spare)}_FUNCTION",
                MOTOR1_FUNCTION + n - 1,
                f"Motor{n} of ArduPilot's frame on a spare channel (it will not arm without "
                "it): connect nothing here",
            )
        )
    params += [
        Parameter(
            "DISARM_DELAY",
            0,
            "no auto-disarm: ArduPilot's own throttle stays at zero while the companion flies",
        ),
        Parameter("ARMING_CHECK", 1, "all arming checks (none needs to be off for this route)"),
        Parameter("SYSID_THISMAV", cfg.target_system, "the system the companion addresses"),
        Parameter(
            f"SERIAL{serial_port}_PROTOCOL", 2, "MAVLink 2 to the companion on this serial port"
        ),
        Parameter(f"SERIAL{serial_port}_BAUD", COMPANION_BAUD, "921600 baud"),
    ]
    return params


def _number(value: float) -> str:
    return str(int(value)) if float(value).is_integer() else repr(float(value))


def render_parm(params: list[Parameter]) -> str:
    """The ``.parm`` text: a comment line with the reason, then ``NAME VALUE``, per parameter."""
    lines = ["# ArduPilot parameters for the ffb Lua route (ffb export ardupilot-lua)."]
    for p in params:
        lines.append(f"# {p.why}")
        lines.append(f"{p.name} {_number(p.value)}")
    return "\n".join(lines) + "\n"


def parse_parm(text: str) -> dict[str, float]:
    """``NAME VALUE`` pairs of a ``.parm`` text (comments and blank lines skipped)."""
    out: dict[str, float] = {}
    for line in text.splitlines():
        line = line.split("#", 1)[0].strip()
        if line:
            name, value = line.replace(",", " ").split()[:2]
            out[name] = float(value)
    return out


__all__ = ["FRAMES", "Parameter", "parse_parm", "render_parm", "route_parameters"]
