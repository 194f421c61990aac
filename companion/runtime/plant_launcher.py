"""Client of the warm plant launcher (``python -m sitl_plant.launcher``), never imported.

The launcher is a child process that has imported the plant once and forks a
fresh ``ffb-sitl`` per request (see that module's docstring for the protocol).
A campaign worker keeps one and starts every run's plant through it: the plant
is the same console-script ``main`` with the same options and the same link,
without a Python start-up per run. :class:`LaunchedPlant` gives the plant the
part of :class:`subprocess.Popen` that :class:`PlantProcess` uses.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from typing import Any

from companion.runtime.child_process import terminate_with_parent, wait_or_kill

#: How long (s) the launcher may take to import and warm up before it counts as failed
#: (seconds on an idle machine; a loaded one can take much longer).
READY_TIMEOUT_S = 120.0


class LauncherError(RuntimeError):
    """The launcher died, refused a request or did not start."""


class LaunchedPlant:
    """A plant forked by a :class:`PlantLauncher`: ``poll``, ``wait``, ``terminate``, ``kill``."""

    def __init__(self, launcher: PlantLauncher, pid: int) -> None:
        self.launcher = launcher
        self.pid = pid
        self.returncode: int | None = None

    def poll(self) -> int | None:
        """The exit code, or None while the plant runs."""
        if self.returncode is None:
            self.returncode = self.launcher.exit_code(self.pid)
        return self.returncode

    def wait(self, timeout: float | None = None) -> int:
        """Wait up to ``timeout`` s (None: for ever) for the exit; TimeoutExpired after it."""
        deadline = None if timeout is None else time.monotonic() + timeout
        delay = 0.001
        while (code := self.poll()) is None:
            if deadline is not None and time.monotonic() >= deadline:
                raise subprocess.TimeoutExpired(f"plant pid {self.pid}", timeout or 0.0)
            time.sleep(delay)
            delay = min(2 * delay, 0.05)
        return code

    def _signal(self, signum: int) -> None:
        if self.poll() is None:
            try:
                os.kill(self.pid, signum)
            except ProcessLookupError:  # exited since the poll
                pass

    def terminate(self) -> None:
        """SIGTERM: the plant stops cleanly and logs its counters."""
        self._signal(signal.SIGTERM)

    def kill(self) -> None:
        """SIGKILL."""
        self._signal(signal.SIGKILL)


class PlantLauncher:
    """``python -m sitl_plant.launcher`` as a child; thread-safe; close it (or exit) to end it.

    Args:
        die_with_parent: the launcher (and so every plant it forked) gets SIGTERM when
            the thread that started it dies (Linux), as ``PlantProcess(die_with_parent=True)``.
    """

    def __init__(self, die_with_parent: bool = False) -> None:

        env = dict(os.environ)
        env.setdefault("OPENBLAS_NUM_THREADS", "1")
        self._lock = threading.Lock()
        self._proc = subprocess.Popen(
            [sys.executable, "-m", "sitl_plant.launcher"],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=None,
            text=True,
            bufsize=1,
            env=env,
            preexec_fn=terminate_with_parent if die_with_parent else None,
        )
        ready = self._read(READY_TIMEOUT_S)
        if not ready.get("ready"):
            self.close()
            raise LauncherError(f"plant launcher did not start: {ready}")

    def _read(self, timeout: float) -> dict[str, Any]:
        """One answer line (the launcher answers every request at once but its start-up)."""
        stdout = self._proc.stdout
        assert stdout is not None
        result: list[str] = []
        reader = threading.Thread(target=lambda: result.append(stdout.readline()))
        reader.daemon = True
        reader.start()
        reader.join(timeout)
        if not result or not result[0]:
            code = self._proc.poll()
            raise LauncherError(
                "plant launcher "
                + (f"exited with code {code}" if code is not None else f"silent for {timeout} s")
            )
        return json.loads(result[0])

    def _request(self, obj: dict[str, Any]) -> dict[str, Any]:
        with self._lock:
            if self._proc.poll() is not None:
                raise LauncherError(f"plant launcher exited with code {self._proc.returncode}")
            assert self._proc.stdin is not None and self._proc.stdout is not None
            try:
                self._proc.stdin.write(json.dumps(obj) + "\n")
                self._proc.stdin.flush()
                line = self._proc.stdout.readline()
            except (BrokenPipeError, OSError) as exc:
                raise LauncherError(f"plant launcher gone: {exc}") from exc
        if not line:
            raise LauncherError("plant launcher closed its output")
        answer = json.loads(line)
        if "error" in answer:
            raise LauncherError(answer["error"])
        return answer

    @property
    def alive(self) -> bool:
        """True while the launcher process runs."""
        return self._proc.poll() is None

    def start(self, argv: list[str], log_path: str | None = None) -> LaunchedPlant:
        """Fork a plant running ``ffb-sitl argv``; its output to ``log_path`` or discarded."""
        answer = self._request({"op": "start", "argv": list(argv), "log": log_path})
        return LaunchedPlant(self, int(answer["pid"]))

    def exit_code(self, pid: int) -> int | None:
        """Exit code of plant ``pid``, or None while it runs."""
        code = self._request({"op": "poll", "pid": pid})["code"]
        return None if code is None else int(code)

    def close(self, timeout: float = 5.0) -> None:
        """End the launcher: its plants still running get SIGTERM."""
        p = self._proc
        if p.stdin is not None and not p.stdin.closed:
            try:
                p.stdin.close()
            except OSError:
                pass
        wait_or_kill(p, timeout, "plant launcher did not exit")
        if p.stdout is not None:
            p.stdout.close()

    def __enter__(self) -> PlantLauncher:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
