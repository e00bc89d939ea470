"""Identification from pose trajectories (TUM format): the reader, the evidence, real doors and drawers.

Real recordings are read from ../shared/realdata/articulation (never copied into the project);
the test that needs them skips, saying why, where they are absent.
"""

import json
import pathlib

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from obik_vision.cli import identify as identify_cli
from obik_vision.errors import InputError
from obik_vision.identify.evidence import relation_evidence
from obik_vision.identify.from_poses import identify_poses
from obik_vision.io.poses import parse_tum_trajectory, read_articulation_log, read_tum_trajectory, write_tum_trajectory

ARTICULATION = pathlib.Path(__file__).resolve().parents[1].parent / "shared" / "realdata" / "articulation"
# the README's labels: these two kitchen logs and drawer.txt are drawers, the rest doors
DRAWERS = {"kitchen-M2U00394", "kitchen-M2U00407", "drawer"}


def _part(kind: str, n: int = 150, jitter_m: float = 0.002, jitter_rad: float = 0.01, jump: bool = True, seed=0):
    """A door (revolute, 80 degrees about a vertical hinge 40 cm from the part) or a drawer
    (prismatic, 40 cm), 2 m in front of the camera, with pose jitter and one 45-degree jump."""
    rng = np.random.default_rng(seed)
    s = 0.5 - 0.5 * np.cos(np.linspace(0, np.pi, n))
    hinge = np.array([0.0, 0.0, 2.0])
    arm = np.array([0.4, 0.0, 0.0])
    if kind == "revolute":
        R = Rotation.from_rotvec(np.outer(s * np.radians(80), [0, 1, 0]))
        t = hinge + R.apply(arm)
    else:
        R = Rotation.from_rotvec(np.zeros((n, 3)))
        t = hinge + arm + np.outer(s * 0.4, [0.2, 0.0, -1.0]) / np.hypot(0.2, 1.0)
    R = Rotation.from_rotvec(rng.normal(0, jitter_rad, (n, 3))) * R
    if jump:
        quats = R.as_quat()
        quats[n // 2] = (Rotation.from_rotvec([0.0, 0.0, np.radians(45)]) * R[n // 2]).as_quat()
        R = Rotation.from_quat(quats)
    t = t + rng.normal(0, jitter_m, t.shape)
    return np.arange(n) / 30.0, t, R.as_quat()


def test_tum_reader_takes_comments_and_rejects_bad_lines():
    times, t, q = parse_tum_trajectory("# header\n0 1 2 3 0 0 0 1\n\n0.5 1 2 3 0 0 0.6 0.8\n", "a.txt")
    assert times.tolist() == [0.0, 0.5] and t.shape == (2, 3) and np.allclose(q[1], [0, 0, 0.6, 0.8])
    for text, words in (
        ("0 1 2 3 0 0 0\n", "a.txt:1: expected 8 finite numbers"),
        ("0 1 2 3 0 0 0 x\n", "a.txt:1: not a number"),
        ("0 1 2 3 0 0 0 2\n", "a.txt:1: the quaternion"),
        ("1 1 2 3 0 0 0 1\n1 1 2 3 0 0 0 1\n", "time stamps must increase (pose 2"),
        ("# nothing\n", "no pose"),
    ):
        with pytest.raises(InputError, match=words.replace("(", r"\(")):
            parse_tum_trajectory(text, "a.txt")


def test_tum_trajectory_round_trips(tmp_path):
    times, t, q = _part("revolute", n=20)
    write_tum_trajectory(tmp_path / "p.txt", times, t, q)
    times2, t2, q2 = read_tum_trajectory(tmp_path / "p.txt")
    assert np.allclose(times2, times, atol=1e-6) and np.allclose(t2, t, atol=1e-6)
    assert np.allclose(np.abs((q2 * q).sum(axis=1)), 1.0, atol=1e-5)


@pytest.mark.parametrize("kind", ["revolute", "prismatic"])
def test_evidence_decides_a_jittery_joint_with_a_pose_jump(kind):
    times, t, q = _part(kind)
    ident, _ = identify_poses([(times, t, q)])
    assert [j.type for j in ident.structure.joints] == [kind]
    jt = ident.structure.joints[0]
    truth = [0.0, 1.0, 0.0] if kind == "revolute" else np.array([0.2, 0.0, -1.0]) / np.hypot(0.2, 1.0)
    assert abs(jt.axis @ truth) > np.cos(np.radians(3))
    # the noise reported is the jitter the fit leaves: the 2 mm of the positions and 1 cm of a
    # 0.57-degree rotation at the cube's 5 cm corners, per coordinate
    assert 0.001 < ident.sigma_m < 0.004
    assert any("by evidence" in n and "1 frames set aside" in n for n in ident.notes)


def test_a_small_arc_far_from_its_pivot_is_told_from_a_line_by_its_residuals():
    """A revolute joint 10 m away turning 3 degrees (an arc of 52 cm, 3.4 cm off its chord) is
    a revolute; the same part on the chord is a prismatic."""
    n = 200
    theta = np.radians(3) * np.linspace(-0.5, 0.5, n)
    x = np.array([[x, y, z] for x in (-0.03, 0.03) for y in (-0.03, 0.03) for z in (-0.03, 0.03)])
    pivot = np.array([0.0, 0.0, -10.0])
    R = Rotation.from_rotvec(np.outer(theta, [0, 1, 0])).as_matrix()
    rng = np.random.default_rng(0)
    u_arc = np.einsum("kij,j->ki", R - np.eye(3), -pivot) + rng.normal(0, 0.001, (n, 3))
    ev = relation_evidence(R, u_arc, np.zeros(3), x)
    assert ev.kind == "revolute" and ev.bic["prismatic"] - ev.bic["revolute"] > 100
    u_line = np.outer(10 * theta, [1.0, 0, 0]) + rng.normal(0, 0.001, (n, 3))
    ev = relation_evidence(np.tile(np.eye(3), (n, 1, 1)), u_line, np.zeros(3), x)
    assert ev.kind == "prismatic"


def test_a_still_part_is_rigid_to_the_ground():
    times, t, q = _part("prismatic", jump=False)
    t[:] = t[0] + np.random.default_rng(1).normal(0, 0.001, t.shape)
    ident, _ = identify_poses([(times, t, q)])
    assert not ident.structure.joints and ident.structure.static_bodies


def test_obik_identify_poses_writes_the_model(tmp_path):
    for name, kind in (("door", "revolute"), ("drawer", "prismatic")):
        write_tum_trajectory(tmp_path / f"{name}.txt", *_part(kind, n=80, seed=len(name)))
    out = tmp_path / "out"
    argv = ["--poses", str(tmp_path / "door.txt"), str(tmp_path / "drawer.txt"), "--out", str(out), "--no-report"]
    assert identify_cli.main(argv) == 0
    model = json.loads((out / "model.json").read_text())
    assert sorted(j["type"] for j in model["joints"]) == ["prismatic", "revolute"]
    assert model["noise"]["source"].startswith("estimated from the poses' jitter")
    assert (out / "joints.npz").exists()


def test_obik_identify_poses_names_a_bad_file_and_writes_nothing(tmp_path, capsys):
    (tmp_path / "bad.txt").write_text("0 1 2 3 0 0 0 1\n0.1 1 2\n")
    assert identify_cli.main(["--poses", str(tmp_path / "bad.txt"), "--out", str(tmp_path / "out")]) != 0
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "bad.txt:2: expected 8 finite numbers" in err[0]
    assert not (tmp_path / "out").exists()


@pytest.mark.slow
def test_real_doors_and_drawers_every_type_right_with_no_noise_given():
    logs = sorted(ARTICULATION.glob("*.txt")) + sorted(ARTICULATION.glob("*.log"))
    logs = [p for p in logs if p.name != "LICENSE"]
    if not logs:
        pytest.skip(f"real recordings absent: {ARTICULATION} (../shared/realdata is not beside the project)")
    wrong = []
    for path in logs:
        t, q = read_articulation_log(path)
        ident, _ = identify_poses([(np.arange(len(t)) / 30.0, t, q)])
        want = ["prismatic" if path.stem in DRAWERS else "revolute"]
        if [j.type for j in ident.structure.joints] != want:
            wrong.append((path.name, [j.type for j in ident.structure.joints], want))
    assert not wrong
