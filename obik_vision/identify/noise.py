"""Keypoint noise from the data itself: the spread of points that do not move.

The paper suggests measuring the noise on a static scene; a recording usually holds one, the
static background. A static point's positions over time scatter by the noise alone, so its
per-axis temporal variance estimates sigma^2; moving points scatter far more. The static set is
found by iterating: start from the least-moving points, keep those whose variance is consistent
with the current estimate (chi-square, 0.1% two-sided), re-estimate.
"""

from __future__ import annotations

import numpy as np
from scipy import stats

from obik_vision.errors import InputError

MIN_STATIC_POINTS = 4


def estimate_noise(positions: np.ndarray, visible: np.ndarray) -> tuple[float, int]:
    """(sigma per axis in metres, number of static points it came from).

    Parameters
    ----------
    positions : (N, T, 3) float64, metres; NaN where missing
    visible : (N, T) bool

    Raises
    ------
    InputError
        Fewer than 4 points that stand still (no static background in view).
    """
    n_obs = visible.sum(axis=1)
    ok = n_obs >= 3
    p = np.where(visible[..., None], positions, 0.0)
    n = np.maximum(n_obs, 1)[:, None]
    mean = p.sum(axis=1) / n
    ss = (np.where(visible[..., None], p - mean[:, None], 0.0) ** 2).sum(axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        var = np.where(n_obs >= 2, ss.mean(axis=1) / (n_obs - 1), np.nan)
    idx = np.flatnonzero(ok & np.isfinite(var))
    if len(idx) < MIN_STATIC_POINTS:
        raise InputError("cannot estimate the noise: fewer than 4 points seen in 3 frames or more")
    order = idx[np.argsort(var[idx])]
    static = order[: max(MIN_STATIC_POINTS, len(order) // 10)]
    for _ in range(20):
        dof = 3 * (n_obs[static] - 1)
        sigma2 = float((var[static] * dof).sum() / dof.sum())
        dof_all = 3 * (n_obs[idx] - 1)
        hi = stats.chi2.ppf(0.999, dof_all) / dof_all
        new = idx[var[idx] <= sigma2 * hi]
        if set(new.tolist()) == set(static.tolist()):
            break
        static = new
    if len(static) < MIN_STATIC_POINTS:
        raise InputError(
            f"cannot estimate the noise: only {len(static)} static points (need {MIN_STATIC_POINTS}); "
            "give --noise-mm or --noise calib/FILE.json"
        )
    return float(np.sqrt(sigma2)), int(len(static))
