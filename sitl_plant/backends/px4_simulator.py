"""The plant as PX4's simulator: PX4's ``simulator_mavlink`` protocol over TCP, in lockstep.

PX4 SITL (an airframe without SIH, e.g. ``PX4_SYS_AUTOSTART=10016``) connects as a TCP
client to its simulator on port ``4560 + instance``; this module is that simulator
around :class:`sitl_plant.plant.Plant`, listening on 127.0.0.1 by default.

Per physics step of PX4's sensor period (:attr:`Px4SimulatorConfig.sensor_period_us`,
4 ms = 250 Hz, PX4's ``IMU_INTEG_RATE`` in SITL) the plant sends

* ``HIL_SENSOR`` (id 0): accelerometer specific force and gyro in body FRD, magnetometer
  (gauss, body FRD), static pressure (hPa), differential pressure (hPa, 0), pressure
  altitude (m) and temperature (degC), every field marked in ``fields_updated``. Its
  ``time_usec`` *is* PX4's clock (lockstep): PX4 sets its clock to it and runs its
  modules up to that time. It is the plant time of the readings plus one sensor period,
  so PX4's clock starts at 4000 us, never at 0 (PX4's "no time yet");
* ``HIL_GPS`` at :attr:`Px4SimulatorConfig.gps_rate_hz` (10 Hz) of plant time: 3D fix,
  latitude/longitude/altitude from the home point, eph/epv, NED velocity, course,
  satellites;
* ``HIL_STATE_QUATERNION`` (ground truth) at the interval PX4 asks for with
  ``MAV_CMD_SET_MESSAGE_INTERVAL`` (its first message after the HEARTBEAT asks for 5 ms);
* ``HEARTBEAT`` once per wall second;

all from the one sensor model (:mod:`sitl_plant.sensors`, with the plant's sensor
noise). PX4 answers a step with ``HIL_ACTUATOR_CONTROLS`` once its controllers have run
on it. Lockstep: before PX4's first answer (while it boots) the steps are paced at the
configured speed without waiting; from the first answer on, each step waits for the
answer to the step just sent (its ``time_usec`` is PX4's clock, the step's own stamp),
applies its controls for one sensor period and sends the next step. Steps are paced to
real time (``speed`` 1) by default, and a step waits for its answer until the next step
is due plus :attr:`Px4SimulatorConfig.answer_timeout_s` (10 ms), never longer: an answer
missing by then is counted (``answers_missed``) and the next step runs on the last
controls. That keeps PX4's clock on wall time when its answers depend on something
outside the lockstep: in OFFBOARD with direct actuators PX4 answers when the
companion's ActuatorMotors arrive (over Zenoh, on wall time), not when its own
controllers have run. Unpaced (``speed`` None, tests), a step waits
``answer_timeout_s`` from its sending.

Actuator outputs: ``HIL_ACTUATOR_CONTROLS.controls[i]`` is PX4's actuator *output* ``i + 1``
(the output whose function is ``PWM_MAIN_FUNC{i+1}``), scaled by PX4 from that output's
PWM (``PWM_MAIN_MIN{i+1}`` .. ``PWM_MAIN_MAX{i+1}``) to ``[0, 1]`` for a motor that is not
reversible and to ``[-1, 1]`` for everything else. The vehicle file's output map
(:attr:`vehicle_defs.VehicleFile.outputs`) says where each actuator is wired: output
``channel`` carries the actuator, with function Motor ``px4_index`` or Servo ``px4_index``
(the airframe ``ffb export px4-airframe`` writes sets exactly that). The plant turns
the value back into the output's PWM and reads the actuator's normalised setpoint from it
(:meth:`vehicle_defs.outputs.Output.normalised`), so a reversed output reads as wired.
Values outside PX4's range are clamped and counted; a non-finite value is counted as
malformed and the whole answer dropped (the previous controls hold).

PX4 going away (the TCP connection closing) ends the session; the plant keeps listening,
and the next connection (PX4 restarted) starts a new session on a freshly reset plant,
logged as such. Malformed input (bad CRC, truncated frames) is counted and dropped.

A free-flying vehicle (the tri-rotor) starts at rest on the ground at the home point
with its motors stopped, with the plant's ground contact on
(:attr:`~sitl_plant.plant.PlantConfig.ground_contact`): a gentle touchdown rests on the
ground (it reads as supported: the accelerometer measures ``-g``), a harder one is the
plant's crash.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import select
import socket
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

from mavlink_defs import load_dialect
from sitl_plant.plant import Plant, PlantConfig
from sitl_plant.sensors import SensorConfig, SensorModel, SensorReadings
from sitl_plant.uncertainty import SensorNoiseSpec
from sitl_plant.vehicles import vehicle_spec
from vehicle_defs.outputs import Output

_log = logging.getLogger(__name__)

#: ``HIL_SENSOR.fields_updated`` bits (PX4's ``SensorSource``): accel xyz, gyro xyz,
#: mag xyz, abs pressure, diff pressure, pressure altitude, temperature.
FIELDS_ACCEL = 0b111
FIELDS_GYRO = 0b111 << 3
FIELDS_MAG = 0b111 << 6
FIELDS_BARO = (1 << 9) | (1 << 11) | (1 << 12)
FIELDS_DIFF_PRESSURE = 1 << 10
FIELDS_ALL = FIELDS_ACCEL | FIELDS_GYRO | FIELDS_MAG | FIELDS_BARO | FIELDS_DIFF_PRESSURE
#: The 16 entries of ``HIL_ACTUATOR_CONTROLS.controls``.
N_CONTROLS = 16
#: GPS quality reported in HIL_GPS: eph, epv (cm), satellites.
GPS_EPH_CM, GPS_EPV_CM, GPS_SATELLITES = 30, 40, 12
GPS_FIX_3D = 3
#: Paced: a step later than this (wall s) re-anchors the schedule instead of catching up.
SLIP_S = 0.02
#: The sensor noise the plant serves PX4 when none is configured: PX4 flags a sensor whose
#: readings repeat exactly as stale, so noise-free readings never pass its preflight
#: checks. Standard deviations of the order of a SITL IMU's at 250 Hz: gyro 0.003 rad/s,
#: position 0.01 m, velocity 0.01 m/s, accel 0.03 m/s^2, static pressure 1 Pa, field 0.002 gauss.
PX4_SENSOR_NOISE = SensorNoiseSpec(
    rate_rad_s=0.003,
    position_m=0.01,
    velocity_m_s=0.01,
    accel_m_s2=0.03,
    baro_pa=1.0,
    mag_gauss=0.002,
)


@dataclass(frozen=True)
class Px4SimulatorConfig:
    """How the plant serves PX4 as its simulator.

    Attributes:
        host: address to listen on (loopback by default).
        port: TCP port (PX4 instance ``i`` connects to ``4560 + i``); 0 picks a free one.
        sensor_period_us: plant time per step, us (PX4 SITL integrates its IMU at 250 Hz).
        gps_rate_hz: HIL_GPS rate in plant time, Hz (a divisor of the step rate).
        home: (latitude deg, longitude deg, altitude m AMSL) of the home point.
        speed: plant seconds per wall second (1 = real time); None = unpaced (as fast as
            PX4 answers; only for tests against a fake PX4).
        answer_timeout_s: wall seconds a step waits for PX4's HIL_ACTUATOR_CONTROLS beyond
            the time the next step is due (paced) or from its sending (unpaced).
        duration_s: end a session after this much plant time, s; None = until PX4 leaves.
        sessions: stop after this many PX4 connections; None = serve until stopped.
        system, component: the simulator's MAVLink ids.
    """

    host: str = "127.0.0.1"
    port: int = 4560
    sensor_period_us: int = 4000
    gps_rate_hz: float = 10.0
    home: tuple[float, float, float] = SensorConfig().home
    speed: float | None = 1.0
    answer_timeout_s: float = 0.01
    duration_s: float | None = None
    sessions: int | None = None
    system: int = 1
    component: int = 51

    def __post_init__(self) -> None:
        if not (0 <= self.port <= 65535):
            raise ValueError(f"port must be within 0..65535, got {self.port!r}")
        if not (isinstance(self.sensor_period_us, int) and self.sensor_period_us > 0):
            raise ValueError(
                f"sensor_period_us must be a positive integer (us), got {self.sensor_period_us!r}"
            )
        steps_per_gps = 1e6 / (self.gps_rate_hz * self.sensor_period_us)
        if not (math.isfinite(steps_per_gps) and steps_per_gps >= 1):
            raise ValueError(
                f"gps_rate_hz must be > 0 and at most the step rate, got {self.gps_rate_hz!r}"
            )
        if abs(steps_per_gps - round(steps_per_gps)) > 1e-9:
            raise ValueError(
                f"gps_rate_hz {self.gps_rate_hz} must divide the step rate "
                f"{1e6 / self.sensor_period_us:g} Hz"
            )
        if self.speed is not None and not (math.isfinite(self.speed) and self.speed > 0):
            raise ValueError(f"speed must be > 0 (or None: unpaced), got {self.speed!r}")
        if not (math.isfinite(self.answer_timeout_s) and self.answer_timeout_s > 0):
            raise ValueError(f"answer_timeout_s must be > 0, got {self.answer_timeout_s!r}")
        if self.duration_s is not None and not (
            math.isfinite(self.duration_s) and self.duration_s >= 0
        ):
            raise ValueError(f"duration_s must be >= 0 s, got {self.duration_s!r}")
        if self.sessions is not None and self.sessions < 1:
            raise ValueError(f"sessions must be >= 1, got {self.sessions!r}")
        SensorConfig(home=self.home)  # validates the home point

    @property
    def steps_per_gps(self) -> int:
        """Steps between two HIL_GPS messages."""
        return round(1e6 / (self.gps_rate_hz * self.sensor_period_us))


# ---- actuator outputs (pure) -----------------------------------------------------------


def output_value_range(output: Output) -> tuple[float, float]:
    """The range of PX4's simulated value of ``output``: ``(0, 1)`` for a motor that is not
    reversible (its normalised range starts at 0), ``(-1, 1)`` for everything else."""
    if output.px4_group == "motor" and output.norm_min >= 0.0:
        return 0.0, 1.0
    return -1.0, 1.0


def output_to_setpoint(output: Output, value: float) -> float:
    """The normalised setpoint an actuator wired as ``output`` reads from PX4's value
    (clamped to :func:`output_value_range` first): the value back to the output's PWM
    (``min(pwm)`` .. ``max(pwm)``, as PX4's ``PWM_MAIN_MIN``/``MAX``), then
    :meth:`Output.normalised`."""
    lo, hi = output_value_range(output)
    v = min(max(value, lo), hi)
    pwm_lo = min(output.pwm_min_us, output.pwm_max_us)
    pwm_hi = max(output.pwm_min_us, output.pwm_max_us)
    pwm = pwm_lo + (v - lo) / (hi - lo) * (pwm_hi - pwm_lo)
    return output.normalised(pwm)


@dataclass(frozen=True)
class MappedControls:
    """One HIL_ACTUATOR_CONTROLS read through the output map.

    Attributes:
        setpoints: normalised actuator setpoints in wire order (``None``: dropped).
        clamped: an output used by the map was outside PX4's range.
        reason: why the answer was dropped ("" when it was not).
    """

    setpoints: tuple[float, ...] | None
    clamped: bool = False
    reason: str = ""


def map_controls(controls: Sequence[float], outputs: Sequence[Output]) -> MappedControls:
    """Normalised setpoints (wire order) of ``HIL_ACTUATOR_CONTROLS.controls`` through the
    output map: actuator ``k`` reads ``controls[outputs[k].channel - 1]``."""
    if len(controls) != N_CONTROLS:
        return MappedControls(None, reason=f"{len(controls)} controls, expected {N_CONTROLS}")
    out: list[float] = []
    clamped = False
    for o in outputs:
        if o.channel > N_CONTROLS:
            return MappedControls(
                None, reason=f"{o.actuator} is on output {o.channel}, beyond PX4's {N_CONTROLS}"
            )
        value = float(controls[o.channel - 1])
        if not math.isfinite(value):
            return MappedControls(
                None, reason=f"non-finite control {value} on output {o.channel} ({o.actuator})"
            )
        lo, hi = output_value_range(o)
        clamped = clamped or not (lo <= value <= hi)
        out.append(output_to_setpoint(o, value))
    return MappedControls(tuple(out), clamped)


# ---- a vehicle that can rest on the ground --------------------------------------------------


# ---- the server -------------------------------------------------------------------------------


@dataclass
class Px4SimulatorCounters:
    """What happened on the simulator link (all sessions)."""

    sessions: int = 0
    steps: int = 0
    answers: int = 0
    answers_missed: int = 0
    stale_answers: int = 0
    clamped: int = 0
    malformed: int = 0
    ignored: int = 0
    interval_requests: int = 0
    slips: int = 0  # paced: times the steps fell more than SLIP_S behind the wall clock


class Px4SimulatorServer:
    """Serves PX4 (one connection at a time) until ``stop`` is set or ``sessions`` have ended.

    ``on_step(t_us, readings, setpoints)``, if given, sees every step after its physics
    ran: the plant time reached (us), the sensor readings sent for it, the normalised
    setpoints applied during it.
    """

    def __init__(
        self,
        plant_config: PlantConfig,
        config: Px4SimulatorConfig,
        stop: threading.Event | None = None,
        on_step: Callable[[int, SensorReadings, Sequence[float]], None] | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        substeps = config.sensor_period_us * plant_config.physics_rate_hz / 1e6
        if abs(substeps - round(substeps)) > 1e-9 or round(substeps) < 1:
            raise ValueError(
                f"the sensor period ({config.sensor_period_us} us) must be a whole number of "
                f"physics steps ({plant_config.physics_rate_hz} Hz)"
            )
        self.substeps = round(substeps)
        self.pc = self._landed_start(plant_config)
        self.cfg = config
        self.stop = stop or threading.Event()
        self.on_step = on_step
        self.clock = clock
        self.dialect = load_dialect()
        self.counters = Px4SimulatorCounters()
        self.plant = self._new_plant()
        self.outputs = self.plant.spec.vehicle.outputs
        self._listener = socket.create_server((config.host, config.port))
        self._listener.setblocking(False)

    @staticmethod
    def _landed_start(pc: PlantConfig) -> PlantConfig:
        """A free-flying vehicle starts on the ground at the home point unless told otherwise;
        without configured sensor noise the readings get :data:`PX4_SENSOR_NOISE`."""
        spec = vehicle_spec(pc.vehicle, pc.vehicle_file, dict(pc.vehicle_scale))
        if spec.has_ground:  # an autopilot's vehicle stands on the ground until it takes off
            start = (0.0, 0.0, 0.0) if pc.initial_position is None else pc.initial_position
            pc = dataclasses.replace(pc, initial_position=start, ground_contact=True)
        if not (pc.noise.enabled or pc.noise.instruments_enabled):
            _log.info(
                "no sensor noise configured: PX4's simulator readings get %s", PX4_SENSOR_NOISE
            )
            pc = dataclasses.replace(pc, noise=PX4_SENSOR_NOISE)
        return pc

    def _new_plant(self) -> Plant:
        plant = Plant(self.pc)
        if plant.spec.has_ground:  # motors stopped, servos centred: PX4 starts disarmed
            plant.x[12:18] = [0.0] * 6
            plant.on_ground = plant.spec.outputs(plant.x)[8] <= 0.0
        return plant

    @property
    def address(self) -> tuple[str, int]:
        """The listening address (host, port)."""
        host, port = self._listener.getsockname()[:2]
        return host, port

    def close(self) -> None:
        """Close the listening socket."""
        self._listener.close()

    # ---- connections ------------------------------------------------------------------

    def run(self) -> int:
        """Serve PX4 connections until stopped (or ``sessions`` reached). Returns 0."""
        try:
            while not self.stop.is_set():
                conn = self._accept(0.1)
                if conn is None:
                    continue
                self.serve(conn)
                if self.cfg.sessions is not None and self.counters.sessions >= self.cfg.sessions:
                    break
        finally:
            self.close()
            c = self.counters
            _log.info(
                "PX4 simulator stopped: %d sessions, %d steps, %d answers (%d missed, %d stale), "
                "%d clamped, %d malformed, %d ignored",
                c.sessions,
                c.steps,
                c.answers,
                c.answers_missed,
                c.stale_answers,
                c.clamped,
                c.malformed,
                c.ignored,
            )
        return 0

    def _accept(self, timeout: float) -> socket.socket | None:
        ready, _, _ = select.select([self._listener], [], [], timeout)
        if not ready:
            return None
        try:
            conn, addr = self._listener.accept()
        except BlockingIOError:
            return None
        conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        _log.info("PX4 connected from %s:%d", *addr[:2])
        return conn

    def serve(self, conn: socket.socket) -> None:
        """One PX4 session on ``conn`` (a fresh plant when it is not the first); closes it."""
        if self.counters.sessions > 0:
            self.plant = self._new_plant()
            _log.warning("PX4 connected again: plant reset to its initial state")
        self.counters.sessions += 1
        session = _Session(self, conn)
        try:
            session.run()
        finally:
            conn.close()
        _log.warning(
            "PX4 session %d ended at plant time %.3f s (%s)",
            self.counters.sessions,
            session.t_us / 1e6,
            session.end_reason,
        )


class _Session:
    """One PX4 connection: the lockstep loop."""

    def __init__(self, server: Px4SimulatorServer, conn: socket.socket) -> None:
        self.s = server
        self.conn = conn
        d = server.dialect
        self.d = d
        self.mav = d.MAVLink(None, srcSystem=server.cfg.system, srcComponent=server.cfg.component)
        self.mav.robust_parsing = True
        self.sensors = SensorModel(server.plant, SensorConfig(home=server.cfg.home))
        spec = server.plant.spec
        self.scale = spec.scale
        self.setpoints: tuple[float, ...] = tuple(0.0 for _ in spec.scale)
        self.t_us = 0  # plant time of the last step sent
        self.k = 0  # steps sent
        self.answered_k = 0  # the step whose answer arrived last
        self.first_answer = False
        self.hsq_interval_us = math.inf  # HIL_STATE_QUATERNION: until PX4 asks
        self.hsq_next_us = 0.0
        self.end_reason = "stopped"
        self._closed = False
        self._next_heartbeat = -math.inf

    # -- I/O
    def send(self, msgs: Sequence[Any]) -> None:
        buf = b"".join(m.pack(self.mav) for m in msgs)
        try:
            self.conn.sendall(buf)
        except OSError as exc:
            self._closed = True
            self.end_reason = f"send failed: {exc}"

    def receive(self, timeout: float) -> None:
        """Read and handle what PX4 sent within ``timeout`` wall seconds."""
        try:
            ready, _, _ = select.select([self.conn], [], [], max(0.0, timeout))
        except (OSError, ValueError) as exc:
            self._closed, self.end_reason = True, f"socket error: {exc}"
            return
        if not ready:
            return
        try:
            data = self.conn.recv(65536)
        except (ConnectionError, OSError) as exc:
            self._closed, self.end_reason = True, f"connection lost: {exc}"
            return
        if not data:
            self._closed, self.end_reason = True, "PX4 closed the connection"
            return
        for msg in self.mav.parse_buffer(data) or []:
            self.handle(msg)

    def handle(self, msg: Any) -> None:
        c = self.s.counters
        name = msg.get_type()
        if name == "BAD_DATA":
            c.malformed += 1
            _log.debug("malformed input from PX4: %s", getattr(msg, "reason", ""))
        elif name == "HIL_ACTUATOR_CONTROLS":
            self.answer(msg)
        elif name == "COMMAND_LONG" and msg.command == self.d.MAV_CMD_SET_MESSAGE_INTERVAL:
            self.set_interval(msg)
        else:
            c.ignored += 1

    def set_interval(self, msg: Any) -> None:
        d = self.d
        self.s.counters.interval_requests += 1
        result = d.MAV_RESULT_ACCEPTED
        if int(msg.param1) != d.MAVLINK_MSG_ID_HIL_STATE_QUATERNION:
            result = d.MAV_RESULT_UNSUPPORTED
        elif msg.param2 == -1:
            self.hsq_interval_us = math.inf
        elif msg.param2 > 0 and math.isfinite(msg.param2):
            self.hsq_interval_us = float(msg.param2)
            self.hsq_next_us = 0.0
        elif msg.param2 == 0:
            self.hsq_interval_us = math.inf  # no default rate of its own
        else:
            result = d.MAV_RESULT_DENIED
        _log.info("PX4 asks for message %d every %g us", int(msg.param1), msg.param2)
        self.send(
            [
                d.MAVLink_command_ack_message(
                    msg.command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()
                )
            ]
        )

    def answer(self, msg: Any) -> None:
        c = self.s.counters
        mapped = map_controls(msg.controls, self.s.outputs)
        if mapped.setpoints is None:
            c.malformed += 1
            _log.warning("HIL_ACTUATOR_CONTROLS dropped: %s", mapped.reason)
            return
        c.answers += 1
        if mapped.clamped:
            c.clamped += 1
        self.setpoints = mapped.setpoints
        self.first_answer = True
        if int(msg.time_usec) >= self.t_us:
            self.answered_k = self.k
        else:
            c.stale_answers += 1

    # -- the loop
    def run(self) -> None:
        s = self.s
        cfg = s.cfg
        wall0 = s.clock()
        end_us = None if cfg.duration_s is None else round(cfg.duration_s * 1e6)
        self.receive(0.0)  # PX4's HEARTBEAT and interval request, if already there
        while not s.stop.is_set() and not self._closed:
            if end_us is not None and self.t_us >= end_us:
                self.end_reason = f"duration {cfg.duration_s} s reached"
                break
            self.step()
            if self._closed:
                break
            if self.first_answer:
                now = s.clock()
                due = now if cfg.speed is None else wall0 + self.t_us / 1e6 / cfg.speed
                deadline = max(now, due) + cfg.answer_timeout_s
                while self.answered_k < self.k and not self._closed and not s.stop.is_set():
                    left = deadline - s.clock()
                    if left <= 0:
                        s.counters.answers_missed += 1
                        _log.debug("no answer to the step at %d us", self.t_us)
                        break
                    self.receive(left)
            if cfg.speed is not None:
                target = wall0 + self.t_us / 1e6 / cfg.speed
                while not self._closed:
                    left = target - s.clock()
                    if left <= 0:
                        break
                    self.receive(left)
                if s.clock() - target > SLIP_S:  # behind (PX4 was slow): re-anchor, never race
                    wall0 = s.clock() - self.t_us / 1e6 / cfg.speed
                    s.counters.slips += 1
            else:
                self.receive(0.0)

    def step(self) -> None:
        """Advance the physics one sensor period on the current controls (not before the
        first step), then send the sensor messages of the new time."""
        s = self.s
        plant = s.plant
        if self.k > 0:
            u = [a * b for a, b in zip(self.setpoints, self.scale)]
            for _ in range(s.substeps):  # one at a time: a rest on the ground per substep
                plant.advance(u, 1)
        self.k += 1
        self.t_us = self.k * s.cfg.sensor_period_us  # plant time + one period (see module doc)
        readings = self.sensors.read()
        msgs = [self.hil_sensor(readings)]
        if (self.k - 1) % s.cfg.steps_per_gps == 0:
            msgs.append(self.hil_gps(readings))
        if self.t_us >= self.hsq_next_us and math.isfinite(self.hsq_interval_us):
            msgs.append(self.hil_state_quaternion(readings))
            self.hsq_next_us = max(self.hsq_next_us + self.hsq_interval_us, self.t_us + 1)
        now = s.clock()
        if now >= self._next_heartbeat:
            self._next_heartbeat = now + 1.0
            msgs.append(self.heartbeat())
        self.send(msgs)
        s.counters.steps += 1
        if s.on_step is not None:
            s.on_step(self.t_us, readings, self.setpoints)

    # -- messages
    def hil_sensor(self, r: SensorReadings) -> Any:
        return self.d.MAVLink_hil_sensor_message(
            self.t_us,
            *r.accel,
            *r.gyro,
            *r.mag,
            r.pressure_hpa,
            r.diff_pressure_pa / 100.0,
            r.pressure_alt_m,
            r.temperature_c,
            FIELDS_ALL,
            0,
        )

    def hil_gps(self, r: SensorReadings) -> Any:
        vn, ve, vd = r.velocity_ned
        return self.d.MAVLink_hil_gps_message(
            self.t_us,
            GPS_FIX_3D,
            round(r.lat_deg * 1e7),
            round(r.lon_deg * 1e7),
            round(r.alt_m * 1e3),
            GPS_EPH_CM,
            GPS_EPV_CM,
            min(round(r.ground_speed * 100), 65534),
            _int16(vn * 100),
            _int16(ve * 100),
            _int16(vd * 100),
            min(round(r.course_deg * 100), 35999),
            GPS_SATELLITES,
            0,
            0,
        )

    def hil_state_quaternion(self, r: SensorReadings) -> Any:
        vn, ve, vd = r.velocity_ned
        speed = math.sqrt(vn * vn + ve * ve + vd * vd)
        # accelerations in mG: specific force in body FRD, as an accelerometer reads it
        mg = [_int16(a / 9.80665 * 1000.0) for a in r.accel]
        return self.d.MAVLink_hil_state_quaternion_message(
            self.t_us,
            list(r.quaternion),
            *r.gyro,
            round(r.lat_deg * 1e7),
            round(r.lon_deg * 1e7),
            round(r.alt_m * 1e3),
            _int16(vn * 100),
            _int16(ve * 100),
            _int16(vd * 100),
            min(round(speed * 100), 65535),
            min(round(speed * 100), 65535),
            *mg,
        )

    def heartbeat(self) -> Any:
        d = self.d
        return d.MAVLink_heartbeat_message(
            d.MAV_TYPE_GENERIC, d.MAV_AUTOPILOT_INVALID, 0, 0, d.MAV_STATE_ACTIVE, 3
        )


def _int16(value: float) -> int:
    return max(-32768, min(32767, round(value)))


__all__ = [
    "MappedControls",
    "Px4SimulatorConfig",
    "Px4SimulatorCounters",
    "Px4SimulatorServer",
    "map_controls",
    "output_to_setpoint",
    "output_value_range",
]
