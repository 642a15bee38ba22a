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

# Every cross-reference must resolve (-n with -W in `make docs`): a docstring's
# :func:`...` to a function that was renamed or removed fails the build.
nitpicky = True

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
    "header_links_before_dropdown": 4,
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


_MISSING = object()


def _resolve(target: str, contexts: list[str]) -> object:
    """The Python object ``target`` names, read inside each of ``contexts`` in turn
    (the class and module of the docstring), then as written, then as a builtin;
    ``_MISSING`` where it names nothing."""
    import importlib

    for base in [*contexts, "", "builtins"]:
        parts = [p for p in base.split(".") if p] + target.split(".")
        for cut in range(len(parts), 0, -1):
            try:
                obj = importlib.import_module(".".join(parts[:cut]))
            except ImportError:
                continue
            rest = parts[cut:]
            try:
                for name in rest:
                    obj = getattr(obj, name)
            except AttributeError:
                # a field without a default is no class attribute, only an annotation
                fields = {}
                for klass in getattr(obj, "__mro__", ()):
                    fields.update(getattr(klass, "__annotations__", {}))
                if name == rest[-1] and name in fields:
                    return None  # a value, described by its class
                break
            return obj
    return _MISSING


def _canonical(obj: object) -> str | None:
    """Where ``obj`` is documented: its module, or its defining module and qualified name;
    None for a plain value (a constant, a dataclass field's default)."""
    if isinstance(obj, type(sys)):
        return obj.__name__
    module, qualname = getattr(obj, "__module__", None), getattr(obj, "__qualname__", None)
    if module and qualname and (callable(obj) or isinstance(obj, type)):
        return f"{module}.{qualname}"
    return None


def _documented(domain, canonical: str):
    """The nearest documented entry at or above ``canonical``: the object itself, else the
    class or module that holds it (a dataclass field is described in its class's
    Attributes, a constant without a ``#:`` comment in its module)."""
    name = canonical
    while name:
        if name in domain.objects:
            return domain.objects[name]
        name = name.rpartition(".")[0]
    return None


def resolve_reexport(app, env, node, contnode):
    """Resolve a Python reference by the name it is imported or re-exported as.

    Docstrings say ``morphable.geometry.Landmarks`` (the public name) or ``TexturedMesh``
    (imported into the module); the object is documented once, under its defining module
    (``morphable.geometry.landmarks.Landmarks``). An attribute or an undocumented constant
    links to the class or module that describes it. A reference to something outside
    morphable (the standard library, NumPy, Matplotlib) is shown unlinked: there is no
    network at build time for intersphinx. A name that does not exist in the code stays
    unresolved, so ``-n -W`` fails on a docstring that drifted from the code.
    """
    if node.get("refdomain") != "py":
        return None
    target = node["reftarget"].lstrip("~.")
    module, cls = node.get("py:module") or "", node.get("py:class") or ""
    contexts = [c for c in (f"{module}.{cls}" if cls else "", module) if c]
    obj = _resolve(target, contexts)
    if obj is _MISSING:
        return None
    canonical = _canonical(obj)
    if canonical is None:  # a value: the attribute of a class, or a module's constant
        owner_path, _, attr = target.rpartition(".")
        if owner_path:
            owner = _resolve(owner_path, contexts)
        else:  # a bare name: the class or module of the docstring that holds it
            holders = [_resolve(c, []) for c in contexts]
            owner = next((h for h in holders if hasattr(h, attr)), _MISSING)
        base = _canonical(owner) if owner is not _MISSING else None
        if base is None:
            return None
        canonical = f"{base}.{attr}"
    if not canonical.startswith("morphable"):
        return contnode
    found = _documented(env.get_domain("py"), canonical)
    if found is None:
        return None
    from sphinx.util.nodes import make_refnode

    return make_refnode(app.builder, node["refdoc"], found.docname, found.node_id, contnode)


def setup(app):
    app.connect("missing-reference", resolve_reexport)


write_api_pages(HERE / "api")
