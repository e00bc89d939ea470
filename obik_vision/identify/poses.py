"""Body poses (paper section 4.3): Kabsch-Umeyama per body per frame against a reference shape.

Each body's reference shape holds every one of its points, also those hidden in the reference
frame: the shape is refined by generalised Procrustes (align every frame to the shape, average
the back-transformed points, repeat), then expressed in the camera frame at the reference frame,
so that the reference frame's pose is the identity.

Every fit is robust (MSAC-like): a wrong observation that survived the earlier tests, or a
point of another body that the clustering let in, pulls a least-squares pose by a fraction of
its own error, and every joint value and noise figure after it. So, in each frame with
``poses.robust_min_points`` points or more where the least-squares pose leaves a point beyond
``poses.robust_gate`` times the body's typical residual (the median over frames of each
frame's median, at least sqrt(3) sigma), the pose that leaves the smallest median residual
among ``poses.robust_hypotheses`` three-point fits and the least-squares one picks the inliers,
the points within that gate; the least-squares pose of those picks them again on its own
residuals, and the pose is the least-squares fit of the last inliers. Gaussian noise puts a
point that far out about once in 10^12 observations, so clean data loses nothing (and costs
no hypothesis); a point anywhere else in the scene is set aside in that frame. A body seen on
fewer points a frame has only the later tests (``attach.off_body_members``, the refinement's).
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np

from obik_vision.identify.settings import DEFAULT_SETTINGS, IdentifySettings, PoseSettings
from obik_vision.identify.types import BodyPoses, Clustering

MIN_POSE_POINTS = DEFAULT_SETTINGS.poses.min_points  # the default, for modules outside identification
# Numbers in one block of hypotheses' residuals: a bound on memory, not a tuned threshold (every
# block size gives the same poses), so it is no setting.
_BLOCK_VALUES = 2**22
# Frames fitted at once on a long recording's tracklets (:func:`frame_blocks`): each block's fits
# use only the points seen in it, so that their cost follows the observations (points live a
# frame, times frames), not all the body's tracklets times all frames, which grows as T^2 when
# tracklets are short; a cost device, not a tuned threshold (every block size gives the same
# least-squares poses; only the robust hypotheses' random draws differ).
_BLOCK_FRAMES = 128
# Frames posed at once in the sweep of :func:`swept_shape`: fewer than the shortest tracklet
# that carries a pose lives (a tracklet seen first in a block is known from the next one), and
# enough to fit them in one batch; a cost device, not a tuned threshold.
_SWEEP_FRAMES = 8


def kabsch(src: np.ndarray, dst: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rigid (R, t) minimising sum |R src_i + t - dst_i|^2 (Umeyama, no scale).

    Parameters
    ----------
    src, dst : (n, 3) float64, n >= 3; or (..., n, 3) for a batch of fits at once (R (..., 3, 3),
        t (..., 3))
    """
    cs, cd = src.mean(axis=-2), dst.mean(axis=-2)
    h = np.swapaxes(src - cs[..., None, :], -1, -2) @ (dst - cd[..., None, :])
    u, _, vt = np.linalg.svd(h)
    v, ut = np.swapaxes(vt, -1, -2), np.swapaxes(u, -1, -2)
    d = np.sign(np.linalg.det(v @ ut))
    v[..., :, 2] *= np.where(d == 0, 1.0, d)[..., None]  # a reflection flips the least axis
    r = v @ ut
    return r, cd - (r @ cs[..., None])[..., 0]


def reference_frame(labels: np.ndarray, visible: np.ndarray) -> int:
    """The frame where the bodies are best seen: most visible points of the least-seen body,
    then most visible points of all bodies, then the earliest."""
    n_bodies = int(labels.max()) + 1
    counts = np.stack([visible[labels == b].sum(axis=0) for b in range(n_bodies)])  # (B, T)
    # np.lexsort sorts by its last key first, ascending
    order = np.lexsort((np.arange(counts.shape[1]), -counts.sum(axis=0), -counts.min(axis=0)))
    return int(order[0])


def _fit_frames(shape: np.ndarray, P: np.ndarray, W: np.ndarray, sigma_m: float, s: PoseSettings):
    """Kabsch of ``shape`` (n, 3) to every frame of ``P`` (n, T, 3) at once, using points ``W`` (n, T).

    Returns R (T, 3, 3), t (T, 3), ok (T,), n (T,), rms (T,), rotation std (T,).
    """
    w = W.astype(float)
    x = np.nan_to_num(shape)
    p = np.where(W[..., None], P, 0.0)
    n = w.sum(axis=0)
    nz = np.maximum(n, 1.0)
    cs = (w.T @ x) / nz[:, None]  # (T, 3)
    # the weighted sums as matrix products (``p`` is zero where the weight is)
    p_t = p.transpose(1, 0, 2)  # (T, n, 3)
    cd = p_t.sum(axis=1) / nz[:, None]
    xx = (w.T @ (x[:, :, None] * x[:, None, :]).reshape(len(x), 9)).reshape(-1, 3, 3)
    sxx = xx / nz[:, None, None] - cs[:, :, None] * cs[:, None, :]
    H = x.T @ p_t - n[:, None, None] * cs[:, :, None] * cd[:, None, :]
    ev = np.linalg.eigvalsh(sxx)  # ascending: second principal spread is ev[:, 1]
    u, _, vt = np.linalg.svd(H)
    d = np.sign(np.linalg.det(np.transpose(vt, (0, 2, 1)) @ np.transpose(u, (0, 2, 1))))
    d[d == 0] = 1.0
    D = np.tile(np.eye(3), (len(n), 1, 1))
    D[:, 2, 2] = d
    R = np.transpose(vt, (0, 2, 1)) @ D @ np.transpose(u, (0, 2, 1))
    t = cd - np.einsum("tij,tj->ti", R, cs)
    res = x @ np.transpose(R, (0, 2, 1)) + t[:, None] - p_t  # (T, n, 3)
    rms = np.sqrt((w.T * (res**2).sum(axis=2)).sum(axis=1) / nz)
    # rotation covariance of a Kabsch fit ~ sigma^2 inertia^-1: worst axis
    inertia = (np.trace(sxx, axis1=1, axis2=2)[:, None, None] * np.eye(3) - sxx) * n[:, None, None]
    lam = np.linalg.eigvalsh(inertia)[:, 0]
    rot_std = sigma_m / np.sqrt(np.maximum(lam, 1e-18))
    # a pose needs three points off a line (collinear: rotation about the line is free), and a
    # rotation known to better than max_rot_std_rad about every axis
    ok = (n >= s.min_points) & (np.sqrt(np.maximum(ev[:, 1], 0.0)) > s.min_spread_m) & (rot_std < s.max_rot_std_rad)
    return R, t, ok, n.astype(np.int64), rms, rot_std


def _residuals(shape: np.ndarray, P: np.ndarray, W: np.ndarray, R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """(n, T) distance of each point ``P`` (n, T, 3) from ``R`` (T, 3, 3), ``t`` (T, 3) applied to
    ``shape`` (n, 3); NaN where ``W`` (n, T) is False."""
    pred = (np.nan_to_num(shape) @ np.transpose(R, (0, 2, 1)) + t[:, None]).transpose(1, 0, 2)
    return np.where(W, np.linalg.norm(np.where(W[..., None], P, 0.0) - pred, axis=2), np.nan)


def _frame_medians(r: np.ndarray) -> np.ndarray:
    """(T,) median over each frame's points of ``r`` (n, T) (NaN outside); NaN where none."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # frames with no point
        return np.nanmedian(r, axis=0)


def _best_hypotheses(
    shape: np.ndarray, P: np.ndarray, W: np.ndarray, r_ls: np.ndarray, frames: np.ndarray, s: PoseSettings
):
    """(n, T) residuals under the pose of each of ``frames`` that leaves the smallest median
    residual: the least-squares one (``r_ls``, kept in the other frames) or one of
    ``s.robust_hypotheses`` fits to three of the frame's points drawn at random (a fixed seed:
    the same data, the same poses)."""
    rng = np.random.default_rng(0)
    n = W.shape[0]
    best_r, best_med = r_ls.copy(), _frame_medians(r_ls)
    x = np.nan_to_num(shape)
    # frames in blocks, so that the (H, n, frames) residuals stay within _BLOCK_VALUES numbers
    block = max(1, _BLOCK_VALUES // max(1, s.robust_hypotheses * n))
    for start in range(0, len(frames), block):
        f = frames[start : start + block]
        keys = np.where(W[:, f][None], rng.random((s.robust_hypotheses, n, len(f))), np.inf)
        idx = np.argsort(keys, axis=1)[:, :3]  # (H, 3, F): three seen points a frame
        src = x[idx].transpose(0, 2, 1, 3)  # (H, F, 3, 3)
        dst = P[idx, f[None, None, :]].transpose(0, 2, 1, 3)
        R, t = kabsch(np.nan_to_num(src), np.nan_to_num(dst))
        pred = np.einsum("hfij,nj->hnfi", R, x) + t[:, None]
        r = np.linalg.norm(np.nan_to_num(P[:, f])[None] - pred, axis=3)
        r = np.where(W[:, f][None], r, np.nan)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            med = np.nanmedian(r, axis=1)  # (H, F)
        h = np.argmin(np.where(np.isfinite(med), med, np.inf), axis=0)
        better = med[h, np.arange(len(f))] < best_med[f]
        take = f[better]
        best_r[:, take] = r[h[better], :, np.flatnonzero(better)].T
        best_med[take] = med[h[better], np.flatnonzero(better)]
    return best_r


@dataclass(frozen=True)
class _Block:
    """Frames fitted at once, and the points seen in them (None: every point)."""

    frames: slice
    points: np.ndarray | None

    def rows(self, a: np.ndarray) -> np.ndarray:
        """The block's points of a per-point array (n, ...)."""
        return a if self.points is None else a[self.points]

    def take(self, a: np.ndarray) -> np.ndarray:
        """The block's part of a per-point, per-frame array: (n, T, ...) -> (n_b, F, ...)."""
        return a[:, self.frames] if self.points is None else a[self.points, self.frames]

    def put(self, a: np.ndarray, value: np.ndarray) -> None:
        """Write the block's part of ``a`` (n, T, ...)."""
        if self.points is None:
            a[:, self.frames] = value
        else:
            a[self.points, self.frames] = value


def _lives(V: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(n,) first and last frame each point of ``V`` (n, T) is seen in (T and -1 if never)."""
    n_frames = V.shape[1]
    seen = V.any(axis=1)
    first = np.where(seen, np.argmax(V, axis=1), n_frames)
    last = np.where(seen, n_frames - 1 - np.argmax(V[:, ::-1], axis=1), -1)
    return first, last


def frame_blocks(V: np.ndarray, blocked: bool) -> list[_Block]:
    """Blocks of ``_BLOCK_FRAMES`` frames, each with the points seen in its frames (``blocked``:
    a long recording's tracklets), or the whole recording as one block of every point."""
    n_frames = V.shape[1]
    if not blocked or n_frames <= _BLOCK_FRAMES:
        return [_Block(slice(0, n_frames), None)]
    first, last = _lives(V)
    return [
        _Block(slice(a, a + _BLOCK_FRAMES), np.flatnonzero((first < a + _BLOCK_FRAMES) & (last >= a)))
        for a in range(0, n_frames, _BLOCK_FRAMES)
    ]


def _fit_blocks(shape: np.ndarray, P: np.ndarray, W: np.ndarray, sigma_m: float, s: PoseSettings, blocks):
    """:func:`_fit_frames` block by block, its (T, ...) outputs joined."""
    parts = [_fit_frames(b.rows(shape), b.take(P), b.take(W), sigma_m, s) for b in blocks]
    return tuple(np.concatenate(x) for x in zip(*parts))


def _gated(W: np.ndarray, r: np.ndarray, judged: np.ndarray, typical: float, s: PoseSettings) -> np.ndarray:
    """The observations ``W`` (n, F) whose residual ``r`` (n, F) is within ``s.robust_gate``
    times ``typical`` in the ``judged`` frames (F,); a frame keeps its points where too few would
    be left to fit (nothing to judge them by)."""
    out = judged[None] & W & (r > s.robust_gate * typical)
    enough = (W & ~out).sum(axis=0) >= s.robust_min_points
    return W & ~(out & enough[None])


def _inliers(shape: np.ndarray, P: np.ndarray, W: np.ndarray, sigma_m: float, s: PoseSettings, blocks) -> np.ndarray:
    """(n, T) bool: the observations ``W`` that the robust fits keep (see the module), each
    frame's fits in its block of ``blocks`` (:func:`frame_blocks`), the typical residual over all."""
    judged = W.sum(axis=0) >= s.robust_min_points
    if not judged.any():
        return W
    parts = [(b.rows(shape), b.take(P), b.take(W)) for b in blocks]

    def fits_and_residuals(use):  # least-squares poses on ``use``, residuals of every observation
        fits = [_fit_frames(x, p, u, sigma_m, s) for (x, p, _), u in zip(parts, use)]
        return np.concatenate([f[2] for f in fits]), [
            _residuals(x, p, w, f[0], f[1]) for (x, p, w), f in zip(parts, fits)
        ]

    def typical_of(rs):  # the median over judged frames of each frame's median residual
        return max(floor, float(np.nanmedian(np.concatenate([_frame_medians(r) for r in rs])[judged])))

    ok, r_ls = fits_and_residuals([w for _, _, w in parts])
    judged &= ok
    floor = np.sqrt(3.0) * sigma_m
    # hypotheses only where the least-squares fit leaves a point beyond the gate: elsewhere it
    # keeps every point, as the best hypothesis would
    typical = typical_of(r_ls)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # frames with no point
        worst = [np.nanmax(r, axis=0) if len(r) else np.full(r.shape[1], np.nan) for r in r_ls]
        suspect = judged & (np.concatenate(worst) > s.robust_gate * typical)
    if not suspect.any():
        return W
    keep = [w for _, _, w in parts]
    picks = [
        _best_hypotheses(x, p, w, r, np.flatnonzero(suspect[b.frames]), s)
        for b, (x, p, w), r in zip(blocks, parts, r_ls)
    ]
    for again in (False, True):
        if again:  # the least-squares pose of the inliers picks them again
            ok, picks = fits_and_residuals(keep)
            judged &= ok
        typical = typical_of([np.where(k, r, np.nan) for k, r in zip(keep, picks)])
        keep = [_gated(w, r, judged[b.frames], typical, s) for b, (_, _, w), r in zip(blocks, parts, picks)]
    out = np.zeros_like(W)
    for b, k in zip(blocks, keep):
        b.put(out, k)
    return out


def _carried_back(R: np.ndarray, t: np.ndarray, P: np.ndarray, W: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Sum over frames of each point's observations ``P`` (n, F, 3) carried back through poses
    ``R`` (F, 3, 3), ``t`` (F, 3), R^T (p - t), where ``W`` (n, F): (n, 3) metres, and their count (n,)."""
    back = ((np.where(W[..., None], P, 0.0) - t[None]).transpose(1, 0, 2) @ R).transpose(1, 0, 2)  # R^T (p - t)
    return (back * W[..., None]).sum(axis=1), W.sum(axis=1)


def swept_shape(P: np.ndarray, V: np.ndarray, ref: int, sigma_m: float, s: PoseSettings) -> np.ndarray:
    """(n, 3) start of a body's reference shape for tracklets: a sweep from the reference
    frame forward, then back, in blocks of ``_SWEEP_FRAMES`` frames, each block posed on the
    points known before it and every point seen there given the running mean of its
    observations carried back through those poses.

    Tracklets that never meet are related only through chains of others, and generalised
    Procrustes from the reference frame's points spreads along such a chain one tracklet's life
    per round and then straightens it slowly (a deformation over many lives changes each
    round's fit little); the sweep reaches every point at once, with each carried through
    poses fitted to many points seen many times.

    P : (n, T, 3) metres, V : (n, T) bool.
    """
    n_frames = V.shape[1]
    total = np.where(V[:, ref, None], P[:, ref], 0.0)
    count = V[:, ref].astype(float)
    first, last = _lives(V)
    after = range(ref + 1, n_frames, _SWEEP_FRAMES)
    before = range(ref - 1, -1, -_SWEEP_FRAMES)
    blocks = [np.arange(a, min(n_frames, a + _SWEEP_FRAMES)) for a in after]
    blocks += [np.arange(a, max(-1, a - _SWEEP_FRAMES), -1) for a in before]
    for frames in blocks:
        pts = np.flatnonzero((first <= frames.max()) & (last >= frames.min()))  # the points seen there
        Pb, Vb = P[pts[:, None], frames], V[pts[:, None], frames]
        known = count[pts] > 0
        shape = np.where(known[:, None], total[pts] / np.maximum(count[pts], 1.0)[:, None], 0.0)
        R, t, ok, _, _, _ = _fit_frames(shape, Pb, Vb & known[:, None], sigma_m, s)
        add, cnt = _carried_back(R, t, Pb, Vb & ok[None])
        total[pts] += add
        count[pts] += cnt
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(count[:, None] > 0, total / count[:, None], np.nan)


def body_poses(
    positions: np.ndarray,
    visible: np.ndarray,
    clustering: Clustering,
    sigma_m: float,
    ref: int | None = None,
    settings: IdentifySettings = DEFAULT_SETTINGS,
) -> BodyPoses:
    """Per-frame pose of every body relative to its reference shape.

    Parameters
    ----------
    positions : (N, T, 3) float64, metres, NaN where missing
    visible : (N, T) bool
    clustering : Clustering
    sigma_m : float
        Keypoint noise, for the degeneracy test and the predicted rotation uncertainty.
    ref : int, optional
        Reference frame; default :func:`reference_frame`.
    settings : IdentifySettings
        ``poses``: when a frame's pose is used, and the shape's refinement.
    """
    from obik_vision.identify.tracklets import is_long  # (tracklets imports attach, which imports this)

    labels = clustering.labels
    n_bodies = clustering.n_bodies
    n_frames = visible.shape[1]
    ref = reference_frame(labels, visible) if ref is None else ref
    s = settings.poses
    T = np.full((n_frames, n_bodies, 4, 4), np.nan)
    valid = np.zeros((n_frames, n_bodies), bool)
    n_vis = np.zeros((n_frames, n_bodies), np.int64)
    rms = np.full((n_frames, n_bodies), np.nan)
    rot_std = np.full((n_frames, n_bodies), np.nan)
    n_out = np.zeros((n_frames, n_bodies), np.int64)
    shapes = []
    for b in range(n_bodies):
        pts = np.flatnonzero(labels == b)
        P, V = positions[pts], visible[pts]
        # start from the reference frame's points; generalised Procrustes rounds over all frames
        # fill in the points hidden there and average out the noise
        shape = np.where(V[:, ref, None], P[:, ref], np.nan)
        long = is_long(V, settings)
        if long:  # a long recording's tracklets (see swept_shape)
            shape = swept_shape(P, V, ref, sigma_m, s)
        blocks = frame_blocks(V, long)
        for _ in range(s.gpa_rounds + 1):
            known = np.isfinite(shape).all(axis=1)
            use = _inliers(shape, P, V & known[:, None], sigma_m, s, blocks)
            R, t, ok, _, _, _ = _fit_blocks(shape, P, use, sigma_m, s, blocks)
            # the points the shape does not hold yet are placed by every frame's pose; the
            # next round judges them
            W = (use | (V & ~known[:, None])) & ok[None]
            total, cnt = np.zeros((len(pts), 3)), np.zeros(len(pts))
            for blk in blocks:
                f = blk.frames
                add, n_add = _carried_back(R[f], t[f], blk.take(P), blk.take(W))
                if blk.points is None:
                    total, cnt = add, n_add
                else:
                    total[blk.points] += add
                    cnt[blk.points] += n_add
            new = np.where(cnt[:, None] > 0, total / np.maximum(cnt, 1)[:, None], np.nan)
            if ok[ref]:  # keep the gauge: the reference frame's pose is the identity
                new = new @ R[ref].T + t[ref]
            shape = new
        known = np.isfinite(shape).all(axis=1)
        shapes.append(shape)
        use = _inliers(shape, P, V & known[:, None], sigma_m, s, blocks)
        R, t, ok, n, r, rs = _fit_blocks(shape, P, use, sigma_m, s, blocks)
        T[ok, b] = np.eye(4)
        T[ok, b, :3, :3], T[ok, b, :3, 3] = R[ok], t[ok]
        valid[:, b] = ok
        n_vis[:, b] = n
        n_out[:, b] = (V & known[:, None] & ~use).sum(axis=0)
        rms[ok, b] = r[ok]
        rot_std[ok, b] = rs[ok]
    return BodyPoses(T, valid, shapes, n_vis, rms, rot_std, ref, n_out)
