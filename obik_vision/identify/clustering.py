"""Agglomerative clustering of keypoints into rigid bodies (paper section 4.2).

Complete linkage on the family-wise surprise (see :mod:`~obik_vision.identify.rigidity`): a
cluster is kept together only if every pair in it passes the rigidity test, and the cut is one
fixed threshold on a scale that does not depend on the scene, the bodies' sizes or the number
of frames.
"""

from __future__ import annotations

import numpy as np
from scipy.cluster.hierarchy import fcluster, linkage
from scipy.spatial.distance import squareform

from obik_vision.identify.settings import DEFAULT_SETTINGS, IdentifySettings
from obik_vision.identify.types import Clustering, Dissimilarity, PairStats

# The stand-in for an infinite surprise (a pair that is certainly not rigid), so that linkage
# gets finite distances: any value far above every threshold cuts the same clusters, so it is
# a numerical device, not a setting.
_SURPRISE_CAP = 1e6


def cluster_points(
    ps: PairStats, dis: Dissimilarity, settings: IdentifySettings = DEFAULT_SETTINGS, core_frames: int | None = None
) -> Clustering:
    """Cut the complete-linkage dendrogram at ``clustering.threshold``; drop clusters under
    ``clustering.min_body_points``.

    Points seen in few frames carry little evidence: a pair seen together in five frames barely
    moves, so it passes the rigidity test whichever bodies the points are on, and under complete
    linkage such a point can join the wrong group and split its true body apart. So the
    dendrogram is built over the well-seen points (at least ``clustering.core_fraction`` of the
    best-seen point's frames, and ``clustering.min_core_frames``), and each other point then
    joins the one body it is consistent with, if exactly one; a point consistent with several
    bodies is left out as ambiguous. Bodies are numbered by decreasing size (ties: lowest point
    index first).

    ``core_frames``, when given, is the fewest frames a well-seen point is seen in instead (a
    window of tracklets: see ``identify.tracklets``).
    """
    s = settings.clustering
    threshold, min_points = s.threshold, s.min_body_points
    used = np.flatnonzero(ps.used)
    labels = np.full(len(ps.used), -1, np.int64)
    if len(used) < 2:
        return Clustering(labels, np.zeros((0, 4)), used, threshold, used.copy(), used.copy())
    seen = np.diag(ps.counts)[used]
    core = seen >= (max(s.min_core_frames, s.core_fraction * seen.max()) if core_frames is None else core_frames)
    if core.sum() < min_points:
        core[:] = True
    # linkage needs non-negative finite distances: shift the scale (order and cut are unchanged);
    # an untested pair (never seen together) is no evidence either way: it does not block a
    # merge that every tested pair allows (tracks born after others died, on one background)
    offset = float(np.diag(dis.surprise).min())
    d = np.clip(dis.surprise - offset, 0.0, _SURPRISE_CAP)
    d = np.where(np.isnan(d), 0.0, np.where(np.isfinite(d), d, _SURPRISE_CAP))
    np.fill_diagonal(d, 0.0)
    ci = np.flatnonzero(core)
    z = linkage(squareform(d[np.ix_(ci, ci)], checks=False), method="complete") if len(ci) > 1 else np.zeros((0, 4))
    flat = fcluster(z, t=threshold - offset, criterion="distance") if len(ci) > 1 else np.ones(1, int)
    z[:, 2] += offset
    sizes = np.bincount(flat)
    order = sorted(
        (k for k in np.unique(flat) if sizes[k] >= min_points), key=lambda k: (-sizes[k], np.argmax(flat == k))
    )
    core_label = np.full(len(used), -1)
    for body, k in enumerate(order):
        core_label[ci[flat == k]] = body
    # the other points: the one body whose every well-seen point they are rigid with
    tested = np.isfinite(dis.surprise)
    clash = tested & ~(dis.surprise < threshold)
    for i in np.flatnonzero(~core):
        fits = [
            b
            for b in range(len(order))
            if not clash[i, core_label == b].any() and tested[i, core_label == b].sum() >= s.min_attach_pairs
        ]
        if len(fits) == 1:
            core_label[i] = fits[0]
    labels[used] = core_label
    discarded = used[core_label < 0]
    return Clustering(labels, z, used, threshold, discarded, used[ci])


def adjusted_rand_index(a: np.ndarray, b: np.ndarray) -> float:
    """Adjusted Rand index of two labelings of the same items (1.0 = identical partitions)."""
    a, b = np.asarray(a), np.asarray(b)
    _, ai = np.unique(a, return_inverse=True)
    _, bi = np.unique(b, return_inverse=True)
    table = np.zeros((ai.max() + 1, bi.max() + 1))
    np.add.at(table, (ai, bi), 1)

    def comb2(x):
        return (x * (x - 1) / 2).sum()

    index, rows, cols = comb2(table), comb2(table.sum(1)), comb2(table.sum(0))
    n = comb2(np.array([len(a)]))
    expected = rows * cols / n if n else 0.0
    top = (rows + cols) / 2 - expected
    return 1.0 if top == 0 else float((index - expected) / top)
