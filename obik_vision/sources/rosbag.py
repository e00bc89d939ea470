"""ROS bags (format 2.0), the container of RealSense ``.bag`` recordings, read with ``rosbags``.

``rosbags`` reads the index (at the end of the file, never compressed), the chunks (uncompressed,
bz2 or lz4, which RealSense recorders use by default) and deserialises the messages with the
types the bag itself defines (every connection record carries its message definition). Reading
the index first tells a truncated or corrupt file from a file without a colour stream, and gives
each frame its real time. This module turns the few ROS message types a RealSense recording
needs into plain values (:func:`image`, :func:`camera_info`, :func:`transform`, ...), and every
fault of the file into one :class:`~obik_vision.errors.InputError` naming it.
"""

from __future__ import annotations

import functools
import pathlib
import struct
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np
from rosbags.interfaces import Connection
from rosbags.rosbag1 import Reader, ReaderError
from rosbags.serde import SerdeError
from rosbags.typesys import Stores, TypesysError, get_types_from_msg, get_typestore
from rosbags.typesys.store import Typestore

from obik_vision.errors import InputError

MAGIC = b"#ROSBAG V2.0\n"

# How rosbags reports a damaged file: its own errors, and, where bytes are cut or garbled, the
# errors of the struct, lz4, bz2 and file calls under it and of its assert-checked index records.
_DAMAGE = (ReaderError, SerdeError, AssertionError, struct.error, ValueError, KeyError, IndexError, RuntimeError,
           OSError, EOFError)  # fmt: skip


@dataclass(frozen=True)
class BagIndex:
    """What a bag's index says.

    Attributes
    ----------
    topics : tuple of str
        Every connection's topic, in connection order.
    types : dict of str to str
        Each topic's ROS message type (``sensor_msgs/msg/Image``, ...).
    message_times_ns : dict of str to (M,) int64
        Per topic, the recording time of each of its messages, nanoseconds, in time order.
    """

    topics: tuple[str, ...]
    types: dict[str, str]
    message_times_ns: dict[str, np.ndarray]


def _check_header(path: pathlib.Path) -> None:
    """The magic line, and an index inside the file: the two faults a user most often meets (not a
    bag, a copy cut short) named plainly, before rosbags' own checks."""
    size = path.stat().st_size
    with path.open("rb") as fh:
        if fh.read(len(MAGIC)) != MAGIC:
            raise InputError(f"{path}: does not start with '#ROSBAG V2.0': not a ROS bag (RealSense .bag) file")
        # the bag header record: header length, fields (index_pos first as librealsense and
        # rosbag write it, but any order is allowed), data length, padding
        head = fh.read(4096)
    at = head.find(b"index_pos=")
    if at < 0 or at + 18 > len(head):
        return  # rosbags says what is wrong
    (index_pos,) = struct.unpack_from("<Q", head, at + 10)
    if index_pos >= size:
        raise InputError(f"{path}: truncated: the file is {size} bytes but its index starts at byte {index_pos}")


@functools.cache
def _typestore(msgtype: str, definition: str) -> Typestore:
    """A store of one message type as a bag defines it (with the types it uses). Kept for the
    process: rosbags parses a definition and generates its deserialiser once, some 50 ms a type,
    and a bag's types are the same on every pass and in every RealSense recording."""
    store = get_typestore(Stores.EMPTY)
    store.register(get_types_from_msg(definition, msgtype))
    return store


class Bag:
    """An open ROS bag: its index and its messages by topic and rank in time.

    Use as a context manager, or call :meth:`close`.

    Raises
    ------
    InputError
        Naming the file and the fault: from the constructor when the file is not a bag, is
        truncated, has no index or a corrupt one; from :meth:`message` and :meth:`messages` when
        a chunk or message does not decode.
    """

    def __init__(self, path: pathlib.Path | str) -> None:
        self.path = pathlib.Path(path)
        try:
            _check_header(self.path)
            self._reader = Reader(self.path)
            self._reader.open()
        except InputError:
            raise
        except _DAMAGE as exc:
            raise InputError(f"{self.path}: not a readable RealSense .bag: {_says(exc)}") from exc
        self._connections: dict[str, list] = {}
        for conn in self._reader.connections:
            self._connections.setdefault(conn.topic, []).append(conn)
        times = {}
        for topic, conns in self._connections.items():
            entries = np.array([e.time for c in conns for e in self._reader.indexes[c.id]], np.int64)
            times[topic] = np.sort(entries, kind="stable")
        self.index = BagIndex(
            tuple(c.topic for c in self._reader.connections),
            {t: conns[0].msgtype for t, conns in self._connections.items()},
            times,
        )

    def __enter__(self) -> Bag:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        if self._reader.bio is not None:
            self._reader.close()

    def count(self, topic: str) -> int:
        """Messages recorded on ``topic`` (0 for a topic the bag does not have)."""
        times = self.index.message_times_ns.get(topic)
        return 0 if times is None else int(times.size)

    def messages(self, topics: Iterable[str]) -> Iterator[tuple[str, int, Any]]:
        """``(topic, rank, message)`` of every message of ``topics``, in recording-time order, each
        chunk decompressed once; ``rank`` counts the topic's messages from 0, ``message`` is
        deserialised (rosbags' message class of the bag's type)."""
        conns = [c for t in topics for c in self._connections.get(t, [])]
        if not conns:
            return
        rank = dict.fromkeys((c.topic for c in conns), 0)
        try:
            for conn, _, raw in self._reader.messages(conns):
                k = rank[conn.topic]
                rank[conn.topic] += 1
                yield conn.topic, k, self._deserialise(conn, raw, k)
        except InputError:
            raise
        except _DAMAGE as exc:
            raise InputError(f"{self.path}: corrupt: {_says(exc)} (reading {', '.join(sorted(rank))})") from exc

    def _deserialise(self, conn: Connection, raw: bytes, k: int) -> Any:
        what = f"{self.path}: message {k} of {conn.topic}"
        try:
            store = _typestore(conn.msgtype, conn.msgdef.data)
        except TypesysError as exc:
            raise InputError(f"{what}: the bag's definition of {conn.msgtype} does not parse") from exc
        try:
            return store.deserialize_ros1(raw, conn.msgtype)
        except _DAMAGE as exc:
            raise InputError(f"{what}: corrupt: {_says(exc)}") from exc

    def message(self, topic: str, k: int = 0) -> Any:
        """The ``k``-th message of ``topic`` in time order, deserialised (a scan from the start:
        for the first few messages; read a stream with :meth:`messages`)."""
        if not 0 <= k < self.count(topic):
            raise InputError(f"{self.path}: {topic} has {self.count(topic)} messages, not a message {k}")
        for _, rank, message in self.messages([topic]):
            if rank == k:
                return message
        raise InputError(f"{self.path}: message {k} of {topic} is in the index but not in the file")


def _says(exc: BaseException) -> str:
    """An exception's text, or its kind where it has none (a bare assert in rosbags)."""
    return str(exc) or f"a malformed record ({type(exc).__name__})"


# ---------------------------------------------------------------------------------------------
# ROS message types a RealSense recording uses, as plain values


def _fields(message: Any, msgtype: str, what: str, names: tuple[str, ...]) -> tuple:
    """The named fields of a message of type ``msgtype`` (a topic of another type is refused)."""
    have = getattr(message, "__msgtype__", "?")
    if have != msgtype:
        raise InputError(f"{what}: a {have} message where {msgtype} belongs")
    try:
        return tuple(getattr(message, n) for n in names)
    except AttributeError as exc:
        raise InputError(f"{what}: the bag's definition of {msgtype} lacks a field ({exc})") from exc


def _stamp_ns(header: Any) -> int:
    return int(header.stamp.sec) * 1_000_000_000 + int(header.stamp.nanosec)


@dataclass(frozen=True)
class Image:
    """sensor_msgs/Image: ``pixels`` is (height, width[, channels]) of the encoding's type, not copied."""

    stamp_ns: int
    encoding: str
    pixels: np.ndarray


_ENCODINGS = {"rgb8": ("u1", 3), "bgr8": ("u1", 3), "rgba8": ("u1", 4), "bgra8": ("u1", 4), "mono16": ("<u2", 1)}


def image(message: Any, what: str) -> Image:
    """Decode a sensor_msgs/Image of an encoding RealSense colour or depth uses (rgb8, bgr8, rgba8,
    bgra8, mono16 = Z16); ``what`` names the frame in errors."""
    names = ("header", "height", "width", "encoding", "is_bigendian", "step", "data")
    header, height, width, encoding, big_endian, step, data = _fields(message, "sensor_msgs/msg/Image", what, names)
    if encoding not in _ENCODINGS:
        raise InputError(f"{what}: image encoding {encoding!r} is not supported (need one of {', '.join(_ENCODINGS)})")
    dtype, channels = _ENCODINGS[encoding]
    row = width * channels * np.dtype(dtype).itemsize
    n = data.size
    if big_endian or step != row or n != step * height or height == 0 or width == 0:
        raise InputError(
            f"{what}: a {width}x{height} {encoding} image with row step {step}, {n} bytes of data and "
            f"{'big' if big_endian else 'little'}-endian pixels (expected {row * height} bytes, rows of {row})"
        )
    shape = (height, width) if channels == 1 else (height, width, channels)
    return Image(_stamp_ns(header), encoding, data.view(dtype).reshape(shape))


@dataclass(frozen=True)
class CameraInfo:
    """sensor_msgs/CameraInfo as librealsense writes it: size, distortion model name and
    coefficients, and the 3x3 camera matrix ``K``."""

    width: int
    height: int
    model: str
    coeffs: np.ndarray
    K: np.ndarray


def camera_info(message: Any, what: str) -> CameraInfo:
    names = ("width", "height", "distortion_model", "D", "K")
    width, height, model, D, K = _fields(message, "sensor_msgs/msg/CameraInfo", what, names)
    coeffs, K = np.asarray(D, np.float64), np.asarray(K, np.float64).reshape(3, 3)
    return CameraInfo(int(width), int(height), model, coeffs, K)


def transform(message: Any, what: str) -> np.ndarray:
    """geometry_msgs/Transform (translation, then the rotation as a quaternion x, y, z, w) as a 4x4
    matrix."""
    t, q = _fields(message, "geometry_msgs/msg/Transform", what, ("translation", "rotation"))
    x, y, z, w = q.x, q.y, q.z, q.w
    norm = float(np.sqrt(x * x + y * y + z * z + w * w))
    if not np.isfinite(norm) or abs(norm - 1.0) > 1e-3:
        raise InputError(f"{what}: the rotation quaternion has norm {norm:.6g}, not 1")
    x, y, z, w = x / norm, y / norm, z / norm, w / norm
    T = np.eye(4)
    T[:3, :3] = [
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ]
    T[:3, 3] = t.x, t.y, t.z
    return T


def float32(message: Any, what: str) -> float:
    """std_msgs/Float32."""
    return float(_fields(message, "std_msgs/msg/Float32", what, ("data",))[0])


def stream_info(message: Any, what: str) -> tuple[int, str]:
    """realsense_msgs/StreamInfo: (fps, encoding)."""
    fps, encoding = _fields(message, "realsense_msgs/msg/StreamInfo", what, ("fps", "encoding"))
    return int(fps), encoding


def key_value(message: Any, what: str) -> tuple[str, str]:
    """diagnostic_msgs/KeyValue."""
    key, value = _fields(message, "diagnostic_msgs/msg/KeyValue", what, ("key", "value"))
    return key, value
