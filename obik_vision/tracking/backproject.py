"""Depth at tracked pixels, sampled robustly, and back-projection to the camera frame.

A corner on a link's silhouette often lies on a depth edge: half its neighbourhood is the link,
half the background behind it. Its depth is then neither, and one such point ruins a rigidity
test. So a pixel's depth is taken only where its neighbourhood is one surface: a plane fitted to
the valid depths of the window around it must explain them within a tolerance that grows with
distance (the camera's depth noise does); the depth itself is the bilinear interpolation of the
four nearest pixels at the sub-pixel position, which must all be valid.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from obik_vision.camera import CameraIntrinsics
from obik_vision.tracking.kernels import near_surface_depths, sample_depth_windows


@dataclass(frozen=True)
class DepthSampling:
    """Settings of the robust depth sampling.

    Attributes
    ----------
    radius_px : int
        Half-size of the window checked for depth edges.
    edge_tol_m : float
        Largest peak-to-peak deviation from the window's plane at 1 m (half each side); scaled
        by depth^2 (the depth error of a stereo or ToF camera grows with the square of
        distance), never below ``min_tol_m``.
    min_tol_m : float
    min_valid_fraction : float
        Fewest valid depths in the window.
    fit_depth : bool
        Take the depth from the window's fitted plane at the sub-pixel position, which averages
        a noisy camera's depth over the window, instead of bilinear interpolation of the four
        nearest pixels (exact for an ideal camera).
    """

    radius_px: int = 2
    edge_tol_m: float = 0.01
    min_tol_m: float = 0.004
    min_valid_fraction: float = 0.6
    fit_depth: bool = False
    near_surface: bool = True
    near_radius_px: int = 4
    near_min_fraction: float = 0.15
    near_gap_m: float = 0.02
    near_side_slack_px: float = 0.5


def sample_depth(depth_m: np.ndarray, pixels: np.ndarray, settings: DepthSampling = DepthSampling()) -> np.ndarray:
    """Depth at sub-pixel positions, NaN where missing or on a depth edge.

    Parameters
    ----------
    depth_m : (H, W) float32, metres, NaN where no reading
    pixels : (K, 2) float, pixels (u, v)
    settings : DepthSampling

    Returns
    -------
    (K,) float64 depth in metres; NaN where rejected.
    """
    pixels = np.ascontiguousarray(np.asarray(pixels, float).reshape(-1, 2))
    out = np.empty(len(pixels))
    if len(pixels):
        s = settings
        sample_depth_windows(
            depth_m, pixels, s.radius_px, s.edge_tol_m, s.min_tol_m, s.min_valid_fraction, s.fit_depth, out
        )
        missing = np.flatnonzero(np.isnan(out))
        if s.near_surface and len(missing):
            near = np.empty(len(missing))
            near_surface_depths(
                depth_m,
                pixels[missing],
                s.near_radius_px,
                s.edge_tol_m,
                s.min_tol_m,
                s.near_min_fraction,
                s.near_gap_m,
                s.near_side_slack_px,
                near,
            )
            out[missing] = near
    return out


def backproject_pixels(
    intrinsics: CameraIntrinsics, depth_m: np.ndarray, pixels: np.ndarray, settings: DepthSampling = DepthSampling()
) -> np.ndarray:
    """(K, 3) camera-frame points of ``pixels`` (K, 2), metres; NaN rows where depth was rejected."""
    z = sample_depth(depth_m, pixels, settings)
    return intrinsics.backproject(np.asarray(pixels, float).reshape(-1, 2), z)
