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
from obik_vision.io.common import MAX_IMAGE_SIDE, TRACKS_SCHEMA, check_times, read_npz, write_npz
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
        **(
            {}
            if tracks.depth_cells is None
            else {
                "depth_cells": tracks.depth_cells.astype(np.float32),
                "depth_cell_px": np.array(int(tracks.depth_cell_px), np.int64),
            }
        ),
    )


def _real(data: dict[str, np.ndarray], key: str, dtype, kinds: str = "iuf") -> np.ndarray:
    """Array ``key`` as ``dtype``, refused unless its dtype is of ``kinds`` (numpy's kind codes:
    real numbers by default, never text or complex, which a cast would read or truncate)."""
    arr = data[key]
    if arr.dtype.kind not in kinds:
        what = "integers" if kinds == "iu" else "real numbers"
        raise InputError(f"{key} must hold {what}, got {arr.dtype}")
    with np.errstate(over="ignore"):  # a value beyond the type's range becomes inf, refused by the checks
        return arr.astype(dtype)


def read_tracks(path: pathlib.Path | str) -> Tracks:
    """Read and validate; every fault is one :class:`~obik_vision.errors.InputError` naming the file.

    Checked beyond the shapes :class:`~obik_vision.tracks.Tracks` checks: real-valued arrays of
    the documented types, ``meta`` a JSON object, ``image_size`` two positive integers, ``times``
    finite and strictly increasing (each frame later than the one before).
    """
    data = read_npz(path, TRACKS_SCHEMA, _KEYS)
    try:
        if data["meta"].shape != () or data["meta"].dtype.kind != "U":
            raise InputError(f"meta must be one JSON string, got an array {data['meta'].shape} of {data['meta'].dtype}")
        try:
            meta = json.loads(str(data["meta"]))
        except (ValueError, RecursionError) as exc:
            raise InputError(f"meta: not valid JSON ({exc})") from exc
        if not isinstance(meta, dict):
            raise InputError(f"meta must be a JSON object, got {type(meta).__name__}")
        size = data["image_size"]
        if size.shape != (2,) or size.dtype.kind not in "iu" or not ((size > 0) & (size <= MAX_IMAGE_SIDE)).all():
            got = size.tolist() if size.shape == (2,) else f"shape {size.shape}"
            raise InputError(f"image_size must be two positive integers (height, width), got {got}")
        h, w = (int(v) for v in size)
        intrinsics = CameraIntrinsics.from_K(_real(data, "intrinsics", np.float64), w, h)
        visible = data["visible"]
        if visible.dtype != bool:
            raise InputError(f"visible must be bool, got {visible.dtype}")
        times = _real(data, "times", np.float64)
        if times.ndim == 1:
            check_times("times", times)
        optional = {}  # (files written before these arrays existed lack them)
        if "view_descriptors" in data and "view_track" in data:
            optional = {
                "view_descriptors": data["view_descriptors"],
                "view_track": _real(data, "view_track", np.int64, "iu"),
            }
        if "depth_cells" in data and "depth_cell_px" in data:
            cell = data["depth_cell_px"]
            if cell.shape != () or cell.dtype.kind not in "iu":
                raise InputError(f"depth_cell_px must be one integer, got {cell.dtype} {cell.shape}")
            optional["depth_cells"] = _real(data, "depth_cells", np.float32)
            optional["depth_cell_px"] = int(cell)
        pixels = _real(data, "pixels", np.float32)
        if pixels.shape == (*visible.shape, 2) and not np.isfinite(pixels[visible]).all():
            raise InputError("pixels must be finite where visible")
        return Tracks(
            positions=_real(data, "positions", np.float64),
            visible=visible,
            pixels=pixels,
            times=times,
            descriptors=data["descriptors"],
            intrinsics=intrinsics,
            meta={k: v for k, v in meta.items() if k != "schema"},
            **optional,
        )
    except (InputError, ValueError, TypeError) as exc:
        raise InputError(f"{path}: {exc}") from exc
