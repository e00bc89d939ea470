"""One entry point for every source: ``open_source("recording.bag")``, a folder, or ``"realsense"``."""

from __future__ import annotations

import pathlib
from collections.abc import Callable

from obik_vision.camera import FrameSource
from obik_vision.errors import InputError
from obik_vision.io.frames import FramesFolder
from obik_vision.sources.o3d_recorder import INTRINSIC_NAMES, Open3DRecorderFolder
from obik_vision.sources.realsense import RealSenseSource, RSBagSource
from obik_vision.sources.rosbag import MAGIC
from obik_vision.sources.tum import TUMSource

SOURCE_KINDS = ("bag", "tum", "o3d-recorder", "frames", "realsense")

LOOKED_FOR = (
    "a .bag file (RealSense recording)",
    "a folder with rgb.txt and depth.txt (TUM RGB-D)",
    f"a folder with color/, depth/ and {' or '.join(INTRINSIC_NAMES)} (Open3D recorder)",
    "a folder with meta.json (obik frames/)",
    "'realsense' or 'realsense:SERIAL' (a live camera)",
)


def _live(spec: str) -> RealSenseSource:
    """``realsense`` or ``realsense:SERIAL``."""
    name, _, serial = spec.partition(":")
    if name != "realsense":
        raise InputError(f"{spec}: a live camera is 'realsense' or 'realsense:SERIAL'")
    return RealSenseSource(serial=serial or None)


_OPENERS: dict[str, Callable[[str], FrameSource]] = {
    "bag": RSBagSource,
    "tum": TUMSource,
    "o3d-recorder": Open3DRecorderFolder,
    "frames": FramesFolder,
    "realsense": _live,
}


def _is_bag(path: pathlib.Path) -> bool:
    if path.suffix.lower() == ".bag":
        return True
    try:
        with path.open("rb") as fh:
            return fh.read(len(MAGIC)) == MAGIC
    except OSError:
        return False


def detect_kind(spec: str) -> str:
    """The kind of source ``spec`` names, one of :data:`SOURCE_KINDS`, from what is there.

    ``realsense`` and ``realsense:SERIAL`` are the live camera (write ``./realsense`` for a
    folder of that name). A folder with ``meta.json`` is an obik recording even where it also
    looks like another kind.
    """
    if spec == "realsense" or spec.startswith("realsense:"):
        return "realsense"
    path = pathlib.Path(spec)
    if not path.exists():
        raise InputError(f"{path}: no such file or folder (looked for {'; '.join(LOOKED_FOR)})")
    if path.is_file():
        if _is_bag(path):
            return "bag"
    elif (path / "meta.json").is_file():
        return "frames"
    elif (path / "rgb.txt").is_file() and (path / "depth.txt").is_file():
        return "tum"
    elif (path / "color").is_dir() and (path / "depth").is_dir() and any((path / n).is_file() for n in INTRINSIC_NAMES):
        return "o3d-recorder"
    what = "file" if path.is_file() else "folder"
    raise InputError(f"{path}: not a {what} of any known frame source; looked for {'; '.join(LOOKED_FOR)}")


def open_source(spec: str, kind: str | None = None) -> FrameSource:
    """Open a recording or a camera as a :class:`~obik_vision.camera.FrameSource`.

    Parameters
    ----------
    spec : str
        A ``.bag`` file, a TUM RGB-D folder, an Open3D recorder folder, an obik ``frames/``
        folder, ``realsense`` or ``realsense:SERIAL``.
    kind : str, optional
        One of :data:`SOURCE_KINDS` to say what ``spec`` is instead of detecting it.

    Returns
    -------
    FrameSource
        :class:`RSBagSource`, :class:`TUMSource`, :class:`Open3DRecorderFolder`,
        :class:`~obik_vision.io.frames.FramesFolder` or :class:`RealSenseSource`.

    Raises
    ------
    InputError
        An unknown kind, a path that is none of these (the message lists what was looked for),
        or whatever the source itself finds wrong.
    """
    if kind is None:
        kind = detect_kind(str(spec))
    elif kind not in _OPENERS:
        raise InputError(f"unknown source kind {kind!r} (one of {', '.join(SOURCE_KINDS)})")
    return _OPENERS[kind](str(spec))
