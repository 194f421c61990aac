"""The plant's short receive path for command datagrams gives what the message path gives.

:func:`sitl_plant.protocol.receive` reads a datagram made only of command frames
(HIL_ACTUATOR_CONTROLS, SET_ACTUATOR_CONTROL_TARGET) without building pymavlink
message objects. The reference is the message path itself: every message of
:func:`decode_datagram` through :func:`validate_message`. The events (commands with
their clamped controls, rejections with their reasons) must be equal for accepted,
clamped and rejected commands, for several commands in one datagram and for
datagrams the short path must leave alone. Datagrams are packed by pymavlink.
"""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mavlink_defs import load_dialect
from sitl_plant import protocol
from sitl_plant.protocol import (
    Command,
    Rejected,
    RxPolicy,
    StampWindow,
    decode_datagram,
    receive,
    validate_message,
)

D = load_dialect()
TRI = RxPolicy(norm_min=(0.0,) * 3 + (-1.0,) * 3, norm_max=(1.0,) * 6, lockstep=True)
LOCK = StampWindow(awaited=4000, newest=4000)


def _hil(controls, stamp=4000, system=1, component=191, mode=128) -> bytes:
    c = list(controls) + [0.0] * (16 - len(controls))
    mav = D.MAVLink(None, system, component)
    return D.MAVLink_hil_actuator_controls_message(stamp, c, mode, 0).pack(mav)


def _sact(controls, stamp=4000, group=0, target=1) -> bytes:
    c = list(controls) + [0.0] * (8 - len(controls))
    mav = D.MAVLink(None, 1, 191)
    return D.MAVLink_set_actuator_control_target_message(stamp, group, target, 1, c).pack(mav)


OK = [0.5, 0.25, 0.75, -0.5, 0.0, 0.5]
CASES = [
    _hil(OK),
    _hil([1.5, -0.5, 0.5, -2.0, 2.0, 0.0]),  # clamped
    _hil(OK, stamp=8000),  # not the awaited stamp
    _hil(OK, system=2),  # foreign
    _hil([math.nan, *OK[1:]]),  # non-finite
    _hil([*OK, math.inf]),  # non-finite in an unused channel
    _hil(OK, mode=0),  # its payload truncated: not the one-struct layout
    _hil(OK, system=2, mode=0),
    _sact(OK),
    _sact(OK, group=1),
    _sact(OK, target=3),
    _hil(OK) + _hil(OK, stamp=8000),  # two commands in one datagram
    _hil(OK) + D.MAVLink_heartbeat_message(18, 8, 0, 0, 4, 3).pack(D.MAVLink(None, 1, 191)),
    _hil(OK)[:-3],  # truncated
    b"",
]


def _message_path(data: bytes) -> list:
    return [
        m if isinstance(m, Rejected) else validate_message(m, TRI, LOCK)
        for m in decode_datagram(data, D)
    ]


@pytest.mark.parametrize("data", CASES)
def test_short_path_gives_the_message_path_events(data: bytes) -> None:
    assert receive(data, TRI, LOCK, D) == _message_path(data)


def test_short_path_is_taken_for_command_datagrams_only() -> None:
    taken = [protocol._decoded_commands(d, D) is not None for d in CASES]
    assert taken == [True] * 12 + [False] * 3
    # one whole HIL_ACTUATOR_CONTROLS (no truncated payload) is read in its fixed layout
    fixed = [protocol._fixed_layout_command(d, D, TRI, LOCK) is not None for d in CASES]
    assert fixed == [True] * 6 + [False] * 9


def test_accepted_command_is_the_sent_one() -> None:
    (event,) = receive(_hil([1.5, -0.5, 0.5, -2.0, 2.0, 0.0]), TRI, LOCK, D)
    assert isinstance(event, Command)
    assert event.time_usec == 4000 and event.clamped and event.source == "HIL_ACTUATOR_CONTROLS"
    assert event.controls == (1.0, 0.0, 0.5, -1.0, 1.0, 0.0)


@pytest.mark.parametrize("data", CASES)
def test_awaited_command_is_what_receive_accepts(data: bytes) -> None:
    """The lockstep short way gives receive()'s command, or leaves the datagram to it."""
    command = protocol.awaited_command(data, D, TRI, LOCK.awaited)
    if command is not None:
        assert receive(data, TRI, LOCK, D) == [command]


def test_awaited_command_takes_only_the_plain_answer() -> None:
    taken = [protocol.awaited_command(d, D, TRI, 4000) is not None for d in CASES]
    # the plain answer, whole or with its zero tail truncated; not clamped, other stamps,
    # senders, NaN, other messages, several frames or a frame cut short
    assert taken == [True] + [False] * 5 + [True] + [False] * 8
    assert protocol.awaited_command(_hil(OK), D, TRI, 8000) is None
    edges = [0.0, 1.0, 0.0, -1.0, 1.0, -1.0]  # on the limits: nothing to clamp
    assert protocol.awaited_command(_hil(edges), D, TRI, 4000) == Command(
        4000, tuple(edges), False, "HIL_ACTUATOR_CONTROLS"
    )


@settings(max_examples=150, deadline=None)
@given(
    controls=st.lists(
        st.one_of(
            st.floats(-1.5, 1.5, width=32),
            st.sampled_from([math.nan, math.inf, -math.inf, -0.0]),
        ),
        min_size=16,
        max_size=16,
    ),
    stamp=st.sampled_from([4000, 3999, 8000]),
    system=st.sampled_from([1, 2]),
    component=st.sampled_from([191, 190]),
    mode=st.sampled_from([128, 1, 0]),
)
def test_awaited_command_agrees_with_receive(
    controls: list[float], stamp: int, system: int, component: int, mode: int
) -> None:
    data = _hil(controls, stamp, system, component, mode)
    command = protocol.awaited_command(data, D, TRI, 4000)
    events = receive(data, TRI, LOCK, D)
    if command is not None:
        assert events == [command]
    else:  # left to receive(): anything but an unclamped command for the awaited frame
        plain = len(events) == 1 and isinstance(events[0], Command) and not events[0].clamped
        assert not plain
