"""The simulated camera: conventions against MuJoCo's own renders, depth, visibility."""

import textwrap

import numpy as np
import pytest

from obik_vision.sim.scene import load_scene
from obik_vision.sim.simulator import Simulator

from .helpers import TOL, write

# A camera at an oblique angle over a flat plane, four small bright spheres off the axis.
MARKERS = [(0.25, 0.1, 0.3), (-0.3, 0.2, 0.1), (0.1, -0.25, 0.05), (-0.25, -0.35, 0.3)]
MARKER_MJCF = textwrap.dedent(
    """
    <mujoco>
      <visual><headlight ambient="1 1 1" diffuse="0 0 0" specular="0 0 0"/><quality shadowsize="0"/></visual>
      <worldbody>
        <camera name="obik_camera" pos="0.2 -1.0 1.2" xyaxes="0.9806 0.1961 0 -0.1290 0.6452 0.7530" fovy="50"/>
        <geom name="floor" type="plane" size="3 3 0.01" rgba="0 0 0 1"/>
        {spheres}
        <body name="dummy"><joint name="j" type="slide" axis="1 0 0"/><geom type="box" size="0.01 0.01 0.01"
          pos="5 5 -1" rgba="0 0 0 1"/></body>
      </worldbody>
      <actuator><motor joint="j"/></actuator>
    </mujoco>
    """
)


def _marker_scene(tmp_path):
    spheres = "\n".join(f'<geom type="sphere" size="0.012" pos="{x} {y} {z}" rgba="1 1 1 1"/>' for x, y, z in MARKERS)
    return load_scene(model_file=write(tmp_path / "markers.xml", MARKER_MJCF.format(spheres=spheres)))


def test_projection_matches_mujoco_render_within_half_a_pixel(tmp_path):
    sim = Simulator(_marker_scene(tmp_path), 640, 480)
    rgb, _, _ = sim.render()
    T_cam_from_world = np.linalg.inv(sim.T_world_from_cam())
    bright = rgb.astype(float).mean(axis=2)
    for p in MARKERS:
        p_cam = T_cam_from_world[:3, :3] @ np.array(p) + T_cam_from_world[:3, 3]
        u, v = sim.intrinsics.project(p_cam)
        r0, c0 = int(round(v)), int(round(u))
        win = bright[r0 - 12 : r0 + 13, c0 - 12 : c0 + 13]
        assert win.max() > 200, f"marker {p} not rendered near its projection ({u:.1f}, {v:.1f})"
        rows, cols = np.mgrid[r0 - 12 : r0 + 13, c0 - 12 : c0 + 13]
        w = win / win.sum()
        centroid = np.array([(cols * w).sum(), (rows * w).sum()])
        assert np.linalg.norm(centroid - [u, v]) < TOL["projection_px"], (p, centroid, (u, v))
    sim.close()


def test_depth_of_a_rendered_plane_back_projects_onto_the_plane(tmp_path):
    sim = Simulator(_marker_scene(tmp_path), 160, 120)
    _, depth, _ = sim.render()
    pts = sim.intrinsics.backproject_image(depth).reshape(-1, 3)
    pts = pts[np.isfinite(pts).all(axis=1)]
    T = sim.T_world_from_cam()
    world = pts @ T[:3, :3].T + T[:3, 3]
    on_floor = world[:, 2] < 0.005  # leave out the markers
    assert on_floor.mean() > 0.9
    assert np.abs(world[on_floor, 2]).max() < TOL["plane_depth_m"]
    sim.close()


def test_vertex_hidden_behind_another_body_is_not_visible(tmp_path):
    # A tall box stands between the camera and a small box: the small box's corners are hidden.
    mjcf = textwrap.dedent(
        """
        <mujoco>
          <worldbody>
            <camera name="obik_camera" pos="0 -1.5 0.3" xyaxes="1 0 0 0 0 1" fovy="40"/>
            <geom type="plane" size="3 3 0.01"/>
            <body name="wall" pos="0 -0.5 0.3"><geom type="box" size="0.3 0.02 0.3"/></body>
            <body name="hidden" pos="0 0.3 0.1"><joint name="j" type="hinge" axis="0 0 1"/>
              <geom type="box" size="0.05 0.05 0.05"/></body>
          </worldbody>
          <actuator><motor joint="j"/></actuator>
        </mujoco>
        """
    )
    scene = load_scene(model_file=write(tmp_path / "occluder.xml", mjcf))
    sim = Simulator(scene, 160, 120)
    _, depth, _ = sim.render()
    truth = sim.truth(depth)
    body = np.array(scene.body_names)[scene.keypoint_body]
    assert not truth.keypoints_visible[body == "hidden"].any()
    # the wall's front corners face the camera and are seen
    front = (body == "wall") & (truth.keypoints_cam[:, 2] < truth.keypoints_cam[body == "wall", 2].mean())
    assert truth.keypoints_visible[front].all()
    sim.close()


def test_segmentation_labels_bodies(small_recording):
    folder, _ = small_recording
    from obik_vision.io.frames import FramesFolder

    frames = FramesFolder(folder)
    seg = frames.read_segmentation(0)
    assert seg.shape == (120, 160)
    names = load_scene("paper-2r").body_names
    labels = set(np.unique(seg).tolist())
    assert {names.index("base"), names.index("link1"), names.index("link2")} <= labels


def test_reset_to_joint_values_and_bad_inputs():
    sim = Simulator(load_scene("paper-2r"), 160, 120)
    sim.reset([0.3, -0.2])
    np.testing.assert_allclose(sim.joint_values(), [0.3, -0.2])
    with pytest.raises(Exception, match="expected 2 joint values"):
        sim.reset([0.1])
    with pytest.raises(Exception, match="expected 2 actuator inputs"):
        sim.step_frame(np.zeros(3))
    sim.close()
