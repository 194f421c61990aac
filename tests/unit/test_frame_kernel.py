"""The lockstep way's compiled check and the link's lockstep take of a state frame.

:func:`companion.runtime.frame_kernel.check_state_frame` must give what its two parts
give one after the other (the wire kernel's parse, the failsafe's state check) on
datagrams pymavlink packs, compiled and interpreted (``.py_func``).
:meth:`MavlinkLink.lockstep_frame` must take only the one whole state frame waiting,
leave anything else in the inbox untouched for :meth:`MavlinkLink.poll`, and count a
frame it takes as :meth:`MavlinkLink.poll` counts it.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.runtime import failsafe, frame_kernel, wire_kernel
from companion.runtime.config import FailsafeConfig, LinkConfig
from companion.runtime.failsafe import Failsafe
from companion.runtime.link import STATE_MESSAGES, MavlinkLink
from mavlink_defs import connect, load_dialect, memory

D = load_dialect()
LIMITS = np.array([1.0, 10.0, 20.0, 1000.0])


def _datagram(t_us: int, roll: float = 0.1, sysid: int = 1, count: int = 6) -> bytes:
    mav = D.MAVLink(None, sysid, 1)
    ms = t_us // 1000
    msgs = [
        D.MAVLink_attitude_message(ms, roll, -0.2, 3.0, 0.5, 1e-3, -4.5),
        D.MAVLink_local_position_ned_message(ms, 1.5, -2.5, -1.0, 0.25, 0.5, -0.125),
        D.MAVLink_ffb_actuator_state_message(
            t_us, [400.5, 401.0, 399.0, 0.1, -0.1, 0.02, 7.0, 8.0], 1, count, 3
        ),
    ]
    return b"".join(m.pack(mav) for m in msgs)


def _bad_crc() -> bytes:
    data = bytearray(_datagram(8000))
    data[-1] ^= 0xFF
    return bytes(data)


CASES = {
    "usable": _datagram(4000),
    "non-finite": _datagram(4000, roll=math.nan),
    "tilt": _datagram(4000, roll=1.2),
    "no actuators": _datagram(4000, count=0),
    "bad CRC": _bad_crc(),
    "another system": _datagram(4000, sysid=2),
    "short": _datagram(4000)[:-1],
}


def _parse_args() -> tuple:
    plan = wire_kernel.frame_plan(D, STATE_MESSAGES)
    return plan, np.array([1, 0, 191], dtype=np.int64), *wire_kernel.scratch_float32()


@pytest.mark.parametrize("case", list(CASES))
@pytest.mark.parametrize("interpreted", [False, True])
def test_check_is_the_parse_then_the_failsafe_check(case: str, interpreted: bool) -> None:
    data = np.frombuffer(CASES[case], np.uint8)
    check = frame_kernel.check_state_frame
    if interpreted:
        check = getattr(check, "py_func", check)
    x = np.full(20, -7.0)
    n, t_us, problem = check(data, *_parse_args(), x, LIMITS)
    ref = np.full(20, -7.0)
    n_ref, t_ref = wire_kernel.parse_state_frame(data, *_parse_args(), ref)
    assert (n, t_us) == (n_ref, t_ref)
    assert np.array_equal(x, ref, equal_nan=True)
    if n < 0:
        assert problem == frame_kernel.NOT_READ
        return
    state = (ref[0:3], ref[3:6], ref[6:9], ref[9:12], ref[12 : 12 + n])
    assert problem == failsafe.state_problem(*state, LIMITS)  # the plain Python check
    expected = {"usable": 0, "no actuators": 0, "non-finite": 1, "tilt": 2}[case]
    assert problem == expected
    # and the failsafe's own verdict on the same state says the same
    fs = Failsafe(FailsafeConfig(), "trirotor")
    assert np.array_equal(fs.limits(), LIMITS)
    verdict = fs.validate(MavlinkLink.frame_of(ref, n, t_ref, 0.0))
    assert (verdict is None) == (problem == failsafe.USABLE)


def _open_pipe() -> tuple[MavlinkLink, memory.MemoryConnection]:
    """A link on a memory pipe and the plant's end (the link's first HEARTBEAT read)."""
    name = memory.new_pipe_name()
    plant_end = connect(f"memin:{name}", 1, 1)
    link = MavlinkLink(LinkConfig(connection=f"memout:{name}"))
    link.open()
    while plant_end.recv():
        pass
    return link, plant_end


@pytest.fixture
def pipe():
    """:func:`_open_pipe`, closed after the test."""
    link, plant_end = _open_pipe()
    yield link, plant_end
    link.close()
    plant_end.close()


def test_lockstep_take_counts_the_frame_as_the_poll_does(pipe) -> None:
    link, plant_end = pipe
    reference = MavlinkLink(LinkConfig(connection=f"memout:{memory.new_pipe_name()}"))
    reference.open()
    try:
        first = _datagram(4000 * 9)  # the first datagram of a link is always the poll's
        plant_end.write(first)
        assert link.lockstep_frame(LIMITS) is None
        assert len(link.poll(0.0)) == 1
        reference._conn.inbox.append(first)
        assert len(reference.poll(0.0)) == 1
        for k in range(9, 12):
            data = _datagram(4000 * (k + 1))
            plant_end.write(data)
            got = link.lockstep_frame(LIMITS)
            assert got is not None
            x, n, t_us, problem, _ = got
            reference._conn.inbox.append(data)
            (frame,) = reference.poll(0.0)
            assert (n, t_us, problem) == (6, frame.time_usec, failsafe.USABLE)
            taken = MavlinkLink.frame_of(x, n, t_us, frame.rx_time)
            for name in ("attitude", "rates", "position", "velocity", "actuators"):
                assert np.array_equal(getattr(taken, name), getattr(frame, name)), name
        assert link.counters == reference.counters
        for name in ("total_bytes_received", "total_packets_received"):
            assert getattr(link._mav, name) == getattr(reference._mav, name)
        assert link._att.roll == reference._att.roll and link.vehicle_heard
    finally:
        reference.close()


@pytest.mark.parametrize("case", ["bad CRC", "another system", "short"])
def test_lockstep_take_leaves_anything_else_to_the_poll(pipe, case: str) -> None:
    link, plant_end = pipe
    plant_end.write(_datagram(4000))
    assert len(link.poll(0.0)) == 1
    plant_end.write(CASES[case])
    before = (link.counters.rx_messages, link.counters.frames, link.counters.bad_data)
    assert link.lockstep_frame(LIMITS) is None
    assert list(link._conn.inbox) == [CASES[case]]  # untouched, for the poll
    assert (link.counters.rx_messages, link.counters.frames, link.counters.bad_data) == before
    assert link.poll(0.0) == []  # which judges and counts it as usual
    assert link.counters.bad_data + link.counters.rx_foreign > 0


def test_lockstep_take_waits_for_a_single_datagram(pipe) -> None:
    link, plant_end = pipe
    plant_end.write(_datagram(4000))
    assert len(link.poll(0.0)) == 1
    assert link.lockstep_frame(LIMITS) is None  # nothing waiting
    plant_end.write(_datagram(8000))
    plant_end.write(_datagram(12000))
    assert link.lockstep_frame(LIMITS) is None  # two: the poll takes them in order
    assert len(link._conn.inbox) == 2
    assert [f.time_usec for f in link.poll(0.0)] == [8000, 12000]


def _hover_vector(vehicle: str, k: int) -> tuple[np.ndarray, int]:
    """A state vector as the parser writes it, slightly off hover and moving with ``k``."""
    x = np.zeros(20)
    x[0:3] = [0.01 * math.sin(k), -0.02, 0.03 + 0.001 * k]
    x[3:6] = [0.1, -0.1, 0.05]
    x[6:9] = [0.002 * k, -0.001 * k, 1.0]
    x[9:12] = [0.01, 0.02, -0.03]
    if vehicle == "trirotor":
        x[12:18] = [400.0 + k, 400.0, 399.0, 0.01, -0.01, 0.0]
        return x, 6
    x[12:16] = [0.5, 0.4, 0.3, 0.2]
    return x, 4


@pytest.mark.parametrize("vehicle", ["trirotor", "quadrotor"])
@pytest.mark.parametrize("record", [False, True])
@pytest.mark.parametrize("interpreted", [False, True])
def test_answer_is_the_law_step_the_pack_and_the_figures(
    vehicle: str, record: bool, interpreted: bool
) -> None:
    """Two identical laws, links and statistics fly 40 states: one by the law's step, the
    link's send and the statistics' ``add`` (the general way's calls), the other by the
    family's one answer call and ``add_counted``. Every result, datagram and figure must be
    the same, bit for bit (the answer compiled, and interpreted through ``.py_func``)."""
    from companion.runlog import RunLogBuilder, Sample
    from companion.runtime.controller import build_law
    from companion.runtime.summary import RunStatistics

    answer = frame_kernel.ANSWERS[vehicle]
    if interpreted:
        answer = getattr(answer, "py_func", answer)
    sides = []
    for _ in range(2):
        law, _ = build_law(vehicle, "ffb", 1 / 250)
        limits = np.column_stack([law.lower, law.upper])
        stats = RunStatistics(law.channels, limits, lambda horizon: [])
        series = RunLogBuilder(len(law.channels), len(law.actuator_names)) if record else None
        sides.append((law, stats, series, *_open_pipe()))
    p = len(sides[0][0].channels)
    try:
        for k in range(40):
            x, n = _hover_vector(vehicle, k)
            t = 0.004 * k
            r = np.linspace(0.0, 0.1, p) * math.sin(0.3 * k)
            r_counted = r + 0.001
            t_us = 4000 * k
            results = []
            for side, (law, stats, series, link, plant_end) in enumerate(sides):
                act = x[12 : 12 + n]
                if side == 0:
                    out = law.step_state(r, x.copy(), n)
                    link.send_actuators(out[1], t_us)
                    stats.add(Sample(t, r_counted, out[3], out[5], out[0], out[2], act, False, 3.0, 5.0), series)  # fmt: skip
                else:
                    rows, row = series.next_row() if series is not None else (np.zeros((0, 1)), -1)
                    args = law.step_arguments(r, x.copy(), n)
                    status, nbytes, counted = answer(
                        *args, *link.command_arguments(t_us), t, r_counted, act, rows, row,
                        *stats.figures(),
                    )  # fmt: skip
                    out = law.stepped(status, args)
                    assert nbytes > 0 and counted == 0  # packed, counted and recorded
                    link.send_packed(nbytes)
                    stats.add_counted(counted, t, out[3], 3.0, 5.0, series)
                results.append((out, plant_end.recv()))
            (a, sent_a), (b, sent_b) = results
            assert sent_a == sent_b and len(sent_a) == wire_kernel.HIL_FRAME_SIZE
            for u, v in zip(a, b):
                assert np.array_equal(u, v)
        (_, sa, ra, la, _), (_, sb, rb, lb, _) = sides
        for u, v in zip(sa.figures(), sb.figures()):
            assert np.array_equal(u, v)
        assert sa.step_us.count == sb.step_us.count == 40 and sa.last_t == sb.last_t
        assert la.counters == lb.counters and la._mav.seq == lb._mav.seq
        if record:
            assert ra is not None and rb is not None and ra.n == rb.n == 40
            assert np.array_equal(ra.next_row()[0][:40], rb.next_row()[0][:40])
    finally:
        for _, _, _, link, plant_end in sides:
            link.close()
            plant_end.close()
