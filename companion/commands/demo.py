"""``ffb demo``: the bundled plant (a child process, or in process in lockstep), the companion against it, a summary.

Defaults: tri-rotor, Ff/Fb, 25 s of the helix in **real time** (the companion on
its own clock, as on a vehicle; the summary shows its deadline misses). Use
``--lockstep`` for a deterministic, faster-than-real-time run: its plant is hosted
in this process behind an in-memory MAVLink pipe (the same frames, commands and
figures as the ``ffb-sitl`` child over UDP, which ``--plant-host process`` starts
and a real-time run always uses). ``--plots DIR``
also runs the paper's uncertainty and disturbance scenarios (in lockstep, so
they add seconds, not minutes) and writes every figure.
"""

from __future__ import annotations

import argparse
import logging
import math
import time
from dataclasses import replace

from companion.commands.companion_run import (
    Telemetry,
    add_loop_arguments,
    finish_run,
    loop_config,
    preview_of,
    realtime_priority,
    signing_config,
    stop_on_signals,
    trajectory_from_args,
    write_json,
)
from companion.commands.foxglove import add_viewer_argument, start_viewer
from companion.runtime.comparison import (
    comparison_document,
    format_comparison,
    tracking_after,
)
from companion.runtime.config import LinkConfig, LoopConfig
from companion.runtime.link import LinkError
from companion.runtime.loop import result_of
from companion.runtime.plant_host import PLANT_HOSTS
from companion.runtime.plant_process import PlantOptions, PlantProcess
from companion.runtime.realtime import RealtimeError
from companion.runtime.run import CompanionRun
from companion.trajectories import DEFAULT_START, default_trajectory_name, make_trajectory
from mavlink_defs.plant_options import add_plant_options
from mavlink_defs.signing import SigningConfig
from vehicle_defs import resolve
from vehicle_defs.scaling import format_scales, parse_scales, scaled

_log = logging.getLogger(__name__)
DEFAULT_DURATION_S = 25.0


def run_scenario(
    cfg: LoopConfig,
    *,
    uncertainty: str,
    disturbance: str,
    seed: int,
    label: str,
    telemetry=None,
    stop=None,
    signing: SigningConfig | None = None,
    trajectory=None,
    plant_extra: tuple[str, ...] = (),
    initial_position: tuple[float, float, float] = DEFAULT_START,
    plant_vehicle_file: str | None = None,
    die_with_parent: bool = False,
    launcher=None,
    in_process: bool = False,
    summary_path: str | None = None,
):
    """One plant child + one CompanionRun against it; the child is always stopped. Returns the RunResult.

    ``summary_path``: the run's summary file (:attr:`CompanionRun.summary_path`), written
    on every stop.

    With ``signing`` both ends sign with the same key file and mode. ``trajectory``
    defaults to the vehicle's default trajectory. ``plant_extra`` are further
    ``ffb-sitl`` options (:func:`plant_model_options`); ``initial_position`` is the
    tri-rotor's start (earth NWU, m). The plant simulates ``plant_vehicle_file``
    when given, else the companion's vehicle file; ``die_with_parent`` ends the
    plant child if the calling thread dies (see :class:`PlantProcess`); with a
    ``launcher`` (:class:`companion.runtime.plant_launcher.PlantLauncher`) the plant is
    forked from it instead of started as ``ffb-sitl``; ``in_process`` (lockstep only)
    hosts it in this process behind an in-memory MAVLink pipe instead.
    """
    traj = trajectory or make_trajectory(default_trajectory_name(cfg.vehicle), cfg.vehicle)
    opts = PlantOptions(
        vehicle=cfg.vehicle,
        vehicle_file=plant_vehicle_file or cfg.vehicle_file,
        lockstep=cfg.lockstep,
        rate_hz=cfg.rate_hz,
        uncertainty=uncertainty,
        disturbance=disturbance,
        seed=seed,
        initial_position=initial_position,
        signing_key_file=str(signing.key_file) if signing else None,
        signing_mode=signing.mode if signing else "required",
        extra=list(plant_extra),
    )
    with PlantProcess(
        opts, die_with_parent=die_with_parent, launcher=launcher, in_process=in_process
    ) as plant:
        link = LinkConfig(connection=plant.connection, signing=signing)
        run = CompanionRun(
            cfg, link, traj, telemetry=telemetry, label=label, summary_path=summary_path
        )
        return run.run(stop_event=stop)


def _numbers(text: str, count: int | None, what: str) -> list[float]:
    try:
        vals = [float(v) for v in text.split(",")]
    except ValueError:
        raise ValueError(f"{what} must be comma-separated numbers, got {text!r}") from None
    if (count is not None and len(vals) != count) or not all(map(math.isfinite, vals)):
        raise ValueError(f"{what} needs {count or 'some'} finite numbers, got {text!r}")
    return vals


def plant_model_options(args: argparse.Namespace) -> tuple[list[str], tuple[float, float, float]]:
    """The ``ffb-sitl`` model-error options of ``ffb demo`` and the tri-rotor's start (NWU, m).

    Raises:
        ValueError: a malformed ``--uncertainty``, ``--sensor-noise`` or ``--initial-offset``.
    """
    unc = args.uncertainty.strip().lower()
    if unc not in ("paper", "none"):
        for part in unc.split("/"):
            _numbers(part, None, "--uncertainty (a,b or NUM/DEN)")
        if "/" not in unc and len(unc.split(",")) != 2:
            raise ValueError(f"--uncertainty a,b needs two numbers, got {args.uncertainty!r}")
    extra: list[str] = []
    if args.disturbance != "none":
        extra += ["--disturbance-scale", repr(args.disturbance_scale)]
        extra += ["--disturbance-hold", repr(args.disturbance_hold)]
    if args.sensor_noise.strip().lower() != "none":
        _numbers(args.sensor_noise, 4, "--sensor-noise")
        extra += ["--sensor-noise", args.sensor_noise]
    off = _numbers(args.initial_offset, 3, "--initial-offset")
    start = tuple(float(s + o) for s, o in zip(DEFAULT_START, off))
    extra += link_options(args)
    scales = parse_scales(args.plant_scale)
    if format_scales(scales):
        extra += ["--vehicle-scale", format_scales(scales)]
    return extra, start  # type: ignore[return-value]


def link_options(args: argparse.Namespace) -> list[str]:
    """The ``ffb-sitl`` link-impairment options of ``ffb demo`` (empty for a perfect link).

    Loss and delay are the plant's (docs/sitl_plant.md): in lockstep they are
    decided in plant time from the seed, so the run stays deterministic.

    Raises:
        ValueError: a loss outside [0, 1], a negative delay, both delay options, or a delay in
            ms that is not a whole number of the plant's 1 ms physics steps.
    """
    loss = _numbers(args.link_loss, None, "--link-loss")
    if len(loss) > 2 or not all(0.0 <= p <= 1.0 for p in loss):
        raise ValueError(
            f"--link-loss needs P or PC,PS, probabilities in [0, 1], got {args.link_loss!r}"
        )
    frames, ms = args.link_delay_frames, args.link_delay_ms
    if frames < 0 or not (math.isfinite(ms) and ms >= 0):
        raise ValueError(f"the link delay must be >= 0, got {frames} frames, {ms:g} ms")
    if frames and ms:
        raise ValueError("give --link-delay-frames or --link-delay-ms, not both")
    if not float(ms).is_integer():
        raise ValueError(f"--link-delay-ms must be whole ms (1 ms physics steps), got {ms:g}")
    out: list[str] = []
    if any(loss):
        out += ["--link-loss", ",".join(repr(p) for p in loss)]
    if frames:
        out += ["--link-delay-frames", str(frames)]
    if ms:
        out += ["--link-delay-ms", repr(float(ms))]
    if out and args.link_seed is not None:
        out += ["--link-seed", str(args.link_seed)]
    return out


def plant_host_of(args: argparse.Namespace) -> str:
    """Where ``ffb demo``'s plant runs: ``--plant-host``, else ``memory`` in lockstep and
    ``process`` in real time (:data:`~companion.runtime.plant_host.PLANT_HOSTS`).

    Raises:
        ValueError: ``memory`` without ``--lockstep`` (an in-process plant only answers).
    """
    host: str = args.plant_host or ("memory" if args.lockstep else "process")
    if host == "memory" and not args.lockstep:
        raise ValueError(
            "--plant-host memory (--in-process) needs --lockstep (an in-process plant only answers)"
        )
    return host


def _demo(args: argparse.Namespace) -> int:
    try:
        cfg = loop_config(args, record=bool(args.plots))
        model = plant_model_options(args)  # a malformed model option stops here too
        plant_vehicle = resolve(cfg.vehicle, args.plant_vehicle_file or cfg.vehicle_file)
        scaled(plant_vehicle, parse_scales(args.plant_scale))  # a bad plant file/scale stops here
        signing = signing_config(args)  # a bad key file stops here, before the plant starts
        args.in_process = plant_host_of(args) == "memory"
        if args.compare and args.preview:
            raise ValueError("--compare already runs Ff/Fb with preview: drop --preview")
        if args.compare and args.mode != "ffb":
            raise ValueError("--compare runs every mode: drop --mode")
        traj = trajectory_from_args(args)
        tel = Telemetry(args, args.vehicle, record=args.record)
    except Exception as exc:
        print(f"ffb demo: error: {exc}")
        return 2
    viewer = None
    if args.foxglove is not None:
        try:
            viewer = start_viewer(args, tel)
        except (ValueError, OSError, RuntimeError) as exc:
            tel.close()
            print(f"ffb demo: error: foxglove: {exc}")
            return 2
    try:
        try:
            realtime_priority(
                args, tel
            )  # after the telemetry threads exist: only the loop and the plant child get it
        except (ValueError, RealtimeError) as exc:
            print(f"ffb demo: error: {exc}")
            return 2
        if args.compare:
            return _compare(args, cfg, traj, tel, signing, model)
        return _single(args, cfg, traj, tel, signing, model)
    finally:
        if viewer is not None:
            viewer.stop()


def _single(args, cfg: LoopConfig, traj, tel: Telemetry, signing, model) -> int:
    """One run (and, with ``--plots``, the uncertainty and disturbance scenarios).

    ``model`` is :func:`plant_model_options`' ``(ffb-sitl options, start position)``.
    A ``--loop-delay-ms`` applies to the Ff/Fb runs; feedback only has no nominal output
    to delay and flies without it.
    """
    plant_extra, start = model
    label = _label(args) + ("_preview" if args.preview else "")
    how = "lockstep" if cfg.lockstep else "real time"
    print(
        f"ffb demo: {cfg.vehicle}, {cfg.mode}, {cfg.duration_s:g} s ({how}), "
        f"uncertainty {args.uncertainty}, disturbance {args.disturbance} ...",
        flush=True,
    )
    t0 = time.monotonic()
    results = []
    main, code = None, 0
    try:
        with stop_on_signals() as stop:
            main = run_scenario(
                cfg,
                uncertainty=args.uncertainty,
                disturbance=args.disturbance,
                seed=args.seed,
                label=label,
                telemetry=tel.bus,
                stop=stop,
                signing=signing,
                trajectory=traj,
                plant_extra=tuple(plant_extra),
                initial_position=start,
                plant_vehicle_file=args.plant_vehicle_file,
                in_process=args.in_process,
                summary_path=args.json,
            )
            results.append(main)
            if args.plots and not stop.is_set():
                extra_cfg = replace(cfg, lockstep=True)
                for lab, unc, dist in (
                    ("uncertainty", "paper", "none"),
                    ("disturbance", "none", "paper"),
                ):
                    if lab == label or stop.is_set():
                        continue
                    results.append(
                        run_scenario(
                            extra_cfg,
                            uncertainty=unc,
                            disturbance=dist,
                            seed=args.seed,
                            label=lab,
                            signing=signing,
                            trajectory=traj,
                            plant_vehicle_file=args.plant_vehicle_file,
                            in_process=args.plant_host != "process",  # these fly in lockstep
                        )
                    )
    except (LinkError, RuntimeError) as exc:  # link lost, the plant did not start
        print(f"ffb demo: error: {exc}")
        main, code = main or result_of(exc), 1
    except Exception as exc:  # a fatal error inside the run (logged with its traceback)
        print(f"ffb demo: error: the run failed: {type(exc).__name__}: {exc}")
        main, code = main or result_of(exc), 1
    finally:
        report = tel.close()
    code = finish_run("ffb demo", main, args.json, code)
    if main is None:
        return code
    print(f"(wall time {time.monotonic() - t0:.1f} s)")
    if report:
        print(report)
    if code:
        return code
    if args.plots:
        from companion.plotting import plot_run

        paths = []
        for res in results:
            paths += plot_run(res.log, args.plots)
        print(f"{len(paths)} figures written to {args.plots}")
    return 0


def _compare(args, cfg: LoopConfig, traj, tel: Telemetry, signing, model) -> int:
    """Ff/Fb, feedback only (the same K) and Ff/Fb with preview on the same plant; one table.

    ``model`` is :func:`plant_model_options`' ``(ffb-sitl options, start position)``.
    A ``--loop-delay-ms`` applies to the Ff/Fb runs; feedback only has no nominal output
    to delay and flies without it.
    """
    plant_extra, start = model
    label = _label(args)
    print(
        f"ffb demo --compare: {cfg.vehicle}, {cfg.duration_s:g} s "
        f"({'lockstep' if cfg.lockstep else 'real time'}) x 3, uncertainty {args.uncertainty}, "
        f"disturbance {args.disturbance}, seed {args.seed} ...",
        flush=True,
    )
    runs: list[tuple[str, LoopConfig, object]] = [
        ("ffb", replace(cfg, mode="ffb"), traj),
        ("fb", replace(cfg, mode="fb", loop_delay_s=0.0), traj),  # no nominal output to delay
    ]
    refused: dict[str, str] = {}
    try:
        runs.append(("ffb_preview", replace(cfg, mode="ffb"), preview_of(traj, args)))
    except ValueError as exc:
        refused["ffb_preview"] = str(exc)
    results = {}
    t0 = time.monotonic()
    key: str | None = None
    try:
        with stop_on_signals() as stop:
            for key, run_cfg, run_traj in runs:
                if stop.is_set():
                    break
                res = run_scenario(
                    run_cfg,
                    uncertainty=args.uncertainty,
                    disturbance=args.disturbance,
                    seed=args.seed,
                    label=f"{label}_{key}" if key == "ffb_preview" else label,
                    telemetry=tel.bus,
                    stop=stop,
                    signing=signing,
                    trajectory=run_traj,
                    plant_extra=tuple(plant_extra),
                    initial_position=start,
                    plant_vehicle_file=args.plant_vehicle_file,
                    in_process=args.in_process,
                )
                results[key] = res
    except Exception as exc:  # the runs so far and the failed one's summary are still reported
        print(f"ffb demo: error: {type(exc).__name__}: {exc}")
        failed = result_of(exc)
        if failed is not None and key is not None:
            results[key] = failed
        code = 1
    else:
        code = 0
    finally:
        report = tel.close()
    summaries = {k: r.summary for k, r in results.items()}
    after = {
        k: tracking_after(r.log)
        for k, r in results.items()
        if r.log is not None and r.summary["loop"]["steps"]
    }
    print(format_comparison(summaries, refused, after))
    print(f"(wall time {time.monotonic() - t0:.1f} s)")
    if args.json:
        write_json(args.json, comparison_document(summaries, refused, after))
        print(f"summaries written to {args.json}")
    if report:
        print(report)
    if code:
        return code
    if args.plots and results:
        from companion.plotting.overlay import plot_comparison

        paths = plot_comparison({k: r.log for k, r in results.items()}, args.plots)
        print(f"{len(paths)} figures written to {args.plots}")
    return 0


def _label(args: argparse.Namespace) -> str:
    if args.uncertainty == "none" and args.disturbance == "none":
        return "nominal"
    return "+".join(
        x
        for x, v in (("uncertainty", args.uncertainty), ("disturbance", args.disturbance))
        if v != "none"
    )


def register(sub: argparse._SubParsersAction) -> None:
    """Add ``ffb demo``."""
    p = sub.add_parser(
        "demo",
        help="run the companion against the bundled plant and print a summary",
        description="Start the bundled plant (in lockstep in this process, else ffb-sitl on "
        "loopback), fly the default trajectory (tri-rotor helix or trainer square "
        "waves) with the Ff/Fb controller, stop both, print the summary.",
    )
    add_loop_arguments(p, duration_default=DEFAULT_DURATION_S)
    p.add_argument(
        "--plant-host",
        choices=PLANT_HOSTS,
        default=None,
        help="where the plant runs: memory (in this process behind an in-memory MAVLink pipe; "
        "the default with --lockstep) or process (an ffb-sitl child over UDP on 127.0.0.1; the "
        "default in real time, which needs it); the same frames, commands and figures",
    )
    p.add_argument(
        "--in-process",
        dest="plant_host",
        action="store_const",
        const="memory",
        help="the same as --plant-host memory",
    )
    add_plant_options(p)
    p.add_argument(
        "--initial-offset",
        default="0,0,0",
        metavar="DX,DY,DZ",
        help="tri-rotor: start this far from the trajectory's start, earth NWU (m, z up; default 0,0,0)",
    )
    p.add_argument(
        "--plant-vehicle-file",
        metavar="FILE.toml",
        default=None,
        help="the vehicle the plant simulates, when it is not the companion's nominal "
        "--vehicle-file (mass, inertia, motor constants off); same family",
    )
    p.add_argument(
        "--plant-scale",
        default="",
        metavar="NAME=K,...",
        help="multiply the plant's vehicle parameters while the companion keeps the nominal "
        "ones, e.g. mass=1.2,inertia=1.3,kf=0.9 (names: mass, inertia, arm, kf, kt)",
    )
    p.add_argument(
        "--plots",
        metavar="DIR",
        help="write the time-domain figures (also with uncertainty and "
        "with disturbances) as PNGs into DIR",
    )
    p.add_argument(
        "--record", metavar="RUN.mcap", help="record the telemetry of the main run to MCAP"
    )
    p.add_argument(
        "--compare",
        action="store_true",
        help="run Ff/Fb, feedback only (the same K) and Ff/Fb with preview on the same plant, seed, "
        "uncertainty and disturbance; print one table (--json: all three summaries; --plots: "
        "overlay figures)",
    )
    add_viewer_argument(p)
    p.set_defaults(func=_demo)


def parse_demo_arguments(argv: list[str]) -> argparse.Namespace:
    """``argv`` (``["demo", ...]``, as after ``ffb``) parsed by the demo's own parser.

    For drivers that fly demos (the campaign): the same options, defaults and
    errors as ``ffb demo``, without the dispatcher above the commands.
    """
    parser = argparse.ArgumentParser(prog="ffb")
    register(parser.add_subparsers(dest="command"))
    return parser.parse_args(argv)
