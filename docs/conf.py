"""Sphinx configuration of the morphable documentation site (``make docs``).

The pages are the Markdown files of this folder, read by myst-parser, so they read the same
on a code host and on the site. The API reference is generated from the numpydoc
docstrings: one page per subpackage, listing every module of it, written into ``api/``
(git-ignored) on every build so that a new module cannot be left out.
"""

from __future__ import annotations

import pkgutil
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
SRC = HERE.parent / "src"
sys.path.insert(0, str(SRC))

import morphable  # noqa: E402  (after the path: the checkout's code is documented)

project = "morphable"
author = "the morphable authors"
copyright = "the morphable authors, MIT licence"  # noqa: A001  (Sphinx's name)
release = morphable.__version__

extensions = [
    "myst_parser",
    "sphinx.ext.autodoc",
    "sphinx.ext.mathjax",
    "sphinx.ext.viewcode",
    "numpydoc",
]

source_suffix = {".rst": "restructuredtext", ".md": "markdown"}
root_doc = "index"
exclude_patterns = ["_build", "Thumbs.db", ".DS_Store"]

# Markdown: GitHub-style heading anchors, so the pages' `#section` links resolve (and are
# checked: a link to a missing page or anchor is a warning, and the build runs with -W).
myst_heading_anchors = 4
myst_enable_extensions = ["colon_fence", "dollarmath"]
suppress_warnings: list[str] = []

# API reference: numpydoc renders the docstrings; autodoc imports the modules.
autodoc_default_options = {"members": True, "show-inheritance": True}
autodoc_member_order = "bysource"
autodoc_typehints = "none"  # the numpydoc Parameters section carries types, shapes and units
numpydoc_show_class_members = False
numpydoc_class_members_toctree = False
numpydoc_attributes_as_param_list = False
numpydoc_xref_param_type = False

html_theme = "pydata_sphinx_theme"
html_title = "morphable"
html_theme_options = {
    "navigation_depth": 2,
    "show_toc_level": 2,
    "secondary_sidebar_items": ["page-toc"],
}
html_static_path: list[str] = []
html_show_sourcelink = False


def _subpackages() -> list[str]:
    """The subpackages of ``morphable``, by name, in order."""
    return sorted(m.name for m in pkgutil.iter_modules(morphable.__path__) if m.ispkg)


def _top_modules() -> list[str]:
    """The plain modules directly under ``morphable`` (``cli``, ``errors``)."""
    return sorted(
        m.name
        for m in pkgutil.iter_modules(morphable.__path__)
        if not m.ispkg and not m.name.startswith("_")
    )


def _modules_of(package: str) -> list[str]:
    """The modules of ``morphable.<package>``, fully qualified, in order."""
    mod = __import__(f"morphable.{package}", fromlist=["__path__"])
    return sorted(
        f"morphable.{package}.{m.name}"
        for m in pkgutil.iter_modules(mod.__path__)
        if not m.name.startswith("_")
    )


def _write_if_changed(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` unless it already holds it (keeps rebuilds incremental)."""
    if not path.exists() or path.read_text(encoding="utf-8") != text:
        path.write_text(text, encoding="utf-8")


def _heading(title: str, char: str) -> str:
    return f"{title}\n{char * len(title)}\n"


def _package_directive(package: str) -> str:
    """``automodule`` of a package: its docstring and what its ``__init__`` itself defines.

    What a package re-exports from its modules is documented once, on the module's entry
    (documenting it again under the package would be a duplicate object description).
    """
    mod = __import__(package, fromlist=["__name__"])
    own = [
        name
        for name, value in vars(mod).items()
        if not name.startswith("_") and getattr(value, "__module__", None) == package
    ]
    if not own:
        return f".. automodule:: {package}\n   :no-members:\n"
    return f".. automodule:: {package}\n   :members: {', '.join(sorted(own))}\n"


def write_api_pages(out: Path) -> None:
    """Generate ``api/index.rst`` and one ``api/<subpackage>.rst`` per subpackage."""
    out.mkdir(exist_ok=True)
    packages = _subpackages()
    index = [
        _heading("API reference", "="),
        "Generated from the numpydoc docstrings: one page per subpackage, in the order of",
        "the import floors (:doc:`../architecture`). Coordinate conventions are those of",
        ":doc:`../conventions`.\n",
        ".. toctree::",
        "   :maxdepth: 1\n",
    ]
    index += [f"   {name}" for name in packages]
    index += ["   toplevel", ""]
    _write_if_changed(out / "index.rst", "\n".join(index))
    for name in packages:
        lines = [_heading(f"morphable.{name}", "="), _package_directive(f"morphable.{name}")]
        for module in _modules_of(name):
            lines += [_heading(module, "-"), f".. automodule:: {module}\n"]
        _write_if_changed(out / f"{name}.rst", "\n".join(lines))
    lines = [_heading("morphable, cli and errors", "="), _package_directive("morphable")]
    for module in _top_modules():
        lines += [_heading(f"morphable.{module}", "-"), f".. automodule:: morphable.{module}\n"]
    _write_if_changed(out / "toplevel.rst", "\n".join(lines))


write_api_pages(HERE / "api")
