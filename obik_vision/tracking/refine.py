"""Drift-free track positions: affine alignment of each track's first patch (inverse compositional).

Frame-to-frame KLT with a translation model drifts on a turning surface: each frame's patch is
matched to the last one, and the small bias of a translation fitted to a rotated patch (and of
the background inside a window that straddles a link's edge) is never corrected: a fraction of
a pixel a frame, it adds up over the hundreds of frames a track lives. Here every track keeps
the patch where it was born (its template) and, each frame, the 2D affine warp that maps that
template onto the current image is refined from KLT's translation by Gauss-Newton (Baker and
Matthews' inverse compositional algorithm: the steepest-descent images and the Hessian are the
template's, computed once). The track's position is the warped template centre, tied to the
first sighting, not to the last frame, so errors do not accumulate.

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

from obik_vision.tracking.kernels import gauss_newton_step, warp_positions


def any_finite(image: np.ndarray) -> bool:
    """Whether ``image`` has any finite value (its middle row first: a depth image with readings
    has them nearly everywhere)."""
    return bool(np.isfinite(image[len(image) // 2]).any() or np.isfinite(image).any())


_ADJ_SIGN = np.array([1.0, -1.0, -1.0, 1.0])
_ADJ_ROWS = np.array([3, 1, 2, 0])  # the adjugate of a 2 x 2 matrix, row by row: [a11, -a01, -a10, a00]
_EYE2 = np.eye(2)


def _positions(W: np.ndarray, grid_h: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """x and y ((K, P) float32 each) of homogeneous template points ``grid_h`` (3, P) under the
    affine warps ``W`` (K, 2, 3), as one matrix product."""
    m = (W.reshape(-1, 3) @ grid_h).astype(np.float32).reshape(len(W), 2, grid_h.shape[1])
    return m[:, 0], m[:, 1]


def _inv2(A: np.ndarray) -> np.ndarray:
    """(K, 2, 2) inverses of (K, 2, 2) matrices, in closed form: the adjugate
    [[a11, -a01], [-a10, a00]] over the determinant."""
    a = A.reshape(-1, 4)
    det = a[:, 0] * a[:, 3] - a[:, 1] * a[:, 2]
    return (a[:, _ADJ_ROWS] * _ADJ_SIGN / det[:, None]).reshape(-1, 2, 2)


def _conditioned_inverses(H: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Inverses of the (K, 6, 6) Hessians ``H`` and (K,) bool: well conditioned (the smallest
    eigenvalue at least 1e-7 of the largest, as ``eigvalsh`` finds them; the others' rows unused).

    Eigenvalues cost twice an inverse in the tracker's loop (some 65 us a frame), and nearly
    every Hessian is far from the limit: its inverse, needed anyway, vouches for it. Every
    eigenvalue's size is at least 1 / ||H^-1||_F, and H, a weighted sum of outer products, is
    positive semi-definite but for the float32 rounding of its sums (under 1e-5 of its trace);
    so when trace(H) ||H^-1||_F <= 1e4 every eigenvalue is positive, the largest at most the
    trace and the smallest at least 1e-4 of it, a thousand times the limit. Only the others (a
    few in a thousand, and all of a batch with a singular one) get their eigenvalues: the
    verdicts are the eigenvalues' own.
    """
    try:
        inv = np.linalg.inv(H)
    except np.linalg.LinAlgError:  # a singular Hessian in the batch
        inv = None
    fine = np.zeros(len(H), bool)
    if inv is not None:
        bound = np.trace(H, axis1=1, axis2=2) * np.sqrt(np.square(inv).sum(axis=(1, 2)))
        fine = (bound > 0) & (bound <= 1e4)
        if fine.all():
            return inv, fine
    rest = np.flatnonzero(~fine)
    ev = np.linalg.eigvalsh(H[rest])
    fine[rest] = ~(ev[:, 0] < 1e-7 * ev[:, -1])
    if inv is None:
        inv = np.zeros_like(H)
        inv[fine] = np.linalg.inv(H[fine])
    return inv, fine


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
        its inverse: its surface is turning edge-on, and alignment drifts on the squeezed patch.
    update_residual : float
        Above this residual (same scale) the template is taken again at the aligned position.
    inner_radius_px : int
        A new track with too little of its window on the centre's surface (``min_weight``) takes
        the centre's window of this half-size instead, needing the same fraction of it unmasked
        (0: none; the track then runs without a template, as bare KLT).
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
    inner_radius_px: int = 4


class AffineTemplates:
    """Each track's template and current warp, indexed by track id."""

    def __init__(self, settings: RefineSettings | None = None) -> None:
        self.settings = settings or RefineSettings()
        r = self.settings.radius_px
        g = np.arange(-r, r + 1, dtype=np.float64)
        gy, gx = np.meshgrid(g, g, indexing="ij")
        self._x = np.stack([gx.ravel(), gy.ravel()], axis=1)  # (P, 2) template coordinates
        gb = np.arange(-r - 1, r + 2, dtype=np.float64)
        by, bx = np.meshgrid(gb, gb, indexing="ij")
        self._xb = np.stack([bx.ravel(), by.ravel()], axis=1)  # with a one-pixel border
        # the plane through the centre's neighbourhood: a fixed linear map of its depths
        x, y = self._x[:, 0], self._x[:, 1]
        self._near = (np.abs(x) <= 2) & (np.abs(y) <= 2)
        self._X = np.stack([np.ones_like(x), x, y], axis=1)  # (P, 3)
        self._plane_fit = np.linalg.pinv(self._X[self._near]).T  # (near, 3)
        self._XT = np.ascontiguousarray(self._X.T)
        cap = 1024  # track ids (np.zeros: pages are only taken as they are written)
        p = len(self._x)
        self._xh = np.hstack([self._x, np.ones((p, 1))])  # homogeneous, (P, 3)
        self._xhT = np.ascontiguousarray(self._xh.T)  # (3, P): positions are [A | t] @ xhT
        self._xbhT = np.ascontiguousarray(np.hstack([self._xb, np.ones((len(self._xb), 1))]).T)
        self._w = np.zeros((cap, p), np.float32)  # mask weights
        # per pixel: the steepest-descent images times the inverse Hessian (6), the weight and
        # the weighted template (zero mean, unit RMS over the mask), these two over the sum of
        # the weights, the first and the last less their share of the patch's mean: one product
        # with a patch gives every sum a Gauss-Newton step with gain and bias removed needs
        self._M = np.zeros((cap, 8, p), np.float32)  # (rows of 8 per track, a column per pixel)
        # per track: H^-1 SD^T template (6), the template's weighted mean square (one) and its
        # mean grey level (patches are centred on it before their sums: they keep their precision)
        self._C = np.zeros((cap, 8))
        self._A = np.zeros((cap, 2, 2))  # current linear part of the warp
        self._dA = np.zeros((cap, 2, 2))  # its change over the last frame (constant-rate prediction)
        self._v = np.zeros((cap, 2))  # the last frame's image motion, px
        self._creep = np.zeros((cap, 2))  # KLT's motion of a standing track since its last alignment
        self._has = np.zeros(cap, bool)
        self._need = np.zeros(cap, np.float32)  # fewest unmasked pixels (weight sum) its template needs
        # a patch over a silhouette fails on the whole window; its centre's window of the inner
        # radius may still pin a warp (small links, thin parts)
        ri = self.settings.inner_radius_px
        self._inner = ((np.abs(x) <= ri) & (np.abs(y) <= ri)).astype(np.float32)
        self.opencv_s = 0.0  # time inside OpenCV calls, cumulative (the speed benchmark's floor)

    def _grow(self, n: int) -> None:
        cap = len(self._has)
        if n <= cap:
            return
        new = max(n, 2 * cap)
        for name in ("_w", "_M", "_C", "_A", "_dA", "_v", "_creep", "_has", "_need"):
            a = getattr(self, name)
            b = np.zeros((new,) + a.shape[1:], a.dtype)
            b[:cap] = a
            setattr(self, name, b)

    def has(self, ids: np.ndarray) -> np.ndarray:
        ids = np.asarray(ids, np.int64)
        if len(ids) == 0 or ids.max() < len(self._has):
            return self._has[ids]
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
        c = np.asarray(pixels, np.float32).reshape(-1, 2).astype(np.float64)
        w = self._birth_weights(depth_m, c)
        eye = np.broadcast_to(np.eye(2), (len(ids), 2, 2))
        s = self.settings
        need = np.full(len(ids), s.min_weight * len(self._x), np.float32)
        if s.inner_radius_px > 0:  # too little of the window on the centre's surface: its middle
            small = np.flatnonzero(w.sum(axis=1) < need)
            w[small] *= self._inner
            need[small] = s.min_weight * self._inner.sum()
        ok = self._take(ids, gray, eye, c, w, need)
        self._A[ids] = np.eye(2)
        self._dA[ids] = np.eye(2)
        self._v[ids] = 0.0
        self._creep[ids] = 0.0
        self._has[ids] = ok
        return ok

    def _on_plane(self, depth_m: np.ndarray, A: np.ndarray, t: np.ndarray, in_front: bool = False) -> np.ndarray:
        """(K, P) bool: the template pixels, warped by (A, t), whose depth lies on the plane
        fitted to the depths within two pixels of the centre (False everywhere when the centre's
        depth is missing). With ``in_front``, True where a pixel is NOT in front of the plane
        (beyond the tolerance) instead: an occluder is always nearer the camera; a pixel that
        slipped over the surface's own edge onto the background behind it is not one."""
        s = self.settings
        maps = self._warp_grid(A, t, self._xhT)
        dz = self._remap(depth_m, maps, cv2.INTER_NEAREST, borderValue=np.nan).astype(np.float64)
        zc = dz[:, self._near]
        okc = np.isfinite(zc).all(axis=1)
        coef = np.where(okc[:, None], zc @ self._plane_fit, 0.0)  # (a NaN centre's row: unused)
        plane = coef @ self._XT
        tol = np.maximum(s.plane_tol_m, s.plane_tol_m * coef[:, :1] ** 2)
        if in_front:
            return ~(dz < plane - tol) & okc[:, None]
        return (np.abs(dz - plane) <= tol) & okc[:, None]

    def _birth_weights(self, depth_m: np.ndarray, c: np.ndarray) -> np.ndarray:
        """(K, P) float32 template mask of tracks born at pixels ``c`` (K, 2)."""
        # mask: the template's pixels on the centre's plane (fitted to the depths within two
        # pixels of it); a patch over a box's edge spans two faces, which no affine warp follows
        w = self._on_plane(depth_m, np.broadcast_to(np.eye(2), (len(c), 2, 2)), c).astype(np.float32)
        if not any_finite(depth_m):
            w[:] = 1.0
        return w

    def _take(
        self, ids: np.ndarray, gray: np.ndarray, A: np.ndarray, t: np.ndarray, w: np.ndarray, need: np.ndarray
    ) -> np.ndarray:
        """Sample the templates of ``ids`` from ``gray`` through the warps (A, t) with the masks
        ``w`` (K, P); (K,) bool usable (among others, the mask's weights sum to ``need`` (K,) or more).

        The template lives in its own coordinates (the first sighting's pixel grid): a template
        retaken later is the current image pulled back through the current warp, so the warp
        carries on unchanged.
        """
        s = self.settings
        n = 2 * s.radius_px + 3
        patch = self._remap(gray, self._warp_grid(A, t, self._xbhT), cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        patch = patch.astype(np.float32).reshape(-1, n, n)
        k = len(ids)
        p = len(self._x)
        # the gradient (x, y) by central differences, (K, 2, P)
        g = np.empty((k, 2, n - 2, n - 2), np.float32)
        np.subtract(patch[:, 1:-1, 2:], patch[:, 1:-1, :-2], out=g[:, 0])
        np.subtract(patch[:, 2:, 1:-1], patch[:, :-2, 1:-1], out=g[:, 1])
        g = g.reshape(k, 2, p)
        tpl = patch[:, 1:-1, 1:-1].reshape(k, p)
        wsum = w.sum(axis=1, keepdims=True)
        mean = (w * tpl).sum(axis=1, keepdims=True) / np.maximum(wsum, 1)
        tpl = tpl - mean
        rms = np.sqrt((w * tpl**2).sum(axis=1, keepdims=True) / np.maximum(wsum, 1))
        scale = 1.0 / np.maximum(rms, 1e-6)
        tpl *= scale
        g *= (0.5 * scale)[..., None]
        # steepest-descent images as rows, (K, 6, P): [gx x, gy x, gx y, gy y, gx, gy], and under
        # them the template and ones: one product gives the Hessian, SD^T template and SD^T 1
        sd = np.empty((k, 8, p), np.float32)
        np.multiply(self._xhT[None, :, None, :], g[:, None, :, :], out=sd[:, :6].reshape(k, 3, 2, p))
        sd[:, 6] = tpl
        sd[:, 7] = 1.0
        sdw = sd[:, :6] * w[:, None, :]
        Hs = np.matmul(sdw, sd.transpose(0, 2, 1)).astype(np.float64)  # (K, 6, 8)
        ok = (wsum[:, 0] >= need) & (rms[:, 0] > 2.0)
        hinv = np.zeros((k, 6, 6))
        if ok.any():  # a patch that cannot pin all six warp parameters (an edge, flat texture)
            idx = np.flatnonzero(ok)
            H, fine = _conditioned_inverses(np.ascontiguousarray(Hs[idx, :, :6]))
            ok[idx[~fine]] = False
            hinv[idx[fine]] = H[fine]
        self._w[ids] = w
        self._need[ids] = need
        # the table: H^-1 SD^T with the patch's mean taken out (sum_p M6[p] patch[p] is then
        # H^-1 SD^T (patch - mean)), the weight over the weights' sum (the patch's mean), and
        # the weighted template likewise centred, over the weights' sum
        iw = 1.0 / np.maximum(wsum[:, 0].astype(np.float64), 1)
        wn = (w * iw[:, None]).astype(np.float32)  # the weights that take a patch's mean
        hsd1 = np.matmul(hinv, Hs[..., 7:]).astype(np.float32)  # H^-1 SD^T 1, (K, 6, 1)
        wt = w * tpl
        M = np.empty((k, 8, p), np.float32)
        np.matmul(hinv.astype(np.float32), sdw, out=M[:, :6])
        M[:, :6] -= hsd1 * wn[:, None, :]
        M[:, 6] = wn
        M[:, 7] = (wt - wn * wt.sum(axis=1, keepdims=True)) * iw[:, None]
        self._M[ids] = M
        C = np.empty((k, 8))
        C[:, :6] = np.matmul(hinv, Hs[..., 6:7])[..., 0]  # H^-1 SD^T template
        C[:, 6] = (wt * tpl).sum(axis=1) * iw
        C[:, 7] = mean[:, 0]
        self._C[ids] = C
        return ok

    def predict(self, ids: np.ndarray, pixels: np.ndarray) -> np.ndarray:
        """(K, 2) float32 where tracks ``ids`` at ``pixels`` will be next frame (constant velocity)."""
        ids = np.asarray(ids, np.int64)
        has = self.has(ids)
        v = self._v[np.where(has, ids, 0)] * has[:, None]  # no motion for tracks without a template
        return (np.asarray(pixels, np.float64).reshape(-1, 2) + v).astype(np.float32)

    def _remap(self, image: np.ndarray, maps: tuple[np.ndarray, np.ndarray], interpolation: int, **kw) -> np.ndarray:
        """``image`` sampled at the positions ``maps`` (x and y, each (K, P) float32)."""
        mx, my = maps
        if mx.size == 0:
            return np.zeros(mx.shape, image.dtype)
        t0 = time.perf_counter()
        out = cv2.remap(image, mx, my, interpolation, **kw)
        self.opencv_s += time.perf_counter() - t0
        return out

    def _warp_grid(self, A: np.ndarray, t: np.ndarray, grid_h: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Image positions (x and y, each (K, P) float32) of template points ``grid_h`` (3, P),
        homogeneous, under warps (A, t): [A | t] [x, y, 1]^T, all K in one product."""
        W = np.concatenate([A, t[:, :, None]], axis=2)  # (K, 2, 3)
        return _positions(W, grid_h)

    def _gauss_newton(
        self, gray: np.ndarray, tid: np.ndarray, A: np.ndarray, t: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Inverse compositional Gauss-Newton of the warps (A, t) of templates ``tid`` on ``gray``.

        Each step samples the patches through the warps, removes their gain and bias (zero mean,
        unit RMS over the mask) and takes the step dp = H^-1 SD^T (patch_c / rms - template) of
        the template's own steepest-descent images SD and Hessian H. The mean and RMS are not
        applied pixel by pixel: the step is H^-1 SD^T (patch - mean) / rms - H^-1 SD^T template,
        and the residual's RMS follows likewise from a few sums (the patch's mean and mean
        square, its product with the centred weighted template), all of them but the mean
        square one product of each patch with the track's (8, P) table, whose first rows are
        H^-1 SD^T with the mean's share taken out. A warp stops when its translation step is
        below 0.005 px. OpenCV samples the patches; the rest of each step is one compiled loop
        over the warps still moving (:func:`obik_vision.tracking.kernels.gauss_newton_step`).

        Returns the warps (A, t) and each track's RMS residual at its last step (as a fraction
        of the template's contrast, gain and bias removed).
        """
        C = self._C[tid]
        W = np.concatenate([A, t[:, :, None]], axis=2)  # (k, 2, 3) = [A | t]
        k = len(tid)
        sums = np.zeros((k, 9))  # each warp's at its last step
        rows = np.arange(k)  # the warps still moving (compacted in place by each step)
        mx, my = np.empty((k, self._xhT.shape[1]), np.float32), np.empty((k, self._xhT.shape[1]), np.float32)
        warp_positions(W, self._xhT, mx, my)
        for _ in range(self.settings.iterations):
            t0 = time.perf_counter()
            patch = cv2.remap(gray, mx[:k], my[:k], cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
            self.opencv_s += time.perf_counter() - t0
            k = gauss_newton_step(patch, self._M, self._C, tid, rows[:k], W, sums, self._xhT, mx, my, 0.005)
            if k == 0:
                break
        mean, msq = sums[:, 6], sums[:, 8]
        var = msq - mean * mean
        rms = np.sqrt(np.maximum(var, 1e-12))
        # sum w (patch_c / rms - template)^2 / sum w, from the sums
        r2 = var / (rms * rms) - 2.0 * sums[:, 7] / rms + C[:, 6]
        return W[:, :, :2].copy(), W[:, :, 2].copy(), np.sqrt(np.maximum(r2, 0.0))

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
        is not redone, as long as KLT's motions since that alignment add up to under 0.02 px
        (a surface creeping by less than that a frame is aligned again once it has crept that
        far, instead of being held where it was for ever). With ``depth_m``, a track also fails
        when its patch has something in front of its plane (an occluder enters the patch a
        frame or two before it covers the centre, and KLT would follow it); ``unchanged`` (K,)
        marks tracks that stand still over depth that did not change, which need no such check.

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
        guess, prev = pixels[sel].astype(np.float64), previous[sel]
        step = guess - prev
        creep = self._creep[tid] + step
        # still: KLT's step, the last frame's motion and the creep since the last alignment small
        small = np.abs(np.concatenate([step, self._v[tid], creep], axis=1)) < 0.02
        still = ok[sel] & small.all(axis=1)
        moved = ~still
        mov = np.flatnonzero(moved)
        # the warps: a standing track keeps its last one; a moving one is aligned from its
        # constant-rate prediction
        A, t = self._A[tid], prev.copy()
        good = still.copy()
        if len(mov):
            tm = tid[mov]
            A[mov], t[mov], resid = self._gauss_newton(gray, tm, np.matmul(self._dA[tm], A[mov]), guess[mov])
            Am, tmv = A[mov], t[mov]
            det = Am[:, 0, 0] * Am[:, 1, 1] - Am[:, 0, 1] * Am[:, 1, 0]
            d = tmv - guess[mov]
            shift = np.sqrt((d * d).sum(axis=1))
            good[mov] = (
                (resid <= s.max_residual)
                & (det > s.min_area)
                & (det < 1 / s.min_area)
                & (shift <= s.max_shift_px)
                & np.isfinite(tmv).all(axis=1)
            )
        if depth_m is not None and good.any() and any_finite(depth_m):
            if unchanged is None:
                check = good
            else:
                unchanged = np.asarray(unchanged, bool)
                check = good & ~(unchanged[sel] & still)
            gi = np.flatnonzero(check)
            on = self._on_plane(depth_m, A[gi], t[gi], in_front=True)
            m = self._w[tid[gi]] > 0
            off = (m & ~on).sum(axis=1) / np.maximum(m.sum(axis=1), 1)
            good[gi[off > s.max_off_plane]] = False
        # appearance has drifted from the template (shading, foreshortening beyond affine): take
        # it again through the current warp; one small alignment error is copied each time, every
        # ten to twenty frames on a turning link, instead of KLT's bias every frame
        if len(mov):
            retake = mov[good[mov] & (resid > s.update_residual)]
            if len(retake):
                tr = tid[retake]
                fine = self._take(tr, gray, A[retake], t[retake], self._w[tr], self._need[tr])
                good[retake[~fine]] = False
                self._has[tid[retake[~fine]]] = False
        out[sel[good]] = t[good].astype(np.float32)
        ok[sel] = good
        gm = np.flatnonzero(good & moved)
        tg, Ag = tid[gm], A[gm]
        self._dA[tg] = np.matmul(Ag, _inv2(self._A[tg]))
        self._A[tg] = Ag
        self._v[tg] = t[gm] - prev[gm]
        self._creep[tg] = 0.0
        gs = good & still
        ts = tid[gs]
        self._v[ts] = 0.0
        self._dA[ts] = _EYE2
        self._creep[ts] = creep[gs]
        return out, ok
