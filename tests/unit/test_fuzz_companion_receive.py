"""Fuzz the companion's receive path: UDP datagrams into :class:`MavlinkLink`, frames through the failsafe.

The code under test is exactly what the control loop runs: a real
``udpin:127.0.0.1`` link (on a free port below the ephemeral range, see
:func:`tests.utils.ports.quiet_udp_port`), fuzzed datagrams sent
from a loopback socket, then :meth:`MavlinkLink.poll` (``poll`` -> ``_handle``
-> ``_frame`` -> ``state_from_mavlink``), and every returned
:class:`StateFrame` through :meth:`Failsafe.validate`, the check the loop makes
before the controller.

The oracle, per datagram:

* no exception escapes ``poll()``;
* every frame comes from an ATTITUDE the vehicle (system 1, component 1)
  sent (found by a second parser, fresh per datagram, over the same bytes);
* every frame ``validate()`` accepts is finite and inside the
  :class:`FailsafeConfig` envelope (|roll|, |pitch| <= max tilt, body rates,
  speed, distance), checked here independently: nothing non-finite reaches the
  controller;
* accounting (a partial frame at the end of a datagram stays in the parser's
  buffer until the link reads the next datagram, then it is dropped and
  counted once in ``bad_data``): every non-empty datagram either grows
  ``rx_messages + bad_data`` (plus ``rx_rejected_signing`` where it exists)
  or leaves bytes in the buffer; a final flush datagram empties the buffer
  and is counted. Exact
  counts for crafted inputs: ``k`` well-formed frames in one datagram are ``k``
  ``rx_messages``; a valid frame from a foreign system is exactly one
  ``rx_rejected`` (one ``rx_foreign``); a wrong-CRC frame or random bytes
  without a start marker is exactly one ``bad_data``; junk produces no frame,
  and does not cost the next datagram's frame.

Hypothesis is bounded (``max_examples``), derandomised and database-less.
``bench/fuzz_campaign.py --target companion`` runs it for longer
(:func:`fuzz_target`, :func:`fuzz_datagrams`).
"""

from __future__ import annotations

import math
import select
import socket
import struct
from collections.abc import Callable
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from companion.runtime.config import FailsafeConfig, LinkConfig
from companion.runtime.failsafe import Failsafe
from companion.runtime.link import LinkCounters, MavlinkLink, StateFrame
from mavlink_defs import load_dialect
from tests.utils.mavlink_fuzz import (
    HOSTILE_FLOATS,
    STATE_NAMES,
    VEHICLE_REPORT_NAMES,
    FrameFactory,
    assert_receive_path_survives,
    datagram_sequences,
    foreign_target_frames,
    hostile_value_frames,
    junk_datagrams,
    pack_frame,
    random_bytes,
    state_frame_datagrams,
    truncated_frames,
    valid_frames,
    wrong_crc_frames,
    wrong_length_frames,
)
from tests.utils.ports import quiet_udp_port

pytestmark = [pytest.mark.timeout(120), pytest.mark.slow]

D = load_dialect()
ENVELOPE = FailsafeConfig()
VEHICLE = (1, 1)  # the plant: system 1, component 1 (docs/CONTRACTS.md)
FLUSH = bytes(300)  # completes any held frame (at most 280 bytes), then one "bad prefix" run
FUZZ = settings(
    max_examples=250,
    deadline=None,
    database=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)

SOURCE_SYSTEMS = st.sampled_from([1, 1, 1, 2, 255])
SOURCE_COMPONENTS = st.sampled_from([1, 1, 191, 0, 50])


def _f32(v: float) -> float:
    return struct.unpack("<f", struct.pack("<f", v))[0]


def _key(values: list[float]) -> tuple:
    """Hashable, NaN-tolerant key of a list of floats (NED -> NWU sign flips may flip a NaN's sign)."""
    return tuple("nan" if math.isnan(v) else float(v) for v in values)


def seen(c: LinkCounters) -> int:
    """Everything the link counted on receive: parsed messages plus undecodable or rejected frames."""
    return c.rx_messages + c.bad_data + getattr(c, "rx_rejected_signing", 0)


def foreign(c: LinkCounters) -> int:
    """Messages from another system (``rx_foreign`` since the counters were split by reason)."""
    return c.rx_foreign if hasattr(c, "rx_foreign") else c.rx_rejected


def in_envelope(frame: StateFrame, cfg: FailsafeConfig = ENVELOPE) -> bool:
    """The failsafe envelope, computed here from the config (not by the failsafe)."""
    parts = [frame.attitude, frame.rates, frame.position, frame.velocity]
    parts += [frame.actuators] if frame.actuators is not None else []
    if not all(math.isfinite(float(v)) for p in parts for v in p):
        return False
    return (
        abs(frame.attitude[0]) <= cfg.max_tilt_rad
        and abs(frame.attitude[1]) <= cfg.max_tilt_rad
        and all(abs(v) <= cfg.max_rate_rad_s for v in frame.rates)
        and all(abs(v) <= cfg.max_speed_m_s for v in frame.velocity)
        and all(abs(v) <= cfg.max_distance_m for v in frame.position)
    )


class Harness:
    """A companion link on ``udpin:127.0.0.1:<a quiet port>``, a loopback sender, and the failsafe check."""

    def __init__(self, profile: str = "sitl") -> None:
        output = "hil" if profile == "sitl" else "set_actuator_control_target"
        self.link = MavlinkLink(
            LinkConfig(
                connection=f"udpin:127.0.0.1:{quiet_udp_port()}", profile=profile, output=output
            )
        )
        self.link.open()
        self.addr = self.link.local_address()
        self.tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.tx.bind(("127.0.0.1", 0))
        self.failsafe = Failsafe(ENVELOPE, "trirotor")
        self.frames: list[StateFrame] = []
        self.refused: list[str] = []
        self._vehicle_attitudes: set[tuple] = set()  # what the vehicle really sent
        self.reports = 0  # FFB_PLANT_STATUS and STATUSTEXT taken from the link

    def __enter__(self) -> Harness:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        self.tx.close()
        self.link.close()

    @property
    def held(self) -> int:
        """Bytes waiting in the link's parser for the rest of a frame."""
        return self.link._conn.mav.buf_len()

    def feed(self, datagram: bytes) -> list[StateFrame]:
        """Send one datagram, poll the link as the loop does; return the frames ``validate()`` accepts."""
        c = self.link.counters
        before = seen(c)
        self.tx.sendto(datagram, self.addr)
        ready, _, _ = select.select([self.link._conn.port], [], [], 2.0)
        assert ready, "loopback datagram did not arrive within 2 s"
        mirror = D.MAVLink(None, 0, 0)  # a second parser, fresh per datagram, over the same bytes
        mirror.robust_parsing = True
        for m in mirror.parse_buffer(datagram) or []:
            if m.get_type() == "ATTITUDE" and (m.get_srcSystem(), m.get_srcComponent()) == VEHICLE:
                self._vehicle_attitudes.add(
                    _key([m.roll, -m.pitch, -m.yaw, m.rollspeed, -m.pitchspeed, -m.yawspeed])
                )
        accepted = []
        for frame in self.link.poll(0.0):
            assert isinstance(frame, StateFrame)
            assert _key([*frame.attitude, *frame.rates]) in self._vehicle_attitudes, (
                "frame not from the vehicle"
            )
            self.frames.append(frame)
            reason = self.failsafe.validate(frame)
            if reason is None:
                assert in_envelope(frame), (
                    f"validate() accepted a frame outside the envelope: {frame}"
                )
                accepted.append(frame)
            else:
                assert isinstance(reason, str) and reason
                self.refused.append(reason)
        if datagram:
            assert seen(c) > before or self.held > 0, (
                f"datagram {datagram[:32].hex()} neither counted nor held"
            )
        if hasattr(
            self.link, "take_vehicle_reports"
        ):  # what the loop forwards to telemetry each step
            status, texts = self.link.take_vehicle_reports()
            assert status is None or all(isinstance(v, int) for v in status.values())
            assert all(isinstance(sev, int) and isinstance(text, str) for sev, text in texts)
            self.reports += len(texts) + (status is not None)
        return accepted

    def flush(self) -> None:
        """Send :data:`FLUSH`: afterwards nothing is held and everything received has been counted."""
        before = seen(self.link.counters)
        self.feed(FLUSH)
        assert self.held == 0 and seen(self.link.counters) > before


def run_sequence(datagrams: list[bytes], profile: str = "sitl") -> Harness:
    """The whole oracle over ``datagrams`` on a fresh link (closed on return)."""
    with Harness(profile) as h:
        accepted = assert_receive_path_survives(h.feed, datagrams)
        h.flush()
    event(f"frames made: {min(len(h.frames), 2)}+, accepted: {min(sum(map(len, accepted)), 2)}+")
    return h


def _state(
    t_us: int,
    att: list[float],
    pos: list[float],
    acts: list[float],
    count: int = 6,
    source: tuple[int, int] = VEHICLE,
) -> list[bytes]:
    """A state frame as the plant sends it (three datagrams; NED values as given)."""
    ms = t_us // 1000
    msgs = [
        D.MAVLink_attitude_message(ms, *att),
        D.MAVLink_local_position_ned_message(ms, *pos),
        D.MAVLink_ffb_actuator_state_message(t_us, acts + [0.0] * (8 - len(acts)), 1, count, 0),
    ]
    return [pack_frame(m, *source, k) for k, m in enumerate(msgs)]


NOMINAL_ATT = [0.1, -0.2, 0.3, 0.01, -0.02, 0.03]
NOMINAL_POS = [1.0, 2.0, -3.0, 0.5, -0.5, 0.25]
NOMINAL_ACT = [500.0, 510.0, 520.0, 0.05, -0.05, 0.0]


# ---------------------------------------------------------------- for bench/fuzz_campaign.py


def fuzz_target() -> tuple[Callable[[bytes], Any], None, None]:
    """``(handler, state, accounted)`` for the campaign: a fresh harness; ``handler.close`` flushes and closes."""
    h = Harness()

    def close() -> None:
        try:
            h.flush()
        finally:
            h.close()

    def handler(datagram: bytes) -> list[StateFrame]:
        return h.feed(datagram)

    handler.close = close  # type: ignore[attr-defined]
    return handler, None, None


def _single(d: st.SearchStrategy[bytes]) -> st.SearchStrategy[list[bytes]]:
    return d.map(lambda b: [b])


@st.composite
def plausible_state_frames(
    draw: st.DrawFn, sources: st.SearchStrategy[tuple[int, int]] = st.just(VEHICLE)
) -> list[bytes]:
    """A state frame inside the envelope, half of the time with one hostile value, from one of ``sources``."""
    values = draw(st.lists(st.floats(-0.5, 0.5, width=32), min_size=18, max_size=18))
    if draw(st.booleans()):
        values[draw(st.integers(0, 17))] = draw(st.sampled_from(HOSTILE_FLOATS))
    return _state(
        draw(st.integers(0, 2**40)), values[:6], values[6:12], values[12:], source=draw(sources)
    )


def fuzz_datagrams(max_size: int = 8) -> st.SearchStrategy[list[bytes]]:
    """State frames from the vehicle (nominal or hostile values), foreign and hostile frames, junk, in sequence."""
    piece = st.one_of(
        plausible_state_frames(),
        plausible_state_frames(),
        plausible_state_frames(
            st.tuples(SOURCE_SYSTEMS, SOURCE_COMPONENTS)
        ),  # often not the vehicle
        state_frame_datagrams(*VEHICLE),
        _single(valid_frames(source_systems=SOURCE_SYSTEMS, source_components=SOURCE_COMPONENTS)),
        _single(hostile_value_frames(STATE_NAMES, SOURCE_SYSTEMS, SOURCE_COMPONENTS)),
        _single(foreign_target_frames(own_system=1)),
        _single(
            valid_frames(VEHICLE_REPORT_NAMES, SOURCE_SYSTEMS, source_components=SOURCE_COMPONENTS)
        ),
        _single(junk_datagrams()),
        datagram_sequences(max_size=4),
    )
    return st.lists(piece, min_size=1, max_size=max_size).map(
        lambda parts: [d for p in parts for d in p]
    )


def random_datagrams(f: FrameFactory) -> list[bytes]:
    """The random engine's example: junk, foreign and hostile frames, and whole state frames from the vehicle.

    A state frame has small values (within the envelope) and, half of the
    time, one of them replaced by a :data:`HOSTILE_FLOATS` value.
    """
    rng = f.rng
    out: list[bytes] = []
    for _ in range(rng.randint(1, 10)):
        r = rng.random()
        if r < 0.4:
            out.append(f.junk())
        elif r < 0.6:
            out.append(f.valid(hostile=rng.random() < 0.5))
        else:
            values = [rng.uniform(-0.5, 0.5) for _ in range(18)]
            if rng.random() < 0.5:
                values[rng.randrange(18)] = rng.choice(HOSTILE_FLOATS)
            out += _state(rng.randint(0, 2**40), values[:6], values[6:12], values[12:])
    return out


# ---------------------------------------------------------------- crafted inputs, exact expectations


def test_a_nominal_state_frame_reaches_the_controller_converted_to_nwu() -> None:
    with Harness() as h:
        got = [h.feed(d) for d in _state(4_000, NOMINAL_ATT, NOMINAL_POS, NOMINAL_ACT)]
    assert [len(g) for g in got] == [0, 0, 1]
    (frame,) = got[2]
    flip = np.array([1.0, -1.0, -1.0])  # (a, b, c) -> (a, -b, -c), docs/CONTRACTS.md
    f32 = np.vectorize(_f32)
    assert frame.time_usec == 4_000
    np.testing.assert_array_equal(frame.attitude, f32(NOMINAL_ATT[:3]) * flip)
    np.testing.assert_array_equal(frame.rates, f32(NOMINAL_ATT[3:]) * flip)
    np.testing.assert_array_equal(frame.position, f32(NOMINAL_POS[:3]) * flip)
    np.testing.assert_array_equal(frame.velocity, f32(NOMINAL_POS[3:]) * flip)
    np.testing.assert_array_equal(frame.actuators, f32(NOMINAL_ACT))
    assert h.link.counters.rx_messages == 3 and h.link.counters.frames == 1


@pytest.mark.parametrize(
    "where,index", [("att", 0), ("att", 2), ("att", 4), ("pos", 1), ("pos", 5), ("act", 3)]
)
@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_a_non_finite_field_never_passes_the_failsafe(where: str, index: int, bad: float) -> None:
    att, pos, act = list(NOMINAL_ATT), list(NOMINAL_POS), list(NOMINAL_ACT)
    {"att": att, "pos": pos, "act": act}[where][index] = bad
    with Harness() as h:
        got = [h.feed(d) for d in _state(8_000, att, pos, act)]
    assert got == [[], [], []]  # the frame was made, and refused
    assert len(h.frames) == 1 and h.refused == ["non-finite state"]


@pytest.mark.parametrize(
    "where,index,value,reason",
    [
        ("att", 0, 1.5, "tilt"),
        ("att", 1, -3.4e38, "tilt"),
        ("att", 3, 1e20, "rate"),
        ("pos", 3, 1e6, "speed"),
        ("pos", 2, -2e3, "position"),
    ],
)
def test_an_out_of_envelope_field_never_passes_the_failsafe(
    where: str, index: int, value: float, reason: str
) -> None:
    att, pos = list(NOMINAL_ATT), list(NOMINAL_POS)
    {"att": att, "pos": pos}[where][index] = value
    with Harness() as h:
        got = [h.feed(d) for d in _state(8_000, att, pos, NOMINAL_ACT)]
    assert got == [[], [], []] and len(h.frames) == 1 and reason in h.refused[0]


def test_unused_actuator_entries_are_not_read() -> None:
    """FFB_ACTUATOR_STATE.count = 6: a NaN in values[6] or [7] is not part of the state."""
    with Harness() as h:
        (frame,) = [
            f
            for d in _state(4_000, NOMINAL_ATT, NOMINAL_POS, NOMINAL_ACT + [math.nan, math.inf])
            for f in h.feed(d)
        ]
    assert len(frame.actuators) == 6


@FUZZ
@given(
    st.lists(
        valid_frames(VEHICLE_REPORT_NAMES, st.just(1), source_components=st.just(1)),
        min_size=1,
        max_size=4,
    )
)
def test_vehicle_reports_with_any_text_or_counters_are_taken_not_crashing(
    frames: list[bytes],
) -> None:
    """STATUSTEXT with arbitrary bytes and FFB_PLANT_STATUS with any counters, from the vehicle."""
    with Harness() as h:
        for f in frames:
            assert h.feed(f) == []
        assert h.link.counters.rx_messages == len(frames)
        if hasattr(h.link, "take_vehicle_reports"):
            assert h.reports == len(frames)  # one status or one text per frame


@pytest.mark.parametrize("system", [2, 255])
def test_a_valid_frame_from_a_foreign_system_is_exactly_one_rejection(system: int) -> None:
    """Foreign ATTITUDEs interleaved with the vehicle's frame: each one rx_rejected, none used."""
    stranger = [0.7, 0.7, 0.7, 5.0, 5.0, 5.0]
    got = []
    with Harness() as h:
        c = h.link.counters
        for k, d in enumerate(_state(4_000, NOMINAL_ATT, NOMINAL_POS, NOMINAL_ACT)):
            got += h.feed(d)
            before = (c.rx_messages, c.rx_rejected, foreign(c), c.bad_data)
            assert h.feed(pack_frame(D.MAVLink_attitude_message(4, *stranger), system, 1, k)) == []
            assert (c.rx_messages, c.rx_rejected, foreign(c), c.bad_data) == (
                before[0] + 1,
                before[1] + 1,
                before[2] + 1,
                before[3],
            )
    assert len(got) == 1 and got[0].attitude[0] == _f32(
        NOMINAL_ATT[0]
    )  # the vehicle's, not the stranger's


def test_wrong_crc_is_exactly_one_bad_data_and_no_frame() -> None:
    f = FrameFactory(seed=11)
    with Harness() as h:
        c = h.link.counters
        for k in range(30):
            before = (c.bad_data, c.rx_messages)
            assert h.feed(f.junk("wrong_crc")) == []
            assert (c.bad_data, c.rx_messages) == (before[0] + 1, before[1]) and h.held == 0
        assert c.frames == 0


@FUZZ
@given(
    st.binary(min_size=1, max_size=600)
    .map(lambda b: bytes(x for x in b if x not in (0xFD, 0xFE)))
    .filter(bool)
)
def test_random_bytes_without_a_start_marker_are_one_bad_data(data: bytes) -> None:
    with Harness() as h:
        assert h.feed(data) == []
        assert (h.link.counters.bad_data, h.link.counters.rx_messages, h.held) == (1, 0, 0)


@FUZZ
@given(
    st.lists(
        st.one_of(
            valid_frames(source_systems=SOURCE_SYSTEMS, source_components=SOURCE_COMPONENTS),
            hostile_value_frames(source_systems=SOURCE_SYSTEMS),
        ),
        min_size=1,
        max_size=5,
    )
)
def test_k_well_formed_frames_in_one_datagram_are_k_messages(frames: list[bytes]) -> None:
    with Harness() as h:
        h.feed(b"".join(frames))
        assert (h.link.counters.rx_messages, h.link.counters.bad_data, h.held) == (
            len(frames),
            0,
            0,
        )


# ---------------------------------------------------------------- hypothesis: every strategy


@FUZZ
@given(random_bytes())
def test_random_bytes_produce_no_frame(data: bytes) -> None:
    h = run_sequence([data])
    assert h.frames == []


@FUZZ
@given(st.one_of(truncated_frames(), wrong_crc_frames(), wrong_length_frames(), junk_datagrams()))
def test_junk_produces_no_frame_and_is_counted_after_the_flush(data: bytes) -> None:
    h = run_sequence([data])
    assert h.frames == [] and h.link.counters.bad_data >= 1


@FUZZ
@given(state_frame_datagrams(*VEHICLE))
def test_fuzzed_state_frame_is_refused_exactly_when_out_of_envelope(datagrams: list[bytes]) -> None:
    """One whole state frame with any values: one frame; validate() refuses it iff a used value is bad."""
    msgs = [D.MAVLink(None, 0, 0).parse_buffer(d)[0] for d in datagrams]
    att, pos, act = msgs
    used = [
        att.roll,
        att.pitch,
        att.yaw,
        att.rollspeed,
        att.pitchspeed,
        att.yawspeed,
        pos.x,
        pos.y,
        pos.z,
        pos.vx,
        pos.vy,
        pos.vz,
    ] + list(act.values[: act.count])
    c = ENVELOPE
    bad = (
        not all(map(math.isfinite, used))
        or max(abs(att.roll), abs(att.pitch)) > c.max_tilt_rad
        or max(map(abs, used[3:6])) > c.max_rate_rad_s
        or max(map(abs, used[9:12])) > c.max_speed_m_s
        or max(map(abs, used[6:9])) > c.max_distance_m
    )
    h = run_sequence(datagrams)
    assert len(h.frames) == 1 and len(h.refused) == (1 if bad else 0)


@settings(
    max_examples=300,
    deadline=None,
    database=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)
@given(fuzz_datagrams(), st.sampled_from(["sitl", "autopilot"]))
def test_sequences_of_datagrams(datagrams: list[bytes], profile: str) -> None:
    """The mix, in sequence, on both profiles: no exception, nothing bad accepted, everything counted."""
    run_sequence(datagrams, profile)


def test_random_engine_generator_runs() -> None:
    """The campaign's random-engine examples feed the same oracle, and some whole frames pass."""
    accepted = 0
    for seed in range(10):
        handler, _, _ = fuzz_target()
        try:
            accepted += sum(
                len(r)
                for r in assert_receive_path_survives(handler, random_datagrams(FrameFactory(seed)))
            )
        finally:
            handler.close()
    assert accepted > 0


def test_a_partial_frame_costs_one_bad_data_and_not_the_next_state_frame() -> None:
    """On UDP each datagram is parsed on its own: a truncated frame cannot swallow the next datagram.

    (pymavlink's UDP connection alone keeps one buffer across datagrams: the
    next state frame was then lost every time.)
    """
    f = FrameFactory(seed=5)
    for k in range(40):
        with Harness() as h:
            c = h.link.counters
            h.feed(
                b"\xfd\xff" if k == 0 else f.junk("truncated")
            )  # k = 0: a marker and a length only
            assert (c.bad_data, h.held > 0) == (0, True)
            got = [
                fr for d in _state(4_000, NOMINAL_ATT, NOMINAL_POS, NOMINAL_ACT) for fr in h.feed(d)
            ]
            assert len(got) == 1 and (
                c.frames,
                c.frames_inconsistent,
                c.bad_data,
                c.rx_messages,
            ) == (1, 0, 1, 3)


def test_state_frames_survive_junk_and_foreign_traffic_between_them() -> None:
    """Ten junk or foreign datagrams before each of 60 state frames: every frame whole, none inconsistent."""
    f = FrameFactory(seed=8)
    with Harness() as h:
        c = h.link.counters
        got = 0
        for i in range(60):
            for _ in range(10):
                h.feed(
                    f.junk()
                    if f.rng.random() < 0.6
                    else f.valid(source_system=f.rng.randint(2, 255))
                )
            got += sum(
                len(h.feed(d))
                for d in _state(4_000 * (i + 1), NOMINAL_ATT, NOMINAL_POS, NOMINAL_ACT)
            )
    assert got == 60 and (c.frames, c.frames_inconsistent) == (60, 0)
