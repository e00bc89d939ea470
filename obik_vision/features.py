"""ORB descriptors at given pixels (shared by ground-truth tracks and the image tracker)."""

from __future__ import annotations

import cv2
import numpy as np

from obik_vision.tracks import DESCRIPTOR_BYTES

ORB_PATCH_PX = 31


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
    gray = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)
    keypoints = [cv2.KeyPoint(float(u), float(v), ORB_PATCH_PX, -1, 0, 0, i) for i, (u, v) in enumerate(pixels)]
    orb = cv2.ORB_create(edgeThreshold=ORB_PATCH_PX, patchSize=ORB_PATCH_PX)
    kept, desc = orb.compute(gray, keypoints)
    if desc is not None:
        ids = np.array([k.class_id for k in kept], int)
        out[ids] = desc
        ok[ids] = True
    return out, ok
