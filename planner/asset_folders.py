"""Where built-in scenarios and display meshes are found.

They ship inside the package (``planner/assets/``, package data found through
:mod:`importlib.resources`, so an installed wheel has them wherever it is run from), and
``PREPUSH_ASSETS`` adds folders of the same layout (``scenarios/*.json``, meshes by
relative path), several separated by ``os.pathsep``. An added folder is searched first:
its ``t-shape.json`` stands in for the shipped one.
"""

from __future__ import annotations

import os
from importlib import resources
from pathlib import Path

ENV = "PREPUSH_ASSETS"


def package_assets() -> Path:
    """The assets that ship with the package (a real folder: the wheel installs unzipped)."""
    return Path(str(resources.files("planner") / "assets"))


def asset_folders() -> list[Path]:
    """The folders searched, in order: those ``PREPUSH_ASSETS`` adds, then the package's."""
    added = [Path(p) for p in os.environ.get(ENV, "").split(os.pathsep) if p.strip()]
    return [*added, package_assets()]


def builtin_path(name: str) -> Path | None:
    """The file of the built-in scenario ``name`` (``scenarios/<name>.json``), or None."""
    if not name or "/" in name or "\\" in name or name.startswith("."):
        return None
    for folder in asset_folders():
        path = folder / "scenarios" / f"{name}.json"
        if path.is_file():
            return path
    return None


def builtin_names() -> list[str]:
    """Every built-in scenario's name, sorted, each once."""
    return sorted({p.stem for f in asset_folders() for p in (f / "scenarios").glob("*.json")})


def asset_file(relative: str) -> Path | None:
    """A file named relative to an assets folder (a scenario's ``object.mesh``), resolved
    and kept inside that folder (no ``..`` out of it), or None."""
    for folder in asset_folders():
        root = folder.resolve()
        path = (root / relative).resolve()
        if path.is_file() and root in path.parents:
            return path
    return None
