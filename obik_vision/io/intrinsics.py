"""``intrinsic.json`` in Open3D's PinholeCameraIntrinsic layout.

``{"width": W, "height": H, "intrinsic_matrix": [fx, 0, 0, 0, fy, 0, cx, cy, 1]}`` (the 3x3
matrix in column-major order), readable by ``open3d.io.read_pinhole_camera_intrinsic``.
"""

from __future__ import annotations

import pathlib

import numpy as np

from obik_vision.camera import CameraIntrinsics
from obik_vision.errors import InputError
from obik_vision.io.common import MAX_IMAGE_SIDE, json_int, read_json, write_json


def write_intrinsics(path: pathlib.Path, intrinsics: CameraIntrinsics) -> None:
    K = intrinsics.K
    write_json(
        path,
        {"width": intrinsics.width, "height": intrinsics.height, "intrinsic_matrix": K.T.reshape(-1).tolist()},
    )


def read_intrinsics(path: pathlib.Path, hint: str = "") -> CameraIntrinsics:
    """Read Open3D-layout intrinsics; ``hint`` is appended to the not-found message."""
    if not path.is_file():
        raise InputError(f"{path}: not found{hint}")
    doc = read_json(path)
    try:
        K = np.asarray(doc["intrinsic_matrix"], float).reshape(3, 3).T
        width, height = doc["width"], doc["height"]
    except (KeyError, TypeError, ValueError, OverflowError) as exc:
        raise InputError(
            f"{path}: not in Open3D's intrinsic layout (width, height, 9-element intrinsic_matrix): {exc}"
        ) from exc
    width = json_int(f"{path}: width", width, 1, MAX_IMAGE_SIDE)
    height = json_int(f"{path}: height", height, 1, MAX_IMAGE_SIDE)
    try:
        return CameraIntrinsics.from_K(K, width, height)
    except InputError as exc:
        raise InputError(f"{path}: {exc}") from exc
