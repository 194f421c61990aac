"""``ffb-sitl --ardupilot-json`` as a child process: serves servo packets, counts junk,
detects a restart, exits 0 on SIGTERM with its counters logged (127.0.0.1 only)."""

from __future__ import annotations

import json
import os
import signal
import socket
import struct
import subprocess
import sys
import time

import pytest

from sitl_plant.cli import main
from tests.integration.test_sitl_cli import _free_port

pytestmark = pytest.mark.timeout(60)
CMD = [sys.executable, "-m", "sitl_plant.cli"]


def _packet(k: int, pwm: list[int]) -> bytes:
    return struct.pack("<HHI16H", 18458, 1200, k, *pwm, *([0] * (16 - len(pwm))))


def test_json_physics_serves_counts_and_stops_cleanly() -> None:
    port = _free_port()
    proc = subprocess.Popen(
        CMD
        + [
            "--vehicle",
            "quadrotor",
            "--ardupilot-json",
            "--json-port",
            str(port),
            "--log-level",
            "INFO",
        ],
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )
    ap = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        ap.bind(("127.0.0.1", 0))
        ap.settimeout(0.5)
        answer = b""
        deadline = time.monotonic() + 30.0
        while not answer and time.monotonic() < deadline:  # until the plant has bound its port
            ap.sendto(_packet(0, [1500] * 4), ("127.0.0.1", port))
            try:
                answer = ap.recv(4096)
            except TimeoutError:
                pass
        assert answer, "no answer from ffb-sitl --ardupilot-json within 30 s"
        ap.settimeout(5.0)
        for k in range(1, 100):
            ap.sendto(_packet(k, [1500] * 4), ("127.0.0.1", port))
            r = json.loads(ap.recv(4096))
        assert r["timestamp"] == pytest.approx(100 / 1200)
        ap.sendto(b"\xfd\x09junk", ("127.0.0.1", port))  # dropped, no answer
        ap.sendto(_packet(0, [1500] * 4), ("127.0.0.1", port))  # a restarted ArduPilot
        assert json.loads(ap.recv(4096))["timestamp"] == pytest.approx(1 / 1200)
    finally:
        ap.close()
        os.killpg(proc.pid, signal.SIGTERM)
        try:
            _, err = proc.communicate(timeout=10)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            _, err = proc.communicate()
    assert proc.returncode == 0, err
    assert f"ArduPilot JSON physics on udp 127.0.0.1:{port}" in err
    assert "ArduPilot restarted (frame_count 0 after 99)" in err
    assert "dropped datagram" in err and "6-byte datagram" in err
    assert "101 steps" in err and "1 restarts" in err and "1 malformed" in err


@pytest.mark.parametrize(
    "args,message",
    [
        (["--instance", "-1"], "instance must be >= 0"),
        (["--json-port", "65530", "--instance", "1"], "not a UDP port"),
        (["--home", "95,0,0"], "latitude"),
        (["--home", "1,2"], "three"),
    ],
)
def test_bad_json_physics_options_exit_2(args: list[str], message: str, capsys) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["--ardupilot-json", *args])
    assert exc.value.code == 2
    assert message in capsys.readouterr().err
