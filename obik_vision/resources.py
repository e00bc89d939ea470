"""obik-vision's own files, shipped inside the package: the mechanisms (MJCF and their textures),
the pipelines and the camera models.

They live in ``obik_vision/data/`` and are found through :mod:`importlib.resources`, so that an
installed tool (``pip install .``, not only an editable checkout) finds them from any folder:

- :data:`SCENES_DIR`: ``scenes/*.xml`` (``--scene NAME``) and ``scenes/textures/``;
- :data:`PIPELINES_DIR`: ``pipelines/*.toml`` (``obik-run NAME``);
- :data:`CALIB_DIR`: ``calib/*.json``, depth noise models (``--depth-noise d435``).

A file the user names is a path first: a file that exists is used as given. Only a name that
is not an existing file is looked up among the shipped files, as a bare name (``d435``,
``d435.json``) or in its folder's spelling (``calib/d435.json``, as the docs write it), so
that the same command line works from a clone's root and from any other folder.
"""

from __future__ import annotations

import importlib.resources
import pathlib

from obik_vision.errors import InputError


def _data_dir() -> pathlib.Path:
    """The package's data folder as a real folder: MuJoCo opens the MJCF includes and textures
    by file name, so the package must be installed as files (pip does), not run from a zip."""
    root = importlib.resources.files("obik_vision") / "data"
    if not isinstance(root, pathlib.Path) or not root.is_dir():
        raise RuntimeError(f"obik-vision's data folder is not on disk ({root}): install the package unzipped")
    return root


DATA_DIR = _data_dir()
SCENES_DIR = DATA_DIR / "scenes"
PIPELINES_DIR = DATA_DIR / "pipelines"
CALIB_DIR = DATA_DIR / "calib"
TEXTURES_DIR = SCENES_DIR / "textures"

# the shipped kinds of file a user may name: their folder and the suffix their names take
KINDS = {"calib": (CALIB_DIR, ".json"), "pipelines": (PIPELINES_DIR, ".toml")}


def shipped_names(kind: str) -> list[str]:
    """The names (file stems) of the shipped files of ``kind`` (``"calib"`` or ``"pipelines"``)."""
    folder, suffix = KINDS[kind]
    return sorted(p.stem for p in folder.glob(f"*{suffix}"))


def shipped(kind: str, text: str) -> pathlib.Path | None:
    """The shipped file of ``kind`` that ``text`` names (``d435``, ``d435.json`` or
    ``calib/d435.json``), or None when it names none."""
    folder, suffix = KINDS[kind]
    parts = pathlib.PurePath(text).parts
    if not parts or len(parts) > 2 or (len(parts) == 2 and parts[0] != kind):
        return None
    name = parts[-1].removesuffix(suffix)
    return folder / f"{name}{suffix}" if name in shipped_names(kind) else None


def user_file(kind: str, text: str) -> pathlib.Path:
    """The file a user named on a command line: the path itself where it is a file, else the
    shipped file of ``kind`` it names (a folder ``paper-2r`` beside the user does not hide the
    pipeline), else the path where it exists (its reader says what is wrong with it); none of
    them is one line naming the shipped files."""
    path = pathlib.Path(text).expanduser()
    found = None if path.is_file() else shipped(kind, text)
    if found is not None:
        return found
    if path.exists():
        return path
    raise InputError(f"{text}: not found, and not one of obik-vision's {kind} ({', '.join(shipped_names(kind))})")
