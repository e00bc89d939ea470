"""TUM RGB-D benchmark sequences (https://cvg.cit.tum.de/data/datasets/rgbd-dataset/file_formats).

::

    rgbd_dataset_freiburg1_xyz/
      rgb.txt     "timestamp filename" per line, "#" starts a comment; rgb/<timestamp>.png 8-bit colour
      depth.txt   the same for depth/<timestamp>.png, 16-bit, 5000 units per metre, 0 = no reading

Colour and depth are captured unsynchronised; they are paired as the benchmark's
``associate.py`` does: every pair closer than 0.02 s is a candidate, the closest candidates are
taken first, and no colour or depth image is used twice. The depth images are registered to the
colour images by the Kinect driver, so they share the colour camera's intrinsics.
"""

from __future__ import annotations

import logging
import pathlib
import re

import numpy as np

from obik_vision.camera import CameraIntrinsics, IndexedSource, RGBDFrame
from obik_vision.errors import InputError
from obik_vision.io.intrinsics import read_intrinsics
from obik_vision.sources.common import (
    FrameGap,
    associate,
    check_colour_size,
    depth_to_metres,
    find_gaps,
    log_gaps,
    read_colour,
    read_depth_png,
    register_depth,
    relative_times,
    require_folder,
)

log = logging.getLogger(__name__)

TUM_DEPTH_SCALE = 5000.0  # units per metre in the benchmark's depth PNGs
MAX_DIFFERENCE_S = 0.02  # associate.py's default pairing tolerance
_SIZE = (640, 480)

# The benchmark's published colour intrinsics (Kinect, 640x480). freiburg1 and freiburg2 images
# also carry lens distortion, which these sources do not remove.
TUM_CAMERAS = {
    "freiburg1": CameraIntrinsics(*_SIZE, 517.3, 516.5, 318.6, 255.3),
    "freiburg2": CameraIntrinsics(*_SIZE, 520.9, 521.0, 325.1, 249.7),
    "freiburg3": CameraIntrinsics(*_SIZE, 535.4, 539.2, 320.1, 247.6),
}
TUM_DEFAULT_CAMERA = CameraIntrinsics(*_SIZE, 525.0, 525.0, 319.5, 239.5)  # the benchmark's generic default
_DISTORTED = {"freiburg1", "freiburg2"}


def read_tum_list(path: pathlib.Path) -> tuple[np.ndarray, list[str]]:
    """A TUM list file.

    Parameters
    ----------
    path : pathlib.Path
        ``rgb.txt`` or ``depth.txt``: ``timestamp filename`` per line, ``#`` comments, blank lines.

    Returns
    -------
    (N,) float64 timestamps, seconds (the benchmark's clock), and the N file names as written.
    """
    if not path.is_file():
        raise InputError(f"{path}: not found (a TUM RGB-D folder has rgb.txt and depth.txt)")
    times, names = [], []
    for number, line in enumerate(path.read_text(errors="replace").splitlines(), start=1):
        text = line.split("#", 1)[0].strip()
        if not text:
            continue
        parts = text.replace(",", " ").split()
        try:
            times.append(float(parts[0]))
            names.append(parts[1])
        except (IndexError, ValueError) as exc:
            raise InputError(f"{path}: line {number}: expected 'timestamp filename', got {line.strip()!r}") from exc
    return np.asarray(times, dtype=np.float64), names


def default_tum_intrinsics(folder: pathlib.Path) -> CameraIntrinsics:
    """The benchmark's camera for a sequence folder named ``..._freiburgN_...``, else its generic default."""
    match = re.search(r"freiburg([123])", folder.resolve().name.lower())
    if match is None:
        log.warning(
            "%s: no freiburg1/2/3 in the folder name and no intrinsics given: using the benchmark's generic "
            "default camera (fx=fy=525, cx=319.5, cy=239.5); pass the camera's intrinsics for metric accuracy",
            folder,
        )
        return TUM_DEFAULT_CAMERA
    camera = f"freiburg{match.group(1)}"
    if camera in _DISTORTED:
        log.info("%s: %s images carry lens distortion, which is not removed", folder, camera)
    return TUM_CAMERAS[camera]


class TUMSource(IndexedSource):
    """A TUM RGB-D benchmark sequence as a :class:`~obik_vision.camera.FrameSource`.

    Parameters
    ----------
    folder : str or pathlib.Path
        The sequence folder, with ``rgb.txt`` and ``depth.txt``.
    intrinsics : str or pathlib.Path, optional
        An Open3D-layout intrinsic json; default: the benchmark's camera for the sequence
        (``freiburg1/2/3`` from the folder name), else its generic default (with a warning).

    Attributes
    ----------
    frame_count : int
        Colour and depth pairs (colour images without a depth within 0.02 s are left out).
    times : (frame_count,) float64
        Each pair's colour timestamp, seconds from the first pair.
    colour_files, depth_files : list of pathlib.Path
        The pairs' images.
    dropped_frames : tuple of FrameGap
        Gaps longer than 1.5 colour frame periods (the median colour interval) between pairs.

    Raises
    ------
    InputError
        A missing folder or list, malformed lines, listed files that do not exist, no pairs.
    """

    depth_units_per_m = TUM_DEPTH_SCALE

    def __init__(self, folder: pathlib.Path | str, intrinsics: pathlib.Path | str | None = None) -> None:
        self.folder = pathlib.Path(folder)
        require_folder(self.folder, "a TUM RGB-D sequence with rgb.txt and depth.txt")
        colour_times, colour_names = read_tum_list(self.folder / "rgb.txt")
        depth_times, depth_names = read_tum_list(self.folder / "depth.txt")
        pairs = associate(colour_times, depth_times, MAX_DIFFERENCE_S)
        if not pairs:
            raise InputError(self._no_pairs_message(colour_times, depth_times))
        self.colour_files = [self.folder / colour_names[i] for i, _ in pairs]
        self.depth_files = [self.folder / depth_names[j] for _, j in pairs]
        self._check_files_exist()
        self.frame_count = len(pairs)
        self.times = relative_times(colour_times[[i for i, _ in pairs]], str(self.folder / "rgb.txt"))
        self._intrinsics = (
            default_tum_intrinsics(self.folder)
            if intrinsics is None
            else read_intrinsics(pathlib.Path(intrinsics), hint=" (intrinsics for the TUM sequence)")
        )
        period = float(np.median(np.diff(np.sort(colour_times)))) if colour_times.size > 1 else float("nan")
        self.dropped_frames: tuple[FrameGap, ...] = find_gaps(self.times, period)
        log_gaps(str(self.folder), self.dropped_frames, period)
        self.real_timestamps = True

    def _no_pairs_message(self, colour_times: np.ndarray, depth_times: np.ndarray) -> str:
        def span(t: np.ndarray) -> str:
            return f"{t.size} stamps" + (f", {t.min():.3f}..{t.max():.3f} s" if t.size else "")

        return (
            f"{self.folder}: no colour and depth images within {MAX_DIFFERENCE_S} s of each other "
            f"(rgb.txt: {span(colour_times)}; depth.txt: {span(depth_times)})"
        )

    def _check_files_exist(self) -> None:
        missing = [p for p in (*self.colour_files, *self.depth_files) if not p.is_file()]
        if missing:
            shown = ", ".join(str(p.relative_to(self.folder)) for p in missing[:3])
            more = f" and {len(missing) - 3} more" if len(missing) > 3 else ""
            raise InputError(f"{self.folder}: rgb.txt/depth.txt name files that do not exist: {shown}{more}")

    def _read(self, k: int) -> RGBDFrame:
        """Pair ``k`` (0-based) as a frame."""
        rgb = read_colour(self.colour_files[k])
        check_colour_size(rgb, self._intrinsics.image_size, str(self.colour_files[k]))
        # The benchmark's depth is registered to colour by the Kinect driver.
        raw = register_depth(read_depth_png(self.depth_files[k]), rgb.shape[:2], True, str(self.depth_files[k]))
        return RGBDFrame(k, float(self.times[k]), rgb, depth_to_metres(raw, TUM_DEPTH_SCALE), self._intrinsics)
