"""Excitation policies: the paper's turns each joint once; multisine stays within limits."""

import numpy as np
import pytest

from obik_vision.errors import InputError
from obik_vision.sim.excitation import MAX_TURN_PER_FRAME_RAD, make_policy
from obik_vision.sim.scene import load_scene
from obik_vision.sim.simulator import Simulator


def _run(sim, policy, n):
    sim.reset()
    q = [sim.joint_values()]
    u = []
    for k in range(n):
        u.append(policy(k, k / sim.fps))
        sim.step_frame(u[-1])
        q.append(sim.joint_values())
    return np.array(q), np.array(u)


def test_paper_policy_turns_each_joint_about_once_in_100_frames():
    sim = Simulator(load_scene("paper-2r"), 16, 16)
    policy = make_policy("paper", sim, 100, np.random.default_rng(0))
    q, u = _run(sim, policy, 100)
    assert np.allclose(u, u[0])  # constant inputs
    turns = np.abs(q[-1] - q[0]) / (2 * np.pi)
    np.testing.assert_allclose(turns, 1.0, atol=0.05)


@pytest.mark.parametrize("name", ["paper-2r", "3r", "rp", "gantry", "tree"])
def test_multisine_moves_every_joint_within_its_limits_and_its_speed(name):
    scene = load_scene(name)
    sim = Simulator(scene, 16, 16)
    policy = make_policy("multisine", sim, 150, np.random.default_rng(1))
    q, u = _run(sim, policy, 150)
    for j, joint in enumerate(scene.joints):
        swing = np.ptp(q[:, j])
        if joint.range is not None:
            lo, hi = joint.range
            assert q[:, j].min() >= lo - 1e-6 and q[:, j].max() <= hi + 1e-6, joint.name
            assert swing > 0.1 * (hi - lo), (joint.name, swing)
        else:
            assert swing > 0.3, (joint.name, swing)
        if joint.type == "revolute":  # no faster than the camera can follow (5% of calibration slack)
            assert np.abs(np.diff(q[:, j])).max() <= 1.05 * MAX_TURN_PER_FRAME_RAD, joint.name
    # the actuators' inputs are uncorrelated, so that their effects can be told apart
    if u.shape[1] > 1:
        corr = np.corrcoef(u.T)
        assert np.abs(corr[np.triu_indices(u.shape[1], 1)]).max() < 0.3


def test_policies_are_seeded():
    sim = Simulator(load_scene("rp"), 16, 16)
    a = make_policy("multisine", sim, 60, np.random.default_rng(5))
    b = make_policy("multisine", sim, 60, np.random.default_rng(5))
    c = make_policy("multisine", sim, 60, np.random.default_rng(6))
    t = np.linspace(0, 2, 7)
    ua, ub, uc = (np.array([p(0, s) for s in t]) for p in (a, b, c))
    np.testing.assert_array_equal(ua, ub)
    assert not np.allclose(ua, uc)


def test_unknown_policy():
    sim = Simulator(load_scene("rp"), 16, 16)
    with pytest.raises(InputError, match="unknown excitation 'wiggle'"):
        make_policy("wiggle", sim, 10, np.random.default_rng(0))
