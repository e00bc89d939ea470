"""Depth noise of real cameras, for the simulated one: results in simulation predict a sensor's.

The model for active stereo (Intel RealSense D4xx, after Intel's depth-accuracy white paper):

- RMS depth error growing with the square of distance, ``sigma_z = subpixel * z^2 / (f * B)``
  (``subpixel`` the disparity error in pixels, ``f`` the depth camera's focal length in pixels,
  ``B`` the baseline); spatially correlated over the stereo matcher's window, so it is a smooth
  field (white noise blurred over ``correlation_px``, rescaled to unit variance) and survives
  sub-pixel sampling as a real camera's does;
- quantisation to the depth unit (1 mm on a D435);
- holes: no reading within ``edge_hole_px`` of a depth edge (occluded from one of the stereo
  pair, or flying pixels) and, with probability ``dark_hole_prob``, on dark surfaces (no
  texture for the matcher and little IR return).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import cv2
import numpy as np


@dataclass(frozen=True)
class DepthNoiseModel:
    """Parameters of the D4xx-like depth noise (see the module docstring).

    Attributes
    ----------
    name : str
    subpixel : float, disparity RMS error, pixels
    baseline_m : float
    focal_px : float, of the depth camera
    depth_unit_m : float, quantisation step (0 for none)
    correlation_px : float, std of the Gaussian that correlates the noise field
    edge_jump_m : float, a depth step larger than this between neighbours is an edge
    edge_hole_px : int, pixels lost on each side of an edge
    dark_threshold : int, grey level under which a surface counts as dark
    dark_hole_prob : float
    """

    name: str = "d435"
    subpixel: float = 0.08
    baseline_m: float = 0.050
    focal_px: float = 640.0
    depth_unit_m: float = 0.001
    correlation_px: float = 2.0
    edge_jump_m: float = 0.03
    edge_hole_px: int = 1
    dark_threshold: int = 25
    dark_hole_prob: float = 0.5

    @property
    def coefficient_per_m(self) -> float:
        """c in sigma_z = c z^2, 1/m."""
        return self.subpixel / (self.focal_px * self.baseline_m)

    def sigma_z(self, depth_m: np.ndarray | float) -> np.ndarray | float:
        """RMS depth error at ``depth_m``, metres."""
        return self.coefficient_per_m * np.square(depth_m)

    def as_dict(self) -> dict:
        return asdict(self)

    def apply(self, depth_m: np.ndarray, rgb: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """A noisy copy of an ideal depth image.

        Parameters
        ----------
        depth_m : (H, W) float32, metres, NaN where no reading
        rgb : (H, W, 3) uint8, for the dark-surface holes
        rng : numpy.random.Generator
        """
        h, w = depth_m.shape
        field = rng.standard_normal((h, w)).astype(np.float32)
        if self.correlation_px > 0:
            field = cv2.GaussianBlur(field, (0, 0), self.correlation_px)
            field /= max(float(field.std()), 1e-9)
        out = depth_m + field * self.sigma_z(np.nan_to_num(depth_m)).astype(np.float32)
        if self.depth_unit_m > 0:
            out = np.round(out / self.depth_unit_m) * self.depth_unit_m
        valid = np.isfinite(depth_m)
        filled = np.where(valid, depth_m, 0.0).astype(np.float32)
        jump = np.zeros((h, w), bool)
        dx = np.abs(np.diff(filled, axis=1)) > self.edge_jump_m
        dy = np.abs(np.diff(filled, axis=0)) > self.edge_jump_m
        jump[:, 1:] |= dx
        jump[:, :-1] |= dx
        jump[1:, :] |= dy
        jump[:-1, :] |= dy
        if self.edge_hole_px > 0:
            k = 2 * self.edge_hole_px + 1
            jump = cv2.dilate(jump.astype(np.uint8), np.ones((k, k), np.uint8)) > 0
        grey = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)
        dark = (grey < self.dark_threshold) & (rng.random((h, w)) < self.dark_hole_prob)
        out[jump | dark | ~valid] = np.nan
        return out.astype(np.float32)
