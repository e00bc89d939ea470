"""Virtual encoders: joint values of an identified mechanism from a stream of RGB-D frames.

    from obik_vision.io.model import read_model
    from obik_vision.observe.stream import observe_stream
    from obik_vision.sources.open import open_source

    mechanism = read_model("runs/demo/identify/model.json")
    for f in observe_stream(mechanism, open_source("capture.bag")):
        print(f.time_s, f.observation.joint_values)  # rad or m; NaN where a joint is not seen

Each frame's keypoints are found by the image front end (:class:`ModelKeypoints`: the first
frame located with no history, then followed by KLT and matched by descriptor) and turned into
joint values by the :class:`Observer` (RANSAC per body, the chain fitted to every inlier, a
Kalman filter for velocities). A joint whose bodies are not found in a frame is reported
missing (NaN, ``observed`` False), never held at its last value; a body lost from view is
looked for again, and its joints come back when it is found.
"""

from __future__ import annotations

import time
from collections.abc import Iterable, Iterator
from dataclasses import dataclass

import numpy as np

from obik_vision.camera import RGBDFrame
from obik_vision.mechanism import Mechanism
from obik_vision.observe.following import ModelKeypoints
from obik_vision.observe.observer import Observation, Observer

# Keypoints followed from frame to frame by KLT and their patch alignment are good to about a
# pixel; at the observer's working depths (0.5-3 m) that is about 1 mm, the noise its RANSAC
# tolerance and filter are set for unless a calibration says otherwise.
IMAGE_SIGMA_M = 1e-3


@dataclass(frozen=True)
class ObservedFrame:
    """One frame's joint values and what produced them.

    Attributes
    ----------
    index : int, the source's frame index
    time_s : float, the source's time stamp, seconds
    points_cam : (N, 3) float64, the model's keypoints found in the frame, metres, camera frame;
        NaN where not found
    observation : Observation, joint values (rad or m), velocities, per-body inliers and residuals
    latency_s : float, wall time from the frame's arrival to its joint values (front end and observer)
    """

    index: int
    time_s: float
    points_cam: np.ndarray
    observation: Observation
    latency_s: float


def observe_stream(
    mechanism: Mechanism,
    frames: Iterable[RGBDFrame],
    *,
    sigma_m: float | None = None,
    rng: np.random.Generator | None = None,
) -> Iterator[ObservedFrame]:
    """Joint values of ``mechanism`` in each of ``frames`` (any :class:`FrameSource`), lazily.

    Parameters
    ----------
    mechanism : Mechanism, identified from images of the same camera size
    frames : iterable of RGBDFrame
    sigma_m : float, optional
        Keypoint noise per axis at run time, metres (default :data:`IMAGE_SIGMA_M`, or the
        model's own where that is larger).
    rng : numpy.random.Generator, optional
        RANSAC's samples (default seeded 0: a run is reproducible).

    Raises
    ------
    InputError
        When the frames are of another size than the model's camera.
    """
    sigma = max(IMAGE_SIGMA_M, mechanism.noise.sigma_m) if sigma_m is None else float(sigma_m)
    observer = Observer(mechanism, rng or np.random.default_rng(0), sigma_m=sigma)
    front: ModelKeypoints | None = None
    for frame in frames:
        start = time.perf_counter()
        if front is None:
            front = ModelKeypoints(mechanism, frame.intrinsics)
        points = front.step(frame)
        obs = observer.observe(points, frame.time_s)
        yield ObservedFrame(frame.index, frame.time_s, points, obs, time.perf_counter() - start)


@dataclass(frozen=True)
class ObservedJoints:
    """Joint values over a stream (``joints.npz``, schema ``obik.joints/1``, as obik-observe writes it).

    Attributes
    ----------
    frame_index : (T,) int64
    times : (T,) float64, seconds
    values : (T, J) float64, rad or m relative to the model's reference configuration; NaN unseen
    velocities : (T, J) float64, rad/s or m/s; NaN until a joint is seen twice
    observed : (T, J) bool
    body_points : (T, B) int64, inliers per body
    body_residual_m : (T, B) float64, RMS inlier residual per body; NaN where no pose
    latency_s : (T,) float64
    """

    frame_index: np.ndarray
    times: np.ndarray
    values: np.ndarray
    velocities: np.ndarray
    observed: np.ndarray
    body_points: np.ndarray
    body_residual_m: np.ndarray
    latency_s: np.ndarray

    @classmethod
    def collect(cls, frames: list[ObservedFrame], n_joints: int, n_bodies: int) -> ObservedJoints:
        def stack(get, shape, dtype):
            return np.array([get(f) for f in frames], dtype).reshape(len(frames), *shape)

        return cls(
            stack(lambda f: f.index, (), np.int64),
            stack(lambda f: f.time_s, (), float),
            stack(lambda f: f.observation.joint_values, (n_joints,), float),
            stack(lambda f: f.observation.joint_velocities, (n_joints,), float),
            stack(lambda f: f.observation.observed, (n_joints,), bool),
            stack(lambda f: f.observation.body_points, (n_bodies,), np.int64),
            stack(lambda f: f.observation.body_residual_m, (n_bodies,), float),
            stack(lambda f: f.latency_s, (), float),
        )
