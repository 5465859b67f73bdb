"""Where the built-in sketches, presets, shaders and assets are, and the search paths.

The repository keeps them in top-level folders (``sketches/``, ``presets/``,
``shaders/``, ``assets/``). A wheel carries the same four folders as package data
under ``isoflow/_builtin/`` (``setup.py`` maps them there), so a sketch's
``Path(__file__).parents[1] / "assets"`` finds its asset in both layouts.
:func:`builtin_dir` finds them through :mod:`importlib.resources`: the installed
``isoflow/_builtin/<kind>`` when it exists (a wheel), else the checkout's top-level
folder beside the package (an editable install, or ``PYTHONPATH`` on a checkout).

A user's own folders come first: :func:`search_dirs` lists, for sketches and
presets, the folders next to a given file, then ``./<kind>`` in the working folder,
then the built-in one. Shaders have their own order in
:func:`isoflow.render.shading.shader_dirs`.
"""
from __future__ import annotations

import importlib.resources
from pathlib import Path

KINDS = ("sketches", "presets", "shaders", "assets")


def builtin_dir(kind: str) -> Path:
    """The folder of built-in ``kind`` (one of :data:`KINDS`)."""
    if kind not in KINDS:
        raise ValueError(f"unknown resource kind {kind!r}; expected one of {', '.join(KINDS)}")
    pkg = importlib.resources.files("isoflow")
    installed = pkg.joinpath("_builtin", kind)
    if installed.is_dir():
        return Path(str(installed))
    return Path(str(pkg)).resolve().parent / kind


def search_dirs(kind: str, near: Path | None = None) -> list[Path]:
    """Folders searched for ``kind`` (``sketches`` or ``presets``), first match wins.

    ``near``: a file (a preset, a sketch) whose folder is searched first, then, when that
    folder is one of a project's ``sketches/``, ``presets/``, ... folders, its sibling
    ``<kind>/`` (``presets/x.toml`` -> ``sketches/``). Then the working folder's
    ``<kind>/``, then the built-in folder."""
    out: list[Path] = []
    if near is not None:
        folder = Path(near).resolve().parent
        out.append(folder)
        if folder.name in KINDS:
            out.append(folder.parent / kind)
    out += [Path.cwd() / kind, builtin_dir(kind)]
    uniq: list[Path] = []
    for p in out:
        if p.resolve() not in [u.resolve() for u in uniq]:
            uniq.append(p)
    return uniq
