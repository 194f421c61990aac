"""How the real-time plant puts a state frame on the wire: one datagram by default, one per
message on request, and always one per message when it emulates a firmware's streams."""

from __future__ import annotations

import socket
import threading
import time

import pytest

from mavlink_defs import load_dialect
from sitl_plant.plant import PlantConfig
from sitl_plant.server import PlantServer, ServerConfig

pytestmark = pytest.mark.timeout(60)

D = load_dialect()
STATE = ("ATTITUDE", "LOCAL_POSITION_NED", "FFB_ACTUATOR_STATE")


def _datagrams(
    server_cfg: ServerConfig, seconds: float = 0.6, ask_streams: bool = False
) -> list[list[str]]:
    """The message names of each datagram the real-time plant sent a client in ``seconds``
    (``ask_streams``: first ask for ATTITUDE and LOCAL_POSITION_NED at 50 Hz, as a
    companion asks a firmware)."""
    server = PlantServer(PlantConfig(vehicle="quadrotor"), server_cfg)
    port = server.link.local_address()[1]
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    mav = D.MAVLink(None, 1, 191)
    out: list[list[str]] = []
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind(("127.0.0.1", 0))
        sock.settimeout(0.2)
        hb = mav.heartbeat_encode(D.MAV_TYPE_ONBOARD_CONTROLLER, D.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        if ask_streams:
            for msg_id in (D.MAVLINK_MSG_ID_ATTITUDE, D.MAVLINK_MSG_ID_LOCAL_POSITION_NED):
                ask = mav.command_long_encode(
                    1, 1, D.MAV_CMD_SET_MESSAGE_INTERVAL, 0, msg_id, 20000, 0, 0, 0, 0, 0
                )
                sock.sendto(ask.pack(mav), ("127.0.0.1", port))
        end = time.monotonic() + seconds
        try:
            while time.monotonic() < end:
                sock.sendto(hb.pack(mav), ("127.0.0.1", port))
                try:
                    data = sock.recv(65535)
                except TimeoutError:
                    continue
                parser = D.MAVLink(None)
                out.append([m.get_type() for m in parser.parse_buffer(data) or []])
        finally:
            server.stop.set()
            thread.join(5)
    assert not thread.is_alive()
    return out


def _state_datagrams(got: list[list[str]]) -> list[list[str]]:
    return [names for names in got if set(names) & set(STATE)]


def test_a_real_time_frame_is_one_datagram_by_default() -> None:
    got = _state_datagrams(_datagrams(ServerConfig(connection="udpin:127.0.0.1:0")))
    assert len(got) > 20
    assert all(names == list(STATE) for names in got)


def test_no_frame_datagram_sends_each_message_on_its_own() -> None:
    cfg = ServerConfig(connection="udpin:127.0.0.1:0", frame_datagram=False)
    got = _state_datagrams(_datagrams(cfg))
    assert len(got) > 60
    assert all(len(names) == 1 for names in got)
    assert {names[0] for names in got} == set(STATE)


def test_an_emulated_firmware_sends_its_streams_one_message_each() -> None:
    cfg = ServerConfig(connection="udpin:127.0.0.1:0", autopilot="ardupilot-4.6")
    assert cfg.frame_datagram  # the default, which the emulation does not follow
    got = [names for names in _datagrams(cfg, seconds=1.0, ask_streams=True) if names]
    streamed = [names for names in got if "ATTITUDE" in names or "LOCAL_POSITION_NED" in names]
    assert len(streamed) > 20
    assert all(len(names) == 1 for names in got)
