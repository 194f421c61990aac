"""A warm launcher of ``ffb-sitl`` plants: one process that forks a fresh plant per request.

A lockstep campaign flies hundreds of short closed loops, each against its own
plant process. Starting ``ffb-sitl`` costs a Python start-up, the imports of
numpy and pymavlink, the dialect and the compiled physics kernels, every run.
This launcher pays that once: it imports the plant, loads the kernels of every
bundled vehicle, and then forks a child per request that runs
:func:`sitl_plant.cli.main` with the request's arguments, exactly as the
console script would (same options, same link, same wire bytes).

Protocol (one JSON object per line on stdin, one answer per line on stdout):

* start-up: the launcher prints ``{"ready": true}`` once warm;
* ``{"op": "start", "argv": [...], "log": PATH | null}`` -> ``{"pid": N}``: fork a
  plant with ``ffb-sitl`` arguments ``argv``, its stdout and stderr to ``PATH``
  (truncated) or discarded;
* ``{"op": "poll", "pid": N}`` -> ``{"code": C | null}``: the child's exit code,
  or null while it runs (a signal's death is ``-SIGNUM``, as ``subprocess``);
* end of stdin: the launcher exits, and every child still running gets
  SIGTERM (Linux ``PR_SET_PDEATHSIG``), so a killed parent leaves no plant behind.

Stop a child with ``os.kill(pid, SIGTERM)``, as any ``ffb-sitl``.

    python -m sitl_plant.launcher
"""

from __future__ import annotations

import json
import os
import signal
import sys
from collections.abc import Sequence
from typing import IO, Any

#: Linux prctl option: signal to receive when the parent (thread) dies.
_PR_SET_PDEATHSIG = 1


def _prctl():  # pragma: no cover - platform probe
    if not sys.platform.startswith("linux"):
        return None
    try:
        import ctypes

        return ctypes.CDLL(None, use_errno=True).prctl
    except (OSError, AttributeError):
        return None


def warm() -> None:
    """Import the plant and load the physics of every bundled vehicle (each variant once).

    Builds and steps a plant per bundled vehicle, nominal and with the paper's
    uncertainty and disturbance, from ``ffb-sitl`` options, so that every child
    starts with the modules imported and the compiled kernels loaded.
    """
    import sitl_plant.server  # noqa: F401 - imported for the children
    from sitl_plant.cli import build_parser, configs_from_args
    from sitl_plant.plant import Plant

    parser = build_parser()
    for vehicle in ("trirotor", "quadrotor"):
        for model in ("none", "paper"):
            argv = ["--vehicle", vehicle, "--uncertainty", model, "--disturbance", model]
            plant_cfg, _ = configs_from_args(parser.parse_args(argv))
            plant = Plant(plant_cfg)
            plant.step(plant.spec.u_trim)


def _child(argv: Sequence[str], log: str | None, prctl: Any) -> int:  # pragma: no cover
    """In the forked child: detach from the launcher's pipes and run ``ffb-sitl argv``."""
    if prctl is not None:
        prctl(_PR_SET_PDEATHSIG, signal.SIGTERM)
    if os.getppid() == 1:  # the launcher died between fork and prctl
        return 1
    signal.signal(signal.SIGINT, signal.SIG_DFL)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    devnull = os.open(os.devnull, os.O_RDWR)
    out = os.open(log, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644) if log else devnull
    os.dup2(devnull, 0)
    os.dup2(out, 1)
    os.dup2(out, 2)
    from sitl_plant.cli import main

    try:
        code = main(list(argv))
    except SystemExit as exc:  # argparse refused an option
        code = exc.code if isinstance(exc.code, int) else 2
    finally:
        sys.stdout.flush()
        sys.stderr.flush()
    return int(code or 0)


def _exit_code(status: int) -> int:
    """``waitpid`` status -> exit code, a signal's death as ``-SIGNUM``."""
    if os.WIFSIGNALED(status):
        return -os.WTERMSIG(status)
    return os.WEXITSTATUS(status)


def serve(requests: IO[str], answers: IO[str]) -> int:
    """Answer requests (see the module docstring) until ``requests`` ends. Returns 0."""
    prctl = _prctl()
    codes: dict[int, int] = {}

    def answer(obj: dict[str, Any]) -> None:
        answers.write(json.dumps(obj) + "\n")
        answers.flush()

    def reap() -> None:
        while True:
            try:
                pid, status = os.waitpid(-1, os.WNOHANG)
            except ChildProcessError:
                return
            if pid == 0:
                return
            codes[pid] = _exit_code(status)

    answer({"ready": True})
    for line in requests:
        try:
            req = json.loads(line)
            op = req["op"]
        except (ValueError, KeyError, TypeError) as exc:
            answer({"error": f"bad request {line.strip()[:80]!r}: {exc}"})
            continue
        if op == "start":
            argv, log = req.get("argv"), req.get("log")
            if not isinstance(argv, list) or not all(isinstance(a, str) for a in argv):
                answer({"error": "start needs argv, a list of strings"})
                continue
            sys.stdout.flush()
            pid = os.fork()
            if pid == 0:  # pragma: no cover - the child
                code = 1
                try:
                    code = _child(argv, log, prctl)
                finally:
                    os._exit(code)
            answer({"pid": pid})
        elif op == "poll":
            reap()
            pid = req.get("pid")
            answer({"code": codes.get(pid) if isinstance(pid, int) else None})
        else:
            answer({"error": f"unknown op {op!r} (start, poll)"})
    return 0


def main() -> int:
    """Entry point: warm up, then serve stdin/stdout."""
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    warm()
    return serve(sys.stdin, sys.stdout)


if __name__ == "__main__":
    sys.exit(main())
