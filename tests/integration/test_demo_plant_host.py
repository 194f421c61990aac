"""``ffb demo --lockstep`` hosts the plant in process; ``--plant-host process`` flies the same figures."""

from __future__ import annotations

import json
import re
import subprocess
import sys

import pytest

pytestmark = pytest.mark.timeout(180)

#: Summary fields that measure the machine, not the flight.
TIMING = ("p50_step_us", "p99_step_us")
#: A short flight with every model error the demo offers (the same plant seed both ways).
FLIGHT = [
    "demo",
    "--lockstep",
    "--duration",
    "3",
    "--no-telemetry",
    "--uncertainty",
    "paper",
    "--disturbance",
    "paper",
    "--sensor-noise",
    "0.01,0.02,0.001,0.002",
    "--link-loss",
    "0.02",
    "--seed",
    "7",
]


def _demo_in_fresh_interpreter(argv: list[str], checks: list[str]) -> subprocess.CompletedProcess:
    """``ffb demo`` as ``companion.cli.main`` in a new interpreter, then the ``checks`` lines."""
    code = "\n".join(
        [
            "import sys",
            "from companion.cli import main",
            f"code = main({argv!r})",
            "assert code == 0, f'ffb demo exited with {code}'",
            *checks,
        ]
    )
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=150)


def _summary_lines(stdout: str) -> list[str]:
    """The printed summary without its timing figures (step p99, wall time)."""
    out = []
    for line in stdout.splitlines():
        if line.startswith("(wall time") or line.startswith("summary written"):
            continue
        out.append(re.sub(r"step p99 \d+ us", "step p99 - us", line))
    return out


def test_lockstep_demo_starts_no_child_and_imports_no_python_control(tmp_path):
    """As typed, the lockstep demo's plant runs in process (a started child fails the run), and
    neither python-control nor matplotlib is imported (their imports cost more than the flight)."""
    argv = ["demo", "--lockstep", "--duration", "2", "--no-telemetry"]
    code = "\n".join(
        [
            "import subprocess",
            "import companion.runtime.plant_process as pp",
            "def _no_child(*a, **k):",
            "    raise AssertionError('a plant child process was started')",
            "pp.subprocess.Popen = _no_child",
            "from companion.cli import main",
            f"assert main({argv!r}) == 0",
            "import sys",
            "assert 'control' not in sys.modules, 'python-control imported'",
            "assert 'matplotlib' not in sys.modules, 'matplotlib imported'",
        ]
    )
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=150)
    assert run.returncode == 0, run.stdout + run.stderr
    assert "loop steps 501 at 250 Hz" in run.stdout


def test_lockstep_demo_in_process_prints_the_figures_of_the_udp_child(tmp_path):
    """The default (in process) and ``--plant-host process`` (ffb-sitl over UDP) give the same
    summary, printed and in ``--json``, but for the step times."""
    runs = {}
    for host in ("memory", "process"):
        path = tmp_path / f"{host}.json"
        argv = [*FLIGHT, "--json", str(path)] + (
            ["--plant-host", "process"] if host == "process" else []
        )
        run = _demo_in_fresh_interpreter(argv, [])
        assert run.returncode == 0, run.stdout + run.stderr
        summary = json.loads(path.read_text())
        for key in TIMING:
            assert summary["loop"].pop(key) > 0
        runs[host] = (summary, _summary_lines(run.stdout))
    (mem, mem_text), (udp, udp_text) = runs["memory"], runs["process"]
    assert 700 < mem["loop"]["steps"] <= 751  # 2 % of the frames lost, no step without a state
    assert mem == udp
    assert mem_text == udp_text
    assert any(line.startswith("x ") for line in mem_text)  # the channel table was printed


def test_memory_host_needs_lockstep():
    run = subprocess.run(
        [
            sys.executable,
            "-m",
            "companion.cli",
            "demo",
            "--plant-host",
            "memory",
            "--duration",
            "1",
        ],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert run.returncode == 2
    assert "--plant-host memory (--in-process) needs --lockstep" in run.stdout
