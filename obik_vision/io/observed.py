"""Joint values read from a camera by obik-observe: ``joints.npz`` (schema ``obik.joints/1``, the
same schema identification's joint values use, with the run-time fields added) and
``joints.csv`` for spreadsheets and plots."""

from __future__ import annotations

import csv
import pathlib

import numpy as np

from obik_vision.io.common import write_npz
from obik_vision.io.model import JOINTS_SCHEMA, joint_columns
from obik_vision.mechanism import Mechanism
from obik_vision.observe.stream import ObservedJoints


def write_observed_joints(path: pathlib.Path, mechanism: Mechanism, joints: ObservedJoints, **meta) -> None:
    """``joints.npz``: ``values`` (T, J) rad or m, NaN where not seen; ``times`` (T,) s;
    ``frame_index`` (T,); ``observed`` (T, J) bool; ``velocities`` (T, J) rad/s or m/s;
    ``body_points`` (T, B) inliers and ``body_residual_m`` (T, B) RMS residual per body;
    ``latency_s`` (T,); per joint its ``joint_names``, ``joint_types``, ``joint_parent`` and
    ``joint_child`` node; ``meta`` as given."""
    write_npz(
        path,
        JOINTS_SCHEMA,
        values=joints.values,
        times=joints.times,
        frame_index=joints.frame_index,
        observed=joints.observed,
        velocities=joints.velocities,
        body_points=joints.body_points,
        body_residual_m=joints.body_residual_m,
        latency_s=joints.latency_s,
        **joint_columns(mechanism.joint_names, mechanism.joints),
        **meta,
    )


def write_observed_csv(path: pathlib.Path, mechanism: Mechanism, joints: ObservedJoints) -> None:
    """One row a frame: ``frame``, ``time_s``, then per joint its value and velocity in SI units
    (the unit in the column name) and whether it was seen; an unseen value is an empty cell."""
    header = ["frame", "time_s"]
    for j in mechanism.joints:
        header += [f"{j.name}_{j.unit}", f"{j.name}_{j.unit}_per_s", f"{j.name}_observed"]
    header.append("latency_ms")

    def cell(v: float) -> str:
        return "" if not np.isfinite(v) else repr(float(v))

    with path.open("w", newline="") as fh:
        out = csv.writer(fh)
        out.writerow(header)
        for k in range(len(joints.times)):
            row = [str(int(joints.frame_index[k])), repr(float(joints.times[k]))]
            for j in range(len(mechanism.joints)):
                row += [cell(joints.values[k, j]), cell(joints.velocities[k, j]), str(int(joints.observed[k, j]))]
            row.append(f"{1000 * joints.latency_s[k]:.3f}")
            out.writerow(row)
