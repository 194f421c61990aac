"""The autopilot profile pairs each ATTITUDE with the newest LOCAL_POSITION_NED only when that
position belongs with it: not one from before a reboot (stamped after the attitude: the
vehicle's clock went back), not one older than ``LinkConfig.position_max_age_s``.

A rebooted autopilot streams its attitude before its position; pairing the new attitude with
the old boot's position made the restarted tri-rotor's first frames carry the position
where the vehicle was before the reboot, and the controller, restarted on that frame, flew
the restarted vehicle toward it (``tests/integration/test_autopilot_closed_loop.py``:
tilted past 1 rad within 2 s before this rule)."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

import numpy as np
import pytest

from companion.runtime.config import LinkConfig
from companion.runtime.link import MavlinkLink
from mavlink_defs import connect


@contextmanager
def _vehicle_and_link(require_position: bool) -> Iterator[tuple[MavlinkLink, Any]]:
    """An autopilot-profile link (``require_position`` as given) and the vehicle's end of it."""
    peer = connect("udpin:127.0.0.1:0", 1, 1)
    profile = dict(profile="autopilot", output="set_actuator_control_target")
    target = f"udpout:127.0.0.1:{peer.port.getsockname()[1]}"
    link = MavlinkLink(LinkConfig(connection=target, require_position=require_position, **profile))
    link.open()
    try:
        assert peer.recv_match(type="HEARTBEAT", blocking=True, timeout=2.0) is not None
        yield link, peer
    finally:
        link.close()
        peer.close()


@pytest.fixture
def linked() -> Iterator[tuple[MavlinkLink, Any]]:
    """A link that needs a position (the tri-rotor's), and the vehicle's end of it."""
    with _vehicle_and_link(require_position=True) as pair:
        yield pair


def _frames(link: MavlinkLink, peer: Any, *messages: tuple[str, int, float]) -> list:
    """Send ``(kind, time_boot_ms, x)`` messages (ATTITUDE with roll x, LOCAL_POSITION_NED at
    north x) in order and return the frames the link made of them."""
    for kind, t_ms, x in messages:
        if kind == "att":
            peer.mav.attitude_send(t_ms, x, 0.0, 0.0, 0, 0, 0)
        else:
            peer.mav.local_position_ned_send(t_ms, x, 0.0, -1.0, 0, 0, 0)
    frames: list = []
    for _ in range(20):
        frames += link.poll(0.05)
        if link.counters.rx_messages >= len(messages):
            break
    return frames


def test_a_position_from_before_a_reboot_is_not_paired_with_the_new_attitude(linked):
    link, peer = linked
    before = _frames(link, peer, ("pos", 4180, 2.5), ("att", 4184, 0.1))
    assert len(before) == 1
    np.testing.assert_allclose(before[0].position, [2.5, 0.0, 1.0])
    # the rebooted vehicle: its attitude first, stamped near 0, with no position of its own yet
    after = _frames(link, peer, ("att", 12, 0.0), ("att", 16, 0.0))
    assert after == [], "a frame of the new attitude and the old boot's position"
    assert link.counters.positions_unpaired == 1
    new = _frames(link, peer, ("pos", 18, 0.0), ("att", 20, 0.0))
    assert len(new) == 1
    np.testing.assert_allclose(new[0].position, [0.0, 0.0, 1.0])
    assert new[0].time_usec == 20_000


def test_a_position_older_than_its_limit_is_not_paired(linked):
    link, peer = linked
    limit_ms = 1e3 * link.cfg.position_max_age_s
    ok = _frames(link, peer, ("pos", 1000, 1.0), ("att", 1000 + int(limit_ms), 0.0))
    assert len(ok) == 1 and link.counters.positions_unpaired == 0  # at the limit: paired
    late = _frames(link, peer, ("att", 1001 + int(limit_ms), 0.0))
    assert late == [] and link.counters.positions_unpaired == 1


def test_without_a_required_position_the_frame_carries_none_rather_than_the_old_one():
    with _vehicle_and_link(require_position=False) as (link, peer):
        first = _frames(link, peer, ("pos", 5000, 3.0), ("att", 5002, 0.0))
        np.testing.assert_allclose(first[0].position, [3.0, 0.0, 1.0])
        rebooted = _frames(link, peer, ("att", 8, 0.2))
        assert len(rebooted) == 1
        np.testing.assert_allclose(rebooted[0].position, [0.0, 0.0, 0.0])  # none: zeros
        np.testing.assert_allclose(rebooted[0].attitude, [0.2, 0.0, 0.0])


def test_the_position_age_limit_must_be_a_positive_time():
    for bad in (0.0, -1.0, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="position_max_age_s"):
            LinkConfig(profile="autopilot", output="ardupilot_lua", position_max_age_s=bad)
