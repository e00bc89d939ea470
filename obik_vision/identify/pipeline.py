"""Identification end to end: tracks in, an :class:`Identification` out (no files, no rerun)."""

from __future__ import annotations

import itertools
from dataclasses import dataclass, replace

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
from obik_vision.identify.clustering import MIN_BODY_POINTS, MIN_CORE_FRAMES, SURPRISE_THRESHOLD, cluster_points
from obik_vision.identify.joints import NEAR_FACTOR, analyse_all_pairs, analyse_pair, near_revolute
from obik_vision.identify.noise import estimate_noise, estimate_noise_from_pairs
from obik_vision.identify.poses import body_poses
from obik_vision.identify.rigidity import MIN_SHARED_FRAMES, dissimilarities, pair_stats, point_noise
from obik_vision.identify.structure import build_structure, edge, is_tree, tree_edges, tree_words
from obik_vision.identify.types import Identification, JointTrajectory
from obik_vision.identify.values import closed_form_values, refine
from obik_vision.tracks import Tracks


@dataclass(frozen=True)
class IdentifySettings:
    """Knobs of identification; the defaults are scene-independent.

    Attributes
    ----------
    min_shared_frames : int
        Fewest co-visible frames for every kept pair of points (paper: 2).
    threshold : float
        Dendrogram cut on the family-wise surprise scale (2: 1% chance of splitting a body).
    min_body_points : int
        Smallest cluster kept as a body (paper: 4).
    refine : bool
        Run the maximum-likelihood refinement.
    max_nfev : int
        Iterations allowed to the refinement.
    robust : bool
        For image tracks (``attach``): each pair tested against its two points' own noise; each
        body's noise measured from its own fits; fragments of one body joined; observations no
        body's motion explains set aside and the whole found again; the points left out attached
        to the body whose motion explains them, and bodies sought among those still left.
        On the paper's keypoints (equal noise, all seen long) it changes the figures little.
    """

    min_shared_frames: int = MIN_SHARED_FRAMES
    threshold: float = SURPRISE_THRESHOLD
    min_body_points: int = MIN_BODY_POINTS
    refine: bool = True
    max_nfev: int = 50
    robust: bool = True


def _estimate_sigma(pos: np.ndarray, vis: np.ndarray, stats) -> tuple[float, str]:
    """The larger of the static points' scatter and the rigid distances' scatter (see noise)."""
    used = np.flatnonzero(stats.used)
    from_pairs = estimate_noise_from_pairs(stats.std_m[np.ix_(used, used)])
    try:
        from_static, n_static = estimate_noise(pos, vis)
    except InputError:
        return from_pairs, "estimated from the rigid distances (no static points)"
    if from_static >= from_pairs:
        return from_static, f"estimated from {n_static} static points"
    return from_pairs, (
        f"estimated from the rigid distances ({1000 * from_pairs:.3g} mm; the {n_static} static points "
        f"alone give {1000 * from_static:.3g} mm)"
    )


def _motions(pos, vis, clustering, sigma_m, ref=None):
    """Poses of the bodies, each body's own noise, and every pair's relative motion."""
    poses = body_poses(pos, vis, clustering, sigma_m, ref)
    noise = body_noise(poses, sigma_m)
    return poses, noise, analyse_all_pairs(poses, sigma_m, noise)


def _find_bodies(pos, vis, stats, sigma_m, settings):
    """Cluster the used points, then (robust) join fragments and attach the points left out."""
    notes = []
    dis = dissimilarities(stats, sigma_m, point_noise(stats, sigma_m) if settings.robust else None)
    clustering = cluster_points(stats, dis, settings.threshold, settings.min_body_points)
    if len(clustering.discarded):
        notes.append(
            f"{len(clustering.discarded)} points in no body: in groups of fewer than {settings.min_body_points}, "
            "or seen too little to fit exactly one body"
        )
    if clustering.n_bodies == 0:
        raise InputError(f"no rigid group of {settings.min_body_points} or more points was found")
    poses = body_poses(pos, vis, clustering, dis.sigma_m)
    noise = body_noise(poses, dis.sigma_m) if settings.robust else None
    pairs = analyse_all_pairs(poses, dis.sigma_m, noise)
    if settings.robust:
        clustering, poses, noise, pairs, merged, attached = _join_and_attach(
            pos, vis, clustering, poses, noise, pairs, dis.sigma_m
        )
        if merged:
            notes.append(f"{merged} clusters joined to others they move rigidly with (on their own noise)")
        if attached:
            notes.append(f"{attached} points outside the clustering joined the body whose motion explains them")
    return clustering, dis, poses, noise, pairs, notes


def _peel(pos, vis, clustering, poses, noise, pairs, sigma_m, settings, rounds: int = 3):
    """Bodies among the points no body took: cluster them alone (their own exclusion rule).

    The bodies found so far keep their reference frame: every body's shape starts from it, and
    a new group seen only where a link shows two points would otherwise choose another and take
    that link's poses away (3r seed 16's forearm, 22 points, lost every pose to a 6-point group
    of its own points). A group with no pose there is dissolved."""
    found = 0
    ref = poses.reference_frame
    for _ in range(rounds):
        left = np.flatnonzero((clustering.labels < 0) & (vis.sum(axis=1) >= MIN_CORE_FRAMES))
        if len(left) < settings.min_body_points:
            break
        sub = pair_stats(pos[left], vis[left], settings.min_shared_frames)
        if sub.used.sum() < settings.min_body_points:
            break
        # their own noise: the points left over are mostly on moving links, noisier than the
        # static background that dominates the global estimate, and at least as noisy as a
        # typical moving body found (the median over them, measured on their poses over every
        # frame: a high quantile of a few dozen leftover points alone moved by 1.7x between two
        # sets that differed by one point, paper-2r seed 0 at 0.14 mm against 0.24, and its
        # second link then fell apart into groups under 4; the noisiest body instead, a
        # mixture at 0.65 mm, let 3r seed 4's leftovers join two links)
        used = np.flatnonzero(sub.used)
        try:
            floor = max(sigma_m, moving_noise(poses, noise))
            sig = max(floor, estimate_noise_from_pairs(sub.std_m[np.ix_(used, used)]))
        except InputError:
            break
        dis = dissimilarities(sub, sig, point_noise(sub, sig))
        cl = cluster_points(sub, dis, settings.threshold, settings.min_body_points)
        if cl.n_bodies == 0:
            break
        labels = clustering.labels.copy()
        n0 = clustering.n_bodies
        inb = cl.labels >= 0
        labels[left[inb]] = n0 + cl.labels[inb]
        trial = replace(clustering, labels=labels)
        trial_poses = body_poses(pos, vis, trial, sigma_m, ref)
        frag = fragments(pos, vis, trial, trial_poses, np.arange(n0, trial.n_bodies), sigma_m)
        labels[np.isin(labels, n0 + np.flatnonzero(frag))] = -1
        if (labels >= n0).sum() == 0:
            break
        clustering = relabel(clustering, labels)
        poses, noise, pairs = _motions(pos, vis, clustering, sigma_m, ref)
        clustering, poses, noise, pairs, _, _ = _join_and_attach(
            pos, vis, clustering, poses, noise, pairs, sigma_m, ref
        )
        if clustering.n_bodies <= n0:
            break
        found += clustering.n_bodies - n0
    return clustering, poses, noise, pairs, found


def _join_and_attach(pos, vis, clustering, poses, noise, pairs, sigma_m, ref=None):
    """Fragments of one body joined, then points outside every body attached (see attach)."""
    n0 = clustering.n_bodies
    dropped = drop_unposed(clustering, poses)
    if dropped is not None and dropped.n_bodies:
        clustering = dropped
        poses, noise, pairs = _motions(pos, vis, clustering, sigma_m, ref)
    for _ in range(3):
        merged = merge_rigid(clustering, poses, pairs)
        if merged is None:
            break
        clustering = merged
        poses, noise, pairs = _motions(pos, vis, clustering, sigma_m, ref)
    n_merged = n0 - clustering.n_bodies
    before = int((clustering.labels >= 0).sum())
    attached = attach_by_motion(pos, vis, clustering, poses, noise)
    if attached is not None:
        clustering = attached
        poses, noise, pairs = _motions(pos, vis, clustering, sigma_m, ref)
    return clustering, poses, noise, pairs, n_merged, int((clustering.labels >= 0).sum()) - before


PARENT_RMS_RATIO = 1.2  # a tree whose whole fit leaves this much larger an RMS residual is ruled out
MAX_TREES = 8  # the single-DoF relations' spanning trees fitted one by one when there are no more


def _spanning_trees(structure, pairs, limit: int = MAX_TREES) -> list[frozenset[frozenset[int]]]:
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


def _decide_parents(structure, pairs, n_bodies, fit, near_pair=None):
    """The tree among those the pairwise tests allow whose whole fit is best (see structure).

    Tried, with as many joints: each alternative parent a joint lists (that relation first, the
    rest by Kruskal); every spanning tree of the single-DoF relations, when they form cycles and
    there are at most MAX_TREES trees (an alternative is a parent not below the child, so a
    chain built upside down offers none: 3r's forearm hung from the turret and the upper arm
    from the forearm, 7 mm RMS, where the right order leaves 0.2 mm); and each relation the
    tests put near a revolute joint (``near_pair(l, m)``: its best revolute fit; see
    ``joints.near_revolute``). A tree whose refined RMS residual is PARENT_RMS_RATIO
    times the best's or more is rejected, and the relations only it used are ruled out, so its
    parents are no longer offered as alternatives.

    Returns the refined (structure, trajectory, poses) and the notes on what was decided."""
    fits = {tree_edges(structure): (structure, fit(structure), pairs)}

    def consider(first, with_pairs, ruled_out=frozenset()):
        alt = build_structure(with_pairs, n_bodies, first=first, ruled_out=ruled_out)
        if tree_edges(alt) not in fits and len(alt.joints) == len(structure.joints):
            fits[tree_edges(alt)] = (alt, fit(alt), with_pairs)

    for jt in structure.joints:
        for a in jt.alternatives:
            consider(edge(a, jt.child), pairs)
    trees = _spanning_trees(structure, pairs)
    relations = frozenset().union(*trees)
    for tree in trees:
        consider(None, pairs, relations - tree)
    moving = {0} | {n for n in range(1, n_bodies + 1) if n - 1 not in structure.static_bodies}
    for i, p in enumerate(pairs):
        if near_pair is None or not near_revolute(p) or not {p.parent, p.child} <= moving:
            continue
        q = near_pair(p.parent, p.child)
        if q.dof == 1 and q.sv_pivot[0] < NEAR_FACTOR * q.threshold:
            consider(edge(p.parent, p.child), (*pairs[:i], q, *pairs[i + 1 :]))
    if len(fits) == 1:
        return (*fits[tree_edges(structure)][1], [])
    rms = {k: f[1][1].rms_residual_m for k, f in fits.items()}
    best = min(rms, key=lambda k: rms[k] if np.isfinite(rms[k]) else np.inf)
    lost = [k for k in fits if not rms[k] < PARENT_RMS_RATIO * rms[best]]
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


def identify(tracks: Tracks, sigma_m: float | None = None, settings: IdentifySettings | None = None) -> Identification:
    """Bodies, joints, structure and joint values from keypoint tracks.

    Parameters
    ----------
    tracks : Tracks
    sigma_m : float, optional
        Keypoint noise per axis, metres; estimated from the static points when ``None``.
    settings : IdentifySettings, optional

    Raises
    ------
    InputError
        Too few usable points, no frame with any point, noise not estimable.
    """
    settings = settings or IdentifySettings()
    pos, vis = tracks.positions, tracks.visible
    if not vis.any():
        raise InputError("no keypoint is visible in any frame")
    notes = []
    empty = int((~vis.any(axis=0)).sum())
    if empty:
        notes.append(f"{empty} of {tracks.n_frames} frames show no keypoint at all: no pose there")
    seen = vis.sum(axis=1) >= settings.min_shared_frames
    if seen.sum() < settings.min_body_points:
        raise InputError(
            f"only {int(seen.sum())} points are seen in {settings.min_shared_frames} frames or more; "
            f"identification needs at least {settings.min_body_points}"
        )
    if sigma_m is not None and not (np.isfinite(sigma_m) and sigma_m >= 0):
        raise InputError(f"noise sigma must be a non-negative number of metres, got {sigma_m}")
    stats = pair_stats(pos, vis, settings.min_shared_frames)
    if sigma_m is None:
        sigma_m, source = _estimate_sigma(pos, vis, stats)
    else:
        source = "given"
    excluded = int((~stats.used).sum())
    if excluded:
        notes.append(
            f"{excluded} points excluded: never seen, or sharing fewer than {settings.min_shared_frames} frames "
            "with some other point (the paper's rule, applied greedily)"
        )
    if stats.used.sum() < settings.min_body_points:
        raise InputError(
            f"only {int(stats.used.sum())} points remain after excluding those that share fewer than "
            f"{settings.min_shared_frames} frames with another; identification needs "
            f"at least {settings.min_body_points}"
        )
    clustering, dis, poses, noise, pairs, found = _find_bodies(pos, vis, stats, sigma_m, settings)
    if settings.robust:
        outliers = observation_outliers(pos, vis, clustering, poses, noise)
        if outliers.any():
            # the same again without the observations that no body's motion explains
            vis = vis & ~outliers
            pos = np.where(vis[..., None], pos, np.nan)
            stats = pair_stats(pos, vis, settings.min_shared_frames)
            clustering, dis, poses, noise, pairs, found = _find_bodies(pos, vis, stats, sigma_m, settings)
            found.insert(0, f"{int(outliers.sum())} observations set aside: far off their body's motion")
        clustering, poses, noise, pairs, peeled = _peel(pos, vis, clustering, poses, noise, pairs, sigma_m, settings)
        if peeled:
            found.append(f"{peeled} bodies found among the points left over by the first clustering")
    structure = build_structure(pairs, clustering.n_bodies)
    if settings.robust:
        # members on no body's motion set aside (a track that slid along an edge, one on another
        # body near the joint), and the relations tested again: taken unless a body is lost or
        # fewer are explained (a sliding track on the ground of rp seed 13 made it turn, 0.15
        # mm noise where the ground shows 0.07, and a joint of its own)
        off = off_body_members(pos, vis, clustering, poses, noise, range(clustering.n_bodies), dis.sigma_m)
        if len(off):
            labels = clustering.labels.copy()
            labels[off] = -1
            trial = relabel(clustering, labels)
            t_poses, t_noise, t_pairs = _motions(pos, vis, trial, dis.sigma_m)
            t_structure = build_structure(t_pairs, trial.n_bodies)
            if trial.n_bodies == clustering.n_bodies and len(t_structure.unidentified) <= len(structure.unidentified):
                clustering, poses, noise, pairs, structure = trial, t_poses, t_noise, t_pairs, t_structure
                found.append(
                    f"{len(off)} points set aside from their bodies: their typical residual is beyond the outlier "
                    "bound of the body's noise"
                )
    notes.extend(found)
    if settings.refine and structure.joints:

        def fit(s):
            v0 = closed_form_values(poses, s)
            return refine(s, clustering, poses, pos, vis, dis.sigma_m, v0, tracks.times, settings.max_nfev)

        def near_pair(l, m):  # noqa: E741
            return analyse_pair(poses, dis.sigma_m, l, m, noise, revolute=True)

        structure, trajectory, poses, decided = _decide_parents(structure, pairs, clustering.n_bodies, fit, near_pair)
        notes.extend(decided)
    else:
        values0 = closed_form_values(poses, structure)
        trajectory = JointTrajectory(values0, values0.copy(), tracks.times.copy(), False, np.nan)
    notes.extend(structure.notes)
    return Identification(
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
    )
