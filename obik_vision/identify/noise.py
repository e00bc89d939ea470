"""Keypoint noise from the data itself: the spread of points that do not move.

The paper suggests measuring the noise on a static scene; a recording usually holds one, the
static background. A static point's positions over time scatter by the noise alone, so its
per-axis temporal variance estimates sigma^2; moving points scatter by orders of magnitude more.
"""

from __future__ import annotations

import numpy as np

from obik_vision.errors import InputError
from obik_vision.identify.settings import DEFAULT_SETTINGS, IdentifySettings


def estimate_noise(
    positions: np.ndarray, visible: np.ndarray, settings: IdentifySettings = DEFAULT_SETTINGS
) -> tuple[float, int]:
    """(sigma per axis in metres, number of static points it came from).

    Parameters
    ----------
    positions : (N, T, 3) float64, metres; NaN where missing
    visible : (N, T) bool
    settings : IdentifySettings
        ``noise``: what counts as static, and the quantile taken.

    Raises
    ------
    InputError
        Fewer than ``noise.min_static_points`` points that stand still (no static background
        in view).
    """
    s = settings.noise
    n_obs = visible.sum(axis=1)
    ok = n_obs >= s.min_static_frames
    p = np.where(visible[..., None], positions, 0.0)
    n = np.maximum(n_obs, 1)[:, None]
    mean = p.sum(axis=1) / n
    ss = (np.where(visible[..., None], p - mean[:, None], 0.0) ** 2).sum(axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        var = np.where(n_obs >= 2, ss.mean(axis=1) / (n_obs - 1), np.nan)
    idx = np.flatnonzero(ok & np.isfinite(var))
    if len(idx) < s.min_static_points:
        raise InputError(
            f"cannot estimate the noise: fewer than {s.min_static_points} points seen in "
            f"{s.min_static_frames} frames or more"
        )
    # Static points scatter by the noise alone, moving ones by centimetres: the two groups are
    # orders of magnitude apart. Static: within static_spread of the least-moving points' variance
    # (floored at 1e-16 m^2, a 10 nm sigma, so that on noise-free data the bound is not zero).
    low = np.quantile(var[idx], s.static_reference_quantile)
    static = idx[var[idx] <= s.static_spread * max(low, 1e-16)]
    if len(static) < s.min_static_points:
        raise InputError(
            f"cannot estimate the noise: only {len(static)} static points (need {s.min_static_points}); "
            "give --noise-mm or --noise calib/FILE.json"
        )
    # Image tracks are not equally noisy (depth, texture, distance): take a high quantile, so that
    # the rigidity test does not call a noisier-than-typical point non-rigid.
    sigma2 = float(np.quantile(var[static], s.noise_quantile))
    return float(np.sqrt(sigma2)), int(len(static))


def estimate_noise_from_pairs(std_m: np.ndarray, settings: IdentifySettings = DEFAULT_SETTINGS) -> float:
    """Sigma per axis from the distances that hold: each point's k-th most rigid partner
    (``noise.partner_rank``).

    On a rigid body a distance varies by the two points' noise alone (variance 2 sigma^2), and
    every point of a body of 4 or more has 3 such partners. This sees the noise of moving points
    too (image tracks on a moving link jitter more than on the static background), and needs no
    static points. A high quantile over points, as above.

    Parameters
    ----------
    std_m : (n, n) float64, distance standard deviations over co-visible frames, NaN untested
    settings : IdentifySettings
    """
    k = settings.noise.partner_rank
    s = np.where(np.eye(len(std_m), dtype=bool), np.nan, std_m)
    s = np.where(np.isfinite(s), s, np.inf)
    kth = np.sort(s, axis=1)[:, k - 1] if s.shape[1] >= k else np.full(len(s), np.inf)
    kth = kth[np.isfinite(kth)]
    if len(kth) < settings.noise.min_static_points:
        raise InputError("cannot estimate the noise: too few points with rigid partners")
    return float(np.sqrt(np.quantile(kth**2 / 2.0, settings.noise.pair_noise_quantile)))
