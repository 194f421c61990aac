"""ArduPilot 4.6's MAVLink surface for this use: the Lua scripting route only.

Compared with the real ArduCopter 4.6.3 SITL on the same exchanges
(``tests/firmware/test_ardupilot_emulation_side_by_side.py``); the same:

* HEARTBEAT from 1/1: ``MAV_TYPE`` of the vehicle, ``MAV_AUTOPILOT_ARDUPILOTMEGA``,
  custom_mode 0 (Copter STABILIZE), base_mode 81 disarmed (custom mode, stabilize
  and manual input enabled) and 209 armed, system_status STANDBY disarmed.
* No ATTITUDE or LOCAL_POSITION_NED before a request (real ArduCopter streams
  nothing on a ``udpclient`` serial link until asked); SET_MESSAGE_INTERVAL
  answered ACCEPTED to the sender, then the stream at the asked rate.
* AUTOPILOT_VERSION 4.6.3 (official) on ``MAV_CMD_REQUEST_MESSAGE``, ACCEPTED.
* ArduPilot implements neither ``SET_ACTUATOR_CONTROL_TARGET`` nor
  ``MAV_CMD_DO_SET_ACTUATOR`` (answered ``MAV_RESULT_UNSUPPORTED``). The
  emulation stands for a vehicle running the bundled Lua script, which reads
  ``SET_ACTUATOR_CONTROL_TARGET`` and writes the outputs while armed with a
  timeout (the plant's command timeout plays the script's).

Different, on purpose (docs/autopilot.md): the emulation arms at once (the real
one answers FAILED with an "Arm: ..." STATUSTEXT until its pre-arm checks pass,
about 16-20 s after boot in SITL); it streams LOCAL_POSITION_NED from the start
(the real one only once it has a home); it answers REQUEST_MESSAGE for any other
message UNSUPPORTED (the real one ACCEPTED, then sends it if it has it); its
STATUSTEXTs are the plant's, not ArduPilot's boot messages.
"""

from __future__ import annotations

from typing import Any

from sitl_plant.autopilots.base import AutopilotEmulation

#: HEARTBEAT.base_mode flags of ArduCopter in STABILIZE besides the armed flag
#: (MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | STABILIZE_ENABLED | MANUAL_INPUT_ENABLED), as measured.
COPTER_BASE_MODE = 1 | 16 | 64


class ArduPilotEmulation(AutopilotEmulation):
    """ArduPilot with the ffb Lua script installed."""

    def heartbeat(self, mav_type: int, emergency: bool) -> Any:
        """ArduCopter's HEARTBEAT: base_mode 81 disarmed, 209 armed (STABILIZE)."""
        hb = super().heartbeat(mav_type, emergency)
        hb.base_mode = COPTER_BASE_MODE | (self.d.MAV_MODE_FLAG_SAFETY_ARMED if self.armed else 0)
        return hb

    def applies(self, source: str, now: float) -> bool:
        return source == "SET_ACTUATOR_CONTROL_TARGET" and self.armed
