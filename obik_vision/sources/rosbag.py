"""ROS bags (format 2.0), the container of RealSense ``.bag`` recordings: the index and the messages.

The index, at the end of the file and never compressed, names every stream (topic) and gives the
recording time and place of every message, so reading it first tells a truncated or corrupt file
from a file without a colour stream, and gives each frame its real time. Messages are then read
from their chunks (uncompressed, bz2 or lz4, which RealSense recorders use by default) and the few
ROS message types a RealSense recording needs are decoded here (:func:`image`,
:func:`camera_info`, :func:`transform`, ...).

Layout (http://wiki.ros.org/Bags/Format/2.0): the line ``#ROSBAG V2.0``, a bag header record
(``index_pos``, ``conn_count``, ``chunk_count``), chunk records each followed by index-data
records (per topic: time and offset of each of its messages in the chunk), then at
``index_pos`` the connection records and the chunk-info records. A record is a 4-byte header
length, header fields (4-byte length, ``name=value``), a 4-byte data length and the data.
"""

from __future__ import annotations

import bz2
import pathlib
import struct
from collections import OrderedDict
from dataclasses import dataclass
from typing import BinaryIO

import lz4.frame
import numpy as np

from obik_vision.errors import InputError

MAGIC = b"#ROSBAG V2.0\n"
_OP_MESSAGE_DATA, _OP_MESSAGE_INDEX, _OP_CHUNK, _OP_CONNECTION, _OP_CHUNK_INFO = 0x02, 0x04, 0x05, 0x07, 0x06
_MAX_HEADER = 1 << 20  # bytes: a header longer than this is corruption, not data
_CHUNKS_KEPT = 4  # decompressed chunks kept: a frame's colour and depth messages may sit in two


class _CorruptError(Exception):
    """Internal: the bytes do not parse as a bag; turned into one InputError naming the file."""


@dataclass(frozen=True)
class BagIndex:
    """What a bag's index says.

    Attributes
    ----------
    topics : tuple of str
        Every connection's topic, in connection order.
    types : dict of str to str
        Each topic's ROS message type (``sensor_msgs/Image``, ...).
    message_times_ns : dict of str to (M,) int64
        Per topic, the recording time of each of its messages, nanoseconds, in time order.
    places : dict of str to (M, 2) int64
        Per topic, in the same order, each message's chunk (file offset of the chunk record) and
        offset inside the decompressed chunk.
    """

    topics: tuple[str, ...]
    types: dict[str, str]
    message_times_ns: dict[str, np.ndarray]
    places: dict[str, np.ndarray]


def _fields(header: bytes) -> dict[str, bytes]:
    out, i = {}, 0
    while i < len(header):
        if i + 4 > len(header):
            raise _CorruptError("corrupt: a record header field is cut short")
        (n,) = struct.unpack_from("<I", header, i)
        field = header[i + 4 : i + 4 + n]
        if len(field) != n or b"=" not in field:
            raise _CorruptError("corrupt: a malformed record header field")
        name, value = field.split(b"=", 1)
        out[name.decode("ascii", "replace")] = value
        i += 4 + n
    return out


def _read_exact(fh: BinaryIO, n: int) -> bytes:
    data = fh.read(n)
    if len(data) != n:
        raise _CorruptError(f"truncated or corrupt: the file ends inside a record ({len(data)} of {n} bytes)")
    return data


def _read_record(fh: BinaryIO, with_data: bool = True) -> tuple[dict[str, bytes], bytes]:
    """The record at the file position: (header fields, data); data skipped unless ``with_data``."""
    (n,) = struct.unpack("<I", _read_exact(fh, 4))
    if n > _MAX_HEADER:
        raise _CorruptError(f"corrupt: a record header of {n} bytes")
    header = _fields(_read_exact(fh, n))
    (m,) = struct.unpack("<I", _read_exact(fh, 4))
    if with_data:
        return header, _read_exact(fh, m)
    fh.seek(m, 1)
    return header, b""


def _op(header: dict[str, bytes]) -> int:
    op = header.get("op", b"")
    if len(op) != 1:
        raise _CorruptError("corrupt: a record without an op code")
    return op[0]


def _u32(header: dict[str, bytes], name: str) -> int:
    try:
        return struct.unpack("<I", header[name])[0]
    except (KeyError, struct.error) as exc:
        raise _CorruptError(f"corrupt: record field {name!r} missing or malformed") from exc


def _u64(header: dict[str, bytes], name: str) -> int:
    try:
        return struct.unpack("<Q", header[name])[0]
    except (KeyError, struct.error) as exc:
        raise _CorruptError(f"corrupt: record field {name!r} missing or malformed") from exc


def _bag_header(fh: BinaryIO, size: int) -> tuple[int, int, int]:
    """(index_pos, conn_count, chunk_count), checking that the index lies inside the file."""
    if fh.read(len(MAGIC)) != MAGIC:
        raise _CorruptError("does not start with '#ROSBAG V2.0': not a ROS bag (RealSense .bag) file")
    header, _ = _read_record(fh, with_data=False)
    index_pos = _u64(header, "index_pos")
    if index_pos == 0:
        raise _CorruptError("the bag has no index (the recording was not closed properly)")
    if index_pos >= size:
        raise _CorruptError(f"truncated: the file is {size} bytes but its index starts at byte {index_pos}")
    return index_pos, _u32(header, "conn_count"), _u32(header, "chunk_count")


def _connections(fh: BinaryIO, count: int) -> dict[int, tuple[str, str]]:
    """conn id -> (topic, message type)."""
    conns = {}
    for _ in range(count):
        header, data = _read_record(fh)
        if _op(header) != _OP_CONNECTION:
            raise _CorruptError("corrupt index: expected a connection record")
        topic = header.get("topic", b"").decode("utf-8", "replace")
        conns[_u32(header, "conn")] = (topic, _fields(data).get("type", b"").decode("utf-8", "replace"))
    return conns


def _chunk_positions(fh: BinaryIO, count: int) -> list[int]:
    positions = []
    for _ in range(count):
        header, _ = _read_record(fh, with_data=False)
        if _op(header) != _OP_CHUNK_INFO:
            raise _CorruptError("corrupt index: expected a chunk-info record")
        positions.append(_u64(header, "chunk_pos"))
    return positions


_ENTRY = np.dtype([("sec", "<u4"), ("nsec", "<u4"), ("offset", "<u4")])


def _chunk_messages(fh: BinaryIO, chunk_pos: int, end: int, found: dict[int, list[np.ndarray]]) -> None:
    """Append (time ns, chunk_pos, offset) rows from the index-data records after the chunk at ``chunk_pos``."""
    fh.seek(chunk_pos)
    header, _ = _read_record(fh, with_data=False)
    if _op(header) != _OP_CHUNK:
        raise _CorruptError(f"corrupt index: no chunk at byte {chunk_pos}")
    while fh.tell() < end:
        start = fh.tell()
        header, data = _read_record(fh)
        if _op(header) != _OP_MESSAGE_INDEX:
            fh.seek(start)
            return
        count = _u32(header, "count")
        if len(data) != 12 * count:
            raise _CorruptError("corrupt: an index-data record of the wrong length")
        entries = np.frombuffer(data, dtype=_ENTRY)
        rows = np.empty((count, 3), np.int64)
        rows[:, 0] = entries["sec"].astype(np.int64) * 1_000_000_000 + entries["nsec"].astype(np.int64)
        rows[:, 1] = chunk_pos
        rows[:, 2] = entries["offset"]
        found.setdefault(_u32(header, "conn"), []).append(rows)


def _read_index(fh: BinaryIO, size: int) -> BagIndex:
    index_pos, n_conns, n_chunks = _bag_header(fh, size)
    fh.seek(index_pos)
    conns = _connections(fh, n_conns)
    chunk_positions = _chunk_positions(fh, n_chunks)
    found: dict[int, list[np.ndarray]] = {}
    for pos in chunk_positions:
        _chunk_messages(fh, pos, index_pos, found)
    rows_by_topic: dict[str, list[np.ndarray]] = {}
    types: dict[str, str] = {}
    for conn, (topic, kind) in conns.items():
        rows_by_topic.setdefault(topic, []).extend(found.get(conn, []))
        types.setdefault(topic, kind)
    times, places = {}, {}
    for topic, parts in rows_by_topic.items():
        rows = np.concatenate(parts) if parts else np.empty((0, 3), np.int64)
        rows = rows[np.argsort(rows[:, 0], kind="stable")]
        times[topic], places[topic] = rows[:, 0].copy(), rows[:, 1:].copy()
    return BagIndex(tuple(topic for topic, _ in conns.values()), types, times, places)


class Bag:
    """An open ROS bag: its index and its messages by topic and rank in time.

    Use as a context manager, or call :meth:`close`. Decompressed chunks are kept a few at a time,
    so reading the messages in time order decompresses each chunk once.

    Raises
    ------
    InputError
        Naming the file and the fault: from the constructor when the file is not a bag, is
        truncated, has no index or a corrupt one; from :meth:`message` when a chunk or message
        does not decode.
    """

    def __init__(self, path: pathlib.Path | str) -> None:
        self.path = pathlib.Path(path)
        try:
            self._fh: BinaryIO = self.path.open("rb")
        except OSError as exc:
            raise InputError(f"{self.path}: not a readable RealSense .bag: {exc}") from exc
        try:
            self.index = _read_index(self._fh, self.path.stat().st_size)
        except (_CorruptError, OSError, struct.error) as exc:
            self._fh.close()
            raise InputError(f"{self.path}: not a readable RealSense .bag: {exc}") from exc
        self._chunks: OrderedDict[int, bytes] = OrderedDict()

    def __enter__(self) -> Bag:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        self._fh.close()
        self._chunks.clear()

    def count(self, topic: str) -> int:
        """Messages recorded on ``topic`` (0 for a topic the bag does not have)."""
        times = self.index.message_times_ns.get(topic)
        return 0 if times is None else int(times.size)

    def message(self, topic: str, k: int = 0) -> memoryview:
        """The serialised ``k``-th message of ``topic`` in time order (a view into its decompressed chunk)."""
        chunk_pos, offset = (int(v) for v in self.index.places[topic][k])
        try:
            chunk = self._chunk(chunk_pos)
            header, data = _record_in(chunk, offset)
            if _op(header) != _OP_MESSAGE_DATA:
                raise _CorruptError(f"corrupt: the index points at no message (byte {offset} of the chunk)")
        except (_CorruptError, struct.error) as exc:
            raise InputError(f"{self.path}: message {k} of {topic}: {exc}") from exc
        return data

    def _chunk(self, chunk_pos: int) -> bytes:
        if chunk_pos in self._chunks:
            self._chunks.move_to_end(chunk_pos)
            return self._chunks[chunk_pos]
        try:
            self._fh.seek(chunk_pos)
            header, data = _read_record(self._fh)
        except OSError as exc:
            raise _CorruptError(str(exc)) from exc
        if _op(header) != _OP_CHUNK:
            raise _CorruptError(f"corrupt index: no chunk at byte {chunk_pos}")
        compression, size = header.get("compression", b"none").decode("ascii", "replace"), _u32(header, "size")
        try:
            if compression == "none":
                chunk = data
            elif compression == "lz4":
                chunk = lz4.frame.decompress(data)
            elif compression == "bz2":
                chunk = bz2.decompress(data)
            else:
                raise _CorruptError(f"a chunk compressed with {compression!r} (readable: none, lz4, bz2)")
        except (RuntimeError, OSError, ValueError) as exc:  # lz4 and bz2 say RuntimeError / OSError
            raise _CorruptError(f"corrupt: a {compression} chunk at byte {chunk_pos} does not decompress") from exc
        if len(chunk) != size:
            raise _CorruptError(f"corrupt: the chunk at byte {chunk_pos} is {len(chunk)} bytes, its header says {size}")
        self._chunks[chunk_pos] = chunk
        if len(self._chunks) > _CHUNKS_KEPT:
            self._chunks.popitem(last=False)
        return chunk


def _record_in(buffer: bytes, offset: int) -> tuple[dict[str, bytes], memoryview]:
    """The record at ``offset`` of a decompressed chunk: (header fields, data as a view)."""
    view = memoryview(buffer)
    if offset + 4 > len(buffer):
        raise _CorruptError(f"corrupt: the index points past the chunk's end (byte {offset})")
    (n,) = struct.unpack_from("<I", buffer, offset)
    if n > _MAX_HEADER or offset + 8 + n > len(buffer):
        raise _CorruptError(f"corrupt: a record header of {n} bytes at byte {offset} of the chunk")
    header = _fields(bytes(view[offset + 4 : offset + 4 + n]))
    (m,) = struct.unpack_from("<I", buffer, offset + 4 + n)
    start = offset + 8 + n
    if start + m > len(buffer):
        raise _CorruptError(f"corrupt: a message of {m} bytes runs past the chunk's end")
    return header, view[start : start + m]


# ---------------------------------------------------------------------------------------------
# ROS message types a RealSense recording uses (ROS 1 serialisation: little-endian, strings and
# variable arrays prefixed by a uint32 length)


class _Cursor:
    def __init__(self, data: bytes | memoryview, what: str) -> None:
        self.data, self.at, self.what = data, 0, what

    def take(self, fmt: str) -> tuple:
        size = struct.calcsize(fmt)
        if self.at + size > len(self.data):
            raise InputError(f"{self.what}: the message is cut short")
        out = struct.unpack_from(fmt, self.data, self.at)
        self.at += size
        return out

    def string(self) -> str:
        (n,) = self.take("<I")
        return bytes(self.bytes(n)).decode("utf-8", "replace")

    def bytes(self, n: int) -> memoryview:
        if self.at + n > len(self.data):
            raise InputError(f"{self.what}: the message is cut short")
        out = memoryview(self.data)[self.at : self.at + n]
        self.at += n
        return out

    def header(self) -> int:
        """std_msgs/Header: its stamp in nanoseconds (seq and frame_id skipped)."""
        _, sec, nsec = self.take("<3I")
        self.string()
        return sec * 1_000_000_000 + nsec


@dataclass(frozen=True)
class Image:
    """sensor_msgs/Image: ``pixels`` is (height, width[, channels]) of the encoding's type, not copied."""

    stamp_ns: int
    encoding: str
    pixels: np.ndarray


_ENCODINGS = {"rgb8": ("u1", 3), "bgr8": ("u1", 3), "rgba8": ("u1", 4), "bgra8": ("u1", 4), "mono16": ("<u2", 1)}


def image(data: bytes | memoryview, what: str) -> Image:
    """Decode a sensor_msgs/Image of an encoding RealSense colour or depth uses (rgb8, bgr8, rgba8,
    bgra8, mono16 = Z16); ``what`` names the frame in errors."""
    c = _Cursor(data, what)
    stamp = c.header()
    height, width = c.take("<2I")
    encoding = c.string()
    big_endian, step = c.take("<BI")
    (n,) = c.take("<I")
    pixels = c.bytes(n)
    if encoding not in _ENCODINGS:
        raise InputError(f"{what}: image encoding {encoding!r} is not supported (need one of {', '.join(_ENCODINGS)})")
    dtype, channels = _ENCODINGS[encoding]
    row = width * channels * np.dtype(dtype).itemsize
    if big_endian or step != row or n != step * height or height == 0 or width == 0:
        raise InputError(
            f"{what}: a {width}x{height} {encoding} image with row step {step}, {n} bytes of data and "
            f"{'big' if big_endian else 'little'}-endian pixels (expected {row * height} bytes, rows of {row})"
        )
    shape = (height, width) if channels == 1 else (height, width, channels)
    return Image(stamp, encoding, np.frombuffer(pixels, dtype=dtype).reshape(shape))


@dataclass(frozen=True)
class CameraInfo:
    """sensor_msgs/CameraInfo as librealsense writes it: size, distortion model name and
    coefficients, and the 3x3 camera matrix ``K``."""

    width: int
    height: int
    model: str
    coeffs: np.ndarray
    K: np.ndarray


def camera_info(data: bytes | memoryview, what: str) -> CameraInfo:
    c = _Cursor(data, what)
    c.header()
    height, width = c.take("<2I")
    model = c.string()
    (n,) = c.take("<I")
    coeffs = np.array(c.take(f"<{n}d"), dtype=np.float64)
    K = np.array(c.take("<9d"), dtype=np.float64).reshape(3, 3)
    return CameraInfo(width, height, model, coeffs, K)


def transform(data: bytes | memoryview, what: str) -> np.ndarray:
    """geometry_msgs/Transform (translation, then the rotation as a quaternion x, y, z, w) as a 4x4
    matrix."""
    tx, ty, tz, x, y, z, w = _Cursor(data, what).take("<7d")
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
    T[:3, 3] = tx, ty, tz
    return T


def float32(data: bytes | memoryview, what: str) -> float:
    """std_msgs/Float32."""
    return float(_Cursor(data, what).take("<f")[0])


def stream_info(data: bytes | memoryview, what: str) -> tuple[int, str]:
    """realsense_msgs/StreamInfo: (fps, encoding)."""
    c = _Cursor(data, what)
    (fps,) = c.take("<I")
    return fps, c.string()


def key_value(data: bytes | memoryview, what: str) -> tuple[str, str]:
    """diagnostic_msgs/KeyValue."""
    c = _Cursor(data, what)
    return c.string(), c.string()
