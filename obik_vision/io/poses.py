"""Pose trajectories in the TUM format: ``timestamp tx ty tz qx qy qz qw`` per line.

The format of the TUM RGB-D benchmark's ground truth and of evo: seconds, metres, a unit
quaternion (scalar last); lines starting with ``#`` are comments. One file is one part's poses
in a common frame (a camera's, a motion-capture system's).
"""

from __future__ import annotations

import pathlib

import numpy as np

from obik_vision.errors import InputError

# A quaternion's norm may stray from 1 by a file's rounding (six decimals) and no more: a norm
# further off is not a rotation the file meant.
_QUAT_NORM_TOL = 1e-3


def parse_tum_trajectory(text: str, path: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(times (T,), positions (T, 3), quaternions (T, 4) x y z w) of a TUM trajectory's text.

    Raises InputError naming ``path`` and the line for a malformed line, a non-unit quaternion,
    time stamps that do not increase, or no pose at all."""
    rows = []
    for n, line in enumerate(text.splitlines(), 1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        parts = line.replace(",", " ").split()
        try:
            values = [float(v) for v in parts]
        except ValueError:
            raise InputError(f"{path}:{n}: not a number in {line!r}") from None
        if len(values) != 8 or not np.isfinite(values).all():
            raise InputError(f"{path}:{n}: expected 8 finite numbers (timestamp tx ty tz qx qy qz qw), got {line!r}")
        if abs(np.linalg.norm(values[4:]) - 1.0) > _QUAT_NORM_TOL:
            raise InputError(f"{path}:{n}: the quaternion {values[4:]} is not of unit norm")
        rows.append(values)
    if not rows:
        raise InputError(f"{path}: no pose in the file")
    a = np.asarray(rows)
    if (np.diff(a[:, 0]) <= 0).any():
        n = int(np.flatnonzero(np.diff(a[:, 0]) <= 0)[0]) + 2
        raise InputError(f"{path}: time stamps must increase (pose {n} is not later than the one before)")
    q = a[:, 4:] / np.linalg.norm(a[:, 4:], axis=1, keepdims=True)
    return a[:, 0], a[:, 1:4], q


def read_tum_trajectory(path: pathlib.Path | str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Read a TUM trajectory file (see :func:`parse_tum_trajectory`)."""
    try:
        text = pathlib.Path(path).read_text()
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"{path}: cannot read: {exc}") from None
    return parse_tum_trajectory(text, str(path))


def write_tum_trajectory(path: pathlib.Path | str, times, positions, quaternions) -> None:
    """Write a TUM trajectory: one ``timestamp tx ty tz qx qy qz qw`` line per pose."""
    lines = [f"{t:.6f} " + " ".join(f"{v:.6f}" for v in (*p, *q)) for t, p, q in zip(times, positions, quaternions)]
    pathlib.Path(path).write_text("# timestamp tx ty tz qx qy qz qw\n" + "\n".join(lines) + "\n")


def read_articulation_log(path: pathlib.Path | str) -> tuple[np.ndarray, np.ndarray]:
    """(positions (T, 3), quaternions (T, 4) x y z w) of one of Sturm et al.'s articulation logs
    (``x y z qx qy qz qw`` a line, ``door.txt`` and ``drawer.txt`` adding the part's width and
    height, which are dropped; no time stamps). InputError naming the line."""
    rows = []
    for n, line in enumerate(pathlib.Path(path).read_text().splitlines(), 1):
        if not line.strip():
            continue
        try:
            values = [float(v) for v in line.split()]
        except ValueError:
            raise InputError(f"{path}:{n}: not a number in {line!r}") from None
        if len(values) not in (7, 9):
            raise InputError(f"{path}:{n}: expected x y z qx qy qz qw (and width height), got {len(values)} numbers")
        rows.append(values[:7])
    if not rows:
        raise InputError(f"{path}: no pose in the file")
    a = np.asarray(rows)
    return a[:, :3], a[:, 3:7] / np.linalg.norm(a[:, 3:7], axis=1, keepdims=True)
