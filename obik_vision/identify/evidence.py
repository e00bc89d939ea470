"""Joint type by evidence: rigid, prismatic and revolute fitted to a relation, chosen by BIC.

The rank tests of :mod:`~obik_vision.identify.joints` need the noise: their threshold is stated
in its units. Where nothing measures it (poses from markers or motion capture carry no
redundant points, so the jitter of a pose is seen only against a model of the motion), each
model is fitted instead, its own noise is the RMS of its residuals, and the Bayesian
information criterion, ``N log(RSS / n) + p log N`` (n coordinates of the child's points; N
independent observations, 6 a frame: a body's points move together, so a frame's residuals are
one pose's error), weighs the fit against the parameters (as Sturm, Stachniss and Burgard's
articulation models do):

- **rigid**: the child's points where the mean relative pose puts them (6 parameters);
- **prismatic**: the mean orientation, the centroid on a line (6 + 2 for the direction, plus one
  value a frame);
- **revolute**: rotation about one axis through a pivot (6 + 4 parameters, plus one value a
  frame), started in closed form (axis by the principal direction of the rotation vectors,
  pivot by linear least squares) and refined on the points, each frame's angle solved for in
  closed form: the positions decide the arc where a tracker's orientations jitter.

Frames no single-DoF model explains (a pose jump: a marker flipped, a tracker's lost frame) are
set aside first, as MSAC would: those whose residual under the better of the prismatic and the
revolute fit (the lower median) is beyond ``evidence.outlier_factor`` times its median; then
every model is fitted again on the same frames. A revolute joint whose pivot
is far outside the body with a small angle is an arc that a line also fits: BIC charges its two
extra parameters, and the two are told apart by their residuals alone. Where the best model's
BIC beats the next by less than ``evidence.decisive_bic``, the evidence does not decide.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from obik_vision.identify.settings import DEFAULT_SETTINGS, IdentifySettings

MODELS = ("rigid", "prismatic", "revolute")


@dataclass(frozen=True)
class Evidence:
    """The three fits of one relation.

    Attributes
    ----------
    kind : str
        The model with the lowest BIC; ``"more"`` where it beats the next by less than
        ``evidence.decisive_bic`` (undecided).
    bic : dict of str to float
    rms_m : dict of str to float, RMS residual per coordinate of each fit, metres
    axes : dict of str to (3,) float64, the prismatic fit's unit direction and the revolute's axis
    pivots : dict of str to (3,) float64, the revolute fit's point of the axis nearest the child's
        centroid
    inliers : (K,) bool, the frames the fits were made on
    """

    kind: str
    bic: dict[str, float]
    rms_m: dict[str, float]
    axes: dict[str, np.ndarray]
    pivots: dict[str, np.ndarray]
    inliers: np.ndarray

    def words(self) -> str:
        """The fits in words, for the notes."""
        fits = ", ".join(f"{m} {1000 * self.rms_m[m]:.3g} mm (BIC {self.bic[m]:.0f})" for m in MODELS)
        out = f"RMS residual {fits}"
        return out + (f"; {int((~self.inliers).sum())} frames set aside" if not self.inliers.all() else "")


def _mean_rotation(R: np.ndarray) -> np.ndarray:
    """The chordal mean: the rotation nearest the mean of the matrices."""
    u, _, vt = np.linalg.svd(R.mean(axis=0))
    d = np.sign(np.linalg.det(u @ vt))
    return u @ np.diag([1.0, 1.0, d]) @ vt


def _rigid(R, u, X):
    Rm, um = _mean_rotation(R), u.mean(axis=0)
    pred = np.einsum("ij,nj->ni", Rm, X)[None] + um[None, None]
    return pred, np.full(3, np.nan), np.full(3, np.nan)


def _prismatic(R, u, X):
    Rm, um = _mean_rotation(R), u.mean(axis=0)
    d = np.linalg.svd(u - um, full_matrices=False)[2][0]
    line = um + np.outer((u - um) @ d, d)
    pred = np.einsum("ij,nj->ni", Rm, X)[None] + line[:, None]
    return pred, d, np.full(3, np.nan)


def _angles(a: np.ndarray, w: np.ndarray, z: np.ndarray) -> np.ndarray:
    """(K,) the angle about unit axis ``a`` that best turns the points w (n, 3) onto z (K, n, 3):
    Rot(a, t) w = w_par + cos t w_perp + sin t (a x w_perp), so t = atan2(z . a x w, z . w_perp)."""
    w_perp = w - np.outer(w @ a, a)
    return np.arctan2(np.einsum("kni,ni->k", z, np.cross(a, w_perp)), np.einsum("kni,ni->k", z, w_perp))


def _revolute_points(a, q, R0, x, y):
    """Predicted points under rotation about (a, q) after R0, each frame's angle fitted to y."""
    a = a / np.linalg.norm(a)
    w = np.einsum("ij,nj->ni", R0, x - q)
    theta = _angles(a, w, y - q)
    return np.einsum("kij,nj->kni", Rotation.from_rotvec(theta[:, None] * a[None]).as_matrix(), w) + q


def _revolute(R, u, X, c_m):
    """Closed-form start (axis from the rotation vectors, pivot by linear least squares), then
    axis and pivot refined on the points with each frame's angle solved for: the positions
    decide the arc, where a tracker's orientations can jitter by degrees."""
    rv = Rotation.from_matrix(R).as_rotvec()
    a = np.linalg.svd(rv - rv.mean(axis=0), full_matrices=False)[2][0]
    theta = rv @ a
    Rot = Rotation.from_rotvec(theta[:, None] * a[None]).as_matrix()
    R0 = _mean_rotation(np.einsum("kji,kjl->kil", Rot, R))  # the reference's own orientation error
    Rmod = Rot @ R0
    # points: y_ki = c_m + u_k + R_k X_i; model: Rmod_k (x_i - q) + q = Rmod_k x_i + (I - Rmod_k) q
    x = X + c_m
    y = c_m + u[:, None] + np.einsum("kij,nj->kni", R, X)
    A = np.broadcast_to((np.eye(3) - Rmod)[:, None], (len(R), len(X), 3, 3)).reshape(-1, 3)
    b = (y - np.einsum("kij,nj->kni", Rmod, x)).reshape(-1)
    q = np.linalg.lstsq(A, b, rcond=None)[0]
    q = q + a * ((c_m - q) @ a)

    def residual(p):
        return (_revolute_points(p[:3], p[3:], R0, x, y) - y).reshape(-1)

    p = least_squares(residual, np.concatenate([a, q]), method="lm", max_nfev=200).x
    a = p[:3] / np.linalg.norm(p[:3])
    q = p[3:] + a * ((c_m - p[3:]) @ a)  # the point of the axis nearest the centroid
    return _revolute_points(a, q, R0, x, y) - c_m, a, q


def _fit(model, R, u, X, c_m):
    if model == "rigid":
        return _rigid(R, u, X)
    if model == "prismatic":
        return _prismatic(R, u, X)
    return _revolute(R, u, X, c_m)


def _frame_residuals(pred, R, u, X) -> np.ndarray:
    """(K,) RMS residual over the points of each frame."""
    y = u[:, None] + np.einsum("kij,nj->kni", R, X)
    return np.sqrt(((y - pred) ** 2).sum(axis=2).mean(axis=1))


def relation_evidence(
    R: np.ndarray, u: np.ndarray, c_m: np.ndarray, points: np.ndarray, settings: IdentifySettings = DEFAULT_SETTINGS
) -> Evidence:
    """Fit rigid, prismatic and revolute to the motion of a body seen from another.

    Parameters
    ----------
    R : (K, 3, 3) relative rotations; u : (K, 3) displacements of the child's centroid c_m
    points : (n, 3) the child's points at the reference, metres
    settings : IdentifySettings
        ``evidence``: the outlier factor and the decisive BIC margin.
    """
    s = settings.evidence
    X = points - c_m
    inl = np.ones(len(R), bool)
    e = [_frame_residuals(_fit(model, R, u, X, c_m)[0], R, u, X) for model in ("prismatic", "revolute")]
    e = min(e, key=np.median)  # the better single-DoF fit's
    bad = e > s.outlier_factor * max(float(np.median(e)), 1e-12)
    if (~bad).sum() >= settings.joints.min_pair_frames:
        inl = ~bad
    R, u = R[inl], u[inl]
    n_coord = 3 * len(X) * len(R)
    # The points of a body move together: a frame's residuals are its pose's error, at most 6
    # independent numbers however many points show it, so the likelihood counts that many.
    n_obs = min(3 * len(X), 6) * len(R)
    params = {"rigid": 6, "prismatic": 8 + len(R), "revolute": 10 + len(R)}
    bic, rms, axes, pivots = {}, {}, {}, {}
    y = u[:, None] + np.einsum("kij,nj->kni", R, X)
    for model in MODELS:
        pred, axes[model], pivots[model] = _fit(model, R, u, X, c_m)
        ms = max(float(((y - pred) ** 2).sum()) / n_coord, 1e-24)  # a floor: exact data, log 0
        bic[model] = n_obs * np.log(ms) + params[model] * np.log(n_obs)
        rms[model] = float(np.sqrt(ms))
    order = sorted(MODELS, key=lambda m: bic[m])
    kind = order[0] if bic[order[1]] - bic[order[0]] >= s.decisive_bic else "more"
    return Evidence(kind, bic, rms, axes, pivots, inl)
