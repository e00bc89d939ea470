"""After clustering: bodies' own noise, fragments of one body joined, short tracks attached.

Image tracks differ from the paper's keypoints in three ways that pairwise tests handle badly:

- they are not equally noisy (a corner on the static background sits still to a micrometre in
  simulation, one on a turning link jitters by a few tenths of a millimetre), so one global sigma
  splits a noisy body into fragments under complete linkage, and calls their relative motion a
  joint;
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

from dataclasses import replace

import numpy as np
from scipy.spatial.transform import Rotation

from obik_vision.identify.clustering import MIN_BODY_POINTS
from obik_vision.identify.poses import body_poses
from obik_vision.identify.types import BodyPoses, Clustering, PairMotion

MIN_ATTACH_FRAMES = 5
BODY_NOISE_QUANTILE = 0.75  # of the per-frame variances: image tracks have heavier tails than Gaussian
ATTACH_NOISE_FACTOR = 3.0  # a point's RMS residual within this many times its body's noise
ATTACH_DECISIVE = 10.0  # the next body's mean squared residual at least this many times larger
MERGE_MIN_ROTATION_RAD = np.radians(5.0)  # motion while both were seen, for a rigid verdict to count
MERGE_MIN_TRANSLATION_M = 0.02
MERGE_MAX_DISPLACEMENT_M = 0.003  # relative motion this small over the recording: one body
MERGE_MIN_FRAMES = 10
MERGE_QUANTILE = 0.8  # of the frames: a few poses of a small fragment are off


def body_noise(poses: BodyPoses, sigma_m: float) -> np.ndarray:
    """(B,) noise per axis of each body's points, from its pose fits; at least ``sigma_m``."""
    n = poses.n_visible.astype(float)
    dof = 3 * n - 6
    ok = poses.valid & (dof > 0) & np.isfinite(poses.rms_residual_m)
    with np.errstate(invalid="ignore", divide="ignore"):
        var = np.where(ok, poses.rms_residual_m**2 * n / np.maximum(dof, 1), np.nan)
    out = np.full(var.shape[1], float(sigma_m))
    for b in range(var.shape[1]):
        v = var[ok[:, b], b]
        if len(v):
            out[b] = max(float(sigma_m), float(np.sqrt(np.quantile(v, BODY_NOISE_QUANTILE))))
    return out


def moving_noise(poses: BodyPoses, noise: np.ndarray) -> float:
    """The median noise (:func:`body_noise`) of the bodies that moved relative to the camera
    (0 if none did): a typical moving link's tracks, which jitter more than the background's."""
    moving = [noise[b] for b in range(len(noise)) if poses.valid[:, b].any() and _moved(poses, b, poses.valid[:, b])]
    return float(np.median(moving)) if moving else 0.0


def _moved(poses: BodyPoses, b: int, frames: np.ndarray) -> bool:
    """Whether body b moved relative to the camera over ``frames`` (rotation or centroid)."""
    T = poses.T_cam_from_ref[frames, b]
    rot = Rotation.from_matrix(T[:, :3, :3]).as_rotvec()
    shape = poses.reference[b]
    c = shape[np.isfinite(shape).all(axis=1)].mean(axis=0)
    u = T[:, :3, :3] @ c + T[:, :3, 3]
    return bool(np.ptp(rot, axis=0).max() > MERGE_MIN_ROTATION_RAD or np.ptp(u, axis=0).max() > MERGE_MIN_TRANSLATION_M)


def _small_relative_motion(poses: BodyPoses, l: int, m: int) -> bool:  # noqa: E741
    """Node m's points never moved relative to node l (0 = camera) by more than a tracker's
    drift, 3 mm RMS in 80% of the frames both were seen (a fragment of one body whose tracks
    drift by a millimetre looks jointed to a test on white noise). Only the displacement at
    its points counts: a few points close together fix a rotation loosely, but not where they
    are."""
    valid = poses.valid[:, m - 1] & (poses.valid[:, l - 1] if l else True)
    frames = np.flatnonzero(valid)
    if len(frames) < MERGE_MIN_FRAMES:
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
    return bool(np.quantile(disp, MERGE_QUANTILE) < MERGE_MAX_DISPLACEMENT_M)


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


MIN_POSE_FRAMES = 5


def drop_unposed(clustering: Clustering, poses: BodyPoses) -> Clustering | None:
    """Bodies with a pose in fewer than MIN_POSE_FRAMES frames (points never seen enough at once
    to fix a pose) dissolved; None when every body has its poses."""
    bad = poses.valid.sum(axis=0) < MIN_POSE_FRAMES
    if not bad.any():
        return None
    labels = clustering.labels.copy()
    labels[np.isin(labels, np.flatnonzero(bad))] = -1
    return relabel(clustering, labels)


def merge_rigid(clustering: Clustering, poses: BodyPoses, pairs: tuple[PairMotion, ...]) -> Clustering | None:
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
                if not (_moved(poses, p.parent - 1, frames) or _moved(poses, p.child - 1, frames)):
                    continue  # rigid while neither moved: no evidence
        elif not _small_relative_motion(poses, p.parent, p.child):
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


def motion_residuals(positions: np.ndarray, visible: np.ndarray, points: np.ndarray, poses: BodyPoses) -> np.ndarray:
    """(len(points), B) mean squared residual per axis of each point under each body's motion
    (inf where they share fewer than MIN_ATTACH_FRAMES frames).

    For body b with poses T_b,k (from its reference), a point seen in frames k at p_k has the
    best reference position x = mean_k T_b,k^-1 p_k and residuals p_k - T_b,k x.
    """
    n_b = poses.valid.shape[1]
    msr = np.full((len(points), n_b), np.inf)
    for b in range(n_b):
        W, r = _free_point_residuals(positions, visible, points, poses, b)
        cnt = W.sum(axis=1)
        ok = cnt >= MIN_ATTACH_FRAMES
        # 3 (n - 1) residual degrees of freedom: x took three
        msr[ok, b] = (r[ok] ** 2).sum(axis=1) / (3 * (cnt[ok] - 1))
    return msr


FRAGMENT_RMS_M = 0.005
FRAGMENT_OWN_FACTOR = 3.0


def fragments(
    positions: np.ndarray,
    visible: np.ndarray,
    clustering: Clustering,
    poses: BodyPoses,
    new: np.ndarray,
    sigma_m: float,
) -> np.ndarray:
    """Which of the bodies ``new`` are fragments of another: most of their points follow an
    older or a larger body's motion to within FRAGMENT_RMS_M (tracks drifting by a millimetre or
    two on a face that turns away), where a body of its own would be centimetres off every other.

    Unless that body's motion explains them FRAGMENT_OWN_FACTOR times worse than their own (the
    group's noise, from its own pose fits) and the two are joined by a single DoF: a small link
    turning little about an axis near its points (3r's turret, 11 points within about 3 cm of its
    axis, 24 degrees of travel: 3.2 mm off the ground's motion and 0.4 mm off its own) is a body
    of its own, which a fragment, drifting with its body, is not."""
    from obik_vision.identify.joints import analyse_pair

    size = np.bincount(clustering.labels[clustering.labels >= 0], minlength=clustering.n_bodies)
    noise = body_noise(poses, sigma_m)
    out = np.zeros(len(new), bool)
    for i, b in enumerate(new):
        others = [o for o in range(clustering.n_bodies) if o != b and (o not in new or size[o] > size[b])]
        if not others:
            continue
        pts = np.flatnonzero(clustering.labels == b)
        rms = np.sqrt(motion_residuals(positions, visible, pts, poses)[:, others])
        off = np.median(rms.min(axis=1))
        if not off < FRAGMENT_RMS_M:
            continue
        if off > FRAGMENT_OWN_FACTOR * noise[b]:
            nearest = others[int(np.argmin(np.median(rms, axis=0)))]
            l, m = sorted((nearest + 1, b + 1))  # noqa: E741
            if analyse_pair(poses, sigma_m, l, m, noise).dof == 1:
                continue
        out[i] = True
    return out


def attach_by_motion(
    positions: np.ndarray,
    visible: np.ndarray,
    clustering: Clustering,
    poses: BodyPoses,
    noise_m: np.ndarray,
) -> Clustering | None:
    """Points in no body join the one body whose motion explains them (``motion_residuals``)
    within its noise, every other body decisively worse; None if none joins."""
    labels = clustering.labels
    cand = np.flatnonzero((labels < 0) & (visible.sum(axis=1) >= MIN_ATTACH_FRAMES))
    n_b = clustering.n_bodies
    if len(cand) == 0 or n_b == 0:
        return None
    msr = motion_residuals(positions, visible, cand, poses)
    order = np.argsort(msr, axis=1)
    best = order[:, 0]
    m1 = msr[np.arange(len(cand)), best]
    m2 = msr[np.arange(len(cand)), order[:, 1]] if n_b > 1 else np.full(len(cand), np.inf)
    fits = m1 <= (ATTACH_NOISE_FACTOR * noise_m[best]) ** 2
    decisive = m2 >= ATTACH_DECISIVE * np.maximum(m1, noise_m[best] ** 2)
    join = fits & decisive & np.isfinite(m1)
    if not join.any():
        return None
    new = labels.copy()
    new[cand[join]] = best[join]
    return relabel(clustering, new)


OUTLIER_FACTOR = 5.0


def observation_outliers(
    positions: np.ndarray, visible: np.ndarray, clustering: Clustering, poses: BodyPoses, noise_m: np.ndarray
) -> np.ndarray:
    """(N, T) bool: observations far off their body's motion (a frame where an occluder reached
    the track, a jump onto the body behind).

    A point's residual in a frame, |p_k - T_b,k x|, is an outlier beyond OUTLIER_FACTOR times the
    larger of its body's noise and the point's own typical residual (its median over frames, as
    a per-axis scale): a spike against the point's own record, not a noisier-than-usual point.
    """
    out = np.zeros(visible.shape, bool)
    for b in range(clustering.n_bodies):
        pts, W, r, typical = _residuals_on_body(positions, visible, clustering, poses, b)
        if not W.any():
            continue
        scale = np.maximum(noise_m[b] * np.sqrt(3.0), typical)
        out[pts] = W & (r > OUTLIER_FACTOR * scale[:, None])
    return out


def _residuals_on_body(positions, visible, clustering: Clustering, poses: BodyPoses, b: int):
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


LEAVE_OUT_ROUNDS = 3
LEAVE_OUT_GATE = 3.0  # a member is refitted without only when this many times its peers' median off


def off_body_members(
    positions: np.ndarray,
    visible: np.ndarray,
    clustering: Clustering,
    poses: BodyPoses,
    noise_m: np.ndarray,
    bodies,
    sigma_m: float,
) -> np.ndarray:
    """Members of ``bodies`` on no body's motion: a track sliding along an edge or at an
    occlusion boundary, or on another body, that the clustering let in (on its own large noise,
    or near the joint where the two bodies barely move apart). Returns their point indices.

    First, those whose typical residual, |p_k - T_b,k x| over their frames (median), is beyond
    the outlier bound of :func:`observation_outliers` (OUTLIER_FACTOR times the body's noise
    per point). Short, such a track escapes the per-observation test (its own record is its
    scale), yet it pulls the body's poses in the frames where the body shows few points.

    Then, up to LEAVE_OUT_ROUNDS times, the member with the largest typical residual is judged
    against the body's poses and noise fitted without it, by the same bound. A member drags
    the poses it is judged by and inflates the noise its bound is made of: 3r seed 11's turret,
    13 points, took in a ground corner near its axis, 6.6 mm off against a bound of 8.3 mm on
    the 0.96 mm noise it caused; without it the turret's noise is 0.55 mm.
    """
    out = []
    sqrt3 = np.sqrt(3.0)
    for b in bodies:
        pts, _, _, typical = _residuals_on_body(positions, visible, clustering, poses, b)
        off = typical > OUTLIER_FACTOR * noise_m[b] * sqrt3
        out.extend(pts[off].tolist())
        rest, typ = pts[~off], typical[~off]
        for _ in range(LEAVE_OUT_ROUNDS):
            i = int(np.argmax(typ)) if len(rest) > MIN_BODY_POINTS else -1
            if i < 0 or not typ[i] > LEAVE_OUT_GATE * np.median(typ):
                break  # (nothing stands out from its peers: no refit)
            worst, others = rest[i], np.delete(rest, i)
            labels = np.full(len(clustering.labels), -1, np.int64)
            labels[others] = 0
            alone = replace(clustering, labels=labels)
            without = body_poses(positions, visible, alone, sigma_m, poses.reference_frame)
            W, r = _free_point_residuals(positions, visible, np.array([worst]), without, 0)
            if W.sum() < MIN_ATTACH_FRAMES:
                break
            bound = OUTLIER_FACTOR * body_noise(without, sigma_m)[0] * sqrt3
            if not np.median(r[W]) > bound:
                break
            out.append(int(worst))
            rest, _, _, typ = _residuals_on_body(positions, visible, alone, without, 0)
    return np.asarray(out, np.int64)
