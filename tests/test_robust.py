"""Identification on data that breaks its assumptions: wrong observations, a misstated noise."""

import logging
from dataclasses import replace

import numpy as np
import pytest

from obik_vision.evaluate import with_uniform_outliers
from obik_vision.identify.clustering import adjusted_rand_index
from obik_vision.identify.pipeline import identify
from obik_vision.identify.robust import distance_modes, wrong_observations

from .helpers import chain_world


def _corrupted(world, fraction, seed=1):
    p, wrong = with_uniform_outliers(world.tracks.positions, fraction, np.random.default_rng(seed))
    return replace(world.tracks, positions=p), wrong


def _right(ident, world) -> bool:
    labels = ident.clustering.labels
    kept = labels >= 0
    types = [j.type for j in ident.structure.joints]
    parents = [(j.parent, j.child) for j in ident.structure.joints]
    return (
        ident.clustering.n_bodies == 3
        and adjusted_rand_index(labels[kept], world.body[kept]) == 1.0
        and types == [j.type for j in world.joints]
        and len({p for p, _ in parents}) == 2  # a chain: ground -> 1 -> 2
        and not ident.structure.unidentified
    )


def test_uniform_outliers_replace_the_fraction_asked_within_the_box():
    w = chain_world(sigma_m=0.001, missing=0.2)
    p, wrong = with_uniform_outliers(w.tracks.positions, 0.2, np.random.default_rng(0))
    seen = w.tracks.visible
    assert wrong.sum() == round(0.2 * seen.sum()) and not (wrong & ~seen).any()
    box = w.tracks.positions[seen]
    assert (p[wrong] >= box.min(axis=0)).all() and (p[wrong] <= box.max(axis=0)).all()
    assert np.array_equal(p[seen & ~wrong], w.tracks.positions[seen & ~wrong])


def test_distance_mode_of_a_rigid_pair_survives_a_third_of_its_frames_wrong():
    rng = np.random.default_rng(0)
    n_frames = 120
    a = rng.normal(0, 0.001, (n_frames, 3))
    b = np.array([0.1, 0.0, 0.0]) + rng.normal(0, 0.001, (n_frames, 3))
    bad = rng.random(n_frames) < 0.35
    b[bad] = rng.uniform(-0.5, 0.5, (int(bad.sum()), 3))
    P = np.stack([a, b])
    mode, scale, support = distance_modes(P, np.ones((2, n_frames), bool))
    assert abs(mode[0, 1] - 0.1) < 0.001  # the mean is centimetres off
    assert abs(np.mean(np.linalg.norm(a - b, axis=1)) - 0.1) > 0.05
    # a distance's noise is sqrt(2) mm; the frames at the mode are the clean ones
    assert 0.001 < scale[0, 1] < 0.002
    assert abs(support[0, 1] - (~bad).mean()) < 0.05


@pytest.mark.parametrize("fraction", [0.05, 0.2, 0.35])
def test_wrong_observations_are_found_and_cost_little_else(fraction):
    w = chain_world(sigma_m=0.001, missing=0.1, n_frames=100)
    tracks, wrong = _corrupted(w, fraction)
    found, _ = wrong_observations(tracks.positions, tracks.visible)
    assert (found & wrong).sum() >= 0.97 * wrong.sum()
    clean = tracks.visible & ~wrong
    # a right observation is lost where fewer than 3 of its partners are right there too
    assert (found & clean).sum() <= 0.3 * clean.sum()


def test_clean_tracks_lose_no_observation():
    w = chain_world(sigma_m=0.001, missing=0.1, n_frames=100)
    found, _ = wrong_observations(w.tracks.positions, w.tracks.visible)
    assert found.sum() <= 0.002 * w.tracks.visible.sum()


@pytest.mark.parametrize("fraction", [0.0, 0.05, 0.2, 0.35])
def test_identification_with_wrong_observations_is_right(fraction):
    w = chain_world(sigma_m=0.001, missing=0.1, n_frames=100)
    tracks, _ = _corrupted(w, fraction)
    ident = identify(tracks, 0.001)
    assert _right(ident, w), [(j.parent, j.child, j.type) for j in ident.structure.joints]


def test_without_the_robust_steps_a_few_wrong_observations_break_it():
    """The control: the plain pipeline (the paper's) on the same tracks finds no chain."""
    from obik_vision.errors import InputError
    from obik_vision.identify.settings import IdentifySettings

    w = chain_world(sigma_m=0.001, missing=0.1, n_frames=100)
    tracks, _ = _corrupted(w, 0.05)
    try:
        ident = identify(tracks, 0.001, IdentifySettings(robust=False))
    except InputError:
        return
    assert not _right(ident, w)


@pytest.mark.parametrize("factor", [0.5, 1.0, 2.0, 5.0])
def test_a_misstated_noise_does_not_change_the_types(factor, caplog):
    w = chain_world(sigma_m=0.001, missing=0.1, n_frames=100, types=("revolute", "prismatic"))
    with caplog.at_level(logging.WARNING, logger="obik_vision"):
        ident = identify(w.tracks, factor * 0.001)
    assert _right(ident, w)
    warned = [r.getMessage() for r in caplog.records if "far from" in r.getMessage()]
    if factor == 5.0:
        assert len(warned) == 1 and "5 mm" in warned[0]
        assert ident.sigma_source == warned[0]
        assert 0.0007 < ident.sigma_m < 0.002
    elif factor == 1.0:  # (at 0.5 and 2, the estimate's own error decides whether it warns)
        assert not warned and ident.sigma_source == "given"


def test_a_body_whose_points_do_not_move_as_one_means_cannot_decide():
    """The check identification makes before it writes a chain: a body whose pose fits leave
    its points, in the median frame, 5 times their 3D noise or more is not one body."""
    from types import SimpleNamespace

    from obik_vision.errors import InputError
    from obik_vision.identify.pipeline import _check_explained
    from obik_vision.identify.settings import DEFAULT_SETTINGS

    sigma = 0.001
    rms = np.full((40, 2), np.sqrt(3) * sigma)
    rms[:5, 1] = 0.1  # a few frames spoilt by wrong observations: still one body
    n_rejected = np.zeros((40, 2), np.int64)
    n_rejected[:5, 1] = 3  # a few frames' wrong observations set aside: still one body
    poses = SimpleNamespace(
        valid=np.ones((40, 2), bool), rms_residual_m=rms, n_visible=np.full((40, 2), 8), n_rejected=n_rejected
    )
    _check_explained(poses, sigma, DEFAULT_SETTINGS)
    rms[:, 1] = 6 * np.sqrt(3) * sigma
    with pytest.raises(InputError, match="cannot decide: body 1's pose fits"):
        _check_explained(poses, sigma, DEFAULT_SETTINGS)
    # every body leaves the same, far above the noise estimated from rigid distances: the pose
    # jitter image tracks share (paper-2r from pixels: 0.5 mm against 0.04 mm), not a mixed body
    rms[:] = 12 * np.sqrt(3) * sigma
    _check_explained(poses, sigma, DEFAULT_SETTINGS)
    # a body whose robust fits leave a third of its points out in most frames: two links' points,
    # the fit on the larger group (small residuals on its inliers)
    rms[:] = np.sqrt(3) * sigma
    n_rejected[:30, 0] = 4
    with pytest.raises(InputError, match="cannot decide: body 0's pose fits set aside 33%"):
        _check_explained(poses, sigma, DEFAULT_SETTINGS)


def _turning_body(n_frames=30, n_points=10, sigma=0.001, seed=0):
    """(N, T, 3) points of one rigid body turning about y (1 mm noise), its (T, 3, 3) rotations."""
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(seed)
    x = rng.uniform(-0.1, 0.1, (n_points, 3)) + [0.0, 0.0, 1.5]
    R = Rotation.from_rotvec(np.outer(np.linspace(0.0, 1.0, n_frames), [0.0, 1.0, 0.0])).as_matrix()
    c = x.mean(axis=0)
    p = np.einsum("tij,nj->nti", R, x - c) + c + rng.normal(0.0, sigma, (n_points, n_frames, 3))
    return p, R


def test_pose_fits_set_aside_the_points_off_their_body():
    """Two of a frame's ten points 5 cm off: the robust fit sets aside those two, and its pose
    is as good as on clean data; a least-squares fit turns by degrees (the control)."""
    from obik_vision.identify.poses import body_poses
    from obik_vision.identify.settings import DEFAULT_SETTINGS
    from obik_vision.identify.types import Clustering

    p, R = _turning_body()
    vis = np.ones(p.shape[:2], bool)
    bad = np.zeros_like(vis)
    bad[[2, 7], 10:16] = True
    p_bad = p.copy()
    p_bad[bad] += [0.05, 0.0, -0.05]
    n = len(p)
    cl = Clustering(np.zeros(n, np.int64), np.zeros((0, 4)), np.arange(n), 1.0, np.zeros(0, np.int64), np.arange(n))
    plain = replace(DEFAULT_SETTINGS, poses=replace(DEFAULT_SETTINGS.poses, robust_min_points=len(p) + 1))

    def turn_error_deg(poses):
        from scipy.spatial.transform import Rotation

        ref = poses.reference_frame
        rel = np.einsum("tij,kj->tik", R, R[ref])  # true motion from the reference frame
        est = poses.T_cam_from_ref[:, 0, :3, :3]
        return np.degrees(Rotation.from_matrix(np.einsum("tji,tjk->tik", rel, est)).magnitude())

    clean = body_poses(p, vis, cl, 0.001)
    robust = body_poses(p_bad, vis, cl, 0.001)
    least_squares = body_poses(p_bad, vis, cl, 0.001, settings=plain)
    assert clean.n_rejected.sum() == 0
    assert np.array_equal(robust.n_rejected[:, 0], bad.sum(axis=0))
    assert turn_error_deg(robust).max() < 2 * turn_error_deg(clean).max() + 0.05
    assert turn_error_deg(least_squares)[10:16].min() > 1.0


def test_refinement_sets_aside_a_track_gone_astray():
    """One track 3 cm off in 15 frames pulls the least-squares joint values by a degree; the
    refinement sets those observations aside and stays within a small part of that of the
    values on the clean track."""
    from obik_vision.identify.settings import DEFAULT_SETTINGS
    from obik_vision.identify.values import closed_form_values, refine

    w = chain_world(sigma_m=0.001, missing=0.1, n_frames=60)
    ident = identify(w.tracks, 0.001)
    s, cl, po = ident.structure, ident.clustering, ident.poses
    pos, vis = w.tracks.positions, w.tracks.visible
    v0 = closed_form_values(po, s)
    _, clean, _ = refine(s, cl, po, pos, vis, ident.sigma_m, v0, w.tracks.times)
    point = np.flatnonzero(w.body == 2)[0]
    frames = np.random.default_rng(0).choice(np.flatnonzero(vis[point]), 15, replace=False)
    bad = pos.copy()
    bad[point, frames] += [0.03, 0.0, 0.0]
    plain = replace(DEFAULT_SETTINGS, values=replace(DEFAULT_SETTINGS.values, robust_rounds=0))
    _, robust, _ = refine(s, cl, po, bad, vis, ident.sigma_m, v0, w.tracks.times)
    _, pulled, _ = refine(s, cl, po, bad, vis, ident.sigma_m, v0, w.tracks.times, plain)
    off_robust = np.sqrt(np.nanmean((robust.values - clean.values) ** 2, axis=0))
    off_plain = np.sqrt(np.nanmean((pulled.values - clean.values) ** 2, axis=0))
    assert off_plain.max() > np.radians(0.5)
    assert (off_robust < 0.1 * off_plain.max()).all()
    # the residual it reports is over every observation, those set aside too (trees are compared on it)
    assert robust.rms_residual_m > clean.rms_residual_m
