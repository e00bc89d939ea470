"""Identification end to end: tracks in, an :class:`Identification` out (no files, no rerun)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from obik_vision.errors import InputError
from obik_vision.identify.clustering import MIN_BODY_POINTS, SURPRISE_THRESHOLD, cluster_points
from obik_vision.identify.joints import analyse_all_pairs
from obik_vision.identify.noise import estimate_noise, estimate_noise_from_pairs
from obik_vision.identify.poses import body_poses
from obik_vision.identify.rigidity import MIN_SHARED_FRAMES, dissimilarities, pair_stats
from obik_vision.identify.structure import build_structure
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
    """

    min_shared_frames: int = MIN_SHARED_FRAMES
    threshold: float = SURPRISE_THRESHOLD
    min_body_points: int = MIN_BODY_POINTS
    refine: bool = True
    max_nfev: int = 50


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
    dis = dissimilarities(stats, sigma_m)
    clustering = cluster_points(stats, dis, settings.threshold, settings.min_body_points)
    if len(clustering.discarded):
        notes.append(
            f"{len(clustering.discarded)} points in no body: in groups of fewer than {settings.min_body_points}, "
            "or seen too little to fit exactly one body"
        )
    if clustering.n_bodies == 0:
        raise InputError(f"no rigid group of {settings.min_body_points} or more points was found")
    poses = body_poses(pos, vis, clustering, dis.sigma_m)
    pairs = analyse_all_pairs(poses, dis.sigma_m)
    structure = build_structure(pairs, clustering.n_bodies)
    values0 = closed_form_values(poses, structure)
    if settings.refine and structure.joints:
        structure, trajectory, poses = refine(
            structure, clustering, poses, pos, vis, dis.sigma_m, values0, tracks.times, settings.max_nfev
        )
    else:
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
