"""``groundtruth.npz`` (schema ``obik.groundtruth/1``): the simulator's truth beside a recording."""

from __future__ import annotations

import pathlib

import numpy as np

from obik_vision.errors import InputError
from obik_vision.io.common import GROUNDTRUTH_SCHEMA, read_npz, write_npz
from obik_vision.sim.groundtruth import GroundTruth

_ARRAYS = (
    "times",
    "joint_values",
    "T_cam_from_body",
    "keypoint_body",
    "keypoints_cam",
    "keypoints_visible",
    "T_world_from_cam",
    "joint_axes_cam",
    "joint_anchors_cam",
)
_NAMES = ("joint_names", "joint_types", "body_names", "keypoint_names")


def write_groundtruth(path: pathlib.Path | str, gt: GroundTruth) -> None:
    arrays = {k: getattr(gt, k) for k in _ARRAYS}
    names = {k: np.array(getattr(gt, k), dtype=str) for k in _NAMES}
    write_npz(path, GROUNDTRUTH_SCHEMA, **arrays, **names)


def read_groundtruth(path: pathlib.Path | str) -> GroundTruth:
    """Read and check; every fault is one :class:`~obik_vision.errors.InputError` naming the file."""
    data = read_npz(path, GROUNDTRUTH_SCHEMA, _ARRAYS + _NAMES)
    try:
        names = {k: tuple(str(s) for s in data[k].reshape(-1)) for k in _NAMES}
        arrays = {k: data[k] for k in _ARRAYS}
        arrays["keypoints_visible"] = arrays["keypoints_visible"].astype(bool)
        return GroundTruth(**arrays, **names)
    except (InputError, ValueError, TypeError) as exc:
        raise InputError(f"{path}: {exc}") from exc
