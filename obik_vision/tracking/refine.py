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
    max_off_plane : float
        Largest fraction of the template's pixels in front of its plane in the current frame
        (something passing in front of the track).
    min_area : float
        A track ends when its warp's area ratio (determinant) falls below this, or rises above
        its inverse, within one frame: its surface is turning edge-on, and alignment drifts on
        the squeezed patch.
    rebase_area : float
        When the area ratio passes this (or its inverse) the track keeps its place but starts
        a new template there, unwarped: a link that turns in depth foreshortens its patches
        gradually, and a fresh template follows it on where the first one would be squeezed out.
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
    max_off_plane: float = 0.1
    update_residual: float = 0.35
    rebase_area: float = 0.75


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
        self.opencv_s = 0.0  # time inside OpenCV calls, cumulative (the speed benchmark's floor)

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
        c = np.asarray(pixels, np.float32).reshape(-1, 1, 2)
        # mask: the template's pixels on the centre's plane (fitted to the depths within two
        # pixels of it); a patch over a box's edge spans two faces, which no affine warp follows
        w = self._on_plane(depth_m, np.broadcast_to(np.eye(2), (len(ids), 2, 2)), c[:, 0].astype(np.float64))
        w = w.astype(np.float32)
        if not np.isfinite(depth_m).any():
            w[:] = 1.0
        eye = np.broadcast_to(np.eye(2), (len(ids), 2, 2))
        ok = self._take(ids, gray, eye, c[:, 0].astype(np.float64), w)
        self._A[ids] = np.eye(2)
        self._dA[ids] = np.eye(2)
        self._v[ids] = 0.0
        self._has[ids] = ok
        return ok

    def _on_plane(self, depth_m: np.ndarray, A: np.ndarray, t: np.ndarray, in_front: bool = False) -> np.ndarray:
        """(K, P) bool: the template pixels, warped by (A, t), whose depth lies on the plane
        fitted to the depths within two pixels of the centre (False everywhere when the centre's
        depth is missing). With ``in_front``, True where a pixel is NOT in front of the plane
        (beyond the tolerance) instead: an occluder is always nearer the camera; a pixel that
        slipped over the surface's own edge onto the background behind it is not one."""
        s = self.settings
        maps = self._warp_grid(A, t, self._x)
        dz = self._remap(depth_m, maps, cv2.INTER_NEAREST, borderValue=np.nan).astype(np.float64)
        x, y = self._x[:, 0], self._x[:, 1]
        near = (np.abs(x) <= 2) & (np.abs(y) <= 2)
        X = np.stack([np.ones_like(x), x, y], axis=1)
        zc = dz[:, near]
        okc = np.isfinite(zc).all(axis=1)
        coef = np.zeros((len(t), 3))
        if okc.any():
            coef[okc] = zc[okc] @ np.linalg.pinv(X[near]).T
        plane = coef @ X.T
        tol = np.maximum(s.plane_tol_m, s.plane_tol_m * coef[:, :1] ** 2)
        with np.errstate(invalid="ignore"):
            if in_front:
                return ~(dz < plane - tol) & okc[:, None]
            return (np.abs(dz - plane) <= tol) & okc[:, None]

    def _take(self, ids: np.ndarray, gray: np.ndarray, A: np.ndarray, t: np.ndarray, w: np.ndarray) -> np.ndarray:
        """Sample the templates of ``ids`` from ``gray`` through the warps (A, t); (K,) bool usable.

        The template lives in its own coordinates (the first sighting's pixel grid): a template
        retaken later is the current image pulled back through the current warp, so the warp
        carries on unchanged.
        """
        s = self.settings
        n = 2 * s.radius_px + 3
        maps = self._warp_grid(A, t, self._xb.astype(np.float64))
        patch = self._remap(gray, maps, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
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
        if ok.any():  # a patch that cannot pin all six warp parameters (an edge, flat texture)
            ev = np.linalg.eigvalsh(H[ok])
            ok[np.flatnonzero(ok)[ev[:, 0] < 1e-7 * ev[:, -1]]] = False
        hinv = np.zeros_like(H)
        if ok.any():
            hinv[ok] = np.linalg.inv(H[ok])
        self._tpl[ids], self._w[ids] = tpl, w
        self._sd[ids] = sdw
        self._hinv[ids] = hinv
        return ok

    def predict(self, ids: np.ndarray, pixels: np.ndarray) -> np.ndarray:
        """(K, 2) float32 where tracks ``ids`` at ``pixels`` will be next frame (constant velocity)."""
        ids = np.asarray(ids, np.int64)
        v = np.zeros((len(ids), 2))
        has = self.has(ids)
        v[has] = self._v[ids[has]]
        return (np.asarray(pixels, np.float64).reshape(-1, 2) + v).astype(np.float32)

    def _remap(self, image: np.ndarray, maps: np.ndarray, interpolation: int, **kw) -> np.ndarray:
        if maps.size == 0:
            return np.zeros(maps.shape[:2], image.dtype)
        t0 = time.perf_counter()
        out = cv2.remap(image, maps, None, interpolation, **kw)
        self.opencv_s += time.perf_counter() - t0
        return out

    def _warp_grid(self, A: np.ndarray, t: np.ndarray, grid: np.ndarray) -> np.ndarray:
        """(K, P, 2) float32 image positions of template ``grid`` (P, 2) under warps (A, t)."""
        k = len(t)
        pts = grid @ np.transpose(A, (2, 0, 1)).reshape(2, 2 * k)  # one GEMM: (P, K * 2)
        return (pts.reshape(len(grid), k, 2).transpose(1, 0, 2) + t[:, None, :]).astype(np.float32)

    def align(
        self,
        ids: np.ndarray,
        gray: np.ndarray,
        pixels: np.ndarray,
        previous: np.ndarray,
        klt_ok: np.ndarray,
        depth_m: np.ndarray | None = None,
        unchanged: np.ndarray | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Refine the positions of tracks ``ids`` from first guesses ``pixels`` (K, 2).

        ``previous`` (K, 2) are the tracks' positions in the last frame (for the motion model)
        and ``klt_ok`` (K,) whether KLT's checks passed. A track that KLT found where it was,
        and that did not move the frame before, stands still: its alignment is the last one and
        is not redone. With ``depth_m``, a track also fails when its patch has something in front
        of its plane (an occluder enters the patch a frame or two before it covers the centre,
        and KLT would follow it); ``unchanged`` (K,) marks tracks that stand still over depth
        that did not change, which need no such check.

        Returns the refined pixels (K, 2) float32 and (K,) bool: the track holds (tracks without
        a template keep their guess and KLT's verdict).
        """
        s = self.settings
        ids = np.asarray(ids, np.int64)
        pixels = np.asarray(pixels, np.float32).reshape(-1, 2)
        previous = np.asarray(previous, np.float64).reshape(-1, 2)
        out, ok = pixels.copy(), np.asarray(klt_ok, bool).copy()
        sel = np.flatnonzero(self.has(ids))
        if len(sel) == 0:
            return out, ok
        tid = ids[sel]
        A0 = self._A[tid]
        A = np.matmul(self._dA[tid], A0)
        t = pixels[sel].astype(np.float64)
        still = ok[sel] & (np.abs(t - previous[sel]).max(axis=1) < 0.02) & (np.abs(self._v[tid]).max(axis=1) < 0.02)
        t[still], A[still] = previous[sel][still], A0[still]
        good = still.copy()
        resid = np.zeros(len(sel))
        w = self._w[tid]
        wsum = w.sum(axis=1)
        act = np.flatnonzero(~still)
        for _ in range(s.iterations):
            if len(act) == 0:
                break
            wa = w[act]
            cur = self._remap(
                gray, self._warp_grid(A[act], t[act], self._x), cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE
            ).astype(np.float32)
            cur -= np.einsum("kp,kp->k", wa, cur)[:, None] / wsum[act, None]
            rms = np.sqrt(np.einsum("kp,kp->k", wa, cur * cur) / wsum[act])
            err = cur / np.maximum(rms, 1e-6)[:, None] - self._tpl[tid[act]]  # gain and bias removed
            resid[act] = np.sqrt(np.einsum("kp,kp->k", wa, err * err) / wsum[act])
            g = np.matmul(err[:, None, :], self._sd[tid[act]])[:, 0].astype(np.float64)  # SD^T e
            dp = np.matmul(self._hinv[tid[act]], g[..., None])[..., 0]
            # inverse compositional update W <- W o W(dp)^-1, in closed form for affine warps
            b00, b10, b01, b11 = 1 + dp[:, 0], dp[:, 1], dp[:, 2], 1 + dp[:, 3]
            det = b00 * b11 - b01 * b10
            Binv = np.empty((len(act), 2, 2))
            Binv[:, 0, 0], Binv[:, 0, 1], Binv[:, 1, 0], Binv[:, 1, 1] = b11 / det, -b01 / det, -b10 / det, b00 / det
            AB = np.matmul(A[act], Binv)
            t[act] = t[act] - np.matmul(AB, dp[:, 4:, None])[..., 0]
            A[act] = AB
            act = act[np.abs(dp[:, 4:]).max(axis=1) > 0.005]
        moved = ~still
        det = A[:, 0, 0] * A[:, 1, 1] - A[:, 0, 1] * A[:, 1, 0]
        shift = np.linalg.norm(t - pixels[sel], axis=1)
        good[moved] = (
            (resid <= s.max_residual)
            & (det > s.min_area)
            & (det < 1 / s.min_area)
            & (shift <= s.max_shift_px)
            & np.isfinite(t).all(axis=1)
        )[moved]
        if depth_m is not None and np.isfinite(depth_m).any() and good.any():
            check = good if unchanged is None else good & ~(np.asarray(unchanged, bool)[sel] & still)
            gi = np.flatnonzero(check)
            on = self._on_plane(depth_m, A[gi], t[gi], in_front=True)
            m = w[gi] > 0
            off = (m & ~on).sum(axis=1) / np.maximum(m.sum(axis=1), 1)
            good[gi[off > s.max_off_plane]] = False
        # foreshortened: a new template at the aligned position, unwarped, on the current plane
        squeezed = good & moved & ((det < s.rebase_area) | (det * s.rebase_area > 1))
        if depth_m is not None and squeezed.any():
            sq = np.flatnonzero(squeezed)
            eye = np.broadcast_to(np.eye(2), (len(sq), 2, 2))
            w_new = self._on_plane(depth_m, eye, t[sq]).astype(np.float32)
            fine = self._take(tid[sq], gray, eye, t[sq], w_new)
            good[sq[~fine]] = False
            self._has[tid[sq[~fine]]] = False
            A[sq], A0[sq] = np.eye(2), np.eye(2)
            w = w.copy()
            w[sq] = w_new
        # appearance has drifted from the template (shading, foreshortening beyond affine): take
        # it again through the current warp; one small alignment error is copied each time, every
        # ten to twenty frames on a turning link, instead of KLT's bias every frame
        retake = np.flatnonzero(good & moved & ~squeezed & (resid > s.update_residual))
        if len(retake):
            fine = self._take(tid[retake], gray, A[retake], t[retake], w[retake])
            good[retake[~fine]] = False
            self._has[tid[retake[~fine]]] = False
        out[sel[good]] = t[good].astype(np.float32)
        ok[sel] = good
        gm = np.flatnonzero(good & moved)
        self._dA[tid[gm]] = np.matmul(A[gm], np.linalg.inv(A0[gm]))
        self._A[tid[gm]] = A[gm]
        self._v[tid[gm]] = t[gm] - previous[sel[gm]]
        self._v[tid[good & still]] = 0.0
        self._dA[tid[good & still]] = np.eye(2)
        return out, ok
