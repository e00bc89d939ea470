"""``tracks.npz`` (schema ``obik.tracks/1``).

Arrays: ``positions`` (N, T, 3) float64 metres, camera frame, NaN where missing; ``visible``
(N, T) bool; ``pixels`` (N, T, 2) float32 (u, v), NaN where missing; ``times`` (T,) seconds;
``descriptors`` (N, 32) uint8 ORB; ``intrinsics`` (3, 3); ``image_size`` (height, width);
``meta`` a JSON string (schema, source, settings); optional ``view_descriptors`` (V, 32) uint8
and ``view_track`` (V,) int64: more descriptors of the tracks, taken along their lives.
"""

from __future__ import annotations

import json
import pathlib

import numpy as np

from obik_vision.camera import CameraIntrinsics
from obik_vision.errors import InputError
from obik_vision.io.common import TRACKS_SCHEMA, read_npz, write_npz
from obik_vision.tracks import Tracks

_KEYS = ("positions", "visible", "pixels", "times", "descriptors", "intrinsics", "image_size", "meta")


def write_tracks(path: pathlib.Path | str, tracks: Tracks) -> None:
    meta = {"schema": TRACKS_SCHEMA, **tracks.meta}
    write_npz(
        path,
        TRACKS_SCHEMA,
        positions=tracks.positions.astype(np.float64),
        visible=tracks.visible,
        pixels=tracks.pixels.astype(np.float32),
        times=tracks.times.astype(np.float64),
        descriptors=tracks.descriptors,
        intrinsics=tracks.intrinsics.K,
        image_size=np.array(tracks.intrinsics.image_size, np.int64),
        meta=np.array(json.dumps(meta)),
        view_descriptors=tracks.view_descriptors,
        view_track=tracks.view_track.astype(np.int64),
    )


def read_tracks(path: pathlib.Path | str) -> Tracks:
    """Read and validate; every fault is one :class:`~obik_vision.errors.InputError` naming the file."""
    data = read_npz(path, TRACKS_SCHEMA, _KEYS)
    try:
        meta = json.loads(str(data["meta"]))
        h, w = (int(v) for v in data["image_size"].reshape(-1))
        intrinsics = CameraIntrinsics.from_K(data["intrinsics"], w, h)
        visible = data["visible"]
        if visible.dtype != bool:
            raise InputError(f"visible must be bool, got {visible.dtype}")
        return Tracks(
            positions=data["positions"].astype(np.float64),
            visible=visible,
            pixels=data["pixels"].astype(np.float32),
            times=data["times"].astype(np.float64),
            descriptors=data["descriptors"],
            intrinsics=intrinsics,
            meta={k: v for k, v in meta.items() if k != "schema"},
            **(
                {"view_descriptors": data["view_descriptors"], "view_track": data["view_track"].astype(np.int64)}
                if "view_descriptors" in data and "view_track" in data
                else {}
            ),
        )
    except (InputError, ValueError, json.JSONDecodeError) as exc:
        raise InputError(f"{path}: {exc}") from exc
