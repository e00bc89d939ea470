"""Synthetic articulated mechanisms in numpy: seeded worlds with known answers, no rendering.

For tests with exact answers (clustering, an axis and pivot, a prismatic direction, a tree)
and for benchmarks at sizes no renderer reaches (N = 1000 keypoints over T = 1000 frames).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from obik_vision.camera import CameraIntrinsics
from obik_vision.kinematics import rotation_about
from obik_vision.tracks import DESCRIPTOR_BYTES, Tracks

DEFAULT_INTRINSICS = CameraIntrinsics(640, 480, 600.0, 600.0, 319.5, 239.5)


@dataclass(frozen=True)
class SyntheticJoint:
    """A joint of the synthetic mechanism, in the camera frame at the zero configuration.

    Attributes
    ----------
    parent : int
        Parent body (0 is the static base).
    type : str
        "revolute" or "prismatic".
    axis : (3,) unit vector
    pivot : (3,) point on a revolute axis, metres (ignored for prismatic)
    """

    parent: int
    type: str
    axis: np.ndarray
    pivot: np.ndarray


@dataclass(frozen=True)
class SyntheticWorld:
    """Tracks of a synthetic mechanism and the truth behind them.

    Attributes
    ----------
    tracks : Tracks
    body : (N,) int64, true body of each point (0 = static base, j + 1 = child of joint j)
    joints : tuple of SyntheticJoint
    values : (T, J) float64, true joint values (rad or m); zero at frame 0
    points_ref : (N, 3) float64, true positions at the zero configuration
    """

    tracks: Tracks
    body: np.ndarray
    joints: tuple[SyntheticJoint, ...]
    values: np.ndarray
    points_ref: np.ndarray


def synthetic_world(
    joints: tuple[SyntheticJoint, ...],
    points_per_body: int | list[int],
    n_frames: int,
    rng: np.random.Generator,
    sigma_m: float = 0.0,
    missing: float = 0.0,
    body_size_m: float = 0.15,
    amplitude: tuple[float, float] = (1.2, 0.15),
    centre_m: tuple[float, float, float] = (0.0, 0.0, 1.5),
) -> SyntheticWorld:
    """A mechanism of ``len(joints) + 1`` bodies, its points moving under smooth joint motion.

    Body b's points are scattered in a box of half-size ``body_size_m`` beside its joint's
    pivot, off the axis (the base's around ``centre_m``); revolute joints swing by up to ``amplitude[0]`` rad and
    prismatic joints slide by up to ``amplitude[1]`` m, with a random multisine per joint.
    ``missing`` is the fraction of entries hidden at random; ``sigma_m`` the noise per axis.
    """
    n_bodies = len(joints) + 1
    counts = [points_per_body] * n_bodies if isinstance(points_per_body, int) else list(points_per_body)
    centre = np.asarray(centre_m, float)
    # Each link's points sit in a box beside its joint, not around it (as on a real link, whose
    # joint is at one end): points on a joint's axis are rigid to both bodies it joins.
    anchors = [centre]
    for k, j in enumerate(joints):
        side = np.cross(j.axis, [0.0, 0.0, 1.0] if abs(j.axis[2]) < 0.9 else [1.0, 0.0, 0.0])
        side /= np.linalg.norm(side)
        base = j.pivot if j.type == "revolute" else anchors[j.parent]
        anchors.append(base + (1.5 * body_size_m) * side + 0.05 * (k + 1) * j.axis)
    body = np.concatenate([np.full(c, b) for b, c in enumerate(counts)]).astype(np.int64)
    pts = np.concatenate(
        [anchors[b] + rng.uniform(-body_size_m, body_size_m, (c, 3)) * [1.0, 1.0, 0.4] for b, c in enumerate(counts)]
    )
    t = np.linspace(0.0, 1.0, n_frames)
    values = np.zeros((n_frames, len(joints)))
    for k, j in enumerate(joints):
        amp = amplitude[0] if j.type == "revolute" else amplitude[1]
        f = rng.choice(np.arange(1, 6), 3, replace=False)
        ph = rng.uniform(0, 2 * np.pi, 3)
        w = np.sin(2 * np.pi * f[:, None] * t + ph[:, None]) - np.sin(ph)[:, None]
        values[:, k] = amp * (w.sum(axis=0) / 3)
    # forward kinematics: motion of every body from the zero configuration, parents first
    motion = np.tile(np.eye(4), (n_frames, n_bodies, 1, 1))
    for k, j in enumerate(joints):
        for f_ in range(n_frames):
            J = np.eye(4)
            if j.type == "revolute":
                R = rotation_about(j.axis, values[f_, k])
                J[:3, :3], J[:3, 3] = R, j.pivot - R @ j.pivot
            else:
                J[:3, 3] = values[f_, k] * j.axis
            motion[f_, k + 1] = motion[f_, j.parent] @ J
    M = motion[:, body]  # (T, N, 4, 4)
    pos = np.einsum("tnij,nj->nti", M[..., :3, :3], pts) + M[..., :3, 3].transpose(1, 0, 2)
    pos = pos + rng.normal(0.0, sigma_m, pos.shape) if sigma_m > 0 else pos
    visible = rng.random(pos.shape[:2]) >= missing
    pos[~visible] = np.nan
    pixels = DEFAULT_INTRINSICS.project(pos).astype(np.float32)
    desc = rng.integers(0, 256, (len(pts), DESCRIPTOR_BYTES), dtype=np.uint8)
    tracks = Tracks(pos, visible, pixels, t * (n_frames - 1) / 30.0, desc, DEFAULT_INTRINSICS, {"source": "synthetic"})
    return SyntheticWorld(tracks, body, tuple(joints), values, pts)


def tracklets_of(
    world: SyntheticWorld, rng: np.random.Generator, lengths: tuple[int, int] = (20, 200), gap: int = 10
) -> tuple[Tracks, np.ndarray]:
    """``world``'s keypoints cut into tracklets, as an image tracker loses and finds again its
    tracks: each keypoint's frames in runs of ``lengths`` frames (uniform, inclusive), each run
    a new track, up to ``gap`` frames apart (uniform). Returns the tracks and each one's
    keypoint (M,) int64."""
    src = world.tracks
    n, t = src.visible.shape
    runs = []
    for k in range(n):
        f = int(rng.integers(0, gap + 1))
        while f < t:
            length = int(rng.integers(lengths[0], lengths[1] + 1))
            runs.append((k, f, min(t, f + length)))
            f += length + int(rng.integers(0, gap + 1))
    pos = np.full((len(runs), t, 3), np.nan)
    pixels = np.full((len(runs), t, 2), np.nan, np.float32)
    visible = np.zeros((len(runs), t), bool)
    for i, (k, a, b) in enumerate(runs):
        visible[i, a:b] = src.visible[k, a:b]
        pos[i, a:b] = np.where(visible[i, a:b, None], src.positions[k, a:b], np.nan)
        pixels[i, a:b] = np.where(visible[i, a:b, None], src.pixels[k, a:b], np.nan)
    keypoint = np.array([r[0] for r in runs], np.int64)
    desc = rng.integers(0, 256, (len(runs), DESCRIPTOR_BYTES), dtype=np.uint8)
    tracks = Tracks(pos, visible, pixels, src.times, desc, src.intrinsics, {"source": "synthetic tracklets"})
    return tracks, keypoint
