"""Tiny RealSense ``.bag`` files for tests, written with ``rosbags`` (ROS bag 2.0).

librealsense checks each topic's message type and md5sum, so the connection records (type,
md5sum, message definition) are a real recording's where one is given, else rosbags' ROS 1
(Noetic) definitions and realsense_msgs/StreamInfo's; every message is made here: device and
sensor info, stream info, camera info, extrinsics, depth units and the images.
"""

from __future__ import annotations

import functools
import pathlib

import numpy as np
from rosbags.rosbag1 import Reader, Writer
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from rosbags.typesys.store import Typestore

COLOUR = "/device_0/sensor_1/Color_0"
DEPTH = "/device_0/sensor_0/Depth_0"
_TYPES = {
    "/file_version": "std_msgs/msg/UInt32",
    "/device_0/info": "diagnostic_msgs/msg/KeyValue",
    "/device_0/sensor_0/info": "diagnostic_msgs/msg/KeyValue",
    "/device_0/sensor_1/info": "diagnostic_msgs/msg/KeyValue",
    f"{DEPTH}/info": "realsense_msgs/msg/StreamInfo",
    f"{COLOUR}/info": "realsense_msgs/msg/StreamInfo",
    f"{DEPTH}/info/camera_info": "sensor_msgs/msg/CameraInfo",
    f"{COLOUR}/info/camera_info": "sensor_msgs/msg/CameraInfo",
    f"{DEPTH}/tf/0": "geometry_msgs/msg/Transform",
    f"{COLOUR}/tf/0": "geometry_msgs/msg/Transform",
    "/device_0/sensor_0/option/Depth Units/value": "std_msgs/msg/Float32",
    f"{DEPTH}/image/data": "sensor_msgs/msg/Image",
    f"{COLOUR}/image/data": "sensor_msgs/msg/Image",
}
# librealsense's realsense_msgs/StreamInfo (not a ROS type, so not in rosbags' stores)
_STREAM_INFO = "uint32 fps\nstring encoding\nbool is_recommended\n"
COMPRESSION = {"none": None, "bz2": Writer.CompressionFormat.BZ2, "lz4": Writer.CompressionFormat.LZ4}


@functools.cache
def _store() -> Typestore:
    store = get_typestore(Stores.ROS1_NOETIC)
    store.register(get_types_from_msg(_STREAM_INFO, "realsense_msgs/msg/StreamInfo"))
    return store


def real_connections(bag: pathlib.Path) -> dict[str, tuple[str, str]]:
    """Topic -> (message definition, md5sum) from a real recording."""
    with Reader(bag) as reader:
        return {c.topic: (c.msgdef.data, c.digest) for c in reader.connections}


def ros_connections() -> dict[str, tuple[str, str]]:
    """Topic -> (message definition, md5sum) from rosbags' ROS 1 types, for every synthetic topic."""
    return {topic: _store().generate_msgdef(msgtype) for topic, msgtype in _TYPES.items()}


def _header(seq: int, ns: int):
    t = _store().types
    stamp = t["builtin_interfaces/msg/Time"](sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)
    return t["std_msgs/msg/Header"](seq=seq, stamp=stamp, frame_id="0")


def _camera_info(width: int, height: int, K: list[float]):
    P = [K[0], 0, K[2], 0, 0, K[4], K[5], 0, 0, 0, 1, 0]
    t = _store().types
    roi = t["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0, do_rectify=False)
    return t["sensor_msgs/msg/CameraInfo"](
        header=_header(0, 0),
        height=height,
        width=width,
        distortion_model="Brown Conrady",
        D=np.zeros(5),
        K=np.array(K, float),
        R=np.eye(3).ravel(),
        P=np.array(P, float),
        binning_x=0,
        binning_y=0,
        roi=roi,
    )


def _image(seq: int, ns: int, encoding: str, array: np.ndarray):
    data = np.frombuffer(np.ascontiguousarray(array).tobytes(), np.uint8)
    h, w = array.shape[:2]
    return _store().types["sensor_msgs/msg/Image"](
        header=_header(seq, ns), height=h, width=w, encoding=encoding, is_bigendian=0, step=data.size // h, data=data
    )


def _message(msgtype: str, **fields):
    return _store().types[msgtype](**fields)


def _stream_info(fps: int, encoding: str):
    return _message("realsense_msgs/msg/StreamInfo", fps=fps, encoding=encoding, is_recommended=False)


def _transform():
    t = _store().types
    return t["geometry_msgs/msg/Transform"](
        translation=t["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0),
        rotation=t["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0),
    )


def synthetic_bag(
    path: pathlib.Path,
    real_bag: pathlib.Path | None,
    times_s: list[float],
    width: int = 32,
    height: int = 24,
    fps: int = 30,
    colour: bool = True,
    compression: str = "none",
    depth_missing: tuple[int, ...] = (),
    depth_offset_s: float = 0.0,
) -> pathlib.Path:
    """A RealSense bag of ``len(times_s)`` frames recorded at ``times_s`` (seconds from the start),
    with the connection records of ``real_bag`` (None: rosbags' ROS 1 definitions); its chunks
    ``none``, ``bz2`` or ``lz4`` compressed.

    Frame k: colour (k, 2k, 3k) everywhere (RGB), depth 1000 + k units of 1 mm everywhere (none
    recorded for the frames in ``depth_missing``), recorded and stamped ``depth_offset_s`` after
    the colour (at least 0.01 s before it).
    """
    connections = real_connections(real_bag) if real_bag is not None else ros_connections()
    K = [0.9 * width, 0.0, width / 2 - 0.5, 0.0, 0.9 * width, height / 2 - 0.5, 0.0, 0.0, 1.0]
    kv = "diagnostic_msgs/msg/KeyValue"
    t0 = 1  # ROS time 0 is invalid: static messages go at 1 ns
    msgs = [
        ("/file_version", t0, _message("std_msgs/msg/UInt32", data=3)),
        ("/device_0/info", t0, _message(kv, key="Name", value="Intel RealSense D435")),
        ("/device_0/info", t0, _message(kv, key="Serial Number", value="000000000000")),
        ("/device_0/sensor_0/info", t0, _message(kv, key="Name", value="Stereo Module")),
        ("/device_0/sensor_1/info", t0, _message(kv, key="Name", value="RGB Camera")),
        ("/device_0/sensor_0/option/Depth Units/value", t0, _message("std_msgs/msg/Float32", data=0.001)),
        (f"{DEPTH}/info", t0, _stream_info(fps, "mono16")),
        (f"{DEPTH}/info/camera_info", t0, _camera_info(width, height, K)),
        (f"{DEPTH}/tf/0", t0, _transform()),
    ]
    if colour:
        msgs += [
            (f"{COLOUR}/info", t0, _stream_info(fps, "rgb8")),
            (f"{COLOUR}/info/camera_info", t0, _camera_info(width, height, K)),
            (f"{COLOUR}/tf/0", t0, _transform()),
        ]
    for k, t in enumerate(times_s):
        ns = 10_000_000 + round(t * 1e9)
        if k not in depth_missing:
            depth = np.full((height, width), 1000 + k, "<u2")
            depth_ns = ns + round(depth_offset_s * 1e9)
            msgs.append((f"{DEPTH}/image/data", depth_ns, _image(200 + k, depth_ns, "mono16", depth)))
        if colour:
            rgb = np.empty((height, width, 3), np.uint8)
            rgb[:] = (k, 2 * k, 3 * k)
            msgs.append((f"{COLOUR}/image/data", ns, _image(100 + k, ns, "rgb8", rgb)))
    writer = Writer(path)
    if COMPRESSION[compression] is not None:
        writer.set_compression(COMPRESSION[compression])
    with writer:
        conns = {}
        for topic in sorted({topic for topic, _, _ in msgs}):
            msgdef, md5sum = connections[topic]
            conns[topic] = writer.add_connection(topic, _TYPES[topic], msgdef=msgdef, md5sum=md5sum)
        for topic, ns, message in sorted(msgs, key=lambda m: m[1]):
            writer.write(conns[topic], ns, _store().serialize_ros1(message, _TYPES[topic]))
    return path
