"""Kinematic structure from the pairwise motions: static ground, then a chain or a tree.

Node 0 is the camera; bodies rigid to it are the static ground. The moving bodies are joined by
the spanning tree over the 1-DoF relations (ground included) that fits best: Kruskal's algorithm
on each relation's residual (how far it is from an exact single-DoF motion, on the noise-whitened
scale), then oriented away from the ground. Two links of a planar chain with little motion at
the first joint can look 1-DoF to each other's parent too; the exact relation wins over the
approximate one. Where a body also has a 1-DoF relation to a node other than its parent, the
model says so instead of choosing silently; a moving body that no 1-DoF relation connects to the
ground is reported unidentified.

The pairwise test can be too lenient to tell parents apart: seen from a small, loosely posed
link, any far body's motion is uncertain enough to pass as 1-DoF. So the pipeline fits the whole
model with each parent the data allow (``first``: that relation taken before all others) and
rules out (``ruled_out``) the relations of the trees the fit rejects.
"""

from __future__ import annotations

import numpy as np

from obik_vision.identify.joints import dof_matrix
from obik_vision.identify.types import Joint, PairMotion, Structure


def _fit_residual(p: PairMotion) -> float:
    """How far a 1-DoF relation is from exact (largest residual singular value / threshold; its
    fit's RMS residual where evidence decided it from poses alone, and its fit's misfit where
    evidence chose a kind the ranks did not test, see ``evidence.Evidence``)."""
    if p.evidence is not None and not p.evidence.whitened:
        return float(p.evidence.rms_m[p.kind])
    sv = p.sv_pivot if p.kind == "revolute" else p.sv_translation[1:]
    if p.evidence is not None and not np.isfinite(sv).all():
        return float(p.evidence.misfit[p.kind])
    return float(np.nanmax(sv) / p.threshold)


def _node_name(n: int) -> str:
    return "the ground" if n == 0 else f"body {n - 1}"


def edge(a: int, b: int) -> frozenset[int]:
    """The relation between nodes a and b, either way round."""
    return frozenset((a, b))


def tree_edges(structure: Structure) -> frozenset[frozenset[int]]:
    """The relations a structure's joints use."""
    return frozenset(edge(j.parent, j.child) for j in structure.joints)


def tree_words(edges: frozenset[frozenset[int]]) -> str:
    """Relations in words, for notes: "the ground-body 2, body 0-body 1"."""
    return ", ".join("-".join(_node_name(n) for n in sorted(e)) for e in sorted(edges, key=sorted))


def _join(root: dict[int, int], a: int, b: int) -> bool:
    """Union-find over ``root`` (node -> parent): join the sets of a and b; False if they were
    one set already (the edge a-b would close a cycle)."""

    def find(n: int) -> int:
        while root[n] != n:
            root[n] = root[root[n]]
            n = root[n]
        return n

    ra, rb = find(a), find(b)
    if ra == rb:
        return False
    root[ra] = rb
    return True


def is_tree(edges, nodes) -> bool:
    """Whether ``edges`` (frozensets of two nodes, len(nodes) - 1 of them) join ``nodes`` with no cycle."""
    root = {n: n for n in nodes}
    return all(_join(root, *sorted(e)) for e in edges)


def build_structure(
    pairs: tuple[PairMotion, ...],
    n_bodies: int,
    first: frozenset[int] | None = None,
    ruled_out: frozenset[frozenset[int]] = frozenset(),
) -> Structure:
    """Decide static bodies, joints (parents before children), and what stays undecided.

    ``first``: a relation (``edge``) taken before every other; ``ruled_out``: relations neither
    used nor offered as alternatives.
    """
    n_nodes = n_bodies + 1
    F = dof_matrix(pairs, n_nodes)
    static = tuple(b for b in range(n_bodies) if F[0, b + 1] == 0)
    moving = [b + 1 for b in range(n_bodies) if F[0, b + 1] != 0]
    nodes = [0, *moving]
    edges = sorted(
        (
            (-np.inf if edge(p.parent, p.child) == first else _fit_residual(p), p)
            for p in pairs
            if p.dof == 1 and p.parent in nodes and p.child in nodes and edge(p.parent, p.child) not in ruled_out
        ),
        key=lambda e: e[0],
    )
    # Kruskal: the spanning forest of least residual
    root = {n: n for n in nodes}
    tree: dict[int, list[PairMotion]] = {n: [] for n in nodes}
    for _, p in edges:
        if _join(root, p.parent, p.child):
            tree[p.parent].append(p)
            tree[p.child].append(p)
    # orient away from the ground, breadth first (parents before children)
    order: list[tuple[int, int, PairMotion]] = []
    parent_of: dict[int, int] = {}
    placed, frontier = {0}, [0]
    while frontier:
        nxt = []
        for n in frontier:
            for p in tree[n]:
                m = p.child if p.parent == n else p.parent
                if m not in placed:
                    placed.add(m)
                    parent_of[m] = n
                    order.append((n, m, p))
                    nxt.append(m)
        frontier = nxt

    def ancestors(n: int) -> set[int]:
        out = set()
        while n in parent_of:
            n = parent_of[n]
            out.add(n)
        return out

    joints: list[Joint] = []
    notes: list[str] = []
    for n, m, p in order:
        # another node the data allow as m's parent: a 1-DoF relation left out of the tree to a
        # node that is not below m
        others = {q.parent if q.child == m else q.child for _, q in edges if m in (q.parent, q.child)}
        alts = tuple(sorted(x for x in others - {n} if x in placed and m not in ancestors(x) and x != m))
        axis, pivot = _oriented(p, n, m)
        joints.append(Joint(n, m, p.kind, axis, pivot, alts))
        if alts:
            notes.append(
                f"{_node_name(m)}: a {p.kind} joint to {_node_name(n)} fits best, but a single-DoF relation to "
                f"{', '.join(_node_name(a) for a in alts)} is also within the noise: the data do not rule out "
                "that parent (excite the joints more to decide)"
            )
    unidentified = tuple(m - 1 for m in moving if m not in placed)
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


def _oriented(p: PairMotion, parent: int, child: int) -> tuple[np.ndarray, np.ndarray]:
    """Axis and pivot of the relation, for the motion of ``child`` seen from ``parent``.

    The pair analysis saw ``p.child`` from ``p.parent``; both are expressed in the camera frame
    at the reference frame, where every relative pose is the identity, so the same axis line
    serves either way round (the direction's sign is a convention).
    """
    return p.axis.copy(), p.pivot.copy()
