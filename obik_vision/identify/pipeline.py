"""Identification end to end: tracks in, an :class:`Identification` out (no files, no rerun)."""

from __future__ import annotations

import itertools
import logging
from dataclasses import replace

import numpy as np

from obik_vision.errors import InputError
from obik_vision.identify.attach import (
    attach_by_motion,
    body_noise,
    drop_unposed,
    fragments,
    merge_rigid,
    moving_noise,
    observation_outliers,
    off_body_members,
    relabel,
)
from obik_vision.identify.clustering import cluster_points
from obik_vision.identify.joints import analyse_all_pairs, analyse_pair, near_revolute
from obik_vision.identify.noise import (
    NoiseModel,
    estimate_noise,
    estimate_noise_from_pairs,
    noise_model,
    noise_notes,
    rigidity_test,
)
from obik_vision.identify.numbering import number_bodies
from obik_vision.identify.poses import body_poses
from obik_vision.identify.rigidity import dissimilarities, pair_stats, point_noise
from obik_vision.identify.robust import wrong_observations
from obik_vision.identify.settings import DEFAULT_SETTINGS, IdentifySettings
from obik_vision.identify.structure import build_structure, edge, is_tree, tree_edges, tree_words
from obik_vision.identify.tracklets import expand, is_long, select_for_poses, tracklet_bodies, vetted
from obik_vision.identify.types import Clustering, Dissimilarity, Identification, JointTrajectory, PairStats
from obik_vision.identify.values import closed_form_values, refine
from obik_vision.tracks import Tracks

__all__ = ["IdentifySettings", "identify"]

log = logging.getLogger(__name__)


def _estimate_sigma(pos: np.ndarray, vis: np.ndarray, stats, settings: IdentifySettings) -> tuple[float, str]:
    """The larger of the static points' scatter and the rigid distances' scatter (see noise)."""
    used = np.flatnonzero(stats.used)
    from_pairs = estimate_noise_from_pairs(stats.std_m[np.ix_(used, used)], settings)
    try:
        from_static, n_static = estimate_noise(pos, vis, settings)
    except InputError:
        return from_pairs, "estimated from the rigid distances (no static points)"
    if from_static >= from_pairs:
        return from_static, f"estimated from {n_static} static points"
    return from_pairs, (
        f"estimated from the rigid distances ({1000 * from_pairs:.3g} mm; the {n_static} static points "
        f"alone give {1000 * from_static:.3g} mm)"
    )


def _checked_sigma(given: float, stats, scales: np.ndarray | None, settings: IdentifySettings):
    """(sigma, source, the data's estimate or None): the noise given, unless the rigid distances
    show one ``noise.misstated_ratio`` times larger or smaller; then theirs, with one warning
    giving both figures. Every test of identification is stated in units of the noise, so a
    noise five times too large passes a joint as rigid and one five times too small calls noise
    a joint. (The rigid distances, not the static points: a link that moves slowly passes for
    static and can read several times the noise; their robust scales where the pre-pass made
    them, ``scales``, which the wrong observations it missed do not inflate.)"""
    used = np.flatnonzero(stats.used)
    try:
        spread = stats.std_m if scales is None else scales  # (a scale is a robust standard deviation)
        data = estimate_noise_from_pairs(spread[np.ix_(used, used)], settings)
    except InputError:
        return given, "given", None
    ratio, floor = settings.noise.misstated_ratio, settings.rigidity.sigma_floor_m
    if max(data, floor) / ratio <= max(given, floor) <= max(data, floor) * ratio:
        return given, "given", data
    words = (
        f"the noise given, {1000 * given:.3g} mm, is far from the {1000 * data:.3g} mm the rigid distances "
        "show: theirs is used"
    )
    log.warning("%s", words)
    return data, words, data


def _motions(pos, vis, clustering, sigma_m, ref, settings):
    """Poses of the bodies, each body's own noise, and every pair's relative motion (``sigma_m``:
    the noise model, or one sigma)."""
    poses = body_poses(pos, vis, clustering, NoiseModel.of(sigma_m).sigma_m, ref, settings)
    noise = body_noise(poses, sigma_m, settings)
    return poses, noise, analyse_all_pairs(poses, sigma_m, noise, settings)


def _find_bodies(pos, vis, stats, model: NoiseModel, settings):
    """Cluster the used points, then (robust) join fragments and attach the points left out."""
    notes = []
    min_points = settings.clustering.min_body_points
    dis = rigidity_test(pos, vis, stats, model, settings)
    clustering = cluster_points(stats, dis, settings)
    if len(clustering.discarded):
        notes.append(
            f"{len(clustering.discarded)} points in no body: in groups of fewer than {min_points}, "
            "or seen too little to fit exactly one body"
        )
    if clustering.n_bodies == 0:
        raise InputError(f"no rigid group of {min_points} or more points was found")
    poses = body_poses(pos, vis, clustering, dis.sigma_m, settings=settings)
    floored = replace(model, sigma_m=float(dis.sigma_m))
    noise = body_noise(poses, floored, settings) if settings.robust else None
    pairs = analyse_all_pairs(poses, floored, noise, settings)
    if settings.robust:
        clustering, poses, noise, pairs, merged, attached = _join_and_attach(
            pos, vis, clustering, poses, noise, pairs, floored, None, settings
        )
        if merged:
            notes.append(f"{merged} clusters joined to others they move rigidly with (on their own noise)")
        if attached:
            notes.append(f"{attached} points outside the clustering joined the body whose motion explains them")
    return clustering, dis, poses, noise, pairs, notes


def _peel(pos, vis, stats, clustering, poses, noise, pairs, model: NoiseModel, settings):
    """Bodies among the points no body took: cluster them alone (their own exclusion rule), up
    to ``attach.peel_rounds`` times, in the noise model of the rest (``model``: each point's
    noise at its depth, the bodies' jitter in their relations).

    The bodies found so far keep their reference frame: every body's shape starts from it, and
    a new group seen only where a link shows fewer points than a pose needs would otherwise
    choose another reference frame, one where that link's shape starts from too few points,
    and take all of that link's poses away. A group with no pose there is dissolved."""
    found = 0
    ref = poses.reference_frame
    min_points = settings.clustering.min_body_points
    for _ in range(settings.attach.peel_rounds):
        left = np.flatnonzero((clustering.labels < 0) & (vis.sum(axis=1) >= settings.clustering.min_core_frames))
        if len(left) < min_points:
            break
        sub = pair_stats(pos[left], vis[left], settings)
        if sub.used.sum() < min_points:
            break
        # their own noise: the points left over are mostly on moving links, noisier than the
        # static background that dominates the global estimate, so it is taken at least as
        # large as a typical moving body's found so far (the median over them, each from its
        # poses over every frame), and at least the model's at each point's depth. Neither a
        # high quantile over the few dozen leftover points alone, which swings with any one
        # point and can split a link into groups too small to keep, nor the noisiest body's,
        # which can be a mixture loose enough to let two links' leftovers join.
        at_depth = model.point_sigma_m(pos[left], vis[left])[sub.used]
        try:
            floor = np.maximum(at_depth, moving_noise(poses, noise, settings))
            sig, own = _leftover_noise(stats, sub, left, at_depth, floor, settings)
        except InputError:
            break
        dis = dissimilarities(sub, sig, own, settings)
        cl = cluster_points(sub, dis, settings)
        if cl.n_bodies == 0:
            break
        labels = clustering.labels.copy()
        n0 = clustering.n_bodies
        inb = cl.labels >= 0
        labels[left[inb]] = n0 + cl.labels[inb]
        trial = replace(clustering, labels=labels)
        trial_poses = body_poses(pos, vis, trial, model.sigma_m, ref, settings)
        frag = fragments(pos, vis, trial, trial_poses, np.arange(n0, trial.n_bodies), model, settings)
        labels[np.isin(labels, n0 + np.flatnonzero(frag))] = -1
        if (labels >= n0).sum() == 0:
            break
        clustering = relabel(clustering, labels)
        poses, noise, pairs = _motions(pos, vis, clustering, model, ref, settings)
        clustering, poses, noise, pairs, _, _ = _join_and_attach(
            pos, vis, clustering, poses, noise, pairs, model, ref, settings
        )
        if clustering.n_bodies <= n0:
            break
        found += clustering.n_bodies - n0
    return clustering, poses, noise, pairs, found


def _leftover_noise(stats, sub, left: np.ndarray, at_depth: np.ndarray, floor: np.ndarray, settings: IdentifySettings):
    """The noise of the leftover points ``left`` (those ``sub.used``), and each one's own (see
    ``rigidity.point_noise``), read from each point's rigid partners among *all* points where it
    has them. Among the leftovers alone, a point of a body already found (kept out of it by a few
    wrong observations of its own) has no rigid partner: its scatter relative to them is a
    joint's motion, centimetres, which would set the leftovers' noise and pass it, with that noise
    of its own, as rigid to all of them, a stray track in a new group whose poses it spoils.

    ``at_depth`` (n,): the model's noise at each used leftover point's depths (one sigma where
    the noise does not grow with depth); ``floor`` (n,): the least noise each is given. The
    leftovers' high quantile is taken over their own noise relative to the model's at their
    depth, and applied at each one's depth: a point near the camera is not tested on the noise
    of one far away. Returns (their typical noise, the median of the levels applied; each one's).

    Raises InputError where no noise can be read (too few points with rigid partners)."""
    at_depth = np.maximum(at_depth, settings.rigidity.sigma_floor_m)  # (a noise given as 0)
    own = np.full(len(stats.used), np.nan)
    own[stats.used] = point_noise(stats, 0.0, settings)
    mine = own[left[sub.used]]
    known = np.isfinite(mine)
    if known.sum() < settings.noise.min_static_points:
        used = np.flatnonzero(sub.used)
        level = np.maximum(floor, estimate_noise_from_pairs(sub.std_m[np.ix_(used, used)], settings))
        return float(np.median(level)), point_noise(sub, level, settings)
    ratio = float(np.sqrt(np.quantile((mine[known] / at_depth[known]) ** 2, settings.noise.pair_noise_quantile)))
    level = np.maximum(floor, ratio * at_depth)
    return float(np.median(level)), np.where(known, np.maximum(mine, level), point_noise(sub, level, settings))


def _join_and_attach(pos, vis, clustering, poses, noise, pairs, sigma_m, ref, settings):
    """Fragments of one body joined, then points outside every body attached (see attach)."""
    n0 = clustering.n_bodies
    dropped = drop_unposed(clustering, poses, settings)
    if dropped is not None and dropped.n_bodies:
        clustering = dropped
        poses, noise, pairs = _motions(pos, vis, clustering, sigma_m, ref, settings)
    for _ in range(settings.attach.merge_rounds):
        merged = merge_rigid(clustering, poses, pairs, settings)
        if merged is None:
            break
        clustering = merged
        poses, noise, pairs = _motions(pos, vis, clustering, sigma_m, ref, settings)
    n_merged = n0 - clustering.n_bodies
    n_in_bodies = int((clustering.labels >= 0).sum())
    attached = attach_by_motion(pos, vis, clustering, poses, noise, settings)
    if attached is not None:
        clustering = attached
        poses, noise, pairs = _motions(pos, vis, clustering, sigma_m, ref, settings)
    return clustering, poses, noise, pairs, n_merged, int((clustering.labels >= 0).sum()) - n_in_bodies


def _check_explained(
    poses, sigma_m: NoiseModel | float, settings: IdentifySettings, static: tuple[int, ...] = ()
) -> None:
    """InputError where a body's points do not move as one: its pose fits leave them, in the
    median frame, ``structure.max_rms_factor`` times their 3D noise (sqrt(3) sigma) or more, and
    as many times the moving bodies' own level (their lower median). Bodies that mix points of
    several links (too many wrong observations to tell them apart) fit no chain, and no chain
    is better than a wrong one. (The median over frames: the wrong observations left in a right
    body spoil a few frames, not most. The moving bodies' level: the noise estimated from rigid
    distances does not see the pose jitter all of a moving body's points share, which image
    tracks have: paper-2r from pixels leaves 0.5 mm on its moving bodies against 0.04 mm of
    estimated noise, 0.08 mm on the still ground. A mechanism with one moving body is compared
    with the noise alone... and with itself, so only a second moving body can show it mixed.)
    Or where its robust pose fits set aside ``structure.max_rejected_fraction`` of its points
    or more in the median frame: they fit the largest group that moves as one, and leave a
    mixed body's other points out, with small residuals on the rest. (Each body's noise is the
    model's at its points' depths, ``sigma_m`` where the noise does not grow with depth.)"""
    typical = np.full(poses.valid.shape[1], np.nan)
    for b in range(poses.valid.shape[1]):
        r = poses.rms_residual_m[poses.valid[:, b], b]
        if len(r):
            typical[b] = float(np.median(r))
    sigma = NoiseModel.of(sigma_m).body_sigma_m(poses)
    noise = np.sqrt(3.0) * sigma
    moving = np.array([b not in static for b in range(len(typical))]) & np.isfinite(typical)
    level = np.maximum(noise, float(np.percentile(typical[moving], 50, method="lower"))) if moving.any() else noise
    for b in range(len(typical)):
        valid = poses.valid[:, b]
        seen = poses.n_visible[valid, b] + poses.n_rejected[valid, b]
        rejected = float(np.median(poses.n_rejected[valid, b] / np.maximum(seen, 1))) if valid.any() else 0.0
        if rejected >= settings.structure.max_rejected_fraction:
            raise InputError(
                f"cannot decide: body {b}'s pose fits set aside {100 * rejected:.0f}% of its points in the median "
                "frame: it is not one body (too many wrong observations)"
            )
    for b in np.flatnonzero(typical > settings.structure.max_rms_factor * level):
        raise InputError(
            f"cannot decide: body {b}'s pose fits leave its points {1000 * typical[b]:.3g} mm RMS in the median "
            f"frame, {typical[b] / noise[b]:.0f} times their noise ({1000 * sigma[b]:.3g} mm a coordinate) and "
            f"{typical[b] / level[b]:.0f} times the moving bodies' level: it is not one body (too many wrong "
            "observations, or a noise far too small)"
        )


def _evidence_notes(structure, pairs) -> list[str]:
    """Where evidence decided the types: each joint's fits, and the relations it left undecided."""
    by_edge = {edge(p.parent, p.child): p for p in pairs if p.evidence is not None}
    out = []
    for j, jt in enumerate(structure.joints):
        p = by_edge.get(edge(jt.parent, jt.child))
        if p is not None:
            out.append(f"joint {j} ({jt.type}) by evidence: {p.evidence.words()}")
    for b in structure.unidentified:
        undecided = [p for e, p in by_edge.items() if b + 1 in e and p.evidence.undecided]
        for p in undecided:
            out.append(
                f"the evidence does not decide the relation of {tree_words(frozenset([edge(p.parent, p.child)]))}: "
                + p.evidence.words()
            )
    return out


def spanning_trees(
    structure, pairs, limit: int = DEFAULT_SETTINGS.structure.max_trees
) -> list[frozenset[frozenset[int]]]:
    """Every tree of single-DoF relations over the nodes ``structure`` places, when there are at
    most ``limit`` of them (none otherwise, and none when the relations form no cycle)."""
    nodes = {0} | {j.child for j in structure.joints}
    rel = sorted({edge(p.parent, p.child) for p in pairs if p.dof == 1 and {p.parent, p.child} <= nodes}, key=sorted)
    if len(rel) < len(nodes):
        return []
    out = []
    for combo in itertools.combinations(rel, len(nodes) - 1):
        if is_tree(combo, nodes):
            out.append(frozenset(combo))
            if len(out) > limit:
                return []
    return out


def decide_parents(structure, pairs, n_bodies, fit, near_pair=None, settings: IdentifySettings = DEFAULT_SETTINGS):
    """The tree among those the pairwise tests allow whose whole fit is best (see structure).

    Tried, with as many joints: each alternative parent a joint lists (that relation first, the
    rest by Kruskal); every spanning tree of the single-DoF relations, when they form cycles and
    there are at most ``structure.max_trees`` trees (an alternative is a parent not below the
    child, so a chain built upside down, a link hung from its grandparent and its parent from
    it, offers none, however much worse its whole fit is than the right order's); and each
    relation the tests put near a revolute joint (``near_pair(l, m)``: its best revolute fit;
    see ``joints.near_revolute``). A tree whose refined RMS residual is
    ``structure.parent_rms_ratio`` times the best's or more is rejected, and the relations only
    it used are ruled out, so its parents are no longer offered as alternatives.

    Returns the refined (structure, trajectory, poses) and the notes on what was decided."""
    fits = {tree_edges(structure): (structure, fit(structure), pairs)}

    def consider(first, with_pairs, ruled_out=frozenset()):
        alt = build_structure(with_pairs, n_bodies, first=first, ruled_out=ruled_out)
        if tree_edges(alt) not in fits and len(alt.joints) == len(structure.joints):
            fits[tree_edges(alt)] = (alt, fit(alt), with_pairs)

    for jt in structure.joints:
        for a in jt.alternatives:
            consider(edge(a, jt.child), pairs)
    trees = spanning_trees(structure, pairs, settings.structure.max_trees)
    relations = frozenset().union(*trees)
    for tree in trees:
        consider(None, pairs, relations - tree)
    moving = {0} | {n for n in range(1, n_bodies + 1) if n - 1 not in structure.static_bodies}
    for i, p in enumerate(pairs):
        if near_pair is None or not near_revolute(p, settings) or not {p.parent, p.child} <= moving:
            continue
        q = near_pair(p.parent, p.child)
        if q.dof == 1 and q.sv_pivot[0] < settings.joints.near_factor * q.threshold:
            consider(edge(p.parent, p.child), (*pairs[:i], q, *pairs[i + 1 :]))
    if len(fits) == 1:
        return (*fits[tree_edges(structure)][1], [])
    rms = {k: f[1][1].rms_residual_m for k, f in fits.items()}
    best = min(rms, key=lambda k: rms[k] if np.isfinite(rms[k]) else np.inf)
    lost = [k for k in fits if not rms[k] < settings.structure.parent_rms_ratio * rms[best]]
    if not lost:
        return (*fits[tree_edges(structure)][1], [])
    note = (
        "parents decided by the whole fit: "
        + "; ".join(f"with {tree_words(k)} the keypoints' RMS residual is {1000 * rms[k]:.3g} mm" for k in lost)
        + f", against {1000 * rms[best]:.3g} mm with {tree_words(best)}"
    )
    winner, result, used = fits[best]
    if used is not pairs:
        return (*result, [note])
    decided = build_structure(pairs, n_bodies, ruled_out=frozenset().union(*(k - best for k in lost)))
    if tree_edges(decided) != best:
        decided = winner
    same = [a.alternatives for a in decided.joints] == [a.alternatives for a in winner.joints]
    return (*(result if same else fit(decided)), [note])


def _long_bodies(pos, vis, sigma_m, settings):
    """Bodies of a long recording from windows (see identify.tracklets), on its working set:
    (working set, bodies, its clustering, poses, noise, pairs, the noise model, sigma's source,
    notes). Every test after the windows in the recording's noise model (``bodies.noise``), as
    a short recording's are in its own."""
    bodies = tracklet_bodies(pos, vis, sigma_m, settings)
    if (bodies.labels >= 0).sum() < settings.clustering.min_body_points:
        raise InputError(f"no rigid group of {settings.clustering.min_body_points} or more points was found")
    source = "given" if sigma_m is not None else f"estimated in each of {len(bodies.windows)} windows (their median)"
    model = bodies.noise
    selected = select_for_poses(bodies.labels, vis, settings)
    p, v = pos[selected], vis[selected]
    none = np.zeros(0, np.int64)
    clustering = Clustering(
        bodies.labels[selected], np.zeros((0, 4)), np.arange(len(selected)), settings.clustering.threshold, none, none
    )
    notes = list(bodies.notes)
    moved = 0
    for k in range(settings.tracklets.vet_rounds + 1):
        poses = body_poses(p, v, clustering, model.sigma_m, settings=settings)
        noise = body_noise(poses, model, settings)
        labels = vetted(clustering.labels, p, v, poses, noise, settings, model)
        if k == settings.tracklets.vet_rounds or (labels == clustering.labels).all():
            break
        moved += int((labels != clustering.labels).sum())
        clustering = relabel(clustering, labels)
    if moved:
        notes.append(f"{moved} tracklets of the working set moved or set aside by their motion")
    pairs = analyse_all_pairs(poses, model, noise, settings)
    if settings.robust:
        clustering, poses, noise, pairs, merged, _ = _join_and_attach(
            p, v, clustering, poses, noise, pairs, model, None, settings
        )
        if merged:
            notes.append(f"{merged} chains joined to others they move rigidly with (on their own noise)")
    return selected, bodies, clustering, poses, noise, pairs, model, source, notes


def identify(
    tracks: Tracks,
    sigma_m: float | None = None,
    settings: IdentifySettings | None = None,
    sigma_source: str | None = None,
) -> Identification:
    """Bodies, joints, structure and joint values from keypoint tracks.

    Parameters
    ----------
    tracks : Tracks
    sigma_m : float, optional
        Keypoint noise per axis, metres; estimated from the static points when ``None``.
    settings : IdentifySettings, optional
        Every stage's tuned numbers (see :mod:`~obik_vision.identify.settings`); the defaults
        when ``None``.
    sigma_source : str, optional
        Where ``sigma_m`` came from, when not from the user (``from_poses``: the poses' jitter):
        it is then taken as it is, not checked against the rigid distances.

    Raises
    ------
    InputError
        Too few usable points, no frame with any point, noise not estimable.
    """
    settings = DEFAULT_SETTINGS if settings is None else settings
    min_shared, min_points = settings.rigidity.min_shared_frames, settings.clustering.min_body_points
    pos, vis = tracks.positions, tracks.visible
    if not vis.any():
        raise InputError("no keypoint is visible in any frame")
    notes = []
    empty = int((~vis.any(axis=0)).sum())
    if empty:
        notes.append(f"{empty} of {tracks.n_frames} frames show no keypoint at all: no pose there")
    seen = vis.sum(axis=1) >= min_shared
    if seen.sum() < min_points:
        raise InputError(
            f"only {int(seen.sum())} points are seen in {min_shared} frames or more; "
            f"identification needs at least {min_points}"
        )
    if sigma_m is not None and not (np.isfinite(sigma_m) and sigma_m >= 0):
        raise InputError(f"noise sigma must be a non-negative number of metres, got {sigma_m}")
    scales = None
    long = is_long(vis, settings)
    if long:  # windows and chains, then the rest on a working set of the tracklets
        all_pos, all_vis = pos, vis
        selected, bodies, clustering, poses, noise, pairs, model, source, found = _long_bodies(
            pos, vis, sigma_m, settings
        )
        pos, vis, sigma_data = pos[selected], vis[selected], model.sigma_m
        empty = np.zeros((0, 0))
        stats = PairStats(np.ones(len(selected), bool), empty.astype(np.int64), empty, empty)
        dis = Dissimilarity(empty, empty, empty, model.sigma_m)
    elif settings.robust:
        # wrong matches cost their own observation, not their track (see identify.robust)
        wrong, scales = wrong_observations(pos, vis, settings)
        if wrong.any():
            vis = vis & ~wrong
            pos = np.where(vis[..., None], pos, np.nan)
            notes.append(
                f"{int(wrong.sum())} of {int(tracks.visible.sum())} observations set aside before clustering: "
                f"fewer than {settings.outliers.min_agree} of their rigid partners at their usual distance"
            )
    if not long:
        stats = pair_stats(pos, vis, settings)
        if sigma_m is None:
            sigma_m, source = _estimate_sigma(pos, vis, stats, settings)
            sigma_data = sigma_m
        elif sigma_source is not None:
            source, sigma_data = sigma_source, float(sigma_m)
        else:
            sigma_m, source, sigma_data = _checked_sigma(float(sigma_m), stats, scales, settings)
        excluded = int((~stats.used).sum())
        if excluded:
            notes.append(
                f"{excluded} points excluded: never seen, or sharing fewer than {min_shared} frames "
                "with some other point (the paper's rule, applied greedily)"
            )
        if stats.used.sum() < min_points:
            raise InputError(
                f"only {int(stats.used.sum())} points remain after excluding those that share fewer than "
                f"{min_shared} frames with another; identification needs at least {min_points}"
            )
        model = noise_model(pos, vis, sigma_m, stats, settings)
        clustering, dis, poses, noise, pairs, found = _find_bodies(pos, vis, stats, model, settings)
        if settings.robust:
            outliers = observation_outliers(pos, vis, clustering, poses, noise, settings)
            if outliers.any():
                # the same again without the observations that no body's motion explains
                vis = vis & ~outliers
                pos = np.where(vis[..., None], pos, np.nan)
                stats = pair_stats(pos, vis, settings)
                clustering, dis, poses, noise, pairs, found = _find_bodies(pos, vis, stats, model, settings)
                found.insert(0, f"{int(outliers.sum())} observations set aside: far off their body's motion")
            clustering, poses, noise, pairs, peeled = _peel(
                pos, vis, stats, clustering, poses, noise, pairs, model, settings
            )
            if peeled:
                found.append(f"{peeled} bodies found among the points left over by the first clustering")
    model = replace(model, sigma_m=float(dis.sigma_m))  # (floored: what the stages after clustering use)
    structure = build_structure(pairs, clustering.n_bodies)
    if settings.robust:
        # members on no body's motion set aside (a track that slid along an edge, one on another
        # body near the joint), and the relations tested again: taken unless a body is lost or
        # fewer are explained. One track sliding on the static ground is enough to make the
        # ground seem to turn, inflate its noise, and give it a joint of its own.
        off = off_body_members(pos, vis, clustering, poses, noise, range(clustering.n_bodies), model, settings)
        if len(off):
            labels = clustering.labels.copy()
            labels[off] = -1
            trial = relabel(clustering, labels)
            t_poses, t_noise, t_pairs = _motions(pos, vis, trial, model, None, settings)
            t_structure = build_structure(t_pairs, trial.n_bodies)
            if trial.n_bodies == clustering.n_bodies and len(t_structure.unidentified) <= len(structure.unidentified):
                clustering, poses, noise, pairs, structure = trial, t_poses, t_noise, t_pairs, t_structure
                found.append(
                    f"{len(off)} points set aside from their bodies: their typical residual is beyond the outlier "
                    "bound of the body's noise"
                )
    _check_explained(poses, model, settings, tuple(structure.static_bodies))
    notes.extend(found)
    own = model.body_sigma_m(poses) if noise is None else noise
    notes.extend(noise_notes(pos, vis, poses, tuple(structure.static_bodies), model, own, settings))
    if settings.refine and structure.joints and not long:  # (over tracklets: the closed form)

        def fit(s):
            v0 = closed_form_values(poses, s)
            return refine(s, clustering, poses, pos, vis, model, v0, tracks.times, settings)

        def near_pair(l, m):  # noqa: E741
            return analyse_pair(poses, model, l, m, noise, revolute=True, settings=settings)

        structure, trajectory, poses, decided = decide_parents(
            structure, pairs, clustering.n_bodies, fit, near_pair, settings
        )
        notes.extend(decided)
    else:
        values0 = closed_form_values(poses, structure)
        trajectory = JointTrajectory(values0, values0.copy(), tracks.times.copy(), False, np.nan)
    notes.extend(structure.notes)
    notes.extend(_evidence_notes(structure, pairs))
    ident = Identification(
        sigma_m=float(dis.sigma_m),
        sigma_source=source,
        stats=stats,
        dissimilarity=dis,
        clustering=clustering,
        poses=poses,
        pairs=pairs,
        structure=structure,
        trajectory=trajectory,
        notes=tuple(notes),
        sigma_data_m=None if sigma_data is None else float(sigma_data),
        noise=model,
    )
    if long:
        ident = expand(ident, bodies, selected, all_pos, all_vis, settings)
    return number_bodies(ident)  # one stable numbering, whatever order the stages found the bodies in
