"""``udpin``: the companion writes its commands only to the vehicle, never to whoever else sent to its port.

pymavlink's UDP server writes to every address it has heard from; the link
pins the destination to the vehicle's address once the vehicle is heard, and
caps the peer set before that. Real 127.0.0.1 sockets; frames packed by pymavlink.
"""

from __future__ import annotations

import select
import socket
import time

import numpy as np
import pytest

from companion.runtime.config import LinkConfig
from companion.runtime.link import UDPIN_MAX_PEERS, MavlinkLink
from companion.runtime.plant_process import free_udp_port
from mavlink_defs import load_dialect

pytestmark = pytest.mark.timeout(30)
D = load_dialect()


def _socket() -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    s.settimeout(0.3)
    return s


def _received(*socks: socket.socket, quiet_s: float = 0.3) -> list[int]:
    """Datagrams each socket receives until none of them has received one for ``quiet_s``."""
    counts = [0] * len(socks)
    while True:
        ready, _, _ = select.select(socks, [], [], quiet_s)
        if not ready:
            return counts
        for s in ready:
            s.recv(4096)
            counts[socks.index(s)] += 1


@pytest.mark.slow
def test_commands_go_only_to_the_vehicle_and_strangers_are_capped():
    port = free_udp_port()
    link = MavlinkLink(LinkConfig(connection=f"udpin:127.0.0.1:{port}"))
    link.open()
    strangers = [_socket() for _ in range(UDPIN_MAX_PEERS + 4)]
    vehicle = _socket()
    try:
        foreign = D.MAVLink(None, 42, 1)
        for s in strangers:
            s.sendto(
                D.MAVLink_heartbeat_message(2, 3, 0, 0, 4, 3).pack(foreign), ("127.0.0.1", port)
            )
        deadline = time.monotonic() + 3
        while link.counters.rx_foreign < len(strangers) and time.monotonic() < deadline:
            link.poll(0.05)
        assert link.counters.rx_foreign == len(strangers)
        assert (
            len(link.udp_peers.candidates) == UDPIN_MAX_PEERS
        )  # capped before the vehicle is heard
        _received(*strangers)  # whatever went out before the vehicle was heard
        mav = D.MAVLink(None, 1, 1)
        vehicle.sendto(
            D.MAVLink_heartbeat_message(15, 12, 0, 0, 4, 3).pack(mav), ("127.0.0.1", port)
        )
        deadline = time.monotonic() + 3
        while not link.vehicle_heard and time.monotonic() < deadline:
            link.poll(0.05)
        for k in range(5):
            link.send_actuators(np.zeros(6), 4000 * k)
        assert _received(vehicle, *strangers) == [5] + [0] * len(strangers)
        strangers[0].sendto(
            D.MAVLink_heartbeat_message(2, 3, 0, 0, 4, 3).pack(foreign), ("127.0.0.1", port)
        )
        link.poll(0.2)
        link.send_actuators(np.zeros(6), 99_000)
        assert _received(vehicle, strangers[0]) == [1, 0]  # a stranger cannot re-enter
    finally:
        for s in [*strangers, vehicle]:
            s.close()
        link.close()


def _autopilot_link(port: int) -> MavlinkLink:
    """An open autopilot-profile link (the ArduPilot route) on ``udpin`` 127.0.0.1:``port``."""
    link = MavlinkLink(
        LinkConfig(
            connection=f"udpin:127.0.0.1:{port}", profile="autopilot", output="ardupilot_lua"
        )
    )
    link.open()
    return link


def _state_datagram(mav, t_ms: int, z: float) -> bytes:
    """LOCAL_POSITION_NED then ATTITUDE (which completes a frame) at ``t_ms``, NED ``z`` m."""
    return D.MAVLink_local_position_ned_message(t_ms, 0, 0, z, 0, 0, 0).pack(mav) + (
        D.MAVLink_attitude_message(t_ms, 0, 0, 0, 0, 0, 0).pack(mav)
    )


@pytest.mark.slow
def test_a_second_vehicle_with_the_same_ids_is_ignored_until_the_first_falls_silent():
    port = free_udp_port()
    link = _autopilot_link(port)
    first, second = _socket(), _socket()
    mav_first, mav_second = D.MAVLink(None, 1, 1), D.MAVLink(None, 1, 1)  # both system 1
    frames: list = []

    def poll_for(seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            frames.extend(link.poll(0.01))

    try:
        hb = D.MAVLink_heartbeat_message(2, 3, 129, 0, 4, 3)  # armed, so commands go out
        first.sendto(hb.pack(mav_first), ("127.0.0.1", port))
        poll_for(0.2)
        assert link.vehicle_heard
        foreign_before = link.counters.rx_foreign
        for k in range(10):  # both send states, interleaved: only the first's are used
            first.sendto(_state_datagram(mav_first, 100 + k, -1.0), ("127.0.0.1", port))
            second.sendto(_state_datagram(mav_second, 100 + k, -5.0), ("127.0.0.1", port))
            poll_for(0.02)
        poll_for(0.1)
        assert len(frames) == 10
        assert all(abs(f.position[2] - 1.0) < 1e-9 for f in frames)  # NED z -1 m is 1 m up
        assert link.counters.rx_foreign - foreign_before == 20  # the second's 2 x 10 messages
        link.send_actuators(np.zeros(6), 1_000)
        assert link.counters.tx_gated == 0
        to_first, to_second = _received(first, second)  # the command, and the session's requests
        assert to_first >= 1 and to_second == 0
        # the first falls silent (a restarted autopilot comes back from a new port)
        time.sleep(1.2)
        frames.clear()
        second.sendto(hb.pack(mav_second), ("127.0.0.1", port))
        second.sendto(_state_datagram(mav_second, 500, -5.0), ("127.0.0.1", port))
        poll_for(0.2)
        assert len(frames) == 1 and abs(frames[0].position[2] - 5.0) < 1e-9
        link.send_actuators(np.zeros(6), 2_000)
        to_first, to_second = _received(first, second)
        assert to_first == 0 and to_second >= 1
    finally:
        first.close()
        second.close()
        link.close()


@pytest.mark.slow
def test_second_vehicles_from_many_addresses_are_said_once_each_up_to_the_cap():
    port = free_udp_port()
    link = _autopilot_link(port)
    vehicle = _socket()
    others = [_socket() for _ in range(UDPIN_MAX_PEERS + 3)]
    hb = D.MAVLink_heartbeat_message(2, 3, 129, 0, 4, 3)
    try:
        vehicle.sendto(hb.pack(D.MAVLink(None, 1, 1)), ("127.0.0.1", port))
        link.poll(0.2)
        assert link.vehicle_heard
        foreign_before = link.counters.rx_foreign
        for _ in range(3):  # each address three times, the vehicle heard between them
            for s in others:
                s.sendto(hb.pack(D.MAVLink(None, 1, 1)), ("127.0.0.1", port))
            vehicle.sendto(hb.pack(D.MAVLink(None, 1, 1)), ("127.0.0.1", port))
            end = time.monotonic() + 0.2
            while time.monotonic() < end:
                link.poll(0.02)
        said = [e for e in link.session.take_events() if e.kind == "second_vehicle"]
        assert len(said) == UDPIN_MAX_PEERS  # one per address, no more than the cap
        assert link.counters.rx_foreign - foreign_before == 3 * len(others)  # every one counted
    finally:
        for s in [vehicle, *others]:
            s.close()
        link.close()
