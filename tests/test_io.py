"""File formats: write-then-read round trips, schema checks, malformed input."""

import json
import shutil

import cv2
import numpy as np
import open3d as o3d
import pytest

from obik_vision.errors import InputError, SchemaError
from obik_vision.io.common import GROUNDTRUTH_SCHEMA, write_npz
from obik_vision.io.frames import FramesFolder, read_commands
from obik_vision.io.groundtruth import read_groundtruth, write_groundtruth
from obik_vision.io.recorder import record_simulation
from obik_vision.io.tracks import read_tracks, write_tracks
from obik_vision.sim.excitation import make_policy
from obik_vision.sim.groundtruth import groundtruth_tracks
from obik_vision.sim.scene import load_scene
from obik_vision.sim.simulator import SimulatedSource, Simulator

from .helpers import TOL


def test_recording_round_trip(tmp_path):
    scene = load_scene("paper-2r")
    sim = Simulator(scene, 160, 120)
    policy = make_policy("paper", sim, 6, np.random.default_rng(0))
    written = []
    result = record_simulation(
        SimulatedSource(sim, policy, 6), tmp_path / "frames", {"kind": "mujoco"}, on_sample=written.append
    )
    sim.close()
    frames = FramesFolder(tmp_path / "frames")
    assert len(frames) == 6
    for frame, sample in zip(frames, written):
        np.testing.assert_array_equal(frame.rgb, sample.frame.rgb)
        depth = sample.frame.depth_m
        both = np.isfinite(depth)
        np.testing.assert_array_equal(np.isfinite(frame.depth_m), both)
        assert np.abs(frame.depth_m[both] - depth[both]).max() <= TOL["depth_png_m"]
        assert frame.intrinsics == sample.frame.intrinsics
    np.testing.assert_allclose(frames.times, np.arange(6) / 30.0)
    names, times, inputs = read_commands(tmp_path / "frames")
    assert names == ("shoulder", "elbow") and inputs.shape == (6, 2)
    np.testing.assert_array_equal(inputs, result.commands)
    assert not list(tmp_path.glob(".*partial"))


def test_intrinsics_are_readable_by_open3d(small_recording):
    folder, _ = small_recording
    o3d_intr = o3d.io.read_pinhole_camera_intrinsic(str(folder / "intrinsic.json"))
    ours = FramesFolder(folder).intrinsics
    assert (o3d_intr.width, o3d_intr.height) == (ours.width, ours.height)
    np.testing.assert_allclose(o3d_intr.intrinsic_matrix, ours.K)


def test_groundtruth_round_trip(tmp_path, small_recording):
    _, result = small_recording
    gt = result.groundtruth
    write_groundtruth(tmp_path / "gt.npz", gt)
    back = read_groundtruth(tmp_path / "gt.npz")
    for name in gt.__dataclass_fields__:
        a, b = getattr(gt, name), getattr(back, name)
        if isinstance(a, tuple):
            assert a == b, name
        else:
            np.testing.assert_array_equal(a, b, err_msg=name)


def test_tracks_round_trip_and_content(tmp_path, small_recording):
    folder, result = small_recording
    gt = result.groundtruth
    intr = FramesFolder(folder).intrinsics
    tracks = groundtruth_tracks(gt, intr, 0.001, np.random.default_rng(3))
    write_tracks(tmp_path / "tracks.npz", tracks)
    back = read_tracks(tmp_path / "tracks.npz")
    for name in ("positions", "visible", "pixels", "times", "descriptors"):
        np.testing.assert_array_equal(getattr(back, name), getattr(tracks, name), err_msg=name)
    assert back.intrinsics == intr
    assert back.meta["noise_sigma_m"] == 0.001
    assert np.isnan(back.positions[~back.visible]).all() and np.isnan(back.pixels[~back.visible]).all()


def test_groundtruth_tracks_noise_has_the_asked_sigma(small_recording):
    folder, result = small_recording
    gt = result.groundtruth
    tracks = groundtruth_tracks(gt, FramesFolder(folder).intrinsics, 0.002, np.random.default_rng(0))
    err = (tracks.positions - gt.keypoints_cam)[tracks.visible]
    assert err.size > 1000
    assert abs(err.std() / 0.002 - 1) < TOL["noise_sigma_rel"] * 2
    assert abs(err.mean()) < 0.002 * 0.1
    again = groundtruth_tracks(gt, FramesFolder(folder).intrinsics, 0.002, np.random.default_rng(0))
    np.testing.assert_array_equal(again.positions, tracks.positions)  # seeded


def test_tracks_of_another_schema(tmp_path, small_recording):
    _, result = small_recording
    write_npz(tmp_path / "gt.npz", GROUNDTRUTH_SCHEMA, x=np.zeros(3))
    with pytest.raises(SchemaError, match=r"gt.npz: has schema 'obik.groundtruth/1', expected 'obik.tracks/1'"):
        read_tracks(tmp_path / "gt.npz")
    np.savez(tmp_path / "plain.npz", positions=np.zeros((2, 2, 3)))
    with pytest.raises(SchemaError, match="plain.npz: has no schema"):
        read_tracks(tmp_path / "plain.npz")
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    with pytest.raises(InputError, match="junk.npz: not a readable .npz"):
        read_tracks(tmp_path / "junk.npz")


def _copy(folder, tmp_path):
    dst = tmp_path / "copy"
    shutil.copytree(folder, dst)
    return dst


def test_frames_folder_faults(tmp_path, small_recording):
    folder, _ = small_recording
    with pytest.raises(InputError, match="no such folder"):
        FramesFolder(tmp_path / "absent")
    bad = _copy(folder, tmp_path)
    (bad / "intrinsic.json").unlink()
    with pytest.raises(InputError, match="intrinsic.json: not found in .*copy: record with obik-record"):
        FramesFolder(bad)
    (bad / "intrinsic.json").write_text("{ not json")
    with pytest.raises(InputError, match="intrinsic.json: not valid JSON"):
        FramesFolder(bad)
    (bad / "intrinsic.json").write_text(json.dumps({"width": 160}))
    with pytest.raises(InputError, match="not in Open3D's intrinsic layout"):
        FramesFolder(bad)


def test_depth_image_of_the_wrong_size(tmp_path, small_recording):
    folder, _ = small_recording
    bad = _copy(folder, tmp_path)
    cv2.imwrite(str(bad / "depth" / "000003.png"), np.zeros((60, 80), np.uint16))
    frames = FramesFolder(bad)
    frames.read(2)
    with pytest.raises(InputError, match=r"depth/000003.png: expected a 160x120 16-bit single-channel depth image"):
        frames.read(3)


def test_missing_frames_and_schema(tmp_path, small_recording):
    folder, _ = small_recording
    bad = _copy(folder, tmp_path)
    (bad / "depth" / "000005.png").unlink()
    with pytest.raises(InputError, match="depth: 23 images, but meta.json says 24 frames"):
        FramesFolder(bad)
    meta = json.loads((bad / "meta.json").read_text())
    meta["schema"] = "obik.frames/9"
    (bad / "meta.json").write_text(json.dumps(meta))
    with pytest.raises(SchemaError, match="expected 'obik.frames/1'"):
        FramesFolder(bad)
