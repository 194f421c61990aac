"""MAVLink 2 signing in the closed loop: both ends signed, one end unsigned, a forgery mid-run, a bad key.

(a) runs ``ffb demo``'s own scenario function (plant as a ``ffb-sitl`` child
process); (b) and (c) run the plant server in a thread of this process so its
counters can be read, and the companion's real link and loop against it;
(d) runs the commands' entry points. Loopback 127.0.0.1 only; every plant,
thread and socket is stopped by the test. Forged frames are signed by
pymavlink's own signer with a wrong key, never by the code under test.
"""

from __future__ import annotations

import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from closed_loop_helpers import free_tcp_port, run_loop_with_action

from companion import cli as ffb_cli
from companion.commands import demo
from companion.runtime.config import FailsafeConfig, LinkConfig, LoopConfig
from companion.runtime.controller import build_law
from companion.runtime.link import LinkError, MavlinkLink
from companion.runtime.loop import Loop
from companion.telemetry.bus import TelemetryBus
from companion.telemetry.config import TelemetryConfig
from companion.telemetry.recorder import Recorder, read_mcap
from companion.trajectories import SquareWaves
from mavlink_defs import load_dialect
from mavlink_defs.signing import SigningConfig, now_timestamp, read_timestamp_file
from sitl_plant import cli as sitl_cli
from sitl_plant.plant import PlantConfig
from sitl_plant.server import PlantServer, ServerConfig

pytestmark = pytest.mark.timeout(60)

D = load_dialect()
KEY_HEX = "5a" * 16 + "c3" * 16
WRONG_KEY = bytes(range(201, 233))
FAR_FUTURE = 100 * 86_400 * 100_000  # 100 days in signing units (10 us)
TRAJ = SquareWaves(roll_amplitude=0.02, pitch_amplitude=0.04)


@pytest.fixture
def key_file(tmp_path: Path) -> Path:
    p = tmp_path / "link.key"
    p.write_text(KEY_HEX + "\n")
    p.chmod(0o600)
    return p


class _PlantThread:
    """The lockstep trainer plant server on udpin:127.0.0.1:<ephemeral> in a thread; ``stop()`` joins it."""

    def __init__(self, signing: SigningConfig | None) -> None:
        cfg = ServerConfig(connection="udpin:127.0.0.1:0", lockstep=True, signing=signing)
        self.server = PlantServer(PlantConfig(vehicle="quadrotor"), cfg)
        self.port = self.server.link.local_address()[1]
        self.thread = threading.Thread(target=self.server.run, daemon=True)
        self.thread.start()

    def stop(self) -> None:
        self.server.stop.set()
        self.thread.join(10)
        assert not self.thread.is_alive()


def _loop(
    connection: str,
    duration_s: float,
    signing: SigningConfig | None,
    telemetry=None,
    first_state_timeout_s: float = 10.0,
) -> tuple[Loop, MavlinkLink]:
    cfg = LoopConfig(
        vehicle="quadrotor",
        duration_s=duration_s,
        lockstep=True,
        first_state_timeout_s=first_state_timeout_s,
        failsafe=FailsafeConfig(state_timeout_s=2.0),
    )
    law, _ = build_law("quadrotor", "ffb", cfg.dt)
    link = MavlinkLink(LinkConfig(connection=connection, signing=signing))
    link.open()
    return Loop(cfg, link, law, TRAJ, telemetry=telemetry), link


def _forger(sysid: int, compid: int):
    """pymavlink packer signing with a wrong key and a timestamp 100 days ahead, on link id 0."""
    mav = D.MAVLink(None, sysid, compid)
    mav.signing.secret_key = WRONG_KEY
    mav.signing.sign_outgoing = True
    mav.signing.link_id = 0
    mav.signing.timestamp = now_timestamp() + FAR_FUTURE
    return mav


@pytest.mark.timeout(90)
def test_a_signed_lockstep_run_tracks_exactly_as_the_unsigned_one(key_file: Path) -> None:
    cfg = LoopConfig(
        vehicle="quadrotor",
        duration_s=3.0,
        lockstep=True,
        failsafe=FailsafeConfig(state_timeout_s=2.0),
    )
    common = dict(uncertainty="none", disturbance="none", seed=0, label="nominal")
    plain = demo.run_scenario(cfg, **common)
    signed = demo.run_scenario(cfg, **common, signing=SigningConfig(key_file=key_file))
    # Lockstep is deterministic: signing must not change a single number of the tracking.
    assert signed.summary["channels"] == plain.summary["channels"]
    assert signed.summary["loop"]["steps"] == plain.summary["loop"]["steps"] == 751
    assert signed.summary["failsafe_events"] == 0
    assert signed.summary["link"] == {
        "rx_foreign": 0,
        "rx_other_target": 0,
        "rx_rejected_signing": 0,
        "bad_data": 0,
        "rx_rejected": 0,
    }
    c = signed.counters
    assert c["signing_accepted_signed"] >= 3 * 751  # every state message was signed by the plant
    assert c["signing_rejected"] == 0 and c["signing_accepted_unsigned"] == 0
    assert "signing_accepted_signed" not in plain.counters
    # each end persisted its own timestamp beside the key
    assert (key_file.parent / "link.key.ts-1-1").exists() and (
        key_file.parent / "link.key.ts-1-191"
    ).exists()


def test_b_plant_with_key_rejects_every_unsigned_packet_and_the_companion_gets_no_state(
    key_file: Path,
) -> None:
    plant = _PlantThread(SigningConfig(key_file=key_file, mode="required"))
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    tx.bind(("127.0.0.1", 0))
    try:
        loop, link = _loop(
            f"udpout:127.0.0.1:{plant.port}", 3.0, signing=None, first_state_timeout_s=1.5
        )
        try:
            with pytest.raises(LinkError, match=r"no state from .* heard nothing"):
                loop.run()
            heartbeats = link.counters.tx_messages
            assert link.counters.frames == 0 and link.counters.rx_messages == 0
        finally:
            link.close()
        # 20 unsigned actuator commands with the companion's ids, stamped for the first frame
        companion = D.MAVLink(None, 1, 191)
        cmd = D.MAVLink_hil_actuator_controls_message(0, [0.5] * 16, 128, 0)
        for _ in range(20):
            tx.sendto(cmd.pack(companion), ("127.0.0.1", plant.port))
        c = plant.server.counters
        expected = heartbeats + 20
        deadline = time.monotonic() + 5.0
        while c.rejected_signing < expected and time.monotonic() < deadline:
            time.sleep(0.01)
        assert heartbeats >= 1
        assert (c.rejected_signing, c.rejected, c.accepted, c.frames) == (expected, expected, 0, 0)
        assert plant.server.signing.counters.rejected_unsigned == expected
        assert (
            plant.server.link.peer is None
        )  # an unsigned sender never tells the plant where to send
    finally:
        tx.close()
        plant.stop()


def test_b_optional_mode_plant_serves_an_unsigned_companion(key_file: Path) -> None:
    plant = _PlantThread(SigningConfig(key_file=key_file, mode="optional"))
    try:
        loop, link = _loop(f"udpout:127.0.0.1:{plant.port}", 1.0, signing=None)
        try:
            res = loop.run()
        finally:
            link.close()
    finally:
        plant.stop()
    assert res.summary["loop"]["steps"] == 251 and res.summary["failsafe_events"] == 0
    sc = plant.server.signing.counters
    assert sc.rejected == 0 and sc.accepted_unsigned >= 251 and sc.accepted_signed == 0
    assert plant.server.counters.rejected_signing == 0


def test_c_forged_far_future_packets_mid_run_are_counted_and_the_loop_keeps_running(
    key_file: Path, tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    caplog.set_level("DEBUG")
    signing = SigningConfig(key_file=key_file)
    plant = _PlantThread(signing)
    zport = free_tcp_port()
    bus = TelemetryBus("sig-1", TelemetryConfig.loopback(zport, listen=True))
    mcap = tmp_path / "run.mcap"
    rec = Recorder(mcap, session=bus.session).start()
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    tx.bind(("127.0.0.1", 0))
    try:
        loop, link = _loop(f"udpout:127.0.0.1:{plant.port}", 3.0, signing, telemetry=bus)
        companion_port = link.local_address()[1]

        def inject() -> None:
            vehicle = _forger(
                1, 1
            )  # the plant's ids and stream: stock pymavlink would be poisoned by it
            t_us = 1_004_000
            for m in (
                D.MAVLink_attitude_message(t_us // 1000, 1.0, 1.0, 1.0, 0, 0, 0),
                D.MAVLink_local_position_ned_message(t_us // 1000, 0, 0, 0, 0, 0, 0),
                D.MAVLink_ffb_actuator_state_message(t_us, [9.0] * 8, 2, 4, 1),
            ):
                tx.sendto(m.pack(vehicle), ("127.0.0.1", companion_port))
            cmd = D.MAVLink_hil_actuator_controls_message(t_us, [1.0] * 16, 128, 0)
            tx.sendto(cmd.pack(_forger(1, 191)), ("127.0.0.1", plant.port))

        res = run_loop_with_action(loop, link, at_step=250, action=inject)  # 1 s into the run
    finally:
        tx.close()
        plant.stop()
        bus.close()
        summary = rec.stop(design_wait_s=0.1)
    # the loop ran to the end, genuine traffic after the forgery accepted on both ends
    assert res.summary["loop"]["steps"] == 751 and res.summary["failsafe_events"] == 0
    assert (
        res.counters["rx_rejected_signing"] == 3
        and res.counters["signing_rejected_bad_signature"] == 3
    )
    assert res.counters["rx_rejected"] == 3 and res.counters["signing_rejected_replay"] == 0
    assert res.summary["link"]["rx_rejected_signing"] == 3
    assert plant.server.counters.rejected_signing == 1
    assert plant.server.signing.counters.rejected_bad_signature == 1
    assert plant.server.signing.counters.rejected_replay == 0
    assert plant.server.counters.accepted >= 750
    # both ends closed their policies at shutdown: the final own timestamps, not reservations, persisted
    for ts_file in ("link.key.ts-1-1", "link.key.ts-1-191"):
        assert read_timestamp_file(key_file.parent / ts_file) <= now_timestamp()
    # ... and it reached the telemetry and the MCAP recording
    assert summary.invalid == 0
    back = read_mcap(mcap)
    events = [e for e in back.of("sig-1", "events") if e["kind"] == "packet_rejected"]
    # at least one per growth, at most one per wall second per reason: the last one has the total
    assert {e["detail"] for e in events} == {"rx_rejected_signing"} and events[-1]["count"] == 3
    assert 1 <= len(events) <= 3 and [e["count"] for e in events] == sorted(
        {e["count"] for e in events}
    )
    # the run's own reports at most once per wall second; the last one may be the end-of-run
    # flush, which waives the limit (Loop._flush_rejection_events): in lockstep the 2 s of
    # plant time after the forgery can take well under a wall second
    during = events[:-1]
    assert all(b["wall"] - a["wall"] >= 0.99 for a, b in zip(during, during[1:]))
    loops = back.of("sig-1", "loop")
    assert loops[0]["rx_rejected_signing"] == 0 and loops[-1]["rx_rejected_signing"] == 3
    assert (
        loops[-1]["rx_rejected"] == 3
        and loops[-1]["rx_foreign"] == 0
        and loops[-1]["bad_data"] == 0
    )
    # the key is never logged nor published
    assert (
        KEY_HEX.encode() not in mcap.read_bytes()
        and bytes.fromhex(KEY_HEX) not in mcap.read_bytes()
    )
    assert KEY_HEX not in caplog.text


def test_d_bad_key_file_stops_every_command_before_anything_starts(
    tmp_path: Path, monkeypatch, capsys
) -> None:
    bad = tmp_path / "bad.key"
    bad.write_text("00" * 32)  # all zeros: MAVLink's "signing off"
    started = []
    monkeypatch.setattr(demo, "PlantProcess", lambda *a, **k: started.append(a))
    rc = ffb_cli.main(
        [
            "demo",
            "--vehicle",
            "quadrotor",
            "--lockstep",
            "--duration",
            "1",
            "--no-telemetry",
            "--signing-key-file",
            str(bad),
        ]
    )
    out = capsys.readouterr().out
    assert rc == 2 and started == []  # the plant was never started
    assert f"signing key file {bad}" in out and "all zeros" in out
    rc = ffb_cli.main(
        [
            "companion",
            "--mavlink",
            "udpout:127.0.0.1:9",
            "--no-telemetry",
            "--signing-key-file",
            str(tmp_path / "missing.key"),
        ]
    )
    out = capsys.readouterr().out
    assert rc == 2 and f"signing key file {tmp_path / 'missing.key'}: no such file" in out
    with pytest.raises(SystemExit) as exc:
        sitl_cli.main(["--mavlink", "udpin:127.0.0.1:0", "--signing-key-file", str(bad)])
    assert exc.value.code == 2 and f"signing key file {bad}" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exc:
        sitl_cli.main(["--mavlink", "udpin:127.0.0.1:0", "--signing-mode", "optional"])
    assert (
        exc.value.code == 2 and "--signing-mode needs --signing-key-file" in capsys.readouterr().err
    )
    assert not any(tmp_path.glob("*.ts-*"))  # no end got as far as its signing timestamp


def test_d_bad_key_file_exit_code_of_the_demo_process(tmp_path: Path) -> None:
    bad = tmp_path / "short.key"
    bad.write_text("abcd\n")
    ffb = Path(sys.executable).with_name("ffb")
    cmd = [str(ffb)] if ffb.exists() else [sys.executable, "-m", "companion.cli"]
    p = subprocess.run(
        cmd
        + [
            "demo",
            "--vehicle",
            "quadrotor",
            "--lockstep",
            "--duration",
            "1",
            "--no-telemetry",
            "--signing-key-file",
            str(bad),
        ],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert p.returncode == 2, p.stdout + p.stderr
    assert f"signing key file {bad}" in p.stdout and "abcd" not in p.stdout + p.stderr
    assert "ffb demo: quadrotor" not in p.stdout  # stopped before the run was even announced
