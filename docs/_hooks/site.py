"""MkDocs hooks of the documentation site: the home page and the API reference.

* The home page is the README (links into ``docs/`` rewritten to the site's pages),
  so the two never drift apart.
* ``api/design.md`` gets one section per public name of :mod:`companion.design`
  (its ``__all__``), rendered by mkdocstrings from the numpydoc docstrings: a
  name added to ``__all__`` is documented without editing a page.
* The docstrings' Sphinx roles (``:func:`x```, as ``help()`` and numpydoc read
  them) show as the code they name, without the role.
"""

from __future__ import annotations

import importlib
import re
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[2]

#: Generated reference pages: (page, module, introduction).
API_PAGES = (
    (
        "api/design.md",
        "companion.design",
        "The design library: python-control `StateSpace` (or `TransferFunction`, or a "
        "constant matrix) in, `StateSpace` out; pure math, no I/O. Examples: "
        "[the design library by example](../design_api.md).",
    ),
)


def _readme() -> str:
    text = (ROOT / "README.md").read_text()
    return re.sub(r"\]\(docs/", "](", text)


def reference_paths(module: str) -> dict[str, str]:
    """Each name of ``module.__all__`` and the path of the object where it is defined.

    Rendered by its defining path (``companion.design.ncf.ncf``): a package's
    re-exported function may share its name with the submodule that defines it,
    and there the package path names the submodule.
    """
    package = importlib.import_module(module)
    paths = {}
    for name in package.__all__:
        obj = getattr(package, name)
        paths[name] = f"{obj.__module__}.{obj.__qualname__}"
    return paths


def _api_page(module: str, intro: str) -> str:
    title = f"# `{module}`\n\n{intro}\n\n"
    sections = [f"::: {path}\n" for path in reference_paths(module).values()]
    return title + "\n".join(sections)


#: A Sphinx role before inline code in the rendered page (``:func:<code>x</code>``).
_ROLE = re.compile(r":(?:py:)?(?:func|class|meth|mod|data|attr|exc|obj|const):(?=<code>)")


def on_page_content(html: str, page: Any, config: Any, files: Any) -> str:
    """Drop the Sphinx roles in front of inline code (MkDocs hook)."""
    return _ROLE.sub("", html)


def on_page_markdown(markdown: str, page: Any, config: Any, files: Any) -> str:
    """Fill the generated pages (MkDocs hook)."""
    uri = page.file.src_uri
    if uri == "index.md":
        return _readme()
    for path, module, intro in API_PAGES:
        if uri == path:
            return _api_page(module, intro)
    return markdown
