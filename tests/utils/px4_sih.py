"""Run the real PX4 SITL build with its own physics (SIH) for a test.

:class:`Px4Sih` starts ``px4`` (``PX4_SIM_MODEL=sihsim_quadx``, instance 0) in a fresh
temporary directory, in its own process group, and stops it by that group. The
build's ``px4-<module>`` shell commands are links whose name selects the module;
the copy under ``FFB_FIRMWARE_DIR`` may hold them as plain files, so the runner
makes its own links to the binary in the temporary directory.
"""

from __future__ import annotations

import os
import signal
import subprocess
import time
from pathlib import Path

from tests.utils.firmware import px4_dir

#: The parameter that makes PX4's Zenoh publishers best effort, and the start/stop command.
RELIABLE_FIX_PARAM = ("ZENOH_PUB_REL", "1")


class Px4Sih:
    """One PX4 SIH process; use as a context manager or call :meth:`stop`."""

    def __init__(self, workdir: Path, instance: int = 0, env: dict[str, str] | None = None) -> None:
        root = px4_dir()
        if root is None:  # pragma: no cover - guarded by needs_px4
            raise RuntimeError("no PX4 SITL build (FFB_FIRMWARE_DIR)")
        self.root = root
        self.workdir = Path(workdir)
        self.rootfs = self.workdir / "rootfs"
        self.bin = self.workdir / "bin"
        self.instance = instance
        self.log_path = self.workdir / "px4.log"
        self.env = dict(os.environ, PX4_SIM_MODEL="sihsim_quadx", PX4_SIMULATOR="sihsim")
        self.env.update(env or {})
        self.proc: subprocess.Popen | None = None

    def _links(self) -> None:
        self.bin.mkdir(parents=True, exist_ok=True)
        for f in (self.root / "bin").iterdir():
            dst = self.bin / f.name
            if dst.exists() or dst.is_symlink():
                continue
            if f.name.endswith(".sh"):
                dst.write_bytes(f.read_bytes())
            else:
                dst.symlink_to(self.root / "bin" / "px4")

    def start(self, ready_timeout_s: float = 30.0) -> Px4Sih:
        """Start PX4 and wait until its startup script has finished."""
        self._links()
        self.rootfs.mkdir(parents=True, exist_ok=True)
        log = self.log_path.open("wb")
        self.proc = subprocess.Popen(
            [
                str(self.bin / "px4"),
                "-i",
                str(self.instance),
                "-d",
                str(self.root / "etc"),
                "-w",
                str(self.rootfs),
                "-s",
                "etc/init.d-posix/rcS",
            ],
            cwd=self.workdir,
            env=self.env,
            stdin=subprocess.DEVNULL,
            stdout=log,
            stderr=subprocess.STDOUT,
            start_new_session=True,
        )
        log.close()
        deadline = time.monotonic() + ready_timeout_s
        while time.monotonic() < deadline:
            text = self.log_path.read_text(errors="replace")
            if "Startup script returned successfully" in text:
                return self
            if "Startup script returned with return value" in text or self.proc.poll() is not None:
                self.stop()
                raise RuntimeError(f"PX4 did not start:\n{text[-3000:]}")
            time.sleep(0.2)
        self.stop()
        raise RuntimeError(f"PX4 not ready within {ready_timeout_s} s")

    def shell(self, module: str, *args: str, timeout: float = 10.0) -> str:
        """Run ``px4-<module> args`` against the running PX4; its output."""
        r = subprocess.run(
            [str(self.bin / f"px4-{module}"), "--instance", str(self.instance), *args],
            cwd=self.rootfs,
            capture_output=True,
            text=True,
            timeout=timeout,
            env=self.env,
        )
        return r.stdout + r.stderr

    def param_set(self, name: str, value: str) -> str:
        return self.shell("param", "set", name, value)

    def zenoh_restart(self, best_effort: bool = False) -> None:
        """``px4-zenoh stop; px4-zenoh start`` (PX4 does not reconnect to a new router by
        itself); with ``best_effort`` the reliable-publisher fix is applied first
        (ZENOH_PUB_REL 1 and ``rel=best_effort`` in ``zenoh/pub.csv``)."""
        self.shell("zenoh", "stop")
        if best_effort:
            self.param_set(*RELIABLE_FIX_PARAM)
            pub = self.rootfs / "zenoh" / "pub.csv"
            if not pub.exists():  # written by the first start
                self.shell("zenoh", "start")
                time.sleep(0.5)
                self.shell("zenoh", "stop")
            pub.write_text(pub.read_text().replace("rel=reliable", "rel=best_effort"))
        self.shell("zenoh", "start")

    def log(self) -> str:
        return self.log_path.read_text(errors="replace")

    def stop(self) -> None:
        """SIGTERM to the process group, SIGKILL after 5 s. Idempotent."""
        p = self.proc
        if p is None:
            return
        self.proc = None
        if p.poll() is None:
            try:
                os.killpg(p.pid, signal.SIGTERM)
            except ProcessLookupError:
                pass
            try:
                p.wait(timeout=5)
            except subprocess.TimeoutExpired:
                try:
                    os.killpg(p.pid, signal.SIGKILL)
                except ProcessLookupError:
                    pass
                p.wait(timeout=5)

    def __enter__(self) -> Px4Sih:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()
