"""Folders written by Open3D's RealSense tools.

::

    folder/
      camera_intrinsic.json  Open3D's layout (width, height, column-major intrinsic_matrix); written by
                             Open3D's realsense_recorder.py. RSBagReader.save_frames writes the same as
                             intrinsic.json, with depth_scale (units per metre) and fps added.
      color/000000.jpg       8-bit colour (.jpg or .png)
      depth/000000.png       16-bit depth, aligned to colour, depth_scale units per metre (default 1000)

Both tools align depth to colour before writing. The folder has no timestamps: frames are
spaced at the json's ``fps`` if it has one, else 30 Hz, and a note is logged.
"""

from __future__ import annotations

import logging
import math
import pathlib

import numpy as np

from obik_vision.camera import IndexedSource, RGBDFrame
from obik_vision.errors import InputError
from obik_vision.io.common import read_json
from obik_vision.io.intrinsics import read_intrinsics
from obik_vision.sources.common import (
    FrameGap,
    check_colour_size,
    depth_to_metres,
    read_colour,
    read_depth_png,
    register_depth,
    require_folder,
)

log = logging.getLogger(__name__)

DEFAULT_DEPTH_SCALE = 1000.0  # units per metre: RealSense Z16 at its default 1 mm
DEFAULT_FPS = 30.0
INTRINSIC_NAMES = ("camera_intrinsic.json", "intrinsic.json")  # realsense_recorder.py, RSBagReader.save_frames
_COLOUR_SUFFIXES = (".jpg", ".jpeg", ".png")


def _sort_key(path: pathlib.Path) -> tuple[int, int | str]:
    """Numeric file names in numeric order (000009 before 000010 at any width), others by name."""
    return (0, int(path.stem)) if path.stem.isdigit() else (1, path.stem)


def _images(folder: pathlib.Path, suffixes: tuple[str, ...]) -> dict[str, pathlib.Path]:
    """Stem -> file of the images with one of ``suffixes`` in ``folder``."""
    files = sorted((p for p in folder.iterdir() if p.suffix.lower() in suffixes), key=_sort_key)
    return {p.stem: p for p in files}


def _pair_images(folder: pathlib.Path) -> list[tuple[pathlib.Path, pathlib.Path]]:
    """(colour, depth) files with the same name, in frame order; every image must have its partner."""
    for sub in ("color", "depth"):
        require_folder(folder / sub, "an Open3D recorder folder has color/ and depth/")
    colour = _images(folder / "color", _COLOUR_SUFFIXES)
    depth = _images(folder / "depth", (".png",))
    unpaired = sorted(set(colour) ^ set(depth))
    if unpaired:
        shown = ", ".join(unpaired[:3]) + (f" and {len(unpaired) - 3} more" if len(unpaired) > 3 else "")
        raise InputError(f"{folder}: colour and depth images do not pair up: no partner for {shown}")
    if not colour:
        raise InputError(f"{folder}: no images in color/ and depth/")
    return [(colour[stem], depth[stem]) for stem in sorted(colour, key=lambda s: _sort_key(pathlib.Path(s)))]


def _positive(doc: dict, key: str, default: float, path: pathlib.Path) -> tuple[float, bool]:
    """``doc[key]`` as a positive float and True, or ``default`` and False when absent."""
    if key not in doc:
        return default, False
    try:
        value = float(doc[key])
    except (TypeError, ValueError) as exc:
        raise InputError(f"{path}: {key} must be a number, got {doc[key]!r}") from exc
    if not (math.isfinite(value) and value > 0):
        raise InputError(f"{path}: {key} must be positive, got {value}")
    return value, True


class Open3DRecorderFolder(IndexedSource):
    """A folder of Open3D's RealSense recorder as a :class:`~obik_vision.camera.FrameSource`.

    Parameters
    ----------
    folder : str or pathlib.Path
        With ``color/``, ``depth/`` and ``camera_intrinsic.json`` (or ``intrinsic.json``).

    Attributes
    ----------
    frame_count : int
    times : (frame_count,) float64
        ``k / fps`` seconds: the folder carries no real timestamps.
    fps : float
        From the json, else 30 Hz.
    depth_units_per_m : float
        From the json's ``depth_scale``, else 1000.
    dropped_frames : tuple of FrameGap
        Always empty: without timestamps no gap can be seen.
    real_timestamps : bool
        False: ``times`` are assumed, not recorded.

    Raises
    ------
    InputError
        A missing folder or json, images without a partner, malformed json values.
    """

    def __init__(self, folder: pathlib.Path | str) -> None:
        self.folder = pathlib.Path(folder)
        require_folder(self.folder, "an Open3D recorder folder with color/, depth/ and camera_intrinsic.json")
        json_path = next((self.folder / n for n in INTRINSIC_NAMES if (self.folder / n).is_file()), None)
        if json_path is None:
            raise InputError(f"{self.folder}: no {' or '.join(INTRINSIC_NAMES)} (the colour camera's intrinsics)")
        self._intrinsics = read_intrinsics(json_path)
        doc = read_json(json_path)
        self.depth_units_per_m, _ = _positive(doc, "depth_scale", DEFAULT_DEPTH_SCALE, json_path)
        self.fps, has_fps = _positive(doc, "fps", DEFAULT_FPS, json_path)
        self.files = _pair_images(self.folder)
        self.frame_count = len(self.files)
        self.times = np.arange(self.frame_count, dtype=np.float64) / self.fps
        self.dropped_frames: tuple[FrameGap, ...] = ()
        self.real_timestamps = False
        log.info(
            "%s: the folder has no timestamps: frames are taken %.1f ms apart (%s %.6g Hz)",
            self.folder,
            1e3 / self.fps,
            "its" if has_fps else "an assumed",
            self.fps,
        )

    def _read(self, k: int) -> RGBDFrame:
        """Frame ``k`` (0-based, in file-name order)."""
        colour_path, depth_path = self.files[k]
        rgb = read_colour(colour_path)
        check_colour_size(rgb, self._intrinsics.image_size, str(colour_path))
        # Open3D's recorders align depth to colour before writing.
        raw = register_depth(read_depth_png(depth_path), rgb.shape[:2], True, str(depth_path))
        return RGBDFrame(k, float(self.times[k]), rgb, depth_to_metres(raw, self.depth_units_per_m), self._intrinsics)
