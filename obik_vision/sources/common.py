"""What the real-camera sources share: depth conversion, registration checks, timing, file pairing.

Conventions are converted here once, at the boundary: raw depth units to metres (0 becomes NaN)
and OpenCV's BGR to RGB.
"""

from __future__ import annotations

import logging
import pathlib
from dataclasses import dataclass

import cv2
import numpy as np
import numpy.typing as npt

from obik_vision.errors import InputError

log = logging.getLogger(__name__)

DROP_FACTOR = 1.5  # a gap longer than this many frame periods means frames were dropped


@dataclass(frozen=True)
class FrameGap:
    """Frames missing between two consecutive frames of a stream.

    Attributes
    ----------
    before : int
        Index of the frame after the gap (the gap lies between frames ``before - 1`` and ``before``).
    gap_s : float
        Time between the two frames, seconds.
    missing : int
        Estimated number of frames lost in the gap (at least 1).
    """

    before: int
    gap_s: float
    missing: int


def find_gaps(times_s: npt.ArrayLike, period_s: float) -> tuple[FrameGap, ...]:
    """Gaps longer than ``DROP_FACTOR`` frame periods in a stream's timestamps.

    Parameters
    ----------
    times_s : (T,) float, seconds, in capture order
    period_s : float
        The stream's nominal frame period, seconds.

    Returns
    -------
    tuple of FrameGap, in time order; empty for a stream without gaps or without a known period.
    """
    t = np.asarray(times_s, dtype=np.float64)
    if t.size < 2 or not (np.isfinite(period_s) and period_s > 0):
        return ()
    dt = np.diff(t)
    where = np.flatnonzero(dt > DROP_FACTOR * period_s)
    return tuple(FrameGap(int(k + 1), float(dt[k]), max(1, round(dt[k] / period_s) - 1)) for k in where)


def log_gaps(what: str, gaps: tuple[FrameGap, ...], period_s: float) -> None:
    """One info line per gap, and a summary, on this module's logger."""
    for gap in gaps:
        log.info(
            "%s: about %d frame(s) dropped before frame %d (%.1f ms gap, period %.1f ms)",
            what,
            gap.missing,
            gap.before,
            1e3 * gap.gap_s,
            1e3 * period_s,
        )
    if len(gaps) > 1:
        log.info("%s: %d gaps, about %d frames dropped in all", what, len(gaps), sum(g.missing for g in gaps))


def relative_times(times_s: npt.ArrayLike, what: str) -> np.ndarray:
    """(T,) float64 seconds from the first frame; the stamps must not go backwards.

    Parameters
    ----------
    times_s : (T,) float, seconds on any clock
    what : str
        The source, for the message.
    """
    t = np.asarray(times_s, dtype=np.float64)
    if t.size == 0:
        return t
    if not np.isfinite(t).all():
        raise InputError(f"{what}: timestamps that are not finite numbers")
    if (np.diff(t) < 0).any():
        k = int(np.flatnonzero(np.diff(t) < 0)[0])
        raise InputError(f"{what}: timestamps go backwards at frame {k + 1} ({t[k]:.6f} s then {t[k + 1]:.6f} s)")
    return t - t[0]


def associate(colour_times: np.ndarray, depth_times: np.ndarray, max_difference: float) -> list[tuple[int, int]]:
    """Pair colour and depth timestamps as the TUM RGB-D benchmark's ``associate.py`` does.

    Parameters
    ----------
    colour_times : (N,) float, seconds
    depth_times : (M,) float, seconds
    max_difference : float
        Pairs must be closer than this, seconds.

    Returns
    -------
    list of (colour index, depth index), in colour-time order: the closest candidate pairs
    taken first, each image at most once.
    """
    order = np.argsort(depth_times, kind="stable")
    sorted_depth = depth_times[order]
    candidates = []
    for i, t in enumerate(colour_times):
        lo = np.searchsorted(sorted_depth, t - max_difference, side="left")
        hi = np.searchsorted(sorted_depth, t + max_difference, side="right")
        for j in order[lo:hi]:
            diff = abs(t - depth_times[j])
            if diff < max_difference:
                candidates.append((diff, i, int(j)))
    candidates.sort()
    used_c, used_d, pairs = set(), set(), []
    for _, i, j in candidates:
        if i not in used_c and j not in used_d:
            used_c.add(i)
            used_d.add(j)
            pairs.append((i, j))
    pairs.sort(key=lambda p: (colour_times[p[0]], p[0]))
    return pairs


def depth_to_metres(raw: np.ndarray, units_per_m: float) -> np.ndarray:
    """Raw integer depth to metres.

    Parameters
    ----------
    raw : (H, W) uint16, ``units_per_m`` units per metre along the optical axis, 0 = no reading
    units_per_m : float
        Depth units per metre (1000 for RealSense Z16 at 1 mm, 5000 for TUM).

    Returns
    -------
    (H, W) float32 metres, NaN where there is no reading.
    """
    # The one conversion of stored depth to the package's convention: metres, NaN for no reading.
    depth_m = raw.astype(np.float32) / np.float32(units_per_m)
    depth_m[raw == 0] = np.nan
    return depth_m


def register_depth(raw: np.ndarray, colour_hw: tuple[int, int], aligned: bool, what: str) -> np.ndarray:
    """Depth of the colour image's size.

    Parameters
    ----------
    raw : (h, w) uint16 depth image, any units
    colour_hw : (H, W) size of the colour image
    aligned : bool
        The source says depth is registered to colour (same viewpoint and field of view), so a
        depth image of another size is the same view at another resolution.
    what : str
        The file or frame, for the message.

    Returns
    -------
    (H, W) uint16: ``raw`` itself when sizes match, else resampled by nearest neighbour (pixel
    centres kept, no mixing of depths across edges, 0 stays "no reading").
    """
    if raw.shape == tuple(colour_hw):
        return raw
    h, w = colour_hw
    if not aligned:
        raise InputError(
            f"{what}: depth is {raw.shape[1]}x{raw.shape[0]} but colour is {w}x{h}, and nothing registers depth "
            "to colour (record with depth aligned to colour)"
        )
    log.debug("%s: depth %dx%d resampled to the colour size %dx%d", what, raw.shape[1], raw.shape[0], w, h)
    return cv2.resize(raw, (w, h), interpolation=cv2.INTER_NEAREST_EXACT)


def read_colour(path: pathlib.Path) -> np.ndarray:
    """(H, W, 3) uint8 RGB image from an 8-bit colour file (PNG, JPEG)."""
    bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if bgr is None:
        raise InputError(f"{path}: missing or not a readable image")
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)  # OpenCV reads BGR; the package is RGB


def read_depth_png(path: pathlib.Path) -> np.ndarray:
    """(H, W) uint16 raw depth from a 16-bit single-channel PNG."""
    depth = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if depth is None:
        raise InputError(f"{path}: missing or not a readable image")
    if depth.ndim != 2 or depth.dtype != np.uint16:
        raise InputError(
            f"{path}: expected a 16-bit single-channel depth image, got shape {depth.shape} of {depth.dtype}"
        )
    return depth


def check_colour_size(rgb: np.ndarray, intrinsics_hw: tuple[int, int], what: str) -> None:
    """Raise unless an (H, W, 3) colour image has the intrinsics' size."""
    if rgb.shape[:2] != tuple(intrinsics_hw):
        h, w = intrinsics_hw
        raise InputError(f"{what}: image is {rgb.shape[1]}x{rgb.shape[0]}, the intrinsics are for {w}x{h}")


def require_folder(folder: pathlib.Path, what: str) -> None:
    """Raise unless ``folder`` is an existing folder."""
    if not folder.exists():
        raise InputError(f"{folder}: no such folder ({what})")
    if not folder.is_dir():
        raise InputError(f"{folder}: not a folder ({what})")
