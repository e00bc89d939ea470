"""ORB descriptors at given pixels (shared by ground-truth tracks and the image tracker)."""

from __future__ import annotations

import cv2
import numpy as np

from obik_vision.tracks import DESCRIPTOR_BYTES

ORB_PATCH_PX = 31


_R = ORB_PATCH_PX // 2
_G = np.arange(-_R, _R + 1, dtype=np.float32)
_GY, _GX = np.meshgrid(_G, _G, indexing="ij")
_DISC = (_GX**2 + _GY**2) <= _R**2
_DISC_XY = np.stack([_GX[_DISC], _GY[_DISC]], axis=1)  # (M, 2) offsets in ORB's circular patch


def orientations(gray: np.ndarray, pixels: np.ndarray) -> np.ndarray:
    """(K,) ORB's orientation in degrees at ``pixels``: the direction of the intensity centroid
    of the circular patch (Rublee et al. 2011). ORB's ``compute`` on keypoints given to it keeps
    their angle, so without this the descriptors do not turn with the image, and a patch seen
    again 45 degrees turned is 100 bits of 256 away from itself."""
    pixels = np.asarray(pixels, np.float32).reshape(-1, 1, 2)
    if len(pixels) == 0:
        return np.zeros(0)
    maps = pixels + _DISC_XY[None]
    v = cv2.remap(gray, maps, None, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE).astype(np.float64)
    m10 = v @ _DISC_XY[:, 0].astype(np.float64)
    m01 = v @ _DISC_XY[:, 1].astype(np.float64)
    return np.degrees(np.arctan2(m01, m10)) % 360.0


def oriented_keypoints(gray: np.ndarray, pixels: np.ndarray) -> list:
    """cv2.KeyPoints at ``pixels`` with ORB's size and orientation; ``class_id`` is the row."""
    ang = orientations(gray, pixels)
    return [
        cv2.KeyPoint(float(u), float(v), ORB_PATCH_PX, float(a), 0, 0, i)
        for i, ((u, v), a) in enumerate(zip(np.asarray(pixels, float).reshape(-1, 2), ang))
    ]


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
    keypoints = oriented_keypoints(gray, pixels)
    orb = cv2.ORB_create(edgeThreshold=ORB_PATCH_PX, patchSize=ORB_PATCH_PX)
    kept, desc = orb.compute(gray, keypoints)
    if desc is not None:
        ids = np.array([k.class_id for k in kept], int)
        out[ids] = desc
        ok[ids] = True
    return out, ok
