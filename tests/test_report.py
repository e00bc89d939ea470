"""The identification report: report.md and its figures, with and without joints."""

from __future__ import annotations

import dataclasses
import itertools
import re

import matplotlib.pyplot as plt
import numpy as np
import pytest
from matplotlib.colors import to_rgb
from scipy.cluster.hierarchy import linkage

from obik_vision.identify.numbering import number_bodies, renumber
from obik_vision.identify.pipeline import identify
from obik_vision.io.frames import FramesFolder
from obik_vision.report.identify_report import (
    MAX_TICKS,
    draw_dendrogram,
    plot_visibility,
    point_groups,
    write_identify_report,
)
from obik_vision.sim.groundtruth import groundtruth_tracks

SIGMA_M = 0.001
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
FIGURES = {"visibility", "dissimilarity", "dendrogram_std", "dendrogram_q", "dendrogram_surprise"}


@pytest.fixture(scope="module")
def identified(small_recording):
    """(tracks, identification) of the small paper-2r recording, from noisy ground-truth tracks."""
    folder, result = small_recording
    intrinsics = FramesFolder(folder).intrinsics
    tracks = groundtruth_tracks(result.groundtruth, intrinsics, SIGMA_M, np.random.default_rng(0))
    return tracks, identify(tracks, SIGMA_M)


def _subset(tracks, points):
    """The tracks of the given points only."""
    return dataclasses.replace(
        tracks,
        positions=tracks.positions[points],
        visible=tracks.visible[points],
        pixels=tracks.pixels[points],
        descriptors=tracks.descriptors[points],
    )


def _check_written(folder, paths):
    """Every path is inside ``folder``, non-empty, and a PNG unless it is report.md; returns the text."""
    assert paths[0] == folder / "report.md"
    for path in paths:
        assert path.is_file() and path.stat().st_size > 0, path
        if path.suffix == ".png":
            assert path.parent == folder / "figures"
            assert path.read_bytes()[:8] == PNG_SIGNATURE, path
    text = paths[0].read_text()
    for path in paths[1:]:
        assert f"](figures/{path.name})" in text
    return text


@pytest.mark.slow
def test_report_of_the_two_link_arm(tmp_path, identified):
    tracks, ident = identified
    assert ident.structure.joints, "the recording should give joints to report"
    paths = write_identify_report(tmp_path, ident, tracks)
    text = _check_written(tmp_path, paths)
    assert {p.stem for p in paths[1:]} == FIGURES | {"joints"}
    assert f"**{ident.structure.kind}**" in text
    for joint in ident.structure.joints:
        assert joint.type in text
    assert text.count(" - body ") >= len(ident.pairs)  # one Table 1 row per pair
    assert "## What could not be decided" in text


def test_report_without_joints_has_no_joint_figure(tmp_path, identified):
    tracks, ident = identified
    static = np.flatnonzero(ident.clustering.labels == ident.structure.static_bodies[0])
    sub = _subset(tracks, static)
    ident_static = identify(sub, SIGMA_M)
    assert not ident_static.structure.joints
    paths = write_identify_report(tmp_path, ident_static, sub)
    text = _check_written(tmp_path, paths)
    assert {p.stem for p in paths[1:]} == FIGURES
    assert not (tmp_path / "figures" / "joints.png").exists()
    assert f"**{ident_static.structure.kind}**" in text
    assert "No joint was identified." in text


def test_point_counts_add_up_and_each_point_is_listed_once(tmp_path, identified):
    tracks, ident = identified
    groups = point_groups(ident)
    listed = np.concatenate(list(groups.values()))
    assert np.array_equal(np.sort(listed), np.arange(tracks.n_points))  # every point, each once
    text = _check_written(tmp_path, write_identify_report(tmp_path, ident, tracks))
    counts = re.search(r"(\d+) points = (\d+) in bodies \+ (\d+) discarded \+ (\d+) excluded", text)
    total, in_bodies, discarded, excluded = (int(v) for v in counts.groups())
    assert total == tracks.n_points == in_bodies + discarded + excluded
    assert in_bodies == int((ident.clustering.labels >= 0).sum())
    assert (discarded, excluded) == (len(groups["discarded"]), len(groups["excluded"]))
    for name, members in groups.items():
        assert f"| {name} |" in text and f"| {len(members)} |" in text


def test_visibility_is_coloured_by_body(tmp_path, identified):
    tracks, ident = identified
    image = plt.imread(plot_visibility(tmp_path / "v.png", tracks, ident.clustering.labels))[..., :3]
    for b in range(ident.clustering.n_bodies):
        colour = np.array(to_rgb(plt.get_cmap("tab10")(b % 10)))
        assert (np.abs(image - colour).max(axis=-1) < 0.02).sum() > 100, f"body {b}'s colour is not drawn"


@pytest.mark.parametrize("n_leaves", [20, 300])
def test_dendrogram_labels_leaves_only_while_readable(n_leaves):
    rng = np.random.default_rng(0)
    Z = linkage(rng.normal(size=(n_leaves, 2)), "complete")
    labels = rng.integers(-1, 3, n_leaves)
    fig, ax = plt.subplots()
    draw_dendrogram(ax, Z, np.arange(n_leaves), labels)
    ticks = [t.get_text() for t in ax.get_xticklabels()]
    strips = [a for a in fig.axes if a is not ax]
    if n_leaves <= MAX_TICKS:
        assert len(ticks) == n_leaves and not strips
    else:
        assert not any(ticks)
        (strip,) = strips  # the leaves' bodies as a strip of colours
        assert strip.get_images()[0].get_array().shape[:2] == (1, n_leaves)
    plt.close(fig)


def _numbering(ident):
    """What the body numbering decides: labels, joints, static bodies, F, joint values."""
    st = ident.structure
    joints = [(j.parent, j.child, j.type) for j in st.joints]
    return ident.clustering.labels, joints, st.static_bodies, st.dof_matrix, ident.trajectory.values


def _assert_same_numbering(a, b):
    (la, ja, sa, fa, va), (lb, jb, sb, fb, vb) = _numbering(a), _numbering(b)
    np.testing.assert_array_equal(la, lb)
    assert ja == jb and sa == sb
    np.testing.assert_array_equal(fa, fb)
    np.testing.assert_allclose(va, vb, atol=1e-9)


def test_bodies_are_numbered_ground_first_then_parents_before_children(identified):
    _, ident = identified
    st = ident.structure
    assert st.static_bodies == tuple(range(len(st.static_bodies)))
    assert all(j.parent < j.child for j in st.joints)
    assert [j.child for j in st.joints] == sorted(j.child for j in st.joints)


@pytest.mark.parametrize("order", list(itertools.permutations(range(3))))
def test_any_numbering_of_the_same_bodies_is_numbered_back(identified, order):
    _, ident = identified
    assert ident.clustering.n_bodies == 3
    shuffled = renumber(ident, list(order))
    if list(order) != [0, 1, 2]:
        assert not np.array_equal(shuffled.clustering.labels, ident.clustering.labels)
    _assert_same_numbering(number_bodies(shuffled), ident)


def test_body_numbering_does_not_depend_on_the_tracks_order(identified):
    tracks, ident = identified
    perm = np.random.default_rng(1).permutation(tracks.n_points)
    again = identify(_subset(tracks, perm), SIGMA_M)
    np.testing.assert_array_equal(again.clustering.labels, ident.clustering.labels[perm])
    assert [(j.parent, j.child) for j in again.structure.joints] == [
        (j.parent, j.child) for j in ident.structure.joints
    ]
