"""The plant's side of the wire protocol, as pure functions (no sockets, no clock).

Receive path: :func:`receive` turns one datagram (bytes) into a list of
:class:`Command` (a validated, clamped actuator command), :class:`PeerMessage`
(any other message from the companion: it tells the plant where the companion
is) or :class:`Rejected` (with the counter it belongs to and a reason). It
depends only on its arguments, so it can be fuzzed directly. With a
:class:`mavlink_defs.signing.SigningPolicy` every parsed message is
authenticated first (before the sender filter); a signing rejection is a
``REJECTED`` event whose reason starts with
:data:`mavlink_defs.signing.REJECT_PREFIX`.

Who may talk: actuator commands only from the companion's system/component;
from anyone else, or SET_ACTUATOR_CONTROL_TARGET aimed at another system, they
are ``REJECTED`` (``FFB_PLANT_STATUS.commands_rejected``). Any other message
aimed at another system (a ``target_system`` field that is neither 0 nor the
plant's, e.g. COMMAND_LONG) is ``IGNORED``; from anyone but the companion it is
``IGNORED`` too (counted locally, it does not tell the plant where the companion
is), unless :attr:`RxPolicy.ground_stations` is set (an emulated autopilot):
then it is a :class:`PeerMessage` with ``companion`` False, which a ground
station's HEARTBEAT, stream requests and arming commands are.

Send path: :func:`state_frame` builds the three messages of a state frame
(ATTITUDE, LOCAL_POSITION_NED, FFB_ACTUATOR_STATE) from the paper-frame state,
converting to NED/FRD once, here, with :func:`mavlink_defs.frames.flip_axes`.
See docs/CONTRACTS.md for the protocol.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from functools import lru_cache
from types import ModuleType
from typing import Any, NamedTuple

import numpy as np

from mavlink_defs import load_dialect
from mavlink_defs.fastdecode import FastDecoder
from mavlink_defs.fixedframes import FixedFrames
from mavlink_defs.frames import flip_axes
from mavlink_defs.signing import REJECT_PREFIX, SigningPolicy

#: Rejection counters (FFB_PLANT_STATUS fields) plus "ignored" (not counted on the wire).
MALFORMED, REJECTED, IGNORED = "malformed", "rejected", "ignored"
COMMAND_MESSAGES = ("HIL_ACTUATOR_CONTROLS", "SET_ACTUATOR_CONTROL_TARGET")


@dataclass(frozen=True)
class RxPolicy:
    """What the plant accepts.

    Attributes:
        norm_min, norm_max: normalised limits per used control channel.
        lockstep: lockstep mode (a command must echo the awaited state's stamp).
        companion_system, companion_component: the only accepted command source.
        plant_system: the plant's system id (SET_ACTUATOR_CONTROL_TARGET.target_system).
        ground_stations: non-command messages from other systems are
            :class:`PeerMessage` (``companion`` False) instead of ``IGNORED``.
    """

    norm_min: tuple[float, ...]
    norm_max: tuple[float, ...]
    lockstep: bool = False
    companion_system: int = 1
    companion_component: int = 191
    plant_system: int = 1
    ground_stations: bool = False

    def is_companion(self, system: int, component: int) -> bool:
        """Whether a message from ``system``/``component`` comes from the companion."""
        return system == self.companion_system and component == self.companion_component


class StampWindow(NamedTuple):
    """Time stamps (plant time, us) a command may carry right now.

    Lockstep: exactly ``awaited``. Real time: between ``last_accepted`` (the
    newest command already applied; equal is allowed) and ``newest`` (the
    newest state frame published). A named tuple: the plant makes one per
    receive, every control step.
    """

    awaited: int | None
    newest: int
    last_accepted: int = -1


class Command(NamedTuple):
    """A validated actuator command: normalised controls within limits (a named tuple:
    the plant makes one per control step)."""

    time_usec: int
    controls: tuple[float, ...]
    clamped: bool
    source: str  # message name


@dataclass(frozen=True)
class PeerMessage:
    """A well-formed non-command message from the companion (e.g. its HEARTBEAT), or with
    :attr:`RxPolicy.ground_stations` from another system (``companion`` False).

    ``msg`` is the parsed message itself (an emulated autopilot answers COMMAND_LONG).
    """

    name: str
    msg: Any = field(default=None, compare=False, repr=False)
    companion: bool = True


@dataclass(frozen=True)
class Rejected:
    """Something the plant did not apply: ``counter`` is MALFORMED, REJECTED or IGNORED."""

    counter: str
    reason: str


RxEvent = Command | PeerMessage | Rejected


def decode_datagram(data: bytes, dialect: ModuleType | None = None) -> list[Any]:
    """Parse one datagram into MAVLink messages and :class:`Rejected` (malformed) entries.

    A fresh parser per datagram: a truncated packet cannot swallow the next
    datagram's bytes. Unknown message ids, bad CRCs and an empty datagram come
    back as rejections, so every datagram yields at least one entry.
    """
    if not data:  # a zero-length datagram carries nothing, but it is input: count it
        return [Rejected(MALFORMED, "empty datagram")]
    d = dialect or load_dialect()
    data = bytes(data)
    # the companion's commands (one per datagram) without pymavlink's byte-wise parser
    out, used = _command_decoder(d).split(data)
    if used == len(data):
        return out
    parser = d.MAVLink(None, 0, 0)
    parser.robust_parsing = True
    try:
        msgs = parser.parse_buffer(data[used:]) or []
    except Exception as exc:  # the parser must never take the plant down
        return [*out, Rejected(MALFORMED, f"parser error: {exc}")]
    for m in msgs:
        kind = m.get_type()
        if kind == "BAD_DATA":
            out.append(Rejected(MALFORMED, f"bad MAVLink data: {getattr(m, 'reason', '?')}"))
        elif kind.startswith("UNKNOWN_"):  # pymavlink's stand-in for an id outside the dialect
            out.append(Rejected(MALFORMED, f"unknown message id {kind[8:]}"))
        else:
            out.append(m)
    if parser.buf_len() > 0:
        out.append(Rejected(MALFORMED, f"truncated packet ({parser.buf_len()} trailing bytes)"))
    return out


class _Decoded:
    """A message decoded without pymavlink's message object: its fields by name, its type
    and sender (``get_type``, ``get_srcSystem``, ``get_srcComponent``), which is all
    :func:`validate_message` reads of a command."""

    def __init__(self, name: str, system: int, component: int, fields: dict[str, Any]) -> None:
        self.__dict__.update(fields)
        self._name, self._system, self._component = name, system, component

    def get_type(self) -> str:
        return self._name

    def get_srcSystem(self) -> int:  # noqa: N802 (pymavlink's name)
        return self._system

    def get_srcComponent(self) -> int:  # noqa: N802 (pymavlink's name)
        return self._component


def _decoded_commands(data: bytes, dialect: ModuleType) -> list[_Decoded] | None:
    """The commands of a datagram made of command frames only (no message objects built),
    or ``None`` for any other datagram (then :func:`decode_datagram` reads it)."""
    if not data:
        return None
    got = _command_decoder(dialect).fields(bytes(data))
    if got is None:
        return None
    out = []
    for msg_id, system, component, values in got:
        cls = dialect.mavlink_map[msg_id]
        out.append(_Decoded(cls.msgname, system, component, dict(zip(cls.fieldnames, values))))
    return out


@lru_cache(maxsize=4)
def _hil_layout(dialect: ModuleType) -> FixedFrames:
    """The fixed layout of a datagram of one whole HIL_ACTUATOR_CONTROLS in ``dialect``."""
    return FixedFrames(dialect, ("HIL_ACTUATOR_CONTROLS",))


@lru_cache(maxsize=4)
def _command_decoder(dialect: ModuleType) -> FastDecoder:
    """The :class:`FastDecoder` of the actuator command messages of ``dialect``."""
    return FastDecoder(dialect, COMMAND_MESSAGES)


def validate_message(msg: Any, policy: RxPolicy, window: StampWindow) -> RxEvent:
    """Classify one parsed message: a :class:`Command`, a :class:`PeerMessage` or a :class:`Rejected`."""
    name = msg.get_type()
    from_companion = policy.is_companion(msg.get_srcSystem(), msg.get_srcComponent())
    if name not in COMMAND_MESSAGES:
        target = getattr(msg, "target_system", 0)
        listened = from_companion or policy.ground_stations
        if listened and target not in (0, policy.plant_system):
            return Rejected(
                IGNORED, f"ignored {name} aimed at system {target}, not {policy.plant_system}"
            )
        if listened:
            return PeerMessage(name, msg, from_companion)
        return Rejected(
            IGNORED, f"ignored {name} from {msg.get_srcSystem()}/{msg.get_srcComponent()}"
        )
    if not from_companion:
        return _foreign_command(name, msg.get_srcSystem(), msg.get_srcComponent(), policy)
    if name == "SET_ACTUATOR_CONTROL_TARGET":
        if msg.group_mlx != 0:
            return Rejected(REJECTED, f"cmd rejected: group {msg.group_mlx} != 0 ({name})")
        if msg.target_system != policy.plant_system:
            return Rejected(
                REJECTED,
                f"cmd rejected: target system {msg.target_system} != {policy.plant_system}",
            )
    return _checked_command(name, list(msg.controls), int(msg.time_usec), policy, window)


def _foreign_command(name: str, system: int, component: int, policy: RxPolicy) -> Rejected:
    """The rejection of a command from anyone but the companion."""
    return Rejected(
        REJECTED,
        f"cmd rejected: from {system}/{component}, "
        f"not {policy.companion_system}/{policy.companion_component} ({name})",
    )


def _checked_command(
    name: str, controls: list[float], stamp: int, policy: RxPolicy, window: StampWindow
) -> Command | Rejected:
    """A command from the companion: finite controls, the stamp the window allows, then
    the used controls clamped to the policy's limits."""
    n = len(policy.norm_min)
    if not all(map(math.isfinite, controls)):
        return Rejected(REJECTED, f"cmd rejected: non-finite controls ({name}: {controls[:n]})")
    if window.awaited is not None:
        if stamp != window.awaited:
            return Rejected(REJECTED, f"cmd rejected: stamp {stamp} != awaited {window.awaited} us")
    elif stamp > window.newest or stamp < window.last_accepted:
        return Rejected(
            REJECTED,
            f"cmd rejected: stamp {stamp} not in [{window.last_accepted}, {window.newest}] us",
        )
    used = controls[:n]
    clamped = []
    for v, lo, hi in zip(used, policy.norm_min, policy.norm_max):
        x = lo if lo > v else v  # max(v, lo), written out: the builtins cost more than the test
        clamped.append(hi if hi < x else x)  # min(x, hi)
    return Command(stamp, tuple(clamped), clamped != used, name)


def _fixed_layout_command(
    data: bytes, dialect: ModuleType, policy: RxPolicy, window: StampWindow
) -> RxEvent | None:
    """The event of a datagram that is one whole HIL_ACTUATOR_CONTROLS in its fixed layout
    (:class:`FixedFrames`), as :func:`validate_message` classifies it; ``None`` for any
    other datagram."""
    layout = _hil_layout(dialect)
    v = layout.unpack(data)
    if v is None:
        return None
    at, src = layout.payload_at[0], layout.sender_at[0]
    name = "HIL_ACTUATOR_CONTROLS"
    if not policy.is_companion(v[src], v[src + 1]):
        return _foreign_command(name, v[src], v[src + 1], policy)
    # wire order: time_usec, flags, controls[16], mode
    return _checked_command(name, list(v[at + 2 : at + 18]), v[at], policy, window)


class AwaitedCommand:
    """The lockstep answer's short way: one whole HIL_ACTUATOR_CONTROLS from the companion,
    stamped with the awaited frame's time, every control finite and the used ones within
    the limits (nothing to clamp), read by the compiled :class:`FrameReader`.

    Such a datagram is what :func:`receive` makes an unclamped :class:`Command` of, and the
    controls are that command's; anything else is left to :func:`receive`, which
    classifies it (and the plant counts and reports it).

    Args:
        dialect: the pymavlink dialect module.
        policy: the plant's receive policy (sender, limits).
        scale, physical: with both, every successful :meth:`take` also writes the used
            controls times ``scale`` (physical = normalised * scale) into ``physical``
            (float64, one entry per used control).

    Attributes:
        controls: after a successful :meth:`take`, the used controls (normalised, float64).
    """

    def __init__(
        self,
        dialect: ModuleType,
        policy: RxPolicy,
        scale: Sequence[float] | None = None,
        physical: np.ndarray | None = None,
    ) -> None:
        from mavlink_defs.framing import READ, FrameReader  # numba: when a plant runs

        reader = FrameReader(
            dialect, "HIL_ACTUATOR_CONTROLS", policy.companion_system, policy.companion_component
        )
        n = len(policy.norm_min)
        at = reader.index("controls")
        reader.lower[at : at + n] = policy.norm_min
        reader.upper[at : at + n] = policy.norm_max
        if scale is not None and physical is not None:
            reader.scale_into("controls", scale, physical)
        self._reader = reader
        self._read = READ
        self._stamp = reader.index("time_usec")
        self.controls = reader.values[at : at + n]

    def take(self, data: bytes, awaited_us: int) -> bool:
        """Whether ``data`` is the awaited answer to the frame stamped ``awaited_us`` (us)."""
        reader = self._reader
        reader.lower[self._stamp] = reader.upper[self._stamp] = awaited_us
        return reader.read(data) == self._read


@lru_cache(maxsize=16)
def _awaited(dialect: ModuleType, policy: RxPolicy) -> AwaitedCommand:
    return AwaitedCommand(dialect, policy)


def awaited_command(
    data: bytes, dialect: ModuleType, policy: RxPolicy, awaited_us: int
) -> Command | None:
    """The :class:`Command` that :func:`receive` makes of ``data`` when ``data`` is the
    lockstep answer :class:`AwaitedCommand` takes; ``None`` for anything else."""
    awaited = _awaited(dialect, policy)
    if not awaited.take(data, awaited_us):
        return None
    return Command(awaited_us, tuple(awaited.controls.tolist()), False, "HIL_ACTUATOR_CONTROLS")


def receive(
    data: bytes,
    policy: RxPolicy,
    window: StampWindow,
    dialect: ModuleType | None = None,
    signing: SigningPolicy | None = None,
) -> list[RxEvent]:
    """The whole receive path for one datagram: bytes in, classified events out.

    With ``signing``, each parsed message is checked first
    (:meth:`SigningPolicy.check_message`, which counts it and updates the
    stream table only for an accepted, correctly signed frame); one it does not
    accept becomes ``Rejected(REJECTED, "signing: <verdict> ...")``.
    """
    if signing is None:  # the companion's commands, one datagram each: the short ways
        d = dialect or load_dialect()
        event = _fixed_layout_command(bytes(data), d, policy, window)
        if event is not None:
            return [event]
        commands = _decoded_commands(data, d)
        if commands is not None:
            return [validate_message(m, policy, window) for m in commands]
    out: list[RxEvent] = []
    for m in decode_datagram(data, dialect):
        if isinstance(m, Rejected):
            out.append(m)
            continue
        if signing is not None:
            verdict = signing.check_message(m)
            if not verdict.accepted:
                out.append(
                    Rejected(
                        REJECTED,
                        f"{REJECT_PREFIX}{verdict.value} {m.get_type()} "
                        f"from {m.get_srcSystem()}/{m.get_srcComponent()}",
                    )
                )
                continue
        out.append(validate_message(m, policy, window))
    return out


def state_frame(
    dialect: ModuleType,
    time_usec: int,
    y: Sequence[float],
    actuators: Sequence[float],
    vehicle: int,
    flags: int,
) -> list[Any]:
    """The three messages of one state frame, in order (docs/CONTRACTS.md).

    ``y`` is the plant's published 12-vector in paper frames (attitude, body
    rates, position NWU, velocity NWU); it is converted to NED/FRD here.
    ``actuators`` (at most 8) go to FFB_ACTUATOR_STATE.values.
    """
    att, rates, pos, vel = (flip_axes(y[i : i + 3]).tolist() for i in (0, 3, 6, 9))
    ms = (time_usec // 1000) & 0xFFFFFFFF  # uint32 on the wire
    values = list(actuators) + [0.0] * (8 - len(actuators))
    return [
        dialect.MAVLink_attitude_message(ms, *att, *rates),
        dialect.MAVLink_local_position_ned_message(ms, *pos, *vel),
        dialect.MAVLink_ffb_actuator_state_message(
            time_usec, values, vehicle, len(actuators), flags
        ),
    ]


#: The state frame's values, one float64 array (:class:`StateFramePacker`): the published
#: 12-vector (paper frames), the actuator values (8, zero padded), then these.
_Y, _ACT, _MS, _T_US, _VEHICLE, _COUNT, _FLAGS = 0, 12, 20, 21, 22, 23, 24
STATE_SOURCE_SIZE = 25
STATE_MESSAGES = ("ATTITUDE", "LOCAL_POSITION_NED", "FFB_ACTUATOR_STATE")


def _state_sources() -> dict[str, dict[str, int | list[int]]]:
    """Where each field of a state frame comes from in the :class:`StateFramePacker`'s
    source, NED/FRD by the signs of :func:`flip_axes`."""
    signs = flip_axes((1.0, 1.0, 1.0)).tolist()

    def flipped(at: int) -> list[int]:  # a 3-vector at ``at`` (paper frames) on the wire
        return [i if sign > 0 else ~i for i, sign in zip(range(at, at + 3), signs)]

    att, rates, pos, vel = (flipped(_Y + 3 * i) for i in range(4))
    return {
        "ATTITUDE": dict(
            time_boot_ms=_MS, **dict(zip(("roll", "pitch", "yaw"), att)),
            **dict(zip(("rollspeed", "pitchspeed", "yawspeed"), rates)),
        ),
        "LOCAL_POSITION_NED": dict(
            time_boot_ms=_MS, **dict(zip(("x", "y", "z"), pos)),
            **dict(zip(("vx", "vy", "vz"), vel)),
        ),
        "FFB_ACTUATOR_STATE": dict(
            time_usec=_T_US, values=list(range(_ACT, _ACT + 8)), vehicle=_VEHICLE,
            count=_COUNT, flags=_FLAGS,
        ),
    }  # fmt: skip


class StateFramePacker:
    """Packs :func:`state_frame` as one datagram of unsigned MAVLink 2 frames, from sender
    ``system``/``component``, with the compiled :class:`FrameEncoder`: the same bytes as
    pymavlink packing the three messages one after the other (zero tails truncated).

    :attr:`source` holds the frame's values; :meth:`pack_source` packs it as it is (a
    caller that wrote the published state into ``source[0:12]`` and the actuator values
    into ``source[12:20]`` itself), :meth:`pack` fills it first.
    """

    def __init__(self, dialect: ModuleType, system: int, component: int) -> None:
        from mavlink_defs.framing import FrameEncoder  # numba: when a plant runs

        self._encoder = FrameEncoder(
            dialect, STATE_MESSAGES, _state_sources(), STATE_SOURCE_SIZE, system, component
        )
        self.source = np.zeros(STATE_SOURCE_SIZE)
        #: views of :attr:`source`: the published state, the actuator values
        self.y, self.actuators = self.source[_Y : _Y + 12], self.source[_ACT : _ACT + 8]

    def pack(
        self,
        seq: int,
        time_usec: int,
        y: Sequence[float],
        actuators: Sequence[float],
        vehicle: int,
        flags: int,
    ) -> bytes:
        """The state frame of ``y`` (paper frames) and ``actuators`` (at most 8), sequence
        numbers ``seq`` to ``seq + 2`` (mod 256).

        Raises:
            ValueError: more than 8 actuators, or a value its wire field cannot carry.
        """
        n = len(actuators)
        if n > 8:
            raise ValueError(f"FFB_ACTUATOR_STATE carries at most 8 actuator values, got {n}")
        src = self.source
        src[_Y : _Y + 12] = y
        src[_ACT : _ACT + n] = actuators
        src[_ACT + n : _ACT + 8] = 0.0
        return self.pack_source(seq, time_usec, vehicle, n, flags)

    def pack_source(self, seq: int, time_usec: int, vehicle: int, count: int, flags: int) -> bytes:
        """The state frame of :attr:`source`'s state and actuator values as they are, with
        ``count`` actuators; sequence numbers ``seq`` to ``seq + 2`` (mod 256)."""
        self.source[_MS:] = ((time_usec // 1000) & 0xFFFFFFFF, time_usec, vehicle, count, flags)
        return self._encoder.pack(self.source, seq)


@lru_cache(maxsize=8)
def _state_packer(dialect: ModuleType, system: int, component: int) -> StateFramePacker:
    return StateFramePacker(dialect, system, component)


def state_frame_bytes(
    dialect: ModuleType,
    mav: Any,
    time_usec: int,
    y: Sequence[float],
    actuators: Sequence[float],
    vehicle: int,
    flags: int,
) -> bytes:
    """:func:`state_frame` packed by ``mav`` (unsigned MAVLink 2) as one datagram, directly
    (:class:`StateFramePacker`): the same bytes as packing the three messages with
    pymavlink one after the other (sequence numbers ``mav.seq`` to ``mav.seq + 2``; the
    caller advances ``mav.seq`` by 3), without building message objects."""
    packer = _state_packer(dialect, mav.srcSystem, mav.srcComponent)
    return packer.pack(mav.seq, time_usec, y, actuators, vehicle, flags)
