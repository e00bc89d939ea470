"""The ``frames/`` recording folder (schema ``obik.frames/1``).

::

    frames/
      color/000000.png        8-bit RGB
      depth/000000.png        16-bit, depth_scale units per metre, 0 = no reading
      segmentation/000000.png optional, 16-bit body index + 1 per pixel, 0 = no body (simulated)
      intrinsic.json          Open3D PinholeCameraIntrinsic layout
      meta.json               schema, source, fps, frame_count, depth_scale, timestamps_s
      commands.npz            optional: actuator inputs of every frame (obik.commands/1)
      groundtruth.npz         simulated recordings only (obik.groundtruth/1), for evaluation
"""

from __future__ import annotations

import errno
import pathlib
from typing import Any

import cv2
import numpy as np

from obik_vision import __version__
from obik_vision.camera import CameraIntrinsics, IndexedSource, RGBDFrame
from obik_vision.errors import InputError
from obik_vision.io.common import (
    COMMANDS_SCHEMA,
    FRAMES_SCHEMA,
    check_schema,
    check_times,
    json_int,
    json_number,
    read_json,
    read_npz,
    write_json,
    write_npz,
)
from obik_vision.io.intrinsics import read_intrinsics, write_intrinsics

DEFAULT_DEPTH_SCALE = 5000.0  # units per metre: 0.2 mm steps, up to 13.1 m (TUM's convention)
_NAME = "{:06d}.png"


def _imwrite(path: pathlib.Path, image: np.ndarray) -> None:
    """``cv2.imwrite``, which says only False when it cannot write (a full disk, a folder gone)."""
    if not cv2.imwrite(str(path), image):
        raise OSError(errno.EIO, "could not write the image (is the disk full?)", str(path))


def _encode_depth(depth_m: np.ndarray, depth_scale: float) -> tuple[np.ndarray, int]:
    """(H, W) uint16 depth image and the number of readings beyond its range (stored as 0)."""
    scaled = np.rint(np.nan_to_num(depth_m, nan=0.0) * depth_scale)
    beyond = int((scaled > 65535).sum())
    scaled[(scaled > 65535) | (scaled < 0)] = 0
    return scaled.astype(np.uint16), beyond


class FramesWriter:
    """Writes a recording frame by frame into ``folder`` (use :func:`~obik_vision.io.common.staged_dir`)."""

    def __init__(
        self,
        folder: pathlib.Path,
        intrinsics: CameraIntrinsics,
        fps: float,
        source: dict[str, Any],
        depth_scale: float = DEFAULT_DEPTH_SCALE,
    ) -> None:
        self.folder = pathlib.Path(folder)
        self.intrinsics = intrinsics
        self.fps = float(fps)
        self.source = source
        self.depth_scale = float(depth_scale)
        self.times: list[float] = []
        self.depth_beyond_range = 0
        for sub in ("color", "depth"):
            (self.folder / sub).mkdir(parents=True, exist_ok=True)
        write_intrinsics(self.folder / "intrinsic.json", intrinsics)

    def write(self, frame: RGBDFrame, body_ids: np.ndarray | None = None) -> None:
        k = len(self.times)
        if frame.intrinsics != self.intrinsics:
            raise InputError(f"frame {frame.index}: intrinsics differ from the recording's")
        name = _NAME.format(k)
        self.depth_beyond_range += write_rgbd(
            self.folder / "color" / name, self.folder / "depth" / name, frame, self.depth_scale
        )
        if body_ids is not None:
            (self.folder / "segmentation").mkdir(exist_ok=True)
            _imwrite(self.folder / "segmentation" / name, (body_ids + 1).astype(np.uint16))
        self.times.append(float(frame.time_s))

    def finish(self, extra: dict[str, Any] | None = None) -> dict[str, Any]:
        """Write ``meta.json`` last: a folder without it is not a recording."""
        meta = {
            "schema": FRAMES_SCHEMA,
            "source": self.source,
            "fps": self.fps,
            "frame_count": len(self.times),
            "depth_scale": self.depth_scale,
            "timestamps_s": self.times,
            "obik_vision_version": __version__,
        }
        meta.update(extra or {})
        write_json(self.folder / "meta.json", meta)
        return meta


def write_commands(folder: pathlib.Path, actuator_names: tuple[str, ...], times_s: np.ndarray, inputs: np.ndarray):
    """``commands.npz``: the input applied to each actuator from each frame to the next."""
    write_npz(
        folder / "commands.npz",
        COMMANDS_SCHEMA,
        actuator_names=np.array(actuator_names, dtype=str),
        times=np.asarray(times_s, float),
        inputs=np.asarray(inputs, float),
    )


def read_commands(folder: pathlib.Path | str) -> tuple[tuple[str, ...], np.ndarray, np.ndarray]:
    """(actuator names, times (T,) s, inputs (T, A)) of a recording's ``commands.npz``."""
    data = read_npz(pathlib.Path(folder) / "commands.npz", COMMANDS_SCHEMA, ("actuator_names", "times", "inputs"))
    return tuple(str(s) for s in data["actuator_names"]), data["times"], data["inputs"]


def read_rgbd(
    color_path: pathlib.Path,
    depth_path: pathlib.Path,
    intrinsics: CameraIntrinsics,
    depth_scale: float = DEFAULT_DEPTH_SCALE,
    index: int = 0,
    time_s: float = 0.0,
    expected: str = "expected",
) -> RGBDFrame:
    """One colour image (8-bit) and its depth image (16-bit, ``depth_scale`` units per metre,
    0 = no reading) as a frame, checked against the size of ``intrinsics``."""
    h, w = intrinsics.image_size
    color_path, depth_path = pathlib.Path(color_path), pathlib.Path(depth_path)
    bgr = cv2.imread(str(color_path), cv2.IMREAD_COLOR)
    if bgr is None:
        raise InputError(f"{color_path}: missing or not a readable image")
    depth = cv2.imread(str(depth_path), cv2.IMREAD_UNCHANGED)
    if depth is None:
        raise InputError(f"{depth_path}: missing or not a readable image")
    if bgr.shape[:2] != (h, w):
        raise InputError(f"{color_path}: image is {bgr.shape[1]}x{bgr.shape[0]}, {expected} {w}x{h}")
    if depth.shape != (h, w) or depth.dtype != np.uint16:
        raise InputError(
            f"{depth_path}: expected a {w}x{h} 16-bit single-channel depth image (shape {(h, w)}), "
            f"got shape {depth.shape} of {depth.dtype}"
        )
    depth_m = depth.astype(np.float32) / np.float32(depth_scale)
    depth_m[depth == 0] = np.nan
    return RGBDFrame(index, time_s, cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB), depth_m, intrinsics)


def write_rgbd(
    color_path: pathlib.Path, depth_path: pathlib.Path, frame: RGBDFrame, depth_scale: float = DEFAULT_DEPTH_SCALE
) -> int:
    """A frame as a colour PNG and a 16-bit depth PNG (``depth_scale`` units per metre); returns
    the number of depth readings beyond the PNG's range (stored as 0, no reading)."""
    _imwrite(color_path, cv2.cvtColor(frame.rgb, cv2.COLOR_RGB2BGR))
    depth, beyond = _encode_depth(frame.depth_m, depth_scale)
    _imwrite(depth_path, depth)
    return beyond


class FramesFolder(IndexedSource):
    """A recorded ``frames/`` folder as a :class:`~obik_vision.camera.FrameSource`.

    Opening checks the folder's layout, schema, intrinsics and frame count; each frame's images
    are checked for size and type as they are read.
    """

    def __init__(self, folder: pathlib.Path | str) -> None:
        self.folder = pathlib.Path(folder)
        if not self.folder.is_dir():
            raise InputError(f"{self.folder}: no such folder (record one with obik-record)")
        meta_path = self.folder / "meta.json"
        if not meta_path.is_file():
            raise InputError(f"{meta_path}: not found: {self.folder} is not a recording (record with obik-record)")
        self.meta = read_json(meta_path)
        check_schema(meta_path, self.meta.get("schema"), FRAMES_SCHEMA)
        self._intrinsics = read_intrinsics(
            self.folder / "intrinsic.json",
            hint=f" in {self.folder}: record with obik-record or copy the camera's intrinsics there",
        )
        missing = [k for k in ("fps", "frame_count", "depth_scale", "timestamps_s") if k not in self.meta]
        if missing:
            raise InputError(f"{meta_path}: missing {', '.join(missing)}")
        self.fps = json_number(f"{meta_path}: fps", self.meta["fps"], 0.0, above=True)
        self.depth_scale = json_number(f"{meta_path}: depth_scale", self.meta["depth_scale"], 0.0, above=True)
        self.frame_count = json_int(f"{meta_path}: frame_count", self.meta["frame_count"], 1)
        stamps = self.meta["timestamps_s"]
        if not isinstance(stamps, list):
            raise InputError(f"{meta_path}: timestamps_s: expected a list of seconds, got {stamps!r:.40}")
        self.times = np.array([json_number(f"{meta_path}: timestamps_s", t) for t in stamps], float)
        if self.times.shape != (self.frame_count,):
            raise InputError(f"{meta_path}: {len(self.times)} timestamps for {self.frame_count} frames")
        check_times(f"{meta_path}: timestamps_s", self.times)
        for sub in ("color", "depth"):
            found = sorted((self.folder / sub).glob("*.png"))
            if len(found) != self.frame_count:
                raise InputError(
                    f"{self.folder / sub}: {len(found)} images, but meta.json says {self.frame_count} frames"
                )

    def _read(self, k: int) -> RGBDFrame:
        """Frame ``k`` (0-based)."""
        name = _NAME.format(k)
        return read_rgbd(
            self.folder / "color" / name,
            self.folder / "depth" / name,
            self._intrinsics,
            self.depth_scale,
            k,
            float(self.times[k]),
            "intrinsic.json says",
        )

    def read_segmentation(self, k: int) -> np.ndarray:
        """(H, W) int32 body index per pixel of frame ``k``, -1 where no body."""
        path = self.folder / "segmentation" / _NAME.format(k)
        seg = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        if seg is None:
            raise InputError(f"{path}: missing (record with obik-record --segmentation)")
        return seg.astype(np.int32) - 1
