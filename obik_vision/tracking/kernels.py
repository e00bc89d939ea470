"""Compiled inner loops of the tracker (numba): the alignment's Gauss-Newton arithmetic.

Each Gauss-Newton step of the alignment does a few hundred multiply-adds per track, over some
40 tracks: as numpy calls on (K, 8, P) arrays that is a dozen calls a step, and their fixed cost
(a few microseconds each, three times that right after OpenCV has flushed the caches) is most of
the step. Here the step is one compiled loop over the tracks, reading their tables in place
(no gather); OpenCV still samples the patches (``cv2.remap``). Compiled once per machine and
cached beside the module (``cache=True``); a few seconds the first time.
"""

from __future__ import annotations

import numpy as np
from numba import njit

# reassociation lets LLVM vectorise the sums; no finite-math assumption (NaN tests stay exact)
_FAST = {"reassoc", "contract"}


@njit(cache=True, fastmath=_FAST)
def warp_positions(W: np.ndarray, grid_h: np.ndarray, mx: np.ndarray, my: np.ndarray) -> None:
    """x and y (written into ``mx``, ``my``, (K, P) float32) of the homogeneous template points
    ``grid_h`` (3, P) under the affine warps ``W`` (K, 2, 3)."""
    for k in range(W.shape[0]):
        a, b, c = W[k, 0, 0], W[k, 0, 1], W[k, 0, 2]
        d, e, f = W[k, 1, 0], W[k, 1, 1], W[k, 1, 2]
        for p in range(grid_h.shape[1]):
            x, y = grid_h[0, p], grid_h[1, p]
            mx[k, p] = np.float32(a * x + b * y + c)
            my[k, p] = np.float32(d * x + e * y + f)


@njit(cache=True, fastmath=_FAST)
def gauss_newton_step(
    patch: np.ndarray,
    M: np.ndarray,
    C: np.ndarray,
    tid: np.ndarray,
    rows: np.ndarray,
    W: np.ndarray,
    sums: np.ndarray,
    grid_h: np.ndarray,
    mx: np.ndarray,
    my: np.ndarray,
    stop_px: float,
) -> int:
    """One inverse compositional Gauss-Newton step of the warps still moving.

    Parameters
    ----------
    patch : (n, P) uint8, the patches of the warps ``rows[:n]`` sampled through them
    M : (N, 8, P) float32, C : (N, 8) float64, every track's table (``AffineTemplates._M``, ``_C``)
    tid : (K,) int64, the track of each warp
    rows : (n,) int64, the warps (rows of ``W``) this step; compacted in place to those still
        moving (the first m)
    W : (K, 2, 3) float64, the warps [A | t], updated in place
    sums : (K, 9) float64, each warp's sums at its last step (written)
    grid_h : (3, P) float64, the template's homogeneous points
    mx, my : (n, P) float32, the next step's sampling positions of the warps still moving (the
        first m rows written)
    stop_px : float, a warp stops when both translation steps are at most this

    Returns
    -------
    m : int, the warps still moving
    """
    n, P = patch.shape
    cur = np.empty(P, np.float32)
    acc = np.empty(9)
    m = 0
    for i in range(n):
        r = rows[i]
        k = tid[r]
        level = np.float32(C[k, 7])
        for p in range(P):
            cur[p] = np.float32(patch[i, p]) - level
        for j in range(8):
            s = 0.0
            for p in range(P):
                s += M[k, j, p] * cur[p]
            acc[j] = s
        s = 0.0
        for p in range(P):
            s += cur[p] * cur[p] * M[k, 6, p]
        acc[8] = s
        for j in range(9):
            sums[r, j] = acc[j]
        mean = acc[6]
        rms = np.sqrt(max(acc[8] - mean * mean, 1e-12))
        p0 = acc[0] / rms - C[k, 0]
        p1 = acc[1] / rms - C[k, 1]
        p2 = acc[2] / rms - C[k, 2]
        p3 = acc[3] / rms - C[k, 3]
        p4 = acc[4] / rms - C[k, 4]
        p5 = acc[5] / rms - C[k, 5]
        # W <- W o W(dp)^-1: A <- A B^-1, t <- t - A B^-1 dt, B = I + [[p0, p2], [p1, p3]]
        det = (1.0 + p0) * (1.0 + p3) - p1 * p2
        b00, b01 = (1.0 + p3) / det, -p2 / det
        b10, b11 = -p1 / det, (1.0 + p0) / det
        a00, a01, a10, a11 = W[r, 0, 0], W[r, 0, 1], W[r, 1, 0], W[r, 1, 1]
        n00 = a00 * b00 + a01 * b10
        n01 = a00 * b01 + a01 * b11
        n10 = a10 * b00 + a11 * b10
        n11 = a10 * b01 + a11 * b11
        W[r, 0, 0], W[r, 0, 1], W[r, 1, 0], W[r, 1, 1] = n00, n01, n10, n11
        W[r, 0, 2] -= n00 * p4 + n01 * p5
        W[r, 1, 2] -= n10 * p4 + n11 * p5
        if abs(p4) > stop_px or abs(p5) > stop_px:
            rows[m] = r
            c0, c1 = W[r, 0, 2], W[r, 1, 2]
            for p in range(P):
                x, y = grid_h[0, p], grid_h[1, p]
                mx[m, p] = np.float32(n00 * x + n01 * y + c0)
                my[m, p] = np.float32(n10 * x + n11 * y + c1)
            m += 1
    return m


@njit(cache=True, fastmath=_FAST)
def _plane(
    s1: float, su: float, sv: float, suu: float, suv: float, svv: float, sz: float, suz: float, svz: float
) -> tuple[float, float, float]:
    """The plane z = c0 + c1 du + c2 dv from its normal equations' sums,
    [s1 su sv; su suu suv; sv suv svv] c = [sz suz svz], by the adjugate (a tiny ridge, as
    numpy's least squares had)."""
    s1 += 1e-9
    suu += 1e-9
    svv += 1e-9
    m00 = suu * svv - suv * suv
    m01 = sv * suv - su * svv
    m02 = su * suv - sv * suu
    det = s1 * m00 + su * m01 + sv * m02
    m11 = s1 * svv - sv * sv
    m12 = su * sv - s1 * suv
    m22 = s1 * suu - su * su
    c0 = (m00 * sz + m01 * suz + m02 * svz) / det
    c1 = (m01 * sz + m11 * suz + m12 * svz) / det
    c2 = (m02 * sz + m12 * suz + m22 * svz) / det
    return c0, c1, c2


@njit(cache=True, fastmath=_FAST)
def sample_depth_windows(
    depth: np.ndarray,
    pixels: np.ndarray,
    r: int,
    edge_tol_m: float,
    min_tol_m: float,
    min_valid_fraction: float,
    fit_depth: bool,
    out: np.ndarray,
) -> None:
    """:func:`obik_vision.tracking.backproject.sample_depth`'s windows, one pixel at a time.

    ``depth`` (H, W) metres (NaN, 0 or inf: no reading), ``pixels`` (K, 2) float64 (u, v),
    ``out`` (K,) float64 written: the depth, or NaN where the window is not one surface (the
    plane z = a + b du + c dv fitted to its valid depths by least squares) or the pixel too near
    the border.
    """
    h, w = depth.shape
    n = 2 * r + 2  # the window's side: the 2x2 bilinear cell and r around it
    win = np.empty((n, n))
    valid = np.empty((n, n), np.bool_)
    for i in range(pixels.shape[0]):
        u, v = pixels[i, 0], pixels[i, 1]
        out[i] = np.nan
        if not (u >= r and v >= r and u <= w - 1 - r - 1 and v <= h - 1 - r - 1):
            continue
        u0, v0 = int(np.floor(u)), int(np.floor(v))
        # the plane's normal equations over the valid depths (offsets about the cell's corner)
        s1 = su = sv = suu = suv = svv = 0.0
        sz = suz = svz = 0.0
        for a in range(n):
            dv = float(a - r)
            for b in range(n):
                du = float(b - r)
                z = float(depth[v0 - r + a, u0 - r + b])
                ok = z > 0.0 and z < np.inf
                win[a, b] = z
                valid[a, b] = ok
                if ok:
                    s1 += 1.0
                    su += du
                    sv += dv
                    suu += du * du
                    suv += du * dv
                    svv += dv * dv
                    sz += z
                    suz += du * z
                    svz += dv * z
        if s1 < min_valid_fraction * n * n:
            continue
        c0, c1, c2 = _plane(s1, su, sv, suu, suv, svv, sz, suz, svz)
        spread = 0.0
        for a in range(n):
            for b in range(n):
                if valid[a, b]:
                    e = abs(win[a, b] - (c0 + c1 * (b - r) + c2 * (a - r)))
                    if e > spread:
                        spread = e
        tol = max(edge_tol_m * c0 * c0, min_tol_m) / 2.0
        if not spread <= tol:
            continue
        fu, fv = u - u0, v - v0
        if fit_depth:
            out[i] = c0 + c1 * fu + c2 * fv
            continue
        if not (valid[r, r] and valid[r, r + 1] and valid[r + 1, r] and valid[r + 1, r + 1]):
            continue
        gu = 1.0 - fu
        out[i] = (1.0 - fv) * (gu * win[r, r] + fu * win[r, r + 1]) + fv * (gu * win[r + 1, r] + fu * win[r + 1, r + 1])


@njit(cache=True, fastmath=_FAST)
def _continuous(depth: np.ndarray, u0: int, v0: int, r: int, step_m: float) -> bool:
    """Whether the window about the cell (u0, v0) is all valid, with no two neighbouring depths
    more than ``step_m`` apart."""
    n = 2 * r + 2
    for a in range(n):
        for b in range(n):
            z = depth[v0 - r + a, u0 - r + b]
            if not (z > 0.0 and z < np.inf):
                return False
            if b > 0 and abs(z - depth[v0 - r + a, u0 - r + b - 1]) > step_m:
                return False
            if a > 0 and abs(z - depth[v0 - r + a - 1, u0 - r + b]) > step_m:
                return False
    return True


@njit(cache=True, fastmath=_FAST)
def near_surface_depths(
    depth: np.ndarray,
    pixels: np.ndarray,
    r: int,
    edge_tol_m: float,
    min_tol_m: float,
    min_near_fraction: float,
    gap_m: float,
    side_slack_px: float,
    out: np.ndarray,
) -> None:
    """Depth where :func:`sample_depth_windows` found no single plane: the nearer surface at a
    depth edge, or the surface itself at a crease (``out`` (K,) written, NaN where neither).

    A link's corners are the best features a plain link has: against what lies behind it, its
    window is two surfaces; where three of its faces meet, one surface that is not a plane.

    - Edge: the window's valid depths are split at their largest gap (at least ``gap_m``, or
      the plane tolerance six times over). The nearer side must fill ``min_near_fraction`` of
      the window and be one plane (as in :func:`sample_depth_windows`), and the sub-pixel
      position must be on its side of the edge: no farther from the nearer surface's pixels
      than from the farther one's, give or take ``side_slack_px`` (a background corner beside a
      link's edge is the background's). The depth is that plane's at the position.
    - Crease: no gap, and no two neighbouring pixels of the window apart by half of it: the
      surface is continuous, so the bilinear depth of the pixel's cell is its depth.
    """
    h, w = depth.shape
    n = 2 * r + 2
    zs = np.empty(n * n)
    us = np.empty(n * n)
    vs = np.empty(n * n)
    for i in range(pixels.shape[0]):
        u, v = pixels[i, 0], pixels[i, 1]
        out[i] = np.nan
        if not (u >= r and v >= r and u <= w - 1 - r - 1 and v <= h - 1 - r - 1):
            continue
        u0, v0 = int(np.floor(u)), int(np.floor(v))
        fu, fv = u - u0, v - v0
        m = 0
        for a in range(n):
            for b in range(n):
                z = float(depth[v0 - r + a, u0 - r + b])
                if z > 0.0 and z < np.inf:
                    zs[m] = z
                    us[m] = b - r
                    vs[m] = a - r
                    m += 1
        if m < min_near_fraction * n * n:
            continue
        srt = np.sort(zs[:m])
        gap, cut = 0.0, 0.0
        for k in range(m - 1):
            d = srt[k + 1] - srt[k]
            if d > gap:
                gap, cut = d, 0.5 * (srt[k + 1] + srt[k])
        near_z = srt[0]
        tol = max(edge_tol_m * near_z * near_z, min_tol_m) / 2.0
        jump = max(gap_m, 6.0 * tol)
        if gap < jump:
            if _continuous(depth, u0, v0, r, 0.5 * jump):
                z00, z01 = depth[v0, u0], depth[v0, u0 + 1]
                z10, z11 = depth[v0 + 1, u0], depth[v0 + 1, u0 + 1]
                out[i] = (1.0 - fv) * ((1.0 - fu) * z00 + fu * z01) + fv * ((1.0 - fu) * z10 + fu * z11)
            continue
        s1 = su = sv = suu = suv = svv = sz = suz = svz = 0.0
        d_near = d_far = np.inf  # squared distances to the nearest pixel of each surface
        for k in range(m):
            d = (us[k] - fu) ** 2 + (vs[k] - fv) ** 2
            if zs[k] < cut:
                d_near = min(d_near, d)
            else:
                d_far = min(d_far, d)
        for k in range(m):
            if zs[k] < cut:
                du, dv, z = us[k], vs[k], zs[k]
                s1 += 1.0
                su += du
                sv += dv
                suu += du * du
                suv += du * dv
                svv += dv * dv
                sz += z
                suz += du * z
                svz += dv * z
        if np.sqrt(d_near) > np.sqrt(d_far) + side_slack_px or s1 < min_near_fraction * n * n:
            continue
        c0, c1, c2 = _plane(s1, su, sv, suu, suv, svv, sz, suz, svz)
        spread = 0.0
        for k in range(m):
            if zs[k] < cut:
                e = abs(zs[k] - (c0 + c1 * us[k] + c2 * vs[k]))
                if e > spread:
                    spread = e
        if spread <= tol:
            out[i] = c0 + c1 * fu + c2 * fv
