"""``model.json`` (schema ``obik.model/1``), ``joints.npz`` (``obik.joints/1``) and noise
calibrations (``obik.noise/1``).

model.json holds everything the run-time observer needs to turn a new frame into joint values:
the bodies with their keypoints (indices into the tracks, reference positions, ORB
descriptors), the joints (parent, child, type, axis, pivot or direction, observed range, the
singular values that decided them), the structure, the DoF matrix F, the noise and the camera.
Node numbering: node 0 is the camera (the static ground), node b + 1 is body b.
"""

from __future__ import annotations

import json
import pathlib
from typing import Any

import numpy as np

from obik_vision import __version__
from obik_vision.errors import InputError
from obik_vision.identify.types import Identification
from obik_vision.io.common import check_schema, read_json, read_npz, write_npz
from obik_vision.tracks import Tracks

MODEL_SCHEMA = "obik.model/1"
JOINTS_SCHEMA = "obik.joints/1"
NOISE_SCHEMA = "obik.noise/1"


def _list(a) -> Any:
    """JSON-ready list with NaN as null."""
    arr = np.asarray(a, float)
    return (
        [None if not np.isfinite(v) else float(v) for v in arr.reshape(-1)]
        if arr.ndim == 1
        else [_list(r) for r in arr]
    )


def node_name(node: int) -> str:
    return "camera" if node == 0 else f"body{node - 1}"


def joint_names(ident: Identification) -> list[str]:
    return [f"{node_name(j.parent)}-{node_name(j.child)}" for j in ident.structure.joints]


def model_dict(ident: Identification, tracks: Tracks, tracks_path: str = "") -> dict[str, Any]:
    """The model as a JSON-serialisable dict."""
    st, cl, poses, traj = ident.structure, ident.clustering, ident.poses, ident.trajectory
    pair = {(p.parent, p.child): p for p in ident.pairs}
    bodies = []
    for b in range(cl.n_bodies):
        idx = np.flatnonzero(cl.labels == b)
        bodies.append(
            {
                "id": b,
                "node": b + 1,
                "static": b in st.static_bodies,
                "keypoints": idx.tolist(),
                "reference_positions_m": _list(poses.reference[b]),
                "descriptors": [bytes(d).hex() for d in tracks.descriptors[idx]],
                # more views of the keypoints, taken along their tracks: [keypoint, hex]
                "descriptor_views": [
                    [int(i), bytes(d).hex()]
                    for i, d in zip(tracks.view_track, tracks.view_descriptors)
                    if cl.labels[i] == b
                ],
                "frames_with_pose": int(poses.valid[:, b].sum()),
            }
        )
    joints = []
    names = joint_names(ident)
    for j, jt in enumerate(st.joints):
        p = pair[(min(jt.parent, jt.child), max(jt.parent, jt.child))]
        v = traj.values[:, j]
        seen = np.isfinite(v)
        joints.append(
            {
                "id": j,
                "name": names[j],
                "parent": jt.parent,
                "child": jt.child,
                "type": jt.type,
                "unit": "rad" if jt.type == "revolute" else "m",
                "axis": _list(jt.axis),
                "pivot_m": _list(jt.pivot) if jt.type == "revolute" else None,
                "observed_range": [float(v[seen].min()), float(v[seen].max())] if seen.any() else None,
                "frames_observed": int(seen.sum()),
                "alternative_parents": list(jt.alternatives),
                "decided_by": {
                    "frames": p.frames,
                    "threshold": p.threshold,
                    "singular_values_rotation": _list(p.sv_rotation),
                    "singular_values_translation": _list(p.sv_translation),
                    "singular_values_pivot": _list(p.sv_pivot),
                },
            }
        )
    intr = tracks.intrinsics
    return {
        "schema": MODEL_SCHEMA,
        "obik_vision_version": __version__,
        "tracks": tracks_path,
        "noise": {"sigma_m": ident.sigma_m, "source": ident.sigma_source},
        "camera": {"width": intr.width, "height": intr.height, "K": intr.K.tolist()},
        "reference_frame": poses.reference_frame,
        "reference_time_s": float(tracks.times[poses.reference_frame]),
        "n_keypoints": tracks.n_points,
        "keypoint_body": cl.labels.tolist(),
        "bodies": bodies,
        "joints": joints,
        "structure": {
            "kind": st.kind,
            "root": "camera",
            "static_bodies": list(st.static_bodies),
            "unidentified_bodies": list(st.unidentified),
            "chain_order": [j.child for j in st.joints],
        },
        "dof_matrix": {"nodes": [node_name(n) for n in range(cl.n_bodies + 1)], "F": st.dof_matrix.tolist()},
        "identification": {
            "threshold": cl.threshold,
            "refined": traj.refined,
            "rms_residual_m": traj.rms_residual_m if np.isfinite(traj.rms_residual_m) else None,
            "points_used": int(ident.stats.used.sum()),
            "points_discarded": len(cl.discarded),
        },
        "notes": list(ident.notes),
    }


def write_model(path: pathlib.Path, ident: Identification, tracks: Tracks, tracks_path: str = "") -> None:
    path.write_text(json.dumps(model_dict(ident, tracks, tracks_path), indent=1) + "\n")


def read_model(path: pathlib.Path | str) -> dict[str, Any]:
    """A model.json, schema-checked, with its required sections."""
    path = pathlib.Path(path)
    doc = read_json(path)
    check_schema(path, doc.get("schema"), MODEL_SCHEMA)
    missing = [k for k in ("bodies", "joints", "structure", "noise", "camera", "reference_frame") if k not in doc]
    if missing:
        raise InputError(f"{path}: missing {', '.join(missing)}")
    return doc


def write_joints(path: pathlib.Path, ident: Identification) -> None:
    """``joints.npz``: values (T, J) NaN where unobservable, closed_form (T, J), times (T,),
    body poses T_cam_from_ref (T, B, 4, 4) with pose_valid (T, B), and per joint its
    name, type, parent and child node."""
    st, traj, poses = ident.structure, ident.trajectory, ident.poses
    write_npz(
        path,
        JOINTS_SCHEMA,
        values=traj.values,
        closed_form=traj.closed_form,
        times=traj.times,
        T_cam_from_ref=poses.T_cam_from_ref,
        pose_valid=poses.valid,
        joint_names=np.array(joint_names(ident), dtype=str),
        joint_types=np.array([j.type for j in st.joints], dtype=str),
        joint_parent=np.array([j.parent for j in st.joints], np.int64),
        joint_child=np.array([j.child for j in st.joints], np.int64),
    )


def read_joints(path: pathlib.Path | str) -> dict[str, np.ndarray]:
    return read_npz(path, JOINTS_SCHEMA, ("values", "times", "joint_names", "joint_types"))


def read_noise_calibration(path: pathlib.Path | str) -> float:
    """Sigma per axis (metres) from a noise calibration file ``{"schema": "obik.noise/1", "sigma_m": ...}``:
    a positive, finite number (identification's thresholds are multiples of it)."""
    from obik_vision.io.common import json_number

    path = pathlib.Path(path)
    doc = read_json(path)
    check_schema(path, doc.get("schema"), NOISE_SCHEMA)
    if "sigma_m" not in doc:
        raise InputError(f"{path}: needs a number sigma_m (metres)")
    return json_number(f"{path}: sigma_m (metres)", doc["sigma_m"], 0.0, above=True)


DEPTH_NOISE_SCHEMA = "obik.depthnoise/1"

# Each entry of a depth noise model: (integer?, minimum, above the minimum?, maximum)
_DEPTH_NOISE_FIELDS = {
    "subpixel": (False, 0.0, False, None),
    "baseline_m": (False, 0.0, True, None),
    "focal_px": (False, 0.0, True, None),
    "depth_unit_m": (False, 0.0, False, None),
    "correlation_px": (False, 0.0, False, None),
    "edge_jump_m": (False, 0.0, True, None),
    "edge_hole_px": (True, 0, False, 1000),
    "dark_threshold": (True, 0, False, 255),
    "dark_hole_prob": (False, 0.0, False, 1.0),
}


def read_depth_noise(path: pathlib.Path | str):
    """A depth noise model (``obik.depthnoise/1``, e.g. ``calib/d435.json``) for the simulated camera:
    every entry a number in its range (see :class:`~obik_vision.sim.depth_noise.DepthNoiseModel`)."""
    from obik_vision.io.common import json_int, json_number
    from obik_vision.sim.depth_noise import DepthNoiseModel

    path = pathlib.Path(path)
    doc = read_json(path)
    check_schema(path, doc.get("schema"), DEPTH_NOISE_SCHEMA)
    fields = set(DepthNoiseModel.__dataclass_fields__)
    unknown = set(doc) - fields - {"schema", "comment"}
    if unknown:
        raise InputError(f"{path}: unknown entries {', '.join(sorted(unknown))}")
    values: dict[str, Any] = {}
    for key, value in doc.items():
        if key == "name":
            if not isinstance(value, str):
                raise InputError(f"{path}: name: expected a string, got {value!r}")
            values[key] = value
        elif key in _DEPTH_NOISE_FIELDS:
            integer, low, above, high = _DEPTH_NOISE_FIELDS[key]
            where = f"{path}: {key}"
            values[key] = json_int(where, value, low, high) if integer else json_number(where, value, low, above)
            if high is not None and values[key] > high:
                raise InputError(f"{where}: expected at most {high:g}, got {value!r}")
    model = DepthNoiseModel(**values)
    if not np.isfinite(model.coefficient_per_m):
        raise InputError(f"{path}: subpixel, focal_px and baseline_m give no finite depth noise coefficient")
    return model


def read_depth_coefficient(path: pathlib.Path | str) -> float:
    """The depth noise coefficient c (``sigma_z = c z^2``, 1/m) of a camera, for the tracker: from a
    depth noise model (``obik.depthnoise/1``, the camera's specification) or from a noise
    calibration (``obik.noise/1``, measured by ``obik-calibrate-noise``)."""
    from obik_vision.io.common import json_number

    path = pathlib.Path(path)
    doc = read_json(path)
    if doc.get("schema") == DEPTH_NOISE_SCHEMA:
        return float(read_depth_noise(path).coefficient_per_m)
    check_schema(path, doc.get("schema"), NOISE_SCHEMA)
    if "depth_coefficient_per_m" not in doc:
        raise InputError(f"{path}: needs a non-negative number depth_coefficient_per_m (1/m)")
    return json_number(f"{path}: depth_coefficient_per_m (1/m)", doc["depth_coefficient_per_m"], 0.0)


def write_noise_calibration(path: pathlib.Path, doc: dict) -> None:
    """A noise calibration (``obik.noise/1``): ``sigma_m`` and what it was measured from (written
    atomically: a reader never finds half a file)."""
    from obik_vision.io.common import write_json

    write_json(path, {"schema": NOISE_SCHEMA, **doc})


def with_actuation(model: dict[str, Any], mapping, actuator_names: list[str], source: str) -> dict[str, Any]:
    """``model`` with an ``actuation`` section: which actuator drives each joint and its sign.

    An optional section of ``obik.model/1`` (readers that do not know it ignore it):
    ``actuator_names`` (A,), per model joint ``actuator_of_joint`` (-1: undecided, not servoed),
    ``sign`` (+1/-1, 0 undecided) and ``clarity`` (the best assignment's score over the best one
    that gives the joint another actuator), ``response`` (A, J) joint motion per unit input, and
    ``source`` (how it was found: probing).
    """
    return {
        **model,
        "actuation": {
            "source": source,
            "actuator_names": list(actuator_names),
            "actuator_of_joint": [int(a) for a in mapping.actuator_of_joint],
            "sign": [float(s) for s in mapping.sign],
            "clarity": [min(float(c), 1e300) for c in mapping.clarity],
            "response": _list(mapping.response),
        },
    }


def read_actuation(path: pathlib.Path | str, model: dict[str, Any], actuator_names: list[str]):
    """The model's stored actuator mapping, or None when it has none or it names other actuators."""
    from obik_vision.control.mapping import ActuatorMapping

    doc = model.get("actuation")
    if doc is None or list(doc.get("actuator_names", [])) != list(actuator_names):
        return None
    try:
        act = np.asarray(doc["actuator_of_joint"], int)
        mapping = ActuatorMapping(
            act,
            np.asarray(doc["sign"], float),
            np.asarray(doc["clarity"], float),
            np.asarray([[np.nan if v is None else v for v in row] for row in doc["response"]], float),
        )
    except (KeyError, TypeError, ValueError) as exc:
        raise InputError(f"{path}: actuation: {exc}") from exc
    n_j = len(model["joints"])
    if act.shape != (n_j,) or mapping.sign.shape != (n_j,) or act.max(initial=-1) >= len(actuator_names):
        raise InputError(f"{path}: actuation: expected one actuator (or -1) per joint ({n_j}), got {act.tolist()}")
    return mapping
