"""The companion's directly packed command is the datagram pymavlink packs.

On an unsigned MAVLink 2 link :meth:`MavlinkLink.send_actuators` packs
HIL_ACTUATOR_CONTROLS itself (one compiled call, or ``pack_v2`` for what it
refuses). The reference is pymavlink's ``hil_actuator_controls``
message packed with the same sender ids and sequence number; the datagram is
read at the plant's end of an in-memory pipe.
"""

from __future__ import annotations

import struct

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
        assert link._pack_hil is not None  # the compiled path is the one under test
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


def _sent_and_expected(controls: np.ndarray, seq: int, t_us: int) -> tuple[bytes, bytes]:
    """The datagram the link sends for ``controls`` and pymavlink's packing of them."""
    name = memory.new_pipe_name()
    plant_end = connect(f"memin:{name}", 1, 1)
    link = MavlinkLink(LinkConfig(connection=f"memout:{name}"))
    link.open()
    try:
        assert link._pack_hil is not None
        while plant_end.recv():  # the link's first HEARTBEAT
            pass
        link._mav.seq = seq
        link.send_actuators(controls, t_us)
        mav = D.MAVLink(None, link._mav.srcSystem, link._mav.srcComponent)
        mav.seq = seq
        padded = controls.tolist() + [0.0] * (16 - len(controls))
        expected = D.MAVLink_hil_actuator_controls_message(
            t_us, padded, D.MAV_MODE_FLAG_SAFETY_ARMED, 0
        ).pack(mav)
        return plant_end.recv(), expected
    finally:
        link.close()
        plant_end.close()


def test_random_commands_are_what_pymavlink_packs_and_decodes() -> None:
    """Doubles that float32 must round (ties, subnormals, signed zeros, NaN, infinities),
    any count up to 16, any sequence number and time: byte for byte pymavlink's datagram,
    and pymavlink decodes it (CRC checked) to the float32 of each control."""
    rng = np.random.default_rng(7)
    special = [np.nan, np.inf, -np.inf, -0.0, 1e-45, 3e-39, 1 + 2.0**-24, 1 + 3 * 2.0**-24]
    for k in range(60):
        n = int(rng.integers(0, 17))
        controls = rng.standard_normal(n) * 10.0 ** rng.integers(-40, 38, n)
        if n:
            controls[rng.integers(0, n)] = special[k % len(special)]
        t_us = int(rng.integers(0, 2**62))
        seq = int(rng.integers(0, 256))
        sent, expected = _sent_and_expected(controls, seq, t_us)
        assert sent == expected, (controls, seq, t_us)
        msg = D.MAVLink(None).parse_char(sent)
        assert msg is not None and msg.get_type() == "HIL_ACTUATOR_CONTROLS"
        assert msg.time_usec == t_us and msg.mode == D.MAV_MODE_FLAG_SAFETY_ARMED
        got = np.array(msg.controls[:n], dtype=np.float32)
        np.testing.assert_array_equal(got, controls.astype(np.float32))


@pytest.mark.parametrize("controls", [[1e39, 0.0], [0.0] * 17], ids=["beyond float32", "seventeen"])
def test_commands_struct_refuses_are_refused_alike(controls: list[float]) -> None:
    """What the message's wire format cannot hold (a control beyond float32, more than 16
    controls) raises the error struct raises for it, and nothing is sent."""
    wire = struct.Struct("<QQ16fB")  # HIL_ACTUATOR_CONTROLS: time_usec, flags, controls, mode
    padded = controls + [0.0] * (16 - len(controls))
    with pytest.raises((OverflowError, struct.error)) as reference:
        wire.pack(0, 0, *padded, D.MAV_MODE_FLAG_SAFETY_ARMED)
    name = memory.new_pipe_name()
    plant_end = connect(f"memin:{name}", 1, 1)
    link = MavlinkLink(LinkConfig(connection=f"memout:{name}"))
    link.open()
    try:
        while plant_end.recv():
            pass
        with pytest.raises(type(reference.value)):
            link.send_actuators(np.array(controls), 4000)
        assert plant_end.recv() == b""
    finally:
        link.close()
        plant_end.close()
