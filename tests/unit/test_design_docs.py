"""The design API page's code blocks (docs/design_api.md) and the design package's docstring examples run."""

from __future__ import annotations

import doctest
import importlib
import pkgutil
import re
from pathlib import Path

import pytest

import companion.design

PAGE = Path(__file__).resolve().parents[2] / "docs" / "design_api.md"


def _design_api_blocks() -> list[str]:
    return re.findall(r"```python\n(.*?)```", PAGE.read_text(), flags=re.S)


def test_design_api_page_has_its_three_examples() -> None:
    assert len(_design_api_blocks()) == 3


@pytest.mark.parametrize("index", range(3))
def test_design_api_block_runs(index: int) -> None:
    blocks = _design_api_blocks()
    exec(compile(blocks[index], f"docs/design_api.md block {index}", "exec"), {})


def _modules() -> list[str]:
    names = ["companion.design"]
    for info in pkgutil.iter_modules(companion.design.__path__):
        names.append(f"companion.design.{info.name}")
    return names


@pytest.mark.parametrize("name", _modules())
def test_docstring_examples(name: str) -> None:
    module = importlib.import_module(name)
    result = doctest.testmod(module, optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
    assert result.failed == 0, f"{result.failed} of {result.attempted} examples failed in {name}"
