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
