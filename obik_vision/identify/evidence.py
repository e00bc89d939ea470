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

Keypoint tracks know their noise (each frame's relative pose has a predicted standard deviation,
see :mod:`~obik_vision.identify.joints`). There the rank tests stay the tests of rigid (a motion
against none: the largest whitened singular value of the motion is a likelihood ratio's
statistic) and of 2 or more DoF (their residuals' rank); between the single-DoF kinds, which the
ranks cannot compare, :func:`noise_evidence` fits the models, whitens each frame's pose residual
(the translation at the child's centroid and the rotation, by their predicted noise), and

- keeps a single-DoF model where the ranks chose it, or where its whitened residuals hold no
  motion beyond the noise: their largest singular value under the rank threshold (pure noise in
  a K x 6 matrix stays near sqrt(K) + sqrt(6));
- chooses among those kept by BIC on the whitened residuals with the noise's scale left free,
  ``N log(chi^2 / N) + p log N``: frames weighed by their own predicted noise, and a sigma
  misstated by a constant factor moves no choice. A far-pivot revolute of small angle and a
  prismatic joint are both kept, and the arc's curvature and turn, in the residuals, decide:
  the line, unless the arc's likelihood ratio over it is significant (``evidence.arc_chi2``);
  the arc, where its BIC beats the line's by ``evidence.decisive_bic``; in between, neither.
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
    misfit : dict of str to float
        How far each fit is from exact, the scale the structure's spanning tree compares: the RMS
        residual in metres (:func:`relation_evidence`), or the whitened residuals' largest singular
        value over the rank threshold (:func:`noise_evidence`; at most 1 for a model kept).
    kept : dict of str to bool
        The models the noise allows (all of them where no noise is known).
    whitened : bool
        Whether the residuals were weighed by a known noise (:func:`noise_evidence`).
    """

    kind: str
    bic: dict[str, float]
    rms_m: dict[str, float]
    axes: dict[str, np.ndarray]
    pivots: dict[str, np.ndarray]
    inliers: np.ndarray
    misfit: dict[str, float]
    kept: dict[str, bool]
    whitened: bool = False

    @property
    def undecided(self) -> bool:
        """The evidence does not choose among the models the data allow (as opposed to none of
        them fitting: 2 or more DoF)."""
        return self.kind == "more" and any(self.kept.values())

    def words(self) -> str:
        """The fits in words, for the notes."""
        fits = ", ".join(
            f"{m} {1000 * self.rms_m[m]:.3g} mm (BIC {self.bic[m]:.0f}{'' if self.kept[m] else ', beyond the noise'})"
            for m in MODELS
        )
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


def _revolute_points(a, q, R0, x, y):
    """Predicted points under rotation about (a, q) after R0, each frame's angle fitted to y.

    Rot(a, t) w = w_par + cos t w_perp + sin t (a x w_perp), so the angle that best turns the
    points w onto y - q is t = atan2((y - q) . a x w_perp, (y - q) . w_perp), summed over the
    points: no rotation matrix is formed (the fit below evaluates this thousands of times)."""
    a = a / np.linalg.norm(a)
    w = (x - q) @ R0.T
    w_par = np.outer(w @ a, a)
    w_perp = w - w_par
    c = np.cross(a, w_perp)
    z = (y - q).reshape(len(y), -1)
    theta = np.arctan2(z @ c.ravel(), z @ w_perp.ravel())
    return q + w_par + np.cos(theta)[:, None, None] * w_perp + np.sin(theta)[:, None, None] * c


# Frames the revolute fit's axis, pivot and reference orientation are refined on: nine numbers,
# which a few hundred frames spread over a recording pin as well as all of them, while the fit's
# cost (a few thousand evaluations of every frame's angle) grew with a long recording's length
# (the evidence took 36 s of identification's 46 on 5,400 tracklets over 750 frames; 12 s with
# the angles in closed form, 2 s on 200 of the frames). A cost device, not a tuned threshold.
_FIT_FRAMES = 200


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

    # R0 is refined too: started from the axis of noisy rotation vectors, it is off by that
    # axis's error, and a pivot far away turns a milliradian there into millimetres. (Its 9
    # numbers are refined on at most _FIT_FRAMES frames spread over the recording.)
    yf = y[np.unique(np.linspace(0, len(y) - 1, min(len(y), _FIT_FRAMES)).round().astype(int))]

    def residual(p):
        return (_revolute_points(p[:3], p[3:6], Rotation.from_rotvec(p[6:]).as_matrix() @ R0, x, yf) - yf).reshape(-1)

    p = least_squares(residual, np.concatenate([a, q, np.zeros(3)]), method="lm", max_nfev=400).x
    a = p[:3] / np.linalg.norm(p[:3])
    q = p[3:6] + a * ((c_m - p[3:6]) @ a)  # the point of the axis nearest the centroid
    return _revolute_points(a, q, Rotation.from_rotvec(p[6:]).as_matrix() @ R0, x, y) - c_m, a, q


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
    kind = _choose(bic, dict.fromkeys(MODELS, True), s.decisive_bic)
    return Evidence(kind, bic, rms, axes, pivots, inl, rms, dict.fromkeys(MODELS, True))


def _choose(bic: dict[str, float], kept: dict[str, bool], decisive: float) -> str:
    """The kept model of lowest BIC, if it beats the next kept one by ``decisive``; "more" where
    none is kept or none wins by that much."""
    order = sorted((m for m in MODELS if kept[m]), key=lambda m: bic[m])
    if not order or (len(order) > 1 and bic[order[1]] - bic[order[0]] < decisive):
        return "more"
    return order[0]


def _pose_residuals(r: np.ndarray, X: np.ndarray) -> np.ndarray:
    """(K, 6) each frame's point residuals r (K, n, 3) as the pose error that best explains them:
    the translation at the centroid and the small rotation w, r_i - t = w x X_i in least squares
    (the normal equations' matrix is the points' inertia, sum |X|^2 I - X X^T)."""
    t = r.mean(axis=1)
    J = (X**2).sum() * np.eye(3) - X.T @ X
    b = np.cross(X[None], r - t[:, None]).sum(axis=1)
    w = np.linalg.lstsq(J, b.T, rcond=None)[0].T
    return np.concatenate([t, w], axis=1)


def noise_evidence(
    R: np.ndarray,
    u: np.ndarray,
    c_m: np.ndarray,
    points: np.ndarray,
    sig_u: np.ndarray,
    sig_rot: np.ndarray,
    ranks_kind: str,
    settings: IdentifySettings = DEFAULT_SETTINGS,
) -> Evidence:
    """Fit rigid, prismatic and revolute to a relation whose noise is known (see the module).

    Parameters
    ----------
    R, u, c_m, points : as :func:`relation_evidence`
    sig_u : (K,) each frame's predicted noise of the centroid's displacement per axis, metres
    sig_rot : (K,) the same of the relative rotation per axis, radians
    ranks_kind : str
        The rank tests' single-DoF verdict: the relation moved beyond the noise (rigid is out, as
        the ranks' likelihood-ratio-like test of a motion against none found), and that kind is
        kept whatever its fit's misfit (the ranks' own residual test passed it).
    settings : IdentifySettings
        ``joints.rank_factor`` (the threshold ``rank_factor (sqrt(K) + sqrt(6))`` of a model's
        whitened K x 6 residuals), ``evidence``: the decisive BIC margin, the arc's significance,
        the points fitted. No frame is set aside: the poses are robust fits already, and frames
        a model misses are what shows a second DoF.
    """
    X = points - c_m
    if len(X) > settings.evidence.max_points:  # a body's poses, not its points, carry the motion
        X = X[np.linspace(0, len(X) - 1, settings.evidence.max_points).round().astype(int)]
    scale = np.concatenate([np.repeat(sig_u[:, None], 3, axis=1), np.repeat(sig_rot[:, None], 3, axis=1)], axis=1)
    y = u[:, None] + np.einsum("kij,nj->kni", R, X)
    n_obs = 6 * len(R)
    tau = settings.joints.rank_factor * (np.sqrt(len(R)) + np.sqrt(6.0))
    params = {"rigid": 6, "prismatic": 8 + len(R), "revolute": 10 + len(R)}
    bic, rms, axes, pivots, misfit, kept = {}, {}, {}, {}, {}, {}
    for model in MODELS:
        pred, axes[model], pivots[model] = _fit(model, R, u, X, c_m)
        rms[model] = float(np.sqrt(((y - pred) ** 2).mean()))
        E = _pose_residuals(y - pred, X) / np.maximum(scale, 1e-12)
        chi2 = max(float((E**2).sum()), 1e-24)
        bic[model] = n_obs * np.log(chi2 / n_obs) + params[model] * np.log(n_obs)
        misfit[model] = float(np.linalg.svd(E - E.mean(axis=0), compute_uv=False)[0] / tau)
        kept[model] = model != "rigid" and (misfit[model] <= 1.0 or model == ranks_kind)
    kind = _choose(bic, kept, settings.evidence.decisive_bic)
    if kind == "more" and kept["prismatic"] and kept["revolute"]:
        # A line is an arc's limit (a pivot ever farther away): the likelihood ratio of the arc
        # over the line, its 2 parameters' BIC charge added back, must be significant for the
        # revolute joint to stay in doubt; if not, the line explains all that the arc does.
        arc = bic["prismatic"] - bic["revolute"] + 2 * np.log(n_obs)
        kind = "prismatic" if arc < settings.evidence.arc_chi2 else kind
    return Evidence(kind, bic, rms, axes, pivots, np.ones(len(R), bool), misfit, kept, True)
