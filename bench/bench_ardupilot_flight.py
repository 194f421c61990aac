"""Flights through the real ArduCopter SITL and the Lua route, the plant as its JSON physics.

Prints the companion's summary (overshoot, rms and max error, model match, failsafe
events, deadline misses), ArduCopter's pace over the flight (physics s per wall s),
ArduCopter's estimate against the plant's truth (the best-fit lag of its ATTITUDE's
attitude and body rates, and of LOCAL_POSITION_NED for the helix, with the error left at
that lag; both asked at 50 Hz on the ground link), the script's command age and, for the
trainer, each step's overshoot of the plant's true attitude and which output sat at an end
of its PWM range when; asserts nothing. Needs ``FFB_FIRMWARE_DIR``. Usage::

    FFB_FIRMWARE_DIR=... [chrt -f 20] python bench/bench_ardupilot_flight.py [--flight trainer-ffb]
        [--seconds 8] [--instance 7] [--loop-delay-ms 6] [--param NAME=VALUE ...]
        [--gcs-mavlink 1] [--gcs-no-streams] [--settle 10] [--sniff]
        [--script-template OTHER.lua] [--period-ms 1] [--companion-arg=--rate-hz=200]

* ``trainer-ffb`` / ``trainer-fb``: the trainer's square waves, combined or feedback only;
* ``helix``: the tri-rotor's helix from the ground, once ArduCopter sends LOCAL_POSITION_NED.

``--gcs-mavlink 1``: the ground station sends MAVLink 1 (ArduCopter still answers it in
MAVLink 2 on serial1; it forwards the station's MAVLink 1 HEARTBEAT to serial0 as it came).
``--gcs-no-streams``: the ground link asks nothing during the flight (and stops the rig's
LOCAL_POSITION_NED there). ``--settle S``: S wall seconds between the rig being ready and the
companion's start (ArduCopter's EKF switches to GPS about when LOCAL_POSITION_NED starts,
and its estimate converges for seconds after). ``--sniff`` (root): every datagram of both
links recorded on the loopback interface by a raw socket in a child process (it sends
nothing), for each link's message rates and bytes, the ``time_boot_ms`` steps of ATTITUDE
and LOCAL_POSITION_NED and the state's age on arrival (the physics clock at the datagram
minus ``time_boot_ms``: it includes an offset between the two clocks, so compare links and
runs, not absolute values), and what became of each of the companion's commands at the
physics (matched in order with the PWM of every physics frame: how many the physics saw,
how long each was held, its lag from the send; the same for the 120 ms after the trainer's
roll step at 7 s). ``--script-template``: another version of the Lua script, exported with
the same configuration block (to fly two versions interleaved); ``--period-ms``: its update
period; ``--companion-arg``: one more companion option. The last line, ``RESULT {...}``,
holds the flight's figures as JSON.

``--loop-delay-ms`` is passed to the companion (Ff/Fb flights: the feedback's nominal
output matched to the loop's delay). ``chrt -f 20`` in front runs ArduCopter, the physics
and the companion (its children) under SCHED_FIFO priority 20.

ArduCopter 4.6.3 ``--model JSON -I instance`` (default 2; serial0 / serial1 on
127.0.0.1:14752 / 14753 + 4 (instance - 2), physics on 9002 + 10 instance; speedup 1) on ``ffb-sitl``'s JSON physics in
this process, with ``ffb export ardupilot-lua``'s script and ``.parm`` and the physics' SITL
parameters (``ffb-sitl --write-sitl-parm``: ArduPilot's simulated gyro drift off;
``--param SIM_DRIFT_SPEED=0.05`` puts ArduPilot's default back), armed by a
ground station on serial1; the companion (``--profile autopilot --output
ardupilot_lua``) on serial0 takes its state from ArduCopter's EKF. The ground station
speaks MAVLink 2, as the suite's does (``MAVLINK20=1`` set here before pymavlink is
imported; without it pymavlink's ground station spoke MAVLink 1, and ArduCopter answered
it so on serial1).
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import os
import pickle
import socket
import struct
import subprocess
import sys
import tempfile
import threading
import time
from datetime import datetime
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
os.environ.setdefault("MAVLINK20", "1")  # before pymavlink is imported: as in the suite

import numpy as np  # noqa: E402
from pymavlink import mavutil  # noqa: E402

from companion.trajectories.square import SquareWaves  # noqa: E402
from sitl_plant.backends.ardupilot_json import JsonPhysics  # noqa: E402
from sitl_plant.plant import PlantConfig  # noqa: E402
from sitl_plant.sensors import SensorConfig  # noqa: E402
from tests.utils.arducopter import JSON_HOME, json_physics_rig  # noqa: E402
from tests.utils.firmware import arducopter_dir  # noqa: E402

#: Plant seconds before the run's end where the last step's window ends.
END_MARGIN_S = 0.1
#: ATTITUDE asked on the ground link (serial1) to compare ArduCopter's estimate with the truth, Hz.
GCS_ATTITUDE_HZ = 50.0
#: Shifts tried for the estimate's lag behind the truth, ms (-40 to 40 in 0.25 ms; negative:
#: the estimate ahead of the truth by ``time_boot_ms``, or ArduPilot's clock behind the physics').
LAGS_MS = np.arange(-40.0, 40.01, 0.25)

FLIGHTS = {
    "trainer-ffb": ("quadrotor", ["--mode", "ffb"]),
    "trainer-fb": ("quadrotor", ["--mode", "fb"]),
    "helix": ("trirotor", ["--trajectory", "helix", "--takeoff", "4"]),
}


def ports(instance: int) -> tuple[int, int]:
    """The companion's (serial0) and the ground station's (serial1) UDP ports of ``instance``."""
    return 14752 + 4 * (instance - 2), 14753 + 4 * (instance - 2)


def fly(
    flight: str,
    seconds: float,
    params: list[str],
    instance: int = 2,
    loop_delay_ms: float = 0.0,
    gcs_mavlink: int = 2,
    gcs_streams: bool = True,
    sniff: bool = False,
    settle_s: float = 0.0,
    script_template: Path | None = None,
    period_ms: int | None = None,
    companion_args: tuple[str, ...] = (),
    physics_pace: float | None = None,
    record: Path | None = None,
) -> None:
    vehicle, options = FLIGHTS[flight]
    options = [*options, *companion_args]
    export_with(script_template, period_ms)
    if gcs_mavlink == 1:  # the ground link is opened after the companion's dialect set MAVLINK20
        opener = mavutil.mavlink_connection

        def mavlink1_connection(*a: object, **k: object):
            os.environ.pop("MAVLINK20", None)
            conn = opener(*a, **k)
            conn.first_byte = False  # no switch to MAVLink 2 on ArduCopter's first frame
            return conn

        mavutil.mavlink_connection = mavlink1_connection
    if loop_delay_ms:
        options = [*options, "--loop-delay-ms", f"{loop_delay_ms:g}"]
    companion_port, gcs_port = ports(instance)
    policy = "SCHED_FIFO" if os.sched_getscheduler(0) == os.SCHED_FIFO else "normal scheduler"
    print(
        f"flight {flight}, instance {instance}, companion options {options}, params {params}; "
        f"{policy}; ground station MAVLink {gcs_mavlink}, its streams "
        f"{'on' if gcs_streams else 'off'}; script {script_template or 'packaged'}, period "
        f"{period_ms or 'default'} ms; load average at the start {os.getloadavg()}"
    )
    load_start = os.getloadavg()[0]
    tmp = Path(tempfile.mkdtemp(prefix="bench_ardupilot_flight_"))
    physics = JsonPhysics(PlantConfig(vehicle=vehicle), SensorConfig(home=JSON_HOME))
    probe = TruthProbe(physics)
    extra = tmp / "extra.parm"
    extra.write_text("".join(f"{p.replace('=', ' ')}\n" for p in params))
    t0 = time.monotonic()
    with json_physics_rig(
        tmp,
        physics,
        vehicle,
        companion_port,
        gcs_port,
        instance,
        need_position=vehicle == "trirotor",
        defaults=[extra],
        physics_pace=physics_pace,
    ) as gcs:
        print(f"ArduCopter armed and ready after {time.monotonic() - t0:.1f} s")
        if gcs_streams:  # ArduCopter's estimate on the ground link too (serial1), against the truth
            gcs.set_interval(mavutil.mavlink.MAVLINK_MSG_ID_ATTITUDE, GCS_ATTITUDE_HZ)
            if vehicle == "trirotor":
                gcs.set_interval(mavutil.mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, GCS_ATTITUDE_HZ)
        else:  # nothing streamed on serial1 (interval -1: the rig's LOCAL_POSITION_NED off)
            gcs.command(
                mavutil.mavlink.MAV_CMD_SET_MESSAGE_INTERVAL,
                mavutil.mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
                -1,
            )
        if settle_s:  # ArduCopter's estimate left to settle on GPS before the companion starts
            gcs.pump(settle_s)
        if physics_pace is not None:
            gcs.pump(2.0)
            p = gcs.physics_server.pacer
            print(f"paced by the physics at SIM_SPEEDUP {physics_pace:g}: 2 s held {p.held}")
        sniffer = LoopbackSniffer({companion_port, gcs_port}) if sniff else None
        cmd = [
            sys.executable, "-m", "companion.cli", "companion",
            "--profile", "autopilot", "--output", "ardupilot_lua", "--vehicle", vehicle,
            "--mavlink", f"udpin:127.0.0.1:{companion_port}", "--duration", f"{seconds:g}",
            *(("--record", str(record)) if record else ("--no-telemetry",)),
            "--json", str(tmp / "summary.json"), *options,
        ]  # fmt: skip
        flew_from = time.monotonic()
        cpu_from = process_cpu_s(gcs.sitl.proc.pid if gcs.sitl and gcs.sitl.proc else None)
        out, err = tmp / "companion.out", tmp / "companion.err"
        with out.open("w") as fo, err.open("w") as fe:
            proc = subprocess.Popen(cmd, cwd=ROOT, stdout=fo, stderr=fe, text=True)
            try:  # the ground link keeps receiving (the script's reports) while it flies
                gcs.pump(seconds + 120.0, lambda: proc.poll() is not None)
            finally:
                if proc.poll() is None:
                    proc.kill()
                proc.wait(10)
        flew_to = time.monotonic()
        cpu_to = process_cpu_s(gcs.sitl.proc.pid if gcs.sitl and gcs.sitl.proc else None)
        kept = sniffer.stop() if sniffer is not None else []
        print(out.read_text())
        result: dict[str, object] = {"flight": flight, "load_start": load_start}
        result.update(print_figures(tmp / "summary.json"))
        ended_wall = None
        for line in err.read_text().splitlines():
            if "WARNING" in line or "ERROR" in line:
                print(line)
            if "run ended (duration)" in line:
                ended_wall = _log_wall_time(line)
        result["pace"] = print_pace(probe, flew_from, flew_to)
        if cpu_from is not None and cpu_to is not None:
            result["arducopter_cpu"] = round((cpu_to - cpu_from) / (flew_to - flew_from), 3)
            print(f"ArduCopter's CPU while the companion ran: {result['arducopter_cpu']} s per s")
        if kept and ended_wall is not None:  # the flight itself (its take-off is in ``seconds``)
            flown = seconds
            ended = ended_wall - time.time() + time.monotonic()
            links = {"serial0 (companion)": companion_port, "serial1 (ground station)": gcs_port}
            print(f"the links over the flight's last {flown:g} wall s:")
            print_link_traffic(kept, probe, links, ended - flown, ended)
            sent = sent_commands(kept, companion_port, physics)
            t_start = trajectory_start(probe, ended_wall, seconds)
            result.update(print_command_fate(sent, probe, t_start))
        print_state_lag(probe, gcs, flew_from, flew_to)
        if ended_wall is not None and vehicle == "quadrotor":
            result.update(print_step_overshoots(probe, ended_wall, seconds))
            print_saturation(probe, ended_wall, seconds)
        print(
            "ArduCopter says (wall s from the companion's start):",
            [f"{t - flew_from:+.1f} {text}" for t, text in gcs.texts[-8:]],
        )
        result.update(print_script_reports(gcs, flew_from))
    print(physics.counters)
    if physics_pace is not None:
        p = gcs.physics_server.pacer
        print(f"paced by the physics: {p.held} held, {p.late} late, {p.reanchored} re-anchored")
    print(f"load average (1, 5, 15 min) at the end: {os.getloadavg()}")
    result["load_end"] = os.getloadavg()[0]
    print("RESULT " + json.dumps(result))


def process_cpu_s(pid: int | None) -> float | None:
    """User plus system CPU time of process ``pid`` so far, s (None without one)."""
    if pid is None:
        return None
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return None
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def export_with(script_template: Path | None, period_ms: int | None) -> None:
    """Make the rig's ``ffb export ardupilot-lua`` (run in this process) fill ``script_template``
    (a version of the script to compare, its configuration block filled as the packaged
    one's) and ``period_ms`` (the update period) instead of the packaged ones."""
    import dataclasses

    import companion.ardupilot as lua
    import companion.commands.export as export

    if script_template is not None:
        text = Path(script_template).read_text(encoding="utf-8")
        lua.script_template = lambda: text  # type: ignore[assignment]
    if period_ms is not None:
        render = lua.render_script
        export.render_script = lambda cfg: render(  # type: ignore[assignment]
            dataclasses.replace(cfg, period_ms=period_ms)
        )


class TruthProbe:
    """Wraps ``physics.handle`` to keep (wall time s, monotonic s, physics time s, plant
    roll, pitch rad, roll rate, pitch rate rad/s, position x, y, z m; paper frames: body
    FLU, earth NWU from the start) every ``every``
    steps: the plant's truth, not ArduCopter's estimate; and (physics time s, channel) of
    every step whose PWM sat at an end of the output's range (a saturated output)."""

    def __init__(self, physics: JsonPhysics, every: int = 4) -> None:
        self.samples: list[tuple[float, ...]] = []
        self.at_limit: list[tuple[float, int]] = []
        #: (physics time s at the step's end, PWM us of the used outputs in wire order) per step
        self.frames: list[tuple[float, tuple[int, ...]]] = []
        self._lock = threading.Lock()
        handle, n = physics.handle, [0]
        ends = [(o.channel, o.pwm_min_us, o.pwm_max_us) for o in physics.outputs]
        used = [o.channel - 1 for o in physics.outputs]

        def probed(data: bytes) -> bytes | None:
            steps = physics.counters.steps
            reply = handle(data)
            n[0] += 1
            pwm = physics.last_pwm
            if physics.counters.steps != steps and len(pwm) > max(used):
                self.frames.append((physics.time_s, tuple(pwm[i] for i in used)))
            for ch, lo, hi in ends:
                if ch <= len(pwm) and pwm[ch - 1] in (lo, hi):
                    self.at_limit.append((physics.time_s, ch))
            if n[0] % every == 0 and physics.plant is not None:
                y = physics.plant.observe()
                with self._lock:
                    self.samples.append(
                        (time.time(), time.monotonic(), physics.time_s, y[0], y[1], y[3], y[4],
                         y[6], y[7], y[8])
                    )  # fmt: skip
            return reply

        physics.handle = probed  # type: ignore[method-assign]

    def between(self, t0: float, t1: float) -> list[tuple[float, ...]]:
        """Samples with monotonic time in ``[t0, t1]``."""
        with self._lock:
            return [s for s in self.samples if t0 <= s[1] <= t1]


class LoopbackSniffer:
    """Every UDP datagram on the loopback interface to or from ``ports`` (a raw AF_PACKET
    socket in a child process; needs root), kept as (monotonic s, source port, destination
    port, payload bytes) and handed back by :meth:`stop`. It only listens: nothing is sent."""

    def __init__(self, ports: set[int]) -> None:
        self.ports = ports
        fd, self._out = tempfile.mkstemp(prefix="bench_sniff_", suffix=".pkl")
        os.close(fd)
        self._stop = multiprocessing.Event()
        self._proc = multiprocessing.get_context("fork").Process(target=self._run, daemon=True)
        self._proc.start()

    def _run(self) -> None:
        s = socket.socket(socket.AF_PACKET, socket.SOCK_DGRAM, socket.htons(0x0800))
        s.bind(("lo", 0))
        s.settimeout(0.2)
        kept = []
        while not self._stop.is_set():
            try:
                data, addr = s.recvfrom(65535)
            except TimeoutError:
                continue
            if addr[2] == socket.PACKET_OUTGOING or len(data) < 28 or data[9] != 17:
                continue  # each loopback packet is seen twice; UDP only
            ihl = (data[0] & 0x0F) * 4
            sport, dport = struct.unpack_from("!HH", data, ihl)
            if sport in self.ports or dport in self.ports:
                kept.append((time.monotonic(), sport, dport, bytes(data[ihl + 8 :])))
        with open(self._out, "wb") as f:
            pickle.dump(kept, f)

    def stop(self) -> list[tuple[float, int, int, bytes]]:
        self._stop.set()
        self._proc.join(30)
        with open(self._out, "rb") as f:
            kept = pickle.load(f)
        os.unlink(self._out)
        return kept


def mavlink_frames(payload: bytes) -> list[tuple[int, int, int, bytes]]:
    """The MAVLink frames of one datagram: (version 1 or 2, message id, frame bytes, payload)."""
    frames, i = [], 0
    while i + 8 <= len(payload):
        if payload[i] == 0xFD:
            n, incompat = payload[i + 1], payload[i + 2]
            msgid = payload[i + 7] | payload[i + 8] << 8 | payload[i + 9] << 16
            size = 12 + n + (13 if incompat & 1 else 0)
            frames.append((2, msgid, size, payload[i + 10 : i + 10 + n]))
        elif payload[i] == 0xFE:
            n = payload[i + 1]
            size = 8 + n
            frames.append((1, payload[i + 5], size, payload[i + 6 : i + 6 + n]))
        else:
            break
        i += size
    return frames


def print_link_traffic(
    kept: list[tuple[float, int, int, bytes]],
    probe: TruthProbe,
    link_ports: dict[str, int],
    t0: float,
    t1: float,
) -> None:
    """Per link (the companion's serial0, the ground station's serial1), while the companion
    ran: ArduCopter's messages to it (MAVLink version, rate and bytes per second by type),
    what it sent (rates), and the state's age on arrival (physics clock at the datagram
    minus the message's ``time_boot_ms``, p50 / p99 / max, ms) of ATTITUDE and
    LOCAL_POSITION_NED."""
    truth = np.array(probe.between(t0 - 1.0, t1 + 1.0))
    span = t1 - t0
    for name, port in link_ports.items():
        down: dict[int, list[float]] = {}
        nbytes: dict[int, int] = {}
        up: dict[int, int] = {}
        versions: dict[str, set[int]] = {"to it": set(), "from it": set()}
        ages: dict[int, list[float]] = {30: [], 32: []}
        stamps: dict[int, list[int]] = {30: [], 32: []}
        for t, sport, dport, payload in kept:
            if not t0 <= t <= t1:
                continue
            if dport == port:
                for ver, msgid, size, body in mavlink_frames(payload):
                    versions["to it"].add(ver)
                    down.setdefault(msgid, []).append(t)
                    nbytes[msgid] = nbytes.get(msgid, 0) + size
                    if msgid in ages and len(body) >= 4 and len(truth) > 2:
                        phys = float(np.interp(t, truth[:, 1], truth[:, 2]))
                        boot_ms = struct.unpack_from("<I", body)[0]
                        stamps[msgid].append(boot_ms)
                        ages[msgid].append((phys - boot_ms * 1e-3) * 1e3)
            elif sport == port:
                for ver, msgid, _, _ in mavlink_frames(payload):
                    versions["from it"].add(ver)
                    up[msgid] = up.get(msgid, 0) + 1
        total = sum(nbytes.values()) / span
        rates = ", ".join(
            f"{k}: {len(v) / span:.1f} Hz {nbytes[k] / span:.0f} B/s"
            for k, v in sorted(down.items(), key=lambda kv: -len(kv[1]))
        )
        print(
            f"{name} (port {port}), MAVLink versions {versions}: ArduCopter sent {total:.0f} B/s "
            f"[{rates}]; it sent {{{', '.join(f'{k}: {n / span:.1f} Hz' for k, n in up.items())}}}"
        )
        for msgid, a in ages.items():
            if a:
                gaps = np.diff(down[msgid]) * 1e3
                steps = np.diff(stamps[msgid])
                values, counts = np.unique(steps, return_counts=True)
                share = ", ".join(
                    f"{v} ms {c / len(steps):.0%}"
                    for v, c in zip(values, counts)
                    if c > 0.01 * len(steps)
                )
                print(
                    f"  {name} message {msgid} time_boot_ms steps (ArduPilot's clock): {share}; "
                    f"mean {steps.mean():.2f} ms"
                )
                print(
                    f"  {name} message {msgid} state age on arrival p50 / p99 / max "
                    f"{np.percentile(a, 50):.1f} / {np.percentile(a, 99):.1f} / {max(a):.1f} ms; "
                    f"gap p50 / p99 / max {np.percentile(gaps, 50):.1f} / "
                    f"{np.percentile(gaps, 99):.1f} / {gaps.max():.1f} ms"
                )


#: MAVLink id of SET_ACTUATOR_CONTROL_TARGET, the companion's command on this route.
COMMAND_ID = 139
#: Runs of the physics' PWM searched ahead of the last matched one for the next command,
#: among those that began at most MATCH_LAG_S after it was sent and at most MATCH_BEFORE_S
#: before (the send's physics time is interpolated from the truth samples), s.
MATCH_AHEAD = 8
MATCH_LAG_S = 0.05
MATCH_BEFORE_S = 0.002
#: Window after the trainer's roll step at 7 s (25 to -25 mrad) whose commands are counted, s.
STEP_WINDOW = (7.0, 7.12)


def sent_commands(
    kept: list[tuple[float, int, int, bytes]], companion_port: int, physics: JsonPhysics
) -> list[tuple[float, tuple[int, ...]]]:
    """The companion's commands on the wire, in order: (monotonic s sent, the PWM (us) the
    script maps each to, in wire order, rounded as the script rounds); releases left out."""
    out = []
    for t, sport, _, payload in kept:
        if sport != companion_port:
            continue
        for _, msgid, _, body in mavlink_frames(payload):
            if msgid != COMMAND_ID:
                continue
            controls = struct.unpack_from("<8f", body.ljust(43, b"\0"), 8)
            used = controls[: len(physics.outputs)]
            if any(c != c for c in used):
                continue
            out.append((t, tuple(int(o.pwm(c) + 0.5) for o, c in zip(physics.outputs, used))))
    return out


def print_command_fate(
    sent: list[tuple[float, tuple[int, ...]]], probe: TruthProbe, t_start: float | None
) -> dict[str, object]:
    """What became of each command at the physics: the commands sent (consecutive equal PWM
    merged: they cannot be told apart at the outputs), how many of them the physics saw (its
    PWM, matched in order within :data:`MATCH_AHEAD` runs and :data:`MATCH_LAG_S`), how long each was held
    there (physics ms) and its lag from the send (physics ms); the same for those sent in
    :data:`STEP_WINDOW` of the trajectory."""
    with probe._lock:
        frames = list(probe.frames)
        samples = np.array(probe.samples)
    if len(sent) < 10 or len(frames) < 10 or len(samples) < 10:
        return {}
    runs: list[list] = []  # [physics s begin, physics s end, pwm]
    prev_t = frames[0][0]
    for t, pwm in frames:
        if runs and runs[-1][2] == pwm:
            runs[-1][1] = t
        else:
            runs.append([prev_t, t, pwm])
        prev_t = t
    distinct: list[tuple[float, tuple[int, ...]]] = []
    for t, pwm in sent:
        if not distinct or distinct[-1][1] != pwm:
            distinct.append((t, pwm))
    sent_phys = np.interp([t for t, _ in distinct], samples[:, 1], samples[:, 2])
    j = next((k for k, r in enumerate(runs) if r[2] == distinct[0][1] and r[0] >= sent_phys[0]), 0)
    fate: list[tuple[float, float | None, float | None]] = []  # (sent physics s, held ms, lag ms)
    for (_, pwm), at in zip(distinct, sent_phys):
        while j < len(runs) and runs[j][0] < at - MATCH_BEFORE_S:
            j += 1  # runs that began before the command was sent are not its
        ahead = range(j, min(j + MATCH_AHEAD, len(runs)))
        k = next((k for k in ahead if runs[k][2] == pwm and runs[k][0] <= at + MATCH_LAG_S), None)
        if k is None:
            fate.append((at, None, None))
            continue
        fate.append((at, 1e3 * (runs[k][1] - runs[k][0]), 1e3 * (runs[k][0] - at)))
        j = k + 1

    def figures(rows: list[tuple[float, float | None, float | None]]) -> dict[str, object]:
        held = np.array([h for _, h, _ in rows if h is not None])
        lag = np.array([g for _, _, g in rows if g is not None])
        if not len(held):
            return {"sent": len(rows), "seen": 0}
        return {
            "sent": len(rows),
            "seen": len(held),
            "held_ms_p5_p50_p95_max": [round(float(np.percentile(held, q)), 2) for q in (5, 50, 95)]
            + [round(float(held.max()), 2)],
            "lag_ms_p5_p50_p95_max": [round(float(np.percentile(lag, q)), 2) for q in (5, 50, 95)]
            + [round(float(lag.max()), 2)],
        }

    whole = figures(fate)
    result: dict[str, object] = {"commands": whole}
    print(f"commands at the physics over the flight (consecutive equal PWM merged): {whole}")
    if t_start is not None:
        a, b = t_start + STEP_WINDOW[0], t_start + STEP_WINDOW[1]
        step = figures([r for r in fate if a <= r[0] < b])
        holds = [None if h is None else round(h, 2) for t, h, _ in fate if a <= t < b]
        print(f"commands sent {STEP_WINDOW[0]:g}-{STEP_WINDOW[1]:g} s into the trajectory: {step}")
        print(f"  held at the physics, ms (None: never seen), in order: {holds}")
        result["step_window"] = step
        # the commands themselves (PWM, wire order), to compare flights: the same or not
        result["step_window_pwm"] = [
            list(pwm) for (_, pwm), at in zip(distinct, sent_phys) if a <= at < b
        ]
    return result


def _log_wall_time(line: str) -> float:
    """Epoch seconds of a log line's ``%(asctime)s`` (local time, ms)."""
    stamp = " ".join(line.split(" ", 2)[:2])
    return datetime.strptime(stamp, "%Y-%m-%d %H:%M:%S,%f").timestamp()


def print_pace(probe: TruthProbe, t0: float, t1: float) -> float | None:
    """ArduCopter's clock over real time while the companion ran (lockstep: physics s per wall s)."""
    s = probe.between(t0, t1)
    pace = None
    if len(s) >= 2 and s[-1][1] > s[0][1]:
        pace = (s[-1][2] - s[0][2]) / (s[-1][1] - s[0][1])
        print(
            f"ArduCopter's pace while the companion ran: {pace:.2f}x of real time "
            f"({s[-1][2] - s[0][2]:.1f} physics s in {s[-1][1] - s[0][1]:.1f} wall s)"
        )
    return pace


def trajectory_start(probe: TruthProbe, ended_wall: float, seconds: float) -> float | None:
    """Physics time (s) at which the trajectory's clock started: ``seconds`` of physics
    time before the companion's "run ended (duration)" log line (late by the line's latency)."""
    with probe._lock:
        at = next((s for s in probe.samples if s[0] >= ended_wall), None)
    return None if at is None else at[2] - seconds


def print_step_overshoots(
    probe: TruthProbe, ended_wall: float, seconds: float
) -> dict[str, list[float]]:
    """Each square-wave step's overshoot of the plant's true roll / pitch, % (and when its peak
    came, s after the step): the step's window runs to the next step on the channel, the last
    to :data:`END_MARGIN_S` before the run's end (the clock is late by the log line's
    latency, and the companion's safe output at the end is no step's response)."""
    t_start = trajectory_start(probe, ended_wall, seconds)
    if t_start is None:
        return {}
    with probe._lock:
        samples = list(probe.samples)
    steps = [s for s in SquareWaves().steps(seconds) if s.after != s.before]
    out: dict[str, list[float]] = {}
    for ch, name in enumerate(("roll", "pitch")):
        mine = sorted((s for s in steps if s.channel == ch), key=lambda s: s.t)
        figures = []
        out[f"true_{name}"] = []
        for k, st in enumerate(mine):
            end = mine[k + 1].t if k + 1 < len(mine) else seconds - END_MARGIN_S
            sign = 1.0 if st.after > st.before else -1.0
            past = [
                ((y[3 + ch] - st.after) * sign, y[2] - t_start - st.t)
                for y in samples
                if st.t <= y[2] - t_start < end
            ]
            if past:
                worst, when = max(past)
                pct = max(0.0, worst / abs(st.after - st.before) * 100.0)
                figures.append(f"step at {st.t:g} s: {pct:.2f} % (peak +{when:.2f} s)")
                out[f"true_{name}"].append(round(pct, 2))
        print(f"per-step overshoot of the true {name}: {figures}")
    return out


def print_saturation(probe: TruthProbe, ended_wall: float, seconds: float) -> None:
    """Which output sat at an end of its PWM range, when (trajectory s) and for how many
    physics steps, during the flight."""
    t_start = trajectory_start(probe, ended_wall, seconds)
    if t_start is None:
        return
    runs: dict[int, list[list[float]]] = {}
    for t, ch in probe.at_limit:
        rel = t - t_start
        if not 0.0 <= rel <= seconds - END_MARGIN_S:
            continue
        mine = runs.setdefault(ch, [])
        if mine and rel - mine[-1][1] < 0.01:
            mine[-1][1], mine[-1][2] = rel, mine[-1][2] + 1
        else:
            mine.append([rel, rel, 1])
    print(
        "outputs at an end of their PWM range (channel: trajectory s, physics steps): "
        + str({ch: [f"{a:.3f}-{b:.3f} s ({int(n)})" for a, b, n in r] for ch, r in runs.items()})
    )


def print_state_lag(probe: TruthProbe, gcs, t0: float, t1: float) -> None:
    """How far ArduCopter's ATTITUDE (on the ground link) trails the plant's truth while the
    companion flew: the shift of the truth that fits the estimate best (least squares over
    :data:`LAGS_MS`), for the attitude and for the body rates, ms of ArduPilot's clock, and
    the physics clock at each ATTITUDE's arrival minus its ``time_boot_ms`` (p50 / p99)."""
    truth = np.array(probe.between(t0, t1))
    att = [(t, m) for t, m in gcs.seen.get("ATTITUDE", []) if t0 <= t <= t1]
    if len(truth) < 10 or len(att) < 10:
        return
    tb = np.array([m.time_boot_ms * 1e-3 for _, m in att])
    # FRD to the paper's FLU: roll and roll rate as they are, pitch and pitch rate negated
    est = {
        "attitude": np.array([[m.roll, -m.pitch] for _, m in att]),
        "rates": np.array([[m.rollspeed, -m.pitchspeed] for _, m in att]),
    }
    cols = {"attitude": (3, 4), "rates": (5, 6)}
    figures = []
    for kind, e in est.items():
        rms = []
        for lag in LAGS_MS:
            t = tb - lag * 1e-3
            ok = (t >= truth[0, 2]) & (t <= truth[-1, 2])
            ref = np.column_stack([np.interp(t[ok], truth[:, 2], truth[:, c]) for c in cols[kind]])
            rms.append(float(np.sqrt(np.mean((e[ok] - ref) ** 2))))
        k, k0 = int(np.argmin(rms)), int(np.argmin(np.abs(LAGS_MS)))
        figures.append(f"{kind} {LAGS_MS[k]:.2f} ms (rms {rms[k]:.2e} rad, at 0 ms {rms[k0]:.2e})")
        if kind == "attitude":
            t = tb - LAGS_MS[k] * 1e-3
            ok = (t >= truth[0, 2]) & (t <= truth[-1, 2])
            err = e[ok] - np.column_stack(
                [np.interp(t[ok], truth[:, 2], truth[:, c]) for c in (3, 4)]
            )
            figures.append(
                f"estimate minus truth at that lag: roll max {np.abs(err[:, 0]).max():.4f} rad, "
                f"pitch max {np.abs(err[:, 1]).max():.4f} rad"
            )
    pos = [(t, m) for t, m in gcs.seen.get("LOCAL_POSITION_NED", []) if t0 <= t <= t1]
    if len(pos) >= 10:
        tp = np.array([m.time_boot_ms * 1e-3 for _, m in pos])
        # NED from home to NWU from the start: x as it is, y and z negated, less the start
        e = np.array([[m.x, -m.y, -m.z] for _, m in pos])
        fits: list[tuple[float, np.ndarray]] = []
        for lag in LAGS_MS:
            t = tp - lag * 1e-3
            ok = (t >= truth[0, 2]) & (t <= truth[-1, 2])
            ref = np.column_stack([np.interp(t[ok], truth[:, 2], truth[:, c]) for c in (7, 8, 9)])
            d = e[ok] - ref
            d -= d.mean(axis=0)  # the estimate's origin is not the plant's start
            fits.append((float(np.sqrt(np.mean(d**2))), np.abs(d).max(0)))
        k = int(np.argmin([r for r, _ in fits]))
        figures.append(
            f"position {LAGS_MS[k]:.2f} ms (rms {fits[k][0]:.4f} m, largest x / y / z "
            + " / ".join(f"{v:.4f}" for v in fits[k][1])
            + " m, less the mean offset)"
        )
    arrival = np.array([t for t, _ in att])
    phys_at_arrival = np.interp(arrival, truth[:, 1], truth[:, 2])
    age = (phys_at_arrival - tb) * 1e3
    print(
        "ArduCopter's ATTITUDE against the true state, best-fit lag: "
        + ", ".join(figures)
        + f"; physics clock at arrival minus time_boot_ms p50 / p99 {np.percentile(age, 50):.1f}"
        f" / {np.percentile(age, 99):.1f} ms ({len(att)} ATTITUDE)"
    )


def print_figures(path: Path) -> dict[str, object]:
    """One line of the companion's summary: overshoot (%), model match (after its settle
    time), saturated steps, failsafe entries, deadline misses; the same as a dict."""
    if not path.exists():
        print("no companion summary")
        return {}
    s = json.loads(path.read_text())
    ch = s["channels"]
    over = {k: v["overshoot_pct"] for k, v in ch.items() if v.get("overshoot_pct") is not None}
    match = {k: v["model_match_max"] for k, v in ch.items()}
    print(
        "figures: overshoot % "
        + ", ".join(f"{k} {v:.2f}" for k, v in over.items())
        + "; model match "
        + ", ".join(f"{k} {v:.4f}" for k, v in match.items() if v is not None)
        + f"; saturated steps {s['actuators']['saturated_steps']}; failsafe "
        f"{s['failsafe_events']}; deadline misses {s['loop']['deadline_misses']} of "
        f"{s['loop']['steps']}; plant {s['duration_s']:.1f} s; ended {s['ended']}"
    )
    return {
        "overshoot_pct": over,
        "model_match": match,
        "failsafe": s["failsafe_events"],
        "deadline_misses": s["loop"]["deadline_misses"],
        "steps": s["loop"]["steps"],
        "ended": s["ended"],
    }


def print_script_reports(gcs, since: float) -> dict[str, object]:
    """The script's per-second reports during the flight: update rate, the commands it
    accepted, wrote and skipped over the flight (its counters' growth from the first report to
    the last), and the age of the commands it wrote (ffb_lagm mean, ffb_lagx largest; ms of
    ArduPilot's clock)."""
    named: dict[str, list[float]] = {}
    for t, m in gcs.seen.get("NAMED_VALUE_FLOAT", []):
        if t >= since:
            named.setdefault(m.name, []).append(float(m.value))
    upd = named.get("ffb_upd", [])
    rates = [b - a for a, b in zip(upd, upd[1:])]
    print(f"script updates per report (1 s of ArduPilot's clock): {rates}")
    grown = {k: v[-1] - v[0] for k in ("ffb_acc", "ffb_app", "ffb_skip") if (v := named.get(k))}
    if grown.get("ffb_acc"):
        print(
            f"script counters over the flight: accepted {grown['ffb_acc']:.0f}, written "
            f"{grown.get('ffb_app', 0):.0f} ({grown.get('ffb_app', 0) / grown['ffb_acc']:.3f} "
            f"per accepted)" + (f", skipped {grown['ffb_skip']:.0f}" if "ffb_skip" in grown else "")
        )
    lagm, lagx = named.get("ffb_lagm", []), named.get("ffb_lagx", [])
    if lagm:
        print(
            "age of the written commands (state time_boot_ms to the write), ms of ArduPilot's "
            f"clock: per-second means {[round(v, 1) for v in lagm]}, largest {max(lagx):.0f} "
            f"(per second {[round(v) for v in lagx]})"
        )
    return {
        "updates_per_s": rates,
        "script_counters": grown,
        "lag_mean_ms": [round(v, 1) for v in lagm],
        "lag_max_ms": max(lagx, default=None),
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--flight", choices=tuple(FLIGHTS), default="trainer-ffb")
    p.add_argument("--seconds", type=float, default=8.0, help="flight length, plant s")
    p.add_argument(
        "--param", action="append", default=[], help="NAME=VALUE, an ArduPilot parameter more"
    )
    p.add_argument(
        "--instance", type=int, default=2, help="ArduCopter's -I (moves its ports; default 2)"
    )
    p.add_argument(
        "--loop-delay-ms",
        type=float,
        default=0.0,
        help="the companion's --loop-delay-ms (Ff/Fb flights; default 0)",
    )
    p.add_argument(
        "--gcs-mavlink", type=int, choices=(1, 2), default=2, help="the ground station's MAVLink"
    )
    p.add_argument(
        "--gcs-no-streams",
        action="store_true",
        help="ask no stream on the ground link (serial1) during the flight",
    )
    p.add_argument(
        "--sniff",
        action="store_true",
        help="record both links' datagrams on loopback (raw socket, root): rates, bytes, state age",
    )
    p.add_argument(
        "--settle",
        type=float,
        default=0.0,
        help="wall s to wait after the rig is ready (armed, LOCAL_POSITION_NED) before flying",
    )
    p.add_argument(
        "--script-template",
        type=Path,
        help="a version of ffb_actuators.lua to fly instead of the packaged one (its "
        "configuration block filled the same way), to compare versions",
    )
    p.add_argument("--period-ms", type=int, help="the script's update period, ms (default 2)")
    p.add_argument(
        "--record",
        type=Path,
        metavar="RUN.mcap",
        help="the companion with telemetry on, recorded to this MCAP file (its model match per "
        "step on the 'error' topic); default: --no-telemetry",
    )
    p.add_argument(
        "--physics-pace",
        type=float,
        metavar="SPEEDUP",
        help="once armed, ArduCopter at SIM_SPEEDUP SPEEDUP and the physics holding each reply "
        "until its step's wall time (JsonServerConfig.real_time: real time paced by the "
        "physics, frame by frame, instead of by ArduCopter's own clock, in bursts at speedup 1)",
    )
    p.add_argument(
        "--companion-arg",
        action="append",
        default=[],
        help="one more argument for the companion (e.g. --companion-arg=--rate-hz=200)",
    )
    args = p.parse_args()
    if arducopter_dir() is None:
        print("set FFB_FIRMWARE_DIR to the folder holding arducopter-sitl/")
        return
    fly(
        args.flight,
        args.seconds,
        args.param,
        args.instance,
        args.loop_delay_ms,
        args.gcs_mavlink,
        not args.gcs_no_streams,
        args.sniff,
        args.settle,
        args.script_template,
        args.period_ms,
        tuple(args.companion_arg),
        args.physics_pace,
        args.record,
    )


if __name__ == "__main__":
    main()
