"""Every shipped mechanism (obik_vision/data/scenes/) loads, records, and its ground truth has the right joints."""

import numpy as np
import pytest

from obik_vision.errors import SceneError
from obik_vision.sim.scene import load_scene, scene_names

from .conftest import record_small
from .helpers import TOL, USER_MJCF, write

EXPECTED = {
    "paper-2r": (["revolute", "revolute"], 23, 3),
    "3r": (["revolute"] * 3, 32, 4),
    "rp": (["revolute", "prismatic"], 24, 3),
    "gantry": (["prismatic", "prismatic", "revolute"], 40, 4),
    "tree": (["revolute"] * 3, 32, 4),
}


def test_the_shipped_scenes_are_the_expected_ones():
    assert sorted(EXPECTED) == scene_names()


@pytest.mark.parametrize("name", sorted(EXPECTED))
def test_scene_records_with_the_right_joints(tmp_path, name):
    types, n_keypoints, n_bodies_with_keypoints = EXPECTED[name]
    result = record_small(tmp_path / "frames", name, n_frames=8)
    gt = result.groundtruth
    assert list(gt.joint_types) == types
    assert gt.joint_values.shape == (8, len(types))
    assert len(gt.keypoint_names) == n_keypoints
    assert len(np.unique(gt.keypoint_body)) == n_bodies_with_keypoints
    assert gt.keypoints_visible.mean() > 0.4
    # every moving body carries keypoints that are seen, and the joints moved
    assert (np.ptp(gt.joint_values, axis=0) > 0).all()


def test_user_model_without_camera_or_keypoint_sites(tmp_path):
    scene = load_scene(model_file=write(tmp_path / "user.xml", USER_MJCF))
    assert scene.camera_name == "obik_camera"  # placed automatically
    assert len(scene.keypoint_names) == 8  # the corners of the box
    assert [j.type for j in scene.joints] == ["revolute"]


def test_scene_errors(tmp_path):
    with pytest.raises(SceneError, match="unknown scene 'nope': choose one of .*paper-2r"):
        load_scene("nope")
    with pytest.raises(SceneError, match="broken.xml: MuJoCo could not load it"):
        load_scene(model_file=write(tmp_path / "broken.xml", "<mujoco><worldbody><body></mujoco>"))
    no_act = USER_MJCF.replace('<actuator><motor joint="hinge" ctrllimited="true" ctrlrange="-5 5"/></actuator>', "")
    with pytest.raises(SceneError, match="no actuators"):
        load_scene(model_file=write(tmp_path / "noact.xml", no_act))
    free = USER_MJCF.replace('<joint name="hinge" type="hinge" axis="0 0 1" damping="0.2"/>', "<freejoint/>")
    free = free.replace('<actuator><motor joint="hinge" ctrllimited="true" ctrlrange="-5 5"/></actuator>', "")
    with pytest.raises(SceneError, match="free or ball joint"):
        load_scene(model_file=write(tmp_path / "free.xml", free))
    with pytest.raises(SceneError, match="no such MJCF file"):
        load_scene(model_file=tmp_path / "absent.xml")


def test_groundtruth_joint_axes_and_anchors(small_recording):
    _, result = small_recording
    gt = result.groundtruth
    R_cam_from_world = gt.T_world_from_cam[:3, :3].T
    t_cam_from_world = -R_cam_from_world @ gt.T_world_from_cam[:3, 3]
    up = R_cam_from_world @ [0.0, 0.0, 1.0]
    np.testing.assert_allclose(gt.joint_axes_cam[:, 0], np.tile(up, (len(gt.times), 1)), atol=TOL["iterative"])
    np.testing.assert_allclose(
        gt.joint_anchors_cam[0, 0], R_cam_from_world @ [0, 0, 0.101] + t_cam_from_world, atol=TOL["iterative"]
    )
    # the elbow's anchor rides on link 1, 0.35 m from the shoulder
    dist = np.linalg.norm(gt.joint_anchors_cam[:, 1] - gt.joint_anchors_cam[:, 0], axis=1)
    np.testing.assert_allclose(dist, np.hypot(0.35, 0.051), atol=TOL["iterative"])
