"""Kinematic structure from the pairwise motions: static ground, then a chain or a tree.

Node 0 is the camera; bodies rigid to it are the static ground. Moving bodies are attached
breadth-first: a body joins at depth d when it has a 1-DoF relation to a node placed at depth
d - 1 (its parent). Where the data allow more than one parent (two candidates at the same
depth, or a 1-DoF relation to a sibling as well), the model says so instead of choosing
silently; a moving body with no 1-DoF relation to any placed node is reported unidentified.
"""

from __future__ import annotations

import numpy as np

from obik_vision.identify.joints import dof_matrix
from obik_vision.identify.types import Joint, PairMotion, Structure


def _pair(pairs: dict, a: int, b: int) -> PairMotion:
    return pairs[(min(a, b), max(a, b))]


def _fit_quality(p: PairMotion) -> float:
    """How well a 1-DoF model fits (largest residual singular value over the threshold)."""
    sv = p.sv_pivot if p.kind == "revolute" else p.sv_translation[1:]
    return float(np.nanmax(sv) / p.threshold)


def build_structure(pairs: tuple[PairMotion, ...], n_bodies: int) -> Structure:
    """Decide static bodies, joints (parents before children), and what stays undecided."""
    by = {(p.parent, p.child): p for p in pairs}
    n_nodes = n_bodies + 1
    F = dof_matrix(pairs, n_nodes)
    static = tuple(b for b in range(n_bodies) if F[0, b + 1] == 0)
    moving = [b + 1 for b in range(n_bodies) if F[0, b + 1] != 0]
    depth = {0: 0}
    joints: list[Joint] = []
    notes: list[str] = []
    d = 0
    while True:
        layer = [n for n, dd in depth.items() if dd == d]
        new = {}
        for m in moving:
            if m in depth:
                continue
            cands = [l for l in layer if F[l, m] == 1]  # noqa: E741
            if cands:
                new[m] = sorted(cands, key=lambda l: _fit_quality(_pair(by, l, m)))  # noqa: E741
        if not new:
            break
        for m in new:
            depth[m] = d + 1
        for m, cands in new.items():
            siblings = [s for s in new if s != m and F[s, m] == 1]
            parent = cands[0]
            alts = tuple(cands[1:]) + tuple(siblings)
            p = _pair(by, parent, m)
            joints.append(Joint(parent, m, p.kind, p.axis.copy(), p.pivot.copy(), alts))
            if alts:
                names = ", ".join(_node_name(a) for a in alts)
                notes.append(
                    f"{_node_name(m)}: a 1-DoF {p.kind} joint to {_node_name(parent)}, but also 1-DoF to {names}; "
                    f"the data cannot tell which is its parent ({_node_name(parent)} chosen, best fit)"
                )
        d += 1
    unidentified = tuple(m - 1 for m in moving if m not in depth)
    for b in unidentified:
        notes.append(
            f"body {b}: moves, but has no single-DoF relation to the ground or to any attached body "
            "(a joint of 2 or more DoF, or links that never moved relative to each other)"
        )
    children = [sum(1 for j in joints if j.parent == n) for n in range(n_nodes)]
    if not moving:
        kind = "static"
    elif unidentified:
        kind = "partial"
    elif max(children) > 1:
        kind = "tree"
    else:
        kind = "chain"
    return Structure(static, tuple(joints), unidentified, kind, tuple(notes), F)


def _node_name(n: int) -> str:
    return "the ground" if n == 0 else f"body {n - 1}"
