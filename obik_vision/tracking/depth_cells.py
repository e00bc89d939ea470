"""A coarse depth image per frame, kept beside the tracks: where the scene moved, tracked or not.

Tracks say nothing of a moving part that has no corners to track (a plain or sparsely speckled
link): the model then lacks it and looks whole. The depth image still shows it move. Each frame
is cut into square cells of about an eightieth of the image's width, and a cell keeps one depth:
the mean of its readings where at least half of its pixels have one and they lie on one level
(their spread within ``FLAT_M`` plus the camera's noise), NaN elsewhere (an edge, a hole). The
diagnosis (:mod:`obik_vision.diagnosis`) then asks, for every cell whose depth changed, whether
some identified body's motion carried it there.
"""

from __future__ import annotations

import numpy as np

CELLS_ACROSS = 80  # cells across the image's width (1280 px: 16 px cells; 640 px: 8 px)
MIN_CELL_PX = 4
MIN_VALID = 0.5  # the share of a cell's pixels that must have a depth
FLAT_M = 0.03  # a cell's readings span less than this (plus 4 sigma of the camera's noise)


def cell_px(width: int) -> int:
    """The cells' side, pixels, for an image ``width`` pixels wide."""
    return max(MIN_CELL_PX, int(round(width / CELLS_ACROSS)))


def depth_cells(depth_m: np.ndarray, cell: int, noise_per_m: float = 0.0) -> np.ndarray:
    """(H // cell, W // cell) float32 mean depth of each cell, metres; NaN where fewer than half
    of its pixels have a reading or they span more than ``FLAT_M`` plus four times the camera's
    noise (``noise_per_m`` c in sigma = c z^2) at their mean."""
    h, w = depth_m.shape
    gh, gw = h // cell, w // cell
    z = np.asarray(depth_m[: gh * cell, : gw * cell], np.float32).reshape(gh, cell, gw, cell)
    ok = np.isfinite(z) & (z > 0)
    n = ok.sum(axis=(1, 3))
    zs = np.where(ok, z, 0.0)
    mean = zs.sum(axis=(1, 3)) / np.maximum(n, 1)
    hi = np.where(ok, z, -np.inf).max(axis=(1, 3))
    lo = np.where(ok, z, np.inf).min(axis=(1, 3))
    flat = (hi - lo) <= FLAT_M + 4.0 * noise_per_m * np.square(mean)
    keep = (n >= MIN_VALID * cell * cell) & flat
    return np.where(keep, mean, np.nan).astype(np.float32)
