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


# A small tower crane (R-P-P) under gravity, as a user writes one: a heavy slewing jib, a
# trolley along it, a hook hoisted below. The torque multisine used to let the hook fall to its
# limit and cut every gain for it: the jib turned 0.1 degrees.
CRANE = """
<mujoco model="crane">
  <compiler angle="radian"/>
  <option gravity="0 0 -9.81" timestep="0.002"/>
  <default><geom contype="0" conaffinity="0" density="2700"/><joint damping="2"/></default>
  <worldbody>
    <geom type="plane" size="2 2 0.01"/>
    <camera name="obik_camera" pos="0 -2.2 1.6" xyaxes="1 0 0 0 0.6 0.8" fovy="50"/>
    <geom name="tower" type="box" size="0.05 0.05 0.4" pos="0 0 0.4"/>
    <body name="jib" pos="0 0 0.85">
      <joint name="slew" type="hinge" axis="0 0 1" range="-2 2" damping="20"/>
      <geom name="jib" type="box" size="0.5 0.04 0.04" pos="0.3 0 0"/>
      <body name="trolley" pos="0.4 0 -0.06">
        <joint name="trolley" type="slide" axis="1 0 0" range="-0.3 0.3"/>
        <geom name="trolley" type="box" size="0.05 0.05 0.02"/>
        <body name="hook" pos="0 0 -0.2">
          <joint name="hoist" type="slide" axis="0 0 1" range="-0.25 0.15"/>
          <geom name="hook" type="box" size="0.04 0.04 0.06"/>
        </body>
      </body>
    </body>
  </worldbody>
  <actuator>
    <motor name="slew" joint="slew" ctrllimited="true" ctrlrange="-200 200"/>
    <motor name="trolley" joint="trolley" ctrllimited="true" ctrlrange="-100 100"/>
    <motor name="hoist" joint="hoist" ctrllimited="true" ctrlrange="-100 100"/>
  </actuator>
</mujoco>
"""


def test_crane_under_gravity_moves_every_joint_or_warns(tmp_path, caplog):
    from obik_vision.sim.excitation import wanted_swing

    from .helpers import write

    scene = load_scene(model_file=write(tmp_path / "crane.xml", CRANE))
    sim = Simulator(scene, 16, 16)
    for n in (100, 300):
        caplog.clear()
        q, _ = _run(sim, make_policy("multisine", sim, n, np.random.default_rng(0)), n)
        for j, joint in enumerate(scene.joints):
            moved = np.ptp(q[:, j])
            assert moved > np.radians(20) if joint.type == "revolute" else moved > 0.05, (n, joint.name, moved)
            warned = [r.getMessage() for r in caplog.records if f"joint {joint.name!r} moved" in r.getMessage()]
            # every joint moves a quarter of its range, or gets exactly one warning naming it
            assert (moved >= wanted_swing(joint)) != (len(warned) == 1), (n, joint.name, moved, warned)
    sim.close()


@pytest.mark.parametrize("seed", [0, 3, 6])  # position servos (0, 3) and motors under gravity (6)
def test_generated_mechanisms_move_every_joint_or_warn(tmp_path, caplog, seed):
    from obik_vision.sim.excitation import input_form, wanted_swing
    from obik_vision.sim.random_mechanism import generate

    from .helpers import write

    m = generate(seed)
    scene = load_scene(model_file=write(tmp_path / "m.xml", m.xml))
    sim = Simulator(scene, 16, 16)
    q, u = _run(sim, make_policy("multisine", sim, 100, np.random.default_rng(0)), 100)
    for j, joint in enumerate(scene.joints):
        moved = np.ptp(q[:, j])
        if input_form(scene.model, j) == "position":  # a servo's input is a target in the joint's range
            assert joint.range[0] <= u[:, j].min() and u[:, j].max() <= joint.range[1]
        warned = [r for r in caplog.records if f"joint {joint.name!r} moved" in r.getMessage()]
        assert (moved >= wanted_swing(joint)) != (len(warned) == 1), (joint.name, moved, warned)
        assert moved >= 0.3 * wanted_swing(joint), (joint.name, moved)  # never a silent fraction
    sim.close()
