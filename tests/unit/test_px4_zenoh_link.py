"""The PX4 Zenoh link against a stand-in PX4 (a Zenoh client on loopback) - no firmware.

The stand-in declares PX4's liveliness tokens, publishes VehicleStatus, VehicleAttitude
and VehicleLocalPosition serialised by rosbags (an independent CDR implementation) and
records what the link publishes on ``fmu/in/**``, decoded by rosbags too.
"""

from __future__ import annotations

import json
import math
import threading
import time

import numpy as np
import pytest
import zenoh

from companion.runtime.config import LinkConfig
from companion.runtime.px4_zenoh import Px4ZenohLink, Px4ZenohOptions
from companion.runtime.px4_zenoh_session import ROUTE_TOPICS
from px4_msgs import definition, type_hash
from tests.utils.px4_rosbags import px4_typestore
from vehicle_defs import default_outputs

# One fixed router port for the module: its tests run one after another on one xdist
# worker (two at once on two workers would both listen on it).
pytestmark = [pytest.mark.slow, pytest.mark.xdist_group("px4_zenoh_link")]

PORT = 17470
ENDPOINT = f"tcp/127.0.0.1:{PORT}"
NODE = "px4_feedfeed000000000000000000000000"


@pytest.fixture(scope="module")
def store():
    return px4_typestore()


def key(need) -> str:
    d = definition(need.message)
    return f"0/{need.topic}/{d.dds_type_name}/{type_hash(d)}"


class FakePx4:
    """Tokens, state samples out, command samples in (see the module docstring)."""

    def __init__(self, store) -> None:
        self.store = store
        conf = {
            "mode": "client",
            "connect": {"endpoints": [ENDPOINT]},
            "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
        }
        self.session = zenoh.open(zenoh.Config.from_json5(json.dumps(conf)))
        self.tokens = []
        for need in ROUTE_TOPICS.values():
            d = definition(need.message)
            t = need.topic.replace("/", "%")
            tok = (
                f"@ros2_lv/0/{self.session.zid()}/0/1/{need.px4_kind}/%/%/{NODE}/%{t}/"
                f"{d.dds_type_name}/{type_hash(d)}/::,7:,:,:,,"
            )
            self.tokens.append(self.session.liveliness().declare_token(tok))
        self.lock = threading.Lock()
        self.received: list[tuple[str, object]] = []
        self.sub = self.session.declare_subscriber("0/fmu/in/**", self._on)
        self.pubs = {
            name: self.session.declare_publisher(key(ROUTE_TOPICS[name]))
            for name in (
                "vehicle_status",
                "vehicle_attitude",
                "vehicle_local_position",
                "vehicle_command_ack",
            )
        }

    def _on(self, sample) -> None:
        topic = str(sample.key_expr).split("/")[3]
        msg = ROUTE_TOPICS[topic].message
        value = self.store.deserialize_cdr(sample.payload.to_bytes(), f"px4_msgs/msg/{msg}")
        with self.lock:
            self.received.append((topic, value))

    def of(self, topic: str) -> list:
        with self.lock:
            return [v for t, v in self.received if t == topic]

    def clear(self) -> None:
        with self.lock:
            self.received.clear()

    def publish(self, name: str, **values) -> None:
        msg = ROUTE_TOPICS[name].message
        cls = self.store.types[f"px4_msgs/msg/{msg}"]
        kwargs = {}
        for f in definition(msg).fields:
            v = values.get(f.name, False if f.type == "bool" else 0)
            if f.length is not None:
                dtype = (
                    np.float32
                    if f.type == "float32"
                    else np.uint8
                    if f.type in ("uint8", "bool")
                    else np.float64
                )
                v = np.array(v if f.name in values else [0] * f.length, dtype=dtype)
            kwargs[f.name] = v
        self.pubs[name].put(bytes(self.store.serialize_cdr(cls(**kwargs), f"px4_msgs/msg/{msg}")))

    def status(self, armed: bool, nav: int) -> None:
        self.publish("vehicle_status", arming_state=2 if armed else 1, nav_state=nav)

    def close(self) -> None:
        self.session.close()


def pump(link: Px4ZenohLink, seconds: float, send=None) -> list:
    frames = []
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        frames += link.poll(0.01)
        link.heartbeat_if_due(time.monotonic())
        if send is not None:
            link.send_actuators(np.asarray(send, dtype=float), 0)
    return frames


@pytest.fixture
def link_and_px4(store):
    cfg = LinkConfig(connection=ENDPOINT, profile="autopilot", output="px4_zenoh")
    link = Px4ZenohLink(cfg, Px4ZenohOptions(router=ENDPOINT, outputs=default_outputs("trirotor")))
    link.open()
    px4 = FakePx4(store)
    try:
        pump(link, 0.5)
        assert link.keys is not None, "no keys resolved from the stand-in's tokens"
        yield link, px4
    finally:
        px4.close()
        link.close()


def test_gating_order_mapping_and_hand_over(link_and_px4):
    link, px4 = link_and_px4
    command = [0.2, 0.4, 0.6, -0.5, 0.0, 0.5]
    px4.status(False, 4)
    pump(link, 0.3, command)
    assert px4.received == [] and link.counters.tx_gated > 0  # disarmed: nothing

    px4.status(True, 2)  # armed in POSCTL
    pump(link, 0.3, command)
    ocm = px4.of("offboard_control_mode")
    assert len(ocm) > 5 and all(m.direct_actuator and not m.position for m in ocm)
    assert px4.of("actuator_motors") == [] and px4.of("actuator_servos") == []
    assert not link.engaged

    px4.status(True, 14)  # OFFBOARD
    pump(link, 0.3, command)
    assert link.engaged
    motors, servos = px4.of("actuator_motors"), px4.of("actuator_servos")
    assert motors and servos
    m, s = motors[-1].control, servos[-1].control
    assert m[:3].tolist() == pytest.approx([0.2, 0.4, 0.6])
    assert all(math.isnan(v) for v in m[3:])
    assert s[:3].tolist() == pytest.approx([-0.5, 0.0, 0.5])
    assert all(math.isnan(v) for v in s[3:])

    px4.clear()

    def answer():  # PX4 acknowledges DO_SET_MODE and goes to Hold
        end = time.monotonic() + 1.0
        while time.monotonic() < end and not px4.of("vehicle_command"):
            time.sleep(0.005)
        px4.publish("vehicle_command_ack", command=176, result=0)
        px4.status(True, 4)

    t = threading.Thread(target=answer)
    t.start()
    link.release_outputs(0)
    t.join()
    cmds = px4.of("vehicle_command")
    assert cmds, "no VehicleCommand on the stop"
    c = cmds[0]
    assert (c.command, c.param1, c.param2, c.param3) == (176, 1.0, 4.0, 3.0)
    assert c.from_external and (c.target_system, c.target_component) == (1, 1)
    # no last "safe" sample on the stop: what arrives (in flight before it) is the command
    assert all(
        m.control[:3].tolist() == pytest.approx([0.2, 0.4, 0.6]) for m in px4.of("actuator_motors")
    )
    time.sleep(0.1)
    px4.clear()
    pump(link, 0.2, command)
    assert px4.received == []  # handed over: nothing more


def test_state_samples_become_frames_in_the_paper_frames(link_and_px4):
    link, px4 = link_and_px4
    px4.publish(
        "vehicle_local_position",
        timestamp_sample=996_000,  # the estimator's sample before the attitude's
        xy_valid=True,
        z_valid=True,
        x=1.0,
        y=2.0,
        z=-3.0,
        vx=0.5,
        vy=-0.5,
        vz=0.25,
    )
    pump(link, 0.2)
    # yaw 0.5 rad (NED) about z: q = (cos 0.25, 0, 0, sin 0.25)
    q = [math.cos(0.25), 0.0, 0.0, math.sin(0.25)]
    px4.publish("vehicle_attitude", timestamp_sample=1_000_000, q=q)
    frames = pump(link, 0.3)
    assert frames, "no frame from a VehicleAttitude"
    f = frames[-1]
    assert f.time_usec == 1_000_000
    assert f.attitude == pytest.approx([0.0, 0.0, -0.5], abs=1e-6)
    assert f.position.tolist() == [1.0, -2.0, 3.0]
    assert f.velocity.tolist() == [0.5, 0.5, -0.25]


def test_a_bad_sample_is_counted_not_fatal(link_and_px4):
    link, px4 = link_and_px4
    px4.pubs["vehicle_attitude"].put(b"\x00\x00\x01\x00 not cdr")
    pump(link, 0.2)
    assert link.counters.bad_data == 1
