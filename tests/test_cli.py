"""The commands end to end in a subprocess, as a user runs them, and their bad-input paths."""

import json
import shutil

import numpy as np
import pytest

from obik_vision.io.frames import FramesFolder
from obik_vision.io.tracks import read_tracks

from .helpers import USER_MJCF, one_error_line, run_cli, write

TINY = ["--frames", "5", "--width", "160", "--height", "120", "-q"]


def test_record_then_groundtruth_tracks(tmp_path):
    out = tmp_path / "demo"
    proc = run_cli(
        "obik-record",
        "--scene",
        "paper-2r",
        "--out",
        str(out / "frames"),
        "--rrd",
        str(out / "r.rrd"),
        "--segmentation",
        *TINY,
    )
    assert proc.returncode == 0, proc.stderr
    frames = FramesFolder(out / "frames")
    assert len(frames) == 5 and frames.intrinsics.width == 160
    assert (out / "frames" / "segmentation" / "000004.png").is_file()
    meta = json.loads((out / "frames" / "meta.json").read_text())
    assert meta["source"]["scene"] == "paper-2r" and meta["source"]["excitation"] == "paper"
    assert (out / "r.rrd").stat().st_size > 1000
    proc = run_cli(
        "obik-gt-tracks",
        str(out / "frames"),
        "--noise-mm",
        "1",
        "--out",
        str(out / "tracks.npz"),
        "--rrd",
        str(out / "t.rrd"),
        "-q",
    )
    assert proc.returncode == 0, proc.stderr
    tracks = read_tracks(out / "tracks.npz")
    assert tracks.positions.shape == (23, 5, 3)
    assert tracks.meta["noise_sigma_m"] == pytest.approx(0.001)
    assert (tracks.descriptors[tracks.visible.any(axis=1)].any(axis=1)).mean() > 0.5
    assert not list(out.glob(".*partial"))


def test_record_a_user_model(tmp_path):
    model = write(tmp_path / "mine.xml", USER_MJCF)
    proc = run_cli("obik-record", "--model", str(model), "--out", str(tmp_path / "f"), *TINY)
    assert proc.returncode == 0, proc.stderr
    assert json.loads((tmp_path / "f" / "meta.json").read_text())["source"]["excitation"] == "multisine"


def test_unknown_scene(tmp_path):
    proc = run_cli("obik-record", "--scene", "crane9", "--out", str(tmp_path / "f"), *TINY)
    assert "unknown scene 'crane9'" in one_error_line(proc, "obik-record")
    assert not (tmp_path / "f").exists()


def test_mjcf_that_fails_to_load(tmp_path):
    model = write(tmp_path / "bad.xml", "<mujoco><worldbody><geom type='box'/></worldbody>")
    proc = run_cli("obik-record", "--model", str(model), "--out", str(tmp_path / "f"), *TINY)
    assert "bad.xml: MuJoCo could not load it" in one_error_line(proc, "obik-record")
    assert not (tmp_path / "f").exists()


def test_output_that_already_holds_a_recording(tmp_path):
    out = tmp_path / "f"
    assert run_cli("obik-record", "--scene", "rp", "--out", str(out), *TINY).returncode == 0
    before = (out / "meta.json").read_text()
    proc = run_cli("obik-record", "--scene", "rp", "--out", str(out), "--seed", "3", *TINY)
    assert "already holds files (give --overwrite" in one_error_line(proc, "obik-record")
    assert (out / "meta.json").read_text() == before
    proc = run_cli("obik-record", "--scene", "rp", "--out", str(out), "--seed", "3", "--overwrite", *TINY)
    assert proc.returncode == 0, proc.stderr
    assert json.loads((out / "meta.json").read_text())["source"]["seed"] == 3


def test_gt_tracks_bad_inputs(tmp_path, small_recording):
    folder, _ = small_recording
    proc = run_cli("obik-gt-tracks", str(tmp_path / "nothing"), "--out", str(tmp_path / "t.npz"))
    assert "no such folder" in one_error_line(proc, "obik-gt-tracks")
    bad = tmp_path / "copy"
    shutil.copytree(folder, bad)
    (bad / "intrinsic.json").unlink()
    proc = run_cli("obik-gt-tracks", str(bad), "--out", str(tmp_path / "t.npz"))
    assert "intrinsic.json: not found" in one_error_line(proc, "obik-gt-tracks")
    shutil.rmtree(bad)
    shutil.copytree(folder, bad)
    (bad / "groundtruth.npz").unlink()
    proc = run_cli("obik-gt-tracks", str(bad), "--out", str(tmp_path / "t.npz"))
    assert "groundtruth.npz: not found" in one_error_line(proc, "obik-gt-tracks")
    np.savez(bad / "groundtruth.npz", schema=np.array("obik.tracks/1"))
    proc = run_cli("obik-gt-tracks", str(bad), "--out", str(tmp_path / "t.npz"))
    assert "has schema 'obik.tracks/1', expected 'obik.groundtruth/1'" in one_error_line(proc, "obik-gt-tracks")
    assert not (tmp_path / "t.npz").exists()
    assert not list(tmp_path.glob(".t.npz*"))


def test_stage_options_state_their_command_line():
    """Each command's typed options and the command line obik-run records for them say the
    same thing: parsed by the command's own parser, that command line gives the options back."""
    import math

    from obik_vision.cli import gt_tracks, identify, record, servo, track

    cases = [
        (record, record.RecordOptions(out="frames", scene="paper-2r")),
        (
            record,
            record.RecordOptions(
                out="f",
                model="arm.xml",
                frames=40,
                fps=29.97,
                width=320,
                height=240,
                camera="top",
                excitation="multisine",
                seed=2,
                segmentation=True,
                depth_noise="calib/d435.json",
                noise_seed=3,
                depth_scale=1000.0,
            ),
        ),
        (gt_tracks, gt_tracks.GtTracksOptions(frames="frames", out="tracks.npz", noise_mm=1.5, seed=4)),
        (track, track.TrackOptions(source="frames", out="t.npz")),
        (
            track,
            track.TrackOptions(
                source="a.bag", out="t.npz", kind="bag", frames=9, max_tracks=50, min_distance=4, depth_noise="n.json"
            ),
        ),
        (identify, identify.IdentifyOptions(tracks="tracks.npz", out="identify", noise_mm=1.0)),
        (identify, identify.IdentifyOptions(tracks="t.npz", out="i", noise="c.json", refine=False, report=False)),
        (
            servo,
            servo.ServoOptions(
                model_file="identify/model.json",
                scene="paper-2r",
                out="servo",
                start=(0.785398, 0.785398),
                goal=(-0.5,),
                kp=(1.0, 2.0),
                limit=(math.inf,),
                noise_mm=1.0,
                seconds=3.0,
                seed=5,
                eyes="image",
            ),
        ),
        (
            servo,
            servo.ServoOptions(
                model_file="m.json",
                scene="rp",
                out="s",
                start=(0.0, 0.15),
                goal_image="goal.png",
                goal_depth="goal_depth.png",
                goal_depth_scale=1000.0,
                observer_sigma_mm=2.0,
                occlude=("boom:1:1", "jib:2:0.5"),
            ),
        ),
        (
            servo,
            servo.ServoOptions(
                model_file="m.json", scene="rp", out="s", start=(0.0,), goal_image="frames", goal_frame=7
            ),
        ),
    ]
    for module, options in cases:
        args = module.build_parser().parse_args(options.argv())
        assert type(options).from_args(args) == options, options
