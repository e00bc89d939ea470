"""Stable body numbering: the same mechanism gets the same body numbers, whatever order its
tracks came in and whichever cluster the stages happened to find first.

The rule (:func:`body_order`): static bodies first, then the moving bodies by their depth in the
joint tree (a joint's parent is numbered before its child), bodies no joint attaches last; ties
by the distance of the body's reference centroid from the base (the static bodies' centroid, or
the camera when nothing is static), then by the body's smallest point index.

Applied once, to the finished identification (:func:`number_bodies`): every field that names a
body (labels, poses, pairs, structure, the notes' "body N") is renumbered together, and the
joints are put in the order of their child's new number (parents still come first).
"""

from __future__ import annotations

import re
from dataclasses import replace

import numpy as np

from obik_vision.identify.types import Identification


def _depths(ident: Identification) -> dict[int, int]:
    """{body: depth in the joint tree} (1 for a body on a joint to the ground)."""
    depth = {-1: 0}  # node 0, the ground, as body -1
    for jt in ident.structure.joints:  # parents before children
        depth[jt.child - 1] = depth.get(jt.parent - 1, 0) + 1
    return depth


def body_order(ident: Identification) -> list[int]:
    """The bodies of ``ident`` in their stable order: ``order[new] = old``."""
    labels, refs = ident.clustering.labels, ident.poses.reference
    n = ident.clustering.n_bodies
    static = set(ident.structure.static_bodies)
    centroids = [np.nanmean(refs[b], axis=0) if len(refs[b]) else np.full(3, np.nan) for b in range(n)]
    base = np.nanmean([centroids[b] for b in static], axis=0) if static else np.zeros(3)
    depth = _depths(ident)

    def key(b: int) -> tuple:
        rank = 0 if b in static else depth.get(b, n + 1)
        distance = float(np.linalg.norm(centroids[b] - base))
        members = np.flatnonzero(labels == b)
        return rank, distance if np.isfinite(distance) else np.inf, int(members[0]) if len(members) else 0

    return sorted(range(n), key=key)


def renumber(ident: Identification, order: list[int]) -> Identification:
    """``ident`` with body ``order[k]`` renamed body k in every field."""
    new_of = np.empty(len(order), np.int64)
    new_of[order] = np.arange(len(order))

    def node(n: int) -> int:  # 0 is the ground, b + 1 body b
        return 0 if n == 0 else int(new_of[n - 1]) + 1

    cl, po, st, traj = ident.clustering, ident.poses, ident.structure, ident.trajectory
    labels = np.where(cl.labels >= 0, new_of[np.maximum(cl.labels, 0)], -1)
    poses = replace(
        po,
        T_cam_from_ref=po.T_cam_from_ref[:, order],
        valid=po.valid[:, order],
        reference=[po.reference[b] for b in order],
        n_visible=po.n_visible[:, order],
        rms_residual_m=po.rms_residual_m[:, order],
        rot_std_rad=po.rot_std_rad[:, order],
        n_rejected=po.n_rejected[:, order],
    )
    # a pair is stored lower node first; one whose nodes swap order keeps its analysed figures
    pairs = []
    for p in ident.pairs:
        a, b = node(p.parent), node(p.child)
        pairs.append(replace(p, parent=min(a, b), child=max(a, b)))
    pairs.sort(key=lambda p: (p.parent, p.child))
    joints = [
        replace(jt, parent=node(jt.parent), child=node(jt.child), alternatives=tuple(node(a) for a in jt.alternatives))
        for jt in st.joints
    ]
    j_order = sorted(range(len(joints)), key=lambda j: joints[j].child)
    nodes = [0, *(b + 1 for b in order)]  # new node k is old node nodes[k]
    structure = replace(
        st,
        static_bodies=tuple(sorted(int(new_of[b]) for b in st.static_bodies)),
        joints=tuple(joints[j] for j in j_order),
        unidentified=tuple(sorted(int(new_of[b]) for b in st.unidentified)),
        notes=tuple(_renamed(t, new_of) for t in st.notes),
        dof_matrix=st.dof_matrix[np.ix_(nodes, nodes)],
    )
    trajectory = replace(traj, values=traj.values[:, j_order], closed_form=traj.closed_form[:, j_order])
    return replace(
        ident,
        clustering=replace(cl, labels=labels),
        poses=poses,
        pairs=tuple(pairs),
        structure=structure,
        trajectory=trajectory,
        notes=tuple(_renamed(t, new_of) for t in ident.notes),
    )


def _renamed(text: str, new_of: np.ndarray) -> str:
    """A note with every "body N" renumbered (the stages name bodies only so)."""
    return re.sub(r"\bbody (\d+)\b", lambda m: f"body {new_of[int(m[1])]}", text)


def number_bodies(ident: Identification) -> Identification:
    """``ident`` with its bodies in the stable order of :func:`body_order`."""
    order = body_order(ident)
    return ident if order == sorted(order) else renumber(ident, order)
