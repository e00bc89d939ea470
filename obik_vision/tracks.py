"""Keypoint tracks: the data between tracking and identification (paper notation P, o)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from obik_vision.camera import CameraIntrinsics
from obik_vision.checks import check_array
from obik_vision.errors import InputError

DESCRIPTOR_BYTES = 32  # ORB


@dataclass(frozen=True)
class Tracks:
    """N keypoints tracked over T frames, with missing entries.

    Attributes
    ----------
    positions : (N, T, 3) float64
        Camera-frame positions, metres; NaN where not visible.
    visible : (N, T) bool
        True where the keypoint was observed (positions finite exactly there).
    pixels : (N, T, 2) float32
        Image positions (u, v), pixels; NaN where not visible.
    times : (T,) float64
        Frame capture times, seconds (real times: not assumed evenly spaced).
    descriptors : (N, 32) uint8
        ORB descriptor of each track.
    intrinsics : CameraIntrinsics
        Of the images the tracks come from.
    meta : dict
        Source and settings (JSON-serialisable).
    view_descriptors : (V, 32) uint8
        More ORB descriptors of the tracks, taken along their lives (a link's corner looks
        different after the link turned); empty when there are none.
    view_track : (V,) int64
        The track of each view.
    depth_cells : (T, H // c, W // c) float32, optional
        The depth image of every frame on a coarse grid of ``depth_cell_px`` px cells, metres,
        NaN where a cell holds an edge or a hole (:mod:`obik_vision.tracking.depth_cells`): what
        moved, tracked or not. None where the tracks came without depth images.
    depth_cell_px : int
        The cells' side, pixels (0 without ``depth_cells``).
    """

    positions: np.ndarray
    visible: np.ndarray
    pixels: np.ndarray
    times: np.ndarray
    descriptors: np.ndarray
    intrinsics: CameraIntrinsics
    meta: dict[str, Any] = field(default_factory=dict)
    view_descriptors: np.ndarray = field(default_factory=lambda: np.zeros((0, DESCRIPTOR_BYTES), np.uint8))
    view_track: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    depth_cells: np.ndarray | None = None
    depth_cell_px: int = 0

    def __post_init__(self) -> None:
        pos = check_array("tracks: positions", self.positions, (None, None, 3))
        n, t = pos.shape[:2]
        check_array("tracks: visible", self.visible, (n, t))
        check_array("tracks: pixels", self.pixels, (n, t, 2))
        check_array("tracks: times", self.times, (t,))
        check_array("tracks: descriptors", self.descriptors, (n, DESCRIPTOR_BYTES))
        if self.visible.dtype != bool:
            raise InputError(f"tracks: visible must be bool, got {self.visible.dtype}")
        if self.descriptors.dtype != np.uint8:
            raise InputError(f"tracks: descriptors must be uint8, got {self.descriptors.dtype}")
        check_array("tracks: view_descriptors", self.view_descriptors, (None, DESCRIPTOR_BYTES))
        check_array("tracks: view_track", self.view_track, (len(self.view_descriptors),))
        if self.view_descriptors.dtype != np.uint8:
            raise InputError(f"tracks: view_descriptors must be uint8, got {self.view_descriptors.dtype}")
        if len(self.view_track) and (self.view_track.min() < 0 or self.view_track.max() >= n):
            raise InputError("tracks: view_track must index tracks")
        if self.depth_cells is not None:
            c = int(self.depth_cell_px)
            h, w = self.intrinsics.image_size
            if c <= 0:
                raise InputError(f"tracks: depth_cell_px must be a positive number of pixels, got {self.depth_cell_px}")
            check_array("tracks: depth_cells", self.depth_cells, (t, h // c, w // c))
            if self.depth_cells.dtype.kind != "f":
                raise InputError(f"tracks: depth_cells must hold real numbers, got {self.depth_cells.dtype}")
        finite = np.isfinite(pos).all(axis=2)
        if not np.array_equal(finite, self.visible):
            bad = int((finite != self.visible).sum())
            raise InputError(f"tracks: positions must be finite exactly where visible ({bad} entries disagree)")

    @property
    def n_points(self) -> int:
        return int(self.positions.shape[0])

    @property
    def n_frames(self) -> int:
        return int(self.positions.shape[1])
