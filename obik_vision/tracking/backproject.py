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
from functools import lru_cache

import numpy as np

from obik_vision.camera import CameraIntrinsics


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


@lru_cache(maxsize=8)
def _window(r: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The window's offsets (-r .. r + 1 a side: the 2x2 bilinear cell and r around it), its
    plane design matrix X (M, 3) = [1, du, dv] and the plane fit pinv(X) (3, M) of a window
    whose depths are all valid."""
    offs = np.arange(-r, r + 2)
    du = np.broadcast_to(offs[None, :], (len(offs), len(offs))).reshape(-1).astype(float)
    dv = np.broadcast_to(offs[:, None], (len(offs), len(offs))).reshape(-1).astype(float)
    X = np.stack([np.ones_like(du), du, dv], axis=1)
    pinv = np.linalg.pinv(X)
    for a in (offs, X, pinv):
        a.setflags(write=False)
    return offs, X, pinv


@lru_cache(maxsize=8)
def _flat_offsets(r: int, width: int) -> np.ndarray:
    """(M,) the window's offsets in a flat image ``width`` pixels wide, row by row."""
    offs = _window(r)[0]
    out = (offs[:, None] * width + offs[None, :]).ravel()
    out.setflags(write=False)
    return out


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
    pixels = np.asarray(pixels, float).reshape(-1, 2)
    h, w = depth_m.shape
    out = np.full(len(pixels), np.nan)
    if len(pixels) == 0:
        return out
    r = settings.radius_px
    # (NaN fails every comparison)
    ok = ((pixels >= r) & (pixels <= (w - 1 - r - 1, h - 1 - r - 1))).all(axis=1)
    every = bool(ok.all())  # (the usual case: no selection to gather and scatter)
    idx = None if every else np.flatnonzero(ok)
    if not every and len(idx) == 0:
        return out
    uv = pixels if every else pixels[idx]
    uv0 = np.floor(uv).astype(np.intp)
    offs, X, pinv = _window(r)
    n = len(offs)
    if depth_m.flags.c_contiguous:  # one gather from the flat image
        win = depth_m.reshape(-1)[(uv0 @ (1, w))[:, None] + _flat_offsets(r, w)]
    else:
        win = depth_m[uv0[:, 1, None, None] + offs[None, :, None], uv0[:, 0, None, None] + offs[None, None, :]]
    win = win.reshape(len(uv), -1).astype(np.float64)
    valid = (win > 0) & (win < np.inf)
    frac = valid.sum(axis=1) / valid.shape[1]
    # one surface: a plane z = a + b du + c dv fits the window's valid depths (a sloped table is
    # one surface; a link's edge over the background is not). Windows with every depth valid
    # (most): the plane fit is one fixed linear map (the other windows' rows come out NaN here)
    with np.errstate(invalid="ignore"):  # (an infinite depth in a window that is not used)
        coef = win @ pinv.T
        resid = win - coef @ X.T
    part = np.flatnonzero(frac < 1)
    if len(part):  # the others: least squares over their valid depths only
        w = valid[part].astype(float)
        z0 = np.where(valid[part], win[part], 0.0)
        A = np.einsum("km,mi,mj->kij", w, X, X) + 1e-9 * np.eye(3)
        b = np.einsum("km,mi,km->ki", w, X, z0)
        coef[part] = np.linalg.solve(A, b[..., None])[..., 0]
        resid[part] = np.where(valid[part], win[part] - coef[part] @ X.T, 0.0)
    spread = np.abs(resid).max(axis=1)
    mid = coef[:, 0]
    tol = np.maximum(settings.edge_tol_m * mid**2, settings.min_tol_m) / 2
    one_surface = (frac >= settings.min_valid_fraction) & (spread <= tol)
    # bilinear at the sub-pixel position from the 2x2 cell (the window's middle), or the window's
    # plane there
    fu, fv = (uv - uv0).T
    if settings.fit_depth:
        z = coef[:, 0] + coef[:, 1] * fu + coef[:, 2] * fv
        good = one_surface
    else:
        c = r * n + r
        cell = [c, c + 1, c + n, c + n + 1]
        d00, d01, d10, d11 = win[:, cell].T
        cell_ok = valid[:, cell].all(axis=1)
        gu = 1 - fu
        z = (1 - fv) * (gu * d00 + fu * d01) + fv * (gu * d10 + fu * d11)
        good = one_surface & cell_ok
    if every:
        return np.where(good, z, np.nan)
    out[idx[good]] = z[good]
    return out


def backproject_pixels(
    intrinsics: CameraIntrinsics, depth_m: np.ndarray, pixels: np.ndarray, settings: DepthSampling = DepthSampling()
) -> np.ndarray:
    """(K, 3) camera-frame points of ``pixels`` (K, 2), metres; NaN rows where depth was rejected."""
    z = sample_depth(depth_m, pixels, settings)
    return intrinsics.backproject(np.asarray(pixels, float).reshape(-1, 2), z)
