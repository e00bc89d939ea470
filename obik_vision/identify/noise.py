"""Keypoint noise from the data itself: the spread of points that do not move.

The paper suggests measuring the noise on a static scene; a recording usually holds one, the
static background. A static point's positions over time scatter by the noise alone, so its
per-axis temporal variance estimates sigma^2; moving points scatter by orders of magnitude more.

Two parts of the noise that one sigma does not show are measured too, and every test of
identification uses them where the data shows them (:class:`NoiseModel`):

- noise that grows with depth (a depth camera's error is ``c z^2``): the static points' variances
  fitted as ``a^2 + (c z^2)^2`` over their depths (:func:`depth_noise`); each point is then
  tested on the noise at its own depth, each body on that at its points' depths;
- body-level jitter, an error all of a body's points share (a depth frame's offset, a blurred
  frame's shift): the pose of a body that holds still, frame to frame, against what its points'
  noise predicts (``attach.body_jitter``); rigid distances and pose fits cannot see it, and it is
  added to the predicted noise of every relative pose of that body (``joints``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import nnls

from obik_vision.errors import InputError
from obik_vision.identify.rigidity import dissimilarities, point_noise
from obik_vision.identify.settings import DEFAULT_SETTINGS, IdentifySettings
from obik_vision.identify.types import BodyPoses, Dissimilarity, PairStats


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
    static, var, _ = _static_points(positions, visible, settings)
    # Image tracks are not equally noisy (depth, texture, distance): take a high quantile, so that
    # the rigidity test does not call a noisier-than-typical point non-rigid.
    sigma2 = float(np.quantile(var[static], settings.noise.noise_quantile))
    return float(np.sqrt(sigma2)), int(len(static))


def _static_points(positions: np.ndarray, visible: np.ndarray, settings: IdentifySettings):
    """(indices of the static points, every point's per-axis temporal variance (N,), its mean
    depth (N,)); InputError where fewer than ``noise.min_static_points`` are static. The static
    points' variances are their own, without the offset they share a frame
    (:func:`_own_variance`)."""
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
    var = var.copy()
    var[static] = _own_variance(p[static] - mean[static, None], visible[static])
    return static, var, mean[:, 2]


def _own_variance(d: np.ndarray, visible: np.ndarray) -> np.ndarray:
    """(S,) per-axis variance of static points about their means, ``d`` (S, T, 3) their
    deviations (only where ``visible`` is read), less the offset they share a frame (their mean deviation
    there, over the points seen in it).

    A ground's pose jitter (a depth frame's offset, a blurred frame's shift) moves all of its
    points alike; their temporal scatter holds it, the rigid distances do not, and a sigma
    estimated from it is the jitter's as much as the points'. The jitter is measured on the
    ground's pose (``attach.body_jitter``) against the points' own noise, which this is. The
    offset removed takes 1 / m of each point's own variance in a frame where m are seen: each
    residual squared is divided by 1 - 1 / m, and frames with one point seen are left out."""
    d = np.where(visible[..., None], d, 0.0)
    m = visible.sum(axis=0)
    offset = d.sum(axis=0) / np.maximum(m, 1)[:, None]  # (T, 3)
    ok = visible & (m >= 2)[None]
    w = np.where(m >= 2, 1.0 / (1.0 - 1.0 / np.maximum(m, 2)), 0.0)
    ss = (np.where(ok[..., None], d - offset[None], 0.0) ** 2 * w[None, :, None]).sum(axis=1).mean(axis=1)
    n = ok.sum(axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(n >= 2, ss / (n - 1), np.nan)


@dataclass(frozen=True)
class DepthNoise:
    """Noise per axis that grows with depth, ``sigma(z)^2 = floor^2 + (c z^2)^2``, fitted to the
    static points' temporal variances (a depth camera's error, ``c z^2`` along the ray, is
    the part that grows; the floor is the pixels' own).

    Attributes
    ----------
    floor_m : float
    coefficient_per_m : float, c
    depths_m : (2,) float, the static points' depth range it was fitted over
    n_points : int
    quantile_factor : float
        The ``noise.noise_quantile`` of the points' standard deviations over the fit's at their
        depths: what the tests take at a depth, as one sigma takes that quantile of all.
    source : str
        What the points were: "static points" (their temporal variance) or "points by their
        rigid partners" (see :func:`partner_depth_noise`).
    """

    floor_m: float
    coefficient_per_m: float
    depths_m: tuple[float, float]
    n_points: int
    quantile_factor: float = 1.0
    source: str = "static points"

    def sigma_m(self, z_m: np.ndarray | float) -> np.ndarray:
        """Noise per axis at depth z."""
        return np.sqrt(self.floor_m**2 + (self.coefficient_per_m * np.asarray(z_m, float) ** 2) ** 2)

    def words(self) -> str:
        """The fit in words, for the notes."""
        lo, hi = self.depths_m
        return (
            f"the noise grows with depth: {1000 * float(self.sigma_m(lo)):.3g} mm a coordinate at {lo:.2f} m, "
            f"{1000 * float(self.sigma_m(hi)):.3g} mm at {hi:.2f} m (sqrt(a^2 + (c z^2)^2), a = "
            f"{1000 * self.floor_m:.3g} mm, c = {1000 * self.coefficient_per_m:.3g} mm/m^2, "
            f"from {self.n_points} {self.source}); every point is tested on the noise at its depth "
            f"({self.quantile_factor:.2g} times the fit: the points' high quantile about it)"
        )


@dataclass(frozen=True)
class DepthSamples:
    """Points' noise against their depth, what a :class:`DepthNoise` is fitted to
    (:func:`fit_depth`).

    Attributes
    ----------
    var_m2 : (n,) float64, each point's noise variance per axis, m^2
    z_m : (n,) float64, its mean depth over its frames, metres
    z4_m4 : (n,) float64, its mean fourth power of depth over its frames, m^4
    source : str, what the points were (see :attr:`DepthNoise.source`)
    """

    var_m2: np.ndarray
    z_m: np.ndarray
    z4_m4: np.ndarray
    source: str


def static_samples(
    positions: np.ndarray, visible: np.ndarray, settings: IdentifySettings = DEFAULT_SETTINGS
) -> DepthSamples | None:
    """The static points' temporal variances at their depths; None where there are too few."""
    try:
        static, var, z = _static_points(positions, visible, settings)
    except InputError:
        return None
    return DepthSamples(var[static], z[static], z[static] ** 4, "static points")


def partner_samples(
    positions: np.ndarray, visible: np.ndarray, stats: PairStats, settings: IdentifySettings = DEFAULT_SETTINGS
) -> DepthSamples:
    """Every used point's own noise, read from its rigid partners (``rigidity.point_noise``:
    half the variance of its ``noise.partner_rank``-th most rigid distance), at its mean depth:
    where the static points span too little depth to tell (a background at one distance), the
    moving links' points, nearer or farther, show it. Points without rigid partners (they read
    the floor) are left out."""
    floor = settings.rigidity.sigma_floor_m
    own = point_noise(stats, 0.0, settings)
    with np.errstate(invalid="ignore"):
        n = np.where(visible.sum(axis=1) > 0, visible.sum(axis=1), np.nan)
        z = np.where(visible, positions[..., 2], 0.0)
        z, z4 = (z.sum(axis=1) / n)[stats.used], ((z**4).sum(axis=1) / n)[stats.used]
    known = own > floor
    # a moving point's variance is the mean over its frames of a^2 + c^2 z^4: against mean z^4
    return DepthSamples(own[known] ** 2, z[known], z4[known], "points by their rigid partners")


def _spans_depth(samples: DepthSamples | None, settings: IdentifySettings) -> bool:
    """Whether the points span enough depth (``noise.min_depth_ratio``) to tell how the noise
    grows with it."""
    if samples is None:
        return False
    z = samples.z_m[np.isfinite(samples.z_m) & (samples.z_m > 0)]
    return bool(len(z) >= settings.noise.min_static_points and z.max() >= settings.noise.min_depth_ratio * z.min())


def depth_samples(
    positions: np.ndarray, visible: np.ndarray, stats: PairStats, settings: IdentifySettings = DEFAULT_SETTINGS
) -> DepthSamples | None:
    """What the noise's growth with depth is fitted to: the static points where they span
    enough depth to tell; else the points by their rigid partners (``stats``: their distances)."""
    static = static_samples(positions, visible, settings)
    return static if _spans_depth(static, settings) else partner_samples(positions, visible, stats, settings)


def pooled_samples(samples: list[DepthSamples | None]) -> DepthSamples | None:
    """Samples of several parts of a recording (a long one's windows) as one set; None if none."""
    kept = [s for s in samples if s is not None and len(s.var_m2)]
    if not kept:
        return None
    sources = sorted({s.source for s in kept})
    return DepthSamples(
        *(np.concatenate([getattr(s, k) for s in kept]) for k in ("var_m2", "z_m", "z4_m4")),
        sources[0] if len(sources) == 1 else " and ".join(sources),
    )


def depth_noise(
    positions: np.ndarray, visible: np.ndarray, settings: IdentifySettings = DEFAULT_SETTINGS
) -> DepthNoise | None:
    """The static points' noise against their depth (see :class:`DepthNoise`, :func:`fit_depth`);
    None where there are too few, or they show no growth with depth."""
    return fit_depth(static_samples(positions, visible, settings), settings)


def partner_depth_noise(
    positions: np.ndarray, visible: np.ndarray, stats: PairStats, settings: IdentifySettings = DEFAULT_SETTINGS
) -> DepthNoise | None:
    """The noise against depth from every used point's own noise (:func:`partner_samples`)."""
    return fit_depth(partner_samples(positions, visible, stats, settings), settings)


def fit_depth(samples: DepthSamples | None, settings: IdentifySettings = DEFAULT_SETTINGS) -> DepthNoise | None:
    """:class:`DepthNoise` of points with per-axis variances at mean depths (``samples``); None
    where there are none, they span too little depth to tell (``noise.min_depth_ratio``) or the
    noise does not grow with it by ``noise.min_depth_growth`` over their depths. Fitted by non-negative least squares on
    the variances, started weighed by each point's own and reweighted by the fit's (a variance's
    spread is proportional to itself), leaving out points beyond ``noise.depth_fit_trim`` times
    the fit at their depth."""
    if samples is None:
        return None
    v, z, z4 = samples.var_m2, samples.z_m, samples.z4_m4
    ok = np.isfinite(z) & (z > 0) & np.isfinite(v) & np.isfinite(z4)
    v, z, z4 = v[ok], z[ok], z4[ok]
    if len(v) < settings.noise.min_static_points or z.max() < settings.noise.min_depth_ratio * z.min():
        return None
    A = np.stack([np.ones_like(z), z4], axis=1)
    # started weighed by each point's own variance, which the few barely-moving ones cannot pull up
    w = 1.0 / np.maximum(v, 1e-24)
    keep = np.ones(len(v), bool)
    for _ in range(4):
        coef = nnls(A[keep] * w[keep, None], v[keep] * w[keep])[0]
        fit = np.maximum(A @ coef, 1e-24)
        w = 1.0 / fit
        # a point of a link that barely moved passes for static, its variance its motion's (and
        # a point whose rigid partners are across a joint reads its motion): beyond
        # depth_fit_trim times the fit at its depth, it is left out of the next fit
        trimmed = v <= settings.noise.depth_fit_trim * fit
        if trimmed.sum() >= settings.noise.min_static_points:
            keep = trimmed
    v, z, fit = v[keep], z[keep], fit[keep]
    # Points equally noisy at every depth fit a small c by chance (their variances scatter by
    # texture and by chance): growth below min_depth_growth across the points is no model.
    if coef[1] <= 0 or fit.max() < settings.noise.min_depth_growth**2 * fit.min():
        return None
    factor = float(np.sqrt(np.quantile(v / fit, settings.noise.noise_quantile)))
    lo_hi = (float(z.min()), float(z.max()))
    return DepthNoise(float(np.sqrt(coef[0])), float(np.sqrt(coef[1])), lo_hi, len(v), factor, samples.source)


@dataclass(frozen=True)
class NoiseModel:
    """The keypoint noise every statistical test of identification is stated in.

    One figure where the data shows no more; where the static points show the noise growing with
    depth (:func:`depth_noise`), the noise at each point's depth. Body-level jitter is measured
    on the bodies' poses as they are found (``attach.body_jitter``, where ``jitter``), since the
    bodies are not known when the model is made.

    Attributes
    ----------
    sigma_m : float
        Noise per axis, metres: given, or estimated (:func:`estimate_noise`,
        :func:`estimate_noise_from_pairs`); the one figure of the poses' own predictions.
    depth : DepthNoise, optional
    jitter : bool
        Whether relations add the measured pose jitter of their bodies to their predicted noise
        (on in identification's models, short and long recordings alike; off for a bare sigma).
    """

    sigma_m: float
    depth: DepthNoise | None = None
    jitter: bool = False

    @staticmethod
    def of(noise: NoiseModel | float) -> NoiseModel:
        """``noise`` as a model: a bare sigma is that sigma at every depth, without jitter."""
        return noise if isinstance(noise, NoiseModel) else NoiseModel(float(noise))

    def at(self, z_m: np.ndarray | float) -> np.ndarray:
        """Noise per axis at depth(s) z (``sigma_m`` where no depth model, or no depth)."""
        z = np.asarray(z_m, float)
        if self.depth is None:
            return np.full(z.shape, self.sigma_m)
        ok = np.isfinite(z) & (z > 0)
        return np.where(ok, self.depth.quantile_factor * self.depth.sigma_m(np.where(ok, z, 1.0)), self.sigma_m)

    def point_sigma_m(self, positions: np.ndarray, visible: np.ndarray) -> np.ndarray:
        """(N,) each point's noise: the RMS of the noise at its depth over the frames it is seen in
        (a point on a link that swings from 1 m to 1.6 m is 6 times noisier at the far end, and
        its distances' variance, what the rigidity test weighs, is the mean over its frames)."""
        n = visible.sum(axis=1)
        if self.depth is None:
            return np.full(len(n), self.sigma_m)
        # over the observations alone: a long recording's (N, T) would not fit in memory
        point, frame = np.nonzero(visible)
        s2 = np.bincount(point, weights=self.at(positions[point, frame, 2]) ** 2, minlength=len(n))
        return np.where(n > 0, np.sqrt(s2 / np.maximum(n, 1)), self.sigma_m)

    def body_sigma_m(self, poses: BodyPoses) -> np.ndarray:
        """(B,) each body's noise: the RMS over its points of their noise at their depth in the
        reference frame (``sigma_m`` itself where no depth model)."""
        out = np.full(poses.valid.shape[1], self.sigma_m)
        if self.depth is None:
            return out
        for b, shape in enumerate(poses.reference):
            z = shape[np.isfinite(shape).all(axis=1), 2]
            if len(z):
                out[b] = float(np.sqrt(np.mean(self.at(z) ** 2)))
        return out


def noise_model(
    positions: np.ndarray,
    visible: np.ndarray,
    sigma_m: float,
    stats: PairStats,
    settings: IdentifySettings = DEFAULT_SETTINGS,
) -> NoiseModel:
    """The model of identification's short recordings: ``sigma_m``; the noise's growth with depth
    where the static points show it, or, where they span too little depth to tell, where the
    points' rigid partners show it (``stats``: their distances); the bodies' jitter measured where
    they show it."""
    depth = fit_depth(depth_samples(positions, visible, stats, settings), settings)
    return NoiseModel(float(sigma_m), depth, jitter=True)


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


def noise_notes(
    positions: np.ndarray,
    visible: np.ndarray,
    poses: BodyPoses,
    static_bodies: tuple[int, ...],
    noise: NoiseModel,
    body_sigma_m: np.ndarray,
    settings: IdentifySettings = DEFAULT_SETTINGS,
) -> list[str]:
    """The parts of the noise one sigma leaves out, measured on the data, in words: its growth
    with depth, and each static body's pose jitter against its points' noise ``body_sigma_m``
    (B,), and whether the tests used them."""
    from obik_vision.identify.attach import body_jitter

    out = [] if noise.depth is None else [noise.depth.words()]
    for b in static_bodies:
        jit = body_jitter(poses, b, float(body_sigma_m[b]), noise.sigma_m, settings)
        if jit is None:
            continue
        used = noise.jitter and jit.ratio >= settings.noise.jitter_ratio
        out.append(
            f"static body {b}'s pose jitters by {1000 * jit.rms_m:.3g} mm and {1000 * jit.rms_rad:.3g} mrad RMS a "
            f"coordinate from frame to frame, {jit.ratio:.2g} times what its points' noise predicts"
            + (
                f": {1000 * jit.extra_m:.3g} mm and {1000 * jit.extra_rad:.3g} mrad of its own, added to its "
                "relations' noise"
                if used
                else ""
            )
        )
    return out


def rigidity_test(
    positions: np.ndarray,
    visible: np.ndarray,
    stats: PairStats,
    model: NoiseModel,
    settings: IdentifySettings = DEFAULT_SETTINGS,
) -> Dissimilarity:
    """The pairwise rigidity test of the used points (``rigidity.dissimilarities``) in the
    model's noise: each point tested on the noise at its depth where the noise grows with depth,
    else on one sigma; with ``settings.robust``, at least each point's own (read from its rigid
    partners, ``rigidity.point_noise``)."""
    at_depth = model.sigma_m if model.depth is None else model.point_sigma_m(positions, visible)[stats.used]
    own = point_noise(stats, at_depth, settings) if settings.robust else None if model.depth is None else at_depth
    return dissimilarities(stats, model.sigma_m, own, settings)
