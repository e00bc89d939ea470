"""Identification step by step on synthetic mechanisms with known answers, and end to end."""

import json
from dataclasses import replace

import numpy as np
import pytest

from obik_vision.errors import InputError
from obik_vision.identify.attach import (
    body_noise,
    fragments,
    motion_residuals,
    moving_noise,
    off_body_members,
    residuals_on_body,
)
from obik_vision.identify.clustering import adjusted_rand_index, cluster_points
from obik_vision.identify.joints import near_revolute
from obik_vision.identify.noise import estimate_noise
from obik_vision.identify.pipeline import IdentifySettings, decide_parents, identify, spanning_trees
from obik_vision.identify.poses import body_poses, kabsch
from obik_vision.identify.rigidity import dissimilarities, exclude_points, pair_stats, shared_frame_counts
from obik_vision.identify.settings import DEFAULT_SETTINGS, ClusteringSettings, ValueSettings
from obik_vision.identify.structure import build_structure, edge, tree_edges
from obik_vision.identify.types import Clustering, JointTrajectory, PairMotion
from obik_vision.sim.synthetic import SyntheticJoint, synthetic_world
from obik_vision.tracks import Tracks

from .helpers import TOL, chain_world


def _motion_at(world, body, k):
    """True motion (4x4) of ``body`` at frame k, from the zero configuration (frame 0)."""
    from obik_vision.kinematics import rotation_about

    M = np.eye(4)
    chain = []
    b = body
    while b > 0:
        chain.append(b - 1)
        b = world.joints[b - 1].parent
    for j in reversed(chain):
        jt = world.joints[j]
        J = np.eye(4)
        if jt.type == "revolute":
            R = rotation_about(jt.axis, world.values[k, j])
            J[:3, :3], J[:3, 3] = R, jt.pivot - R @ jt.pivot
        else:
            J[:3, 3] = world.values[k, j] * jt.axis
        M = M @ J
    return M


def test_pair_stats_match_a_direct_computation():
    w = chain_world(sigma_m=0.001, missing=0.3)
    P, V = w.tracks.positions, w.tracks.visible
    ps = pair_stats(P, V)
    rng = np.random.default_rng(1)
    for _ in range(20):
        i, j = rng.choice(len(P), 2, replace=False)
        both = V[i] & V[j]
        d = np.linalg.norm(P[i, both] - P[j, both], axis=1)
        assert ps.counts[i, j] == both.sum()
        if w.body[i] == w.body[j]:  # the delta method is exact to first order in sigma / d
            assert ps.std_m[i, j] == pytest.approx(d.std(ddof=1), rel=0.03)
            assert ps.mean_m[i, j] == pytest.approx(d.mean(), abs=1e-5)
        else:
            assert ps.std_m[i, j] > 10 * 0.001


def test_exclusion_is_greedy():
    visible = np.ones((6, 10), bool)
    visible[0] = False  # never seen: would exclude everyone if applied all at once
    visible[1, 1:] = False  # seen once
    keep = exclude_points(shared_frame_counts(visible))
    np.testing.assert_array_equal(keep, [False, False, True, True, True, True])


def test_clustering_is_exact_and_same_body_pairs_pass():
    w = chain_world(sigma_m=0.001)
    ps = pair_stats(w.tracks.positions, w.tracks.visible)
    dis = dissimilarities(ps, 0.001)
    same = w.body[:, None] == w.body[None]
    off = ~np.eye(len(w.body), dtype=bool)
    assert (dis.surprise[same & off] < 2.0).mean() > 0.99
    assert (dis.surprise[~same] > 2.0).mean() > 0.99
    # the paper's q centres near 0.5 for same-body pairs (with the 2 sigma^2 distance variance)
    assert 0.35 < np.median(dis.q_paper[same & off]) < 0.65
    c = cluster_points(ps, dis)
    assert c.n_bodies == 3
    assert adjusted_rand_index(c.labels, w.body) == 1.0


def test_small_clusters_are_discarded():
    w = chain_world(points=[10, 10, 3])
    ps = pair_stats(w.tracks.positions, w.tracks.visible)
    c = cluster_points(ps, dissimilarities(ps, 0.0005))
    assert c.n_bodies == 2
    assert set(c.discarded.tolist()) == set(np.flatnonzero(w.body == 2).tolist())


def test_kabsch_recovers_a_known_transform():
    rng = np.random.default_rng(0)
    x = rng.normal(size=(6, 3))
    from scipy.spatial.transform import Rotation

    R = Rotation.from_rotvec([0.3, -0.2, 1.1]).as_matrix()
    t = np.array([0.1, -0.4, 2.0])
    r, tt = kabsch(x, x @ R.T + t)
    np.testing.assert_allclose(r, R, atol=TOL["rounding"])
    np.testing.assert_allclose(tt, t, atol=TOL["rounding"])


def test_poses_follow_the_true_motion():
    w = chain_world(sigma_m=0.0, missing=0.2)
    ps = pair_stats(w.tracks.positions, w.tracks.visible)
    c = cluster_points(ps, dissimilarities(ps, 0.0))
    poses = body_poses(w.tracks.positions, w.tracks.visible, c, 0.0, ref=0)
    for b in range(c.n_bodies):
        true_b = int(np.bincount(w.body[c.labels == b]).argmax())
        for k in (5, 30, 59):
            np.testing.assert_allclose(poses.T_cam_from_ref[k, b], _motion_at(w, true_b, k), atol=TOL["iterative"])


def test_the_noise_of_a_typical_moving_body_is_the_median_over_those_that_moved():
    """The floor of the leftover points' noise: the bodies that moved relative to the camera,
    their median noise; the static background does not count, nor does one noisy body alone."""
    w = chain_world(sigma_m=0.0, missing=0.0, points=[40, 30, 30, 30], types=("revolute",) * 3)
    ps = pair_stats(w.tracks.positions, w.tracks.visible)
    c = cluster_points(ps, dissimilarities(ps, 0.0))
    poses = body_poses(w.tracks.positions, w.tracks.visible, c, 0.0, ref=0)
    static = [b for b in range(c.n_bodies) if np.bincount(w.body[c.labels == b]).argmax() == 0]
    assert len(static) == 1 and c.n_bodies == 4
    noise = np.array([0.2e-3, 0.3e-3, 5e-3, 0.4e-3])
    noise[static[0]] = 1e-2  # the static body's, however large, is not a moving one's
    moving = np.delete(noise, static[0])
    assert moving_noise(poses, noise) == np.median(moving)
    assert moving_noise(poses, np.where(np.arange(4) == static[0], 1e-2, 0.0)) == 0.0


def test_revolute_axis_and_pivot_are_found():
    w = chain_world(sigma_m=0.0002, types=("revolute",))
    ident = identify(w.tracks, 0.0002)
    st = ident.structure
    assert st.kind == "chain" and [j.type for j in st.joints] == ["revolute"]
    jt = st.joints[0]
    true = w.joints[0]  # its parent is the static base: the axis does not move with frames
    assert abs(abs(jt.axis @ true.axis) - 1) < 1e-4
    dist = np.linalg.norm(np.cross(jt.pivot - true.pivot, true.axis))
    assert dist < 1e-3


def test_prismatic_direction_is_found():
    w = chain_world(sigma_m=0.0002, types=("prismatic",))
    ident = identify(w.tracks, 0.0002)
    assert [j.type for j in ident.structure.joints] == ["prismatic"]
    assert abs(abs(ident.structure.joints[0].axis @ w.joints[0].axis) - 1) < 1e-4
    # values are displacements along it, relative to the reference frame
    ref = ident.poses.reference_frame
    sign = np.sign(ident.structure.joints[0].axis @ w.joints[0].axis)
    err = sign * ident.trajectory.values[:, 0] - (w.values[:, 0] - w.values[ref, 0])
    assert np.sqrt(np.nanmean(err**2)) < 2e-4


def test_a_tree_is_found():
    joints = (
        SyntheticJoint(0, "revolute", np.array([0.0, 1.0, 0.0]), np.array([0.0, 0.0, 1.5])),
        SyntheticJoint(0, "revolute", np.array([0.0, 0.0, 1.0]), np.array([0.5, 0.0, 1.5])),
        SyntheticJoint(1, "prismatic", np.array([1.0, 0.0, 0.0]), np.zeros(3)),
    )
    w = synthetic_world(joints, 10, 80, np.random.default_rng(3), sigma_m=0.0005, missing=0.1)
    ident = identify(w.tracks, 0.0005)
    st = ident.structure
    assert st.kind == "tree"
    assert adjusted_rand_index(ident.clustering.labels, w.body) == 1.0
    node_of = {int(np.bincount(w.body[ident.clustering.labels == b]).argmax()): b + 1 for b in range(4)}
    found = {(j.parent, j.child, j.type) for j in st.joints}
    expect = {
        (0, node_of[1], "revolute"),
        (0, node_of[2], "revolute"),
        (node_of[1], node_of[3], "prismatic"),
    }
    assert found == expect
    assert node_of[0] - 1 in st.static_bodies


def test_refinement_beats_the_closed_form():
    w = chain_world(sigma_m=0.002, missing=0.3, n_frames=80)
    ident = identify(w.tracks, 0.002)
    ref = ident.poses.reference_frame
    errs = []
    for est in (ident.trajectory.closed_form, ident.trajectory.values):
        e = []
        for j, jt in enumerate(ident.structure.joints):
            true_j = int(np.bincount(w.body[ident.clustering.labels == jt.child - 1]).argmax()) - 1
            sign = np.sign(jt.axis @ w.joints[true_j].axis)
            e.append(sign * est[:, j] - (w.values[:, true_j] - w.values[ref, true_j]))
        errs.append(np.sqrt(np.nanmean(np.square(e))))
    assert ident.trajectory.refined
    assert errs[1] < 0.7 * errs[0]


def test_values_resting_on_two_points_of_a_chain_whose_parent_is_hidden_are_not_reported():
    """Two joints in series with no pose of the middle link: where the last link shows two
    points the frame's values are left out (NaN, and said in the notes); where it shows three
    they are reported, and right."""
    w = chain_world(sigma_m=0.0005, missing=0.0, n_frames=80, points=12)
    vis = w.tracks.visible.copy()
    link1, link2 = np.flatnonzero(w.body == 1), np.flatnonzero(w.body == 2)
    vis[link1, 50:70] = False
    vis[link2[2:], 50:60] = False  # two points of link 2 in frames 50-59
    vis[link2[3:], 60:70] = False  # three in frames 60-69
    tracks = replace(w.tracks, visible=vis, positions=np.where(vis[..., None], w.tracks.positions, np.nan))
    ident = identify(tracks, 0.0005)
    assert ident.clustering.n_bodies == 3 and len(ident.structure.joints) == 2
    values = ident.trajectory.values
    assert np.isnan(values[50:60]).all()
    assert np.isfinite(values[60:70]).all() and np.isfinite(values[:50]).all()
    ref = ident.poses.reference_frame
    for j, jt in enumerate(ident.structure.joints):
        true_j = int(np.bincount(w.body[ident.clustering.labels == jt.child - 1]).argmax()) - 1
        sign = np.sign(jt.axis @ w.joints[true_j].axis)
        err = sign * values[60:70, j] - (w.values[60:70, true_j] - w.values[ref, true_j])
        assert np.abs(err).max() < np.radians(1.0), np.degrees(err)
    assert any("are not reported" in n for n in ident.notes)


def test_noise_is_estimated_from_the_static_points():
    w = chain_world(sigma_m=0.002, points=20, n_frames=80)
    sigma, n_static = estimate_noise(w.tracks.positions, w.tracks.visible)
    assert sigma == pytest.approx(0.002, rel=0.1)
    assert n_static == 20
    ident = identify(w.tracks)
    assert ident.sigma_source == "estimated from 20 static points"


def test_noise_free_identification_is_exact():
    w = chain_world(sigma_m=0.0, missing=0.2)
    ident = identify(w.tracks, 0.0)
    ref = ident.poses.reference_frame
    for j, jt in enumerate(ident.structure.joints):
        true_j = int(np.bincount(w.body[ident.clustering.labels == jt.child - 1]).argmax()) - 1
        sign = np.sign(jt.axis @ w.joints[true_j].axis)
        err = sign * ident.trajectory.values[:, j] - (w.values[:, true_j] - w.values[ref, true_j])
        assert np.nanmax(np.abs(err)) < 1e-8


def test_a_joint_that_never_moved_merges_its_bodies_and_is_not_invented():
    world = chain_world(sigma_m=0.0)
    pos = world.tracks.positions.copy()
    # hold joint 2: its body follows body 1 rigidly (rebuild its points from body 1's motion)
    body2 = world.body == 2
    for k in range(60):
        M = _motion_at(world, 1, k)
        pos[body2, k] = world.points_ref[body2] @ M[:3, :3].T + M[:3, 3]
    pos = pos + np.random.default_rng(1).normal(0, 0.0005, pos.shape)
    pos[~world.tracks.visible] = np.nan
    tracks = replace(world.tracks, positions=pos)
    ident = identify(tracks, 0.0005)
    assert ident.clustering.n_bodies == 2
    assert [j.type for j in ident.structure.joints] == ["revolute"]


def _tracks(positions, visible):
    n, t = visible.shape
    from obik_vision.sim.synthetic import DEFAULT_INTRINSICS

    return Tracks(
        positions,
        visible,
        np.full((n, t, 2), np.nan, np.float32),
        np.arange(t) / 30.0,
        np.zeros((n, 32), np.uint8),
        DEFAULT_INTRINSICS,
    )


def test_bad_inputs():
    with pytest.raises(InputError, match="no keypoint is visible"):
        identify(_tracks(np.full((5, 4, 3), np.nan), np.zeros((5, 4), bool)), 0.001)
    vis = np.zeros((5, 4), bool)
    vis[:3] = True
    pos = np.where(vis[..., None], np.ones((5, 4, 3)), np.nan)
    with pytest.raises(InputError, match="only 3 points are seen"):
        identify(_tracks(pos, vis), 0.001)
    with pytest.raises(InputError, match="positions must be finite exactly where visible"):
        _tracks(np.full((5, 4, 3), np.nan), np.ones((5, 4), bool))
    w = chain_world()
    with pytest.raises(InputError, match="non-negative"):
        identify(w.tracks, -1.0)


@pytest.mark.slow
def test_cli_end_to_end(tmp_path, small_recording):
    from obik_vision.io.frames import FramesFolder
    from obik_vision.io.model import read_joints, read_model
    from obik_vision.io.tracks import write_tracks
    from obik_vision.sim.groundtruth import groundtruth_tracks

    from .helpers import one_error_line, run_cli

    folder, result = small_recording
    tracks = groundtruth_tracks(result.groundtruth, FramesFolder(folder).intrinsics, 0.001, np.random.default_rng(0))
    write_tracks(tmp_path / "tracks.npz", tracks)
    out = tmp_path / "identify"
    proc = run_cli(
        "obik-identify",
        str(tmp_path / "tracks.npz"),
        "--out",
        str(out),
        "--noise-mm",
        "1",
        "--rrd",
        str(tmp_path / "id.rrd"),
        "-q",
    )
    assert proc.returncode == 0, proc.stderr
    model = read_model(out / "model.json")
    assert model.structure.kind == "chain"
    assert model.structure.complete and model.structure.incomplete == ()
    assert model.joint_types == ["revolute", "revolute"]
    assert (model.noise.sigma_m, model.noise.source) == (0.001, "given")
    joints = read_joints(out / "joints.npz")
    assert joints["values"].shape == (24, 2)
    assert (out / "report.md").is_file() and (tmp_path / "id.rrd").is_file()
    # a noise calibration file
    (tmp_path / "noise.json").write_text(json.dumps({"schema": "obik.noise/1", "sigma_m": 0.001}))
    proc = run_cli(
        "obik-identify",
        str(tmp_path / "tracks.npz"),
        "--out",
        str(tmp_path / "b"),
        "--noise",
        str(tmp_path / "noise.json"),
        "--no-report",
        "-q",
    )
    assert proc.returncode == 0, proc.stderr
    # bad input: another schema, a malformed calibration, too few points; nothing written
    proc = run_cli("obik-identify", str(folder / "groundtruth.npz"), "--out", str(tmp_path / "c"))
    assert "expected 'obik.tracks/1'" in one_error_line(proc, "obik-identify")
    (tmp_path / "bad.json").write_text(json.dumps({"schema": "obik.noise/1"}))
    proc = run_cli(
        "obik-identify",
        str(tmp_path / "tracks.npz"),
        "--out",
        str(tmp_path / "c"),
        "--noise",
        str(tmp_path / "bad.json"),
    )
    assert "bad.json: needs a number sigma_m" in one_error_line(proc, "obik-identify")
    few = replace(
        tracks,
        positions=tracks.positions[:3],
        visible=tracks.visible[:3],
        pixels=tracks.pixels[:3],
        descriptors=tracks.descriptors[:3],
    )
    write_tracks(tmp_path / "few.npz", few)
    proc = run_cli("obik-identify", str(tmp_path / "few.npz"), "--out", str(tmp_path / "c"), "--noise-mm", "1")
    assert "few.npz: only 2 points are seen in 2 frames or more" in one_error_line(proc, "obik-identify")
    assert not (tmp_path / "c").exists()


def _image_like(w, rng, link_sigma=0.0003, short_fraction=0.6, short_len=12, spikes=8):
    """A synthetic world's tracks made to look like image tracks: the static background almost
    noise-free, the links' points noisier, most link tracks short, a few one-frame spikes."""
    pos, vis = w.tracks.positions.copy(), w.tracks.visible.copy()
    n, t = vis.shape
    link = w.body > 0
    pos[~link] += rng.normal(0, 1e-6, pos[~link].shape)
    pos[link] += rng.normal(0, link_sigma, pos[link].shape)
    short = np.flatnonzero(link & (rng.random(n) < short_fraction))
    for i in short:
        a = rng.integers(0, t - short_len)
        keep = np.zeros(t, bool)
        keep[a : a + short_len] = True
        vis[i] &= keep
    static = np.flatnonzero(~link)
    for i, k in zip(rng.choice(static, spikes), rng.integers(0, t, spikes)):
        pos[i, k] += rng.normal(0, 0.003, 3)  # an occluder reached the track for a frame
    pos[~vis] = np.nan
    return replace(w.tracks, positions=pos, visible=vis)


def test_image_like_tracks_short_noisy_and_with_spikes_are_identified():
    """Heteroscedastic noise, short tracks and spikes: the robust steps find the bodies and the
    structure the paper's rules alone split apart."""
    rng = np.random.default_rng(5)
    w = chain_world(sigma_m=0.0, missing=0.0, n_frames=80, points=[40, 30, 30])
    tracks = _image_like(w, rng)
    ident = identify(tracks)
    labels = ident.clustering.labels
    kept = labels >= 0
    assert ident.clustering.n_bodies == 3
    assert adjusted_rand_index(labels[kept], w.body[kept]) == 1.0
    # most short tracks find their body (attached by motion or found among the leftovers)
    short = (w.body > 0) & (tracks.visible.sum(axis=1) <= 12)
    assert (labels[short] >= 0).mean() > 0.7, (labels[short] >= 0).mean()
    assert [j.type for j in ident.structure.joints] == ["revolute", "revolute"]
    assert ident.structure.kind == "chain"
    # the paper's rules alone keep few of the short tracks (and over six seeds split bodies in five)
    plain = identify(tracks, settings=IdentifySettings(robust=False))
    assert (plain.clustering.labels[short] >= 0).mean() < 0.4


def test_a_joint_value_resting_on_one_keypoint_is_not_reported():
    """Where a link shows a single point, nothing checks that point (a track sliding along the
    link moves the value unseen): its joint's value there is left out, with a note; where it
    shows two the value is reported."""
    w = chain_world(sigma_m=0.0005, missing=0.0, n_frames=80, points=12)
    vis = w.tracks.visible.copy()
    link2 = np.flatnonzero(w.body == 2)
    vis[link2[1:], 50:60] = False  # one point of link 2 in frames 50-59
    vis[link2[2:], 60:70] = False  # two in frames 60-69
    tracks = replace(w.tracks, visible=vis, positions=np.where(vis[..., None], w.tracks.positions, np.nan))
    ident = identify(tracks, 0.0005)
    assert ident.clustering.n_bodies == 3 and len(ident.structure.joints) == 2
    j2 = next(j for j, jt in enumerate(ident.structure.joints) if jt.parent != 0)
    values = ident.trajectory.values
    assert np.isnan(values[50:60, j2]).all()
    assert np.isfinite(values[60:70, j2]).all() and np.isfinite(values[:, 1 - j2]).all()
    assert any("show a single keypoint" in n for n in ident.notes)


def test_a_changed_setting_reaches_its_stage():
    """Every tuned number is a setting: changed, it takes effect in its stage without editing
    the package; not given, the stages use the defaults."""
    w = chain_world(points=[10, 10, 3])
    ps = pair_stats(w.tracks.positions, w.tracks.visible)
    dis = dissimilarities(ps, 0.0005)
    three = IdentifySettings(clustering=ClusteringSettings(min_body_points=3))
    assert cluster_points(ps, dis).n_bodies == 2 and cluster_points(ps, dis, three).n_bodies == 3
    with pytest.raises(InputError, match="needs at least 40"):
        identify(w.tracks, 0.0005, IdentifySettings(clustering=ClusteringSettings(min_body_points=40)))
    plain = identify(w.tracks, 0.0005)
    assert np.array_equal(identify(w.tracks, 0.0005, DEFAULT_SETTINGS).trajectory.values, plain.trajectory.values)
    short = identify(w.tracks, 0.0005, replace(DEFAULT_SETTINGS, values=ValueSettings(max_nfev=1)))
    assert not np.array_equal(short.trajectory.values, plain.trajectory.values, equal_nan=True)


def _pair(parent, child, kind, residual=1.0):
    nan3 = np.full(3, np.nan)
    sv = np.array([residual, 0.0, 0.0])
    dof = {"rigid": 0, "revolute": 1}.get(kind, 2)
    axis = np.array([0.0, 0.0, 1.0]) if kind == "revolute" else nan3
    pivot = np.zeros(3) if kind == "revolute" else nan3
    return PairMotion(parent, child, kind, dof, nan3, nan3, sv, 1.0, axis, pivot, 100)


def _three_link_pairs():
    """3r seed 0's relations (node 0 the camera): the turret (3) turns on the camera; the upper
    arm (1) and the forearm (2) pass as 1-DoF to each other and to the turret, the forearm's
    relation to the turret (really two DoF) a little better than the upper arm's."""
    kinds = {(0, 3): ("revolute", 3.1), (1, 2): ("revolute", 1.0), (1, 3): ("revolute", 7.0)}
    kinds[(2, 3)] = ("revolute", 3.1)
    return tuple(_pair(a, b, *kinds.get((a, b), ("more", 99.0))) for a in range(4) for b in range(a + 1, 4))


def test_a_parent_the_whole_fit_rejects_is_ruled_out():
    """Kruskal on the pairwise residuals picks turret -> forearm -> upper arm; fitting each
    tree the data allow whole decides for turret -> upper arm -> forearm, and says so."""
    pairs = _three_link_pairs()
    first = build_structure(pairs, 3)
    assert tree_edges(first) == {edge(0, 3), edge(3, 2), edge(2, 1)}
    assert any(jt.alternatives for jt in first.joints)
    truth = {edge(0, 3), edge(3, 1), edge(1, 2)}

    def fit(rms_right, rms_wrong):
        def f(s):
            rms = rms_right if tree_edges(s) == truth else rms_wrong
            return s, JointTrajectory(np.zeros((2, 3)), np.zeros((2, 3)), np.zeros(2), True, rms), None

        return f

    s, traj, _, notes = decide_parents(first, pairs, 3, fit(0.00066, 0.0080))
    assert tree_edges(s) == truth and traj.rms_residual_m == 0.00066
    assert not any(jt.alternatives for jt in s.joints) and not any("do not rule out" in n for n in s.notes)
    assert len(notes) == 1 and "decided by the whole fit" in notes[0]
    # fits within structure.parent_rms_ratio of each other decide nothing: the first tree, its doubt said
    s, _, _, notes = decide_parents(first, pairs, 3, fit(0.00066, 0.00070))
    assert tree_edges(s) == tree_edges(first) and any(jt.alternatives for jt in s.joints) and notes == []


def test_a_small_link_turning_little_near_its_axis_is_not_taken_for_a_fragment():
    """A link whose points lie within a few centimetres of its axis and turn by a few degrees
    follows the ground's motion to a few millimetres, as a fragment of the ground would; but
    the ground explains it far worse than its own motion does, by one revolute DoF: a body.
    Half of the ground's points, as a group of their own, are a fragment."""
    rng = np.random.default_rng(3)
    joint = SyntheticJoint(0, "revolute", np.array([0.0, 0.0, 1.0]), np.array([0.0, 0.0, 1.5]))
    w = synthetic_world((joint,), [30, 10], 60, rng, sigma_m=0.0003, body_size_m=0.015, amplitude=(0.25, 0.0))
    pos, vis = w.tracks.positions, w.tracks.visible
    base = np.flatnonzero(w.body == 0)
    labels = w.body.copy()
    labels[base[:15]] = 2  # a fragment of the ground
    n = len(labels)
    clustering = Clustering(labels, np.zeros((0, 4)), np.arange(n), 2.0, np.zeros(0, np.int64), np.arange(n))
    poses = body_poses(pos, vis, clustering, 0.0003)
    link = np.flatnonzero(w.body == 1)
    msr = motion_residuals(pos, vis, link, poses)[:, 0]
    assert 0.0005 < np.median(np.sqrt(3 * msr)) < DEFAULT_SETTINGS.attach.fragment_rms_m  # within the drift allowance
    assert fragments(pos, vis, clustering, poses, np.array([1, 2]), 0.0003).tolist() == [False, True]


def test_a_relation_near_a_revolute_joint_is_fitted_whole_and_taken_when_it_fits_far_better():
    """D435 seed 5: link 1's poses, tilted by a few of link 2's points, miss a revolute joint to
    the ground by a little (second rotation singular value 1.2 thresholds), and Kruskal hangs
    link 2 on the ground, then link 1 on link 2. Fitted whole with the near relation as a
    revolute joint, the chain ground -> link 1 -> link 2 fits 10 times better and is taken."""
    near = replace(_pair(0, 1, "more"), sv_rotation=np.array([100.0, 1.2, 0.1]))
    pairs = (near, _pair(0, 2, "revolute", 0.7), _pair(1, 2, "revolute", 0.1))
    assert near_revolute(near) and not near_revolute(replace(near, sv_rotation=np.array([100.0, 2.5, 0.1])))
    first = build_structure(pairs, 2)
    assert tree_edges(first) == {edge(0, 2), edge(2, 1)}
    truth = {edge(0, 1), edge(1, 2)}

    def fit(s):
        rms = 0.0005 if tree_edges(s) == truth else 0.005
        return s, JointTrajectory(np.zeros((2, 2)), np.zeros((2, 2)), np.zeros(2), True, rms), None

    def near_pair(l, m):  # noqa: E741
        return _pair(l, m, "revolute", 0.5)

    s, _, _, notes = decide_parents(first, pairs, 2, fit, near_pair)
    assert tree_edges(s) == truth and [(j.parent, j.child) for j in s.joints] == [(0, 1), (1, 2)]
    assert len(notes) == 1 and "decided by the whole fit" in notes[0]
    # without the near relation's fit, Kruskal's tree stays
    s, _, _, _ = decide_parents(first, pairs, 2, fit)
    assert tree_edges(s) == tree_edges(first)


def test_a_chain_built_upside_down_is_found_again_among_thespanning_trees():
    """3r (a variant of the tracker, seed 13): the forearm's relation to the turret passes as
    1-DoF and fits better than the upper arm's, so Kruskal hangs the forearm on the turret and
    the upper arm on the forearm. The one alternative offered (the upper arm on the turret) makes
    a star, no better; only the chain turret -> upper arm -> forearm fits, and it is among the
    spanning trees of the single-DoF relations."""
    kinds = {(0, 3): ("revolute", 3.1), (2, 3): ("revolute", 3.1), (1, 2): ("revolute", 5.0), (1, 3): ("revolute", 7.0)}
    pairs = tuple(_pair(a, b, *kinds.get((a, b), ("more", 99.0))) for a in range(4) for b in range(a + 1, 4))
    first = build_structure(pairs, 3)
    assert tree_edges(first) == {edge(0, 3), edge(3, 2), edge(2, 1)}
    assert [jt.alternatives for jt in first.joints] == [(), (), (3,)]
    truth = {edge(0, 3), edge(3, 1), edge(1, 2)}
    fitted = []

    def fit(s):
        fitted.append(tree_edges(s))
        rms = 0.0002 if tree_edges(s) == truth else 0.007
        return s, JointTrajectory(np.zeros((2, 3)), np.zeros((2, 3)), np.zeros(2), True, rms), None

    s, traj, _, notes = decide_parents(first, pairs, 3, fit)
    assert tree_edges(s) == truth and traj.rms_residual_m == 0.0002
    assert [(j.parent, j.child) for j in s.joints] == [(0, 3), (3, 1), (1, 2)]
    assert len(notes) == 1 and "decided by the whole fit" in notes[0]
    assert len(set(fitted)) == 3  # the relations' three spanning trees, each fitted once


def test_thespanning_trees_are_those_of_the_single_dof_relations_and_none_beyond_the_limit():
    kinds = {(0, 3): ("revolute", 3.1), (2, 3): ("revolute", 3.1), (1, 2): ("revolute", 5.0), (1, 3): ("revolute", 7.0)}
    pairs = tuple(_pair(a, b, *kinds.get((a, b), ("more", 99.0))) for a in range(4) for b in range(a + 1, 4))
    s = build_structure(pairs, 3)
    trees = spanning_trees(s, pairs)
    assert sorted(sorted(map(sorted, t)) for t in trees) == [
        [[0, 3], [1, 2], [1, 3]],
        [[0, 3], [1, 2], [2, 3]],
        [[0, 3], [1, 3], [2, 3]],
    ]
    assert spanning_trees(s, pairs, limit=2) == []
    chain = tuple(p if (p.parent, p.child) != (1, 3) else _pair(1, 3, "more", 99.0) for p in pairs)
    assert spanning_trees(build_structure(chain, 3), chain) == []  # one tree: nothing to try


def test_a_track_of_another_body_near_a_small_links_axis_is_set_aside_on_the_motion_fitted_without_it():
    """3r seed 11 (a variant of the tracker): a ground corner near the turret's axis joined the
    turret's 13 points. It dragged the turret's least-squares poses and inflated the noise its
    bound is made of, so it passed the test on the body's own fit; fitted without it, it fails
    by far. (The robust pose fits set it aside themselves; a body seen on fewer points a frame
    than they judge has only the leave-out test.)"""
    rng = np.random.default_rng(5)
    joint = SyntheticJoint(0, "revolute", np.array([0.0, 0.0, 1.0]), np.array([0.0, 0.0, 1.5]))
    w = synthetic_world((joint,), [30, 8], 60, rng, sigma_m=0.0002, body_size_m=0.02, amplitude=(0.6, 0.0))
    pos, vis = w.tracks.positions.copy(), w.tracks.visible.copy()
    ground = np.flatnonzero(w.body == 0)
    link = np.flatnonzero(w.body == 1)
    # a ground point beside the link, seen a third of the time
    stray = ground[0]
    pos[stray] = np.mean(pos[link, 0], axis=0) + np.array([0.01, 0.0, 0.0])
    pos[stray] += rng.normal(0.0, 0.0002, pos[stray].shape)
    vis[stray, 20:] = False
    pos[stray, 20:] = np.nan
    labels = w.body.copy()
    labels[stray] = 1
    n = len(labels)
    clustering = Clustering(labels, np.zeros((0, 4)), np.arange(n), 2.0, np.zeros(0, np.int64), np.arange(n))
    # least-squares poses (the robust pose fits off): the stray drags them and passes the first test
    plain = replace(DEFAULT_SETTINGS, poses=replace(DEFAULT_SETTINGS.poses, robust_min_points=n + 1))
    poses = body_poses(pos, vis, clustering, 0.0002, settings=plain)
    noise = body_noise(poses, 0.0002, plain)
    assert _first_test_misses(pos, vis, clustering, poses, noise, stray)
    off = off_body_members(pos, vis, clustering, poses, noise, [1], 0.0002, plain)
    assert off.tolist() == [stray]
    # the robust pose fits set it aside in every frame: the first test catches it
    poses = body_poses(pos, vis, clustering, 0.0002)
    noise = body_noise(poses, 0.0002)
    assert not _first_test_misses(pos, vis, clustering, poses, noise, stray)
    assert off_body_members(pos, vis, clustering, poses, noise, [1], 0.0002).tolist() == [stray]
    # the link's own points stay, judged on its own poses and noise
    clean = replace(clustering, labels=w.body)
    clean_poses = body_poses(pos, vis, clean, 0.0002)
    assert off_body_members(pos, vis, clean, clean_poses, body_noise(clean_poses, 0.0002), [1], 0.0002).tolist() == []


def _first_test_misses(pos, vis, clustering, poses, noise, point) -> bool:
    """Whether the stray point passes the test on the body's own fit (its typical residual
    within the outlier bound of the noise it inflated)."""
    pts, _, _, typical = residuals_on_body(pos, vis, clustering, poses, 1)
    return bool(typical[pts == point][0] <= DEFAULT_SETTINGS.attach.outlier_factor * noise[1] * np.sqrt(3.0))


def _slider_or_far_arc(kind: str, angle: float, seed: int, radius: float = 2.5) -> Tracks:
    """A static base and one link, 20 points each, 60 frames at 0.5 mm noise: the link slides
    along x by up to ``angle * radius`` (prismatic) or turns by up to ``angle`` about the y axis
    through a pivot ``radius`` metres behind it (revolute): an arc that a line nearly fits."""
    from obik_vision.kinematics import rotation_about
    from obik_vision.sim.synthetic import DEFAULT_INTRINSICS
    from obik_vision.tracks import DESCRIPTOR_BYTES

    rng = np.random.default_rng(seed)
    base = np.array([0.0, 0.0, 1.5]) + rng.uniform(-0.15, 0.15, (20, 3)) * [1, 1, 0.4]
    centre = np.array([0.35, 0.0, 1.5])
    link = centre + rng.uniform(-0.1, 0.1, (20, 3)) * [1, 1, 0.4]
    t = np.linspace(0, 1, 60)
    v = 0.5 * np.sin(3 * np.pi * t) + 0.5 * np.sin(6.6 * np.pi * t + 1) - 0.5 * np.sin(1)
    pivot = centre + [0.0, 0.0, radius]
    pos = np.empty((40, 60, 3))
    pos[:20] = base[:, None]
    for k in range(60):
        R = rotation_about(np.array([0.0, 1.0, 0.0]), angle * v[k])
        moved = (link - pivot) @ R.T + pivot if kind == "revolute" else link + [angle * radius * v[k], 0.0, 0.0]
        pos[20:, k] = moved
    pos += rng.normal(0, 0.0005, pos.shape)
    desc = rng.integers(0, 256, (40, DESCRIPTOR_BYTES), dtype=np.uint8)
    pixels = DEFAULT_INTRINSICS.project(pos).astype(np.float32)
    return Tracks(pos, np.ones((40, 60), bool), pixels, t * 2.0, desc, DEFAULT_INTRINSICS, {"source": "synthetic"})


def _link_relation(ident) -> PairMotion:
    """The moving link's relation to the ground (the static base, rigid to the camera)."""
    return next(p for p in ident.pairs if p.parent == 0 and p.kind != "rigid")


def test_a_far_pivot_of_small_angle_is_told_from_a_line_by_evidence():
    ranks = replace(DEFAULT_SETTINGS, joints=replace(DEFAULT_SETTINGS.joints, by_ranks=True))
    # a 10 cm slide: an arc about a pivot metres away fits it too, but the line is chosen
    line = identify(_slider_or_far_arc("prismatic", 0.04, 0), 0.0005)
    assert [j.type for j in line.structure.joints] == ["prismatic"]
    ev = _link_relation(line).evidence
    assert ev.kept["revolute"] and ev.kind == "prismatic"
    # the arc nearly fits, about a pivot over a metre from the link
    assert ev.rms_m["revolute"] <= 1.05 * ev.rms_m["prismatic"]
    assert np.linalg.norm(ev.pivots["revolute"] - [0.35, 0.0, 1.5]) > 1.0
    # a turn of 0.6 degrees either way about a pivot 2.5 m behind the link: no rotation rank, so
    # the ranks alone call it prismatic; its residuals show the arc
    arc_tracks = _slider_or_far_arc("revolute", 0.01, 0)
    assert [j.type for j in identify(arc_tracks, 0.0005, ranks).structure.joints] == ["prismatic"]
    arc = identify(arc_tracks, 0.0005)
    assert [j.type for j in arc.structure.joints] == ["revolute"]
    joint = arc.structure.joints[0]
    # the pivot: the axis (y) within a degree, and its line within 0.3 m of the true one, 2.5 m off
    assert abs(abs(joint.axis[1]) - 1.0) < 1.5e-4
    assert np.hypot(joint.pivot[0] - 0.35, joint.pivot[2] - 4.0) < 0.3
    assert any("joint 0 (revolute) by evidence" in n for n in arc.notes)


def test_an_arc_the_evidence_cannot_tell_from_a_line_is_left_undecided():
    # a turn of 0.23 degrees about a pivot 2.5 m away: the arc's likelihood ratio over the line
    # is significant, its BIC not decisive
    ident = identify(_slider_or_far_arc("revolute", 0.004, 2), 0.0005)
    ev = _link_relation(ident).evidence
    assert ev.undecided and ev.kept["prismatic"] and ev.kept["revolute"]
    assert ident.structure.unidentified == (1,) and not ident.structure.joints
    assert any("the evidence does not decide" in n for n in ident.notes)
