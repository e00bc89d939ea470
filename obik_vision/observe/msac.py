"""RANSAC's hypothesis scoring for one body's pose, compiled (numba): the observer scores some
thirty three-point Kabsch hypotheses per body per frame, and in numpy each is a dozen calls on
arrays of a few dozen numbers."""

from __future__ import annotations

import numpy as np
from numba import njit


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
            e = 0.0
            for i in range(3):
                d = R[i, 0] * src[m, 0] + R[i, 1] * src[m, 1] + R[i, 2] * src[m, 2] + t[i] - dst[m, i]
                e += d * d
            r2[m] = e
            cost += min(e, tol2)
        if cost < best_cost:
            best_cost = cost
            for m in range(n):
                best[m] = r2[m] < tol2
    return best
