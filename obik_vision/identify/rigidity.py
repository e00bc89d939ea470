"""The rigidity test (paper eqs. 1-3): pairwise distance statistics and dissimilarities.

The statistics are computed from the moments of the squared distance,
``d_ijk^2 = |p_ik|^2 + |p_jk|^2 - 2 p_ik . p_jk``, whose sums over the co-visible frames are
matrix products of (N, T) feature arrays: O(N^2 T) multiply-adds in BLAS, with memory bounded by
row blocks of (block, N) accumulators, instead of materialising all N^2 T distances. The mean
and variance of the distance follow by the delta method (``var d ~ var d^2 / 4 d^2``), exact to
first order in sigma / d. Positions are centred per frame first, which leaves distances
unchanged and keeps the sums well conditioned.
"""

from __future__ import annotations

import numpy as np
from scipy import stats

from obik_vision.identify.settings import DEFAULT_SETTINGS, IdentifySettings
from obik_vision.identify.types import Dissimilarity, PairStats

# Memory for one block of pair moments, bytes: a bound on the work's footprint, not a tuned
# threshold (every block size gives the same statistics), so it is no setting.
_BLOCK_BYTES = 64 * 2**20


def _features(positions: np.ndarray, visible: np.ndarray) -> dict[str, np.ndarray]:
    """(N, T) feature arrays, zero where not visible, of per-frame centred positions."""
    o = visible.astype(np.float64)
    p = np.where(visible[..., None], positions, 0.0)
    n_vis = np.maximum(o.sum(axis=0), 1.0)
    centre = p.sum(axis=0) / n_vis[:, None]  # (T, 3)
    p = np.where(visible[..., None], p - centre[None], 0.0)
    a = (p**2).sum(axis=2)
    f = {"o": o, "a": a, "a2": a**2}
    for i in range(3):
        f[f"x{i}"] = p[..., i]
        f[f"ax{i}"] = a * p[..., i]
        for j in range(i, 3):
            f[f"x{i}x{j}"] = p[..., i] * p[..., j]
    return f


def _block_moments(f: dict[str, np.ndarray], rows: slice) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """For rows i of the block and all j: (T_ij, sum d^2, sum d^4) over co-visible frames."""

    def mm(left: str, right: str) -> np.ndarray:
        return f[left][rows] @ f[right].T

    n = mm("o", "o")
    g = sum(mm(f"x{i}", f"x{i}") for i in range(3))
    s1 = mm("a", "o") + mm("o", "a") - 2 * g
    g2 = sum((1.0 if i == j else 2.0) * mm(f"x{i}x{j}", f"x{i}x{j}") for i in range(3) for j in range(i, 3))
    ag = sum(mm(f"ax{i}", f"x{i}") for i in range(3))
    ga = sum(mm(f"x{i}", f"ax{i}") for i in range(3))
    s2 = mm("a2", "o") + mm("o", "a2") + 2 * mm("a", "a") + 4 * g2 - 4 * ag - 4 * ga
    return n, s1, s2


def shared_frame_counts(visible: np.ndarray) -> np.ndarray:
    """(N, N) int64 number of frames where both points are visible."""
    o = visible.astype(np.float64)
    return np.rint(o @ o.T).astype(np.int64)


def exclude_points(counts: np.ndarray, min_shared: int = DEFAULT_SETTINGS.rigidity.min_shared_frames) -> np.ndarray:
    """(N,) bool: points kept after greedily dropping those short of shared frames.

    Repeatedly drop the point that shares fewer than ``min_shared`` frames with the most other
    kept points, until every kept pair qualifies. (Dropping all offenders at once would let one
    never-seen point exclude everything.)
    """
    short = counts < min_shared
    np.fill_diagonal(short, False)
    keep = np.ones(len(counts), bool)
    bad = short.sum(axis=1)
    while bad[keep].max(initial=0) > 0:
        worst = np.flatnonzero(keep)[np.argmax(bad[keep])]
        keep[worst] = False
        bad -= short[:, worst]
    return keep


def pair_stats(
    positions: np.ndarray, visible: np.ndarray, settings: IdentifySettings = DEFAULT_SETTINGS, exclude: bool = True
) -> PairStats:
    """Distance mean and standard deviation for every pair of points, over co-visible frames.

    Parameters
    ----------
    positions : (N, T, 3) float64
        Keypoint positions, metres; NaN where missing.
    visible : (N, T) bool
    settings : IdentifySettings
        ``rigidity.min_shared_frames``: fewest co-visible frames a kept pair must have.
    exclude : bool
        Apply the paper's exclusion (:func:`exclude_points`); without it every point seen in
        ``rigidity.min_shared_frames`` frames is used, and a pair that shares fewer is left
        untested (tracklets, most of which never meet: see ``identify.tracklets``).
    """
    n_pts, n_frames = visible.shape
    counts = shared_frame_counts(visible)
    min_shared = settings.rigidity.min_shared_frames
    used = exclude_points(counts, min_shared) if exclude else np.diag(counts) >= min_shared
    mean = np.full((n_pts, n_pts), np.nan)
    std = np.full((n_pts, n_pts), np.nan)
    f = _features(positions, visible)
    block = max(1, min(n_pts, _BLOCK_BYTES // max(1, 8 * n_pts * 6)))
    for start in range(0, n_pts, block):
        rows = slice(start, min(n_pts, start + block))
        n, s1, s2 = _block_moments(f, rows)
        with np.errstate(invalid="ignore", divide="ignore"):
            m2 = s1 / n  # mean of d^2
            var2 = np.maximum(s2 - n * m2**2, 0.0) / (n - 1)  # sample variance of d^2
            ok = n >= 2
            mean[rows] = np.where(ok, np.sqrt(np.maximum(m2 - var2 / (4 * m2), 0.0)), np.nan)
            std[rows] = np.where(ok, np.sqrt(var2 / (4 * np.maximum(m2, 1e-12))), np.nan)
    np.fill_diagonal(mean, 0.0)
    np.fill_diagonal(std, 0.0)
    return PairStats(used=used, counts=counts, mean_m=mean, std_m=std)


def point_noise(
    ps: PairStats, sigma_m: float | np.ndarray, settings: IdentifySettings = DEFAULT_SETTINGS
) -> np.ndarray:
    """(n,) noise per axis of every used point: the larger of ``sigma_m`` (one figure, or each
    used point's own, (n,): the noise at its depth, see ``noise.NoiseModel``) and its own.

    Image tracks are not equally noisy: a corner on the static background holds still while one
    on a turning link jitters with the link's motion and its depth, and one global sigma, which
    the many still points set, then calls a link's own points non-rigid. A point's own noise is
    read from its k-th most rigid partner (``noise.partner_rank``: a point of a body of 4 or
    more has 3 partners whose distance varies by the two points' noise alone, variance about
    2 sigma_i^2); it only ever raises the global sigma, so a point as noisy as the global
    estimate is tested on the global sigma.
    """
    k = settings.noise.partner_rank
    floor = settings.rigidity.sigma_floor_m
    idx = np.flatnonzero(ps.used)
    s = ps.std_m[np.ix_(idx, idx)].copy()
    np.fill_diagonal(s, np.nan)
    s = np.where(np.isfinite(s), s, np.inf)
    kth = np.sort(s, axis=1)[:, k - 1] if s.shape[1] >= k else np.full(len(idx), np.inf)
    own = np.where(np.isfinite(kth), kth / np.sqrt(2.0), 0.0)
    return np.maximum(own, np.maximum(sigma_m, floor))


def dissimilarities(
    ps: PairStats,
    sigma_m: float,
    point_sigma_m: np.ndarray | None = None,
    settings: IdentifySettings = DEFAULT_SETTINGS,
) -> Dissimilarity:
    """The paper's two dissimilarities and the family-wise surprise, over the used points.

    Parameters
    ----------
    ps : PairStats
    sigma_m : float
        Keypoint noise per axis, metres (floored at ``rigidity.sigma_floor_m``).
    point_sigma_m : (n,) float, optional
        Each used point's own noise (see :func:`point_noise`); a pair's distance then has
        variance sigma_i^2 + sigma_j^2 instead of 2 sigma^2.
    settings : IdentifySettings
        ``rigidity``: the noise floor, and the shared frames a pair needs to be tested.
    """
    floor = settings.rigidity.sigma_floor_m
    idx = np.flatnonzero(ps.used)
    sigma = max(float(sigma_m), floor)
    s = ps.std_m[np.ix_(idx, idx)]
    n = ps.counts[np.ix_(idx, idx)].astype(float)
    nu = np.maximum(n - 1, 1.0)
    if point_sigma_m is None:
        var0 = np.full(s.shape, 2 * sigma**2)
    else:
        ps2 = np.maximum(np.asarray(point_sigma_m, float), floor) ** 2
        var0 = ps2[:, None] + ps2[None, :]
    with np.errstate(invalid="ignore", divide="ignore"):
        # the paper's F-test, with the distance's noise variance 2 sigma^2 (not sigma^2), so that
        # same-body pairs centre near 0.5 as the paper describes
        q_paper = stats.f.cdf(s**2 / var0, nu, nu)
        # Under H0 (same body) s^2 nu / (2 sigma^2) ~ chi^2(nu): the distance of two points,
        # each with sigma per axis, has variance 2 sigma^2 (sigma_i^2 + sigma_j^2 per point).
        log_p = stats.chi2.logsf(nu * s**2 / var0, nu)
    n_pairs = max(1, len(idx) * (len(idx) - 1) // 2)
    surprise = -log_p / np.log(10) - np.log10(n_pairs)
    untested = n < settings.rigidity.min_shared_frames
    surprise[untested] = np.nan  # neither rigid nor not: no evidence
    q_paper[untested] = np.nan
    for m in (q_paper, surprise):
        np.fill_diagonal(m, 0.0 if m is q_paper else -np.log10(n_pairs))
    return Dissimilarity(std_m=s, q_paper=q_paper, surprise=surprise, sigma_m=sigma)
