"""The plant as ArduPilot's JSON physics (``--model JSON`` of ArduPilot SITL).

Protocol (ArduPilot's ``SIM_JSON``), UDP on 127.0.0.1:

* ArduPilot sends each physics step as one datagram from an ephemeral port to
  ``9002 + 10 I`` (``-I``/``--instance I``): little-endian ``<HHI16H>`` (40 bytes,
  magic 18458) or, with ``SERVO_32_ENABLE 1``, ``<HHI32H>`` (72 bytes, magic
  29569): magic, ``frame_rate`` (Hz), ``frame_count``, PWM per output (us, 0 =
  output not driven).
* The physics answers at the datagram's source address with one JSON object
  framed by newlines (``"\\n{...}\\n"``, compact separators): ``timestamp``
  (physics time, s: ArduPilot's clock), ``imu.gyro`` (rad/s, body FRD),
  ``imu.accel_body`` (specific force, m/s^2, body FRD), ``position`` (m, NED
  from home), ``velocity`` (m/s, NED), ``quaternion`` (w, x, y, z, body to NED).
  ArduPilot places the position at its own ``--home``.
* Lockstep: ArduPilot waits for each answer (and resends the same frame about
  every second without one), so it paces the plant; the plant never sleeps.

:class:`JsonPhysics` is the protocol without a socket (one datagram in, the
answer out): a new ``frame_count`` advances the plant by one physics step of
``1 / frame_rate`` s and answers with the readings after it; the same
``frame_count`` again gets the same answer (no second step); a ``frame_count``
below the last one is a restarted ArduPilot: the plant is reset to its initial
state (logged, counted in ``restarts``). A datagram of the wrong size or magic,
a zero ``frame_rate`` or a driven PWM outside 500..2500 us on a used output is
counted in ``malformed`` and dropped (no answer). A ``frame_rate`` change
rebuilds the plant at the new rate carrying the vehicle's state over (the
disturbance and noise streams restart).

PWM to setpoints: each actuator's PWM, on its output of the vehicle file's map
(:attr:`vehicle_defs.VehicleFile.outputs`), is normalised by
:meth:`vehicle_defs.outputs.Output.normalised`, then scaled to physical units
as the plant does for the companion's normalised commands (tri-rotor motor
speed of ``[0, 1]``, servo angle of ``[-1, 1]``; trainer voltage of ``[-1, 1]``).
PWM 0 (ArduPilot does not drive the output: unused channel, or a channel
outside a 16-channel packet) is the safe output: a motor (rotor) at zero speed
(zero voltage), a servo at its neutral (the middle of its range, the PWM midpoint).

:class:`JsonPhysicsServer` puts it on a UDP socket bound to 127.0.0.1.

Pacing: by default ArduPilot paces the lockstep (``--speedup``). At speedup 1 it runs in
bursts (it steps several frames at once, then sleeps: 1000-1400 gaps over 5 ms between
frames in an 8 s flight, the longest 9-16 ms), so its clock, and with it the age of a
command that arrives from outside the lockstep, jumps by several ms. With
``JsonServerConfig.real_time`` (``ffb-sitl --ardupilot-json --json-real-time``) the
server holds each reply to a new step until that step's wall time
(:class:`RealTimePacer`), and ArduPilot is run faster than real time (``--speedup`` or
``SIM_SPEEDUP`` above 1, so that it never sleeps by itself): its clock then follows the
wall clock frame by frame.
"""

from __future__ import annotations

import logging
import math
import socket
import struct
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass, field, replace

from sitl_plant.plant import Plant, PlantConfig
from sitl_plant.sensors import InertialReadings, SensorConfig, SensorModel
from sitl_plant.vehicles import vehicle_spec
from vehicle_defs.outputs import PWM_RANGE_US, Output

_log = logging.getLogger(__name__)

#: ArduPilot's magic of the 16-channel servo packet, and its layout.
MAGIC_16 = 18458
#: ArduPilot's magic of the 32-channel servo packet (``SERVO_32_ENABLE 1``).
MAGIC_32 = 29569
_LAYOUT = {MAGIC_16: struct.Struct("<HHI16H"), MAGIC_32: struct.Struct("<HHI32H")}
_SIZES = {s.size: magic for magic, s in _LAYOUT.items()}  # 40 -> 16 ch, 72 -> 32 ch
#: ArduPilot's default JSON physics port; instance ``I`` adds ``10 I`` (as ``-I`` does).
DEFAULT_PORT = 9002
#: Where the tri-rotor starts by default (earth NWU, m): on the ground at home.
ON_THE_GROUND = (0.0, 0.0, 0.0)
#: ArduPilot's default physics rate (``SIM_RATE_HZ``), Hz.
DEFAULT_RATE_HZ = 1200
INSTANCE_PORT_STEP = 10
#: ArduPilot SITL parameters for a run on this physics. ArduPilot adds its own simulated
#: errors to the gyro the physics sends: ``SIM_DRIFT_SPEED`` (deg/s per minute, default
#: 0.05) ramps a bias on every gyro, reset every ``SIM_DRIFT_TIME`` minutes (default 5).
#: Here the IMU's errors are the plant's sensor model's (``--sensor-noise``), so that drift
#: is off. Left on, it cost ArduCopter 4.6.3's EKF3 1-3 mrad of attitude and 1.5-2 cm/s
#: of horizontal velocity at rest (docs/autopilot.md).
SITL_PARAMETERS: dict[str, float] = {"SIM_DRIFT_SPEED": 0.0}


def sitl_parameter_file() -> str:
    """:data:`SITL_PARAMETERS` as an ArduPilot parameter file (``--defaults``), with why."""
    lines = [
        "# ArduPilot SITL on ffb-sitl --ardupilot-json: the IMU's errors are the plant's",
        "# sensor model's, not ArduPilot's simulated gyro drift. SITL only: not for a vehicle.",
    ]
    lines += [f"{name} {value:g}" for name, value in SITL_PARAMETERS.items()]
    return "\n".join(lines) + "\n"


def json_port(base_port: int, instance: int) -> int:
    """The UDP port of ArduPilot instance ``instance`` (``base_port + 10 instance``)."""
    if instance < 0:
        raise ValueError(f"instance must be >= 0, got {instance}")
    port = base_port + INSTANCE_PORT_STEP * instance
    if not 1 <= port <= 65535:
        raise ValueError(f"JSON port {base_port} + 10 x {instance} = {port} is not a UDP port")
    return port


class MalformedPacket(ValueError):
    """A datagram that is not a usable ArduPilot servo packet (the message says why)."""


@dataclass(frozen=True)
class ServoPacket:
    """One decoded servo packet.

    Attributes:
        frame_rate: physics rate ArduPilot asks for, Hz (> 0).
        frame_count: ArduPilot's frame counter.
        pwm: PWM per output, us (16 or 32 entries; 0 = not driven).
    """

    frame_rate: int
    frame_count: int
    pwm: tuple[int, ...]


def decode_servo_packet(data: bytes) -> ServoPacket:
    """Decode a 16- or 32-channel servo packet.

    Raises:
        MalformedPacket: wrong size, wrong magic for the size, or ``frame_rate`` 0.
    """
    magic = _SIZES.get(len(data))
    if magic is None:
        raise MalformedPacket(
            f"{len(data)}-byte datagram: a servo packet has 40 (16 channels) or 72 (32 channels)"
        )
    fields = _LAYOUT[magic].unpack(data)
    if fields[0] != magic:
        raise MalformedPacket(f"magic {fields[0]} in a {len(data)}-byte datagram, expected {magic}")
    if fields[1] == 0:
        raise MalformedPacket("frame_rate 0 Hz: no physics step to take")
    return ServoPacket(frame_rate=fields[1], frame_count=fields[2], pwm=tuple(fields[3:]))


def encode_servo_packet(packet: ServoPacket) -> bytes:
    """The datagram of ``packet`` (16 or 32 PWM values): what ArduPilot sends."""
    magic = {16: MAGIC_16, 32: MAGIC_32}.get(len(packet.pwm))
    if magic is None:
        raise ValueError(f"a servo packet carries 16 or 32 PWM values, got {len(packet.pwm)}")
    return _LAYOUT[magic].pack(magic, packet.frame_rate, packet.frame_count, *packet.pwm)


def not_driven_normalised(output: Output) -> float:
    """The normalised setpoint of an output ArduPilot does not drive (PWM 0): a motor's
    zero (speed or voltage 0), a servo's neutral (the middle of its range)."""
    if output.px4_group == "servo":
        return 0.5 * (output.norm_min + output.norm_max)
    return min(max(0.0, output.norm_min), output.norm_max)


def output_normalised(output: Output, pwm_us: int) -> float:
    """The normalised setpoint of one output's PWM (us): :meth:`Output.normalised`, or
    :func:`not_driven_normalised` for PWM 0.

    Raises:
        MalformedPacket: a driven PWM outside :data:`vehicle_defs.outputs.PWM_RANGE_US`.
    """
    if pwm_us == 0:
        return not_driven_normalised(output)
    lo, hi = PWM_RANGE_US
    if not lo <= pwm_us <= hi:
        raise MalformedPacket(
            f"PWM {pwm_us} us on channel {output.channel} ({output.actuator}) outside {lo}..{hi} us"
        )
    return output.normalised(pwm_us)


def channel_pwm(output: Output, pwm: Sequence[int]) -> int:
    """The PWM of ``output``'s channel in a packet (0 when the packet has fewer channels)."""
    return pwm[output.channel - 1] if output.channel <= len(pwm) else 0


def pwm_to_normalised(outputs: Sequence[Output], pwm: Sequence[int]) -> list[float]:
    """The normalised setpoints (wire order) of a packet's PWM values through the output map.

    Raises:
        MalformedPacket: a driven PWM outside :data:`vehicle_defs.outputs.PWM_RANGE_US`.
    """
    return [output_normalised(o, channel_pwm(o, pwm)) for o in outputs]


def encode_reply(r: InertialReadings) -> bytes:
    """The JSON answer ``"\\n{...}\\n"`` (compact separators) of a set of readings:
    ``timestamp``, ``imu.gyro``, ``imu.accel_body``, ``position``, ``velocity``,
    ``quaternion`` (every number a finite float, written by :func:`repr`, which is JSON).

    Raises:
        ValueError: a non-finite reading (never sent).
    """
    g, a, p, v, q = r.gyro, r.accel, r.position_ned, r.velocity_ned, r.quaternion
    values = (r.time_s, *g, *a, *p, *v, *q)
    if not math.isfinite(math.fsum(values)) or not all(map(math.isfinite, values)):
        raise ValueError(f"non-finite reading in {values}")
    return (_REPLY_FORMAT % tuple(map(float, values))).encode()


#: The reply with 17 numbers in order (``%r`` of a finite float is a JSON number).
_REPLY_FORMAT = (
    '\n{"timestamp":%r,"imu":{"gyro":[%r,%r,%r],"accel_body":[%r,%r,%r]},'
    '"position":[%r,%r,%r],"velocity":[%r,%r,%r],"quaternion":[%r,%r,%r,%r]}\n'
)


@dataclass
class JsonCounters:
    """What :class:`JsonPhysics` saw (counts since start).

    Attributes:
        packets: datagrams received.
        steps: physics steps taken (one per new frame_count).
        repeats: repeated frame_counts answered again without a step.
        skipped_frames: frame_counts jumped over (lost ArduPilot packets; one step each jump).
        restarts: frame_count went back: ArduPilot restarted, plant reset.
        rate_changes: frame_rate changed: plant rebuilt at the new rate.
        malformed: datagrams dropped as not a usable servo packet.
        nonfinite: answers withheld because a reading was not finite.
    """

    packets: int = 0
    steps: int = 0
    repeats: int = 0
    skipped_frames: int = 0
    restarts: int = 0
    rate_changes: int = 0
    malformed: int = 0
    nonfinite: int = 0


@dataclass
class JsonPhysics:
    """ArduPilot's JSON physics around one plant, without a socket: :meth:`handle`.

    A free-flying vehicle (the tri-rotor) gets ground contact
    (:attr:`PlantConfig.ground_contact`) and starts on the ground at home unless its
    ``initial_position`` says otherwise: it stands there while ArduPilot is disarmed
    and lifts off when its thrust carries it.

    Attributes:
        plant_config: the plant (vehicle, uncertainty, disturbance, noise, seed, start);
            its ``physics_rate_hz`` is replaced by each packet's ``frame_rate``.
        sensor_config: home and earth field of the sensor model.
    """

    plant_config: PlantConfig
    sensor_config: SensorConfig = field(default_factory=SensorConfig)
    compiled: bool = True
    counters: JsonCounters = field(default_factory=JsonCounters)

    def __post_init__(self) -> None:
        self.plant: Plant | None = None
        self.sensors: SensorModel | None = None
        self.rate_hz = 0
        self.last_frame: int | None = None
        self.last_reply = b""
        #: the PWM values (us) of the last packet answered (16 or 32; empty before any)
        self.last_pwm: tuple[int, ...] = ()
        self._time_base_s = 0.0  # plant time before the last rate change
        self._crash_reported = False
        #: why the last dropped datagram was dropped ('' before any)
        self.last_drop_reason = ""
        c = self.plant_config
        spec = vehicle_spec(c.vehicle, c.vehicle_file, dict(c.vehicle_scale))
        if spec.has_ground:  # an autopilot's vehicle stands on the ground until it takes off
            start = c.initial_position if c.initial_position is not None else ON_THE_GROUND
            self.plant_config = replace(c, ground_contact=True, initial_position=start)
        self._outputs = spec.vehicle.outputs
        self._scale = spec.scale
        #: per output: PWM (us) -> physical setpoint, filled as values arrive
        self._setpoint_of: list[dict[int, float]] = [{} for _ in self._outputs]
        # built now at ArduPilot's default rate (compiled kernels loaded before the first
        # packet); the first packet rebuilds it if it asks for another rate
        self.reset(DEFAULT_RATE_HZ)

    @property
    def outputs(self) -> tuple[Output, ...]:
        """The vehicle file's output map (wire order)."""
        return self._outputs

    @property
    def time_s(self) -> float:
        """Physics time of the last answer, s (0 before the first step)."""
        return self._time_base_s + (self.plant.time_s if self.plant is not None else 0.0)

    def setpoints(self, pwm: Sequence[int]) -> list[float]:
        """Physical actuator setpoints (rad/s, rad or V, wire order) of a packet's PWM values:
        :func:`output_normalised` times the plant's wire scale, each value computed once.

        Raises:
            MalformedPacket: a driven PWM outside :data:`vehicle_defs.outputs.PWM_RANGE_US`.
        """
        u = []
        for o, scale, known in zip(self._outputs, self._scale, self._setpoint_of):
            value = channel_pwm(o, pwm)
            setpoint = known.get(value)
            if setpoint is None:
                setpoint = known[value] = output_normalised(o, value) * scale
            u.append(setpoint)
        return u

    def _new_plant(self, rate_hz: int) -> Plant:
        return Plant(replace(self.plant_config, physics_rate_hz=rate_hz), compiled=self.compiled)

    def reset(self, rate_hz: int) -> None:
        """A new plant in its initial state at ``rate_hz`` (the first packet, or a restart)."""
        self.plant = self._new_plant(rate_hz)
        self.sensors = SensorModel(self.plant, self.sensor_config)
        self.rate_hz = rate_hz
        self._time_base_s = 0.0
        self._crash_reported = False

    def _change_rate(self, rate_hz: int) -> None:
        old = self.plant
        assert old is not None
        new = self._new_plant(rate_hz)
        new.x, new.x_filter = list(old.x), list(old.x_filter)
        new.u_applied, new.crash_reason = list(old.u_applied), old.crash_reason
        new.on_ground = old.on_ground
        self._time_base_s += old.time_s
        # ArduPilot walks its rate 1 Hz per frame towards a new SIM_RATE_HZ: one line each
        _log.debug("ArduPilot's frame rate changed from %d to %d Hz", self.rate_hz, rate_hz)
        self.plant, self.rate_hz = new, rate_hz
        self.sensors = SensorModel(new, self.sensor_config)
        self.counters.rate_changes += 1

    def handle(self, data: bytes) -> bytes | None:
        """Answer one datagram: the reply's bytes, or None when it is dropped (counted in
        ``malformed`` or ``nonfinite``, the reason in :attr:`last_drop_reason`)."""
        c = self.counters
        c.packets += 1
        try:
            packet = decode_servo_packet(data)
            u = self.setpoints(packet.pwm)
        except MalformedPacket as exc:
            c.malformed += 1
            self.last_drop_reason = str(exc)
            return None
        last = self.last_frame
        if last is not None and packet.frame_count == last:
            c.repeats += 1
            return self.last_reply
        if last is None:
            if packet.frame_rate != self.rate_hz:
                self.reset(packet.frame_rate)
        elif packet.frame_count < last:
            c.restarts += 1
            _log.warning(
                "ArduPilot restarted (frame_count %d after %d): plant reset to its initial state "
                "(restart %d)",
                packet.frame_count,
                last,
                c.restarts,
            )
            self.reset(packet.frame_rate)
        elif packet.frame_rate != self.rate_hz:
            self._change_rate(packet.frame_rate)
        if last is not None and packet.frame_count > last + 1:
            c.skipped_frames += packet.frame_count - last - 1
        plant, sensors = self.plant, self.sensors
        assert plant is not None and sensors is not None
        plant.step(u)
        c.steps += 1
        self.last_frame = packet.frame_count
        self.last_pwm = packet.pwm
        if plant.crashed and not self._crash_reported:
            self._crash_reported = True
            _log.warning("plant crashed: %s", plant.crash_reason)
        readings = sensors.read_inertial()
        if self._time_base_s:
            readings = _shifted(readings, self._time_base_s)
        try:
            reply = encode_reply(readings)
        except ValueError:
            c.nonfinite += 1
            self.last_drop_reason = (
                f"non-finite reading at t={readings.time_s:.6f} s: answer withheld"
            )
            return None
        self.last_reply = reply
        return reply


def _shifted(r: InertialReadings, dt: float) -> InertialReadings:
    return replace(r, time_s=r.time_s + dt)


class RealTimePacer:
    """When the reply to a physics step at physics time ``t`` (s) may leave: at the wall
    time ``anchor + t`` (monotonic s), the anchor set by the first paced step. A step more
    than ``behind_s`` late moves the anchor (the pace goes on from there: no burst to catch
    up). Pure: :meth:`wait_s` says how long to wait, the caller sleeps."""

    def __init__(self, behind_s: float = 0.05) -> None:
        self.behind_s = behind_s
        self._anchor: float | None = None
        self.held = 0  # replies held back
        self.late = 0  # replies due already, within behind_s
        self.reanchored = 0  # replies more than behind_s late: the anchor moved

    def reset(self) -> None:
        """Start again at the next step (a restarted ArduPilot: its time starts at 0)."""
        self._anchor = None

    def wait_s(self, physics_time_s: float, now: float) -> float:
        """How long (s, >= 0) the reply of the step at ``physics_time_s`` waits at ``now``."""
        if self._anchor is None:
            self._anchor = now - physics_time_s
        wait = self._anchor + physics_time_s - now
        if wait > 0:
            self.held += 1
            return wait
        if wait < -self.behind_s:
            self._anchor = now - physics_time_s
            self.reanchored += 1
        else:
            self.late += 1
        return 0.0


@dataclass(frozen=True)
class JsonServerConfig:
    """Where the JSON physics listens and how long it runs.

    Attributes:
        port: UDP port on 127.0.0.1 (``json_port(9002, instance)`` for ArduPilot's ``-I``).
        duration_s: stop after this much physics time (s); None = until stopped.
        report_per_s: at most this many log lines about dropped datagrams per wall second.
        real_time: hold each reply to a new step until the step's wall time
            (:class:`RealTimePacer`); ArduPilot then runs at a speedup above 1.
    """

    port: int = DEFAULT_PORT
    duration_s: float | None = None
    report_per_s: float = 1.0
    real_time: bool = False


class JsonPhysicsServer:
    """:class:`JsonPhysics` on a UDP socket bound to 127.0.0.1 (bound in the constructor)."""

    def __init__(
        self,
        physics: JsonPhysics,
        config: JsonServerConfig,
        stop: threading.Event | None = None,
    ) -> None:
        self.physics = physics
        self.config = config
        self.stop = stop or threading.Event()
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self.sock.bind(("127.0.0.1", config.port))
        except OSError:
            self.sock.close()
            raise
        self._timeout: float | None = None
        self._next_report = 0.0
        self._unreported = 0
        #: paces the replies to the wall clock while set (``config.real_time``; may be set later)
        self.pacer: RealTimePacer | None = RealTimePacer() if config.real_time else None

    @property
    def address(self) -> tuple[str, int]:
        """The bound (host, port)."""
        host, port = self.sock.getsockname()[:2]
        return host, port

    def serve_one(self, timeout_s: float) -> bool:
        """Wait up to ``timeout_s`` for one datagram and answer it; whether one came.

        A blocking ``recvfrom`` with the kernel's receive timeout (``SO_RCVTIMEO``): one
        system call per datagram (lockstep: there is only ever one waiting), so a step
        costs one receive and one send.
        """
        if self._timeout != timeout_s:
            whole = int(timeout_s)
            self.sock.setsockopt(
                socket.SOL_SOCKET,
                socket.SO_RCVTIMEO,
                struct.pack("ll", whole, int((timeout_s - whole) * 1e6)),
            )
            self._timeout = timeout_s
        try:
            data, addr = self.sock.recvfrom(2048)
        except (BlockingIOError, TimeoutError):  # the receive timeout ran out
            return False
        except OSError as exc:  # e.g. ICMP port unreachable from a vanished sender
            _log.debug("recvfrom: %s", exc)
            return False
        physics = self.physics
        steps, restarts = physics.counters.steps, physics.counters.restarts
        reply = physics.handle(data)
        pacer = self.pacer
        if pacer is not None and reply is not None and physics.counters.steps != steps:
            if physics.counters.restarts != restarts:
                pacer.reset()
            wait = pacer.wait_s(physics.time_s, time.monotonic())
            if wait > 0:
                time.sleep(wait)
        if reply is None:
            self._report(
                f"dropped datagram from {addr[0]}:{addr[1]}: {self.physics.last_drop_reason}"
            )
        else:
            try:
                self.sock.sendto(reply, addr)
            except OSError as exc:
                _log.debug("sendto %s: %s", addr, exc)
        return True

    def _report(self, text: str) -> None:
        now = time.monotonic()
        if now >= self._next_report:
            more = f" (+{self._unreported} more since the last report)" if self._unreported else ""
            _log.warning("%s%s", text, more)
            self._unreported = 0
            self._next_report = now + 1.0 / self.config.report_per_s
        else:
            self._unreported += 1

    def done(self) -> bool:
        """Stopped, or ``duration_s`` of physics time reached."""
        d = self.config.duration_s
        return self.stop.is_set() or (d is not None and self.physics.time_s >= d - 1e-12)

    def run(self) -> int:
        """Serve until stopped or the duration is reached; returns 0."""
        host, port = self.address
        _log.info("ArduPilot JSON physics on udp %s:%d", host, port)
        cpu0, wall0 = time.process_time(), time.monotonic()
        try:
            while not self.done():
                self.serve_one(0.1)
        finally:
            self.finish(time.process_time() - cpu0, time.monotonic() - wall0)
        return 0

    def finish(self, cpu_s: float, wall_s: float) -> None:
        """Log the counters and close the socket."""
        c = self.physics.counters
        _log.info(
            "JSON physics stopped at t=%.3f s: %d packets, %d steps (%.0f per wall s, %.1f us CPU "
            "each), %d repeats, %d skipped frames, %d restarts, %d rate changes, %d malformed, "
            "%d withheld",
            self.physics.time_s,
            c.packets,
            c.steps,
            c.steps / wall_s if wall_s > 0 else math.nan,
            cpu_s / max(c.steps, 1) * 1e6,
            c.repeats,
            c.skipped_frames,
            c.restarts,
            c.rate_changes,
            c.malformed,
            c.nonfinite,
        )
        if self.pacer is not None:
            p = self.pacer
            _log.info(
                "paced to real time: %d replies held, %d late, %d re-anchored",
                p.held, p.late, p.reanchored,
            )  # fmt: skip
        self.sock.close()


__all__ = [
    "DEFAULT_PORT",
    "MAGIC_16",
    "MAGIC_32",
    "JsonCounters",
    "JsonPhysics",
    "JsonPhysicsServer",
    "JsonServerConfig",
    "MalformedPacket",
    "RealTimePacer",
    "SITL_PARAMETERS",
    "ServoPacket",
    "decode_servo_packet",
    "encode_reply",
    "encode_servo_packet",
    "json_port",
    "pwm_to_normalised",
    "sitl_parameter_file",
]
