"""The Python API reference: HTML from the docstrings, built with ``pdoc``.

    python -m test.api_docs out/api      # what `make docs` runs; exit status 1 on any warning

Documents the three packages (``pneumatic_control``, ``pneumatic_sim``, ``pneumatic_msgs_py``).
Every warning pdoc gives (a name in ``__all__`` that does not resolve, an annotation it cannot
evaluate, a docstring it cannot parse) is printed and makes the build fail:
``test/test_api_docs.py`` runs it in CI (``make test``).

Two things of the code that pdoc cannot see by itself are shown to it first (nothing else is
changed):

* ``pneumatic_control.core`` exports its names lazily (module ``__getattr__``, so that importing
  the package stays cheap); they are resolved into the module's namespace before pdoc reads it.
* a ``typing.NamedTuple``'s generated ``__new__`` belongs to a synthetic module
  (``namedtuple_<Name>``), so pdoc evaluates its string annotations (``from __future__ import
  annotations``) in an empty namespace; it is given the class's module.
"""
from __future__ import annotations

import importlib
import pkgutil
import sys
import warnings
from pathlib import Path

PACKAGES = ("pneumatic_control", "pneumatic_sim", "pneumatic_msgs_py")


def _modules() -> list:
    mods = []
    for pkg in PACKAGES:
        root = importlib.import_module(pkg)
        mods.append(root)
        for info in pkgutil.walk_packages(root.__path__, prefix=f"{pkg}."):
            if info.name.rsplit(".", 1)[-1] == "__main__":
                continue
            mods.append(importlib.import_module(info.name))
    return mods


def _show_to_pdoc() -> None:
    import pneumatic_control.core as core

    for name in core.__all__:
        core.__dict__.setdefault(name, getattr(core, name))
    for mod in _modules():
        for obj in list(vars(mod).values()):
            if (isinstance(obj, type) and issubclass(obj, tuple) and hasattr(obj, "_fields")
                    and obj.__module__ == mod.__name__
                    and getattr(obj.__new__, "__module__", "").startswith("namedtuple_")):
                obj.__new__.__module__ = mod.__name__


def build(out_dir: Path) -> list[str]:
    """Write the HTML reference into ``out_dir``; returns pdoc's warnings (empty: a clean build)."""
    import pdoc

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        _show_to_pdoc()
        pdoc.pdoc(*PACKAGES, output_directory=Path(out_dir))
    return [f"{w.category.__name__}: {w.message}" for w in caught]


def main(argv: list[str]) -> int:
    if len(argv) != 1:
        print("usage: python -m test.api_docs OUT_DIR", file=sys.stderr)
        return 2
    found = build(Path(argv[0]))
    for w in found:
        print(f"api docs: {w}", file=sys.stderr)
    print(f"api docs: {argv[0]}/index.html" + (f", {len(found)} warning(s)" if found else ", no warnings"))
    return 1 if found else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
