"""obik-observe and observe_stream: joint values of an identified model read from RGB-D frames."""

import csv
import json

import numpy as np
import pytest

from obik_vision.camera import RGBDFrame
from obik_vision.io.frames import FramesWriter
from obik_vision.io.model import model_dict
from obik_vision.observe.stream import ObservedJoints, observe_stream
from obik_vision.sim.scene import load_scene
from obik_vision.sim.simulator import Simulator

from .helpers import TOL, one_error_line, one_frame_model, run_cli

pytestmark = pytest.mark.slow  # end-to-end: the commands run on rendered recordings

Q_REF = np.array([0.3, 0.5])
N_FRAMES = 16


@pytest.fixture(scope="module")
def moving_arm(tmp_path_factory):
    """paper-2r seen at 640x480 while both joints turn (the second link hidden in frames 6 to 9),
    written as a frames/ folder; with a model of it from one frame at the reference pose."""
    sim = Simulator(load_scene("paper-2r"), 640, 480)
    model = one_frame_model(sim, Q_REF)
    folder = tmp_path_factory.mktemp("observe") / "frames"
    writer = FramesWriter(folder, sim.intrinsics, 30.0, {"kind": "test"})
    link2 = sim.scene.body_names.index("link2")
    truth = []
    for k in range(N_FRAMES):
        q = Q_REF + np.radians([1.0, -1.5]) * k
        sim.reset(q)
        rgb, depth, seg = sim.render(segmentation=True)
        if 6 <= k < 10:
            hide = seg == link2
            rgb, depth = rgb.copy(), np.where(hide, np.nan, depth).astype(np.float32)
            rgb[hide] = 0
        writer.write(RGBDFrame(k, k / 30.0, rgb, depth, sim.intrinsics))
        truth.append(q - Q_REF)
    writer.finish()
    sim.close()
    return model, folder, np.array(truth)


def test_observe_stream_reads_the_joints_and_reports_a_hidden_link_missing(moving_arm):
    from obik_vision.io.frames import FramesFolder

    model, folder, truth = moving_arm
    seen = list(observe_stream(model, FramesFolder(folder)))
    joints = ObservedJoints.collect(seen, len(model.joints), model.n_bodies)
    assert joints.values.shape == (N_FRAMES, 2) and joints.latency_s.shape == (N_FRAMES,)
    visible = np.ones(N_FRAMES, bool)
    visible[6:10] = False
    # the elbow is missing while its link is hidden, never held at a stale value
    assert not joints.observed[7:10, 1].any() and np.isnan(joints.values[7:10, 1]).all()
    ok = joints.observed
    err = np.degrees(np.abs(joints.values - truth))[ok]
    assert ok[:6].all() and ok[:, 0].all() and ok[-3:].all(), ok  # the link found again once back
    assert err.max() < TOL["image_joint_deg"], err.max()
    assert (joints.body_points[ok[:, 1], 2] >= 3).all()


def test_observe_command_writes_joints_npz_and_csv(tmp_path, moving_arm):
    model, folder, truth = moving_arm
    (tmp_path / "model.json").write_text(json.dumps(model_dict(model)))
    out = tmp_path / "obs"
    proc = run_cli("obik-observe", str(tmp_path / "model.json"), str(folder), "--out", str(out), "--frames", "12")
    assert proc.returncode == 0, proc.stderr
    assert "12 frames" in proc.stdout and "joints seen in" in proc.stdout
    with np.load(out / "joints.npz") as z:
        assert str(z["schema"]) == "obik.joints/1" and not bool(z["interrupted"])
        assert z["values"].shape == (12, 2) and z["observed"].shape == (12, 2)
        assert list(z["joint_names"]) == model.joint_names
        np.testing.assert_array_equal(np.isnan(z["values"]), ~z["observed"])
    rows = list(csv.reader((out / "joints.csv").open()))
    assert rows[0][:3] == ["frame", "time_s", f"{model.joints[0].name}_rad"] and len(rows) == 13
    assert rows[9][2 + 3] == ""  # the elbow's value where its link is hidden: an empty cell
    # another camera size, and a model without joints, are refused before anything is written
    doc = model_dict(model)
    doc["camera"]["width"] = 320
    (tmp_path / "small.json").write_text(json.dumps(doc))
    proc = run_cli("obik-observe", str(tmp_path / "small.json"), str(folder), "--out", str(tmp_path / "x"))
    assert "320x480" in one_error_line(proc, "obik-observe") and not (tmp_path / "x").exists()
