"""The noise model in identification's tests: noise that grows with depth, bodies' pose jitter.

Each effect is shown on data where one sigma decides wrong, and checked to be what decides: the
same data with the model turned off (its thresholds out of reach) decides wrong again.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from obik_vision.identify.noise import NoiseModel, depth_noise
from obik_vision.identify.pipeline import identify
from obik_vision.identify.settings import DEFAULT_SETTINGS
from obik_vision.sim.synthetic import DEFAULT_INTRINSICS, SyntheticJoint, synthetic_world

from .test_noise import _jittered_world

# A D435's depth error, c z^2 along the ray (calib/d435.json: c = 0.0025 / m), per axis, over a
# lateral floor: 0.97 mm a coordinate at 0.8 m, 3.7 mm at 1.6 m.
_C_PER_AXIS = 0.0025 / np.sqrt(3.0)
_FLOOR_M = 0.0003
_NO_MODEL = replace(
    DEFAULT_SETTINGS, noise=replace(DEFAULT_SETTINGS.noise, min_depth_growth=np.inf, jitter_ratio=np.inf)
)


def _near_chain_far_wall(seed: int, amplitude_rad: float = 0.2, frames: int = 60, points: int = 10, wall: int = 40):
    """A two-revolute chain at 0.8 m (``points`` a body) before ``wall`` static points receding
    to 1.6 m, every point with the depth noise above: (tracks, each point's true body)."""
    rng = np.random.default_rng(seed)
    y = np.array([0.0, 1.0, 0.0])
    joints = (
        SyntheticJoint(0, "revolute", y, np.array([0.0, 0.0, 0.8])),
        SyntheticJoint(1, "revolute", y, np.array([0.3, 0.0, 0.8])),
    )
    w = synthetic_world(
        joints, points, frames, rng, amplitude=(amplitude_rad, 0.15), centre_m=(0.0, 0.0, 0.8), body_size_m=0.1
    )
    z = rng.uniform(0.8, 1.6, wall)
    still = np.stack([rng.uniform(-0.6, 0.6, wall) * z, rng.uniform(-0.4, 0.4, wall) * z, z], axis=1)
    P = np.concatenate([w.tracks.positions, np.repeat(still[:, None], frames, axis=1)])
    sigma = np.sqrt(_FLOOR_M**2 + (_C_PER_AXIS * P[..., 2] ** 2) ** 2)
    P = P + rng.standard_normal(P.shape) * sigma[..., None]
    tracks = replace(
        w.tracks,
        positions=P,
        visible=np.ones(P.shape[:2], bool),
        pixels=DEFAULT_INTRINSICS.project(P).astype(np.float32),
        descriptors=np.zeros((len(P), 32), np.uint8),
    )
    return tracks, np.concatenate([w.body, np.zeros(wall, np.int64)])


def _chain_found(ident, body: np.ndarray) -> bool:
    """Three bodies, each the points of one true body, joined base-link1-link2 by revolute joints."""
    labels = ident.clustering.labels
    if ident.clustering.n_bodies != 3:
        return False
    node = {0: 0}
    for b in range(3):
        vals, counts = np.unique(body[labels == b], return_counts=True)
        node[b + 1] = int(vals[np.argmax(counts)])
    found = {(node[j.parent] if j.parent else 0, node[j.child], j.type) for j in ident.structure.joints}
    return found == {(0, 1, "revolute"), (1, 2, "revolute")}


def test_the_noise_at_each_points_depth_finds_the_joints_one_sigma_merges():
    tracks, body = _near_chain_far_wall(seed=0)
    # one sigma, set by the far static points (2.6 mm a coordinate), passes link1-link2's motion
    # as rigid; the model at 0.8 m (0.9 mm) does not
    assert not _chain_found(identify(tracks, None, _NO_MODEL), body)
    ident = identify(tracks)
    assert _chain_found(ident, body)
    assert any("the noise grows with depth" in n for n in ident.notes)


def test_the_depth_fit_is_not_pulled_up_by_points_of_a_link_that_barely_moved():
    tracks, _ = _near_chain_far_wall(seed=1)
    fit = depth_noise(tracks.positions, tracks.visible)
    true = np.hypot(_FLOOR_M, _C_PER_AXIS * np.array([0.8, 1.6]) ** 2)
    assert fit.sigma_m(np.array([0.8, 1.6])) == pytest.approx(true, rel=0.25)


def test_a_noise_that_does_not_grow_with_depth_is_one_sigma_everywhere():
    rng = np.random.default_rng(3)
    ref = np.stack([rng.uniform(-0.5, 0.5, 200), rng.uniform(-0.4, 0.4, 200), rng.uniform(1.0, 2.5, 200)], axis=1)
    pos = ref[:, None] + rng.standard_normal((200, 40, 3)) * 0.001
    assert depth_noise(pos, np.ones((200, 40), bool)) is None
    model = NoiseModel.of(0.001)
    assert (model.at(np.array([0.5, 3.0])) == 0.001).all()


def test_a_static_bodys_pose_jitter_enters_its_relations_and_keeps_it_static():
    tracks = _jittered_world(0.0005)  # 0.5 mm shared by the base's 12 points a frame, 5 times theirs
    # without it the ground moves against the camera: no static body, a joint to the camera
    assert identify(tracks, 0.0003, _NO_MODEL).structure.static_bodies == ()
    ident = identify(tracks, 0.0003)
    assert ident.structure.static_bodies == (0,)
    assert [j.type for j in ident.structure.joints] == ["revolute", "revolute"]
    assert any("added to its relations' noise" in n for n in ident.notes)


def test_the_bound_weighs_each_keypoint_by_the_noise_at_its_depth():
    from obik_vision.evaluate import cramer_rao_std
    from obik_vision.identify.noise import DepthNoise
    from obik_vision.sim.excitation import make_policy
    from obik_vision.sim.groundtruth import simulate_groundtruth
    from obik_vision.sim.scene import load_scene
    from obik_vision.sim.simulator import Simulator

    scene = load_scene("paper-2r")
    sim = Simulator(scene, 160, 120)
    gt = simulate_groundtruth(sim, make_policy(scene.default_excitation, sim, 4, np.random.default_rng(0)), 4)
    sim.close()
    flat = cramer_rao_std(scene, gt, 0.001)
    # a model that is 1 mm at every depth is the one sigma's bound
    same = NoiseModel(0.001, DepthNoise(0.001, 0.0, (1.0, 2.0), 10))
    assert cramer_rao_std(scene, gt, same) == pytest.approx(flat, rel=1e-9)
    # 1 mm at 1 m growing as z^2: every keypoint beyond 1 m is noisier, so the bound is larger,
    # by less than the farthest keypoint's noise over 1 mm
    grows = NoiseModel(0.001, DepthNoise(0.0, 0.001, (1.0, 2.0), 10))
    bound = cramer_rao_std(scene, gt, grows)
    z = gt.keypoints_cam[..., 2][gt.keypoints_visible]
    ok = np.isfinite(flat)
    assert (bound[ok] > flat[ok]).all() and (bound[ok] < flat[ok] * z.max() ** 2).all()


def test_where_the_static_points_lie_at_one_depth_the_rigid_partners_show_the_growth():
    from obik_vision.identify.noise import partner_depth_noise
    from obik_vision.identify.rigidity import pair_stats
    from obik_vision.kinematics import rotation_about

    rng = np.random.default_rng(4)
    frames, groups = 50, []
    for k, z in enumerate((1.0, 1.0, 1.4, 1.8, 2.2)):  # the first still: a background at one depth
        x = rng.uniform(-0.1, 0.1, (10, 3)) + [0.3 * k - 0.6, 0.0, z]
        angles = np.zeros(frames) if k == 0 else np.cumsum(rng.normal(0.0, 0.05, frames))
        c = x.mean(axis=0)
        groups.append(np.stack([(x - c) @ rotation_about(np.array([0.0, 1.0, 0.0]), a).T + c for a in angles], axis=1))
    P = np.concatenate(groups)
    P = P + rng.standard_normal(P.shape) * np.hypot(_FLOOR_M, _C_PER_AXIS * P[..., 2:3] ** 2)
    V = np.ones(P.shape[:2], bool)
    fit = partner_depth_noise(P, V, pair_stats(P, V))
    growth = np.hypot(_FLOOR_M, _C_PER_AXIS * 2.2**2) / np.hypot(_FLOOR_M, _C_PER_AXIS)
    assert fit.sigma_m(2.2) / fit.sigma_m(1.0) == pytest.approx(growth, rel=0.3)
    # the same points equally noisy at every depth: no growth
    P = np.concatenate(groups) + rng.standard_normal(P.shape) * 0.001
    assert partner_depth_noise(P, V, pair_stats(P, V)) is None


def test_each_points_noise_is_the_rms_of_the_model_over_its_frames():
    from obik_vision.identify.noise import DepthNoise

    rng = np.random.default_rng(6)
    P = rng.uniform(0.5, 2.0, (30, 20, 3))
    V = rng.random((30, 20)) < 0.7
    V[0] = False  # never seen: the model's one sigma
    P[~V] = np.nan
    model = NoiseModel(0.002, DepthNoise(0.0003, _C_PER_AXIS, (0.5, 2.0), 30, 1.1))
    want = [np.sqrt(np.mean(model.at(P[i, V[i], 2]) ** 2)) if V[i].any() else 0.002 for i in range(30)]
    assert model.point_sigma_m(P, V) == pytest.approx(want, rel=1e-12)
    assert (NoiseModel(0.002).point_sigma_m(P, V) == 0.002).all()


def test_the_windows_depth_samples_pool_into_one_fit():
    from obik_vision.identify.noise import fit_depth, pooled_samples, static_samples

    from .test_noise import _static_cloud

    pos, vis = _static_cloud(np.random.default_rng(0))
    whole = static_samples(pos, vis)
    halves = [static_samples(pos[:100], vis[:100]), None, static_samples(pos[100:], vis[100:])]
    pooled = pooled_samples(halves)
    assert pooled.source == "static points" and len(pooled.var_m2) == len(halves[0].var_m2) + len(halves[2].var_m2)
    # each half's points less the offset the half shares a frame, the whole's less the whole's
    z = np.array([1.0, 2.5])
    assert fit_depth(pooled).sigma_m(z) == pytest.approx(fit_depth(whole).sigma_m(z), rel=0.05)
    assert pooled_samples([None]) is None
