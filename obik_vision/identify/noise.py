"""Keypoint noise from the data itself: the spread of points that do not move.

The paper suggests measuring the noise on a static scene; a recording usually holds one, the
static background. A static point's positions over time scatter by the noise alone, so its
per-axis temporal variance estimates sigma^2; moving points scatter by orders of magnitude more.

Two parts of the noise that one sigma does not show are measured too, and reported:

- noise that grows with depth (a depth camera's error is ``c z^2``): the static points' variances
  fitted as ``a^2 + (c z^2)^2`` over their depths (:func:`depth_noise`);
- body-level jitter, an error all of a body's points share (a depth frame's offset, a blurred
  frame's shift): the static ground's pose over time, against what its points' own noise
  predicts (:func:`pose_jitter`). Rigid distances cannot see it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import nnls
from scipy.spatial.transform import Rotation

from obik_vision.errors import InputError
from obik_vision.identify.settings import DEFAULT_SETTINGS, IdentifySettings
from obik_vision.identify.types import BodyPoses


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
    depth (N,)); InputError where fewer than ``noise.min_static_points`` are static."""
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
    return static, var, mean[:, 2]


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
    """

    floor_m: float
    coefficient_per_m: float
    depths_m: tuple[float, float]
    n_points: int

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
            f"from {self.n_points} static points)"
        )


def depth_noise(
    positions: np.ndarray, visible: np.ndarray, settings: IdentifySettings = DEFAULT_SETTINGS
) -> DepthNoise | None:
    """The static points' noise against their depth (see :class:`DepthNoise`); None where they
    span too little depth to tell (``noise.min_depth_ratio``) or the noise does not grow with it
    (c = 0). Fitted by non-negative least squares on the variances, reweighted twice by the
    fit's own variance at each point (a variance's spread is proportional to itself)."""
    try:
        static, var, z = _static_points(positions, visible, settings)
    except InputError:
        return None
    v, z = var[static], z[static]
    ok = np.isfinite(z) & (z > 0)
    v, z = v[ok], z[ok]
    if len(v) < settings.noise.min_static_points or z.max() < settings.noise.min_depth_ratio * z.min():
        return None
    A = np.stack([np.ones_like(z), z**4], axis=1)
    w = np.full(len(v), 1.0 / max(float(np.median(v)), 1e-24))
    for _ in range(3):
        coef = nnls(A * w[:, None], v * w)[0]
        w = 1.0 / np.maximum(A @ coef, 1e-24)
    if coef[1] <= 0:
        return None
    return DepthNoise(float(np.sqrt(coef[0])), float(np.sqrt(coef[1])), (float(z.min()), float(z.max())), len(v))


def pose_jitter(poses: BodyPoses, body: int, sigma_m: float) -> tuple[float, float, float]:
    """How a body that does not move (the static ground) jitters over the frames: (RMS per axis
    of its centroid's displacement, metres; of its rotation, radians; that over what its points'
    noise ``sigma_m`` predicts for a pose of its points, sigma / sqrt(n) and the poses' rotation
    std, the larger of the two ratios). All of a body's points share this error, which the rigid
    distances cannot see; a ratio well above 1 is jitter of the body's own."""
    valid = poses.valid[:, body]
    T = poses.T_cam_from_ref[valid, body]
    shape = poses.reference[body]
    c = shape[np.isfinite(shape).all(axis=1)].mean(axis=0)
    u = T[:, :3, :3] @ c + T[:, :3, 3]
    rv = Rotation.from_matrix(T[:, :3, :3]).as_rotvec()
    t_rms = float(np.sqrt(((u - u.mean(axis=0)) ** 2).mean()))
    r_rms = float(np.sqrt(((rv - rv.mean(axis=0)) ** 2).mean()))
    t_pred = float(np.sqrt(np.mean(sigma_m**2 / np.maximum(poses.n_visible[valid, body], 1))))
    r_pred = float(np.sqrt(np.mean(poses.rot_std_rad[valid, body] ** 2)))
    return t_rms, r_rms, max(t_rms / max(t_pred, 1e-12), r_rms / max(r_pred, 1e-12))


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
    sigma_m: float,
    settings: IdentifySettings = DEFAULT_SETTINGS,
) -> list[str]:
    """The parts of the noise one sigma leaves out, measured on the data, in words: its growth
    with depth, and each static body's pose jitter against its points' noise ``sigma_m``."""
    out = []
    depth = depth_noise(positions, visible, settings)
    if depth is not None:
        out.append(depth.words())
    for b in static_bodies:
        if poses.valid[:, b].sum() >= settings.joints.min_pair_frames:
            t, r, ratio = pose_jitter(poses, b, sigma_m)
            out.append(
                f"static body {b}'s pose jitters by {1000 * t:.3g} mm and {1000 * r:.3g} mrad RMS a coordinate "
                f"over the frames, {ratio:.2g} times what its points' noise predicts"
            )
    return out
