"""Digest of the companion's compiled kernels' machine code: compare two trees without timing.

Prints, per kernel, the number of instructions numba emits and a digest of
them (symbol and label names left out, since they carry module paths and line
numbers). Two trees whose kernels print the same lines run the same
instructions, so their speed is the same whatever the machine's load. Compiles
into a fresh, temporary numba cache (cached code cannot be inspected).

Usage::

    PYTHONPATH=TREE python bench/kernel_digest.py
"""

from __future__ import annotations

import hashlib
import os
import re
import shutil
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

LAW = ("actuate", "feedback_linearise", "derivative_terms", "state_vector", "lu_factor")
CONTROLLER = ("controller_output", "controller_advance", "state_space_step")


def instructions(asm: str) -> list[str]:
    """The instruction lines of numba's assembly, symbol and label names replaced."""
    out = []
    for line in asm.splitlines():
        line = line.strip()
        if not line or line.startswith((".", "#", ";")) or line.endswith(":"):
            continue
        line = re.sub(r"_ZN\S+|__\S+", "SYM", line)
        out.append(re.sub(r"\.L\w+", "LBL", line))
    return out


def main() -> int:
    cache = tempfile.mkdtemp(prefix="kernel_digest_")
    os.environ["NUMBA_CACHE_DIR"] = cache
    try:
        digests()
    finally:
        shutil.rmtree(cache, ignore_errors=True)
    return 0


def digests() -> None:
    """Build the tri-rotor law (its kernels compile) and print each kernel's digest."""
    from companion.runtime.controller import build_law

    law, _ = build_law("trirotor", "ffb", 1 / 250)
    kernels = [(name, getattr(law._kernel, name)) for name in LAW]
    kernels += [(name, getattr(law.core._kernel, name)) for name in CONTROLLER]
    for name, dispatcher in kernels:
        for asm in dispatcher.inspect_asm().values():
            lines = instructions(asm)
            digest = hashlib.sha1("\n".join(lines).encode()).hexdigest()[:12]
            print(f"{name:<22}{len(lines):7d} instructions  {digest}")


if __name__ == "__main__":
    sys.exit(main())
