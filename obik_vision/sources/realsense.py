"""Intel RealSense cameras: recorded ``.bag`` files and live devices.

A recording is read directly: a RealSense ``.bag`` is a ROS bag (:mod:`obik_vision.sources.rosbag`)
holding each stream as the camera took it, with its intrinsics and the transform between the
streams, read with ``rosbags``, and depth is aligned to colour here as librealsense does it
(:mod:`obik_vision.sources.align`, bit for bit with the librealsense in Open3D). Reading it
ourselves rather than through Open3D's ``RSBagReader`` makes a pass deterministic and as fast as
the disk: that reader plays the file in real time and drops frames whenever its thread falls
behind, without saying which; it also names no fault of a file it cannot open, and hides the
frames' times.

A live camera goes through librealsense as Open3D ships it (``open3d.t.io.RealSenseSensor``),
which aligns depth to colour (``rs2::align``), so a frame's depth is registered to its colour image
and shares the colour stream's intrinsics. Open3D's console messages are silenced around its
calls: the errors raised here say what went wrong.
"""

from __future__ import annotations

import contextlib
import logging
import math
import pathlib
import re
from collections.abc import Iterator
from dataclasses import dataclass
from functools import cache
from typing import TYPE_CHECKING, Any

import numpy as np

from obik_vision.camera import CameraIntrinsics, RGBDFrame
from obik_vision.errors import InputError
from obik_vision.sources import rosbag
from obik_vision.sources.align import DepthToColour, StreamCamera
from obik_vision.sources.common import (
    FrameGap,
    associate,
    depth_to_metres,
    find_gaps,
    log_gaps,
    register_depth,
    relative_times,
)

if TYPE_CHECKING:
    import open3d as o3d

log = logging.getLogger(__name__)


@cache
def _open3d():
    """Open3D, loaded where a live camera is opened: only that needs it here, and it costs every
    command seconds to load and to unload at exit (6 of obik-record's 11 s of imports on a
    loaded machine; its exit took 4 s more, 60 s or more on a machine ten jobs deep)."""
    import open3d

    return open3d


# RealSense bag topics (librealsense's rosbag format 3): /device_<d>/sensor_<s>/<Stream>_<n>/image/data
_COLOUR_TOPIC = re.compile(r"^/device_\d+/sensor_\d+/Color_\d+/image/data$")
_DEPTH_TOPIC = re.compile(r"^/device_\d+/sensor_\d+/Depth_\d+/image/data$")
_STREAM_OF_TOPIC = re.compile(r"^/device_\d+/sensor_\d+/([A-Za-z]+_\d+)/image/data$")

# Colour formats Open3D reads, and the channels that make RGB out of each (a boundary conversion).
_COLOUR_CHANNELS = {"RGB8": [0, 1, 2], "BGR8": [2, 1, 0], "RGBA8": [0, 1, 2], "BGRA8": [2, 1, 0]}

_ANSI = re.compile(r"\x1b\[[0-9;]*m")
_O3D_PREFIX = re.compile(r"^\[Open3D (Error|WARNING)\] (\(.*?\) )?(\S+:\d+: )?")


@contextlib.contextmanager
def _quiet() -> Iterator[None]:
    """Open3D's console output off ("File opened", "EOF reached", its warnings): we raise our own errors."""
    utility = _open3d().utility
    with utility.VerbosityContextManager(utility.VerbosityLevel.Error):
        yield


def _o3d_message(exc: BaseException) -> str:
    """Open3D's error text without colour codes, C++ signature and source location."""
    text = _ANSI.sub("", str(exc)).strip()
    return _O3D_PREFIX.sub("", text).strip().replace("\n", " ")


@dataclass(frozen=True)
class StreamInfo:
    """What Open3D reports about a RealSense colour + depth stream.

    Attributes
    ----------
    intrinsics : CameraIntrinsics
        Of the colour stream (depth is aligned to it).
    depth_units_per_m : float
        Raw depth units per metre (1000 for the usual 1 mm Z16).
    fps : float
        Frame rate shared by colour and depth, Hz.
    colour_format : str
        ``RGB8``, ``BGR8``, ``RGBA8`` or ``BGRA8``.
    device_name, serial : str
        Of the camera that recorded or streams.
    """

    intrinsics: CameraIntrinsics
    depth_units_per_m: float
    fps: float
    colour_format: str
    device_name: str
    serial: str


def _check_stream(what: str, width: int, height: int, colour_format: str, units_per_m: float, fps: float) -> None:
    """The stream facts both a live camera and a recording must give (one error naming the fault)."""
    if not (0 < width < 100_000 and 0 < height < 100_000):
        raise InputError(f"{what}: a colour image of {width}x{height} (not a usable stream)")
    if colour_format not in _COLOUR_CHANNELS:
        raise InputError(
            f"{what}: colour stream format {colour_format!r} is not supported "
            f"(need one of {', '.join(_COLOUR_CHANNELS)})"
        )
    if not (math.isfinite(units_per_m) and units_per_m > 0 and math.isfinite(fps) and fps > 0):
        raise InputError(f"{what}: implausible stream metadata (depth scale {units_per_m} units/m, {fps} fps)")


def _to_rgb(colour: np.ndarray, colour_format: str) -> np.ndarray:
    """RealSense colour formats to RGB (and an alpha channel dropped), once, here."""
    return np.ascontiguousarray(colour[..., _COLOUR_CHANNELS[colour_format]])


def _stream_info(metadata: o3d.t.io.RGBDVideoMetadata, what: str) -> StreamInfo:
    """Check Open3D's metadata and convert it; ``what`` names the file or device in messages."""
    width, height, fps, scale = metadata.width, metadata.height, metadata.fps, metadata.depth_scale
    _check_stream(what, width, height, metadata.color_format, scale, fps)
    if metadata.depth_format != "Z16":
        raise InputError(f"{what}: depth stream format {metadata.depth_format!r} is not supported (need Z16)")
    K = np.asarray(metadata.intrinsics.intrinsic_matrix, dtype=np.float64)
    intrinsics = CameraIntrinsics.from_K(K, width, height)
    return StreamInfo(
        intrinsics, float(scale), float(fps), metadata.color_format, metadata.device_name, metadata.serial_number
    )


def _to_frame_arrays(rgbd: o3d.t.geometry.RGBDImage, info: StreamInfo, what: str) -> tuple[np.ndarray, np.ndarray]:
    """Open3D's aligned RGBD image as ((H, W, 3) uint8 RGB, (H, W) float32 depth in metres, NaN = none)."""
    colour = rgbd.color.as_tensor().numpy()
    raw = rgbd.depth.as_tensor().numpy()
    h, w = info.intrinsics.image_size
    if colour.ndim != 3 or colour.shape[:2] != (h, w) or colour.dtype != np.uint8:
        raise InputError(f"{what}: colour frame of shape {colour.shape} ({colour.dtype}), expected ({h}, {w}, 3) uint8")
    rgb = _to_rgb(colour, info.colour_format)
    raw = raw.reshape(raw.shape[:2]) if raw.ndim == 3 and raw.shape[2] == 1 else raw
    if raw.ndim != 2 or raw.dtype != np.uint16:
        raise InputError(f"{what}: depth frame of shape {raw.shape} ({raw.dtype}), expected 16-bit single-channel")
    # librealsense aligned depth to colour, so a size mismatch can only be a resolution change.
    raw = register_depth(raw, (h, w), aligned=True, what=what)
    # Z16 units to metres with the device's own depth scale (e.g. 999.9999 units/m), 0 = no reading.
    return rgb, depth_to_metres(raw, info.depth_units_per_m)


def _bag_streams(path: pathlib.Path, topics: tuple[str, ...]) -> tuple[str, str]:
    """The first colour and depth image topics of a RealSense bag, or an error naming what is there."""
    colour = [t for t in topics if _COLOUR_TOPIC.match(t)]
    depth = [t for t in topics if _DEPTH_TOPIC.match(t)]
    if colour and depth:
        return colour[0], depth[0]
    streams = sorted({m.group(1) for t in topics if (m := _STREAM_OF_TOPIC.match(t))})
    found = ", ".join(streams) if streams else "no image streams"
    missing = " and ".join(name for name, have in (("colour", colour), ("depth", depth)) if not have)
    raise InputError(f"{path}: the recording has no {missing} stream (it has: {found}); record colour and depth")


def _stream_prefix(topic: str) -> str:
    """``/device_0/sensor_1/Color_0`` of ``/device_0/sensor_1/Color_0/image/data``."""
    return topic[: -len("/image/data")]


def _sensor_prefix(topic: str) -> str:
    """``/device_0/sensor_1`` of ``/device_0/sensor_1/Color_0/image/data``."""
    return _stream_prefix(topic).rsplit("/", 1)[0]


@dataclass(frozen=True)
class _BagStreams:
    """What a RealSense bag records about its colour and depth streams."""

    info: StreamInfo
    align: DepthToColour


def _first(bag: rosbag.Bag, topic: str, what: str) -> Any:
    """The first message of ``topic``, deserialised, or an error saying what the recording lacks."""
    if bag.count(topic) == 0:
        raise InputError(f"{bag.path}: the recording has no {what} (topic {topic})")
    return bag.message(topic)


def _extrinsics(bag: rosbag.Bag, stream: str, what: str) -> np.ndarray:
    """The stream's transform to the recording's reference stream (its first ``tf/<group>`` topic)."""
    topics = sorted(t for t in bag.index.topics if t.startswith(f"{stream}/tf/") and bag.count(t))
    if not topics:
        raise InputError(f"{bag.path}: the recording has no {what} extrinsics (topic {stream}/tf/0)")
    return rosbag.transform(bag.message(topics[0]), f"{bag.path}: {topics[0]}")


def _camera(info: rosbag.CameraInfo) -> StreamCamera:
    coeffs = np.zeros(5)
    coeffs[: min(5, info.coeffs.size)] = info.coeffs[:5]
    return StreamCamera(info.width, info.height, info.K, info.model, coeffs)


def _bag_metadata(bag: rosbag.Bag, colour_topic: str, depth_topic: str) -> _BagStreams:
    """Intrinsics, rates, depth units, device and the depth-to-colour transform, from the bag's messages."""
    path = bag.path
    colour, depth = _stream_prefix(colour_topic), _stream_prefix(depth_topic)
    c_info = rosbag.camera_info(_first(bag, f"{colour}/info/camera_info", "colour intrinsics"), f"{path}: colour")
    d_info = rosbag.camera_info(_first(bag, f"{depth}/info/camera_info", "depth intrinsics"), f"{path}: depth")
    c_fps, c_encoding = rosbag.stream_info(_first(bag, f"{colour}/info", "colour stream description"), str(path))
    d_fps, d_encoding = rosbag.stream_info(_first(bag, f"{depth}/info", "depth stream description"), str(path))
    units_topic = f"{_sensor_prefix(depth_topic)}/option/Depth Units/value"
    metres_per_unit = rosbag.float32(_first(bag, units_topic, "depth units"), f"{path}: depth units")
    colour_format = c_encoding.upper()  # rosbag encodings (rgb8, ...) as Open3D names them (RGB8, ...)
    units_per_m = 1.0 / metres_per_unit if metres_per_unit > 0 else float("nan")
    _check_stream(str(path), c_info.width, c_info.height, colour_format, units_per_m, c_fps)
    if d_encoding != "mono16" or not d_fps > 0:
        raise InputError(f"{path}: a depth stream of {d_encoding!r} at {d_fps} fps (need mono16, RealSense Z16)")
    if not (0 < d_info.width < 100_000 and 0 < d_info.height < 100_000):
        raise InputError(f"{path}: the depth stream's camera_info gives a {d_info.width}x{d_info.height} image")
    # Each stream's tf is the transform from the reference stream into it (the reference's is the
    # identity), so depth -> colour goes through the reference.
    depth_to_colour = _extrinsics(bag, colour, "colour") @ np.linalg.inv(_extrinsics(bag, depth, "depth"))
    device = {}
    for _, _, message in bag.messages(["/device_0/info"]):
        key, value = rosbag.key_value(message, f"{path}: device info")
        device[key] = value
    intrinsics = CameraIntrinsics.from_K(c_info.K, c_info.width, c_info.height)
    info = StreamInfo(
        intrinsics, units_per_m, float(c_fps), colour_format, device.get("Name", ""), device.get("Serial Number", "")
    )
    return _BagStreams(info, DepthToColour(_camera(d_info), _camera(c_info), depth_to_colour, units_per_m))


class RSBagSource:
    """A RealSense ``.bag`` recording as a :class:`~obik_vision.camera.FrameSource`.

    The bag is read directly (:mod:`obik_vision.sources.rosbag`), every frame in order and at the
    speed of the disk, and depth is aligned to colour as librealsense does it
    (:mod:`obik_vision.sources.align`). Open3D's reader is not used: it plays the bag in real time
    and drops frames whenever its reading thread falls behind (on a loaded machine, or on a second
    pass over the file), and it does not say which frames it dropped.

    Each colour frame is paired with the depth frame recorded nearest to it, closest pairs first
    and each depth frame at most once, within one colour frame period; a colour frame left without
    depth is not yielded (a warning says how many). For streams in step this is librealsense's
    pairing (its pipeline gives the same pairs, checked at 30 fps with depth 5 ms either side,
    though it may drop the first colour frame). Where a colour frame has no depth frame within
    half a period, librealsense leaves the frames unsynchronised and its pipeline completes the
    set with the next depth frame to arrive; here the nearest is taken: the real D435 test bag's
    colour frame gets depth message 0 (54 ms before it), librealsense and Open3D message 1 (114 ms
    after it), so 258,288 of the 307,200 aligned pixels differ from theirs. Aligning their depth
    frame gives theirs exactly (:mod:`obik_vision.sources.align`).

    Parameters
    ----------
    path : str or pathlib.Path
        A ``.bag`` written by the RealSense SDK (realsense-viewer, ``rs2::recorder``, Open3D).

    Attributes
    ----------
    frame_count : int
        Frames yielded: colour frames with a depth partner.
    times : (frame_count,) float64
        Each frame's colour recording time, seconds from the first.
    fps : float
        The colour stream's nominal rate, Hz.
    depth_units_per_m : float
        The device's raw depth units per metre.
    dropped_frames : tuple of FrameGap
        Gaps longer than 1.5 frame periods between yielded frames.
    colour_topic, depth_topic : str
        The bag's streams read (the first colour and the first depth stream).
    unpaired_colour : int
        Colour frames left out for want of a depth frame.
    align : DepthToColour
        The recording's depth-to-colour alignment (raw depth in, raw depth on the colour grid out).

    Raises
    ------
    InputError
        A missing file, not a bag, a truncated or corrupt bag, a bag without colour or depth or
        their intrinsics, an unsupported format; the first frame is decoded here, so a bag whose
        frame data is corrupt is refused before any work.
    """

    def __init__(self, path: pathlib.Path | str) -> None:
        self.path = pathlib.Path(path)
        if not self.path.is_file():
            raise InputError(f"{self.path}: no such file (a RealSense .bag recording)")
        with rosbag.Bag(self.path) as bag:
            self.colour_topic, self.depth_topic = _bag_streams(self.path, bag.index.topics)
            colour_ns = bag.index.message_times_ns[self.colour_topic]
            depth_ns = bag.index.message_times_ns[self.depth_topic]
            if colour_ns.size == 0 or depth_ns.size == 0:
                raise InputError(
                    f"{self.path}: the recording has colour and depth streams but no frames in one of them"
                )
            streams = _bag_metadata(bag, self.colour_topic, self.depth_topic)
            self.info, self.align = streams.info, streams.align
            self.fps = self.info.fps
            self.depth_units_per_m = self.info.depth_units_per_m
            # both streams in seconds from the first colour frame
            colour_s = relative_times((colour_ns - colour_ns[0]) * 1e-9, str(self.path))
            depth_s = (depth_ns - colour_ns[0]) * 1e-9
            self._pairs = associate(colour_s, depth_s, 1.0 / self.fps)
            if not self._pairs:
                raise InputError(
                    f"{self.path}: no colour frame has a depth frame within one frame period "
                    f"({colour_ns.size} colour, {depth_ns.size} depth frames)"
                )
            self.unpaired_colour = int(colour_ns.size) - len(self._pairs)
            if self.unpaired_colour:
                log.warning(
                    "%s: %d of %d colour frames have no depth frame within one frame period and are left out",
                    self.path,
                    self.unpaired_colour,
                    colour_ns.size,
                )
            self.frame_count = len(self._pairs)
            first = colour_s[self._pairs[0][0]]
            self.times = np.array([colour_s[c] - first for c, _ in self._pairs])
            next(self._frames(bag))  # the first frame decodes, or the bag is refused now
        self.dropped_frames: tuple[FrameGap, ...] = find_gaps(self.times, 1.0 / self.fps)
        log_gaps(str(self.path), self.dropped_frames, 1.0 / self.fps)
        self.real_timestamps = True

    @property
    def intrinsics(self) -> CameraIntrinsics:
        """The colour stream's intrinsics (depth is aligned to it)."""
        return self.info.intrinsics

    def __len__(self) -> int:
        return self.frame_count

    def __iter__(self) -> Iterator[RGBDFrame]:
        with rosbag.Bag(self.path) as bag:
            yield from self._frames(bag)

    def _frames(self, bag: rosbag.Bag) -> Iterator[RGBDFrame]:
        """The frames in order, from one pass over the two streams (each chunk decompressed once):
        a frame's messages are kept from the first of them read until the later one is."""
        wanted = {
            self.colour_topic: {c: k for k, (c, _) in enumerate(self._pairs)},
            self.depth_topic: {d: k for k, (_, d) in enumerate(self._pairs)},
        }
        held: dict[int, dict[str, object]] = {}
        k_next = 0
        for topic, rank, message in bag.messages([self.colour_topic, self.depth_topic]):
            k = wanted[topic].get(rank)
            if k is None:
                continue  # a frame without a partner
            held.setdefault(k, {})[topic] = message
            while len(held.get(k_next, ())) == 2:
                parts = held.pop(k_next)
                yield self._frame(k_next, parts[self.colour_topic], parts[self.depth_topic])
                k_next += 1
        if k_next < self.frame_count:
            raise InputError(f"{self.path}: frame {k_next}: its messages are in the index but not in the file")

    def _frame(self, k: int, colour_message: object, depth_message: object) -> RGBDFrame:
        what = f"{self.path}: frame {k}"
        colour = rosbag.image(colour_message, f"{what} (colour)")
        depth = rosbag.image(depth_message, f"{what} (depth)")
        K, camera = self.intrinsics, self.align.depth
        if colour.encoding.upper() not in _COLOUR_CHANNELS or colour.pixels.shape[:2] != (K.height, K.width):
            raise InputError(
                f"{what}: a {colour.encoding} colour image of shape {colour.pixels.shape}, expected "
                f"({K.height}, {K.width}) {self.info.colour_format.lower()}"
            )
        if depth.encoding != "mono16" or depth.pixels.shape != (camera.height, camera.width):
            raise InputError(
                f"{what}: a {depth.encoding} depth image of shape {depth.pixels.shape}, expected "
                f"({camera.height}, {camera.width}) mono16"
            )
        rgb = _to_rgb(colour.pixels, colour.encoding.upper())
        depth_m = depth_to_metres(self.align(depth.pixels), self.depth_units_per_m)
        return RGBDFrame(k, float(self.times[k]), rgb, depth_m, K)


@dataclass(frozen=True)
class RealSenseDevice:
    """A connected camera: ``serial``, ``name``, and Open3D's ``valid_configs`` (option -> values)."""

    serial: str
    name: str
    valid_configs: dict[str, list[str]]


def connected_devices() -> list[RealSenseDevice]:
    """The RealSense cameras librealsense sees now (about 0.1 s; never blocks on a missing device)."""
    with _quiet():
        found = _open3d().t.io.RealSenseSensor.enumerate_devices()
    return [RealSenseDevice(d.serial, d.name, {k: sorted(v) for k, v in d.valid_configs.items()}) for d in found]


def _pick_device(serial: str | None) -> RealSenseDevice:
    devices = connected_devices()
    if not devices:
        raise InputError(
            "no RealSense device connected (librealsense sees none: plug the camera into a USB 3 port and "
            "check its udev rules, or play a recording with a .bag file)"
        )
    if serial is None:
        return devices[0]
    for device in devices:
        if device.serial == serial:
            return device
    listed = ", ".join(f"{d.name} {d.serial}" for d in devices)
    raise InputError(f"no RealSense device with serial {serial} connected (connected: {listed})")


def _sensor_config(device: RealSenseDevice, width: int, height: int, fps: int) -> o3d.t.io.RealSenseSensorConfig:
    """Open3D's configuration: RGB8 colour at ``width`` x ``height``, Z16 depth, both at ``fps``."""
    resolution = f"{width},{height}"
    # Depth at the colour's resolution where the camera offers it, else librealsense's choice:
    # depth is aligned to colour either way.
    depth_resolution = resolution if resolution in device.valid_configs.get("depth_resolution", []) else "0,0"
    return _open3d().t.io.RealSenseSensorConfig(
        {
            "serial": device.serial,
            "color_format": "RS2_FORMAT_RGB8",
            "color_resolution": resolution,
            "depth_format": "RS2_FORMAT_Z16",
            "depth_resolution": depth_resolution,
            "fps": str(fps),
        }
    )


class RealSenseSource:
    """A live RealSense camera as a :class:`~obik_vision.camera.FrameSource` (depth aligned to colour).

    Parameters
    ----------
    serial : str, optional
        The camera's serial number; default: the first one connected.
    width, height : int
        Colour resolution, pixels (one the camera offers, e.g. 640x480, 1280x720).
    fps : int
        Frame rate of colour and depth, Hz (6, 15, 30, 60, ... as the camera offers).
    frames : int, optional
        Stop after this many frames; default: stream until the consumer stops.

    Attributes
    ----------
    frame_count : int or None
        ``frames``.
    dropped_frames : list of FrameGap
        Gaps longer than 1.5 frame periods seen so far (filled while streaming).

    Raises
    ------
    InputError
        No device connected (checked first, in about 0.1 s), no device of that serial, a
        configuration the camera does not offer.
    """

    def __init__(
        self, serial: str | None = None, width: int = 640, height: int = 480, fps: int = 30, frames: int | None = None
    ) -> None:
        if width <= 0 or height <= 0 or fps <= 0 or (frames is not None and frames < 0):
            raise InputError(f"RealSense: bad settings {width}x{height} at {fps} fps, frames={frames}")
        self.device = _pick_device(serial)
        self.serial = self.device.serial
        self.fps = float(fps)
        self.frame_count = frames
        self.dropped_frames: list[FrameGap] = []
        self.real_timestamps = True
        self._sensor = _open3d().t.io.RealSenseSensor()
        self._init_sensor(_sensor_config(self.device, width, height, fps), f"{width}x{height} at {fps} fps")
        self.info = _stream_info(self._sensor.get_metadata(), self._what)

    @property
    def _what(self) -> str:
        return f"RealSense {self.device.name} {self.serial}"

    def _init_sensor(self, config: o3d.t.io.RealSenseSensorConfig, asked: str) -> None:
        try:
            with _quiet():
                ok = self._sensor.init_sensor(config, 0, "")
        except RuntimeError as exc:
            ok, reason = False, _o3d_message(exc)
        else:
            reason = "librealsense refused the configuration"
        if not ok:
            offered = self.device.valid_configs
            raise InputError(
                f"{self._what}: cannot stream colour {asked}: {reason} (colour resolutions offered: "
                f"{', '.join(offered.get('color_resolution', []))}; rates: {', '.join(offered.get('color_fps', []))})"
            )

    @property
    def intrinsics(self) -> CameraIntrinsics:
        """The colour stream's intrinsics (depth is aligned to it)."""
        return self.info.intrinsics

    def __iter__(self) -> Iterator[RGBDFrame]:
        try:
            with _quiet():
                started = self._sensor.start_capture(False)
        except RuntimeError as exc:
            raise InputError(f"{self._what}: could not start streaming: {_o3d_message(exc)}") from exc
        if not started:
            raise InputError(f"{self._what}: could not start streaming")
        try:
            yield from self._frames()
        finally:
            with _quiet():
                self._sensor.stop_capture()

    def _capture(self, k: int) -> tuple[o3d.t.geometry.RGBDImage, float]:
        """The next aligned frame and its device time, seconds."""
        try:
            with _quiet():
                rgbd = self._sensor.capture_frame(True, True)
        except RuntimeError as exc:
            raise InputError(f"{self._what}: frame {k}: {_o3d_message(exc)}") from exc
        if rgbd.is_empty():
            raise InputError(f"{self._what}: no frame for 5 s (camera unplugged, or too little USB bandwidth?)")
        return rgbd, self._sensor.get_timestamp() * 1e-6  # Open3D gives the frameset's time in microseconds

    def _frames(self) -> Iterator[RGBDFrame]:
        period = 1.0 / self.fps
        t0 = previous = None
        k = 0
        while self.frame_count is None or k < self.frame_count:
            rgbd, t_device = self._capture(k)
            t0 = t_device if t0 is None else t0
            t = t_device - t0
            if previous is not None:
                gaps = find_gaps([previous, t], period)
                gaps = tuple(FrameGap(k, g.gap_s, g.missing) for g in gaps)
                self.dropped_frames.extend(gaps)
                log_gaps(self._what, gaps, period)
            previous = t
            rgb, depth_m = _to_frame_arrays(rgbd, self.info, f"{self._what}: frame {k}")
            yield RGBDFrame(k, t, rgb, depth_m, self.intrinsics)
            k += 1
