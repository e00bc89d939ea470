"""Failure notes from the tracks alone: a joint that barely moved, a body with few tracks."""

import json
from dataclasses import replace

import numpy as np

from obik_vision.diagnosis import Diagnosis, diagnose
from obik_vision.identify.pipeline import identify
from obik_vision.sim.synthetic import SyntheticJoint, synthetic_world

Y = np.array([0.0, 1.0, 0.0])


def _world(amplitude, points):
    joints = (SyntheticJoint(0, "revolute", Y, np.array([0.0, 0.0, 1.5])),)
    return synthetic_world(joints, points, 60, np.random.default_rng(0), sigma_m=0.001, amplitude=amplitude)


def test_a_well_excited_well_tracked_mechanism_has_no_failure_note():
    world = _world((1.0, 0.1), 40)
    assert diagnose(identify(world.tracks, 0.001), world.tracks) == Diagnosis((), ())


def test_a_joint_that_barely_moved_is_named_with_its_motion():
    world = _world((0.06, 0.1), 40)  # a few degrees
    ident = identify(world.tracks, 0.001)
    assert len(ident.structure.joints) == 1
    found = diagnose(ident, world.tracks)
    assert len(found.notes) == 1 and found.notes[0].startswith("joint 1 (revolute) moved ")
    assert found.notes[0].endswith("degrees: excite it more")
    # its type was decided on a motion near the noise: the model is not the whole mechanism
    assert found.incomplete == found.notes


def test_a_body_with_few_tracks_is_named():
    world = _world((1.0, 0.1), [40, 4])
    found = diagnose(identify(world.tracks, 0.001), world.tracks)
    assert any("tracks only" in n for n in found.notes), found.notes
    assert found.incomplete == ()  # a body's estimate is weak, the structure is not in doubt


def test_a_chain_with_a_joint_that_barely_moved_is_written_and_said_incomplete(tmp_path):
    from obik_vision.io.model import read_model
    from obik_vision.io.tracks import write_tracks

    from .helpers import run_cli

    world = _world((0.06, 0.1), 40)
    write_tracks(tmp_path / "tracks.npz", world.tracks)
    proc = run_cli("obik-identify", str(tmp_path / "tracks.npz"), "--out", str(tmp_path / "id"), "--noise-mm", "1")
    assert proc.returncode == 0, proc.stderr
    model = read_model(tmp_path / "id" / "model.json")
    assert model.structure.kind == "chain" and not model.structure.complete
    assert len(model.structure.incomplete) == 1 and "excite it more" in model.structure.incomplete[0]
    doc = json.loads((tmp_path / "id" / "model.json").read_text())
    assert doc["structure"]["complete"] is False
    said = proc.stdout + proc.stderr
    assert "incomplete chain with 1 joints" in said and "INCOMPLETE: joint 1 (revolute) moved" in said


def test_a_link_tracked_anew_is_named_with_the_frames_its_body_has_no_pose():
    # the link's first 20 tracks end at frame 40, its other 20 start there: two sets that never
    # meet (image tracks of a link that turned its face away), which no rigidity test joins
    from dataclasses import replace

    world = _world((1.0, 0.1), [40, 40])
    link = np.flatnonzero(world.body == 1)
    visible = world.tracks.visible.copy()
    visible[link[:20], 40:] = False
    visible[link[20:], :40] = False
    tracks = replace(
        world.tracks, visible=visible, positions=np.where(visible[..., None], world.tracks.positions, np.nan)
    )
    ident = identify(tracks, 0.001)
    posed = ident.poses.valid[:, 1]
    # the later set is the body, the earlier one left out (the clustering keeps the larger group)
    assert ident.clustering.n_bodies == 2 and posed[40:].all() and not posed[:40].any()
    found = diagnose(ident, tracks)
    said = [n for n in found.notes if n.startswith("body 2 has no pose in 40 frames")]
    assert said and "(frames 0-39) 20 moving tracks in no body" in said[0], found.notes


def test_a_link_whose_tracks_are_too_short_lived_to_cluster_makes_the_chain_incomplete():
    # the second link's 30 tracks live 8 frames each: too short for the clustering's core, so
    # the first link and the ground alone are found, a chain; the link's tracks follow neither
    from dataclasses import replace

    joints = (
        SyntheticJoint(0, "revolute", Y, np.array([0.0, 0.0, 1.5])),
        SyntheticJoint(1, "revolute", np.array([1.0, 0.0, 0.0]), np.array([0.2, 0.0, 1.5])),
    )
    world = synthetic_world(joints, [40, 40, 30], 60, np.random.default_rng(0), sigma_m=0.001, amplitude=(1.0, 0.1))
    visible = world.tracks.visible.copy()
    starts = np.random.default_rng(1).integers(0, 52, size=30)
    for i, s in zip(np.flatnonzero(world.body == 2), starts):
        visible[i, :s] = visible[i, s + 8 :] = False
    tracks = replace(
        world.tracks, visible=visible, positions=np.where(visible[..., None], world.tracks.positions, np.nan)
    )
    ident = identify(tracks, 0.001)
    assert ident.clustering.n_bodies == 2 and ident.structure.kind == "chain"
    found = diagnose(ident, tracks)
    assert len(found.incomplete) == 1 and "follow no body's motion" in found.incomplete[0], found.notes
    assert "a moving part is missing from the model" in found.incomplete[0]


def test_a_missing_link_near_the_camera_is_judged_on_the_noise_at_its_depth():
    # A chain at 0.8 m before a static wall receding to 1.6 m, a D435's depth error on every
    # point (tests/test_noise_model.py), and a third link whose 30 tracks live 8 frames each,
    # too short to cluster. The one sigma, set by the far wall (2.7 mm a coordinate), is 2.5
    # times the near links' noise: ten times it passes the missing link's tracks as following
    # link 2. Ten times each body's noise in the model identification used does not.
    from dataclasses import replace

    from obik_vision.sim.synthetic import DEFAULT_INTRINSICS

    from .test_noise_model import _C_PER_AXIS, _FLOOR_M

    rng = np.random.default_rng(0)
    joints = (
        SyntheticJoint(0, "revolute", Y, np.array([0.0, 0.0, 0.8])),
        SyntheticJoint(1, "revolute", Y, np.array([0.3, 0.0, 0.8])),
        SyntheticJoint(2, "revolute", np.array([1.0, 0.0, 0.0]), np.array([0.5, 0.0, 0.8])),
    )
    world = synthetic_world(
        joints, [10, 10, 10, 30], 60, rng, amplitude=(0.5, 0.15), centre_m=(0.0, 0.0, 0.8), body_size_m=0.1
    )
    z = rng.uniform(0.8, 1.6, 40)
    wall = np.stack([rng.uniform(-0.6, 0.6, 40) * z, rng.uniform(-0.4, 0.4, 40) * z, z], axis=1)
    P = np.concatenate([world.tracks.positions, np.repeat(wall[:, None], 60, axis=1)])
    P = P + rng.standard_normal(P.shape) * np.hypot(_FLOOR_M, _C_PER_AXIS * P[..., 2:3] ** 2)
    body = np.concatenate([world.body, np.zeros(40, np.int64)])
    visible = np.ones(P.shape[:2], bool)
    for i, s in zip(np.flatnonzero(body == 3), rng.integers(0, 52, size=30)):
        visible[i, :s] = visible[i, s + 8 :] = False
    P[~visible] = np.nan
    tracks = replace(
        world.tracks,
        positions=P,
        visible=visible,
        pixels=DEFAULT_INTRINSICS.project(P).astype(np.float32),
        descriptors=np.zeros((len(P), 32), np.uint8),
    )
    ident = identify(tracks)
    assert ident.clustering.n_bodies == 3 and ident.structure.kind == "chain" and ident.noise.depth is not None
    found = diagnose(ident, tracks)
    assert len(found.incomplete) == 1 and "a moving part is missing from the model" in found.incomplete[0], found.notes
    # the same identification judged on its one sigma says nothing against the chain
    assert diagnose(replace(ident, noise=None), tracks).incomplete == ()


def _paper_2r_keypoints_and_depth(n_frames: int = 40):
    """paper-2r's ground-truth keypoint tracks (0.2 mm noise) at 640x480, with the coarse depth
    of the same frames as obik-track keeps it; and the keypoints' bodies."""
    from obik_vision.sim.excitation import make_policy
    from obik_vision.sim.groundtruth import GroundTruth, groundtruth_tracks
    from obik_vision.sim.scene import load_scene
    from obik_vision.sim.simulator import Simulator
    from obik_vision.tracking.depth_cells import cell_px, depth_cells

    scene = load_scene("paper-2r")
    sim = Simulator(scene, 640, 480)
    try:
        policy = make_policy("multisine", sim, n_frames, np.random.default_rng(1))
        cell = cell_px(640)
        samples, times, cells = [], [], []
        for k in range(n_frames):
            depth = sim.render_depth()
            samples.append(sim.truth(depth))
            cells.append(depth_cells(depth, cell))
            times.append(k / sim.fps)
            sim.step_frame(np.asarray(policy(k, k / sim.fps), float))
        gt = GroundTruth.from_samples(samples, times, sim.scene, sim.T_world_from_cam())
        tracks = groundtruth_tracks(gt, sim.intrinsics, 0.0002, np.random.default_rng(0))
    finally:
        sim.close()
    return replace(tracks, depth_cells=np.stack(cells), depth_cell_px=cell), gt.body_names, gt.keypoint_body


def _without_link2(tracks, names, body):
    keep = body != names.index("link2")
    return replace(
        tracks,
        positions=tracks.positions[keep],
        visible=tracks.visible[keep],
        pixels=tracks.pixels[keep],
        descriptors=tracks.descriptors[keep],
    )


def test_a_link_with_no_tracks_at_all_is_seen_moving_in_the_depth_image():
    """A link the tracker left bare (a plain or sparsely speckled one) leaves no track to be left
    out: the model of the rest is a whole chain by its tracks. Its depth still moves where no
    identified body's motion carries it, and that makes the model incomplete; with the link's
    tracks kept, the same depth is explained and nothing is said."""
    tracks, names, body = _paper_2r_keypoints_and_depth()
    whole = diagnose(identify(tracks), tracks)
    assert not any(n.startswith("the depth image moves") for n in whole.notes)
    bare = _without_link2(tracks, names, body)
    ident = identify(bare)
    assert ident.structure.kind == "chain" and len(ident.structure.joints) == 1
    found = diagnose(ident, bare)
    depth = [n for n in found.incomplete if n.startswith("the depth image moves")]
    assert len(depth) == 1 and "a moving part is missing" in depth[0]
    # tracks from keypoints or poses carry no depth images: they are judged on their tracks alone
    blind = replace(bare, depth_cells=None, depth_cell_px=0)
    assert not any(n.startswith("the depth image moves") for n in diagnose(identify(blind), blind).notes)
