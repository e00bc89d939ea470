"""Image corners and tracks matched to the model's keypoints by their ORB descriptors.

Identification gave every keypoint of every body an ORB descriptor (from the image track it
came from) and the later views taken along that track. A corner's distance to a keypoint is
its distance to the nearest of the keypoint's views. Two ways to use it: a track is matched
(Lowe's ratio test, one keypoint per track and one track per keypoint) when its descriptor
alone picks the keypoint out; or a corner is near a keypoint when any of its descriptors, taken
at a sweep of keypoint angles, is within some distance of one of the keypoint's views, and
where the corner lies decides which keypoint it is (:mod:`obik_vision.observe.locating`,
:mod:`obik_vision.observe.following`). The tracker's ORB is unoriented, and a link that turned
in the image shows its corners turned: the sweep finds them.
"""

from __future__ import annotations

import cv2
import numpy as np

from obik_vision.features import OrbAtPixels, hamming, ratio_match
from obik_vision.mechanism import Mechanism


def model_descriptors(mechanism: Mechanism) -> tuple[np.ndarray, np.ndarray]:
    """Every ORB view of the model's keypoints: (V, 32) uint8 descriptors and (V,) keypoint of
    each (a keypoint's first descriptor where it has one, then the views taken along its track)."""
    desc, owner = [], []
    for b in mechanism.bodies:
        has = b.descriptors.any(axis=1)
        desc += [b.descriptors[has], b.view_descriptors]
        owner += [b.keypoints[has], b.view_keypoint]
    desc, owner = np.concatenate(desc).reshape(-1, 32), np.concatenate(owner).astype(np.int64)
    return np.ascontiguousarray(desc, np.uint8), owner


class KeypointMatcher:
    """The model's keypoints by their ORB views (:func:`model_descriptors`).

    Parameters
    ----------
    mechanism : Mechanism

    Attributes
    ----------
    descriptors : (V, 32) uint8, every view of every keypoint
    owner : (V,) int64, the keypoint of each view
    n_keypoints : int
    """

    def __init__(self, mechanism: Mechanism) -> None:
        self.descriptors, self.owner = model_descriptors(mechanism)
        self.n_keypoints = mechanism.n_keypoints
        self._orb = OrbAtPixels()
        self._bf = cv2.BFMatcher(cv2.NORM_HAMMING)

    @property
    def n_views(self) -> int:
        return len(self.descriptors)

    def distances(self, descriptors: np.ndarray) -> np.ndarray:
        """(n, N) float64 ORB distance (bits of 256) of each of ``descriptors`` (n, 32) uint8 to
        each keypoint: to the nearest of its views (inf for a keypoint with none)."""
        out = np.full((len(descriptors), self.n_keypoints), np.inf)
        np.minimum.at(out.T, self.owner, hamming(descriptors, self.descriptors).T)
        return out

    def match(
        self, descriptors: np.ndarray, max_hamming: int, ratio: float, allowed: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """The keypoint each of ``descriptors`` (n, 32) picks out unambiguously, among those
        ``allowed`` (N,) bool (default all): nearest within ``max_hamming``, nearer than ``ratio``
        times the next, and wanted by no other row (:func:`~obik_vision.features.ratio_match`).

        Returns (k,) rows of ``descriptors`` that match, ascending, and (k,) their keypoints.
        """
        return ratio_match(self.distances(descriptors), max_hamming, ratio, None if allowed is None else allowed[None])

    def near(
        self, gray: np.ndarray, pixels: np.ndarray, angle_step_deg: float, max_hamming: int, crop: bool = False
    ) -> np.ndarray:
        """(K, N) bool, whether the corner at each of ``pixels`` (K, 2) is within ``max_hamming``
        bits of a view of each keypoint, with its ORB descriptor taken at keypoint angles
        ``angle_step_deg`` apart all round (``gray`` (H, W) uint8; ``crop``: described on the part
        of the image around the pixels, :meth:`~obik_vision.features.OrbAtPixels.compute`)."""
        out = np.zeros((len(pixels), self.n_keypoints), bool)
        if len(pixels) == 0 or self.n_views == 0:
            return out
        angles = np.arange(0.0, 360.0, angle_step_deg)
        rows, desc = self._orb.compute(gray, pixels, angles_deg=angles, crop=crop)
        if len(rows) == 0:
            return out
        pairs = [
            (rows[i + m.queryIdx], m.trainIdx, m.distance)
            for i in range(0, len(desc), 512)  # (the matcher slows down on many queries at once)
            for ms in self._bf.radiusMatch(desc[i : i + 512], self.descriptors, max_hamming + 0.5)
            for m in ms
        ]
        if pairs:
            r, v, d = (np.array(x) for x in zip(*pairs))
            within = np.rint(d) <= max_hamming
            out[r[within], self.owner[v[within]]] = True
        return out
