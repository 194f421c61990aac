"""PX4's MAVLink surface for this use: offboard mode and the actuator_controls route.

The emulated link is PX4's offboard/API link (the one a companion computer or MAVSDK
uses: SITL port 14540, ``onboard`` MAVLink mode). Compared with the real PX4 SITL
(1.18.0 dev, SIH) on the same exchanges
(``tests/firmware/test_px4_emulation_side_by_side.py``); the same:

* HEARTBEAT ``MAV_AUTOPILOT_PX4`` from 1/1 at 1 Hz; custom_mode main mode in bits 16-23,
  sub mode 24-31; base_mode CUSTOM_MODE_ENABLED plus the flags of the mode (Hold and the
  other AUTO modes, OFFBOARD: AUTO | GUIDED | STABILIZE, 29; POSCTL, ALTCTL, MANUAL:
  MANUAL_INPUT | STABILIZE, 81) plus SAFETY_ARMED armed; system_status STANDBY
  disarmed, ACTIVE armed.
* v1.14 and later start in Hold (AUTO LOITER) when no pilot input is present.
* Default rates of the onboard link: ATTITUDE 100 Hz, LOCAL_POSITION_NED 30 Hz.
* SET_MESSAGE_INTERVAL: ACCEPTED to the sender (-1 and any negative interval: stop;
  0: the default rate); a message it cannot stream: FAILED.
* REQUEST_MESSAGE: AUTOPILOT_VERSION, ATTITUDE, LOCAL_POSITION_NED ACCEPTED and sent once;
  a message it does not have: DENIED.
* DO_SET_MODE of a main mode PX4 does not know: ACCEPTED, the mode unchanged, STATUSTEXT
  "Unsupported main mode".
* Arming and disarming ACCEPTED (also when already in that state); an unknown command
  UNSUPPORTED; ``MAV_CMD_DO_SET_ACTUATOR`` ACCEPTED (peripheral outputs only, never the
  flight motors here).

The behaviour of the route itself:

* OFFBOARD is granted only while offboard setpoints arrive (the last within
  :data:`OFFBOARD_SIGNAL_S`); without a setpoint for :data:`OFFBOARD_LOSS_S`
  (``COM_OF_LOSS_T``) the vehicle leaves OFFBOARD for Hold (AUTO, LOITER).
* v1.13 treats ``SET_ACTUATOR_CONTROL_TARGET`` as an offboard setpoint and applies it
  in OFFBOARD; v1.14 and later removed the actuator_controls interface
  (pull request 20837), so v1.15 neither applies it nor counts it as a setpoint.

The differences kept (docs/autopilot.md, "Emulated vs real PX4"): the emulation arms at
once (the real one refuses for about 2 s after boot); it streams only ATTITUDE and
LOCAL_POSITION_NED; HOME_POSITION is not emulated (DENIED); OFFBOARD without setpoints is
TEMPORARILY_REJECTED (the real 1.18 accepts it disarmed and then refuses to arm); no
manual-control modes fall back to Hold; AUTOPILOT_VERSION is the emulated version.
"""

from __future__ import annotations

from collections.abc import Hashable
from types import ModuleType
from typing import Any

from sitl_plant.autopilots.base import AutopilotEmulation, Firmware

MAIN_MANUAL, MAIN_ALTCTL, MAIN_POSCTL, MAIN_AUTO, MAIN_OFFBOARD = 1, 2, 3, 4, 6
SUB_AUTO_LOITER = 3
#: PX4's custom main modes (px4_custom_mode.h): MANUAL 1 .. TERMINATION 10.
KNOWN_MAIN_MODES = range(1, 11)
#: Offboard setpoints must have arrived within this many seconds for OFFBOARD to be granted.
OFFBOARD_SIGNAL_S = 0.5
#: ``COM_OF_LOSS_T``: seconds without a setpoint before PX4 leaves OFFBOARD.
OFFBOARD_LOSS_S = 1.0
#: HEARTBEAT.base_mode flags besides CUSTOM_MODE_ENABLED and SAFETY_ARMED, by main mode
#: (MAV_MODE_FLAG: MANUAL_INPUT 64, STABILIZE 16, GUIDED 8, AUTO 4), as measured.
_MANUAL_FLAGS, _AUTO_FLAGS = 64 | 16, 16 | 8 | 4
MODE_FLAGS = {
    MAIN_MANUAL: _MANUAL_FLAGS,
    MAIN_ALTCTL: _MANUAL_FLAGS,
    MAIN_POSCTL: _MANUAL_FLAGS,
    MAIN_AUTO: _AUTO_FLAGS,
    MAIN_OFFBOARD: _AUTO_FLAGS,
}
#: PX4's default stream rates on its onboard (companion/API) link, Hz.
ONBOARD_RATES_HZ = {"ATTITUDE": 100.0, "LOCAL_POSITION_NED": 30.0}


def _mode(main: int, sub: int = 0) -> int:
    return (main << 16) | (sub << 24)


class Px4Emulation(AutopilotEmulation):
    """PX4 (see the module docstring); ``actuator_controls`` True for v1.13."""

    actuator_controls = True
    #: the mode at start-up (v1.13: POSCTL; v1.14 and later: Hold)
    start_mode = _mode(MAIN_POSCTL)
    unknown_stream_result = "MAV_RESULT_FAILED"
    negative_interval_stops = True

    def __init__(
        self, dialect: ModuleType, firmware: Firmware, pilot_arm_s: float | None = None
    ) -> None:
        super().__init__(dialect, firmware, pilot_arm_s)
        self.custom_mode = self.start_mode
        self._last_setpoint = -1e9
        self._offboard_wanted = False

    @property
    def main_mode(self) -> int:
        return (self.custom_mode >> 16) & 0xFF

    @property
    def offboard(self) -> bool:
        return self.main_mode == MAIN_OFFBOARD

    def heartbeat(self, mav_type: int, emergency: bool) -> Any:
        """PX4's HEARTBEAT: base_mode with the flags of the current main mode."""
        hb = super().heartbeat(mav_type, emergency)
        hb.base_mode |= MODE_FLAGS.get(self.main_mode, 0)
        return hb

    def request_other(self, msg_id: int, peer: Hashable) -> int:
        name = self.stream_name(msg_id)
        if name is None:
            return self.d.MAV_RESULT_DENIED  # PX4 has no stream of it
        self.schedule(peer).once.add(name)
        return self.d.MAV_RESULT_ACCEPTED

    def set_mode(self, main_mode: int, sub_mode: int, now: float) -> int:
        if main_mode not in KNOWN_MAIN_MODES:
            self.texts.append("Unsupported main mode")
            return self.d.MAV_RESULT_ACCEPTED  # as PX4: acknowledged, the mode unchanged
        if main_mode == MAIN_OFFBOARD and now - self._last_setpoint > OFFBOARD_SIGNAL_S:
            return self.d.MAV_RESULT_TEMPORARILY_REJECTED  # no offboard signal yet
        self.custom_mode = _mode(main_mode, sub_mode)
        return self.d.MAV_RESULT_ACCEPTED

    def other_command(self, command: int, msg: Any, now: float) -> int:
        if command == self.d.MAV_CMD_DO_SET_ACTUATOR:
            return self.d.MAV_RESULT_ACCEPTED  # peripheral outputs: no effect on the motors
        return self.d.MAV_RESULT_UNSUPPORTED

    def applies(self, source: str, now: float) -> bool:
        if source != "SET_ACTUATOR_CONTROL_TARGET" or not self.actuator_controls:
            return False
        self._last_setpoint = now
        return self.armed and self.offboard

    def pilot(self, now: float) -> list[str]:
        """Arm at ``pilot_arm_s``, then ask for OFFBOARD until PX4 grants it (a setpoint stream)."""
        texts = super().pilot(now)
        if texts:
            self._offboard_wanted = True
        if self._offboard_wanted and not self.offboard and self.armed:
            if self.set_mode(MAIN_OFFBOARD, 0, now) == self.d.MAV_RESULT_ACCEPTED:
                self._offboard_wanted = False
                texts.append("Offboard mode entered")
        return texts

    def tick(self, now: float) -> list[str]:
        texts = super().tick(now)
        if self.offboard and now - self._last_setpoint > OFFBOARD_LOSS_S:
            self.custom_mode = _mode(MAIN_AUTO, SUB_AUTO_LOITER)
            texts.append("Failsafe: no offboard signal, Hold")
        return texts


class Px4Emulation115(Px4Emulation):
    """PX4 v1.15: the actuator_controls interface is gone; SET_ACTUATOR_CONTROL_TARGET is ignored.

    It starts in Hold (AUTO LOITER), as PX4's mode management since v1.14 does without
    pilot input."""

    actuator_controls = False
    start_mode = _mode(MAIN_AUTO, SUB_AUTO_LOITER)
