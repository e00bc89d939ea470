"""obik-run: a pipeline end to end in a subprocess, and pipeline files that must be refused."""

import json
import math
import pathlib
import textwrap

import numpy as np
import pytest

from obik_vision.errors import InputError
from obik_vision.io.common import read_npz
from obik_vision.io.pipeline import read_pipeline
from obik_vision.resources import PIPELINES_DIR

from .helpers import SMALL, one_error_line, run_cli, write

PIPELINES = PIPELINES_DIR

# paper-2r at 160x120, 30 frames, ground-truth tracks with 1 mm noise, a 3-second servo
TINY = textwrap.dedent(
    f"""
    name = "tiny"
    [record]
    scene = "paper-2r"
    frames = 30
    width = {SMALL["width"]}
    height = {SMALL["height"]}
    [tracks]
    method = "groundtruth"
    [tracks.groundtruth]
    noise_mm = 1
    [identify]
    noise_mm = 1.0
    [servo]
    start = [0.785398, 0.785398]
    goal = [-0.785398, -0.785398]
    seconds = 3
    """
)


def test_run_end_to_end(tmp_path):
    pipe = write(tmp_path / "tiny.toml", TINY)
    out = tmp_path / "run"
    proc = run_cli("obik-run", str(pipe), "--out", str(out), "-q")
    assert proc.returncode == 0, proc.stderr
    for f in (
        "pipeline.toml",
        "resolved.json",
        "run.json",
        "run.rrd",
        "frames/meta.json",
        "frames/groundtruth.npz",
        "tracks.npz",
        "identify/model.json",
        "identify/joints.npz",
        "identify/report.md",
        "servo/servo.npz",
        "servo/servo.png",
    ):
        assert (out / f).is_file(), f
    assert not list(tmp_path.rglob(".*partial"))
    run = json.loads((out / "run.json").read_text())
    assert run["schema"] == "obik.run/1" and run["status"] == "complete"
    st = run["stages"]
    assert [s["status"] for s in st.values()] == ["done"] * 4
    assert st["record"]["frames"] == 30 and st["record"]["excitation"] == "paper"
    assert st["record"]["command"].startswith("obik-record --scene paper-2r --out frames --frames 30")
    assert st["tracks"]["command"] == "obik-gt-tracks frames --out tracks.npz --noise-mm 1 --seed 0"
    ident = st["identify"]
    assert ident["bodies"] == 3 and ident["structure"] == "chain"
    assert ident["vs_simulator"]["structure_ok"]
    assert set(ident["vs_simulator"]["joint_rmse"]) == {"shoulder_deg", "elbow_deg"}
    assert all(0 < v < 1 for v in ident["vs_simulator"]["joint_rmse"].values())  # degrees, at 1 mm
    servo = read_npz(out / "servo" / "servo.npz", "obik.servo/1", ("true_joints", "goal_sim"))
    final = np.degrees(servo["true_joints"][-1] - servo["goal_sim"])
    assert st["servo"]["final_error"] == pytest.approx(dict(zip(["shoulder_deg", "elbow_deg"], final)), abs=1e-3)
    assert all(s["seconds"] >= 0 for s in st.values())
    # every stage's recorded provenance is its own command, with paths relative to the run folder
    meta = json.loads((out / "frames" / "meta.json").read_text())
    assert meta["source"]["command"] == st["record"]["command"]
    resolved = json.loads((out / "resolved.json").read_text())
    assert resolved["servo"]["limit"] == ["inf"] and resolved["tracks"]["image"]["max_tracks"] == 300
    # the same output again needs --overwrite, and leaves the run as it was
    proc = run_cli("obik-run", str(pipe), "--out", str(out), "-q")
    assert "already holds files (give --overwrite" in one_error_line(proc, "obik-run")
    assert json.loads((out / "run.json").read_text()) == run


def test_run_that_cannot_decide_skips_servo(tmp_path):
    """A still mechanism: identification finds nothing moving, the servo stage is skipped, not forced."""
    pipe = write(tmp_path / "tiny.toml", TINY)
    out = tmp_path / "run"
    proc = run_cli(
        "obik-run", str(pipe), "--out", str(out), "--set", "record.excitation=still", "--set", "record.frames=8", "-q"
    )
    assert proc.returncode == 0, proc.stderr
    assert "stage servo skipped: identification could not decide" in proc.stderr
    run = json.loads((out / "run.json").read_text())
    assert run["status"] == "undecided"
    assert run["stages"]["identify"]["status"] == "undecided"
    assert run["stages"]["identify"]["structure"] == "static"
    assert run["stages"]["servo"]["status"] == "skipped" and "static" in run["stages"]["servo"]["reason"]
    assert not (out / "servo").exists() and (out / "identify" / "model.json").is_file()


def test_image_tracks_and_a_failed_stage(tmp_path):
    """method = "image" runs obik-track; a stage that fails keeps the stages before it, says which
    stage failed in run.json and one error line, and exits 1."""
    pipe = write(tmp_path / "tiny.toml", TINY.replace('method = "groundtruth"', 'method = "image"'))
    bad_noise = write(tmp_path / "noise.json", "{not json")
    text = pipe.read_text().replace("noise_mm = 1.0\n[servo]", f'noise = "{bad_noise.name}"\n[servo]')
    write(pipe, text)
    out = tmp_path / "run"
    proc = run_cli("obik-run", str(pipe), "--out", str(out), "--set", "record.frames=6", "--no-rrd", "-q")
    line = one_error_line(proc, "obik-run")
    assert "stage identify failed: " in line and "noise.json: not valid JSON" in line
    run = json.loads((out / "run.json").read_text())
    assert run["status"] == "failed"
    assert [s["status"] for s in run["stages"].values()] == ["done", "done", "failed", "not run"]
    assert run["stages"]["tracks"]["command"].startswith("obik-track frames --out tracks.npz --max-tracks 300")
    assert run["stages"]["tracks"]["tracks"] > 0
    assert (out / "tracks.npz").is_file() and not (out / "identify").exists() and not (out / "run.rrd").exists()


def _pipeline(tmp_path, text: str) -> pathlib.Path:
    return write(tmp_path / "p.toml", textwrap.dedent(text))


MINIMAL = """
[record]
scene = "paper-2r"
[tracks]
method = "groundtruth"
[identify]
"""


@pytest.mark.parametrize(
    "text, match",
    [
        (MINIMAL + "refine = true\nrefin = false\n", r"p.toml: identify.refin: unknown key in \[identify\] \(known: "),
        (MINIMAL + "[servos]\nstart = 0\n", r"p.toml: unknown section \[servos\]"),
        (MINIMAL.replace('scene = "paper-2r"', 'scene = "paper-2r"\nframes = "forty"'), r"record.frames: expected an"),
        (MINIMAL.replace('scene = "paper-2r"', 'scene = "paper-2r"\nframes = 1.5'), r"record.frames: expected an int"),
        (MINIMAL.replace('scene = "paper-2r"', 'scene = "paper-2r"\nframes = true'), r"got boolean True"),
        (MINIMAL.replace('scene = "paper-2r"', 'scene = "paper-2r"\nframes = 1'), r"record.frames: 1 is below"),
        (MINIMAL.replace('method = "groundtruth"', ""), r"p.toml: tracks.method: missing \(required in \[tracks\]\)"),
        (MINIMAL.replace('method = "groundtruth"', 'method = "klt"'), r"tracks.method: 'klt' is not one of"),
        (MINIMAL.replace("[identify]\n", ""), r"p.toml: missing section \[identify\]"),
        (MINIMAL.replace('scene = "paper-2r"', ""), r"needs exactly one of scene"),
        (MINIMAL + "noise_mm = 1\nnoise = 'p.toml'\n", r"takes noise_mm or noise, not both"),
        (MINIMAL + 'noise = "calib/none.json"\n', r"identify.noise: .*none.json not found \(paths are relative"),
        (MINIMAL + "[servo]\nstart = [0, 'a']\ngoal = 0\n", r"servo.start: expected a number or a list of numbers"),
        (MINIMAL + "[servo]\nstart = 0\n", r"servo.goal: missing"),
        (MINIMAL + "[tracks.klt]\n", r"tracks.klt: unknown key in \[tracks\] \(known: method, \[tracks.groundtruth\]"),
        ("[record\n", r"p.toml: not valid TOML: "),
        ('record = "x"\n', r"p.toml: record must be a section \[record\], got a string"),
    ],
)
def test_bad_pipeline_files(tmp_path, text, match):
    with pytest.raises(InputError, match=match):
        read_pipeline(_pipeline(tmp_path, text))


def test_pipeline_defaults_and_overrides(tmp_path):
    pipe = read_pipeline(
        _pipeline(tmp_path, MINIMAL + "[servo]\nstart = 0.5\ngoal = [0, 1]\n"),
        ("record.frames=40", "tracks.method=image", "tracks.image.max_tracks=50", 'record.camera="top"'),
    )
    assert pipe.name == "p" and pipe.record["frames"] == 40 and pipe.record["camera"] == "top"
    assert pipe.record["fps"] == 30.0 and pipe.identify["noise_mm"] is None and pipe.identify["refine"]
    assert pipe.tracks == {
        "method": "image",
        "groundtruth": {"noise_mm": 0.0, "seed": 0},
        "image": {"max_tracks": 50, "min_distance": 8, "depth_noise": None},
    }
    assert pipe.servo["start"] == [0.5] and pipe.servo["goal"] == [0.0, 1.0] and pipe.servo["limit"] == [math.inf]
    with pytest.raises(InputError, match=r"--set record.frames: expected an integer, got string 'many'"):
        read_pipeline(_pipeline(tmp_path, MINIMAL), ("record.frames=many",))
    with pytest.raises(InputError, match=r"--set frames=3: expected SECTION.KEY=VALUE"):
        read_pipeline(_pipeline(tmp_path, MINIMAL), ("frames=3",))


@pytest.mark.parametrize("name", ["paper-2r", "3r", "rp", "gantry", "tree"])
def test_shipped_pipelines_read(name):
    pipe = read_pipeline(PIPELINES / f"{name}.toml")
    assert pipe.name == name and pipe.record["scene"] == name and pipe.servo is not None


def test_run_refuses_bad_input_before_any_work(tmp_path):
    out = tmp_path / "run"
    proc = run_cli("obik-run", str(tmp_path / "none.toml"), "--out", str(out))
    assert "none.toml: not found" in one_error_line(proc, "obik-run")
    pipe = _pipeline(tmp_path, MINIMAL + "[servo]\nstart = [0, 0, 0]\ngoal = 0\n")
    proc = run_cli("obik-run", str(pipe), "--out", str(out))
    assert "p.toml: servo.start: 3 values, scene paper-2r has 2 joints" in one_error_line(proc, "obik-run")
    pipe = _pipeline(tmp_path, MINIMAL.replace("paper-2r", "crane9"))
    proc = run_cli("obik-run", str(pipe), "--out", str(out))
    assert "p.toml: [record]: unknown scene 'crane9'" in one_error_line(proc, "obik-run")
    assert not out.exists() and not list(tmp_path.glob(".*partial"))


@pytest.mark.slow
def test_a_pipeline_of_ones_own_mjcf_servoes_it(tmp_path):
    """``model =`` in [record] (any MJCF, here paper-2r's copied out of the package) runs every
    stage, the servo included, on that file."""
    import shutil

    from obik_vision.resources import SCENES_DIR

    shutil.copytree(SCENES_DIR, tmp_path / "mine")
    (tmp_path / "mine" / "paper-2r.xml").rename(tmp_path / "mine" / "arm.xml")
    pipe = write(tmp_path / "own.toml", TINY.replace('scene = "paper-2r"', 'model = "mine/arm.xml"'))
    out = tmp_path / "run"
    proc = run_cli("obik-run", str(pipe), "--out", str(out), "-q")
    assert proc.returncode == 0, proc.stderr
    st = json.loads((out / "run.json").read_text())["stages"]
    assert [s["status"] for s in st.values()] == ["done"] * 4
    assert " --model " in st["servo"]["command"] and "arm.xml" in st["servo"]["command"]
    assert all(abs(v) < 3.0 for v in st["servo"]["final_error"].values())  # degrees, after 3 s
