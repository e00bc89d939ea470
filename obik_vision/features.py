"""ORB descriptors at given pixels, their distances, and the ratio test that matches them.

Shared by the image tracker (its new corners, their later views, re-identification of lost
tracks), the run-time front end (tracks and corners to the model's keypoints) and the
ground-truth tracks (a descriptor at each keypoint's pixel).
"""

from __future__ import annotations

import time

import cv2
import numpy as np

from obik_vision.tracks import DESCRIPTOR_BYTES

ORB_PATCH_PX = 31


def hamming(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(n, m) bit distances between rows of ``a`` (n, 32) and ``b`` (m, 32) uint8.

    The population count of each pair's xor, on 64-bit words, a block of rows at a time.
    """
    a = np.ascontiguousarray(a, np.uint8)
    b = np.ascontiguousarray(b, np.uint8)
    out = np.zeros((len(a), len(b)), np.int32)
    if len(a) == 0 or len(b) == 0:
        return out
    word = np.uint64 if a.shape[1] % 8 == 0 else np.uint8
    wa, wb = a.view(word), b.view(word)
    rows = max(1, (1 << 20) // (len(b) * wa.shape[1]))  # about a million words at a time
    for i in range(0, len(a), rows):
        out[i : i + rows] = np.bitwise_count(wa[i : i + rows, None, :] ^ wb[None]).sum(axis=2, dtype=np.int32)
    return out


def hamming_rows(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(n,) bit distances between the rows of ``a`` and ``b`` (n, 32) uint8, row by row."""
    return np.bitwise_count(np.bitwise_xor(a, b)).sum(axis=1, dtype=np.int32)


def ratio_match(
    distances: np.ndarray, max_distance: float, ratio: float, allowed: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Lowe's ratio test, one to one: which row matches which column.

    A row matches the column nearest it among those ``allowed`` when that distance is at most
    ``max_distance`` and below ``ratio`` times the next nearest allowed one (none next: any
    distance passes); a column two rows match goes to neither.

    Parameters
    ----------
    distances : (n, m) int or float
    max_distance, ratio : float
    allowed : (n, m) or (m,) bool, optional
        The candidate pairs (default all): a row's distances to the other columns are not looked at.

    Returns
    -------
    rows : (k,) int64, ascending, the rows that match
    columns : (k,) int64, the column each matches
    """
    d = np.asarray(distances, np.float64)
    if allowed is not None:
        d = np.where(allowed, d, np.inf)
    if d.shape[0] == 0 or d.shape[1] == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    best = np.argmin(d, axis=1)
    if d.shape[1] > 1:
        two = np.partition(d, 1, axis=1)
        d1, d2 = two[:, 0], two[:, 1]
    else:
        d1, d2 = d[:, 0], np.full(len(d), np.inf)
    good = (d1 <= max_distance) & (d1 < ratio * d2)
    claims = np.bincount(best[good], minlength=d.shape[1])
    good &= claims[best] == 1
    rows = np.flatnonzero(good)
    return rows, best[rows].astype(np.int64)


class OrbAtPixels:
    """ORB descriptors of a grey image at given pixels (FAST's keypoints are not ORB's: the
    pixels are the caller's, each described at its own position, level 0, ORB's patch).

    ``opencv_s`` is the time spent inside OpenCV's calls so far.
    """

    def __init__(self) -> None:
        self._orb = cv2.ORB_create(edgeThreshold=ORB_PATCH_PX, patchSize=ORB_PATCH_PX)
        self.opencv_s = 0.0

    def compute(
        self, gray: np.ndarray, pixels: np.ndarray, angles_deg: np.ndarray | None = None, crop: bool = False
    ) -> tuple[np.ndarray, np.ndarray]:
        """Descriptors at ``pixels`` (K, 2) float (u, v).

        Parameters
        ----------
        gray : (H, W) uint8
        pixels : (K, 2) float, pixels (u, v)
        angles_deg : (A,) float, optional
            Each pixel is described at every one of these keypoint angles (degrees); by default
            once, unoriented (ORB's angle -1, as the tracker takes every descriptor).
        crop : bool
            Describe on the part of the image around the pixels: ORB blurs and pads the image it
            is given whole, and a corner's descriptor is the same wherever its patch and the
            blur's reach are inside (a cheaper call for a few pixels in a large image).

        Returns
        -------
        rows : (k,) int64, the row of ``pixels`` of each descriptor (ORB drops pixels within its
            patch of the border; with ``angles_deg``, a row once per angle)
        descriptors : (k, 32) uint8
        """
        if angles_deg is None:
            return self._unoriented(gray, np.asarray(pixels), crop)
        empty = np.zeros(0, np.int64), np.zeros((0, DESCRIPTOR_BYTES), np.uint8)
        uv = np.asarray(pixels, float)
        image = gray
        if crop and len(uv):
            image, offset = _around(gray, uv)
            uv = uv - offset
        # every pixel at every angle in one call: ORB describes each given keypoint on its own,
        # and the image's pyramid and blur are then made once, not once an angle
        angles = np.asarray(angles_deg, float).tolist()
        kps = [cv2.KeyPoint(u, v, ORB_PATCH_PX, a, 0, 0, i) for a in angles for i, (u, v) in enumerate(uv.tolist())]
        t0 = time.perf_counter()
        kept, desc = self._orb.compute(image, kps)
        self.opencv_s += time.perf_counter() - t0
        if desc is None or not kept:
            return empty
        return np.array([k.class_id for k in kept], np.int64), desc

    def _unoriented(self, gray: np.ndarray, px: np.ndarray, crop: bool) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`compute` without angles. ORB drops keypoints whose pixel (rounded) is within its
        patch of the border; the others keep their order, so the rows are known without a class
        id on each keypoint (built in C, not one Python object a keypoint)."""
        h, w = gray.shape
        b = ORB_PATCH_PX
        r = np.rint(px)
        rows = np.flatnonzero((r[:, 0] >= b) & (r[:, 1] >= b) & (r[:, 0] < w - b) & (r[:, 1] < h - b))
        pts = np.ascontiguousarray(px[rows], np.float32)
        image = gray
        if crop and len(pts):
            image, offset = _around(gray, pts)
            pts = pts - offset.astype(np.float32)
        t0 = time.perf_counter()
        kps = cv2.KeyPoint_convert(pts, size=ORB_PATCH_PX)
        kept, desc = self._orb.compute(image, kps)
        self.opencv_s += time.perf_counter() - t0
        if desc is None or not kept:
            return np.zeros(0, np.int64), np.zeros((0, DESCRIPTOR_BYTES), np.uint8)
        if len(kept) != len(rows):  # ORB dropped others too: find them by their class ids
            kps = [cv2.KeyPoint(float(u), float(v), ORB_PATCH_PX, -1, 0, 0, i) for i, (u, v) in enumerate(px)]
            t0 = time.perf_counter()
            kept, desc = self._orb.compute(gray, kps)
            self.opencv_s += time.perf_counter() - t0
            rows = np.array([k.class_id for k in kept], np.int64)
        return rows, desc


def _around(gray: np.ndarray, pixels: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The part of ``gray`` (H, W) around ``pixels`` (K, 2), two ORB patches beyond them (a
    patch's reach and the blur's), and its top-left corner (2,) int64, pixels."""
    h, w = gray.shape
    pad = 2 * ORB_PATCH_PX
    x0, y0 = np.maximum(np.floor(pixels.min(axis=0)).astype(int) - pad, 0)
    x1, y1 = np.minimum(np.ceil(pixels.max(axis=0)).astype(int) + pad + 1, (w, h))
    return gray[y0:y1, x0:x1], np.array([x0, y0], np.int64)


def orb_descriptors_at(rgb: np.ndarray, pixels: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """ORB descriptors of an image at the given pixels.

    Parameters
    ----------
    rgb : (H, W, 3) uint8
    pixels : (K, 2) float, pixels (u, v)

    Returns
    -------
    descriptors : (K, 32) uint8, zeros where none could be computed
    ok : (K,) bool, False for pixels too near the border for ORB's patch
    """
    pixels = np.asarray(pixels, float).reshape(-1, 2)
    out = np.zeros((len(pixels), DESCRIPTOR_BYTES), np.uint8)
    ok = np.zeros(len(pixels), bool)
    if len(pixels) == 0:
        return out, ok
    rows, desc = OrbAtPixels().compute(cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY), pixels)
    out[rows] = desc
    ok[rows] = True
    return out, ok
