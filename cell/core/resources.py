"""Where the shipped files are: ``data/`` (contours, grippers, the corpus, meshes), ``configs/`` (experiment
configs) and ``scenarios/`` (the scenario suite), both in a checkout and in an installed package.

In a checkout (or an editable install) they are the repository's own folders. A wheel ships them as package
data under ``cell/share/`` with the same layout (``cell/share/data``, ``cell/share/configs``,
``cell/share/scenarios``: pyproject.toml, ``[tool.setuptools.package-dir]``), so relative references between
them (``scenarios/user_mesh_bracket.toml`` names ``../data/meshes/bracket.stl``) hold in both.

    from cell.core import resources
    resources.path("data/contours/pear.contour.json")   # an existing Path, from any working directory
    resources.resolve("configs/quick.toml")              # the argument if it exists here, else the shipped file

The commands fall back on :func:`resolve` for the files they read, so ``cell-experiment configs/quick.toml``
works from any folder. ``python -m cell.core.resources`` prints the folders, ``python -m cell.core.resources REL ...`` the
paths of shipped files (``planner cage "$(python -m cell.core.resources data/contours/pear.contour.json)" ...``) and
``python -m cell.core.resources --copy DIR`` copies the folders into DIR to edit.
"""
from __future__ import annotations

import argparse
import os
import shutil
import sys
from importlib import resources as _ir
from pathlib import Path

__all__ = ["FOLDERS", "root", "checkout_root", "path", "resolve", "data_dir", "configs_dir", "scenarios_dir"]

#: the shipped folders (relative to :func:`root`)
FOLDERS = ("data", "configs", "scenarios")

#: the installed location of the folders, inside the ``cell`` package
SHARE = "share"


class ResourceError(FileNotFoundError):
    """A shipped file or folder is missing (a broken install)."""


def checkout_root() -> Path | None:
    """The repository root when this package runs from a checkout (its pyproject.toml and the shipped
    folders beside the ``cell`` package), else None (an installed wheel)."""
    cand = Path(__file__).resolve().parents[2]     # cell/core/resources.py -> the checkout root
    if (cand / "pyproject.toml").is_file() and all((cand / f).is_dir() for f in FOLDERS):
        return cand
    return None


def root() -> Path:
    """The folder that holds ``data/``, ``configs/`` and ``scenarios/``: the checkout root, or the installed
    ``cell/share`` (ResourceError if neither has them)."""
    ck = checkout_root()
    if ck is not None:
        return ck
    share = _ir.files("cell") / SHARE
    if isinstance(share, Path) and all((share / f).is_dir() for f in FOLDERS):
        return share
    # a package that is not on the file system (e.g. a zip): not supported, say what is missing
    raise ResourceError(f"the shipped folders {', '.join(FOLDERS)} are neither beside the cell package "
                        f"({Path(__file__).resolve().parents[2]}) nor installed in {share}")


def path(rel: str | os.PathLike) -> Path:
    """The shipped file or folder ``rel`` (relative to :func:`root`, e.g. ``"data/grippers"``); ResourceError if
    it does not exist."""
    p = root() / Path(rel)
    if not p.exists():
        raise ResourceError(f"{rel}: not a shipped file (looked in {root()})")
    return p


def data_dir() -> Path:
    """``data/``: contours, grippers, the corpus of real outlines, meshes."""
    return path("data")


def configs_dir() -> Path:
    """``configs/``: experiment configs (``quick.toml``, ...)."""
    return path("configs")


def scenarios_dir() -> Path:
    """``scenarios/``: the shipped scenario suite."""
    return path("scenarios")


def resolve(arg: str | os.PathLike) -> str:
    """A file argument of a command: unchanged if it exists (relative to the working directory) or is absolute;
    else, when it names a shipped file by its repository path (``configs/quick.toml``,
    ``data/contours/pear.contour.json``, ``scenarios/pear_centred.toml``), that file's path; else unchanged
    (names such as ``pear`` or ``teddy`` and missing files are left to the command)."""
    s = os.fspath(arg)
    p = Path(s)
    if not s or p.is_absolute() or p.exists() or p.parts[0] not in FOLDERS:
        return s
    try:
        cand = root() / p
    except ResourceError:
        return s
    return str(cand) if cand.exists() else s


def _main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m cell.core.resources",
                                 description="Print where the shipped data/, configs/ and scenarios/ folders (or the "
                                             "files REL) are, or copy the folders into a folder to edit.")
    ap.add_argument("rel", nargs="*", metavar="REL",
                    help="shipped files or folders by their repository path (e.g. data/contours/pear.contour.json): "
                         "print their paths, one a line")
    ap.add_argument("--copy", metavar="DIR", default=None,
                    help="copy data/, configs/ and scenarios/ into DIR (created; existing files are kept)")
    args = ap.parse_args(argv)
    try:
        base = root()
        paths = [path(r) for r in args.rel]
    except ResourceError as exc:
        sys.stderr.write(f"error: {exc}\n")
        return 2
    if args.rel and args.copy is None:
        print("\n".join(map(str, paths)))
        return 0
    if args.copy is None:
        for f in FOLDERS:
            print(f"{f}: {base / f}")
        return 0
    dest = Path(args.copy)
    if dest.exists() and not dest.is_dir():
        sys.stderr.write(f"error: --copy {args.copy}: is a file, not a folder\n")
        return 2
    try:
        for f in FOLDERS:
            shutil.copytree(base / f, dest / f, dirs_exist_ok=True,
                            ignore=shutil.ignore_patterns("__pycache__", "*.pyc"),
                            copy_function=lambda s, d: None if os.path.exists(d) else shutil.copy2(s, d))
            print(f"{f}: {dest / f}")
    except OSError as exc:
        sys.stderr.write(f"error: cannot copy into {args.copy}: {exc}\n")
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(_main())
