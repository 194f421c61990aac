"""One campaign run: ``run(spec, index) -> row``, a pure function of the spec and the index.

Each run is an ``ffb demo --lockstep`` flight: the companion's own run
(CompanionRun) against the bundled plant over MAVLink, the product's link code
on both sides. By default the plant is hosted in the worker behind an in-memory
MAVLink pipe (found by its entry point: the companion never imports the plant);
``plant_host="process"`` runs it as ``ffb-sitl``, forked from the thread's warm
:class:`~companion.runtime.plant_launcher.PlantLauncher`, over UDP on 127.0.0.1.
Both give the same frames and commands (tested). The
run is built *from* the ``ffb demo`` command line that :func:`replay_command`
prints, parsed by the ``ffb`` parser itself, so the printed command replays the
run exactly.

A run that raises (plant refused its options, lost link, diverged loop) is a
row with ``status = "error"`` and the error text, never a missing row.
"""

from __future__ import annotations

import contextlib
import logging
import math
import shlex
import threading
import time
import traceback
from typing import Any

import numpy as np

from companion.campaign import PLANT_HOSTS
from companion.campaign.spec import CampaignSpec, RunParams, run_params
from companion.runtime.summary import SUMMARY_CHANNELS
from vehicle_defs.scaling import format_scales

_log = logging.getLogger(__name__)

#: Columns that measure the machine, not the flight: excluded when comparing two runs.
TIMING_COLUMNS = ("wall_s", "cpu_s", "p50_step_us", "p99_step_us", "deadline_misses", "worker")
#: The companion's state timeout in campaign runs (ms). In lockstep the plant waits for every
#: answer, so a pause of the machine is not a lost link; a plant that really died still ends the
#: run through the loop's lost-link abort.
LOCKSTEP_STATE_TIMEOUT_MS = 5000.0
#: How long (s) a run waits for the plant child's first state: on a loaded machine a Python
#: process can take many seconds to start (measured over 10 s at a load average of 20 on 2 cores).
CONNECT_TIMEOUT_S = 120.0
#: Samples per second kept of the tracked path (for the envelope figure).
TRACE_HZ = 10.0
ANGLES = ("roll", "pitch", "yaw")


def _num(x: float) -> str:
    return repr(float(x))


def demo_arguments(spec: CampaignSpec, p: RunParams) -> list[str]:
    """The ``ffb demo`` options that fly run ``p`` of ``spec`` (lockstep, no telemetry)."""
    v = p.values
    args = [
        "demo",
        "--lockstep",
        "--no-telemetry",
        "--vehicle",
        spec.vehicle,
        "--mode",
        p.mode,
        "--rate-hz",
        _num(spec.rate_hz),
        "--duration",
        _num(spec.duration_s),
        "--state-timeout-ms",
        _num(LOCKSTEP_STATE_TIMEOUT_MS),
        "--connect-timeout",
        _num(CONNECT_TIMEOUT_S),
        "--seed",
        str(p.plant_seed),
        "--uncertainty",
        p.uncertainty_option(spec.vehicle),
        "--model-match-after",
        _num(spec.criteria.settle_s),
    ]
    scale = float(v["disturbance_scale"])
    if scale > 0:
        args += ["--disturbance", "paper", "--disturbance-scale", _num(scale)]
        args += ["--disturbance-hold", _num(v["disturbance_hold_s"])]
    if any(p.noise):
        args += ["--sensor-noise", ",".join(_num(s) for s in p.noise)]
    if spec.vehicle == "trirotor" and any(p.initial_offset):
        args += ["--initial-offset", ",".join(_num(s) for s in p.initial_offset)]
    if any(p.link_loss):  # the link's losses are seeded by --seed (the plant's)
        args += ["--link-loss", ",".join(_num(x) for x in p.link_loss)]
    if v["link_delay_frames"]:
        args += ["--link-delay-frames", str(int(v["link_delay_frames"]))]
    if v["link_delay_ms"]:
        args += ["--link-delay-ms", _num(v["link_delay_ms"])]
    if p.plant_scale:
        args += ["--plant-scale", format_scales(p.plant_scale)]
    return args


def replay_command(spec: CampaignSpec, index: int) -> str:
    """The shell command that replays run ``index`` exactly (``ffb demo ...``)."""
    return shlex.join(["ffb", *demo_arguments(spec, run_params(spec, index))])


def verdict(spec: CampaignSpec, row: dict[str, Any]) -> tuple[bool, str]:
    """Pass/fail of a finished row against ``spec.criteria``, with the reason (``""`` if passed)."""
    c = spec.criteria
    if row.get("status") != "ok":
        return False, f"error: {row.get('error', '')}".strip()
    reasons = []
    for name in SUMMARY_CHANNELS[spec.vehicle]:
        mm = row.get(f"model_match_max_{name}")
        bound = c.model_match_max_rad if name in ANGLES else c.model_match_max_m
        unit = "rad" if name in ANGLES else "m"
        if mm is None or not math.isfinite(mm):
            reasons.append(f"no model match on {name}")
        elif mm > bound:
            reasons.append(f"model match {name} {mm:.4g} {unit} > {bound:g} {unit}")
    if c.no_failsafe and row.get("failsafe_events", 0) > 0:
        reasons.append(f"{row['failsafe_events']} failsafe event(s)")
    if c.no_saturation and row.get("saturated_steps", 0) > 0:
        reasons.append(f"{row['saturated_steps']} saturated step(s)")
    return not reasons, "; ".join(reasons)


def _flatten(summary: dict[str, Any]) -> dict[str, Any]:
    row: dict[str, Any] = {}
    for ch, figs in summary["channels"].items():
        for k, val in figs.items():
            row[f"{k}_{ch}"] = float("nan") if val is None else float(val)
    a = summary["actuators"]
    for name, peak, lim in zip(a["names"], a["peak"], a["limit"]):
        row[f"peak_{name}"] = float(peak)
        row[f"peak_frac_{name}"] = float(peak) / float(lim) if lim else float("nan")
    row["saturated_steps"] = int(a["saturated_steps"])
    lp = summary["loop"]
    row["steps"] = int(lp["steps"])
    row["p50_step_us"] = float(lp["p50_step_us"] or float("nan"))
    row["p99_step_us"] = float(lp["p99_step_us"] or float("nan"))
    row["deadline_misses"] = int(lp["deadline_misses"])
    row["failsafe_events"] = int(summary["failsafe_events"])
    row["rx_rejected"] = int(summary.get("link", {}).get("rx_rejected", 0))
    return row


def _trace(log, channels: tuple[str, ...]) -> dict[str, Any]:
    """The tracked path and reference, decimated to :data:`TRACE_HZ` (for the envelope figure)."""
    if log is None or len(log.t) == 0:
        return {"trace_t": [], "trace_y": [], "trace_r": []}
    every = max(1, int(round(1.0 / (TRACE_HZ * float(np.median(np.diff(log.t)) or 1.0)))))
    cols = [log.channels.index(c) for c in channels]
    sel = slice(None, None, every)
    return {
        "trace_t": log.t[sel].tolist(),
        "trace_y": log.output[sel][:, cols].tolist(),
        "trace_r": log.reference[sel][:, cols].tolist(),
    }


def _fly(spec: CampaignSpec, argv: list[str], plant_host: str = "memory"):
    """Fly ``ffb demo`` ``argv`` and return the RunResult (the demo's own pieces, no printing)."""
    from companion.commands.companion_run import loop_config
    from companion.commands.demo import parse_demo_arguments, plant_model_options, run_scenario

    args = parse_demo_arguments(argv)
    cfg = loop_config(args, record=True)  # the time series: the traced path
    extra, start = plant_model_options(args)
    return run_scenario(
        cfg,
        uncertainty=args.uncertainty,
        disturbance=args.disturbance,
        seed=args.seed,
        label="campaign",
        plant_extra=tuple(extra),
        initial_position=start,
        die_with_parent=True,  # a killed worker leaves no lockstep plant behind
        launcher=_thread_launcher() if plant_host == "process" else None,
        in_process=plant_host == "memory",
    )


_LAUNCHERS = threading.local()


def _thread_launcher():
    """This thread's warm plant launcher (started on first use, restarted if it died).

    Every run's plant is forked from it: the same ``ffb-sitl`` main and options
    without a Python start-up per run. It dies with the thread (and its plants with it).
    """
    from companion.runtime.plant_launcher import PlantLauncher

    launcher = getattr(_LAUNCHERS, "launcher", None)
    if launcher is None or not launcher.alive:
        launcher = PlantLauncher(die_with_parent=True)
        _LAUNCHERS.launcher = launcher
    return launcher


#: Loggers of the flight itself: its failsafes, the vehicle's STATUSTEXTs, the plant's reports.
RUN_LOGGERS = ("companion", "sitl_plant", "mavlink_defs")


@contextlib.contextmanager
def _run_logs_quiet():
    """Errors only from the flight's loggers while a run flies (their levels restored after).

    What a run's warnings say (failsafes, a crashed plant) is in its row; printed,
    hundreds of them would bury the campaign's progress line.
    """
    loggers = [logging.getLogger(name) for name in RUN_LOGGERS]
    levels = [lg.level for lg in loggers]
    for lg in loggers:
        lg.setLevel(max(logging.ERROR, lg.getEffectiveLevel()))
    try:
        yield
    finally:
        for lg, level in zip(loggers, levels):
            lg.setLevel(level)


def parameter_columns(spec: CampaignSpec, index: int, p: RunParams | None = None) -> dict[str, Any]:
    """The columns of run ``index`` that its spec alone decides: index, seed, factors, replay."""
    p = p if p is not None else run_params(spec, index)
    return {
        "index": index,
        "sample": p.sample,
        "mode": p.mode,
        "seed": p.plant_seed,
        "campaign": spec.name,
        "vehicle": spec.vehicle,
        "duration_s": float(spec.duration_s),
        "uncertainty_option": p.uncertainty_option(spec.vehicle),
        **{f"f_{name}": val for name, val in p.values.items()},
        "replay": shlex.join(["ffb", *demo_arguments(spec, p)]),
    }


def run(spec: CampaignSpec, index: int, plant_host: str = "memory") -> dict[str, Any]:
    """Fly run ``index`` of ``spec`` and return its row (see :mod:`companion.campaign.dataset`).

    ``plant_host`` (:data:`PLANT_HOSTS`) changes where the plant runs, not the row:
    both give the same frames and commands. Never raises for a failed flight: errors
    become a row with ``status = "error"``.
    """
    if plant_host not in PLANT_HOSTS:
        raise ValueError(f"plant_host must be one of {PLANT_HOSTS}, got {plant_host!r}")
    p = run_params(spec, index)
    row = parameter_columns(spec, index, p)
    argv = demo_arguments(spec, p)
    t0, c0 = time.monotonic(), time.process_time()
    try:
        with _run_logs_quiet():
            result = _fly(spec, argv, plant_host)
        s = result.summary
        row.update(_flatten(s))
        row.update(_trace(result.log, SUMMARY_CHANNELS[spec.vehicle]))
        row["status"], row["error"] = "ok", ""
    except SystemExit as exc:  # argparse refused an option
        row["status"], row["error"] = "error", f"bad options (exit {exc.code})"
    except Exception as exc:  # noqa: BLE001 - every failure becomes a row
        _log.debug("run %d failed: %s", index, traceback.format_exc())
        row["status"], row["error"] = "error", f"{type(exc).__name__}: {exc}"
    row["wall_s"] = time.monotonic() - t0
    row["cpu_s"] = time.process_time() - c0
    row["passed"], row["reason"] = verdict(spec, row)
    return row
