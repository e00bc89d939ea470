"""The index of a ROS bag (format 2.0), read without decompressing it.

RealSense ``.bag`` files are ROS bags. Open3D reads their frames but says nothing about a file it
cannot open and hides the frames' times (its playback position runs about a frame ahead and
returns to 0 at the end). The index, at the end of the file and never compressed, names every
stream (topic) and gives the recording time of every message, so reading it tells a truncated or
corrupt file from a file without a colour stream, and gives each colour frame's real time.

Layout (http://wiki.ros.org/Bags/Format/2.0): the line ``#ROSBAG V2.0``, a bag header record
(``index_pos``, ``conn_count``, ``chunk_count``), chunk records each followed by index-data
records (per topic: time and offset of each of its messages in the chunk), then at
``index_pos`` the connection records and the chunk-info records. A record is a 4-byte header
length, header fields (4-byte length, ``name=value``), a 4-byte data length and the data.
"""

from __future__ import annotations

import pathlib
import struct
from dataclasses import dataclass
from typing import BinaryIO

import numpy as np

from obik_vision.errors import InputError

MAGIC = b"#ROSBAG V2.0\n"
_OP_MESSAGE_INDEX, _OP_CHUNK, _OP_CONNECTION, _OP_CHUNK_INFO = 0x04, 0x05, 0x07, 0x06
_MAX_HEADER = 1 << 20  # bytes: a header longer than this is corruption, not data


class _CorruptError(Exception):
    """Internal: the bytes do not parse as a bag; turned into one InputError by :func:`read_bag_index`."""


@dataclass(frozen=True)
class BagIndex:
    """What a bag's index says.

    Attributes
    ----------
    topics : tuple of str
        Every connection's topic, in connection order.
    message_times_ns : dict of str to (M,) int64
        Per topic, the recording time of each of its messages, nanoseconds, in time order.
    """

    topics: tuple[str, ...]
    message_times_ns: dict[str, np.ndarray]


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


def _connections(fh: BinaryIO, count: int) -> dict[int, str]:
    conns = {}
    for _ in range(count):
        header, _ = _read_record(fh, with_data=False)
        if _op(header) != _OP_CONNECTION:
            raise _CorruptError("corrupt index: expected a connection record")
        conns[_u32(header, "conn")] = header.get("topic", b"").decode("utf-8", "replace")
    return conns


def _chunk_positions(fh: BinaryIO, count: int) -> list[int]:
    positions = []
    for _ in range(count):
        header, _ = _read_record(fh, with_data=False)
        if _op(header) != _OP_CHUNK_INFO:
            raise _CorruptError("corrupt index: expected a chunk-info record")
        positions.append(_u64(header, "chunk_pos"))
    return positions


def _chunk_message_times(fh: BinaryIO, chunk_pos: int, end: int, times: dict[int, list[int]]) -> None:
    """Append the message times (ns) listed in the index-data records after the chunk at ``chunk_pos``."""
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
        entries = np.frombuffer(data, dtype=np.dtype([("sec", "<u4"), ("nsec", "<u4"), ("offset", "<u4")]))
        stamps = entries["sec"].astype(np.int64) * 1_000_000_000 + entries["nsec"].astype(np.int64)
        times.setdefault(_u32(header, "conn"), []).extend(stamps.tolist())


def read_bag_index(path: pathlib.Path) -> BagIndex:
    """Topics and message times of a ROS bag.

    Parameters
    ----------
    path : pathlib.Path
        A ROS bag 2.0 file (a RealSense ``.bag``).

    Returns
    -------
    BagIndex

    Raises
    ------
    InputError
        Naming the file and the fault: not a bag, truncated, no index, corrupt.
    """
    try:
        size = path.stat().st_size
        with path.open("rb") as fh:
            index_pos, n_conns, n_chunks = _bag_header(fh, size)
            fh.seek(index_pos)
            conns = _connections(fh, n_conns)
            chunk_positions = _chunk_positions(fh, n_chunks)
            times: dict[int, list[int]] = {}
            for pos in chunk_positions:
                _chunk_message_times(fh, pos, index_pos, times)
    except _CorruptError as exc:
        raise InputError(f"{path}: not a readable RealSense .bag: {exc}") from exc
    except (OSError, struct.error) as exc:
        raise InputError(f"{path}: not a readable RealSense .bag: {exc}") from exc
    by_topic: dict[str, np.ndarray] = {}
    for conn, topic in conns.items():
        stamps = np.sort(np.asarray(times.get(conn, []), dtype=np.int64))
        by_topic[topic] = np.concatenate([by_topic[topic], stamps]) if topic in by_topic else stamps
    return BagIndex(tuple(conns.values()), {t: np.sort(s) for t, s in by_topic.items()})
