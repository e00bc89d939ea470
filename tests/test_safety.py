"""The safety layer in simulation: a link occluded, wrong points, a joint pushed past its
identified range, Ctrl-C and SIGTERM; and the plant seam (obik-servo --model FILE.xml)."""

import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from obik_vision.control.pid import PID
from obik_vision.control.plant import MujocoPlant, Occlusion, Plant
from obik_vision.control.safety import Safety, SafetySettings
from obik_vision.control.servo import GroundTruthEyes, goal_from_pose, probe, servo
from obik_vision.identify.pipeline import identify
from obik_vision.io.common import read_npz
from obik_vision.io.frames import FramesFolder
from obik_vision.io.model import mechanism_from, model_dict
from obik_vision.observe.observer import Observer
from obik_vision.sim.groundtruth import groundtruth_tracks
from obik_vision.sim.scene import load_scene
from obik_vision.sim.simulator import Simulator

from .helpers import SMALL, one_error_line, run_cli

SIGMA_M = 0.001
START, GOAL_Q = np.array([0.5, 0.5]), np.array([0.2, 0.3])


@pytest.fixture(scope="module")
def model_2r(small_recording):
    folder, result = small_recording
    tracks = groundtruth_tracks(result.groundtruth, FramesFolder(folder).intrinsics, SIGMA_M, np.random.default_rng(0))
    return mechanism_from(identify(tracks, SIGMA_M), tracks)


def _loop(model, eyes=None, seconds=5.0, goal=None, on_step=None, occlusions=(), **safety):
    """A PID servo of paper-2r from START to GOAL_Q (or ``goal`` in the model's joint space)."""
    plant = MujocoPlant(Simulator(load_scene("paper-2r"), **SMALL))
    try:
        eyes = eyes or GroundTruthEyes(SIGMA_M, np.random.default_rng(1))
        target = goal_from_pose(plant, Observer(model), GOAL_Q) if goal is None else goal
        plant.reset(START)
        mapping = probe(plant, Observer(model, sigma_m=SIGMA_M), np.array([2.0, 2.0]), eyes)
        plant.reset(START)
        plant.occlude(occlusions)
        guard = Safety(model, plant.command_limits, plant.period_s, SIGMA_M, SafetySettings(**safety))
        pid = PID([1.0, 1.0], [0.3, 0.3], [1.0, 0.5], [5.0, 5.0])
        observer = Observer(model, np.random.default_rng(0), sigma_m=SIGMA_M)
        frames = int(round(seconds / plant.period_s))
        return servo(plant, observer, pid, mapping, target, frames, eyes, guard, on_step=on_step), guard
    finally:
        plant.sim.close()


def test_a_link_occluded_for_2_s_zeroes_every_command_within_3_frames_then_recovers(model_2r):
    scene = load_scene("paper-2r")
    occ = Occlusion(scene.body_names.index("link2"), 0.5, 2.0)
    res, _ = _loop(model_2r, seconds=8.0, occlusions=(occ,))
    hidden = np.flatnonzero([occ.active(t) for t in res.times])  # as the plant hides it
    assert len(hidden) == 60
    assert (~res.observed[hidden]).any(axis=1).all()  # the elbow is missing all along
    zeroed = hidden[2:]  # from the third hidden frame on
    assert (res.commands[zeroed] == 0).all() and res.held[zeroed].all()
    assert not res.held[: hidden[0]].any()
    assert (res.commands[hidden[-1] + 10 :] != 0).any(axis=1).mean() > 0.5  # commands resume
    np.testing.assert_array_equal(res.integral[zeroed], res.integral[zeroed[:1]].repeat(len(zeroed), 0))
    assert np.abs(np.degrees(res.true_joints[-1] - GOAL_Q)).max() < 1.0  # recovered
    assert res.stop is None


class CorruptEyes(GroundTruthEyes):
    """Keypoints with noise, and for ``seconds`` from ``start_s`` a ``fraction`` of those seen
    replaced by points anywhere in the scene's box (wrong matches)."""

    def __init__(self, fraction, start_s, seconds, box):
        super().__init__(SIGMA_M, np.random.default_rng(2))
        self.fraction, self.start_s, self.seconds, self.box = fraction, start_s, seconds, box
        self.t0 = None

    def see(self, plant):
        p = super().see(plant)
        self.t0 = plant.time_s if self.t0 is None else self.t0
        if self.start_s <= plant.time_s - self.t0 < self.start_s + self.seconds:
            seen = np.flatnonzero(np.isfinite(p).all(axis=1))
            wrong = self.rng.choice(seen, int(round(self.fraction * len(seen))), replace=False)
            p[wrong] = self.rng.uniform(*self.box, size=(len(wrong), 3))
        return p


def test_30_percent_wrong_points_for_1_s_never_command_beyond_the_limits(model_2r):
    ref = np.concatenate([b.reference_positions_m for b in model_2r.bodies])
    ref = ref[np.isfinite(ref).all(axis=1)]
    box = (ref.min(axis=0) - 0.2, ref.max(axis=0) + 0.2)
    limit, rate = 1.5, 6.0  # N m, N m/s
    eyes = CorruptEyes(0.3, 1.0, 1.0, box)
    res, guard = _loop(model_2r, eyes, seconds=4.0, max_command=np.full(2, limit), max_rate=np.full(2, rate))
    assert eyes.t0 is not None
    assert np.abs(res.commands).max() <= limit + 1e-12
    step = np.abs(np.diff(np.vstack([np.zeros(2), res.commands]), axis=0))
    # every change is within the rate, except a zeroing (the safe side of every limit)
    zeroed = (res.commands == 0).all(axis=1)
    assert (step[~zeroed] <= rate * guard.period_s + 1e-12).all()
    assert res.stop is None
    corrupt = (res.times >= 1.0) & (res.times < 2.0)
    assert res.observed[corrupt].all(axis=1).mean() > 0.5  # RANSAC still sees through most of it


def test_a_fit_residual_jump_holds_the_mechanism(model_2r):
    """Every point scattered by 6 mm for half a second (a camera glitch, points wrong but not
    wrong enough to be rejected): the residual jumps, the commands are zeroed."""

    class Shaky(GroundTruthEyes):
        def see(self, plant):
            p = super().see(plant)
            return p + (self.rng.normal(0, 0.006, p.shape) if 1.0 <= plant.time_s < 1.5 else 0.0)

    res, _ = _loop(model_2r, Shaky(SIGMA_M, np.random.default_rng(3)), seconds=3.0)
    shaky = (res.times >= 1.0) & (res.times < 1.5)
    assert res.held[shaky].mean() > 0.5 and not res.held[res.times < 1.0].any()
    assert (res.commands[res.held] == 0).all()


def test_a_joint_pushed_past_its_identified_range_stops_the_run(model_2r):
    ranges = np.array([j.observed_range for j in model_2r.joints])
    goal = ranges[:, 1] + np.radians(90)  # beyond every range by far more than the margin
    res, guard = _loop(model_2r, goal=goal, seconds=10.0)
    assert res.stop is not None and "left its identified range" in res.stop
    assert len(res.times) < 300
    assert (res.commands[-1] == 0).all()
    name = res.stop.split()[1]
    j = list(model_2r.joint_names).index(name)
    lo, hi = guard.ranges[j]
    assert not lo <= res.estimated[-1, j] <= hi


class Recorder(MujocoPlant):
    """A simulated plant that keeps what it was sent."""

    def __init__(self, sim):
        super().__init__(sim)
        self.sent = []

    def send(self, commands):
        self.sent.append(np.array(commands))
        super().send(commands)


def test_ctrl_c_zeroes_the_commands_and_keeps_the_frames_so_far(model_2r):
    plant = Recorder(Simulator(load_scene("paper-2r"), **SMALL))
    assert isinstance(plant, Plant)
    goal = goal_from_pose(plant, Observer(model_2r), GOAL_Q)
    plant.reset(START)
    eyes = GroundTruthEyes(SIGMA_M, np.random.default_rng(1))
    mapping = probe(plant, Observer(model_2r, sigma_m=SIGMA_M), np.array([2.0, 2.0]), eyes)
    plant.sent.clear()
    guard = Safety(model_2r, plant.command_limits, plant.period_s, SIGMA_M)

    def interrupt(k, obs, u):
        if k == 10:
            raise KeyboardInterrupt

    pid = PID([1.0, 1.0], [0.0, 0.0], [1.0, 0.5], [5.0, 5.0])
    res = servo(plant, Observer(model_2r, sigma_m=SIGMA_M), pid, mapping, goal, 100, eyes, guard, on_step=interrupt)
    plant.sim.close()
    assert res.stop == "interrupted (Ctrl-C)"
    assert len(res.times) == 11 and len(plant.sent) == 11
    assert (np.abs(plant.sent[-2]) > 0).any()  # it was moving ...
    np.testing.assert_array_equal(plant.sent[-1], 0.0)  # ... and the last command is zero


def test_obik_servo_on_an_mjcf_of_ones_own_and_sigterm_keeps_its_files(tmp_path, model_2r):
    """``--model FILE.xml``: any MJCF (here paper-2r's, as a file outside data/). SIGTERM in the
    middle of the run: commands zeroed, servo.npz complete with the frames so far, exit 143."""
    import json
    import shutil

    from obik_vision.sim.scene import resolve_scene_path

    src = resolve_scene_path("paper-2r")
    shutil.copytree(src.parent, tmp_path / "mine")
    mjcf = tmp_path / "mine" / "my_arm.xml"
    (tmp_path / "mine" / "paper-2r.xml").rename(mjcf)
    model = tmp_path / "model.json"
    model.write_text(json.dumps(model_dict(model_2r)))
    args = ["--start=0.5,0.5", "--goal=0.2,0.3", "--noise-mm", "1"]
    out = tmp_path / "short"
    proc = run_cli("obik-servo", str(model), "--model", str(mjcf), *args, "--seconds", "2", "--out", str(out))
    assert proc.returncode == 0, proc.stderr
    data = read_npz(out / "servo.npz", "obik.servo/1", ("times", "held", "stop"))
    assert len(data["times"]) == 60 and str(data["stop"]) == "" and not data["held"].any()

    out = tmp_path / "long"
    cmd = [sys.executable, "-m", "obik_vision.cli.servo", str(model), "--model", str(mjcf), *args]
    child = subprocess.Popen(
        [*cmd, "--seconds", "600", "--out", str(out)], stderr=subprocess.PIPE, text=True, cwd=tmp_path
    )
    lines = []
    deadline = time.monotonic() + 300
    for line in child.stderr:  # the progress bar is drawn once the loop runs
        lines.append(line)
        if "servoing:" in line or time.monotonic() > deadline:
            break
    time.sleep(1.0)
    child.send_signal(signal.SIGTERM)
    rest = child.communicate(timeout=120)[1]
    assert child.returncode == 143, "".join(lines) + rest
    assert "interrupted (SIGTERM): commands zeroed" in rest
    data = read_npz(out / "servo.npz", "obik.servo/1", ("times", "commands", "stop"))
    assert str(data["stop"]) == "interrupted (SIGTERM)"
    assert 0 < len(data["times"]) < 600 * 30
    assert (out / "servo.png").is_file() and (out / "model.json").is_file()


def test_obik_servo_names_a_missing_mjcf(tmp_path, model_2r):
    import json

    model = tmp_path / "model.json"
    model.write_text(json.dumps(model_dict(model_2r)))
    proc = run_cli(
        "obik-servo", str(model), "--model", str(tmp_path / "nope.xml"), "--start=0,0", "--goal=0,0", "--out", "o"
    )
    assert "nope.xml: no such MJCF file" in one_error_line(proc, "obik-servo")


class CameraAndDrives:
    """A plant as a user writes one for a real robot (the README's): frames from a camera, commands
    to drives, no ground truth. Here the camera and the drives are a simulator's, used only
    through those two calls."""

    def __init__(self, sim):
        self._sim = sim
        self.actuator_names = tuple(sim.scene.actuator_names)
        self.command_limits = np.array(sim.model.actuator_ctrlrange, float)
        self.period_s = 1.0 / sim.fps
        self.time_s = 0.0

    def frame(self):
        from obik_vision.camera import RGBDFrame

        rgb, depth, _ = self._sim.render()
        self.time_s = self._sim.time_s
        return RGBDFrame(int(round(self.time_s * self._sim.fps)), self.time_s, rgb, depth, self._sim.intrinsics)

    def send(self, commands):
        self._sim.step_frame(np.asarray(commands, float))

    def truth(self):
        return None


@pytest.mark.slow
def test_a_plant_of_ones_own_is_servoed_to_an_image_goal_through_the_seam_alone():
    """Image eyes, the probe, the goal from one image and the loop, on a plant that is not a
    MujocoPlant: the servo settles within a degree of the pose the goal image shows. 640x480:
    at 160x120 paper-2r's links show no corners of their own."""
    from obik_vision.control.session import ServoSettings, goal_from_image, servo_plant

    from .helpers import TOL, one_frame_model

    sim = Simulator(load_scene("paper-2r"), 640, 480)
    q_ref, q_goal, q_start = np.array([0.3, 0.5]), np.array([0.6, 0.3]), np.array([0.4, 0.6])
    model = one_frame_model(sim, q_ref)
    robot = CameraAndDrives(sim)
    assert isinstance(robot, Plant) and not isinstance(robot, MujocoPlant)
    sim.reset(q_goal)
    goal, found = goal_from_image(model, robot.frame())
    sim.reset(q_start)
    gains = dict(kp=[1.0, 1.0], ki=[0.0, 0.0], kd=[1.0, 0.5], limit=[5.0, 5.0])
    run = servo_plant(model, robot, goal, ServoSettings(**gains, seconds=6.0))
    final = sim.joint_values()
    sim.close()
    assert run.stop is None and np.isnan(run.true_joints).all()
    assert np.abs(np.degrees(final - q_goal)).max() < TOL["settled_deg"], np.degrees(final - q_goal)


def test_gains_from_the_probe_undo_the_joints_inertia_and_coupling():
    """A joint pushed from rest for t by a unit input moves g t^2 / 2, g its acceleration per
    unit input (a neighbour's reaction included): the inputs for the accelerations the loop
    wants are the inverse of g, the loop's poles at omega; an undecided joint gets none."""
    from dataclasses import replace

    from obik_vision.control.mapping import gains_from_probe, mapping_from_response
    from obik_vision.errors import InputError

    t, m = 0.2, np.array([0.05, 3.0])
    response = np.diag(t**2 / (2 * m)) * [1.0, -1.0]
    response[0, 1] = 0.1 * response[1, 1]  # a neighbour's reaction
    accel = 2 * response.T / t**2  # (J, A)
    mapping = replace(mapping_from_response(9 * response), early_response=response, early_s=t, push_s=3 * t)
    kp, ki, kd, gained = gains_from_probe(mapping, 2.0)
    w = 2 * np.pi * 2.0
    np.testing.assert_allclose([kp, ki, kd], [[3 * w**2] * 2, [w**3] * 2, [3 * w] * 2])
    np.testing.assert_allclose(gained.input_matrix @ accel, np.eye(2), atol=1e-12)
    np.testing.assert_allclose(gained.inputs(np.array([1.0, 0.0]), 2), np.linalg.inv(accel)[:, 0])
    same = np.array([[1.0, 1.0], [1.0, 1.0]])
    undecided = replace(mapping_from_response(same), early_response=same, early_s=t, push_s=3 * t)
    assert not undecided.decided.any()
    kp, _, _, none = gains_from_probe(undecided, 2.0)
    np.testing.assert_array_equal(kp, 0.0)
    np.testing.assert_array_equal(none.inputs(np.ones(2), 2), 0.0)
    # a joint not seen early (nan): from the whole push, 3 t long, which moved 9 times as far
    lost = replace(mapping, early_response=np.where(np.eye(2, dtype=bool), np.nan, response))
    np.testing.assert_allclose(gains_from_probe(lost, 2.0)[3].input_matrix, gained.input_matrix, atol=1e-12)
    with pytest.raises(InputError, match="need a probe"):
        gains_from_probe(mapping_from_response(response), 2.0)
