"""Long recordings of short tracklets: windows, chains, votes, the working set (identify.tracklets)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from obik_vision.identify.attach import body_noise
from obik_vision.identify.clustering import adjusted_rand_index
from obik_vision.identify.pipeline import identify
from obik_vision.identify.poses import _fit_blocks, body_poses, frame_blocks
from obik_vision.identify.rigidity import pair_stats
from obik_vision.identify.settings import DEFAULT_SETTINGS
from obik_vision.identify.tracklets import (
    WindowResult,
    chain,
    is_long,
    select_for_poses,
    tracklet_bodies,
    vetted,
    windows,
)
from obik_vision.identify.types import Clustering
from obik_vision.sim.synthetic import SyntheticJoint, synthetic_world, tracklets_of

JOINTS = (
    SyntheticJoint(0, "revolute", np.array([0.0, 0.0, 1.0]), np.array([0.0, 0.0, 1.5])),
    SyntheticJoint(1, "revolute", np.array([0.0, 1.0, 0.0]), np.array([0.2, 0.0, 1.5])),
)


@pytest.fixture(scope="module")
def chopped():
    """A 2R chain over 600 frames, 30 keypoints a body, each cut into tracklets of 20-120 frames."""
    rng = np.random.default_rng(3)
    world = synthetic_world(JOINTS, 30, 600, rng, sigma_m=0.0005)
    tracks, keypoint = tracklets_of(world, rng, lengths=(20, 120))
    return world, tracks, keypoint


def test_windows_cover_every_frame_in_half_overlaps():
    s = DEFAULT_SETTINGS.tracklets
    ws = windows(1000)
    assert ws[0].start == 0 and ws[-1].stop == 1000
    assert all(w.stop - w.start == s.window_frames for w in ws)
    assert all(b.start - a.start <= s.step_frames for a, b in zip(ws, ws[1:]))
    assert windows(100) == [slice(0, 100)]
    short_lives = np.zeros((5, s.long_frames + 1), bool)
    short_lives[:, :100] = True
    assert is_long(short_lives) and not is_long(short_lives[:, :-1])
    assert not is_long(np.ones((5, 1000), bool))  # tracks that live long meet: the pairwise test


def test_tracklets_of_keeps_each_keypoint_in_runs(chopped):
    world, tracks, keypoint = chopped
    life = tracks.visible.sum(axis=1)
    assert life.min() >= 1 and life.max() <= 120
    # no two tracklets of one keypoint overlap, and together they hold its observations
    for k in (0, 17, 59):
        mine = tracks.visible[keypoint == k]
        assert mine.sum(axis=0).max() <= 1
        assert mine.sum() <= world.tracks.visible[k].sum()


def test_the_pairwise_rule_drops_tracklets_the_windows_chain(chopped):
    """Tracklets of one body that never share a frame (one ends before the other starts) land in
    one body through the tracklets that overlap both; the whole-recording rule excludes most."""
    world, tracks, keypoint = chopped
    truth = world.body[keypoint]
    old = pair_stats(tracks.positions, tracks.visible)
    assert old.used.mean() < 0.5  # the paper's rule: most tracklets share no frame with some other
    bodies = tracklet_bodies(tracks.positions, tracks.visible, 0.0005)
    kept = bodies.labels >= 0
    assert int(bodies.labels.max()) + 1 == 3
    assert kept.mean() > 0.8
    assert adjusted_rand_index(bodies.labels[kept], truth[kept]) > 0.99
    # two tracklets on one body that never meet, in one body
    base = np.flatnonzero((truth == 1) & kept)
    first = tracks.visible[base].argmax(axis=1)
    last = tracks.visible.shape[1] - 1 - tracks.visible[base, ::-1].argmax(axis=1)
    early, late = base[np.argmin(last)], base[np.argmax(first)]
    assert not (tracks.visible[early] & tracks.visible[late]).any()
    assert bodies.labels[early] == bodies.labels[late]


def _window(start: int, points, labels, seen=50, apart=True) -> WindowResult:
    n, k = len(points), max(labels) + 1
    told = np.full((k, k), apart) & ~np.eye(k, dtype=bool)
    return WindowResult(slice(start, start + 100), np.asarray(points), np.asarray(labels), np.full(n, seen), 1e-3, told)


def test_chain_keeps_apart_what_one_window_told_apart():
    """A middle window where a joint rests holds both bodies in one cluster; its neighbours
    tell them apart, so they stay two bodies, and each tracklet follows the windows that
    separate it."""
    a, b = list(range(10)), list(range(10, 20))
    results = [
        _window(0, a + b, [0] * 10 + [1] * 10),
        _window(50, a + b, [0] * 20),
        _window(100, a + b, [0] * 10 + [1] * 10),
    ]
    labels = chain(results, 20)
    assert len(set(labels[:10].tolist())) == 1 and len(set(labels[10:].tolist())) == 1
    assert labels[0] != labels[10] and (labels >= 0).all()


def test_chain_joins_two_halves_of_one_body_a_window_parted():
    """Clusters one window parted on a few pairs (not told apart) still chain into one body."""
    a = list(range(20))
    results = [_window(0, a, [0] * 20), _window(50, a, [0] * 10 + [1] * 10, apart=False), _window(100, a, [0] * 20)]
    labels = chain(results, 20)
    assert len(set(labels.tolist())) == 1 and labels[0] >= 0


def test_chain_needs_several_shared_tracklets():
    """One tracklet shared by clusters of two windows links nothing (it may sit on a joint's
    axis, on both bodies at once)."""
    a, b = list(range(8)), [7, 8, 9, 10, 11]
    results = [_window(0, a, [0] * 8), _window(25, a, [0] * 8), _window(50, b, [0] * 5), _window(75, b, [0] * 5)]
    labels = chain(results, 12)
    assert labels[0] >= 0 and labels[8] >= 0 and labels[0] != labels[8]


def test_a_cluster_of_one_window_alone_is_no_body():
    """A group only one window finds (points near a joint's axis that barely moved apart there)
    is no body; the same group found again by the next window is one."""
    a, b = list(range(10)), list(range(10, 16))
    results = [_window(0, a + b, [0] * 10 + [1] * 6), _window(50, a, [0] * 10)]
    labels = chain(results, 16)
    assert (labels[:10] == 0).all() and (labels[10:] == -1).all()
    results[1] = _window(50, a + b, [0] * 10 + [1] * 6)
    labels = chain(results, 16)
    assert (labels[10:] == 1).all()
    loose = replace(DEFAULT_SETTINGS, tracklets=replace(DEFAULT_SETTINGS.tracklets, min_chain_windows=1))
    assert (chain([results[0]], 16, loose)[10:] == 1).all()


def test_vetted_takes_wrong_tracklets_out_of_the_working_set(chopped):
    """Tracklets put on the wrong link bend its poses; judged by their motion over their lives
    against those poses, they leave it, and the right ones stay."""
    world, tracks, keypoint = chopped
    sigma = 0.0005
    truth = world.body[keypoint].astype(np.int64)
    life = tracks.visible.sum(axis=1)
    # three long tracklets of link 1 put on link 2
    wrong = np.flatnonzero(truth == 1)[np.argsort(-life[truth == 1], kind="stable")[:3]]
    labels = truth.copy()
    labels[wrong] = 2
    none = np.zeros(0, np.int64)
    clustering = Clustering(labels, np.zeros((0, 4)), np.arange(len(labels)), 1.0, none, none)
    poses = body_poses(tracks.positions, tracks.visible, clustering, sigma)
    out = vetted(labels, tracks.positions, tracks.visible, poses, body_noise(poses, sigma), DEFAULT_SETTINGS)
    assert out.shape == labels.shape and out.dtype == np.int64
    assert np.isin(out[wrong], [1, -1]).all()
    right = np.setdiff1d(np.arange(len(labels)), wrong)
    # the bent poses set a few right ones aside too (never onto another body); the poses
    # fitted without the wrong ones keep nearly all that are left
    assert ((out == labels) | (out < 0))[right].all()
    assert (out[right] == labels[right]).mean() > 0.95
    poses = body_poses(tracks.positions, tracks.visible, replace(clustering, labels=out), sigma)
    again = vetted(out, tracks.positions, tracks.visible, poses, body_noise(poses, sigma), DEFAULT_SETTINGS)
    assert (again[out >= 0] != out[out >= 0]).mean() < 0.01


def test_select_for_poses_covers_every_frame_up_to_the_bound(chopped):
    _, tracks, _ = chopped
    labels = np.zeros(tracks.n_points, np.int64)
    s = DEFAULT_SETTINGS
    sel = select_for_poses(labels, tracks.visible, s)
    cover = tracks.visible[sel].sum(axis=0)
    everything = tracks.visible.sum(axis=0)
    assert (cover >= np.minimum(everything, s.tracklets.pose_points)).all()
    assert len(sel) < tracks.n_points


def test_identify_a_long_recording_of_tracklets(chopped):
    world, tracks, keypoint = chopped
    ident = identify(tracks, 0.0005)
    truth = world.body[keypoint]
    labels = ident.clustering.labels
    kept = labels >= 0
    assert ident.clustering.n_bodies == 3 and kept.mean() > 0.8
    assert adjusted_rand_index(labels[kept], truth[kept]) > 0.99
    assert ident.structure.kind == "chain"
    assert [j.type for j in ident.structure.joints] == ["revolute", "revolute"]
    # every body's reference shape holds each of its tracklets
    for b in range(ident.clustering.n_bodies):
        assert len(ident.poses.reference[b]) == (labels == b).sum()
    assert ident.stats.used.shape == (tracks.n_points,)


def test_points_that_move_at_random_give_no_joint():
    """Tracklets of points each moving at random: no joint, said so (as over a short recording)."""
    rng = np.random.default_rng(0)
    world = synthetic_world(JOINTS, 3, 500, rng)
    wild = rng.normal(0.0, 0.3, world.tracks.positions.shape) + [0.0, 0.0, 1.5]
    world = replace(world, tracks=replace(world.tracks, positions=wild))
    tracks, _ = tracklets_of(world, rng, lengths=(100, 200))
    assert is_long(tracks.visible)
    ident = identify(tracks, 0.0005)
    assert ident.structure.kind == "partial" and not ident.structure.joints


def test_frame_blocks_fit_as_the_whole_recording(chopped):
    """A long recording's pose fits in blocks of frames, each on the points seen there: every
    frame in one block, every observation in its block, and the same least-squares poses as one
    fit over every point and frame."""
    world, tracks, keypoint = chopped
    mine = np.flatnonzero(world.body[keypoint] == 1)
    P, V = tracks.positions[mine], tracks.visible[mine]
    blocks = frame_blocks(V, True)
    assert len(blocks) > 1 and frame_blocks(V, False)[0].points is None
    covered = np.zeros(V.shape, bool)
    for b in blocks:
        b.put(covered, b.take(V))
    assert (covered == V).all()
    assert sum(b.frames.stop - b.frames.start for b in blocks) >= V.shape[1] > blocks[-1].frames.start
    shape = world.points_ref[keypoint[mine]]
    R, t, ok, n, _, _ = _fit_blocks(shape, P, V, 0.0005, DEFAULT_SETTINGS.poses, blocks)
    R1, t1, ok1, n1, _, _ = _fit_blocks(shape, P, V, 0.0005, DEFAULT_SETTINGS.poses, frame_blocks(V, False))
    assert (ok == ok1).all() and (n == n1).all() and ok.mean() > 0.9
    assert np.abs(R[ok] - R1[ok]).max() < 1e-9 and np.abs(t[ok] - t1[ok]).max() < 1e-9


def _cut(tracks, body: np.ndarray, seed: int):
    """``tracks`` (each point's true body ``body``) cut into tracklets of 60-200 frames: (tracklets,
    each one's true body)."""
    from obik_vision.sim.synthetic import SyntheticWorld

    world = SyntheticWorld(tracks, body, (), np.zeros((tracks.n_frames, 0)), np.zeros((len(body), 3)))
    cut, keypoint = tracklets_of(world, np.random.default_rng(seed), lengths=(60, 200))
    return cut, body[keypoint]


def test_a_long_recording_is_tested_on_the_noise_at_each_points_depth():
    """The short recordings' depth case over 500 frames of tracklets: a chain at 0.8 m before a
    static wall receding to 1.6 m, a D435's depth error on every point, no noise given. One
    sigma, the far wall's, passes the links' motion as rigid in the windows: two bodies and one
    joint, a wrong chain. The model, fitted to every window's static points, finds both joints."""
    from .test_noise_model import _NO_MODEL, _chain_found, _near_chain_far_wall

    tracks, body = _cut(*_near_chain_far_wall(0, 0.3, frames=500, points=25, wall=50), seed=0)
    assert is_long(tracks.visible)
    one = identify(tracks, None, _NO_MODEL)
    assert one.clustering.n_bodies == 2 and not _chain_found(one, body)
    ident = identify(tracks)
    assert _chain_found(ident, body) and ident.structure.static_bodies == (0,)
    labels = ident.clustering.labels
    assert adjusted_rand_index(labels[labels >= 0], body[labels >= 0]) > 0.95
    # the model identification used is the one it reports, and the one it carries
    assert ident.noise.depth is not None and ident.noise.depth.source == "static points"
    assert any("the noise grows with depth" in n for n in ident.notes)
    assert ident.noise.sigma_m == ident.sigma_m


def test_a_long_recordings_ground_jitter_enters_its_relations():
    """Over 500 frames of tracklets, the base's points share a 0.5 mm offset a frame (5 times
    what 20 points of 0.3 mm give their centroid; the rigid distances cannot see it). One sigma
    makes the ground move against the camera: no static body, a third joint. The model measures
    the jitter on the ground's poses and adds it to its relations' noise."""
    from .helpers import chain_world
    from .test_noise_model import _NO_MODEL

    world = chain_world(rng_seed=2, sigma_m=0.0003, missing=0.0, points=20, n_frames=500)
    shift = np.random.default_rng(5).standard_normal((1, 500, 3)) * 0.0005 * (world.body == 0)[:, None, None]
    tracks, body = _cut(replace(world.tracks, positions=world.tracks.positions + shift), world.body, seed=5)
    assert is_long(tracks.visible)
    one = identify(tracks, 0.0003, _NO_MODEL)
    assert one.structure.static_bodies == () and len(one.structure.joints) == 3
    ident = identify(tracks, 0.0003)
    assert ident.structure.static_bodies == (0,) and ident.structure.kind == "chain"
    assert [j.type for j in ident.structure.joints] == ["revolute", "revolute"]
    assert any("added to its relations' noise" in n for n in ident.notes)
    assert ident.noise.jitter
