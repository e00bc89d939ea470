"""Tiny RealSense ``.bag`` files for tests, written from scratch (ROS bag 2.0, uncompressed).

librealsense checks each topic's message type and md5sum, so the connection records (type,
md5sum, message definition) are taken from a real recording's index; every message is made
here: device and sensor info, stream info, camera info, extrinsics, depth units and the images.
"""

from __future__ import annotations

import bz2
import pathlib
import struct

import lz4.frame
import numpy as np

COLOUR = "/device_0/sensor_1/Color_0"
DEPTH = "/device_0/sensor_0/Depth_0"
_NEEDED = (
    "/file_version",
    "/device_0/info",
    "/device_0/sensor_0/info",
    "/device_0/sensor_1/info",
    f"{DEPTH}/info",
    f"{COLOUR}/info",
    f"{DEPTH}/info/camera_info",
    f"{COLOUR}/info/camera_info",
    f"{DEPTH}/tf/0",
    f"{COLOUR}/tf/0",
    "/device_0/sensor_0/option/Depth Units/value",
    f"{DEPTH}/image/data",
    f"{COLOUR}/image/data",
)


def _fields(raw: bytes) -> dict[str, bytes]:
    out, i = {}, 0
    while i < len(raw):
        (n,) = struct.unpack_from("<I", raw, i)
        name, value = raw[i + 4 : i + 4 + n].split(b"=", 1)
        out[name.decode()] = value
        i += 4 + n
    return out


def _read_record(fh) -> tuple[dict[str, bytes], bytes]:
    (n,) = struct.unpack("<I", fh.read(4))
    header = _fields(fh.read(n))
    (m,) = struct.unpack("<I", fh.read(4))
    return header, fh.read(m)


def real_connections(bag: pathlib.Path) -> dict[str, bytes]:
    """Topic -> connection data (type, md5sum, definition) from a real bag's uncompressed index."""
    with bag.open("rb") as fh:
        fh.seek(13)
        header, _ = _read_record(fh)
        (index_pos,) = struct.unpack("<Q", header["index_pos"])
        (count,) = struct.unpack("<I", header["conn_count"])
        fh.seek(index_pos)
        return {h["topic"].decode(): d for h, d in (_read_record(fh) for _ in range(count))}


def _encode_fields(fields: dict[str, bytes]) -> bytes:
    return b"".join(struct.pack("<I", len(k) + 1 + len(v)) + k.encode() + b"=" + v for k, v in fields.items())


def _record(fields: dict[str, bytes], data: bytes) -> bytes:
    head = _encode_fields(fields)
    return struct.pack("<I", len(head)) + head + struct.pack("<I", len(data)) + data


def _time(ns: int) -> bytes:
    return struct.pack("<II", ns // 1_000_000_000, ns % 1_000_000_000)


def write_bag(
    path: pathlib.Path, connections: dict[str, bytes], messages: list[tuple[str, int, bytes]], compression: str = "none"
) -> None:
    """A one-chunk indexed bag of ``(topic, time ns, payload)`` messages; the chunk ``none``, ``bz2``
    or ``lz4`` compressed (lz4's frame format, as ROS's roslz4 writes it)."""
    topics = sorted({t for t, _, _ in messages})
    conn_id = {t: i for i, t in enumerate(topics)}

    def conn_record(t: str) -> bytes:
        return _record({"op": b"\x07", "conn": struct.pack("<I", conn_id[t]), "topic": t.encode()}, connections[t])

    chunk, index = b"".join(conn_record(t) for t in topics), {}
    for topic, ns, payload in sorted(messages, key=lambda m: m[1]):
        index.setdefault(topic, []).append((ns, len(chunk)))
        chunk += _record({"op": b"\x02", "conn": struct.pack("<I", conn_id[topic]), "time": _time(ns)}, payload)
    packed = {"none": bytes, "bz2": bz2.compress, "lz4": lz4.frame.compress}[compression](chunk)
    body = _record({"op": b"\x05", "compression": compression.encode(), "size": struct.pack("<I", len(chunk))}, packed)
    for topic, entries in index.items():
        fields = {"op": b"\x04", "ver": struct.pack("<I", 1), "conn": struct.pack("<I", conn_id[topic])}
        fields["count"] = struct.pack("<I", len(entries))
        body += _record(fields, b"".join(_time(ns) + struct.pack("<I", off) for ns, off in entries))
    chunk_pos = 13 + 4096
    times = [ns for _, ns, _ in messages]
    info = {"op": b"\x06", "ver": struct.pack("<I", 1), "chunk_pos": struct.pack("<Q", chunk_pos)}
    info.update(start_time=_time(min(times)), end_time=_time(max(times)), count=struct.pack("<I", len(index)))
    tail = b"".join(conn_record(t) for t in topics)
    tail += _record(info, b"".join(struct.pack("<II", conn_id[t], len(e)) for t, e in index.items()))
    head = _encode_fields(
        {
            "op": b"\x03",
            "index_pos": struct.pack("<Q", chunk_pos + len(body)),
            "conn_count": struct.pack("<I", len(topics)),
            "chunk_count": struct.pack("<I", 1),
        }
    )
    pad = 4096 - 8 - len(head)  # the bag header record is padded to 4096 bytes
    header = struct.pack("<I", len(head)) + head + struct.pack("<I", pad) + b" " * pad
    path.write_bytes(b"#ROSBAG V2.0\n" + header + body + tail)


def _string(text: str) -> bytes:
    return struct.pack("<I", len(text)) + text.encode()


def _header(seq: int, ns: int) -> bytes:
    return struct.pack("<III", seq, ns // 1_000_000_000, ns % 1_000_000_000) + _string("0")


def _camera_info(width: int, height: int, K: list[float]) -> bytes:
    P = [K[0], 0, K[2], 0, 0, K[4], K[5], 0, 0, 0, 1, 0]
    return (
        _header(0, 0)
        + struct.pack("<II", height, width)
        + _string("Brown Conrady")
        + struct.pack("<I5d", 5, *[0.0] * 5)
        + struct.pack("<9d", *K)
        + struct.pack("<9d", 1, 0, 0, 0, 1, 0, 0, 0, 1)
        + struct.pack("<12d", *P)
        + struct.pack("<6IB", 0, 0, 0, 0, 0, 0, 0)
    )


def _image(seq: int, ns: int, encoding: str, array: np.ndarray) -> bytes:
    data = np.ascontiguousarray(array).tobytes()
    h, w = array.shape[:2]
    return (
        _header(seq, ns)
        + struct.pack("<II", h, w)
        + _string(encoding)
        + struct.pack("<BII", 0, len(data) // h, len(data))
        + data
    )


def made_up_connections() -> dict[str, bytes]:
    """Connection records for every topic a synthetic bag has, with made-up types and md5sums:
    enough for this package's reader (which checks neither), not for librealsense."""
    topics = [*_NEEDED, f"{COLOUR}/info", f"{COLOUR}/info/camera_info", f"{COLOUR}/tf/0"]
    return {
        t: _encode_fields({"topic": t.encode(), "type": b"made/Up", "md5sum": b"0" * 32, "message_definition": b""})
        for t in topics
    }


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
) -> pathlib.Path:
    """A RealSense bag of ``len(times_s)`` frames recorded at ``times_s`` (seconds from the start),
    with the connection records of ``real_bag`` (None: made up, for this package's reader only).

    Frame k: colour (k, 2k, 3k) everywhere (RGB), depth 1000 + k units of 1 mm everywhere (none
    recorded for the frames in ``depth_missing``).
    """
    connections = real_connections(real_bag) if real_bag is not None else made_up_connections()
    K = [0.9 * width, 0.0, width / 2 - 0.5, 0.0, 0.9 * width, height / 2 - 0.5, 0.0, 0.0, 1.0]
    t0 = 1  # ROS time 0 is invalid: static messages go at 1 ns
    msgs = [
        ("/file_version", t0, struct.pack("<I", 3)),
        ("/device_0/info", t0, _string("Name") + _string("Intel RealSense D435")),
        ("/device_0/info", t0, _string("Serial Number") + _string("000000000000")),
        ("/device_0/sensor_0/info", t0, _string("Name") + _string("Stereo Module")),
        ("/device_0/sensor_1/info", t0, _string("Name") + _string("RGB Camera")),
        ("/device_0/sensor_0/option/Depth Units/value", t0, struct.pack("<f", 0.001)),
        (f"{DEPTH}/info", t0, struct.pack("<I", fps) + _string("mono16") + b"\x00"),
        (f"{DEPTH}/info/camera_info", t0, _camera_info(width, height, K)),
        (f"{DEPTH}/tf/0", t0, struct.pack("<7d", 0, 0, 0, 0, 0, 0, 1)),
    ]
    if colour:
        msgs += [
            (f"{COLOUR}/info", t0, struct.pack("<I", fps) + _string("rgb8") + b"\x00"),
            (f"{COLOUR}/info/camera_info", t0, _camera_info(width, height, K)),
            (f"{COLOUR}/tf/0", t0, struct.pack("<7d", 0, 0, 0, 0, 0, 0, 1)),
        ]
    for k, t in enumerate(times_s):
        ns = 1_000_000 + round(t * 1e9)
        if k not in depth_missing:
            depth = np.full((height, width), 1000 + k, "<u2")
            msgs.append((f"{DEPTH}/image/data", ns, _image(200 + k, ns, "mono16", depth)))
        if colour:
            rgb = np.empty((height, width, 3), np.uint8)
            rgb[:] = (k, 2 * k, 3 * k)
            msgs.append((f"{COLOUR}/image/data", ns, _image(100 + k, ns, "rgb8", rgb)))
    write_bag(path, connections, msgs, compression)
    return path
