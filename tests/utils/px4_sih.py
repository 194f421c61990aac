"""Run the real PX4 SITL build (``FFB_FIRMWARE_DIR``'s ``px4-sitl``) for a test.

:class:`Px4Process` is the one way the tests start PX4: in a fresh temporary working
directory with its own ``bin/`` of links to the binary (the build's ``px4-<module>``
shell commands are the binary under another name; the copy under ``FFB_FIRMWARE_DIR``
may hold them as plain files), with its own copy of ``etc/`` when airframes are added,
in its own process group, stopped by that group's id (SIGTERM, then SIGKILL).
:class:`Px4Sih` is PX4 with its own physics (SIH, ``sihsim_quadx``).

PX4's Zenoh bridge (:meth:`Px4Process.zenoh_restart`) is a client of the router named in
``rootfs/zenoh/net.txt``; that file is written before the bridge's first start, so PX4
never tries its default ``tcp/127.0.0.1:7447`` (another test's router, perhaps).
"""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import tempfile
import time
from pathlib import Path

from tests.utils.firmware import px4_dir

#: The parameter that makes PX4's Zenoh publishers best effort, and the start/stop command.
RELIABLE_FIX_PARAM = ("ZENOH_PUB_REL", "1")
READY = "Startup script returned successfully"


def stop_group(proc: subprocess.Popen | None, grace_s: float = 5.0) -> None:
    """SIGTERM to ``proc``'s process group, SIGKILL after ``grace_s``; nothing if it ended."""
    if proc is None or proc.poll() is not None:
        return
    try:
        os.killpg(proc.pid, signal.SIGTERM)
        proc.wait(grace_s)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(5)
    except ProcessLookupError:
        pass


class Px4Process:
    """One PX4 SITL instance (``bin/px4 -i INSTANCE``); a context manager.

    Args:
        instance: PX4 instance (simulator port ``4560 + instance``, MAVLink ports offset).
        env: extra environment (``PX4_SYS_AUTOSTART``, ``PX4_SIM_MODEL``, ...).
        airframes: ``{file name: text}`` added to ``etc/init.d-posix/airframes``.
        workdir: the working directory (default: a new temporary one, removed on stop).
        zenoh_port: the router port PX4's bridge connects to (``zenoh/net.txt``).
    """

    def __init__(
        self,
        instance: int = 1,
        env: dict[str, str] | None = None,
        airframes: dict[str, str] | None = None,
        workdir: Path | None = None,
        zenoh_port: int = 7447,
    ) -> None:
        root = px4_dir()
        if root is None:  # pragma: no cover - guarded by needs_px4
            raise RuntimeError("FFB_FIRMWARE_DIR does not hold px4-sitl/")
        self.root = root
        self.instance = instance
        self._own_dir = workdir is None
        self.workdir = Path(tempfile.mkdtemp(prefix="ffb_px4_")) if workdir is None else workdir
        self.workdir.mkdir(parents=True, exist_ok=True)
        self.bin = self.workdir / "bin"
        self.etc = root / "etc"
        self.airframes = airframes or {}
        self.rootfs = self.workdir / "rootfs"
        self.log_path = self.workdir / "px4.log"
        self.env = {**os.environ, "PATH": f"{self.bin}:{os.environ['PATH']}", **(env or {})}
        self.proc: subprocess.Popen[bytes] | None = None
        self.zenoh_port = zenoh_port
        self.final_log = ""  # the console output, kept when :meth:`stop` removes the directory

    def _prepare(self) -> None:
        self.bin.mkdir(parents=True, exist_ok=True)
        for f in (self.root / "bin").iterdir():
            dst = self.bin / f.name
            if dst.exists() or dst.is_symlink():
                continue
            if f.name.endswith(".sh"):
                dst.write_bytes(f.read_bytes())
            else:
                dst.symlink_to(self.root / "bin" / "px4")
        if self.airframes:
            self.etc = self.workdir / "etc"
            shutil.copytree(self.root / "etc", self.etc, dirs_exist_ok=True)
            for name, text in self.airframes.items():
                path = self.etc / "init.d-posix" / "airframes" / name
                path.write_text(text)
                path.chmod(0o644)
        (self.rootfs / "zenoh").mkdir(parents=True, exist_ok=True)
        self._write_net()

    def _write_net(self) -> None:
        (self.rootfs / "zenoh" / "net.txt").write_text(f"client;tcp/127.0.0.1:{self.zenoh_port}")

    def start(self) -> Px4Process:
        """Start PX4 (returns at once; it boots in the background: :meth:`wait_ready`)."""
        self._prepare()
        cmd = [str(self.bin / "px4"), "-i", str(self.instance), "-d", str(self.etc)]
        cmd += ["-w", str(self.rootfs), "-s", "etc/init.d-posix/rcS"]
        with open(self.log_path, "wb") as log:
            self.proc = subprocess.Popen(
                cmd,
                cwd=self.workdir,
                env=self.env,
                stdin=subprocess.DEVNULL,
                stdout=log,
                stderr=subprocess.STDOUT,
                start_new_session=True,
            )
        return self

    def wait_ready(self, timeout_s: float = 40.0) -> None:
        """Until PX4's startup script has finished (RuntimeError, PX4 stopped, otherwise)."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            text = self.log()
            if READY in text:
                return
            failed = "Startup script returned with return value" in text
            if failed or (self.proc is not None and self.proc.poll() is not None):
                self.stop()
                raise RuntimeError(f"PX4 did not start:\n{text[-3000:]}")
            time.sleep(0.2)
        text = self.log()
        self.stop()
        raise RuntimeError(f"PX4 not ready within {timeout_s} s:\n{text[-3000:]}")

    def log(self) -> str:
        """PX4's console output so far."""
        if not self.log_path.exists():
            return self.final_log
        return self.log_path.read_text(errors="replace")

    def wait_for_log(self, text: str, timeout_s: float) -> bool:
        """Wait until ``text`` appears in the console output; False at the timeout or exit."""
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            if text in self.log():
                return True
            if self.proc is not None and self.proc.poll() is not None:
                return text in self.log()
            time.sleep(0.1)
        return False

    def shell(self, module: str, *args: str, timeout: float = 10.0) -> str:
        """Run ``px4-<module> args`` against this instance; its output."""
        r = subprocess.run(
            [str(self.bin / f"px4-{module}"), "--instance", str(self.instance), *args],
            cwd=self.rootfs,
            env=self.env,
            capture_output=True,
            text=True,
            timeout=timeout,
            check=False,
        )
        return r.stdout + r.stderr

    def param_set(self, name: str, value: str) -> str:
        return self.shell("param", "set", name, value)

    def zenoh_restart(self, best_effort: bool = False) -> None:
        """``px4-zenoh stop; px4-zenoh start`` (PX4 does not reconnect to a new router by
        itself), connecting to ``tcp/127.0.0.1:<zenoh_port>``; with ``best_effort`` the
        reliable-publisher fix is applied first (ZENOH_PUB_REL 1 and ``rel=best_effort``
        in ``zenoh/pub.csv``)."""
        self.shell("zenoh", "stop")
        folder = self.rootfs / "zenoh"
        self._write_net()
        if not (folder / "pub.csv").exists():  # the bridge writes its files on the first start
            self.shell("zenoh", "start")
            time.sleep(0.5)
            self.shell("zenoh", "stop")
        if best_effort:
            self.param_set(*RELIABLE_FIX_PARAM)
            pub = folder / "pub.csv"
            pub.write_text(pub.read_text().replace("rel=reliable", "rel=best_effort"))
        self.shell("zenoh", "start")

    def stop(self) -> None:
        """SIGTERM to the process group, SIGKILL after 5 s; a working directory of its own
        is removed. Idempotent."""
        p = self.proc
        self.proc = None
        stop_group(p)
        if p is not None:
            self.final_log = self.log()
        if self._own_dir:
            shutil.rmtree(self.workdir, ignore_errors=True)

    def __enter__(self) -> Px4Process:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()


class Px4Sih(Px4Process):
    """PX4 with its own physics (SIH quadx) in ``workdir``; :meth:`start` waits until it
    is ready."""

    def __init__(
        self,
        workdir: Path,
        instance: int = 0,
        env: dict[str, str] | None = None,
        zenoh_port: int = 7447,
    ) -> None:
        sih = {"PX4_SIM_MODEL": "sihsim_quadx", "PX4_SIMULATOR": "sihsim", **(env or {})}
        super().__init__(instance, env=sih, workdir=Path(workdir), zenoh_port=zenoh_port)

    def start(self, ready_timeout_s: float = 30.0) -> Px4Sih:  # type: ignore[override]
        """Start PX4 and wait until its startup script has finished."""
        super().start()
        self.wait_ready(ready_timeout_s)
        return self
