"""Relative motion of every pair of bodies and the camera: how many DoF, which kind of joint.

For nodes l (parent candidate; 0 is the camera) and m, the motion of m seen from l is
``M_k = T_l,k^-1 T_m,k`` (both poses relative to the reference frame, so ``M_ref = I``). Three
3 x K matrices are tested for rank by SVD, each column whitened by its own predicted noise so
that pure noise has singular values near sqrt(K) + sqrt(3), whatever the scene:

- axis-angle vectors ``log R_k`` (rank 0: no rotation, rank 1: a fixed axis);
- displacements of m's own centroid ``u_k = M_k c_m - c_m``: about the body itself, not the
  camera's origin 1-2 m away, where a small rotation error would be centimetres of false
  translation (rank 0: fixed, rank 1: a line: prismatic);
- for a fixed axis, the residuals of the best single pivot ``q``,
  ``u_k - (R_k - I)(c_m - q)`` (rank 0: a revolute joint). This is the paper's
  centre-of-rotation test solved over all frames at once, which stays well conditioned at the
  small angles where per-frame centres (pseudo-inverse of R_k - I) blow up.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from obik_vision.identify.attach import body_jitter
from obik_vision.identify.evidence import noise_evidence, relation_evidence
from obik_vision.identify.noise import NoiseModel
from obik_vision.identify.settings import DEFAULT_SETTINGS, IdentifySettings
from obik_vision.identify.types import BodyPoses, PairMotion


def node_poses(poses: BodyPoses) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Poses of the nodes (0 = camera, b + 1 = body b): (T, n+1, 4, 4), valid, rotation std."""
    n_frames, n_bodies = poses.valid.shape
    T = np.concatenate([np.tile(np.eye(4), (n_frames, 1, 1, 1)), poses.T_cam_from_ref], axis=1)
    valid = np.concatenate([np.ones((n_frames, 1), bool), poses.valid], axis=1)
    rot_std = np.concatenate([np.zeros((n_frames, 1)), poses.rot_std_rad], axis=1)
    return T, valid, rot_std


def _canonical(axis: np.ndarray) -> np.ndarray:
    """Unit axis with its largest-magnitude component positive (a fixed sign convention)."""
    axis = axis / np.linalg.norm(axis)
    return axis if axis[np.argmax(np.abs(axis))] > 0 else -axis


def _centroid(shape: np.ndarray) -> np.ndarray:
    known = np.isfinite(shape).all(axis=1)
    return shape[known].mean(axis=0) if known.any() else np.zeros(3)


def relative_motion(poses: BodyPoses, l: int, m: int):  # noqa: E741 - the paper's names
    """(frames, R (K,3,3), u (K,3), rotation std (K,), centroid c_m, centroid c_l) of m seen from l."""
    T, valid, rot_std = node_poses(poses)
    frames = np.flatnonzero(valid[:, l] & valid[:, m])
    M = np.linalg.inv(T[frames, l]) @ T[frames, m]
    c_m = _centroid(poses.reference[m - 1])
    c_l = np.zeros(3) if l == 0 else _centroid(poses.reference[l - 1])
    u = M[:, :3, :3] @ c_m + M[:, :3, 3] - c_m
    return frames, M[:, :3, :3], u, rot_std[frames, l], rot_std[frames, m], c_m, c_l


def _jitter(poses: BodyPoses, node: int, body_sigma_m: float, noise: NoiseModel, settings: IdentifySettings):
    """(translation per axis m, rotation per axis rad) of node's own pose jitter that its
    relations add to their noise (``attach.body_jitter``): zero for the camera, for a model
    without jitter, and for a body whose jitter is under ``noise.jitter_ratio`` of its points'."""
    if node == 0 or not noise.jitter:
        return 0.0, 0.0
    jit = body_jitter(poses, node - 1, body_sigma_m, noise.sigma_m, settings)
    if jit is None or jit.ratio < settings.noise.jitter_ratio:
        return 0.0, 0.0
    return jit.extra_m, jit.extra_rad


def analyse_pair(
    poses: BodyPoses,
    sigma_m: NoiseModel | float,
    l: int,  # noqa: E741 - the paper's names
    m: int,
    body_sigma_m: np.ndarray | None = None,
    revolute: bool = False,
    settings: IdentifySettings = DEFAULT_SETTINGS,
) -> PairMotion:
    """Classify the relative motion of node m seen from node l.

    ``sigma_m``: the noise (a model, or one sigma per axis, metres: what the poses' rotation std
    was predicted from). ``body_sigma_m`` (B,) is each body's own noise (see
    ``attach.body_noise``); by default every body's points have the model's noise at their
    depths. Each body's own pose jitter, where the model measures it, adds to the relative
    pose's predicted noise. ``revolute``: the best revolute joint whatever the ranks (its
    singular values say how far from one it is), for a relation only near 1-DoF
    (``near_revolute``). ``settings.joints``: the rank threshold and the frames a test needs.
    """
    noise = NoiseModel.of(sigma_m)
    sigma_m = noise.sigma_m
    if body_sigma_m is None and noise.depth is not None:
        body_sigma_m = noise.body_sigma_m(poses)
    frames, R, u, rs_l, rs_m, c_m, c_l = relative_motion(poses, l, m)
    sig_l = sig_m = sigma_m
    if body_sigma_m is not None:
        sig_m = float(body_sigma_m[m - 1])
        rs_m = rs_m * sig_m / max(sigma_m, 1e-12)  # the poses' rotation std was predicted from sigma_m
        if l != 0:
            sig_l = float(body_sigma_m[l - 1])
            rs_l = rs_l * sig_l / max(sigma_m, 1e-12)
    K = len(frames)
    nan3 = np.full(3, np.nan)
    if K < settings.joints.min_pair_frames:
        return PairMotion(l, m, "more", 2, nan3, nan3, nan3, np.nan, nan3, nan3, K)
    n_m = poses.n_visible[frames, m - 1]
    n_l = np.full(K, np.inf) if l == 0 else poses.n_visible[frames, l - 1]
    shape_m = poses.reference[m - 1]
    shape_m = shape_m[np.isfinite(shape_m).all(axis=1)]
    radius_m = np.sqrt(((shape_m - c_m) ** 2).sum(axis=1).mean()) if len(shape_m) else 0.0
    jt_l, jr_l = _jitter(poses, l, sig_l, noise, settings)
    jt_m, jr_m = _jitter(poses, m, sig_m, noise, settings)
    sig_rot = np.sqrt(rs_l**2 + rs_m**2 + jr_l**2 + jr_m**2)
    lever = np.linalg.norm(c_m - c_l) if l != 0 else 0.0
    sig_u = np.sqrt(
        sig_m**2 / n_m
        + sig_l**2 / n_l
        + (lever * rs_l) ** 2
        + (radius_m * rs_m) ** 2
        + jt_l**2
        + jt_m**2
        + (lever * jr_l) ** 2
    )
    rotvec = Rotation.from_matrix(R).as_rotvec()
    tau = settings.joints.rank_factor * (np.sqrt(K) + np.sqrt(3))
    # Centred over frames: the reference shapes carry the reference frame's own pose error, a
    # constant offset in every column that would otherwise read as one more rank. A line through
    # the origin (a joint) stays a line when centred.
    W_rot = (rotvec / sig_rot[:, None]).T
    sv_rot = np.linalg.svd(W_rot - W_rot.mean(axis=1, keepdims=True), compute_uv=False)
    U = (u / sig_u[:, None]).T
    lsv, sv_tr, _ = np.linalg.svd(U - U.mean(axis=1, keepdims=True), full_matrices=False)
    rot_rank = int((sv_rot > tau).sum())
    tr_rank = int((sv_tr > tau).sum())
    sv_piv = nan3
    axis, pivot = nan3, nan3
    if rot_rank == 0 and tr_rank == 0:
        kind, dof = "rigid", 0
    elif rot_rank == 0 and tr_rank == 1:
        kind, dof = "prismatic", 1
        axis = _canonical(lsv[:, 0])
    elif rot_rank == 1 or (revolute and rot_rank > 1):
        w_axis = np.linalg.svd(W_rot - W_rot.mean(axis=1, keepdims=True))[0][:, 0]
        q, resid, sig_e = _fit_pivot(R, u, c_m, w_axis, sig_u, sig_rot)
        E = (resid / sig_e[:, None]).T
        sv_piv = np.linalg.svd(E - E.mean(axis=1, keepdims=True), compute_uv=False)
        if (sv_piv > tau).sum() == 0 or revolute:
            kind, dof = "revolute", 1
            axis, pivot = _canonical(w_axis), q
        else:
            kind, dof = "more", 2
    else:
        kind, dof = "more", 2
    if settings.joints.by_evidence:  # the ranks are kept for the record; the fits decide
        ev = relation_evidence(R, u, c_m, shape_m, settings)
        kind = "revolute" if revolute else ev.kind
        dof = {"rigid": 0, "prismatic": 1, "revolute": 1}.get(kind, 2)
        axis, pivot = ev.axes.get(kind, nan3), ev.pivots.get(kind, nan3)
        axis = _canonical(axis) if dof == 1 else nan3
        return PairMotion(l, m, kind, dof, sv_rot, sv_tr, sv_piv, float(tau), axis, pivot, K, ev)
    if revolute or settings.joints.by_ranks or dof != 1 or len(shape_m) < 3:
        return PairMotion(l, m, kind, dof, sv_rot, sv_tr, sv_piv, float(tau), axis, pivot, K)
    # Rigid, and 2 or more DoF, are the ranks' tests with the noise known. Between the two
    # single-DoF kinds the fits' residuals decide (a far-pivot revolute of small angle has no
    # rotation rank, a line's best arc a pivot rank of 0: only the fits compare them), or say
    # they cannot. Where both agree, the ranks' closed-form axis and pivot are kept.
    ev = noise_evidence(R, u, c_m, shape_m, sig_u, sig_rot, kind, settings)
    if ev.kind != kind:
        kind, dof = ev.kind, {"rigid": 0, "prismatic": 1, "revolute": 1}.get(ev.kind, 2)
        axis = _canonical(ev.axes[kind]) if dof == 1 else nan3
        pivot = ev.pivots[kind] if kind == "revolute" else nan3
    return PairMotion(l, m, kind, dof, sv_rot, sv_tr, sv_piv, float(tau), axis, pivot, K, ev)


def _fit_pivot(R, u, c_m, axis, sig_u, sig_rot):
    """Least-squares pivot q of ``u_k = (R_k - I)(c_m - q)``, nearest to c_m along the axis."""
    A = (np.eye(3) - R) / sig_u[:, None, None]  # (R - I)(c - q) = u  <=>  (I - R) q = u - (R - I) c
    b = (u - np.einsum("kij,j->ki", R - np.eye(3), c_m)) / sig_u[:, None]
    A_all = np.concatenate([A.reshape(-1, 3), axis[None]])
    b_all = np.concatenate([b.reshape(-1), [axis @ c_m]])
    q = np.linalg.lstsq(A_all, b_all, rcond=None)[0]
    resid = u - np.einsum("kij,j->ki", R - np.eye(3), c_m - q)
    sig_e = np.sqrt(sig_u**2 + (np.linalg.norm(c_m - q) * sig_rot) ** 2)
    return q, resid, sig_e


def near_revolute(p: PairMotion, settings: IdentifySettings = DEFAULT_SETTINGS) -> bool:
    """A relation tested as 2 or more DoF that a revolute joint misses by less than
    ``joints.near_factor`` thresholds (its second rotation singular value, and its pivot's where
    tested): a link whose few points, or a few wrong ones among them, tilt its poses by a degree
    or two."""
    if p.kind != "more" or not np.isfinite(p.threshold):
        return False
    near_factor = settings.joints.near_factor
    near = p.sv_rotation[1] < near_factor * p.threshold
    return bool(near and not (np.isfinite(p.sv_pivot[0]) and p.sv_pivot[0] >= near_factor * p.threshold))


def analyse_all_pairs(
    poses: BodyPoses,
    sigma_m: NoiseModel | float,
    body_sigma_m: np.ndarray | None = None,
    settings: IdentifySettings = DEFAULT_SETTINGS,
) -> tuple[PairMotion, ...]:
    """Every ordered pair l < m of nodes (0 = camera)."""
    n = poses.valid.shape[1] + 1
    return tuple(
        analyse_pair(poses, sigma_m, l, m, body_sigma_m, settings=settings)
        for l in range(n)  # noqa: E741
        for m in range(l + 1, n)
    )


def dof_matrix(pairs: tuple[PairMotion, ...], n_nodes: int) -> np.ndarray:
    """F: symmetric (n+1, n+1) relative DoF, 2 meaning two or more."""
    F = np.zeros((n_nodes, n_nodes), np.int64)
    for p in pairs:
        F[p.parent, p.child] = F[p.child, p.parent] = p.dof
    return F
