"""The companion's directly packed command is the datagram pymavlink packs.

On an unsigned MAVLink 2 link :meth:`MavlinkLink.send_actuators` packs
HIL_ACTUATOR_CONTROLS itself (one struct, or ``pack_v2`` when MAVLink 2 would
truncate the payload). The reference is pymavlink's ``hil_actuator_controls``
message packed with the same sender ids and sequence number; the datagram is
read at the plant's end of an in-memory pipe.
"""

from __future__ import annotations

import numpy as np
import pytest

from companion.runtime.config import LinkConfig
from companion.runtime.link import MavlinkLink
from mavlink_defs import connect, load_dialect, memory

D = load_dialect()


@pytest.mark.parametrize("seq", [0, 200, 255])
@pytest.mark.parametrize(
    "controls",
    [[0.5, 0.25, 1.0, -0.1, 0.0, 0.9], [0.0] * 6, [1.0, -1.0, 1e-40, -0.0, 0.5, 2.0]],
)
def test_command_datagram_is_what_pymavlink_packs(controls: list[float], seq: int) -> None:
    name = memory.new_pipe_name()
    plant_end = connect(f"memin:{name}", 1, 1)
    link = MavlinkLink(LinkConfig(connection=f"memout:{name}"))
    link.open()
    try:
        assert link._hil_layout is not None  # the direct path is the one under test
        while plant_end.recv():  # the link's first HEARTBEAT
            pass
        link._mav.seq = seq
        link.send_actuators(np.array(controls), 4_000_000)
        sent = plant_end.recv()
        mav = D.MAVLink(None, link._mav.srcSystem, link._mav.srcComponent)
        mav.seq = seq
        padded = controls + [0.0] * 10
        expected = D.MAVLink_hil_actuator_controls_message(
            4_000_000, padded, D.MAV_MODE_FLAG_SAFETY_ARMED, 0
        ).pack(mav)
        assert sent == expected
        assert link._mav.seq == (seq + 1) % 256
        assert link.counters.tx_messages >= 1
    finally:
        link.close()
        plant_end.close()
