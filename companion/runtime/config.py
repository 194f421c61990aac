"""Configuration of the companion runtime: dataclasses, every field with its unit."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from mavlink_defs.signing import SigningConfig
from vehicle_defs import FAMILIES

VEHICLES = FAMILIES
MODES = ("ffb", "fb")
PROFILES = ("sitl", "autopilot")
OUTPUTS = ("hil", "set_actuator_control_target", "do_set_actuator", "ardupilot_lua", "px4_zenoh")


#: The largest loop delay the feedback's nominal output is matched to, s.
MAX_LOOP_DELAY_S = 0.1


def check_loop_delay(loop_delay_s: float, mode: str) -> None:
    """ValueError unless ``loop_delay_s`` (s) is in ``[0, MAX_LOOP_DELAY_S]``, and 0 for
    feedback only (``mode="fb"`` has no nominal output to delay)."""
    if not (math.isfinite(loop_delay_s) and 0 <= loop_delay_s <= MAX_LOOP_DELAY_S):
        raise ValueError(
            f"loop delay must be in [0, {MAX_LOOP_DELAY_S * 1e3:g}] ms, got {loop_delay_s * 1e3:g} ms"
        )
    if loop_delay_s > 0 and mode != "ffb":
        raise ValueError(
            "a matched loop delay needs the Ff/Fb mode: feedback only has no nominal output "
            "to delay (use --mode ffb, or a loop delay of 0)"
        )


@dataclass(frozen=True)
class LinkConfig:
    """MAVLink link.

    Attributes:
        connection: pymavlink connection string (``udpout:127.0.0.1:14560``, ``udpin:...``, ``tcp:...``, serial).
        target_system: the vehicle's system id; the companion uses it too (component 191).
            Only messages from this system are listened to.
        target_component: the vehicle's component (1, MAV_COMP_ID_AUTOPILOT1); only
            messages from it are listened to.
        source_component: the companion's component (191, MAV_COMP_ID_ONBOARD_COMPUTER).
        profile: ``sitl`` or ``autopilot``.
        output: ``hil`` (HIL_ACTUATOR_CONTROLS, the sitl profile's),
            ``set_actuator_control_target``, ``do_set_actuator``, ``ardupilot_lua``
            (SET_ACTUATOR_CONTROL_TARGET read by the bundled ArduPilot Lua script) or
            ``px4_zenoh`` (PX4's Zenoh bridge, :mod:`companion.runtime.px4_zenoh`; then
            ``connection`` names the Zenoh router) for the autopilot profile.
        heartbeat_period_s: HEARTBEAT period, s.
        require_position: autopilot profile: emit frames only once a
            LOCAL_POSITION_NED has arrived (the tri-rotor needs position).
        position_max_age_s: autopilot profile: an ATTITUDE is paired with the newest
            LOCAL_POSITION_NED only when that is at most this much older (s, by the
            vehicle's ``time_boot_ms``) and not newer (a newer one is from before a reboot).
        drain_after_frame_s: once a state frame is complete, how long (s) the link
            keeps reading queued input before handing the frame over (a newer
            frame behind it is returned too); bounds the delay other traffic adds.
        signing: MAVLink 2 signing (key file, ``required``/``optional``), or ``None``
            for an unsigned link. The key itself never appears in the config.
        stream_rate_hz: autopilot profile: rate (Hz) asked for ATTITUDE and LOCAL_POSITION_NED.
        bench: autopilot profile, propellers off: send actuator commands while disarmed.
        force_output: autopilot profile: send on a route the identified firmware is known
            to ignore (a warning instead of a refusal).
    """

    connection: str = "udpout:127.0.0.1:14560"
    target_system: int = 1
    target_component: int = 1
    source_component: int = 191
    profile: str = "sitl"
    output: str = "hil"
    heartbeat_period_s: float = 1.0
    require_position: bool = False
    position_max_age_s: float = 0.2
    drain_after_frame_s: float = 0.0002
    signing: SigningConfig | None = None
    stream_rate_hz: float = 250.0
    bench: bool = False
    force_output: bool = False

    def __post_init__(self) -> None:
        if not (self.stream_rate_hz > 0 and math.isfinite(self.stream_rate_hz)):
            raise ValueError(f"stream rate must be positive, got {self.stream_rate_hz} Hz")
        if not (self.position_max_age_s > 0 and math.isfinite(self.position_max_age_s)):
            raise ValueError(
                f"position_max_age_s must be a positive number of seconds, got "
                f"{self.position_max_age_s}"
            )
        if not 0 <= self.drain_after_frame_s <= 0.01:
            raise ValueError(
                f"drain_after_frame_s must be in [0, 0.01] s, got {self.drain_after_frame_s}"
            )
        if self.profile not in PROFILES:
            raise ValueError(f"unknown profile {self.profile!r} (one of {', '.join(PROFILES)})")
        if self.output not in OUTPUTS:
            raise ValueError(f"unknown output {self.output!r} (one of {', '.join(OUTPUTS)})")
        if self.profile == "sitl" and self.output != "hil":
            raise ValueError("the sitl profile sends HIL_ACTUATOR_CONTROLS (output 'hil')")
        if self.profile == "autopilot" and self.output == "hil":
            raise ValueError(
                "the autopilot profile sends set_actuator_control_target, do_set_actuator, "
                "ardupilot_lua or px4_zenoh"
            )
        if not 1 <= self.target_system <= 255:
            raise ValueError(f"target system must be 1..255, got {self.target_system}")
        if not 0 <= self.target_component <= 255:
            raise ValueError(f"target component must be 0..255, got {self.target_component}")


@dataclass(frozen=True)
class FailsafeConfig:
    """Failsafe triggers and the safe output.

    Attributes:
        state_timeout_s: no fresh state for this long (s) enters failsafe.
        max_tilt_rad: |roll| or |pitch| beyond this (rad) is out of envelope.
        max_rate_rad_s: any body rate beyond this (rad/s) is out of envelope.
        max_speed_m_s: any velocity component beyond this (m/s) is out of envelope.
        max_distance_m: any position component beyond this (m) is out of envelope.
        hover_hold_s: tri-rotor: time (s) the safe output holds hover trim before descending.
        descent_thrust_fraction: tri-rotor: thrust during the descent as a fraction of
            hover thrust (0.97 gives about 0.3 m/s^2 downwards).
    """

    state_timeout_s: float = 0.1
    max_tilt_rad: float = 1.0
    max_rate_rad_s: float = 10.0
    max_speed_m_s: float = 20.0
    max_distance_m: float = 1000.0
    hover_hold_s: float = 1.0
    descent_thrust_fraction: float = 0.97

    def __post_init__(self) -> None:
        if not self.state_timeout_s > 0:
            raise ValueError(f"state timeout must be positive, got {self.state_timeout_s} s")
        if not 0 < self.descent_thrust_fraction <= 1:
            raise ValueError(
                f"descent thrust fraction must be in (0, 1], got {self.descent_thrust_fraction}"
            )


@dataclass(frozen=True)
class LoopConfig:
    """The control loop.

    Attributes:
        vehicle: ``trirotor`` or ``quadrotor`` (the trainer): the bundled vehicle, or the
            family of ``vehicle_file``.
        vehicle_file: path of the vehicle file (:mod:`vehicle_defs`) the companion's
            nominal model and limits come from; ``None`` for the bundled ``vehicle``.
        design_file: a saved design (``ffb design synthesize --out``) to fly instead of
            synthesising with the paper's weights at start-up; ``None`` to synthesise.
        mode: ``ffb`` (feedforward/feedback) or ``fb`` (feedback only, same K).
        rate_hz: loop rate, Hz (the controller is discretised at it).
        duration_s: run length in plant time, s (``None``: until stopped).
        lockstep: the plant waits for every answer (deterministic); otherwise real time.
        first_state_timeout_s: wall time (s) to wait for the first state before giving up.
        lost_link_abort_s: wall time (s) without any state after which the run ends
            with an error (the failsafe output is sent meanwhile).
        prewarp_rad_s: Tustin prewarping frequency, rad/s (``None``: plain Tustin).
        antiwindup_gain: scale (0..1) of the observer-form anti-windup gain (0 disables;
            see :mod:`companion.runtime.controller`).
        record: keep the full time series in memory (``RunResult.log``, for plots); the
            summary is streamed in bounded memory either way.
        actuator_source: tri-rotor: ``measured`` (FFB_ACTUATOR_STATE when present) or
            ``estimate`` (the companion's actuator model driven by its commands).
        settle_s: plant time (s) after which the summary's model match is measured.
        loop_delay_s: the loop delay (s, ``ffb`` mode only) the feedback's nominal output
            is matched to: the feedback compares the measured output with the nominal
            output of this long before (:mod:`companion.runtime.controller`); 0 (default)
            flies the designed wiring.
    """

    vehicle: str = "trirotor"
    vehicle_file: str | None = None
    design_file: str | None = None
    mode: str = "ffb"
    rate_hz: float = 250.0
    duration_s: float | None = 25.0
    lockstep: bool = False
    first_state_timeout_s: float = 10.0
    lost_link_abort_s: float = 10.0
    prewarp_rad_s: float | None = None
    antiwindup_gain: float = 1.0
    record: bool = True
    actuator_source: str = "measured"
    settle_s: float = 2.0
    loop_delay_s: float = 0.0
    failsafe: FailsafeConfig = field(default_factory=FailsafeConfig)

    def __post_init__(self) -> None:
        if self.vehicle not in VEHICLES:
            raise ValueError(f"unknown vehicle {self.vehicle!r} (one of {', '.join(VEHICLES)})")
        if self.mode not in MODES:
            raise ValueError(f"unknown mode {self.mode!r} (one of {', '.join(MODES)})")
        if not (self.rate_hz > 0 and math.isfinite(self.rate_hz)) or self.rate_hz > 2000:
            raise ValueError(f"loop rate must be in (0, 2000] Hz, got {self.rate_hz}")
        if self.duration_s is not None and not (
            self.duration_s > 0 and math.isfinite(self.duration_s)
        ):
            raise ValueError(f"duration must be positive, got {self.duration_s} s")
        check_loop_delay(self.loop_delay_s, self.mode)
        if not 0 <= self.antiwindup_gain <= 1:
            raise ValueError(f"anti-windup gain must be in [0, 1], got {self.antiwindup_gain}")

    @property
    def dt(self) -> float:
        """Loop period, s."""
        return 1.0 / self.rate_hz
