"""Keypoint noise measured on a static scene: the paper's suggestion, made a stage.

Every track of a static scene scatters by the camera's noise alone. Per track: the standard
deviation of its position along x, y and z over the frames it was seen, and its mean depth.
Lateral noise is about constant; depth noise of stereo and time-of-flight cameras grows with the
square of distance, so ``sigma_z = c z^2`` is fitted (median of sigma_z / z^2, robust to the few
tracks that slip). Tracks that move far more than the rest (a scene not quite still) are left
out and counted.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from obik_vision.errors import InputError
from obik_vision.tracks import Tracks

MIN_FRAMES = 10
MIN_TRACKS = 10
OUTLIER_FACTOR = 5.0
MAX_MOVING_FRACTION = 0.2
# Every depth camera scatters a still point by far more than a micrometre; tracks that scatter less
# are not a camera's noise (a noise-free simulated camera, or a recording with repeated frames).
MIN_SIGMA_M = 1e-6


@dataclass(frozen=True)
class NoiseCalibration:
    """Measured keypoint noise.

    Attributes
    ----------
    sigma_m : float, per-axis RMS noise at the median depth (what identification takes)
    sigma_axes_m : (3,) float, median per-track std along x, y, z
    depth_coefficient_per_m : float, c in sigma_z = c z^2
    median_depth_m : float
    tracks, frames, outliers : int
    """

    sigma_m: float
    sigma_axes_m: np.ndarray
    depth_coefficient_per_m: float
    median_depth_m: float
    tracks: int
    frames: int
    outliers: int

    def as_dict(self) -> dict:
        return {
            "sigma_m": self.sigma_m,
            "sigma_axes_m": [float(v) for v in self.sigma_axes_m],
            "depth_coefficient_per_m": self.depth_coefficient_per_m,
            "median_depth_m": self.median_depth_m,
            "tracks": self.tracks,
            "frames": self.frames,
            "outliers": self.outliers,
        }


def calibrate_noise(tracks: Tracks) -> NoiseCalibration:
    """Noise of the tracks of a static scene.

    Raises
    ------
    InputError
        Fewer than 10 tracks seen in 10 frames or more; tracks that do not scatter at all (no
        camera noise to measure); more than a fifth of them moving.
    """
    long = np.flatnonzero(tracks.visible.sum(axis=1) >= MIN_FRAMES)
    if len(long) < MIN_TRACKS:
        raise InputError(
            f"only {len(long)} tracks are seen in {MIN_FRAMES} frames or more: record a longer, textured static scene"
        )
    p = tracks.positions[long]
    std = np.nanstd(p, axis=1, ddof=1)  # (n, 3)
    z = np.nanmean(p[..., 2], axis=1)
    total = np.linalg.norm(std, axis=1)
    keep = total <= OUTLIER_FACTOR * max(float(np.median(total)), MIN_SIGMA_M)
    if keep.sum() < MIN_TRACKS or (~keep).mean() > MAX_MOVING_FRACTION:
        raise InputError(
            f"the scene is not static: {int((~keep).sum())} of {len(keep)} tracks move far more than the rest; "
            "calibrate on a recording where nothing moves"
        )
    if np.median(total[keep]) < MIN_SIGMA_M:
        moving = (
            f" (and {int((~keep).sum())} of {len(keep)} tracks move: the scene is not still)" if (~keep).any() else ""
        )
        raise InputError(
            f"the still tracks do not scatter (median {np.median(total[keep]):.2g} m): "
            f"no camera noise to measure{moving}; "
            "calibrate on a real camera's recording of a still scene (a simulated camera needs its depth noise)"
        )
    std, z = std[keep], z[keep]
    c = float(np.median(std[:, 2] / z**2))
    z_med = float(np.median(z))
    lateral = np.median(std[:, :2], axis=0)
    sigma_axes = np.array([lateral[0], lateral[1], np.median(std[:, 2])])
    sigma = float(np.sqrt((lateral[0] ** 2 + lateral[1] ** 2 + (c * z_med**2) ** 2) / 3))
    return NoiseCalibration(sigma, sigma_axes, c, z_med, int(keep.sum()), tracks.n_frames, int((~keep).sum()))
