"""MavlinkLink.poll's waiting and draining: a frame queued behind the first one comes back too.

Fed over 127.0.0.1 by a bare socket; datagrams are packed by pymavlink itself.
"""

from __future__ import annotations

import socket
import time

import pytest

from companion.runtime.config import LinkConfig
from companion.runtime.link import MavlinkLink
from companion.runtime.plant_process import free_udp_port
from mavlink_defs import load_dialect

pytestmark = pytest.mark.timeout(30)

D = load_dialect()


def _frame(t_us: int) -> bytes:
    mav = D.MAVLink(None, 1, 1)
    ms = t_us // 1000
    return b"".join(
        m.pack(mav)
        for m in (
            D.MAVLink_attitude_message(ms, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0),
            D.MAVLink_local_position_ned_message(ms, 0, 0, 0, 0, 0, 0),
            D.MAVLink_ffb_actuator_state_message(t_us, [0.0] * 8, 1, 6, 0),
        )
    )


@pytest.fixture
def rig():
    port = free_udp_port()
    link = MavlinkLink(LinkConfig(connection=f"udpin:127.0.0.1:{port}", drain_after_frame_s=0.01))
    link.open()
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    yield link, tx, ("127.0.0.1", port)
    tx.close()
    link.close()


def test_frames_queued_together_come_back_together(rig) -> None:
    link, tx, addr = rig
    for t_us in (4000, 8000, 12000):
        tx.sendto(_frame(t_us), addr)
    time.sleep(0.05)  # all three queued before the poll
    frames = link.poll(1.0)
    assert [f.time_usec for f in frames] == [4000, 8000, 12000]


def test_a_lone_frame_comes_back_at_once_and_an_empty_poll_waits(rig) -> None:
    link, tx, addr = rig
    t0 = time.monotonic()
    assert link.poll(0.05) == []
    assert time.monotonic() - t0 >= 0.045  # waited for the timeout
    tx.sendto(_frame(4000), addr)
    t0 = time.monotonic()
    frames = link.poll(1.0)
    assert [f.time_usec for f in frames] == [4000]
    assert time.monotonic() - t0 < 0.5  # did not wait for the timeout
    assert link.counters.bad_data == 0
