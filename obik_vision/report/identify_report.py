"""Markdown report and figures of one identification (the paper's Figs. 2-5 and Table 1).

:func:`write_identify_report` writes ``report.md`` into a folder and PNG figures into its
``figures/`` subfolder. Everything shown comes from the :class:`Identification` and the
:class:`Tracks` it was made from; nothing is recomputed but the paper's std-of-distance
dendrogram (Fig. 4) and q-value dendrogram (Fig. 5), which the pipeline itself does not use.

Nodes are named as in the identification: node 0 is the camera (the static ground), node
b + 1 is body b. Revolute values are shown in degrees, prismatic ones and lengths in millimetres.
"""

from __future__ import annotations

import pathlib

import matplotlib
import numpy as np
from matplotlib.colors import to_rgb
from matplotlib.patches import Patch
from mpl_toolkits.axes_grid1 import make_axes_locatable
from scipy.cluster.hierarchy import dendrogram, linkage
from scipy.spatial.distance import squareform

from obik_vision.identify.types import Identification, PairMotion
from obik_vision.tracks import Tracks
from obik_vision.viz.series import joint_unit, shown

matplotlib.use("Agg")  # files only, no display: before pyplot is imported

import matplotlib.pyplot as plt  # noqa: E402

DPI = 100
SURPRISE_CLIP = (-5.0, 50.0)  # colour range of the surprise heat map
Q_CUT = 0.8  # the paper's suggested cut on its q-value
MAX_TICKS = 60  # label every point on an axis only up to this many points
HIDDEN_COLOUR = "#3b2413"  # a point's hidden frames (the paper's dark brown)
MISSING_COLOUR = "#b0b0b0"  # points outside any body, NaN cells
BELOW_CUT_COLOUR = "#1f5fa8"
ABOVE_CUT_COLOUR = "#7f7f7f"


# --- names and number formatting ---------------------------------------------------------------


def node_name(node: int) -> str:
    """Human name of a node: ``"camera"`` for 0, ``"body b"`` for node b + 1."""
    return "camera" if node == 0 else f"body {node - 1}"


def _num(value: float, digits: int = 1) -> str:
    """``value`` rounded to ``digits`` decimals, ``"-"`` for NaN or infinity."""
    if not np.isfinite(value):
        return "-"
    return f"{round(float(value), digits) + 0.0:.{digits}f}"  # + 0.0: no "-0.0"


def _vec(values: np.ndarray, digits: int = 1) -> str:
    """A vector as ``"a, b, c"`` (``"-"`` if every entry is NaN)."""
    values = np.asarray(values, float)
    if not np.isfinite(values).any():
        return "-"
    return ", ".join(_num(v, digits) for v in values)


def _ranges(indices: np.ndarray) -> str:
    """Sorted integers as compact ranges: ``[1, 2, 3, 7]`` -> ``"1-3, 7"``."""
    idx = np.sort(np.asarray(indices, int))
    if idx.size == 0:
        return "-"
    breaks = np.flatnonzero(np.diff(idx) != 1) + 1
    runs = np.split(idx, breaks)
    return ", ".join(str(r[0]) if len(r) == 1 else f"{r[0]}-{r[-1]}" for r in runs)


def _table(header: list[str], rows: list[list[str]]) -> list[str]:
    """Lines of a Markdown table."""
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(row) + " |" for row in rows]
    return lines


# --- shared plotting helpers -------------------------------------------------------------------


def _body_colour(label: int) -> str | tuple[float, ...]:
    """Matplotlib colour of body ``label`` (tab10, cycled), grey for -1 (no body)."""
    return MISSING_COLOUR if label < 0 else plt.get_cmap("tab10")(label % 10)


def _save(fig: plt.Figure, path: pathlib.Path) -> pathlib.Path:
    """Write ``fig`` as PNG to ``path`` and close it."""
    try:
        fig.savefig(path, dpi=DPI)
    finally:
        plt.close(fig)
    return path


def _label_points(ax: plt.Axes, axis: str, points: np.ndarray, labels: np.ndarray, positions: np.ndarray) -> None:
    """Tick labels of point indices on ``axis`` ("x" or "y"), coloured by body (few points only)."""
    if len(points) > MAX_TICKS:
        return
    size = 7 if len(points) <= 30 else 5
    set_ticks = ax.set_xticks if axis == "x" else ax.set_yticks
    set_ticks(positions, [str(p) for p in points], fontsize=size, rotation=90 if axis == "x" else 0)
    ticks = ax.get_xticklabels() if axis == "x" else ax.get_yticklabels()
    for tick, label in zip(ticks, labels):
        tick.set_color(_body_colour(int(label)))


def _by_body(points: np.ndarray, labels: np.ndarray) -> np.ndarray:
    """Order of ``points`` by their body ``labels`` (points outside any body last), then index."""
    key = np.where(labels < 0, np.iinfo(np.int64).max, labels)
    return np.lexsort((points, key))


def _body_order(ident: Identification) -> tuple[np.ndarray, np.ndarray]:
    """Order of the used points by body (points outside any body last), and their labels.

    Returns
    -------
    order : (n,) int
        Indices into the used points (rows of the dissimilarity matrices).
    labels : (n,) int
        Body label of each, in that order.
    """
    used = ident.clustering.used_points
    labels = ident.clustering.labels[used]
    order = _by_body(used, labels)
    return order, labels[order]


def _body_legend(ax: plt.Axes, labels: np.ndarray, loc: str = "upper right") -> None:
    """A legend of the body colours among ``labels`` (grey: no body), beside any other."""
    present = sorted({int(v) for v in labels})
    handles = [Patch(color=_body_colour(b), label="no body" if b < 0 else f"body {b}") for b in present]
    ax.add_artist(ax.legend(handles=handles, loc=loc, fontsize=7, title="points", title_fontsize=7))


# --- figures ------------------------------------------------------------------------------------


def plot_visibility(path: pathlib.Path, tracks: Tracks, labels: np.ndarray) -> pathlib.Path:
    """The N x T visibility matrix (paper Fig. 2): points on y, ordered by body, frames on x;
    a point's visible frames in its body's colour."""
    n, t = tracks.visible.shape
    order = _by_body(np.arange(n), labels)
    colours = np.array([to_rgb(_body_colour(int(b))) for b in labels[order]])
    image = np.where(tracks.visible[order][..., None], colours[:, None, :], np.array(to_rgb(HIDDEN_COLOUR)))
    fig, ax = plt.subplots(figsize=(8, max(3.0, min(10.0, 1.5 + 0.12 * n))))
    ax.imshow(image, aspect="auto", interpolation="nearest", extent=(-0.5, t - 0.5, n - 0.5, -0.5))
    _label_points(ax, "y", order, labels[order], np.arange(n))
    if n > MAX_TICKS:
        ax.set_yticks([])
    _body_legend(ax, labels)
    ax.set_xlabel("frame")
    ax.set_ylabel("point, by body")
    ax.set_title(f"Visibility of {n} points over {t} frames, coloured by body (dark: hidden)")
    fig.tight_layout()
    return _save(fig, path)


def plot_dissimilarity(path: pathlib.Path, ident: Identification) -> pathlib.Path:
    """Heat maps of std of distance (mm), the paper's q and the surprise (paper Fig. 3)."""
    order, labels = _body_order(ident)
    points = ident.clustering.used_points[order]
    dis = ident.dissimilarity
    panels = [
        (dis.std_m * 1000.0, "std of distance (mm)", "viridis", None, None),
        (dis.q_paper, "paper's q-value", "viridis", 0.0, 1.0),
        (np.clip(dis.surprise, *SURPRISE_CLIP), "family-wise surprise (clipped)", "magma", *SURPRISE_CLIP),
    ]
    fig, axes = plt.subplots(1, 3, figsize=(16, 5.2))
    boundaries = np.flatnonzero(np.diff(labels)) + 0.5
    for ax, (matrix, title, cmap_name, vmin, vmax) in zip(axes, panels):
        cmap = plt.get_cmap(cmap_name).with_extremes(bad=MISSING_COLOUR)
        shown = np.ma.masked_invalid(matrix[np.ix_(order, order)])
        image = ax.imshow(shown, cmap=cmap, vmin=vmin, vmax=vmax, interpolation="nearest")
        for b in boundaries:
            ax.axhline(b, color="white", lw=0.8)
            ax.axvline(b, color="white", lw=0.8)
        positions = np.arange(len(points))
        _label_points(ax, "x", points, labels, positions)
        _label_points(ax, "y", points, labels, positions)
        ax.set_title(title)
        fig.colorbar(image, ax=ax, fraction=0.046, pad=0.04)
    fig.suptitle("Pairwise rigidity of the used points, ordered by body (white lines: body boundaries)")
    fig.tight_layout()
    return _save(fig, path)


def _finite_square(matrix: np.ndarray, fill: float | None = None) -> np.ndarray:
    """Symmetric copy with zero diagonal, NaN/inf replaced by ``fill`` (default: 10 x the largest)."""
    m = np.array(matrix, float)
    finite = np.isfinite(m)
    if fill is None:
        top = float(np.abs(m[finite]).max()) if finite.any() else 0.0
        fill = 10.0 * top if top > 0 else 1.0
    m = np.where(finite, m, fill)
    m = np.maximum(m, m.T)
    np.fill_diagonal(m, 0.0)
    return m


def draw_dendrogram(
    ax: plt.Axes,
    Z: np.ndarray,
    points: np.ndarray,
    labels: np.ndarray,
    threshold: float | None = None,
) -> None:
    """Draw the dendrogram of linkage ``Z`` (heights may be negative) with coloured leaf labels.

    Links merging below ``threshold`` are blue, the rest grey; leaves are labelled with the point
    indices ``points`` coloured by their body ``labels``.
    """
    offset = min(0.0, float(Z[:, 2].min()))
    shifted = Z.copy()
    shifted[:, 2] -= offset  # scipy wants non-negative heights
    tree = dendrogram(shifted, no_plot=True)
    for xs, ys in zip(tree["icoord"], tree["dcoord"]):
        heights = np.asarray(ys) + offset
        below = threshold is not None and heights[1] <= threshold
        ax.plot(xs, heights, color=BELOW_CUT_COLOUR if below else ABOVE_CUT_COLOUR, lw=1.0)
    leaves = np.asarray(tree["leaves"])
    ax.set_xlim(0.0, 10.0 * len(leaves))
    if len(leaves) <= MAX_TICKS:
        _label_points(ax, "x", points[leaves], labels[leaves], 5.0 + 10.0 * np.arange(len(leaves)))
        ax.set_xlabel("point (coloured by body, grey: none)")
    else:
        # too many leaves to label each: a strip of their bodies' colours under them instead
        ax.set_xticks([])
        strip = make_axes_locatable(ax).append_axes("bottom", size="5%", pad=0.05, sharex=ax)
        colours = np.array([to_rgb(_body_colour(int(b))) for b in labels[leaves]])
        strip.imshow(colours[None], aspect="auto", extent=(0.0, 10.0 * len(leaves), 0.0, 1.0))
        strip.set_yticks([])
        strip.set_xticks([])
        strip.set_xlabel(f"{len(leaves)} points, coloured by body (grey: none)")
    _body_legend(ax, labels)
    if threshold is not None:
        ax.axhline(threshold, color="tab:red", ls="--", lw=1.0, label=f"cut at {threshold:g}")
        ax.legend(loc="upper left")


def _dendrogram_figure(n_leaves: int) -> tuple[plt.Figure, plt.Axes]:
    """A figure wide enough for ``n_leaves`` labelled leaves."""
    return plt.subplots(figsize=(max(7.0, min(18.0, 2.0 + 0.16 * n_leaves)), 4.8))


def plot_dendrogram_std(path: pathlib.Path, ident: Identification) -> pathlib.Path:
    """Complete-linkage dendrogram on the std of distance, mm (paper Fig. 4)."""
    used = ident.clustering.used_points
    Z = linkage(squareform(_finite_square(ident.dissimilarity.std_m * 1000.0), checks=False), "complete")
    fig, ax = _dendrogram_figure(len(used))
    draw_dendrogram(ax, Z, used, ident.clustering.labels[used])
    sigma_mm = ident.sigma_m * 1000.0
    ax.axhline(np.sqrt(2.0) * sigma_mm, color="tab:green", ls=":", lw=1.0, label="sqrt(2) sigma: noise of a distance")
    ax.legend(loc="upper left")
    ax.set_yscale("symlog", linthresh=max(np.sqrt(2.0) * sigma_mm, 1e-3))
    ax.set_ylim(bottom=0.0)
    ax.set_ylabel("std of distance (mm, symlog)")
    ax.set_title("Complete linkage on the std of distance (paper Fig. 4)")
    fig.tight_layout()
    return _save(fig, path)


def plot_dendrogram_q(path: pathlib.Path, ident: Identification) -> pathlib.Path:
    """Complete-linkage dendrogram on the paper's q-value, cut at 0.8 (paper Fig. 5)."""
    used = ident.clustering.used_points
    Z = linkage(squareform(_finite_square(ident.dissimilarity.q_paper, fill=1.0), checks=False), "complete")
    fig, ax = _dendrogram_figure(len(used))
    draw_dendrogram(ax, Z, used, ident.clustering.labels[used], Q_CUT)
    ax.set_ylim(0.0, 1.05)
    ax.set_ylabel("paper's q-value")
    ax.set_title("Complete linkage on the paper's q-value (paper Fig. 5)")
    fig.tight_layout()
    return _save(fig, path)


def _surprise_axis(ax: plt.Axes, low: float, high: float, threshold: float) -> None:
    """Symlog y axis: linear with ticks every 2 up to 10 (around the cut), decades above."""
    linthresh = 10.0
    ax.set_yscale("symlog", linthresh=linthresh, linscale=2.0)
    bottom = min(low, threshold) - 1.0
    top = max(high, threshold, linthresh)
    linear = np.arange(2.0 * np.ceil(bottom / 2.0), linthresh + 1.0, 2.0)
    powers = np.arange(2, max(2, int(np.ceil(np.log10(top)))) + 1)
    ticks = np.concatenate([linear, 10.0**powers])
    ax.set_yticks(ticks, [f"{v:g}" for v in linear] + [f"1e{k}" for k in powers])
    ax.set_ylim(bottom, top * 1.5)


def plot_dendrogram_surprise(path: pathlib.Path, ident: Identification) -> pathlib.Path:
    """The clustering's own dendrogram on the family-wise surprise, with its cut (over the
    well-seen points; the others joined a body afterwards)."""
    c = ident.clustering
    fig, ax = _dendrogram_figure(len(c.linkage_points))
    draw_dendrogram(ax, c.linkage, c.linkage_points, c.labels[c.linkage_points], c.threshold)
    _surprise_axis(ax, float(c.linkage[:, 2].min()), float(c.linkage[:, 2].max()), c.threshold)
    ax.set_ylabel("family-wise surprise (symlog)")
    ax.set_title("Complete linkage on the family-wise surprise (the clustering's own)")
    fig.tight_layout()
    return _save(fig, path)


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """(first, last) index of every run of True in ``mask``."""
    edges = np.diff(np.concatenate([[0], mask.astype(int), [0]]))
    return list(zip(np.flatnonzero(edges == 1), np.flatnonzero(edges == -1) - 1))


def _no_closed_form(ax: plt.Axes, times: np.ndarray, missing: np.ndarray, bodies: list[str]) -> None:
    """Shade the frames ``missing`` where the closed form has no value: it needs the poses of
    both bodies of the joint in the frame, and ``bodies`` (those without a pose there) had none;
    the refinement still gives values there from the other bodies' points through the chain."""
    half = 0.5 * float(np.median(np.diff(times))) if len(times) > 1 else 0.5
    for n, (a, b) in enumerate(_runs(missing)):
        label = f"no closed form: no pose of {', '.join(bodies)}" if n == 0 else None
        ax.axvspan(times[a] - half, times[b] + half, color="tab:orange", alpha=0.12, lw=0, label=label)


def plot_joints(path: pathlib.Path, ident: Identification) -> pathlib.Path:
    """Joint values over time, refined (solid) and closed form (dashed), deg (unwrapped) or mm;
    the frames where the closed form has no value are shaded, naming the bodies without a pose."""
    joints, traj, valid = ident.structure.joints, ident.trajectory, ident.poses.valid
    fig, axes = plt.subplots(len(joints), 1, figsize=(8, 1.0 + 2.2 * len(joints)), sharex=True, squeeze=False)
    for j, (ax, joint) in enumerate(zip(axes[:, 0], joints)):
        unit = joint_unit(joint.type)[1]
        values, closed = shown(traj.values[:, j], joint.type), shown(traj.closed_form[:, j], joint.type)
        if joint.type == "revolute" and np.isfinite(values - closed).any():
            closed -= 360.0 * np.round(np.nanmedian(closed - values) / 360.0)  # on the same turn
        ax.plot(traj.times, values, color="tab:blue", label="refined" if traj.refined else "final")
        ax.plot(traj.times, closed, color="tab:orange", ls="--", label="closed form")
        missing = np.isnan(closed) & np.isfinite(values)
        if missing.any():
            nodes = [n for n in (joint.parent, joint.child) if n > 0 and not valid[missing, n - 1].any()]
            _no_closed_form(ax, traj.times, missing, [node_name(n) for n in nodes] or ["one of its bodies"])
        ax.set_ylabel(unit)
        ax.set_title(f"joint {j}: {node_name(joint.parent)} -> {node_name(joint.child)} ({joint.type})", fontsize=10)
        ax.grid(alpha=0.3)
        ax.legend(loc="best", fontsize=8)
    axes[-1, 0].set_xlabel("time (s)")
    fig.tight_layout()
    return _save(fig, path)


def write_figures(figures: pathlib.Path, ident: Identification, tracks: Tracks) -> list[pathlib.Path]:
    """All figures that apply to ``ident`` into the folder ``figures`` (created if missing)."""
    figures.mkdir(parents=True, exist_ok=True)
    written = [
        plot_visibility(figures / "visibility.png", tracks, ident.clustering.labels),
        plot_dissimilarity(figures / "dissimilarity.png", ident),
    ]
    if len(ident.clustering.used_points) >= 2:
        written.append(plot_dendrogram_std(figures / "dendrogram_std.png", ident))
        written.append(plot_dendrogram_q(figures / "dendrogram_q.png", ident))
    if len(ident.clustering.linkage):
        written.append(plot_dendrogram_surprise(figures / "dendrogram_surprise.png", ident))
    if ident.structure.joints:
        written.append(plot_joints(figures / "joints.png", ident))
    return written


# --- report sections ---------------------------------------------------------------------------


def _md_headline(ident: Identification, tracks: Tracks) -> list[str]:
    s = ident.structure
    n_bodies = ident.clustering.n_bodies
    static = ", ".join(f"body {b}" for b in s.static_bodies) or "none"
    types = [j.type for j in s.joints]
    kinds = ", ".join(f"{types.count(t)} {t}" for t in dict.fromkeys(types))
    joints = f"**{len(s.joints)} joints**" + (f" ({kinds})" if kinds else "")
    lines = [
        "# Identification report",
        "",
        f"{tracks.n_points} points over {tracks.n_frames} frames: **{n_bodies} bodies**, "
        f"{len(s.static_bodies)} static ({static}); structure **{s.kind}**; {joints}.",
    ]
    lines += [""] + [f"- {node_name(j.parent)} -> {node_name(j.child)}: {j.type}" for j in s.joints]
    return lines


def _md_noise(ident: Identification) -> list[str]:
    return ["## Noise", "", f"Keypoint noise sigma = {ident.sigma_m * 1000.0:.3f} mm per axis ({ident.sigma_source})."]


def point_groups(ident: Identification) -> dict[str, np.ndarray]:
    """Every point in exactly one group (sorted indices), as the report counts them.

    ``"body b"``: the points of body b (some of them may have been excluded from the pairwise
    test and joined the body afterwards by its motion); ``"discarded"``: used in the pairwise
    test but in no body; ``"excluded"``: excluded from the pairwise test (too few frames shared
    with other points) and in no body.
    """
    labels, used = ident.clustering.labels, ident.stats.used
    groups = {f"body {b}": np.flatnonzero(labels == b) for b in range(ident.clustering.n_bodies)}
    groups["discarded"] = np.flatnonzero(used & (labels < 0))
    groups["excluded"] = np.flatnonzero(~used & (labels < 0))
    return groups


def _md_points(ident: Identification, tracks: Tracks) -> list[str]:
    groups = point_groups(ident)
    in_bodies = sum(len(v) for k, v in groups.items() if k.startswith("body"))
    joined = int((~ident.stats.used & (ident.clustering.labels >= 0)).sum())
    n_disc, n_excl = len(groups["discarded"]), len(groups["excluded"])
    lines = [
        "## Points",
        "",
        f"{tracks.n_points} points = {in_bodies} in bodies + {n_disc} discarded + {n_excl} excluded. "
        f"In bodies: {in_bodies - joined} from the clustering and {joined} joined afterwards by the "
        "body's motion (excluded from the pairwise test first). Discarded: in the pairwise test, but in "
        "clusters too small to be a body or seen too little to join exactly one. Excluded: too few "
        "frames shared with other points for the pairwise test, and joined no body.",
        "",
    ]
    rows = []
    for name, members in groups.items():
        role = "-"
        if name.startswith("body"):
            role = "static" if int(name.split()[1]) in ident.structure.static_bodies else "moving"
        rows.append([name, role, str(len(members)), _ranges(members)])
    return lines + _table(["body", "motion", "points", "point indices"], rows)


def _pair_row(p: PairMotion) -> list[str]:
    return [
        f"{node_name(p.parent)} - {node_name(p.child)}",
        str(p.frames),
        _vec(p.sv_rotation),
        _vec(p.sv_translation),
        _vec(p.sv_pivot),
        _num(p.threshold),
        p.kind,
    ]


def _md_pairs(ident: Identification) -> list[str]:
    lines = [
        "## Relative motions (the paper's Table 1)",
        "",
        "Singular values are of noise-whitened matrices (each of the K frames' columns divided by its "
        "predicted noise), so pure noise gives about sqrt(K) + sqrt(3) and the rank threshold is 2x that.",
        "",
    ]
    header = ["pair", "frames", "sv rotation", "sv translation", "sv pivot", "threshold", "kind"]
    return lines + _table(header, [_pair_row(p) for p in ident.pairs])


def _md_dof(ident: Identification) -> list[str]:
    F = ident.structure.dof_matrix
    names = [node_name(k) for k in range(len(F))]
    rows = [[names[i]] + [str(int(v)) for v in F[i]] for i in range(len(F))]
    lines = ["## Degrees of freedom F", "", "Relative DoF between every pair of nodes (2 means 2 or more).", ""]
    return lines + _table(["F"] + names, rows)


def _value_range(values: np.ndarray, factor: float, unit: str) -> str:
    finite = values[np.isfinite(values)] * factor
    return f"{finite.min():.1f} .. {finite.max():.1f} {unit}" if finite.size else "-"


def _md_joints(ident: Identification) -> list[str]:
    joints, values = ident.structure.joints, ident.trajectory.values
    lines = ["## Joints", ""]
    if not joints:
        return lines + ["No joint was identified."]
    rows = []
    for j, joint in enumerate(joints):
        factor, unit = joint_unit(joint.type)
        observed = float(np.isfinite(values[:, j]).mean()) if len(values) else 0.0
        alternatives = ", ".join(node_name(a) for a in joint.alternatives) or "-"
        rows.append(
            [
                node_name(joint.parent),
                node_name(joint.child),
                joint.type,
                _vec(joint.axis, 3),
                _vec(joint.pivot * 1000.0, 1),
                _value_range(values[:, j], factor, unit),
                f"{observed:.0%}",
                alternatives,
            ]
        )
    header = ["parent", "child", "type", "axis", "pivot (mm)", "observed range", "frames observed", "alternatives"]
    return lines + _table(header, rows)


def _md_undecided(ident: Identification) -> list[str]:
    unidentified = ident.structure.unidentified
    lines = [f"- unidentified bodies: {', '.join(f'body {b}' for b in unidentified)}"] if unidentified else []
    lines += [f"- {note}" for note in ident.notes]
    caveat = (
        "Always: a joint that did not move during the recording leaves no trace in it; its two links "
        "are one body here. If the mechanism has more joints than found, excite them and record again."
    )
    return ["## What could not be decided", ""] + (lines or ["nothing"]) + ["", caveat]


def _md_refinement(ident: Identification) -> list[str]:
    traj = ident.trajectory
    if traj.refined:
        status = "ran and converged"
    elif np.isfinite(traj.rms_residual_m):
        status = "ran but did not converge"
    else:
        status = "did not run (the values are the closed-form estimates)"
    rms = f"{traj.rms_residual_m * 1000.0:.3f} mm" if np.isfinite(traj.rms_residual_m) else "-"
    noise = np.sqrt(3.0) * ident.sigma_m * 1000.0
    return [
        "## Refinement",
        "",
        f"Maximum-likelihood refinement {status}; RMS 3D keypoint residual {rms} "
        f"(noise alone would give about sqrt(3) sigma = {noise:.3f} mm).",
    ]


def _md_figures(figures: list[pathlib.Path]) -> list[str]:
    captions = {
        "visibility": "Visibility of every point in every frame (paper Fig. 2)",
        "dissimilarity": "Std of distance, the paper's q-value and the surprise, by body (paper Fig. 3)",
        "dendrogram_std": "Dendrogram on the std of distance (paper Fig. 4)",
        "dendrogram_q": "Dendrogram on the paper's q-value, cut at 0.8 (paper Fig. 5)",
        "dendrogram_surprise": "Dendrogram on the surprise, at the clustering's cut",
        "joints": "Joint values over time: refined (solid) and closed form (dashed)",
    }
    lines = ["## Figures", ""]
    for path in figures:
        caption = captions.get(path.stem, path.stem)
        lines += [f"### {caption}", "", f"![{caption}](figures/{path.name})", ""]
    return lines


def report_markdown(ident: Identification, tracks: Tracks, figures: list[pathlib.Path]) -> str:
    """The text of ``report.md``, linking the given figure files (in ``figures/``)."""
    sections = [
        _md_headline(ident, tracks),
        _md_noise(ident),
        _md_points(ident, tracks),
        _md_pairs(ident),
        _md_dof(ident),
        _md_joints(ident),
        _md_undecided(ident),
        _md_refinement(ident),
        _md_figures(figures),
    ]
    return "\n\n".join("\n".join(lines) for lines in sections).rstrip() + "\n"


def write_identify_report(folder: pathlib.Path, ident: Identification, tracks: Tracks) -> list[pathlib.Path]:
    """Write ``folder/report.md`` and its PNG figures in ``folder/figures/``.

    Parameters
    ----------
    folder : pathlib.Path
        An existing folder; ``report.md`` and ``figures/*.png`` in it are overwritten.
    ident : Identification
        The result of :func:`obik_vision.identify.pipeline.identify`.
    tracks : Tracks
        The tracks ``ident`` was identified from (for the visibility matrix and counts).

    Returns
    -------
    list of pathlib.Path
        ``report.md`` first, then every figure written (``joints.png`` only when there are joints).
    """
    folder = pathlib.Path(folder)
    figures = write_figures(folder / "figures", ident, tracks)
    report = folder / "report.md"
    report.write_text(report_markdown(ident, tracks, figures), encoding="utf-8")
    return [report, *figures]
