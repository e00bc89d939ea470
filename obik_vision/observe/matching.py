"""Image corners and tracks matched to the model's keypoints by their ORB descriptors.

Identification gave every keypoint of every body an ORB descriptor (from the image track it
came from) and the later views taken along that track. A corner's distance to a keypoint is
its distance to the nearest of the keypoint's views. Two ways to use it: a track is matched
(Lowe's ratio test, one keypoint per track and one track per keypoint) when its descriptor
alone picks the keypoint out; or a corner is near a keypoint when any of its descriptors, taken
at a sweep of keypoint angles, is within some distance of one of the keypoint's views, and
where the corner lies decides which keypoint it is (:mod:`obik_vision.observe.locating`,
:mod:`obik_vision.observe.following`). The tracker's ORB is unoriented, and a link that turned
in the image shows its corners turned: the sweep finds them. A sweep is 36 descriptors a
corner, so it is asked only for the (corner, keypoint) pairs where the corner could be that
keypoint (:class:`Swept`, :meth:`KeypointMatcher.near_pairs`): a corner is compared with that
keypoint's few views, not with every view of the model.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from obik_vision.features import OrbAtPixels, ratio_match
from obik_vision.mechanism import Mechanism
from obik_vision.tracks import DESCRIPTOR_BYTES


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
        # each keypoint's views, contiguous: keypoint k's are rows view_start[k]:view_start[k + 1]
        order = np.argsort(self.owner, kind="stable")
        self._view_words = _words(self.descriptors[order])
        owners = self.owner[order]
        self._view_start = np.searchsorted(owners, np.arange(self.n_keypoints + 1)).astype(np.int64)

    @property
    def n_views(self) -> int:
        return len(self.descriptors)

    def distances(self, descriptors: np.ndarray) -> np.ndarray:
        """(n, N) float64 ORB distance (bits of 256) of each of ``descriptors`` (n, 32) uint8 to
        each keypoint: to the nearest of its views (inf for a keypoint with none)."""
        return _nearest_views(_words(descriptors), self._view_start, self._view_words)

    def match(
        self, descriptors: np.ndarray, max_hamming: int, ratio: float, allowed: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """The keypoint each of ``descriptors`` (n, 32) picks out unambiguously, among those
        ``allowed`` (N,) bool (default all): nearest within ``max_hamming``, nearer than ``ratio``
        times the next, and wanted by no other row (:func:`~obik_vision.features.ratio_match`).

        Returns (k,) rows of ``descriptors`` that match, ascending, and (k,) their keypoints.
        """
        return ratio_match(self.distances(descriptors), max_hamming, ratio, None if allowed is None else allowed[None])

    def sweep(self, gray: np.ndarray, pixels: np.ndarray, angle_step_deg: float, crop: bool = False) -> Swept:
        """The ORB descriptors of the corners at ``pixels`` (K, 2), each taken at keypoint angles
        ``angle_step_deg`` apart all round, on ``gray`` (H, W) uint8 (``crop``: described on the
        part of the image around the pixels, :meth:`~obik_vision.features.OrbAtPixels.compute`)."""
        angles = np.arange(0.0, 360.0, angle_step_deg)
        words = np.zeros((len(pixels), len(angles), DESCRIPTOR_BYTES // 8), np.uint64)
        kept = np.zeros((len(pixels), len(angles)), bool)
        if len(pixels) == 0:
            return Swept(words, kept)
        rows, desc = self._orb.compute(gray, pixels, angles_deg=angles, crop=crop)
        # angle after angle, the same pixels at each (ORB drops a pixel by where it lies, within
        # its patch of the border); otherwise an angle a call
        n = len(rows) // len(angles)
        if len(rows) == n * len(angles) and (rows.reshape(len(angles), n) == rows[:n]).all():
            words[rows[:n]] = _words(desc).reshape(len(angles), n, -1).transpose(1, 0, 2)
            kept[rows[:n]] = True
            return Swept(words, kept)
        for a, angle in enumerate(angles):
            rows, desc = self._orb.compute(gray, pixels, angles_deg=[angle], crop=crop)
            words[rows, a] = _words(desc)
            kept[rows, a] = True
        return Swept(words, kept)

    def near_pairs(self, swept: Swept, corners: np.ndarray, keypoints: np.ndarray, max_hamming: int) -> np.ndarray:
        """(P,) bool, whether each corner ``corners`` (P,) of ``swept`` is within ``max_hamming``
        bits of a view of its keypoint ``keypoints`` (P,), at any of the sweep's angles."""
        corners, keypoints = np.asarray(corners, np.int64), np.asarray(keypoints, np.int64)
        return _near_pairs(swept.words, swept.kept, corners, keypoints, self._view_start, self._view_words, max_hamming)


@dataclass(frozen=True)
class Swept:
    """Corners' ORB descriptors at a sweep of keypoint angles (:meth:`KeypointMatcher.sweep`).

    Attributes
    ----------
    words : (K, A, 4) uint64, each corner's descriptor at each angle
    kept : (K, A) bool, where ORB gave one (not within its patch of the border)
    """

    words: np.ndarray
    kept: np.ndarray


def _words(descriptors: np.ndarray) -> np.ndarray:
    """(n, 4) uint64, ORB descriptors (n, 32) uint8 as 64-bit words."""
    return np.ascontiguousarray(descriptors, np.uint8).reshape(-1, DESCRIPTOR_BYTES).view(np.uint64)


_M1, _M2, _M4, _H01 = (
    np.uint64(c) for c in (0x5555555555555555, 0x3333333333333333, 0x0F0F0F0F0F0F0F0F, 0x0101010101010101)
)
_S1, _S2, _S4, _S56 = (np.uint64(c) for c in (1, 2, 4, 56))


@njit(cache=True)
def _popcount(x):
    """Set bits of a uint64 (the SWAR sum; LLVM makes it one instruction where the CPU has one)."""
    x = x - ((x >> _S1) & _M1)
    x = (x & _M2) + ((x >> _S2) & _M2)
    x = (x + (x >> _S4)) & _M4
    return (x * _H01) >> _S56


@njit(cache=True)
def _near_pairs(words, kept, corners, keypoints, view_start, view_words, max_hamming):
    """:meth:`KeypointMatcher.near_pairs`, compiled: each pair's corner at each angle against
    each view of its keypoint, until one is near."""
    out = np.zeros(len(corners), np.bool_)
    limit = np.uint64(max_hamming)
    for p in range(len(corners)):
        c, k = corners[p], keypoints[p]
        for a in range(words.shape[1]):
            if not kept[c, a]:
                continue
            for v in range(view_start[k], view_start[k + 1]):
                d = np.uint64(0)
                for w in range(words.shape[2]):
                    d += _popcount(words[c, a, w] ^ view_words[v, w])
                if d <= limit:
                    out[p] = True
                    break
            if out[p]:
                break
    return out


@njit(cache=True)
def _nearest_views(words, view_start, view_words):
    """:meth:`KeypointMatcher.distances`, compiled: (n, N) each descriptor's distance to the
    nearest view of each keypoint (inf: none)."""
    n_kp = len(view_start) - 1
    out = np.full((len(words), n_kp), np.inf)
    for i in range(len(words)):
        for k in range(n_kp):
            for v in range(view_start[k], view_start[k + 1]):
                d = np.uint64(0)
                for w in range(words.shape[1]):
                    d += _popcount(words[i, w] ^ view_words[v, w])
                if d < out[i, k]:
                    out[i, k] = d
    return out
