"""The in-process MAVLink pipe: datagrams, hooks, names, closing."""

from __future__ import annotations

import pytest

from mavlink_defs import connect, memory


@pytest.fixture
def pipe():
    name = memory.new_pipe_name()
    a = connect(f"memin:{name}", 1, 1)
    b = connect(f"memout:{name}", 255, 191)
    yield a, b
    a.close()
    b.close()


def test_a_message_crosses_the_pipe_as_one_datagram(pipe) -> None:
    a, b = pipe
    b.mav.heartbeat_send(6, 8, 0, 0, 0)
    assert a.select(0.0)
    msg = a.recv_msg()
    assert msg.get_type() == "HEARTBEAT" and msg.get_srcSystem() == 255
    assert msg.get_srcComponent() == 191
    assert not a.select(0.0) and a.recv() == b""


def test_each_write_is_one_datagram_in_order(pipe) -> None:
    a, b = pipe
    for k in range(5):
        b.write(bytes([k]) * (k + 1))
    assert [a.recv() for _ in range(6)] == [
        b"\x00",
        b"\x01" * 2,
        b"\x02" * 3,
        b"\x03" * 4,
        b"\x04" * 5,
        b"",
    ]


def test_on_receive_runs_inside_the_senders_write(pipe) -> None:
    a, b = pipe
    seen: list[bytes] = []
    a.on_receive = lambda: seen.append(a.recv())
    b.write(b"ping")
    assert seen == [b"ping"]


def test_select_on_an_empty_inbox_lets_the_peer_act(pipe) -> None:
    a, b = pipe
    waits: list[float] = []

    def resend(timeout_s: float) -> None:
        waits.append(timeout_s)
        a.write(b"frame again")

    a.on_idle = resend
    assert not b.select(0.0)  # a zero timeout only looks
    assert b.select(0.25)
    assert waits == [0.25] and b.recv() == b"frame again"


def test_writes_without_a_peer_or_too_large_are_dropped() -> None:
    name = memory.new_pipe_name()
    a = connect(f"memin:{name}", 1, 1)
    try:
        a.write(b"nobody there")  # as UDP: no error, nothing kept
        b = connect(f"memout:{name}", 255, 191)
        assert b.inbox == type(b.inbox)()
        a.write(b"x" * (memory.MAX_DATAGRAM + 1))
        assert not b.select(0.0)
        for k in range(memory.MAX_QUEUED + 10):  # a reader that never reads: bounded
            a.write(k.to_bytes(2, "little"))
        assert len(b.inbox) == memory.MAX_QUEUED and b.recv() == b"\x00\x00"
        b.close()
    finally:
        a.close()


def test_one_end_per_side_and_names_are_checked() -> None:
    name = memory.new_pipe_name()
    a = connect(f"memin:{name}", 1, 1)
    try:
        with pytest.raises(ValueError, match="already has its 'in' end"):
            connect(f"memin:{name}", 1, 1)
    finally:
        a.close()
    with pytest.raises(ValueError, match="must be non-empty"):
        connect("memout:", 1, 1)
    with pytest.raises(ValueError, match="not a memory pipe end"):
        memory.MemoryConnection("udpin:127.0.0.1:1")


def test_closing_both_ends_frees_the_name_and_closed_ends_send_nothing() -> None:
    name = memory.new_pipe_name()
    a = connect(f"memin:{name}", 1, 1)
    b = connect(f"memout:{name}", 255, 191)
    b.close()
    b.write(b"after close")
    assert a.recv() == b"" and a.peer is None
    a.close()
    a.close()  # idempotent
    assert name not in memory._PIPES
    again = connect(f"memin:{name}", 1, 1)  # the name can be used again
    again.close()
