"""One body's pose from its points, compiled (numba): RANSAC's hypothesis scoring and the
refits on the inliers. The observer scores some thirty three-point Kabsch hypotheses per body
per frame and refits a few times; in numpy each is a dozen calls on arrays of a few dozen
numbers (its pose fits were a fifth of obik-observe's time a frame)."""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True)
def _r2(src, dst, R, t, k):
    """Squared distance of point k of ``src`` moved by (R, t) from its observation in ``dst``."""
    e = 0.0
    for i in range(3):
        d = R[i, 0] * src[k, 0] + R[i, 1] * src[k, 1] + R[i, 2] * src[k, 2] + t[i] - dst[k, i]
        e += d * d
    return e


@njit(cache=True)
def msac_inliers(src, dst, pick, tol2):
    """RANSAC's hypotheses for one body, scored by MSAC: a Kabsch fit of ``src`` to ``dst`` (n, 3)
    on each row of ``pick`` (rounds, 3) point indices; returns the inliers (n,) bool (squared
    residual under ``tol2``) of the hypothesis whose truncated squared residuals sum least
    (the first of equals)."""
    n = len(src)
    best_cost = np.inf
    best = np.zeros(n, np.bool_)
    r2 = np.empty(n)
    H = np.empty((3, 3))
    for k in range(len(pick)):
        cs = np.zeros(3)
        cd = np.zeros(3)
        for m in range(3):
            for i in range(3):
                cs[i] += src[pick[k, m], i] / 3.0
                cd[i] += dst[pick[k, m], i] / 3.0
        H[:] = 0.0
        for m in range(3):
            a, b = pick[k, m], pick[k, m]
            for i in range(3):
                for j in range(3):
                    H[i, j] += (src[a, i] - cs[i]) * (dst[b, j] - cd[j])
        u, _, vt = np.linalg.svd(H)
        R = vt.T @ u.T
        if np.linalg.det(R) < 0:  # a reflection: flip the least axis
            v = vt.T.copy()
            v[:, 2] = -v[:, 2]
            R = v @ u.T
        t = cd - R @ cs
        cost = 0.0
        for m in range(n):
            e = _r2(src, dst, R, t, m)
            r2[m] = e
            cost += min(e, tol2)
        if cost < best_cost:
            best_cost = cost
            for m in range(n):
                best[m] = r2[m] < tol2
    return best


@njit(cache=True)
def kabsch_of(src, dst, use):
    """Rigid (R, t) minimising sum |R src_i + t - dst_i|^2 over the points ``use`` (n,) bool
    (three or more), as :func:`obik_vision.identify.poses.kabsch`."""
    cs = np.zeros(3)
    cd = np.zeros(3)
    m = 0
    for k in range(len(src)):
        if use[k]:
            m += 1
            for i in range(3):
                cs[i] += src[k, i]
                cd[i] += dst[k, i]
    cs /= m
    cd /= m
    H = np.zeros((3, 3))
    for k in range(len(src)):
        if use[k]:
            for i in range(3):
                for j in range(3):
                    H[i, j] += (src[k, i] - cs[i]) * (dst[k, j] - cd[j])
    u, _, vt = np.linalg.svd(H)
    v = vt.T.copy()
    if np.linalg.det(v @ u.T) < 0:  # a reflection: flip the least axis
        v[:, 2] = -v[:, 2]
    R = v @ u.T
    return R, cd - R @ cs


@njit(cache=True)
def within(src, dst, R, t, tol):
    """(n,) bool: the points that (R, t) brings within ``tol`` of their observation."""
    out = np.empty(len(src), np.bool_)
    for k in range(len(src)):
        out[k] = np.sqrt(_r2(src, dst, R, t, k)) < tol
    return out


@njit(cache=True)
def refit(src, dst, best, tol, least):
    """The pose refitted on the inliers ``best`` (n,) bool, and the inliers of the refit taken
    in their place, twice at most (while they change and stay ``least`` or more); returns
    (R, t) fitted to the final inliers, and those."""
    R, t = kabsch_of(src, dst, best)  # (always the fit to the points in best)
    for _ in range(2):
        inl = within(src, dst, R, t, tol)
        if (inl == best).all() or inl.sum() < least:
            break
        best = inl
        R, t = kabsch_of(src, dst, best)
    return R, t, best


@njit(cache=True)
def rms_residual(src, dst, R, t, use):
    """RMS distance of ``R src + t`` from ``dst`` over the points ``use``."""
    s = 0.0
    m = 0
    for k in range(len(src)):
        if use[k]:
            m += 1
            s += _r2(src, dst, R, t, k)
    return np.sqrt(s / m)
