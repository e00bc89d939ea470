"""Simulator ground truth of a recording, and tracks made from it (the paper's own setting).

Ground truth is written beside a recording and read by evaluation code only, never by a stage.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from obik_vision.camera import CameraIntrinsics
from obik_vision.checks import check_array
from obik_vision.errors import InputError
from obik_vision.tracks import DESCRIPTOR_BYTES, Tracks


@dataclass(frozen=True)
class GroundTruth:
    """What the simulator knows of a recording of T frames.

    Attributes
    ----------
    times : (T,) float64, seconds
    joint_names : tuple of str, (J,)
    joint_types : tuple of str, (J,): ``"revolute"`` or ``"prismatic"``
    joint_values : (T, J) float64
        Joint positions, radians or metres (the simulator's own zero).
    body_names : tuple of str, (B,); index 0 is MuJoCo's world body
    T_cam_from_body : (T, B, 4, 4) float64
        Body poses in the camera frame, metres.
    keypoint_names : tuple of str, (N,)
    keypoint_body : (N,) int64, index into ``body_names``
    keypoints_cam : (N, T, 3) float64
        True keypoint positions in the camera frame, metres (also where hidden).
    keypoints_visible : (N, T) bool
        In the image and unoccluded, from the depth buffer.
    T_world_from_cam : (4, 4) float64
        The stationary camera's pose in the simulator's world.
    joint_axes_cam : (T, J, 3) float64
        Each joint's unit axis (rotation axis or sliding direction) in the camera frame.
    joint_anchors_cam : (T, J, 3) float64
        A point on each joint's axis in the camera frame, metres.
    """

    times: np.ndarray
    joint_names: tuple[str, ...]
    joint_types: tuple[str, ...]
    joint_values: np.ndarray
    body_names: tuple[str, ...]
    T_cam_from_body: np.ndarray
    keypoint_names: tuple[str, ...]
    keypoint_body: np.ndarray
    keypoints_cam: np.ndarray
    keypoints_visible: np.ndarray
    T_world_from_cam: np.ndarray
    joint_axes_cam: np.ndarray
    joint_anchors_cam: np.ndarray

    def __post_init__(self) -> None:
        t = check_array("groundtruth: times", self.times, (None,)).shape[0]
        j, b, n = len(self.joint_names), len(self.body_names), len(self.keypoint_names)
        if len(self.joint_types) != j:
            raise InputError(f"groundtruth: {j} joint names but {len(self.joint_types)} joint types")
        check_array("groundtruth: joint_values", self.joint_values, (t, j))
        check_array("groundtruth: T_cam_from_body", self.T_cam_from_body, (t, b, 4, 4))
        check_array("groundtruth: keypoint_body", self.keypoint_body, (n,))
        check_array("groundtruth: keypoints_cam", self.keypoints_cam, (n, t, 3))
        check_array("groundtruth: keypoints_visible", self.keypoints_visible, (n, t))
        check_array("groundtruth: T_world_from_cam", self.T_world_from_cam, (4, 4))
        check_array("groundtruth: joint_axes_cam", self.joint_axes_cam, (t, j, 3))
        check_array("groundtruth: joint_anchors_cam", self.joint_anchors_cam, (t, j, 3))

    @classmethod
    def from_samples(
        cls,
        samples: Sequence,
        times: Sequence[float],
        scene,
        T_world_from_cam: np.ndarray,
    ) -> GroundTruth:
        """Stack per-frame :class:`~obik_vision.sim.simulator.TruthSample` of ``scene``."""
        return cls(
            times=np.asarray(times, float),
            joint_names=tuple(jt.name for jt in scene.joints),
            joint_types=tuple(jt.type for jt in scene.joints),
            joint_values=np.stack([s.joint_values for s in samples]).reshape(len(samples), len(scene.joints)),
            body_names=tuple(scene.body_names),
            T_cam_from_body=np.stack([s.T_cam_from_body for s in samples]),
            keypoint_names=tuple(scene.keypoint_names),
            keypoint_body=np.asarray(scene.keypoint_body, np.int64),
            keypoints_cam=np.stack([s.keypoints_cam for s in samples], axis=1),
            keypoints_visible=np.stack([s.keypoints_visible for s in samples], axis=1),
            T_world_from_cam=np.asarray(T_world_from_cam, float),
            joint_axes_cam=np.stack([s.joint_axes_cam for s in samples]).reshape(len(samples), -1, 3),
            joint_anchors_cam=np.stack([s.joint_anchors_cam for s in samples]).reshape(len(samples), -1, 3),
        )


def groundtruth_tracks(
    gt: GroundTruth,
    intrinsics: CameraIntrinsics,
    sigma_m: float,
    rng: np.random.Generator,
    descriptors: np.ndarray | None = None,
    meta: dict | None = None,
) -> Tracks:
    """Tracks of the ground-truth keypoints with Gaussian noise, as in the paper's experiments.

    Parameters
    ----------
    gt : GroundTruth
    intrinsics : CameraIntrinsics
        To project the noisy positions to pixels (so pixels and positions agree).
    sigma_m : float
        Standard deviation of the noise per axis, metres (0 for none).
    rng : numpy.random.Generator
    descriptors : (N, 32) uint8, optional
        ORB descriptors of the keypoints; zeros where not given.
    meta : dict, optional
        Extra entries for the tracks' ``meta``.
    """
    if not (sigma_m >= 0 and np.isfinite(sigma_m)):
        raise InputError(f"noise sigma must be a non-negative number of metres, got {sigma_m}")
    visible = gt.keypoints_visible.copy()
    noise = rng.normal(0.0, sigma_m, gt.keypoints_cam.shape) if sigma_m > 0 else 0.0
    positions = np.where(visible[..., None], gt.keypoints_cam + noise, np.nan)
    pixels = intrinsics.project(positions).astype(np.float32)
    n = len(gt.keypoint_names)
    desc = np.zeros((n, DESCRIPTOR_BYTES), np.uint8) if descriptors is None else descriptors
    info = {"source": "groundtruth", "noise_sigma_m": float(sigma_m), "keypoint_names": list(gt.keypoint_names)}
    info.update(meta or {})
    return Tracks(positions, visible, pixels, gt.times.copy(), desc, intrinsics, info)


def simulate_groundtruth(sim, policy, n_frames: int) -> GroundTruth:
    """Run ``policy`` on ``sim`` and collect the ground truth only (depth is rendered for the
    keypoints' visibility, colour is not): the paper's setting, at a fraction of a recording's cost."""
    sim.reset()
    samples, times = [], []
    for k in range(n_frames):
        depth = sim.render_depth()
        samples.append(sim.truth(depth))
        times.append(k / sim.fps)
        sim.step_frame(np.asarray(policy(k, k / sim.fps), float))
    return GroundTruth.from_samples(samples, times, sim.scene, sim.T_world_from_cam())


def with_wrong_matches(
    positions: np.ndarray, keypoint_body: np.ndarray, fraction: float, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """Replace ``fraction`` of the seen keypoints in every frame by wrong matches, as a matcher
    that confuses keypoints would: half of them take the position of a point of another body
    seen in that frame, half a random position within the box of that frame's seen points.

    Parameters
    ----------
    positions : (N, T, 3) float64, metres, NaN where not seen
    keypoint_body : (N,) int, body of each keypoint
    fraction : float in [0, 1]
    rng : numpy.random.Generator

    Returns
    -------
    positions : (N, T, 3) float64, a new array with the wrong matches in
    wrong : (N, T) bool, which entries were replaced
    """
    out = np.array(positions, float, copy=True)
    wrong = np.zeros(out.shape[:2], bool)
    for k in range(out.shape[1]):
        seen = np.flatnonzero(np.isfinite(out[:, k]).all(axis=1))
        if len(seen) == 0:
            continue
        pick = rng.choice(seen, int(round(fraction * len(seen))), replace=False)
        lo, hi = positions[seen, k].min(axis=0), positions[seen, k].max(axis=0)
        for m, i in enumerate(pick):
            others = seen[keypoint_body[seen] != keypoint_body[i]]
            if m % 2 == 0 and len(others):
                out[i, k] = positions[rng.choice(others), k]
            else:
                out[i, k] = rng.uniform(lo, hi)
        wrong[pick, k] = True
    return out, wrong
