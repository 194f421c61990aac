"""A ``udpout`` connection to a loopback peer listens on 127.0.0.1 only, never on every interface."""

from __future__ import annotations

import socket

import pytest

from mavlink_defs.dialect import connect


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.mark.parametrize("host", ["127.0.0.1", "localhost"])
def test_udpout_to_loopback_is_bound_to_loopback(host: str) -> None:
    peer = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    peer.bind(("127.0.0.1", 0))
    peer.settimeout(2.0)
    conn = connect(f"udpout:{host}:{peer.getsockname()[1]}", 1, 191)
    try:
        local = conn.port.getsockname()
        assert local[0] == "127.0.0.1" and local[1] != 0  # bound before anything was sent
        conn.write(b"ping")
        data, addr = peer.recvfrom(64)
        assert data == b"ping" and addr == local  # the send leaves from that address
        peer.sendto(b"pong", addr)
        conn.port.settimeout(2.0)
        assert conn.port.recv(64) == b"pong"  # and the answer comes back to it
    finally:
        conn.close()
        peer.close()


def test_udpin_keeps_its_own_address() -> None:
    port = _free_port()
    conn = connect(f"udpin:127.0.0.1:{port}", 1, 1)
    try:
        assert conn.port.getsockname() == ("127.0.0.1", port)
    finally:
        conn.close()
