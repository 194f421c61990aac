"""The documentation site builds with warnings as errors and documents every design name.

Builds ``mkdocs build --strict`` into a temporary directory (or reads the site
``.ci/run`` built, named by ``FFB_SITE_DIR``); skipped where the ``docs`` extra
is not installed.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

import companion.design

ROOT = Path(__file__).resolve().parents[2]
pytestmark = pytest.mark.slow


def _mkdocs() -> Path:
    exe = Path(sys.executable).with_name("mkdocs")
    if not exe.exists():
        pytest.skip("mkdocs is not installed (pip install -e '.[docs]')")
    return exe


@pytest.fixture(scope="module")
def site(tmp_path_factory) -> Path:
    built = os.environ.get("FFB_SITE_DIR")
    if built:
        return Path(built)
    out = tmp_path_factory.mktemp("site")
    done = subprocess.run(
        [str(_mkdocs()), "build", "--strict", "--site-dir", str(out)],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=300,
        env={**os.environ, "NO_MKDOCS_2_WARNING": "1"},
    )
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    return out


def test_every_public_design_name_has_a_reference_section(site):
    page = (site / "api" / "design" / "index.html").read_text()
    # each section: the object's own block (a function or a class, not its module) under
    # the heading of its defining path, e.g. companion.design.ncf.ncf
    sections = {
        path: kind
        for kind, path in re.findall(
            r'<div class="doc doc-object doc-(\w+)">\s*<h2 id="([\w.]+)"', page
        )
    }
    assert len(companion.design.__all__) >= 15
    for name in companion.design.__all__:
        obj = getattr(companion.design, name)
        path = f"{obj.__module__}.{obj.__qualname__}"
        assert path.startswith("companion.design.") and path.endswith(f".{name}")
        assert sections.get(path) in ("function", "class"), (name, sections.get(path))


def test_the_reference_renders_the_numpydoc_sections(site):
    page = (site / "api" / "design" / "index.html").read_text()
    # loopshape's docstring: its parameters table and its raised error, parsed, not raw text
    assert "gamma_factor" in page and "ValueError" in page
    assert "----------" not in page  # numpydoc underlines were parsed away
    assert not re.search(r":(func|class|meth|mod):<code>", page)  # Sphinx roles shown as code


def test_the_home_page_is_the_readme_and_every_page_is_built(site):
    home = (site / "index.html").read_text()
    assert "The five things people do with it" in home
    for page in sorted((ROOT / "docs").glob("*.md")):
        name = "" if page.stem == "index" else page.stem
        assert (site / name / "index.html").exists(), page.name
    assert not list(site.rglob("*.py")), "scripts and hooks are not published"
