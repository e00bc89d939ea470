"""The identification report: report.md and its figures, with and without joints."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from obik_vision.identify.pipeline import identify
from obik_vision.io.frames import FramesFolder
from obik_vision.report.identify_report import write_identify_report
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
