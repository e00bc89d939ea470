"""Wrong observations found before clustering, from the distances that hold most of the time.

A wrong descriptor match puts a track, in one frame, anywhere in the scene. The rigidity test's
moments (``rigidity.pair_stats``) see every such frame of either point: with a twentieth of the
observations wrong, every track has a few, every pair involving it looks non-rigid, and no body
is found; one wrong observation costs its whole track. So before the moments are taken:

1. **Robust pair statistics.** For every pair, over the frames both are seen (at most
   ``outliers.max_frames`` of them, evenly spaced), the distance's *mode*: the shortest interval
   holding ``outliers.mode_fraction`` of its values, its centre the pair's distance; and its
   scale, the median absolute deviation of the values near the mode (``outliers.band`` times
   that interval's width). A rigid pair's distance sits at one value in every frame where neither point is
   wrong, and that value holds the densest quarter of the frames as long as a quarter or more
   are clean for both points (true up to half of the observations wrong); a moving pair's
   distance sweeps a range and has no such peak. Means, medians and MADs break down far
   earlier: with 35% wrong observations, 58% of a pair's frames hold at least one; near the
   mode, the wrong values are a few percent.
2. **Each observation judged by its rigid partners.** A point's partners are the
   ``outliers.partners`` points whose distance to it has the smallest scale (at most
   ``outliers.partner_scale_ratio`` times the ``outliers.min_agree``-th smallest), among them
   those that hold their mode in most frames (a support of ``outliers.partner_support_ratio``
   times the best's: a pair across a joint that rested a while has a narrow mode too, but holds
   it less). In a frame,
   the observation is wrong when fewer than ``outliers.min_agree`` of the partners seen there
   are at their mode distance (within ``outliers.gate`` times its scale),
   or, where fewer are seen, not every one of them. A right observation disagrees only with
   partners wrong in that frame; a wrong one, a point anywhere in the scene, agrees by chance
   with almost none. Three agreeing distances fix a point relative to a body (up to a mirror
   image).
3. A point that disagrees with its partners in most frames is not judged at all: its partners
   are not its body (a lone point, or one on a small link), and later steps decide about it.

The observations found wrong are set unseen: they cost themselves, not their track.
"""

from __future__ import annotations

import warnings

import numpy as np

from obik_vision.identify.settings import DEFAULT_SETTINGS, IdentifySettings

# Memory for one block of per-frame distances, bytes: a bound on the footprint, not a tuned
# threshold (every block size gives the same result), so it is no setting.
_BLOCK_BYTES = 64 * 2**20
# A Gaussian's median absolute deviation in standard deviations' units (a constant of the
# normal distribution, no setting).
_MAD_TO_SIGMA = 1.4826


def _sample_frames(visible: np.ndarray, max_frames: int) -> np.ndarray:
    """Indices of at most ``max_frames`` frames, evenly spaced over those where anything is seen."""
    frames = np.flatnonzero(visible.any(axis=0))
    if len(frames) <= max_frames:
        return frames
    return frames[np.unique(np.linspace(0, len(frames) - 1, max_frames).round().astype(int))]


def _gate_floor(settings: IdentifySettings) -> float:
    """The narrowest gate: that of the noise floor (exact data, poses' points)."""
    return settings.outliers.gate * np.sqrt(2.0) * settings.rigidity.sigma_floor_m


def distance_modes(
    positions: np.ndarray, visible: np.ndarray, settings: IdentifySettings = DEFAULT_SETTINGS
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(N, N) mode, scale and support of every pair's distance (see the module); NaN where the
    pair is seen together in fewer than ``outliers.min_frames`` of the sampled frames.

    The mode is the centre of the shortest interval holding ``outliers.mode_fraction`` of the
    pair's distances; the scale, a standard deviation, from the median absolute deviation of
    the distances within ``outliers.band`` times that interval's width of the mode; metres. The
    support is the fraction of the frames within ``outliers.gate`` scales of the mode.
    """
    s = settings.outliers
    frames = _sample_frames(visible, s.max_frames)
    n_all = len(visible)
    # only points seen in min_frames of the sampled frames can be in a pair that is: the rest
    # (image tracks that live a frame or two, thousands of them in a blurred recording) would
    # cost N^2 T sorting for nothing
    idx = np.flatnonzero(visible[:, frames].sum(axis=1) >= s.min_frames)
    p = np.where(visible[idx][:, frames, None], positions[idx][:, frames], np.nan)
    n_pts, n_f = p.shape[:2]
    mode = np.full((n_pts, n_pts), np.nan)
    scale = np.full((n_pts, n_pts), np.nan)
    support = np.full((n_pts, n_pts), np.nan)
    block = max(1, min(n_pts, _BLOCK_BYTES // max(1, 8 * n_pts * n_f * 3)))
    for start in range(0, n_pts, block):
        rows = slice(start, min(n_pts, start + block))
        d = np.sort(np.linalg.norm(p[rows, None] - p[None], axis=3), axis=2)  # NaN last
        n = np.isfinite(d).sum(axis=2)
        h = np.maximum(2, np.ceil(s.mode_fraction * n).astype(int))  # values in the window
        lo_idx = np.arange(n_f)
        hi_idx = lo_idx[None, None, :] + h[..., None] - 1
        valid = hi_idx < n[..., None]
        hi = np.take_along_axis(d, np.minimum(hi_idx, n_f - 1), axis=2)
        width = np.where(valid, hi - d, np.inf)
        best = np.argmin(width, axis=2)
        w = np.take_along_axis(width, best[..., None], axis=2)[..., 0]
        centre = 0.5 * (
            np.take_along_axis(d, best[..., None], axis=2)[..., 0]
            + np.take_along_axis(hi, best[..., None], axis=2)[..., 0]
        )
        # the scale: the MAD of the values near the mode (within outliers.band window widths), as
        # a standard deviation; the window's own width is biased by its choice as the shortest
        dev = np.abs(d - centre[..., None])
        with np.errstate(invalid="ignore"), warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN rows: pairs never seen together
            mad = np.nanmedian(np.where(dev <= s.band * w[..., None], dev, np.nan), axis=2)
        ok = n >= s.min_frames
        sd = _MAD_TO_SIGMA * mad
        gate = np.maximum(s.gate * sd, _gate_floor(settings))
        mode[rows] = np.where(ok, centre, np.nan)
        scale[rows] = np.where(ok, sd, np.nan)
        support[rows] = np.where(ok, (dev <= gate[..., None]).sum(axis=2) / np.maximum(n, 1), np.nan)
    out = []
    for a in (mode, scale, support):
        np.fill_diagonal(a, np.nan)
        full = np.full((n_all, n_all), np.nan)
        full[np.ix_(idx, idx)] = a
        out.append(full)
    return tuple(out)


def wrong_observations(
    positions: np.ndarray, visible: np.ndarray, settings: IdentifySettings = DEFAULT_SETTINGS
) -> tuple[np.ndarray, np.ndarray]:
    """(N, T) bool: observations that disagree with their point's rigid partners (see the module);
    and the (N, N) scale of every pair's distance (:func:`distance_modes`).

    The gate is set by the data alone (each pair's scale), not by a noise given, so that a
    misstated noise changes nothing here.

    Parameters
    ----------
    positions : (N, T, 3) float64, metres; NaN where not seen
    visible : (N, T) bool
    settings : IdentifySettings
    """
    s = settings.outliers
    out = np.zeros(visible.shape, bool)
    mode, scale, support = distance_modes(positions, visible, settings)
    floor = _gate_floor(settings)
    order = np.argsort(np.where(np.isfinite(scale), scale, np.inf), axis=1)[:, : s.partners]
    for i in range(len(visible)):
        # partners on its own body: a pair across a joint can have a narrow mode too (a point
        # near the axis, a joint that rested a while), but wider than the body's own pairs', or
        # held in fewer frames
        nb = order[i][np.isfinite(scale[i, order[i]])]
        if len(nb) < s.min_agree:
            continue
        nb = nb[scale[i, nb] <= s.partner_scale_ratio * scale[i, nb[s.min_agree - 1]]]
        nb = nb[support[i, nb] >= s.partner_support_ratio * support[i, nb].max()]
        if len(nb) < s.min_agree:
            continue
        seen = visible[nb] & visible[i][None]  # (R, T)
        d = np.linalg.norm(positions[nb] - positions[i][None], axis=2)
        gate = np.maximum(s.gate * scale[i, nb], floor)[:, None]
        agree = (seen & (np.abs(d - mode[i, nb][:, None]) <= gate)).sum(axis=0)
        # where fewer partners are seen, every one seen must agree
        judged = visible[i] & seen.any(axis=0)
        bad = judged & (agree < np.minimum(s.min_agree, seen.sum(axis=0)))
        if bad.sum() <= s.max_rejected_fraction * judged.sum():
            out[i] = bad
    return out, scale
