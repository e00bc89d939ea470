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
from dataclasses import replace
from typing import Any

import numpy as np

from obik_vision import __version__
from obik_vision.errors import InputError
from obik_vision.identify.types import Identification
from obik_vision.io.common import check_schema, read_json, read_npz, write_npz
from obik_vision.mechanism import (
    JOINT_TYPES,
    Actuation,
    Body,
    Camera,
    DofMatrix,
    IdentificationSummary,
    Joint,
    JointEvidence,
    Mechanism,
    Noise,
    Structure,
    node_name,
)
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


def joint_names(ident: Identification) -> list[str]:
    return [f"{node_name(j.parent)}-{node_name(j.child)}" for j in ident.structure.joints]


def mechanism_from(ident: Identification, tracks: Tracks, tracks_path: str = "") -> Mechanism:
    """The identified mechanism, as model.json will hold it."""
    st, cl, poses, traj = ident.structure, ident.clustering, ident.poses, ident.trajectory
    pair = {(p.parent, p.child): p for p in ident.pairs}
    bodies = []
    for b in range(cl.n_bodies):
        idx = np.flatnonzero(cl.labels == b)
        views = [(int(i), d) for i, d in zip(tracks.view_track, tracks.view_descriptors) if cl.labels[i] == b]
        bodies.append(
            Body(
                id=b,
                static=b in st.static_bodies,
                keypoints=idx.astype(np.int64),
                reference_positions_m=np.asarray(poses.reference[b], float),
                descriptors=np.asarray(tracks.descriptors[idx], np.uint8).reshape(-1, 32),
                # more views of the keypoints, taken along their tracks
                view_keypoint=np.array([i for i, _ in views], np.int64),
                view_descriptors=np.array([d for _, d in views], np.uint8).reshape(-1, 32),
                frames_with_pose=int(poses.valid[:, b].sum()),
            )
        )
    joints = []
    names = joint_names(ident)
    for j, jt in enumerate(st.joints):
        p = pair[(min(jt.parent, jt.child), max(jt.parent, jt.child))]
        v = traj.values[:, j]
        seen = np.isfinite(v)
        joints.append(
            Joint(
                id=j,
                name=names[j],
                parent=int(jt.parent),
                child=int(jt.child),
                type=jt.type,
                axis=np.asarray(jt.axis, float),
                pivot_m=np.asarray(jt.pivot, float) if jt.type == "revolute" else np.full(3, np.nan),
                observed_range=(float(v[seen].min()), float(v[seen].max())) if seen.any() else None,
                frames_observed=int(seen.sum()),
                alternative_parents=tuple(int(a) for a in jt.alternatives),
                decided_by=JointEvidence(
                    p.frames,
                    p.threshold,
                    np.asarray(p.sv_rotation, float),
                    np.asarray(p.sv_translation, float),
                    np.asarray(p.sv_pivot, float),
                ),
            )
        )
    intr = tracks.intrinsics
    return Mechanism(
        bodies=tuple(bodies),
        joints=tuple(joints),
        n_keypoints=tracks.n_points,
        keypoint_body=np.asarray(cl.labels, np.int64),
        noise=Noise(float(ident.sigma_m), ident.sigma_source, ident.sigma_data_m),
        camera=Camera(intr.width, intr.height, np.asarray(intr.K, float)),
        reference_frame=int(poses.reference_frame),
        reference_time_s=float(tracks.times[poses.reference_frame]),
        structure=Structure(
            kind=st.kind,
            static_bodies=tuple(int(b) for b in st.static_bodies),
            unidentified_bodies=tuple(int(b) for b in st.unidentified),
            incomplete=tuple(st.incomplete),
            chain_order=tuple(int(j.child) for j in st.joints),
        ),
        dof_matrix=DofMatrix(tuple(node_name(n) for n in range(cl.n_bodies + 1)), np.asarray(st.dof_matrix)),
        identification=IdentificationSummary(
            threshold=float(cl.threshold),
            refined=bool(traj.refined),
            rms_residual_m=float(traj.rms_residual_m),
            points_used=int(ident.stats.used.sum()),
            points_discarded=len(cl.discarded),
        ),
        notes=tuple(ident.notes),
        tracks=tracks_path,
        version=__version__,
    )


def _noise_doc(noise) -> dict[str, Any]:
    """model.json's ``noise``; ``data_sigma_m`` only where the data gave an estimate (older
    models have none, and read the same)."""
    doc: dict[str, Any] = {"sigma_m": noise.sigma_m, "source": noise.source}
    if noise.data_sigma_m is not None:
        doc["data_sigma_m"] = noise.data_sigma_m
    return doc


def model_dict(mechanism: Mechanism) -> dict[str, Any]:
    """The mechanism as a JSON-serialisable dict (model.json's layout)."""
    m = mechanism
    bodies = [
        {
            "id": b.id,
            "node": b.node,
            "static": b.static,
            "keypoints": b.keypoints.tolist(),
            "reference_positions_m": _list(b.reference_positions_m),
            "descriptors": [bytes(d).hex() for d in b.descriptors],
            # more views of the keypoints, taken along their tracks: [keypoint, hex]
            "descriptor_views": [[int(i), bytes(d).hex()] for i, d in zip(b.view_keypoint, b.view_descriptors)],
            "frames_with_pose": b.frames_with_pose,
        }
        for b in m.bodies
    ]
    joints = []
    for jt in m.joints:
        e = jt.decided_by
        joints.append(
            {
                "id": jt.id,
                "name": jt.name,
                "parent": jt.parent,
                "child": jt.child,
                "type": jt.type,
                "unit": jt.unit,
                "axis": _list(jt.axis),
                "pivot_m": _list(jt.pivot_m) if jt.revolute else None,
                "observed_range": list(jt.observed_range) if jt.observed_range is not None else None,
                "frames_observed": jt.frames_observed,
                "alternative_parents": list(jt.alternative_parents),
                "decided_by": None
                if e is None
                else {
                    "frames": e.frames,
                    "threshold": e.threshold,
                    "singular_values_rotation": _list(e.singular_values_rotation),
                    "singular_values_translation": _list(e.singular_values_translation),
                    "singular_values_pivot": _list(e.singular_values_pivot),
                },
            }
        )
    ident = m.identification
    doc = {
        "schema": MODEL_SCHEMA,
        "obik_vision_version": m.version,
        "tracks": m.tracks,
        "noise": _noise_doc(m.noise),
        "camera": {"width": m.camera.width, "height": m.camera.height, "K": m.camera.K.tolist()},
        "reference_frame": m.reference_frame,
        "reference_time_s": m.reference_time_s,
        "n_keypoints": m.n_keypoints,
        "keypoint_body": m.keypoint_body.tolist(),
        "bodies": bodies,
        "joints": joints,
        "structure": {
            "kind": m.structure.kind,
            "root": m.structure.root,
            "static_bodies": list(m.structure.static_bodies),
            "unidentified_bodies": list(m.structure.unidentified_bodies),
            "complete": m.structure.complete,
            "incomplete_because": list(m.structure.incomplete),
            "chain_order": list(m.structure.chain_order),
        },
        "dof_matrix": {"nodes": list(m.dof_matrix.nodes), "F": m.dof_matrix.F.tolist()},
        "identification": {
            "threshold": ident.threshold,
            "refined": ident.refined,
            "rms_residual_m": ident.rms_residual_m if np.isfinite(ident.rms_residual_m) else None,
            "points_used": ident.points_used,
            "points_discarded": ident.points_discarded,
        },
        "notes": list(m.notes),
    }
    if m.actuation is not None:
        a = m.actuation
        doc["actuation"] = {
            "source": a.source,
            "actuator_names": list(a.actuator_names),
            "actuator_of_joint": [int(v) for v in a.actuator_of_joint],
            "sign": [float(v) for v in a.sign],
            "clarity": [min(float(c), 1e300) for c in a.clarity],
            "response": _list(a.response),
        }
    return doc


def write_model(path: pathlib.Path, mechanism: Mechanism) -> None:
    path.write_text(json.dumps(model_dict(mechanism), indent=1, allow_nan=False) + "\n")


class _Reader:
    """Typed access to one JSON document's fields, each fault a one-line :class:`InputError`
    naming the file and the field's path (``model.json: joints[1].axis: ...``)."""

    def __init__(self, path: pathlib.Path) -> None:
        self.path = path

    def fail(self, where: str, what: str) -> InputError:
        return InputError(f"{self.path}: {where}: {what}")

    def field(self, doc: Any, key: str, where: str) -> Any:
        if not isinstance(doc, dict):
            raise self.fail(where, f"expected an object, got {type(doc).__name__}")
        if key not in doc:
            raise self.fail(f"{where}.{key}" if where else key, "missing")
        return doc[key]

    def integer(self, value: Any, where: str, lo: int | None = None, hi: int | None = None) -> int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise self.fail(where, f"expected an integer, got {value!r}")
        if (lo is not None and value < lo) or (hi is not None and value > hi):
            raise self.fail(where, f"{value} is outside [{lo}, {'...' if hi is None else hi}]")
        return int(value)

    def number(self, value: Any, where: str, lo: float | None = None, allow_null: bool = False) -> float:
        if value is None and allow_null:
            return float("nan")
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not np.isfinite(value):
            raise self.fail(where, f"expected a finite number, got {value!r}")
        if lo is not None and value < lo:
            raise self.fail(where, f"must be at least {lo}, got {value}")
        return float(value)

    def string(self, value: Any, where: str) -> str:
        if not isinstance(value, str):
            raise self.fail(where, f"expected a string, got {value!r}")
        return value

    def boolean(self, value: Any, where: str) -> bool:
        if not isinstance(value, bool):
            raise self.fail(where, f"expected true or false, got {value!r}")
        return value

    def items(self, value: Any, where: str, n: int | None = None) -> list:
        if not isinstance(value, list):
            raise self.fail(where, f"expected a list, got {type(value).__name__}")
        if n is not None and len(value) != n:
            raise self.fail(where, f"expected {n} entries, got {len(value)}")
        return value

    def vector(self, value: Any, where: str, n: int, allow_null: bool = False) -> np.ndarray:
        vals = self.items(value, where, n)
        return np.array([self.number(v, f"{where}[{i}]", allow_null=allow_null) for i, v in enumerate(vals)], float)

    def numbers(self, value: Any, where: str) -> np.ndarray:
        """Any number of finite numbers or nulls (NaN)."""
        vals = self.items(value, where)
        return np.array([self.number(v, f"{where}[{i}]", allow_null=True) for i, v in enumerate(vals)], float)

    def descriptor(self, value: Any, where: str) -> np.ndarray:
        text = self.string(value, where)
        try:
            raw = bytes.fromhex(text) if text else bytes(32)
        except ValueError as exc:
            raise self.fail(where, "expected a hexadecimal ORB descriptor") from exc
        if len(raw) != 32:
            raise self.fail(where, f"expected a 32-byte ORB descriptor, got {len(raw)} bytes")
        return np.frombuffer(raw, np.uint8)


def parse_model(doc: Any, path: pathlib.Path | str = "model.json") -> Mechanism:
    """A model.json document, every field checked (types, shapes, ranges, finiteness, indices,
    a chain whose parents come before their children), as a :class:`Mechanism`."""
    path = pathlib.Path(path)
    r = _Reader(path)
    if not isinstance(doc, dict):
        raise InputError(f"{path}: expected a JSON object, got {type(doc).__name__}")
    check_schema(path, doc.get("schema"), MODEL_SCHEMA)
    missing = [
        k
        for k in ("bodies", "joints", "structure", "noise", "camera", "reference_frame", "n_keypoints")
        if k not in doc
    ]
    if missing:
        raise InputError(f"{path}: missing {', '.join(missing)}")
    n_kp = r.integer(doc["n_keypoints"], "n_keypoints", 0)
    noise = r.field(doc, "noise", "")
    sigma = r.number(r.field(noise, "sigma_m", "noise"), "noise.sigma_m", lo=0.0)
    cam = r.field(doc, "camera", "")
    width = r.integer(r.field(cam, "width", "camera"), "camera.width", 1)
    height = r.integer(r.field(cam, "height", "camera"), "camera.height", 1)
    K = np.array(
        [
            r.vector(row, f"camera.K[{i}]", 3)
            for i, row in enumerate(r.items(r.field(cam, "K", "camera"), "camera.K", 3))
        ]
    )

    raw_bodies = r.items(doc["bodies"], "bodies")
    n_b = len(raw_bodies)
    keypoint_body = np.full(n_kp, -1, np.int64)
    if "keypoint_body" in doc:
        kb = r.items(doc["keypoint_body"], "keypoint_body", n_kp)
        keypoint_body = np.array([r.integer(v, f"keypoint_body[{i}]", -1, n_b - 1) for i, v in enumerate(kb)], np.int64)
    bodies, owner = [], np.full(n_kp, -1, np.int64)
    for b, bd in enumerate(raw_bodies):
        w = f"bodies[{b}]"
        idx = r.items(r.field(bd, "keypoints", w), f"{w}.keypoints")
        kps = np.array([r.integer(v, f"{w}.keypoints[{i}]", 0, n_kp - 1) for i, v in enumerate(idx)], np.int64)
        if (owner[kps] >= 0).any() or len(set(kps.tolist())) != len(kps):
            raise r.fail(f"{w}.keypoints", "a keypoint is listed twice (each keypoint is on one body)")
        owner[kps] = b
        refs = r.items(r.field(bd, "reference_positions_m", w), f"{w}.reference_positions_m", len(kps))
        ref = np.array([r.vector(p, f"{w}.reference_positions_m[{i}]", 3, allow_null=True) for i, p in enumerate(refs)])
        descs = bd.get("descriptors") or []
        desc = np.zeros((len(kps), 32), np.uint8)
        if descs:
            descs = r.items(descs, f"{w}.descriptors", len(kps))
            for i, h in enumerate(descs):
                desc[i] = r.descriptor(h, f"{w}.descriptors[{i}]")
        views = r.items(bd.get("descriptor_views") or [], f"{w}.descriptor_views")
        view_kp, view_desc = [], []
        for i, v in enumerate(views):
            pair_ = r.items(v, f"{w}.descriptor_views[{i}]", 2)
            kp = r.integer(pair_[0], f"{w}.descriptor_views[{i}][0]", 0, n_kp - 1)
            if kp not in set(kps.tolist()):
                raise r.fail(f"{w}.descriptor_views[{i}]", f"keypoint {kp} is not on this body")
            view_kp.append(kp)
            view_desc.append(r.descriptor(pair_[1], f"{w}.descriptor_views[{i}][1]"))
        bodies.append(
            Body(
                id=b,
                static=r.boolean(bd.get("static", False), f"{w}.static"),
                keypoints=kps,
                reference_positions_m=ref.reshape(-1, 3),
                descriptors=desc,
                view_keypoint=np.array(view_kp, np.int64),
                view_descriptors=np.array(view_desc, np.uint8).reshape(-1, 32),
                frames_with_pose=r.integer(bd.get("frames_with_pose", 0), f"{w}.frames_with_pose", 0),
            )
        )
    if "keypoint_body" in doc and (keypoint_body != owner).any():
        k = int(np.flatnonzero(keypoint_body != owner)[0])
        raise r.fail(
            "keypoint_body", f"keypoint {k} is on body {keypoint_body[k]} here and on body {owner[k]} in bodies"
        )
    keypoint_body = owner

    joints, placed = [], {0}
    for j, jd in enumerate(r.items(doc["joints"], "joints")):
        w = f"joints[{j}]"
        parent = r.integer(r.field(jd, "parent", w), f"{w}.parent", 0, n_b)
        child = r.integer(r.field(jd, "child", w), f"{w}.child", 1, n_b)
        if parent not in placed:
            raise r.fail(
                f"{w}.parent",
                f"node {parent} is not the camera (0) or the child of an earlier joint: the joints "
                "must form a chain or tree from the camera, parents first",
            )
        if child in placed:
            raise r.fail(f"{w}.child", f"node {child} already has a parent (a cycle, or two joints to one body)")
        placed.add(child)
        jtype = r.string(r.field(jd, "type", w), f"{w}.type")
        if jtype not in JOINT_TYPES:
            raise r.fail(f"{w}.type", f"{jtype!r} is not one of {', '.join(JOINT_TYPES)}")
        axis = r.vector(r.field(jd, "axis", w), f"{w}.axis", 3)
        if abs(np.linalg.norm(axis) - 1.0) > 1e-6:
            raise r.fail(f"{w}.axis", f"must be a unit vector, its norm is {np.linalg.norm(axis):.6g}")
        if jtype == "revolute":
            pivot = r.vector(r.field(jd, "pivot_m", w), f"{w}.pivot_m", 3)
        else:
            pivot = np.full(3, np.nan)
        rng_ = jd.get("observed_range")
        obs_range = None
        if rng_ is not None:
            lo, hi = r.vector(rng_, f"{w}.observed_range", 2)
            if lo > hi:
                raise r.fail(f"{w}.observed_range", f"[{lo}, {hi}] is reversed")
            obs_range = (float(lo), float(hi))
        e = jd.get("decided_by")
        evidence = None
        if e is not None:
            ew = f"{w}.decided_by"
            evidence = JointEvidence(
                r.integer(r.field(e, "frames", ew), f"{ew}.frames", 0),
                r.number(r.field(e, "threshold", ew), f"{ew}.threshold"),
                *(
                    r.numbers(r.field(e, k, ew), f"{ew}.{k}")
                    for k in ("singular_values_rotation", "singular_values_translation", "singular_values_pivot")
                ),
            )
        alts = r.items(jd.get("alternative_parents") or [], f"{w}.alternative_parents")
        joints.append(
            Joint(
                id=j,
                name=r.string(jd.get("name", f"{node_name(parent)}-{node_name(child)}"), f"{w}.name"),
                parent=parent,
                child=child,
                type=jtype,
                axis=axis,
                pivot_m=pivot,
                observed_range=obs_range,
                frames_observed=r.integer(jd.get("frames_observed", 0), f"{w}.frames_observed", 0),
                alternative_parents=tuple(
                    r.integer(a, f"{w}.alternative_parents[{i}]", 0, n_b) for i, a in enumerate(alts)
                ),
                decided_by=evidence,
            )
        )

    st = r.field(doc, "structure", "")

    def body_list(key: str) -> tuple[int, ...]:
        vals = r.items(st.get(key) or [], f"structure.{key}")
        return tuple(r.integer(v, f"structure.{key}[{i}]", 0, n_b - 1) for i, v in enumerate(vals))

    structure = Structure(
        kind=r.string(r.field(st, "kind", "structure"), "structure.kind"),
        static_bodies=body_list("static_bodies"),
        unidentified_bodies=body_list("unidentified_bodies"),
        incomplete=tuple(
            r.string(v, f"structure.incomplete_because[{i}]")
            for i, v in enumerate(r.items(st.get("incomplete_because") or [], "structure.incomplete_because"))
        ),
        chain_order=tuple(j.child for j in joints),
        root=r.string(st.get("root", "camera"), "structure.root"),
    )
    dof = doc.get("dof_matrix") or {}
    if not isinstance(dof, dict):
        raise r.fail("dof_matrix", f"expected an object, got {type(dof).__name__}")
    F_rows = r.items(dof.get("F", [[0] * (n_b + 1) for _ in range(n_b + 1)]), "dof_matrix.F", n_b + 1)
    F = np.array(
        [
            [
                r.integer(v, f"dof_matrix.F[{i}][{k}]", 0)
                for k, v in enumerate(r.items(row, f"dof_matrix.F[{i}]", n_b + 1))
            ]
            for i, row in enumerate(F_rows)
        ],
        np.int64,
    ).reshape(n_b + 1, n_b + 1)
    nodes = tuple(
        r.string(v, "dof_matrix.nodes")
        for v in r.items(dof.get("nodes", [node_name(n) for n in range(n_b + 1)]), "dof_matrix.nodes", n_b + 1)
    )
    idn = doc.get("identification") or {}
    if not isinstance(idn, dict):
        raise r.fail("identification", f"expected an object, got {type(idn).__name__}")
    summary = IdentificationSummary(
        threshold=r.number(idn.get("threshold", 0.0), "identification.threshold"),
        refined=r.boolean(idn.get("refined", False), "identification.refined"),
        rms_residual_m=r.number(idn.get("rms_residual_m"), "identification.rms_residual_m", allow_null=True),
        points_used=r.integer(idn.get("points_used", 0), "identification.points_used", 0),
        points_discarded=r.integer(idn.get("points_discarded", 0), "identification.points_discarded", 0),
    )
    moving = {j.child_body for j in joints}
    if moving & set(structure.static_bodies):
        b = min(moving & set(structure.static_bodies))
        raise r.fail("structure.static_bodies", f"body {b} is static and the child of a joint")
    for b, bd in enumerate(raw_bodies):  # the body's own flag, where it has one, agrees with the structure
        if "static" in bd and bodies[b].static != (b in structure.static_bodies):
            raise r.fail(f"bodies[{b}].static", f"is {bodies[b].static}, structure.static_bodies says otherwise")
        bodies[b] = replace(bodies[b], static=b in structure.static_bodies)
    names = [j.name for j in joints]
    if len(set(names)) != len(names):
        raise r.fail("joints[].name", f"two joints share a name: {names}")
    for j in joints:
        if j.child in j.alternative_parents:
            raise r.fail(f"joints[{j.id}].alternative_parents", f"holds the joint's own child {j.child}")
    mech = Mechanism(
        bodies=tuple(bodies),
        joints=tuple(joints),
        n_keypoints=n_kp,
        keypoint_body=keypoint_body,
        noise=Noise(
            sigma,
            r.string(noise.get("source", "given"), "noise.source"),
            None
            if noise.get("data_sigma_m") is None
            else r.number(noise["data_sigma_m"], "noise.data_sigma_m", lo=0.0),
        ),
        camera=Camera(width, height, K),
        reference_frame=r.integer(doc["reference_frame"], "reference_frame", 0),
        reference_time_s=r.number(doc.get("reference_time_s", 0.0), "reference_time_s"),
        structure=structure,
        dof_matrix=DofMatrix(nodes, F),
        identification=summary,
        notes=tuple(r.string(v, "notes") for v in r.items(doc.get("notes") or [], "notes")),
        tracks=r.string(doc.get("tracks", ""), "tracks"),
        version=r.string(doc.get("obik_vision_version", ""), "obik_vision_version"),
    )
    if doc.get("actuation") is not None:
        mech = replace(mech, actuation=_parse_actuation(r, doc["actuation"], len(joints)))
    return mech


def _parse_actuation(r: _Reader, doc: Any, n_joints: int) -> Actuation:
    w = "actuation"
    names = tuple(
        r.string(v, f"{w}.actuator_names") for v in r.items(r.field(doc, "actuator_names", w), f"{w}.actuator_names")
    )
    n_a = len(names)
    act = r.items(r.field(doc, "actuator_of_joint", w), f"{w}.actuator_of_joint", n_joints)
    resp = r.items(r.field(doc, "response", w), f"{w}.response", n_a)
    return Actuation(
        source=r.string(doc.get("source", ""), f"{w}.source"),
        actuator_names=names,
        actuator_of_joint=np.array(
            [r.integer(a, f"{w}.actuator_of_joint[{j}]", -1, n_a - 1) for j, a in enumerate(act)], np.int64
        ),
        sign=_signs(r, r.vector(r.field(doc, "sign", w), f"{w}.sign", n_joints), f"{w}.sign"),
        clarity=r.vector(r.field(doc, "clarity", w), f"{w}.clarity", n_joints),
        response=np.array(
            [r.vector(row, f"{w}.response[{i}]", n_joints, allow_null=True) for i, row in enumerate(resp)]
        ).reshape(n_a, n_joints),
    )


def _signs(r: _Reader, sign: np.ndarray, where: str) -> np.ndarray:
    if not np.isin(sign, (-1.0, 0.0, 1.0)).all():
        raise r.fail(where, f"each sign is -1, 0 (undecided) or +1, got {sign.tolist()}")
    return sign


def read_model(path: pathlib.Path | str) -> Mechanism:
    """A model.json, parsed and checked once (:func:`parse_model`)."""
    path = pathlib.Path(path)
    return parse_model(read_json(path), path)


def joint_columns(names: list[str], joints) -> dict[str, np.ndarray]:
    """What every ``joints.npz`` says of its columns: ``joint_names``, ``joint_types``,
    ``joint_parent`` and ``joint_child`` (nodes), from joints with ``type``, ``parent``, ``child``."""
    return {
        "joint_names": np.array(names, dtype=str),
        "joint_types": np.array([j.type for j in joints], dtype=str),
        "joint_parent": np.array([j.parent for j in joints], np.int64),
        "joint_child": np.array([j.child for j in joints], np.int64),
    }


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
        **joint_columns(joint_names(ident), st.joints),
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


def with_actuation(mechanism: Mechanism, mapping, actuator_names: list[str], source: str) -> Mechanism:
    """``mechanism`` with its :class:`Actuation`: which actuator drives each joint and its sign
    (an optional section of ``obik.model/1``; readers that do not know it ignore it):
    ``actuator_names`` (A,), per model joint ``actuator_of_joint`` (-1: undecided, not servoed),
    ``sign`` (+1/-1, 0 undecided) and ``clarity`` (the best assignment's score over the best one
    that gives the joint another actuator), ``response`` (A, J) joint motion per unit input, and
    ``source`` (how it was found: probing)."""
    return replace(
        mechanism,
        actuation=Actuation(
            source=source,
            actuator_names=tuple(actuator_names),
            actuator_of_joint=np.asarray(mapping.actuator_of_joint, np.int64),
            sign=np.asarray(mapping.sign, float),
            clarity=np.minimum(np.asarray(mapping.clarity, float), 1e300),
            response=np.asarray(mapping.response, float),
        ),
    )


def read_actuation(mechanism: Mechanism, actuator_names: list[str]):
    """The mechanism's stored actuator mapping, or None when it has none or it names other actuators."""
    from obik_vision.control.mapping import ActuatorMapping

    a = mechanism.actuation
    if a is None or list(a.actuator_names) != list(actuator_names):
        return None
    return ActuatorMapping(a.actuator_of_joint.copy(), a.sign.copy(), a.clarity.copy(), a.response.copy())
