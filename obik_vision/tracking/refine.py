"""Drift-free track positions: affine alignment of each track's first patch (inverse compositional).

Frame-to-frame KLT with a translation model drifts on a turning surface: each frame's patch is
matched to the last one, the small bias of a translation fitted to a rotated patch (and of the
background inside a window that straddles a link's edge) adds up, about 0.1 px a frame on
paper-2r's second link, millimetres over a track's life. Here every track keeps the patch where
it was born (its template) and, each frame, the 2D affine warp that maps that template onto the
current image is refined from KLT's translation by Gauss-Newton (Baker and Matthews'
inverse compositional algorithm: the steepest-descent images and the Hessian are the template's,
computed once). The track's position is the warped template centre, tied to the first sighting,
not to the last frame, so errors do not accumulate.

Two things make it hold on real links: template pixels whose depth at birth differs from the
centre's (the background behind a link's edge) get zero weight, so the fit follows the surface
the track is on; and each frame's patch is matched after removing gain and bias (the links'
shading changes as they turn). A track whose aligned patch no longer looks like its template
(normalised residual) or whose warp degenerates has lost its point and ends.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import cv2
import numpy as np


@dataclass(frozen=True)
class RefineSettings:
    """Settings of the template alignment.

    Attributes
    ----------
    enabled : bool
    radius_px : int
        Template half-size (the template is 2 r + 1 pixels square).
    iterations : int
        Most Gauss-Newton steps a frame.
    plane_tol_m : float
        Template pixels whose depth at birth is further than this (at 1 m; it grows with
        depth^2, as depth noise does) from the plane through the centre's neighbourhood are
        masked: the background behind an edge, and a box's other faces.
    min_weight : float
        Fewest unmasked pixels, as a fraction of the template.
    max_residual : float
        Largest RMS residual after alignment, as a fraction of the template's own contrast (RMS
        about its mean): above it the track has lost its point.
    max_shift_px : float
        Largest correction of KLT's position.
    min_area : float
        A track ends when its warp's area ratio (determinant) falls below this, or rises above
        its inverse: its surface is turning edge-on, and alignment drifts on the squeezed patch.
    update_residual : float
        Above this residual (same scale) the template is taken again at the aligned position.
    """

    enabled: bool = True
    radius_px: int = 6
    iterations: int = 8
    plane_tol_m: float = 0.002
    min_weight: float = 0.5
    max_residual: float = 0.5
    max_shift_px: float = 3.0
    min_area: float = 0.5
    update_residual: float = 0.35


class AffineTemplates:
    """Each track's template and current warp, indexed by track id."""

    def __init__(self, settings: RefineSettings | None = None) -> None:
        self.settings = settings or RefineSettings()
        r = self.settings.radius_px
        g = np.arange(-r, r + 1, dtype=np.float64)
        gy, gx = np.meshgrid(g, g, indexing="ij")
        self._x = np.stack([gx.ravel(), gy.ravel()], axis=1)  # (P, 2) template coordinates
        gb = np.arange(-r - 1, r + 2, dtype=np.float32)
        by, bx = np.meshgrid(gb, gb, indexing="ij")
        self._xb = np.stack([bx.ravel(), by.ravel()], axis=1)  # with a one-pixel border
        cap = 256
        p = len(self._x)
        self._tpl = np.zeros((cap, p), np.float32)  # zero-mean template, unit RMS over the mask
        self._w = np.zeros((cap, p), np.float32)  # mask weights
        self._sd = np.zeros((cap, p, 6), np.float32)  # weighted steepest-descent images
        self._hinv = np.zeros((cap, 6, 6))
        self._A = np.zeros((cap, 2, 2))  # current linear part of the warp
        self._dA = np.zeros((cap, 2, 2))  # its change over the last frame (constant-rate prediction)
        self._v = np.zeros((cap, 2))  # the last frame's image motion, px
        self._has = np.zeros(cap, bool)
        self.last_opencv_s = 0.0  # time inside OpenCV in the last align (the benchmark's floor)

    def _grow(self, n: int) -> None:
        cap = len(self._has)
        if n <= cap:
            return
        new = max(n, 2 * cap)
        for name in ("_tpl", "_w", "_sd", "_hinv", "_A", "_dA", "_v", "_has"):
            a = getattr(self, name)
            b = np.zeros((new,) + a.shape[1:], a.dtype)
            b[:cap] = a
            setattr(self, name, b)

    def has(self, ids: np.ndarray) -> np.ndarray:
        ids = np.asarray(ids, np.int64)
        out = np.zeros(len(ids), bool)
        inside = ids < len(self._has)
        out[inside] = self._has[ids[inside]]
        return out

    def add(self, ids: np.ndarray, gray: np.ndarray, depth_m: np.ndarray, pixels: np.ndarray) -> np.ndarray:
        """Take the templates of new tracks at ``pixels``; returns (K,) bool, usable templates."""
        ids = np.asarray(ids, np.int64)
        if len(ids) == 0:
            return np.zeros(0, bool)
        self._grow(int(ids.max()) + 1)
        s = self.settings
        c = np.asarray(pixels, np.float32).reshape(-1, 1, 2)
        # mask: the template's pixels on the centre's plane (fitted to the depths within two
        # pixels of it); a patch over a box's edge spans two faces, which no affine warp follows
        dmaps = c + self._x[None].astype(np.float32)
        dz = cv2.remap(depth_m, dmaps, None, cv2.INTER_NEAREST, borderValue=np.nan).astype(np.float64)
        x, y = self._x[:, 0], self._x[:, 1]
        near = (np.abs(x) <= 2) & (np.abs(y) <= 2)
        X = np.stack([np.ones_like(x), x, y], axis=1)
        zc = dz[:, near]
        okc = np.isfinite(zc).all(axis=1)
        coef = np.zeros((len(ids), 3))
        if okc.any():
            coef[okc] = zc[okc] @ np.linalg.pinv(X[near]).T
        plane = coef @ X.T
        tol = np.maximum(s.plane_tol_m, s.plane_tol_m * coef[:, :1] ** 2)
        with np.errstate(invalid="ignore"):
            w = ((np.abs(dz - plane) <= tol) & okc[:, None]).astype(np.float32)
        if not np.isfinite(depth_m).any():
            w[:] = 1.0
        eye = np.broadcast_to(np.eye(2), (len(ids), 2, 2))
        ok = self._take(ids, gray, eye, c[:, 0].astype(np.float64), w)
        self._A[ids] = np.eye(2)
        self._dA[ids] = np.eye(2)
        self._v[ids] = 0.0
        self._has[ids] = ok
        return ok

    def _take(self, ids: np.ndarray, gray: np.ndarray, A: np.ndarray, t: np.ndarray, w: np.ndarray) -> np.ndarray:
        """Sample the templates of ``ids`` from ``gray`` through the warps (A, t); (K,) bool usable.

        The template lives in its own coordinates (the first sighting's pixel grid): a template
        retaken later is the current image pulled back through the current warp, so the warp
        carries on unchanged.
        """
        s = self.settings
        n = 2 * s.radius_px + 3
        maps = (np.matmul(self._xb[None].astype(np.float64), np.transpose(A, (0, 2, 1))) + t[:, None, :]).astype(
            np.float32
        )
        patch = cv2.remap(gray, maps, None, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        patch = patch.astype(np.float32).reshape(-1, n, n)
        gx = 0.5 * (patch[:, 1:-1, 2:] - patch[:, 1:-1, :-2])
        gy = 0.5 * (patch[:, 2:, 1:-1] - patch[:, :-2, 1:-1])
        k = len(ids)
        tpl = patch[:, 1:-1, 1:-1].reshape(k, -1)
        gx, gy = gx.reshape(k, -1), gy.reshape(k, -1)
        wsum = w.sum(axis=1, keepdims=True)
        mean = (w * tpl).sum(axis=1, keepdims=True) / np.maximum(wsum, 1)
        tpl = tpl - mean
        rms = np.sqrt((w * tpl**2).sum(axis=1, keepdims=True) / np.maximum(wsum, 1))
        scale = 1.0 / np.maximum(rms, 1e-6)
        tpl, gx, gy = tpl * scale, gx * scale, gy * scale
        x, y = self._x[:, 0][None], self._x[:, 1][None]
        sd = np.stack([gx * x, gy * x, gx * y, gy * y, gx, gy], axis=2)  # (K, P, 6)
        sdw = sd * w[..., None]
        H = np.matmul(sdw.transpose(0, 2, 1), sd).astype(np.float64)
        ok = (wsum[:, 0] >= s.min_weight * len(self._x)) & (rms[:, 0] > 2.0)
        cond = np.linalg.cond(H[ok]) if ok.any() else np.zeros(0)
        ok[np.flatnonzero(ok)[cond > 1e7]] = False
        hinv = np.zeros_like(H)
        if ok.any():
            hinv[ok] = np.linalg.inv(H[ok])
        self._tpl[ids], self._w[ids] = tpl, w
        self._sd[ids] = sdw
        self._hinv[ids] = hinv
        return ok

    def forget(self, ids: np.ndarray) -> None:
        ids = np.asarray(ids, np.int64)
        ids = ids[ids < len(self._has)]
        self._has[ids] = False

    def predict(self, ids: np.ndarray, pixels: np.ndarray) -> np.ndarray:
        """(K, 2) float32 where tracks ``ids`` at ``pixels`` will be next frame (constant velocity)."""
        ids = np.asarray(ids, np.int64)
        v = np.zeros((len(ids), 2))
        has = self.has(ids)
        v[has] = self._v[ids[has]]
        return (np.asarray(pixels, np.float64).reshape(-1, 2) + v).astype(np.float32)

    def align(
        self, ids: np.ndarray, gray: np.ndarray, pixels: np.ndarray, previous: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """Refine the positions of tracks ``ids`` from first guesses ``pixels`` (K, 2).

        ``previous`` (K, 2) are the tracks' positions in the last frame (for the motion model).
        Returns the refined pixels (K, 2) float32 and (K,) bool: the alignment holds (tracks
        without a template keep their guess and count as holding).
        """
        s = self.settings
        ids = np.asarray(ids, np.int64)
        pixels = np.asarray(pixels, np.float32).reshape(-1, 2)
        out, ok = pixels.copy(), np.ones(len(ids), bool)
        sel = np.flatnonzero(self.has(ids))
        if len(sel) == 0:
            return out, ok
        tid = ids[sel]
        tpl, w, sd, hinv = self._tpl[tid], self._w[tid], self._sd[tid], self._hinv[tid]
        A0 = self._A[tid]
        A = np.matmul(self._dA[tid], A0)
        t = pixels[sel].astype(np.float64)
        x = self._x
        wsum = w.sum(axis=1)
        active = np.ones(len(sel), bool)
        self.last_opencv_s = 0.0
        for _ in range(s.iterations):
            pts = (np.matmul(x[None], A.transpose(0, 2, 1)) + t[:, None, :]).astype(np.float32)
            t0 = time.perf_counter()
            cur = cv2.remap(gray, pts[..., 0], pts[..., 1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
            self.last_opencv_s += time.perf_counter() - t0
            cur = cur.astype(np.float32)
            mean = (w * cur).sum(axis=1, keepdims=True) / wsum[:, None]
            cur = cur - mean
            rms = np.sqrt((w * cur**2).sum(axis=1, keepdims=True) / wsum[:, None])
            err = cur / np.maximum(rms, 1e-6) - tpl  # gain and bias removed
            g = np.matmul(err[:, None, :], sd)[:, 0].astype(np.float64)  # (K, 6) SD^T e
            dp = np.matmul(hinv, g[..., None])[..., 0]
            dp[~active] = 0.0
            # inverse compositional update: W <- W o W(dp)^-1
            D = np.empty((len(sel), 3, 3))
            D[:, 0, 0], D[:, 1, 0], D[:, 0, 1], D[:, 1, 1] = 1 + dp[:, 0], dp[:, 1], dp[:, 2], 1 + dp[:, 3]
            D[:, 0, 2], D[:, 1, 2] = dp[:, 4], dp[:, 5]
            D[:, 2] = (0, 0, 1)
            M = np.zeros((len(sel), 3, 3))
            M[:, :2, :2], M[:, :2, 2], M[:, 2, 2] = A, t, 1.0
            M = M @ np.linalg.inv(D)
            A, t = M[:, :2, :2], M[:, :2, 2]
            active &= np.abs(dp[:, 4:]).max(axis=1) > 0.005
            if not active.any():
                break
        resid = np.sqrt((w * err**2).sum(axis=1) / wsum)
        det = np.linalg.det(A)
        shift = np.linalg.norm(t - pixels[sel], axis=1)
        good = (resid <= s.max_residual) & (det > s.min_area) & (det < 1 / s.min_area) & (shift <= s.max_shift_px)
        good &= np.isfinite(t).all(axis=1)
        # appearance has drifted from the template (shading, foreshortening beyond affine): take
        # it again through the current warp; one small alignment error is copied each time, every
        # ten to twenty frames on a turning link, instead of KLT's bias every frame
        retake = np.flatnonzero(good & (resid > s.update_residual))
        if len(retake):
            t0 = time.perf_counter()
            fine = self._take(tid[retake], gray, A[retake], t[retake], w[retake])
            self.last_opencv_s += time.perf_counter() - t0
            good[retake[~fine]] = False
            self._has[tid[retake[~fine]]] = False
        out[sel[good]] = t[good].astype(np.float32)
        ok[sel] = good
        g = tid[good]
        self._dA[g] = np.matmul(A[good], np.linalg.inv(A0[good]))
        self._A[g] = A[good]
        if previous is not None:
            self._v[g] = t[good] - np.asarray(previous, np.float64).reshape(-1, 2)[sel[good]]
        return out, ok
