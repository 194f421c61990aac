"""Access control on the PX4 route's router, against the real PX4 SITL build (SIH).

The router of ``docs/autopilot.md`` ("Security"): PX4's plain TCP listener on
loopback, a TLS listener for other computers, and an access-control rule that denies
every remote session (any link protocol) ``put``/``delete`` on ``*/fmu/in/**``; the
companion publishes from the router's own session, which no link rule applies to.
A second session (over TLS, and over PX4's TCP listener) publishes ActuatorMotors at
0.9 on PX4's key while the companion publishes 0.1: with the access control PX4's
PWM outputs stay at the companion's value; without it (the control run) the foreign
samples reach PX4's outputs.
"""

from __future__ import annotations

import json
import math
import shutil
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np
import pytest
import zenoh
from px4_zenoh_helpers import GroundStation, heard_ground_station, write_bridge_files

from companion.runtime.config import LinkConfig
from companion.runtime.px4_zenoh import Px4ZenohLink, Px4ZenohOptions
from px4_msgs import codec
from tests.utils.firmware import needs_px4
from tests.utils.px4_sih import Px4Sih
from vehicle_defs import default_outputs

#: A SIH airframe too heavy to lift and too stiff to tip over within a test (kg, kg m^2).
STIFF = (("SIH_MASS", "20"), ("SIH_IXX", "50"), ("SIH_IYY", "50"), ("SIH_IZZ", "50"))

pytestmark = [
    needs_px4,
    pytest.mark.timeout(240),
    pytest.mark.skipif(
        shutil.which("openssl") is None, reason="needs openssl for the test certificates"
    ),
]

PORT, TLS_PORT = 17451, 17452
PX4_ENDPOINT = f"tcp/127.0.0.1:{PORT}"
TLS_ENDPOINT = f"tls/127.0.0.1:{TLS_PORT}"
OURS, FOREIGN = 0.1, 0.9
PWM_MIN, PWM_MAX = 1000, 2000


def certificates(folder: Path) -> None:
    """A test CA and a router certificate for 127.0.0.1 signed by it (``ca.pem``,
    ``router.pem``, ``router.key``)."""

    def sh(*args: str) -> None:
        subprocess.run(args, check=True, capture_output=True, cwd=folder)

    sh("openssl", "req", "-x509", "-newkey", "rsa:2048", "-nodes", "-days", "1",
       "-subj", "/CN=ffb-test-ca", "-keyout", "ca.key", "-out", "ca.pem")  # fmt: skip
    sh("openssl", "req", "-newkey", "rsa:2048", "-nodes", "-subj", "/CN=ffb-px4-router",
       "-keyout", "router.key", "-out", "router.csr")  # fmt: skip
    (folder / "ext.cnf").write_text(
        "basicConstraints=CA:FALSE\nsubjectAltName=IP:127.0.0.1\nextendedKeyUsage=serverAuth\n"
    )
    sh("openssl", "x509", "-req", "-in", "router.csr", "-CA", "ca.pem", "-CAkey", "ca.key",
       "-CAcreateserial", "-days", "1", "-extfile", "ext.cnf", "-out", "router.pem")  # fmt: skip


def router_config(folder: Path, acl: bool) -> Path:
    """The documented router configuration (with or without its access control)."""
    conf: dict = {
        "mode": "router",
        "listen": {"endpoints": [PX4_ENDPOINT, TLS_ENDPOINT]},
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
        "transport": {
            "link": {
                "tls": {
                    "listen_private_key": str(folder / "router.key"),
                    "listen_certificate": str(folder / "router.pem"),
                }
            }
        },
    }
    if acl:
        conf["access_control"] = {
            "enabled": True,
            "default_permission": "allow",
            "rules": [
                {
                    "id": "only the companion commands PX4",
                    "permission": "deny",
                    "flows": ["ingress"],
                    "messages": ["put", "delete"],
                    "key_exprs": ["*/fmu/in/**"],
                }
            ],
            "subjects": [
                {"id": "every remote session", "link_protocols": ["tcp", "tls", "udp", "quic"]}
            ],
            "policies": [
                {"rules": ["only the companion commands PX4"], "subjects": ["every remote session"]}
            ],
        }
    path = folder / ("router_acl.json5" if acl else "router_open.json5")
    path.write_text(json.dumps(conf, indent=2))
    return path


def foreign_session(folder: Path, endpoint: str) -> zenoh.Session:
    conf: dict = {
        "mode": "client",
        "connect": {"endpoints": [endpoint]},
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
    }
    if endpoint.startswith("tls/"):
        conf["transport"] = {"link": {"tls": {"root_ca_certificate": str(folder / "ca.pem")}}}
    return zenoh.open(zenoh.Config.from_json5(json.dumps(conf)))


@pytest.fixture
def px4():
    """A PX4 of the test's own (a start takes about a second): a flight ends with the
    bridge stopped, an offboard loss that leaves the armed PX4 in its failsafe, in which
    the route rightly streams nothing, so the next flight needs a fresh PX4."""
    with tempfile.TemporaryDirectory(prefix="ffb-px4z-acl-") as tmp:
        p = Px4Sih(Path(tmp) / "px4", zenoh_port=PORT)
        p.start()
        try:
            p.shell("logger", "stop")
            p.param_set("COM_DISARM_PRFLT", "-1")
            for name, value in (
                ("SIH_MASS", "20"),
                ("SIH_IXX", "50"),
                ("SIH_IYY", "50"),
                ("SIH_IZZ", "50"),
            ):
                p.param_set(name, value)
            write_bridge_files(p, best_effort=True)  # zenoh/*.csv with the fix applied
            yield p
        finally:
            p.stop()


@pytest.fixture
def gcs(px4):
    """A :class:`GroundStation` that heard the test's PX4."""
    with heard_ground_station() as g:
        yield g


@pytest.fixture(scope="module")
def certs(tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("certs")
    certificates(folder)
    return folder


def fly_with_intruders(px4: Px4Sih, gcs: GroundStation, certs: Path, acl: bool) -> list[list[int]]:
    """Companion at 0.1 on motors 1-3, intruders (TLS and TCP) at 0.9; PX4's PWM of
    motors 1-3 while both publish, in OFFBOARD."""
    options = Px4ZenohOptions(
        router=PX4_ENDPOINT,
        config_file=str(router_config(certs, acl)),
        outputs=default_outputs("trirotor"),
    )
    link = Px4ZenohLink(
        LinkConfig(connection=PX4_ENDPOINT, profile="autopilot", output="px4_zenoh"), options
    )
    link.open()
    intruders: list[zenoh.Session] = []
    try:
        px4.zenoh_restart()
        command = np.array([OURS] * 3 + [0.0] * 3)
        nxt = time.monotonic()

        def run(seconds: float, intrude: list | None = None) -> None:
            nonlocal nxt
            end = time.monotonic() + seconds
            while time.monotonic() < end:
                link.poll(0.001)
                link.heartbeat_if_due(time.monotonic())
                if time.monotonic() >= nxt:
                    nxt += 0.004
                    link.send_actuators(command, 0)
                    for pub in intrude or ():
                        pub.put(foreign)

        run(3.0)
        assert link.keys is not None, "the route found no keys"
        if not gcs.armed:
            gcs.arm()
        run(1.0)
        assert gcs.offboard() == 0
        run(1.0)
        assert link.session.mode_active, "PX4 not in OFFBOARD"
        foreign = codec("ActuatorMotors").encode(control=[FOREIGN] * 3 + [math.nan] * 9)
        intruders = [foreign_session(certs, TLS_ENDPOINT), foreign_session(certs, PX4_ENDPOINT)]
        pubs = [
            s.declare_publisher(s.declare_keyexpr(link.keys["actuator_motors"])) for s in intruders
        ]
        t0 = time.monotonic()
        run(3.0, pubs)
        return [pwm[:3] for t, pwm in gcs.servo_after(t0 + 0.5)]
    finally:
        for s in intruders:
            s.close()
        link.release_outputs(0)
        link.close()
        # the bridge is left running: the PX4 is this test's own and stopped next (a bridge's
        # stop takes 3-5 s, a PX4's SIGTERM well under one)


def test_with_access_control_a_foreign_session_never_reaches_px4(px4, gcs, certs):
    pwm = fly_with_intruders(px4, gcs, certs, acl=True)
    ours = PWM_MIN + (PWM_MAX - PWM_MIN) * OURS
    print(
        f"with access control: {len(pwm)} PWM samples, range {min(map(min, pwm))}..{max(map(max, pwm))} us"
    )
    assert len(pwm) > 50
    assert all(abs(v - ours) <= 15 for p in pwm for v in p), sorted({v for p in pwm for v in p})


def test_without_access_control_the_foreign_samples_do_reach_px4(px4, gcs, certs):
    """The control run: the same intruders without the access control move PX4's outputs,
    so the test above can fail."""
    pwm = fly_with_intruders(px4, gcs, certs, acl=False)
    foreign = PWM_MIN + (PWM_MAX - PWM_MIN) * FOREIGN
    hits = sum(1 for p in pwm if any(abs(v - foreign) <= 15 for v in p))
    print(
        f"without access control: {hits} of {len(pwm)} PWM samples at the intruder's {foreign:.0f} us"
    )
    assert hits > 10
