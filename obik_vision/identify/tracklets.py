"""Bodies of a long recording made of many short tracklets: rigidity over windows, then chains.

Over a long recording an image track lives a small part of it (it leaves the view, is occluded,
is lost and found again as a new track), so most pairs of tracks never share a frame: the
whole-recording pairwise test (``rigidity.pair_stats``) has nothing to say about them, and its
N^2 T cost does not fit. So:

1. **Windows.** The recording is cut into windows of ``tracklets.window_frames`` frames every
   ``tracklets.step_frames``. In each, the tracklets seen in ``tracklets.min_frames`` frames or
   more (the ``tracklets.window_points`` best-seen) are tested and clustered as a short
   recording is (the pairwise test on each point's own noise, complete linkage, in the
   window's noise model: each point's noise at its depth where the window's points show the
   noise growing with depth, ``noise.NoiseModel``). For a fixed
   number of live tracks a window costs the same wherever it is, so the whole grows linearly
   in T. (A wrong observation makes its tracklet clash with its body in that window: it is
   left out there, and judged by its motion in step 4.)
2. **Chains.** Clusters of two windows that share ``tracklets.min_link_points`` tracklets or
   more are one body (windows that overlap, and farther ones through tracklets that outlive a
   window). Links are taken strongest first, and never between two chains that hold two
   clusters of one window that its own test told apart (most of their tested pairs not rigid:
   complete linkage parts two halves of one body on a single pair now and then). (A window where a
   joint rests holds both of its bodies in one cluster; the strongest link decides which body
   that cluster continues, and the other body's chain passes it by, through the tracklets that
   live across it.)
3. **Votes.** Each tracklet goes to the chain holding it in most of its frames (over the
   windows it was clustered in), if that is more than half of them; bodies of fewer than
   ``clustering.min_body_points`` tracklets, or chained over fewer than
   ``tracklets.min_chain_windows`` windows, are dropped (their tracklets are judged by their
   motion in step 4).
4. **A working set.** Poses, joints and values need only a few dozen points per body and
   frame: the longest tracklets of each body are taken until every frame it is seen in holds
   ``tracklets.pose_points`` of them (or all it has), and the rest of identification runs on
   those (:func:`select_for_poses`). Every other tracklet then joins the one body whose motion
   explains it, by the rule for points left out of a short recording's clustering
   (``attach.attach_by_motion``), at the mean of its observations carried back through that
   body's poses (:func:`expand`). Before that, the working set itself is judged by its motion,
   up to ``tracklets.vet_rounds`` times, and the poses fitted again on what is left
   (:func:`vetted`).

The recording's noise model, what poses, vetting, joints and attaching are tested in, is the
short recordings' (``noise.noise_model``): the windows' median sigma (or the one given), the
growth with depth fitted once to every window's points (their static points' scatter, or their
rigid partners', pooled), and the bodies' pose jitter measured on their poses.

The pairwise statistics and dissimilarities reported are those of the window around the
reference frame (a whole recording's are N x N and say nothing for pairs that never meet).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from scipy import stats

from obik_vision.errors import InputError
from obik_vision.identify.attach import body_noise, motion_choice
from obik_vision.identify.clustering import cluster_points
from obik_vision.identify.noise import (
    DepthSamples,
    NoiseModel,
    depth_samples,
    estimate_noise,
    estimate_noise_from_pairs,
    fit_depth,
    pooled_samples,
    rigidity_test,
)
from obik_vision.identify.rigidity import pair_stats
from obik_vision.identify.settings import DEFAULT_SETTINGS, IdentifySettings
from obik_vision.identify.types import BodyPoses, Clustering, Dissimilarity, Identification, PairStats

# Observations per block of the motion fits (:func:`attach_rest`): a bound on memory, not a
# tuned threshold (every block size gives the same fits), so it is no setting.
_BLOCK_OBS = 2**20


@dataclass(frozen=True)
class WindowResult:
    """One window's clustering.

    Attributes
    ----------
    frames : slice
        The window's frames.
    points : (n,) int64
        The tracklets clustered there (seen in ``tracklets.min_frames`` of its frames or more).
    labels : (n,) int64
        Their cluster in the window, -1 for none.
    seen : (n,) int64
        Frames each was seen in within the window.
    sigma_m : float
        The noise the window's test assumed, metres per axis.
    apart : (K, K) bool
        Clusters the window tells apart: most of the tested pairs between them are not rigid.
    depth : DepthSamples, optional
        What the window's points show of the noise against depth (``noise.depth_samples``),
        pooled over the windows for the recording's model.
    """

    frames: slice
    points: np.ndarray
    labels: np.ndarray
    seen: np.ndarray
    sigma_m: float
    apart: np.ndarray
    depth: DepthSamples | None = None


@dataclass(frozen=True)
class TrackletBodies:
    """Bodies over the whole recording from the windows (see the module).

    Attributes
    ----------
    labels : (N,) int64
        Body of every tracklet, -1 for none.
    clustered : (N,) bool
        Tracklets clustered in at least one window (the used points).
    noise : NoiseModel
        The recording's: sigma the one given or the median of the windows', its growth with
        depth fitted to every window's points, the bodies' jitter measured (see the module).
    windows : tuple of WindowResult
    notes : tuple of str
    """

    labels: np.ndarray
    clustered: np.ndarray
    noise: NoiseModel
    windows: tuple[WindowResult, ...]
    notes: tuple[str, ...]


def is_long(visible: np.ndarray, settings: IdentifySettings = DEFAULT_SETTINGS) -> bool:
    """Whether tracks ``visible`` (N, T) go through windows: more than ``tracklets.long_frames``
    frames, with most tracks seen in half of them or fewer. (Tracks seen in more than half the
    frames all meet, and the whole-recording test holds for them.)"""
    n_frames = visible.shape[1]
    return n_frames > settings.tracklets.long_frames and float(np.median(visible.sum(axis=1))) <= n_frames / 2


def windows(n_frames: int, settings: IdentifySettings = DEFAULT_SETTINGS) -> list[slice]:
    """Windows of ``tracklets.window_frames`` every ``tracklets.step_frames``, covering every
    frame; the last ends at the last frame."""
    s = settings.tracklets
    if n_frames <= s.window_frames:
        return [slice(0, n_frames)]
    starts = list(range(0, n_frames - s.window_frames, s.step_frames)) + [n_frames - s.window_frames]
    return [slice(a, a + s.window_frames) for a in sorted(set(starts))]


def _long_pairs(stats: PairStats, settings: IdentifySettings) -> PairStats:
    """``stats`` with only the pairs seen together in ``tracklets.min_frames`` frames or more
    (the others' spread NaN): what the window's noise is read from. A distance over a few frames
    varies by chance far less than its noise, and a point's k-th most rigid partner would be one
    of those."""
    return replace(stats, std_m=np.where(stats.counts >= settings.tracklets.min_frames, stats.std_m, np.nan))


def _window_sigma(pos: np.ndarray, vis: np.ndarray, stats: PairStats, settings: IdentifySettings) -> float:
    """The window's noise: the larger of its static points' scatter and its rigid distances'
    (the whole recording's rule, on the window's own points; ``stats``: its long pairs)."""
    used = np.flatnonzero(stats.used)
    from_pairs = estimate_noise_from_pairs(stats.std_m[np.ix_(used, used)], settings)
    try:
        from_static, _ = estimate_noise(pos, vis, settings)
    except InputError:
        return from_pairs
    return max(from_static, from_pairs)


def window_arrays(
    positions: np.ndarray, visible: np.ndarray, frames: slice, settings: IdentifySettings
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The tracklets tested in ``frames``: those seen in ``tracklets.min_frames`` of them or
    more, at most ``tracklets.window_points``, the best-seen first (ties: lowest index); and their
    (n, W, 3) positions and (n, W) visibility there."""
    seen = visible[:, frames].sum(axis=1)
    points = np.flatnonzero(seen >= settings.tracklets.min_frames)
    cap = settings.tracklets.window_points
    if len(points) > cap:
        points = np.sort(points[np.argsort(-seen[points], kind="stable")[:cap]])
    return points, positions[points, frames], visible[points, frames]


def window_test(
    pos: np.ndarray, vis: np.ndarray, sigma_m: float | None, settings: IdentifySettings
) -> tuple[PairStats, Dissimilarity, Clustering, DepthSamples | None]:
    """The pairwise test and the clustering of one window's tracklets, in the window's noise
    model as a short recording's (``sigma_m`` None: the window's own sigma; its growth with
    depth where the window's points show it), and what they show of the noise against depth."""
    stats = pair_stats(pos, vis, settings, exclude=False)
    if stats.used.sum() < 2:
        raise InputError("fewer than two points share frames")
    long_pairs = _long_pairs(stats, settings)
    sigma = _window_sigma(pos, vis, long_pairs, settings) if sigma_m is None else sigma_m
    samples = depth_samples(pos, vis, long_pairs, settings)
    dis = rigidity_test(pos, vis, stats, NoiseModel(float(sigma), fit_depth(samples, settings)), settings)
    # the dendrogram over the tracklets seen in more than half the window (and one frame): any
    # two of them share two frames or more, so each pair of them is tested; two tracklets that
    # never meet are no evidence, and a group of such would cluster at distance 0, whatever
    # their bodies (the others join a body by their tested pairs with it)
    return stats, dis, cluster_points(stats, dis, settings, core_frames=vis.shape[1] // 2 + 2), samples


def cluster_window(
    positions: np.ndarray, visible: np.ndarray, frames: slice, sigma_m: float | None, settings: IdentifySettings
) -> WindowResult:
    """Cluster the tracklets live in one window (see :func:`window_arrays`, :func:`window_test`)."""
    points, pos, vis = window_arrays(positions, visible, frames, settings)
    labels = np.full(len(points), -1, np.int64)
    sigma, apart, samples = np.nan, np.zeros((0, 0), bool), None
    if len(points) >= settings.clustering.min_body_points:
        try:
            _, dis, cl, samples = window_test(pos, vis, sigma_m, settings)
            labels, sigma = cl.labels, float(dis.sigma_m)
            apart = _apart(dis.surprise, labels[cl.used_points], settings.clustering.threshold)
        except InputError:  # a window with too few points, or none static or rigid: no evidence
            pass
    return WindowResult(frames, points, labels, vis.sum(axis=1), sigma, apart, samples)


def _apart(surprise: np.ndarray, labels: np.ndarray, threshold: float) -> np.ndarray:
    """(K, K) bool: cluster pairs most of whose tested pairs fail the rigidity test. Complete
    linkage keeps two clusters apart on a single failing pair, which noise gives two halves of
    one body now and then; two bodies fail on most of theirs."""
    k = int(labels.max(initial=-1)) + 1
    apart = np.zeros((k, k), bool)
    tested = np.isfinite(surprise)
    clash = tested & ~(surprise < threshold)
    for a in range(k):
        for b in range(a + 1, k):
            block = np.ix_(labels == a, labels == b)
            n = tested[block].sum()
            apart[a, b] = apart[b, a] = n > 0 and clash[block].sum() > n / 2
    return apart


class _Chains:
    """Union-find over the windows' clusters that never joins two clusters one window tells apart."""

    def __init__(self, window_of: np.ndarray, label_of: np.ndarray, apart: list[np.ndarray]):
        self.parent = np.arange(len(window_of))
        self.apart = apart
        self.members = [{int(w): [int(c)]} for w, c in zip(window_of, label_of)]  # window -> clusters

    def find(self, a: int) -> int:
        while self.parent[a] != a:
            self.parent[a] = self.parent[self.parent[a]]
            a = int(self.parent[a])
        return a

    def join(self, a: int, b: int) -> None:
        ra, rb = self.find(a), self.find(b)
        if ra == rb:
            return
        ma, mb = self.members[ra], self.members[rb]
        for w in ma.keys() & mb.keys():
            if self.apart[w][np.ix_(ma[w], mb[w])].any():
                return
        self.parent[rb] = ra
        for w, cs in mb.items():
            ma.setdefault(w, []).extend(cs)


def chain(results: list[WindowResult], n_points: int, settings: IdentifySettings = DEFAULT_SETTINGS) -> np.ndarray:
    """(N,) int64 body of every tracklet from the windows' clusters (steps 2-3 of the module);
    bodies numbered by decreasing size, -1 for none."""
    # every window cluster a node: node = offset[w] + label
    offset = np.concatenate([[0], np.cumsum([int(r.labels.max(initial=-1)) + 1 for r in results])])
    window_of = np.repeat(np.arange(len(results)), np.diff(offset))
    label_of = np.arange(len(window_of)) - offset[window_of]
    links = []
    for i, a in enumerate(results):
        for j in range(i + 1, len(results)):
            b = results[j]
            common, ia, ib = np.intersect1d(a.points, b.points, assume_unique=True, return_indices=True)
            ok = (a.labels[ia] >= 0) & (b.labels[ib] >= 0)
            pairs, counts = np.unique(
                np.stack([offset[i] + a.labels[ia[ok]], offset[j] + b.labels[ib[ok]]]), axis=1, return_counts=True
            )
            links += [
                (int(c), int(u), int(v))
                for (u, v), c in zip(pairs.T, counts)
                if c >= settings.tracklets.min_link_points
            ]
    chains = _Chains(window_of, label_of, [r.apart for r in results])
    for _, u, v in sorted(links, key=lambda x: (-x[0], x[1], x[2])):
        chains.join(u, v)
    root = np.array([chains.find(k) for k in range(len(window_of))], np.int64)
    # each tracklet's vote: the frames it was seen in, per chain
    pt, ch, wt = [], [], []
    for w, r in enumerate(results):
        ok = r.labels >= 0
        pt.append(r.points[ok])
        ch.append(root[offset[w] + r.labels[ok]])
        wt.append(r.seen[ok])
    pt, ch, wt = (np.concatenate(x) if x else np.zeros(0, np.int64) for x in (pt, ch, wt))
    labels = np.full(n_points, -1, np.int64)
    if not len(pt):
        return labels
    key, inv = np.unique(np.stack([pt, ch]), axis=1, return_inverse=True)
    votes = np.bincount(inv.ravel(), weights=wt)
    total = np.bincount(pt, weights=wt, minlength=n_points)
    best = np.full(n_points, -1.0)
    np.maximum.at(best, key[0], votes)
    win = votes == best[key[0]]
    winner = np.full(n_points, -1, np.int64)
    winner[key[0][win]] = key[1][win]
    majority = best > 0.5 * total
    labels[majority] = winner[majority]
    # chains as bodies, by decreasing size (ties: lowest tracklet first); small ones and those
    # of too few windows dropped
    n_windows = {int(c): len(np.unique(window_of[root == c])) for c in np.unique(root)}
    out = np.full(n_points, -1, np.int64)
    kept = [
        c
        for c in np.unique(labels[labels >= 0])
        if (labels == c).sum() >= settings.clustering.min_body_points
        and n_windows[int(c)] >= settings.tracklets.min_chain_windows
    ]
    order = sorted(kept, key=lambda c: (-(labels == c).sum(), int(np.argmax(labels == c))))
    for body, c in enumerate(order):
        out[labels == c] = body
    return out


def tracklet_bodies(
    positions: np.ndarray,
    visible: np.ndarray,
    sigma_m: float | None = None,
    settings: IdentifySettings = DEFAULT_SETTINGS,
) -> TrackletBodies:
    """Bodies of a long recording (steps 1-3 of the module).

    Parameters
    ----------
    positions : (N, T, 3) float64, metres; NaN where missing
    visible : (N, T) bool
    sigma_m : float, optional
        Keypoint noise per axis, metres; each window's own estimate when None.
    settings : IdentifySettings
        ``tracklets``: the windows and the chains; the rest as for a short recording.
    """
    results = [cluster_window(positions, visible, w, sigma_m, settings) for w in windows(visible.shape[1], settings)]
    sigmas = np.array([r.sigma_m for r in results])
    if not np.isfinite(sigmas).any():
        raise InputError(
            f"no window of {settings.tracklets.window_frames} frames holds a rigid group of "
            f"{settings.clustering.min_body_points} or more points"
        )
    labels = chain(results, len(visible), settings)
    clustered = np.zeros(len(visible), bool)
    for r in results:
        clustered[r.points[r.labels >= 0]] = True
    n_win, n_in = len(results), int((labels >= 0).sum())
    notes = [
        f"bodies found in {n_win} windows of {settings.tracklets.window_frames} frames and chained through the "
        f"tracklets they share: {n_in} of {len(visible)} tracklets in {int(labels.max()) + 1} bodies"
    ]
    left = int((clustered & (labels < 0)).sum())
    if left:
        notes.append(f"{left} tracklets clustered in some window but in no body: their windows disagree")
    sigma = float(np.nanmedian(sigmas)) if sigma_m is None else float(sigma_m)
    depth = fit_depth(pooled_samples([r.depth for r in results]), settings)
    noise = NoiseModel(sigma, depth, jitter=True)
    return TrackletBodies(labels, clustered, noise, tuple(results), tuple(notes))


def select_for_poses(
    labels: np.ndarray, visible: np.ndarray, settings: IdentifySettings = DEFAULT_SETTINGS
) -> np.ndarray:
    """(n,) int64 sorted indices of the tracklets carried into poses (step 4 of the module):
    per body, the longest first, each taken while a frame of its life holds fewer than
    ``tracklets.pose_points`` taken ones."""
    k = settings.tracklets.pose_points
    seen = visible.sum(axis=1)
    taken = []
    for b in range(int(labels.max(initial=-1)) + 1):
        members = np.flatnonzero(labels == b)
        cover = np.zeros(visible.shape[1], np.int64)
        for i in members[np.argsort(-seen[members], kind="stable")]:
            frames = np.flatnonzero(visible[i])
            if len(frames) and cover[frames].min() < k:
                cover[frames] += 1
                taken.append(i)
    return np.sort(np.asarray(taken, np.int64))


def _motion_fits(positions, visible, points, T_cam_from_ref, valid, min_frames) -> tuple[np.ndarray, np.ndarray]:
    """Each point under one body's motion (``attach.motion_residuals``, over the observations
    alone): its mean observation carried back through the poses, (n, 3) metres, and its mean
    squared residual per axis, (n,) m^2 (inf where seen in fewer than ``min_frames`` posed
    frames). In blocks of points, so that memory follows the observations, not N x T."""
    x = np.full((len(points), 3), np.nan)
    msr = np.full(len(points), np.inf)
    block = max(1, _BLOCK_OBS // max(1, visible.shape[1]))
    for start in range(0, len(points), block):
        pts = points[start : start + block]
        obs_p, obs_t = np.nonzero(visible[pts] & valid[None])
        if not len(obs_p):
            continue
        p = positions[pts[obs_p], obs_t]
        R, t = T_cam_from_ref[obs_t, :3, :3], T_cam_from_ref[obs_t, :3, 3]
        back = np.einsum("nji,nj->ni", R, p - t)  # R^T (p - t)
        cnt = np.bincount(obs_p, minlength=len(pts))
        mean = np.stack([np.bincount(obs_p, weights=back[:, c], minlength=len(pts)) for c in range(3)], axis=1)
        mean /= np.maximum(cnt, 1)[:, None]
        r2 = ((p - np.einsum("nij,nj->ni", R, mean[obs_p]) - t) ** 2).sum(axis=1)
        ok = cnt >= min_frames
        # 3 (n - 1) residual degrees of freedom: the position took three
        msr[start : start + block][ok] = np.bincount(obs_p, weights=r2, minlength=len(pts))[ok] / (3 * (cnt[ok] - 1))
        x[start : start + block][cnt > 0] = mean[cnt > 0]
    return x, msr


def _all_motion_fits(poses, positions, visible, points, settings) -> tuple[np.ndarray, np.ndarray]:
    """:func:`_motion_fits` of ``points`` under every body's poses: (B, n, 3) positions in each
    body's reference, (n, B) mean squared residuals per axis."""
    n_b = poses.valid.shape[1]
    xs, msr = np.full((n_b, len(points), 3), np.nan), np.full((len(points), n_b), np.inf)
    for b in range(n_b):
        xs[b], msr[:, b] = _motion_fits(
            positions, visible, points, poses.T_cam_from_ref[:, b], poses.valid[:, b], settings.attach.min_attach_frames
        )
    return xs, msr


def attach_rest(
    ident: Identification,
    positions: np.ndarray,
    visible: np.ndarray,
    rest: np.ndarray,
    settings: IdentifySettings = DEFAULT_SETTINGS,
) -> tuple[np.ndarray, np.ndarray]:
    """The body of each tracklet of ``rest`` by its motion (``attach.attach_by_motion``'s rule:
    within ``attach.attach_noise_factor`` times the body's noise, every other body
    ``attach.attach_decisive`` times worse), -1 for none; and its reference position there,
    (len(rest), 3) metres."""
    xs, msr = _all_motion_fits(ident.poses, positions, visible, rest, settings)
    noise = ident.sigma_m if ident.noise is None else ident.noise
    best, join = motion_choice(msr, body_noise(ident.poses, noise, settings), settings)
    return np.where(join, best, -1), xs[best, np.arange(len(rest))]


def vetted(
    labels: np.ndarray,
    positions: np.ndarray,
    visible: np.ndarray,
    poses: BodyPoses,
    noise_m: np.ndarray,
    settings: IdentifySettings = DEFAULT_SETTINGS,
    model: NoiseModel | None = None,
) -> np.ndarray:
    """(n,) int64 bodies of the working set judged again by their motion (step 4 of the module):
    a tracklet whose mean squared residual under its body's poses is beyond what the body's
    noise ``noise_m`` (B,) leaves over its life but once in 1 / ``tracklets.vet_false_alarm``
    (chi-square on its 3 (n - 1) degrees of freedom) goes to the body that explains it by
    ``attach``'s rule, or to none. Where the noise grows with depth (``model``), a tracklet's
    noise is at least the model's at its own depths: a body's noise is its points' typical
    one, and a static wall receding from 0.8 m to 1.6 m has points four times noisier at the far
    end, whose motion its poses explain all the same. (Not ``attach``'s bound of several times the noise: a
    tracklet that lives long and is off by a little bends the poses by as much as one that is
    off by much and lives short.)

    A window where a joint barely moves clusters its two bodies as one, and the tracklets that
    live only there follow the chain that cluster continued, half of them the wrong body. Each
    such tracklet pulls its body's poses where it is seen, and every tracklet placed in the
    shape through those poses carries the error on, so a few of them tilt a body's poses by a
    degree or more, and its joints are lost. Over its whole life the other body's motion tells
    it apart, where the window's pairwise test did not."""
    members = np.flatnonzero(labels >= 0)
    _, msr = _all_motion_fits(poses, positions, visible, members, settings)
    own = labels[members]
    dof = 3 * np.maximum((visible[members] & poses.valid[:, own].T).sum(axis=1) - 1, 1)
    bound = stats.chi2.isf(settings.tracklets.vet_false_alarm, dof) / dof
    mine = noise_m[own]
    if model is not None and model.depth is not None:
        mine = np.maximum(mine, model.point_sigma_m(positions, visible)[members])
    explained = msr[np.arange(len(members)), own] <= bound * mine**2
    best, join = motion_choice(msr, noise_m, settings)
    out = labels.copy()
    out[members[~explained]] = np.where(join, best, -1)[~explained]
    return out


def expand(
    ident: Identification,
    bodies: TrackletBodies,
    selected: np.ndarray,
    positions: np.ndarray,
    visible: np.ndarray,
    settings: IdentifySettings = DEFAULT_SETTINGS,
) -> Identification:
    """The identification of the working set ``selected`` over every tracklet (step 4): each
    other one seen in ``attach.min_attach_frames`` frames or more joins the body whose motion
    explains it (:func:`attach_rest`). The pairwise statistics reported become those of the
    window around the reference frame (see the module)."""
    labels = np.full(len(visible), -1, np.int64)
    labels[selected] = ident.clustering.labels
    rest = np.setdiff1d(np.flatnonzero(visible.sum(axis=1) >= settings.attach.min_attach_frames), selected)
    labels[rest], x_rest = attach_rest(ident, positions, visible, rest, settings)
    poses = ident.poses
    reference = []
    for b in range(ident.clustering.n_bodies):
        members = np.flatnonzero(labels == b)
        shape = np.full((len(members), 3), np.nan)
        mine = np.isin(members, selected)
        shape[mine] = poses.reference[b]  # the working set keeps the shape identification fitted
        shape[~mine] = x_rest[np.searchsorted(rest, members[~mine])]
        reference.append(shape)
    stats, dis, window_cl = _reference_window(
        positions, visible, bodies, poses.reference_frame, ident.sigma_m, settings
    )
    clustering = replace(
        ident.clustering,
        labels=labels,
        linkage=window_cl.linkage,
        used_points=window_cl.used_points,
        threshold=window_cl.threshold,
        discarded=np.flatnonzero(bodies.clustered & (labels < 0)),
        linkage_points=window_cl.linkage_points,
    )
    return replace(
        ident, stats=stats, dissimilarity=dis, clustering=clustering, poses=replace(poses, reference=reference)
    )


def _reference_window(positions, visible, bodies: TrackletBodies, ref: int, sigma_m: float, settings):
    """The pairwise test of the window whose middle is nearest the reference frame, in the
    whole recording's point indices: (PairStats with ``used`` over every tracklet and the
    window's (n, n) matrices, Dissimilarity, Clustering of its points)."""
    r = min(bodies.windows, key=lambda w: abs((w.frames.start + w.frames.stop) / 2 - ref))
    points, pos, vis = window_arrays(positions, visible, r.frames, settings)
    stats, dis, cl, _ = window_test(pos, vis, sigma_m, settings)
    used = points[np.flatnonzero(stats.used)]
    window_cl = replace(cl, used_points=used, linkage_points=points[cl.linkage_points])
    return replace(stats, used=bodies.clustered.copy()), dis, window_cl
