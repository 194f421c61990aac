"""Start and stop the real PX4 SITL binary for a test (``FFB_FIRMWARE_DIR``'s ``px4-sitl``).

Each start runs in a fresh temporary working directory with its own ``bin/`` of links to
the binary (the ``px4-<module>`` shell commands are the binary under another name) and,
when airframes are added, its own copy of ``etc/``. The process runs in its own process
group and is stopped by that group's id (SIGTERM, then SIGKILL).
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


class Px4Process:
    """One PX4 SITL instance (``bin/px4 -i INSTANCE``).

    Args:
        instance: PX4 instance (simulator port ``4560 + instance``, MAVLink ports offset).
        env: extra environment (``PX4_SYS_AUTOSTART``, ``PX4_SIM_HOST_ADDR``, ...).
        airframes: ``{file name: text}`` added to ``etc/init.d-posix/airframes``.
    """

    def __init__(
        self,
        instance: int = 1,
        env: dict[str, str] | None = None,
        airframes: dict[str, str] | None = None,
    ) -> None:
        root = px4_dir()
        if root is None:
            raise RuntimeError("FFB_FIRMWARE_DIR does not hold px4-sitl/")
        self.root = root
        self.instance = instance
        self.workdir = Path(tempfile.mkdtemp(prefix="ffb_px4_"))
        self.bin = self.workdir / "bin"
        self.bin.mkdir()
        for name in os.listdir(root / "bin"):
            target = root / "bin" / (name if name in ("px4", "px4-alias.sh") else "px4")
            (self.bin / name).symlink_to(target)
        etc = root / "etc"
        if airframes:
            etc = self.workdir / "etc"
            shutil.copytree(root / "etc", etc)
            for name, text in airframes.items():
                path = etc / "init.d-posix" / "airframes" / name
                path.write_text(text)
                path.chmod(0o644)
        self.etc = etc
        self.rootfs = self.workdir / "rootfs"
        self.log_path = self.workdir / "px4.log"
        self.env = {**os.environ, "PATH": f"{self.bin}:{os.environ['PATH']}", **(env or {})}
        self.proc: subprocess.Popen[bytes] | None = None
        self.final_log = ""  # the console output, kept when :meth:`stop` removes the directory

    def start(self) -> Px4Process:
        """Start PX4 (returns at once; it boots in the background)."""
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

    def shell(self, *args: str, timeout_s: float = 10.0) -> str:
        """Run ``px4-<module> args`` against this instance; returns its output."""
        module, *rest = args
        result = subprocess.run(
            [str(self.bin / f"px4-{module}"), "--instance", str(self.instance), *rest],
            cwd=self.rootfs,
            env=self.env,
            capture_output=True,
            text=True,
            timeout=timeout_s,
            check=False,
        )
        return result.stdout + result.stderr

    def stop(self) -> None:
        """SIGTERM to the process group, SIGKILL after 5 s; the working directory is removed."""
        if self.proc is not None and self.proc.poll() is None:
            try:
                os.killpg(self.proc.pid, signal.SIGTERM)
                self.proc.wait(5)
            except subprocess.TimeoutExpired:
                os.killpg(self.proc.pid, signal.SIGKILL)
                self.proc.wait(5)
            except ProcessLookupError:
                pass
        self.final_log = self.log()
        shutil.rmtree(self.workdir, ignore_errors=True)

    def __enter__(self) -> Px4Process:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()
