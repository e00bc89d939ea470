"""After clustering: bodies' own noise, fragments of one body joined, short tracks attached.

Image tracks differ from the paper's keypoints in three ways that pairwise tests handle badly:

- they are not equally noisy (a corner on the static background holds still, one on a turning
  link jitters with the link's motion and its depth), so one global sigma, which the many still
  points set, splits a noisy body into fragments under complete linkage, and calls their
  relative motion a joint;
- a few observations are wrong (a track in the frame where an occluder reaches it), and one bad
  pair keeps two halves of a body apart;
- many tracks are short (a face of a link turning edge-on ends its tracks within a second), and
  the paper's exclusion rule drops every point that is not seen together with every other.

So (the pipeline's ``robust`` setting), with each pair's rigidity tested against its two
points' own noise (``rigidity.point_noise``), once the well-seen points are clustered and each
cluster has its poses:

1. each body's noise is measured from its own pose fits (the residual of Kabsch over its points,
   3 n - 6 degrees of freedom per frame), never below the global sigma;
2. clusters without poses (points never seen enough at once) are dissolved; clusters whose
   relative motion is rigid on that noise (over frames where they moved) or never beyond a
   tracker's drift are one body; every cluster rigid to the camera is the ground;
3. every point not in a body is tested against each body's motion: it joins the body whose
   motion explains its positions, when that body explains it within the body's own noise and
   every other body is decisively worse (a track that barely moved while seen cannot tell
   bodies apart, and is left out);
4. observations far off their body's motion are set aside and all of the above runs again;
5. the points still left over are clustered on their own (a link whose tracks are all short
   has few points the first clustering keeps); a new group that an existing body's motion
   explains to a few millimetres is a fragment of it and is dropped.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from scipy.spatial.transform import Rotation

from obik_vision.identify.noise import NoiseModel
from obik_vision.identify.poses import body_poses
from obik_vision.identify.settings import DEFAULT_SETTINGS, IdentifySettings
from obik_vision.identify.types import BodyPoses, Clustering, PairMotion


def body_noise(
    poses: BodyPoses, sigma_m: NoiseModel | float, settings: IdentifySettings = DEFAULT_SETTINGS
) -> np.ndarray:
    """(B,) noise per axis of each body's points, from its pose fits (``attach.body_noise_quantile``
    of the per-frame variances); at least the model's noise at its points' depths (``sigma_m``
    where the noise does not grow with depth)."""
    n = poses.n_visible.astype(float)
    dof = 3 * n - 6
    ok = poses.valid & (dof > 0) & np.isfinite(poses.rms_residual_m)
    with np.errstate(invalid="ignore", divide="ignore"):
        var = np.where(ok, poses.rms_residual_m**2 * n / np.maximum(dof, 1), np.nan)
    out = NoiseModel.of(sigma_m).body_sigma_m(poses)
    for b in range(var.shape[1]):
        v = var[ok[:, b], b]
        if len(v):
            out[b] = max(float(out[b]), float(np.sqrt(np.quantile(v, settings.attach.body_noise_quantile))))
    return out


@dataclass(frozen=True)
class Jitter:
    """How a body's pose scatters from frame to frame (see :func:`body_jitter`).

    Attributes
    ----------
    rms_m, rms_rad : float
        The scatter per coordinate of its centroid (metres) and of its rotation (radians), as
        white jitter of that RMS would give.
    ratio : float
        The larger of the two over what its points' noise predicts.
    extra_m, extra_rad : float
        The part beyond that prediction (0 where none): the body's own jitter.
    """

    rms_m: float
    rms_rad: float
    ratio: float
    extra_m: float
    extra_rad: float


def body_jitter(
    poses: BodyPoses, b: int, body_sigma_m: float, sigma_m: float, settings: IdentifySettings = DEFAULT_SETTINGS
) -> Jitter | None:
    """Body b's pose jitter, where it holds still relative to the camera (not ``_moved``) in
    ``joints.min_pair_frames`` runs of three consecutive posed frames or more; None elsewhere.

    All of a body's points share this error (a depth frame's offset, a blurred frame's shift),
    which neither the rigid distances nor the pose fits' residuals can see. It is read from the
    second differences of the pose over frames, whose variance is 6 times a white jitter's,
    against what the points' noise ``body_sigma_m`` predicts for each pose (sigma / sqrt(n) at
    the centroid, and the poses' rotation std, made from ``sigma_m``, scaled to it): a joint's
    smooth motion, left in a body that barely moves, hardly shows in them.
    """
    valid = poses.valid[:, b]
    k = np.flatnonzero(valid[1:-1] & valid[:-2] & valid[2:]) + 1
    if len(k) < settings.joints.min_pair_frames or _moved(poses, b, valid, settings):
        return None
    T = poses.T_cam_from_ref[:, b]
    shape = poses.reference[b]
    c = shape[np.isfinite(shape).all(axis=1)].mean(axis=0)
    u = np.einsum("tij,j->ti", np.nan_to_num(T[:, :3, :3]), c) + np.nan_to_num(T[:, :3, 3])
    rv = np.zeros((len(valid), 3))
    rv[valid] = Rotation.from_matrix(T[valid, :3, :3]).as_rotvec()
    t_pred = body_sigma_m**2 / np.maximum(poses.n_visible[:, b], 1)
    r_pred = (poses.rot_std_rad[:, b] * body_sigma_m / max(sigma_m, 1e-12)) ** 2

    def second(x: np.ndarray) -> np.ndarray:
        return x[k + 1] - 2 * x[k] + x[k - 1]

    obs_t, obs_r = float((second(u) ** 2).mean()), float((second(rv) ** 2).mean())  # per coordinate
    pred_t = float(np.mean(t_pred[k - 1] + 4 * t_pred[k] + t_pred[k + 1]))
    pred_r = float(np.mean(r_pred[k - 1] + 4 * r_pred[k] + r_pred[k + 1]))
    ratio = max(np.sqrt(obs_t / max(pred_t, 1e-30)), np.sqrt(obs_r / max(pred_r, 1e-30)))
    return Jitter(
        float(np.sqrt(obs_t / 6)),
        float(np.sqrt(obs_r / 6)),
        float(ratio),
        float(np.sqrt(max(obs_t - pred_t, 0.0) / 6)),
        float(np.sqrt(max(obs_r - pred_r, 0.0) / 6)),
    )


def moving_noise(poses: BodyPoses, noise: np.ndarray, settings: IdentifySettings = DEFAULT_SETTINGS) -> float:
    """The median noise (:func:`body_noise`) of the bodies that moved relative to the camera
    (0 if none did): a typical moving link's tracks, which jitter more than the background's."""
    moving = [
        noise[b] for b in range(len(noise)) if poses.valid[:, b].any() and _moved(poses, b, poses.valid[:, b], settings)
    ]
    return float(np.median(moving)) if moving else 0.0


def _moved(poses: BodyPoses, b: int, frames: np.ndarray, settings: IdentifySettings) -> bool:
    """Whether body b moved relative to the camera over ``frames`` (rotation or centroid beyond
    ``attach.merge_min_rotation_rad`` or ``attach.merge_min_translation_m``)."""
    T = poses.T_cam_from_ref[frames, b]
    rot = Rotation.from_matrix(T[:, :3, :3]).as_rotvec()
    shape = poses.reference[b]
    c = shape[np.isfinite(shape).all(axis=1)].mean(axis=0)
    u = T[:, :3, :3] @ c + T[:, :3, 3]
    s = settings.attach
    turned = np.ptp(rot, axis=0).max() > s.merge_min_rotation_rad
    return bool(turned or np.ptp(u, axis=0).max() > s.merge_min_translation_m)


def _small_relative_motion(poses: BodyPoses, l: int, m: int, settings: IdentifySettings) -> bool:  # noqa: E741
    """Node m's points never moved relative to node l (0 = camera) by more than a tracker's
    drift, ``attach.merge_max_displacement_m`` RMS in ``attach.merge_quantile`` of the frames
    both were seen (a fragment of one body whose tracks drift by a millimetre looks jointed to
    a test on white noise). Only the displacement at its points counts: a few points close
    together fix a rotation loosely, but not where they are."""
    s = settings.attach
    valid = poses.valid[:, m - 1] & (poses.valid[:, l - 1] if l else True)
    frames = np.flatnonzero(valid)
    if len(frames) < s.merge_min_frames:
        return False
    Tm = poses.T_cam_from_ref[frames, m - 1]
    M = Tm if l == 0 else np.linalg.inv(poses.T_cam_from_ref[frames, l - 1]) @ Tm
    x = poses.reference[m - 1]
    x = x[np.isfinite(x).all(axis=1)]
    disp = np.sqrt(
        (((M[:, None, :3, :3] @ x[None, :, :, None])[..., 0] + M[:, None, :3, 3] - x[None]) ** 2)
        .sum(axis=2)
        .mean(axis=1)
    )
    return bool(np.quantile(disp, s.merge_quantile) < s.merge_max_displacement_m)


def relabel(clustering: Clustering, labels: np.ndarray) -> Clustering:
    """``clustering`` with new labels, bodies renumbered by decreasing size."""
    labels = np.asarray(labels, np.int64)
    out = np.full_like(labels, -1)
    bodies = [b for b in np.unique(labels) if b >= 0]
    order = sorted(bodies, key=lambda b: (-(labels == b).sum(), np.argmax(labels == b)))
    for new, b in enumerate(order):
        out[labels == b] = new
    used = clustering.used_points
    return replace(clustering, labels=out, discarded=used[out[used] < 0])


def drop_unposed(
    clustering: Clustering, poses: BodyPoses, settings: IdentifySettings = DEFAULT_SETTINGS
) -> Clustering | None:
    """Bodies with a pose in fewer than ``attach.min_pose_frames`` frames (points never seen
    enough at once to fix a pose) dissolved; None when every body has its poses."""
    bad = poses.valid.sum(axis=0) < settings.attach.min_pose_frames
    if not bad.any():
        return None
    labels = clustering.labels.copy()
    labels[np.isin(labels, np.flatnonzero(bad))] = -1
    return relabel(clustering, labels)


def merge_rigid(
    clustering: Clustering,
    poses: BodyPoses,
    pairs: tuple[PairMotion, ...],
    settings: IdentifySettings = DEFAULT_SETTINGS,
) -> Clustering | None:
    """Join fragments of one body; returns the new clustering, or None when nothing changes.

    Two clusters are compatible when their relative motion is rigid (over frames where they
    moved) or never exceeds a tracker's drift. Every cluster compatible with the camera is
    ground, and the ground is one body. A moving cluster joins the one larger moving cluster it
    is compatible with; one compatible with several (a few points near a joint, whose pose is
    too loose to tell the links apart) would bridge them, and is dissolved instead (its points
    may still attach by motion).
    """
    n = clustering.n_bodies
    compat = np.zeros((n + 1, n + 1), bool)
    for p in pairs:
        if p.kind == "rigid":
            if p.parent != 0:
                frames = np.flatnonzero(poses.valid[:, p.parent - 1] & poses.valid[:, p.child - 1])
                if not (_moved(poses, p.parent - 1, frames, settings) or _moved(poses, p.child - 1, frames, settings)):
                    continue  # rigid while neither moved: no evidence
        elif not _small_relative_motion(poses, p.parent, p.child, settings):
            continue
        compat[p.parent, p.child] = compat[p.child, p.parent] = True
    size = np.bincount(clustering.labels[clustering.labels >= 0], minlength=n)
    static = [b for b in range(n) if compat[0, b + 1]]
    target = np.arange(n)  # body each body goes into; -1: dissolved
    if len(static) > 1:
        target[static] = max(static, key=lambda b: size[b])
    moving = [b for b in range(n) if not compat[0, b + 1]]
    for b in sorted(moving, key=lambda b: size[b]):
        bigger = [o for o in moving if size[o] > size[b] or (size[o] == size[b] and o < b)]
        partners = [o for o in bigger if compat[b + 1, o + 1]]
        if len(partners) == 1:
            target[b] = partners[0]
        elif len(partners) > 1:
            target[b] = -1
    for _ in range(n):  # follow chains to their end
        nxt = np.where(target >= 0, target[np.maximum(target, 0)], -1)
        if (nxt == target).all():
            break
        target = nxt
    if (target == np.arange(n)).all():
        return None
    labels = clustering.labels.copy()
    inb = labels >= 0
    labels[inb] = target[labels[inb]]
    return relabel(clustering, labels)


def _free_point_residuals(
    positions: np.ndarray, visible: np.ndarray, points: np.ndarray, poses: BodyPoses, b: int
) -> tuple[np.ndarray, np.ndarray]:
    """Residuals of ``points`` under body b's motion, each at its best reference position: the
    frames each is seen where b has a pose, W (C, T), and |p_k - T_b,k x| there (C, T; 0
    elsewhere), with x = mean_k T_b,k^-1 p_k over those frames."""
    T = poses.T_cam_from_ref[:, b]
    Rb, tb = np.nan_to_num(T[:, :3, :3]), np.nan_to_num(T[:, :3, 3])
    W = visible[points] & poses.valid[None, :, b]  # (C, T)
    cnt = W.sum(axis=1)
    P = np.where(W[..., None], positions[points], 0.0)
    back = np.einsum("tji,ctj->cti", Rb, P - tb[None])  # R^T (p - t)
    x = (back * W[..., None]).sum(axis=1) / np.maximum(cnt, 1)[:, None]
    pred = np.einsum("tij,cj->cti", Rb, x) + tb[None]
    return W, np.sqrt(((P - pred) ** 2).sum(axis=2)) * W


def motion_residuals(
    positions: np.ndarray,
    visible: np.ndarray,
    points: np.ndarray,
    poses: BodyPoses,
    settings: IdentifySettings = DEFAULT_SETTINGS,
) -> np.ndarray:
    """(len(points), B) mean squared residual per axis of each point under each body's motion
    (inf where they share fewer than ``attach.min_attach_frames`` frames).

    For body b with poses T_b,k (from its reference), a point seen in frames k at p_k has the
    best reference position x = mean_k T_b,k^-1 p_k and residuals p_k - T_b,k x.
    """
    n_b = poses.valid.shape[1]
    msr = np.full((len(points), n_b), np.inf)
    for b in range(n_b):
        W, r = _free_point_residuals(positions, visible, points, poses, b)
        cnt = W.sum(axis=1)
        ok = cnt >= settings.attach.min_attach_frames
        # 3 (n - 1) residual degrees of freedom: x took three
        msr[ok, b] = (r[ok] ** 2).sum(axis=1) / (3 * (cnt[ok] - 1))
    return msr


def fragments(
    positions: np.ndarray,
    visible: np.ndarray,
    clustering: Clustering,
    poses: BodyPoses,
    new: np.ndarray,
    sigma_m: NoiseModel | float,
    settings: IdentifySettings = DEFAULT_SETTINGS,
) -> np.ndarray:
    """Which of the bodies ``new`` are fragments of another: most of their points follow an
    older or a larger body's motion to within ``attach.fragment_rms_m`` (tracks drifting by a
    millimetre or two on a face that turns away), where a body of its own would be centimetres
    off every other.

    Unless that body's motion explains them ``attach.fragment_own_factor`` times worse than
    their own (the group's noise, from its own pose fits) and the two are joined by a single
    DoF: a small link whose points lie close to its axis and which turns little moves them by
    only millimetres off its parent's motion, within the fragment bound, yet its own motion
    explains them to its noise; it is a body of its own, which a fragment, drifting with its
    body, is not."""
    from obik_vision.identify.joints import analyse_pair

    s = settings.attach
    size = np.bincount(clustering.labels[clustering.labels >= 0], minlength=clustering.n_bodies)
    noise = body_noise(poses, sigma_m, settings)
    out = np.zeros(len(new), bool)
    for i, b in enumerate(new):
        others = [o for o in range(clustering.n_bodies) if o != b and (o not in new or size[o] > size[b])]
        if not others:
            continue
        pts = np.flatnonzero(clustering.labels == b)
        rms = np.sqrt(motion_residuals(positions, visible, pts, poses, settings)[:, others])
        off = np.median(rms.min(axis=1))
        if not off < s.fragment_rms_m:
            continue
        if off > s.fragment_own_factor * noise[b]:
            nearest = others[int(np.argmin(np.median(rms, axis=0)))]
            l, m = sorted((nearest + 1, b + 1))  # noqa: E741
            if analyse_pair(poses, sigma_m, l, m, noise, settings=settings).dof == 1:
                continue
        out[i] = True
    return out


def motion_choice(
    msr: np.ndarray, noise_m: np.ndarray, settings: IdentifySettings = DEFAULT_SETTINGS
) -> tuple[np.ndarray, np.ndarray]:
    """For points with mean squared residuals ``msr`` (n, B) under each body's motion: the best
    body of each, (n,), and whether it joins it, (n,) bool: within ``attach.attach_noise_factor``
    times its noise ``noise_m`` (B,), every other body ``attach.attach_decisive`` times worse."""
    s = settings.attach
    order = np.argsort(msr, axis=1)
    best = order[:, 0]
    m1 = msr[np.arange(len(msr)), best]
    m2 = msr[np.arange(len(msr)), order[:, 1]] if msr.shape[1] > 1 else np.full(len(msr), np.inf)
    fits = m1 <= (s.attach_noise_factor * noise_m[best]) ** 2
    decisive = m2 >= s.attach_decisive * np.maximum(m1, noise_m[best] ** 2)
    return best, fits & decisive & np.isfinite(m1)


def attach_by_motion(
    positions: np.ndarray,
    visible: np.ndarray,
    clustering: Clustering,
    poses: BodyPoses,
    noise_m: np.ndarray,
    settings: IdentifySettings = DEFAULT_SETTINGS,
) -> Clustering | None:
    """Points in no body join the one body whose motion explains them (``motion_residuals``)
    within ``attach.attach_noise_factor`` times its noise, every other body decisively worse
    (``attach.attach_decisive``); None if none joins."""
    s = settings.attach
    labels = clustering.labels
    cand = np.flatnonzero((labels < 0) & (visible.sum(axis=1) >= s.min_attach_frames))
    n_b = clustering.n_bodies
    if len(cand) == 0 or n_b == 0:
        return None
    best, join = motion_choice(motion_residuals(positions, visible, cand, poses, settings), noise_m, settings)
    if not join.any():
        return None
    new = labels.copy()
    new[cand[join]] = best[join]
    return relabel(clustering, new)


def observation_outliers(
    positions: np.ndarray,
    visible: np.ndarray,
    clustering: Clustering,
    poses: BodyPoses,
    noise_m: np.ndarray,
    settings: IdentifySettings = DEFAULT_SETTINGS,
) -> np.ndarray:
    """(N, T) bool: observations far off their body's motion (a frame where an occluder reached
    the track, a jump onto the body behind).

    A point's residual in a frame, |p_k - T_b,k x|, is an outlier beyond ``attach.outlier_factor``
    times the larger of its body's noise and the point's own typical residual (its median over
    frames, as a per-axis scale): a spike against the point's own record, not a noisier-than-usual
    point.
    """
    out = np.zeros(visible.shape, bool)
    for b in range(clustering.n_bodies):
        pts, W, r, typical = residuals_on_body(positions, visible, clustering, poses, b)
        if not W.any():
            continue
        scale = np.maximum(noise_m[b] * np.sqrt(3.0), typical)
        out[pts] = W & (r > settings.attach.outlier_factor * scale[:, None])
    return out


def residuals_on_body(positions, visible, clustering: Clustering, poses: BodyPoses, b: int):
    """Body b's points (n,), the frames each is seen where the body has a pose (n, T), its
    residual |p_k - T_b,k x| there (n, T; 0 elsewhere), and its typical residual, the median
    over those frames (n,; 0 if none)."""
    pts = np.flatnonzero(clustering.labels == b)
    x = poses.reference[b]
    W = visible[pts] & poses.valid[None, :, b] & np.isfinite(x).all(axis=1)[:, None]
    T = np.nan_to_num(poses.T_cam_from_ref[:, b])
    pred = np.einsum("tij,nj->nti", T[:, :3, :3], np.nan_to_num(x)) + T[None, :, :3, 3]
    r = np.linalg.norm(np.where(W[..., None], positions[pts] - pred, 0.0), axis=2)
    typical = np.array([np.median(r[i, W[i]]) if W[i].any() else 0.0 for i in range(len(pts))])
    return pts, W, r, typical


def off_body_members(
    positions: np.ndarray,
    visible: np.ndarray,
    clustering: Clustering,
    poses: BodyPoses,
    noise_m: np.ndarray,
    bodies,
    sigma_m: NoiseModel | float,
    settings: IdentifySettings = DEFAULT_SETTINGS,
) -> np.ndarray:
    """Members of ``bodies`` on no body's motion: a track sliding along an edge or at an
    occlusion boundary, or on another body, that the clustering let in (on its own large noise,
    or near the joint where the two bodies barely move apart). Returns their point indices.

    First, those whose typical residual, |p_k - T_b,k x| over their frames (median), is beyond
    the outlier bound of :func:`observation_outliers` (``attach.outlier_factor`` times the body's
    noise per point). Short, such a track escapes the per-observation test (its own record is
    its scale), yet it pulls the body's poses in the frames where the body shows few points.

    Then, up to ``attach.leave_out_rounds`` times, the member with the largest typical residual
    is judged against the body's poses and noise fitted without it, by the same bound. A member
    drags the poses it is judged by and inflates the noise its bound is made of, the more so the
    fewer points the body has: a point of another body near a small link's axis can pass the
    bound it has itself widened, and fail the one the body sets without it.
    """
    s = settings.attach
    out = []
    sqrt3 = np.sqrt(3.0)
    for b in bodies:
        pts, _, _, typical = residuals_on_body(positions, visible, clustering, poses, b)
        off = typical > s.outlier_factor * noise_m[b] * sqrt3
        out.extend(pts[off].tolist())
        rest, typ = pts[~off], typical[~off]
        for _ in range(s.leave_out_rounds):
            i = int(np.argmax(typ)) if len(rest) > settings.clustering.min_body_points else -1
            if i < 0 or not typ[i] > s.leave_out_gate * np.median(typ):
                break  # (nothing stands out from its peers: no refit)
            worst, others = rest[i], np.delete(rest, i)
            labels = np.full(len(clustering.labels), -1, np.int64)
            labels[others] = 0
            alone = replace(clustering, labels=labels)
            without = body_poses(
                positions, visible, alone, NoiseModel.of(sigma_m).sigma_m, poses.reference_frame, settings
            )
            W, r = _free_point_residuals(positions, visible, np.array([worst]), without, 0)
            if W.sum() < s.min_attach_frames:
                break
            bound = s.outlier_factor * body_noise(without, sigma_m, settings)[0] * sqrt3
            if not np.median(r[W]) > bound:
                break
            out.append(int(worst))
            rest, _, _, typ = residuals_on_body(positions, visible, alone, without, 0)
    return np.asarray(out, np.int64)
