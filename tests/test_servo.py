"""The servo loop on other wirings and under occlusion, robustness to wrong matches, bad input."""

import json

import numpy as np
import pytest

from obik_vision.control.pid import PID
from obik_vision.control.plant import MujocoPlant, Occlusion
from obik_vision.control.safety import Safety
from obik_vision.control.servo import GroundTruthEyes, goal_from_pose, probe, servo
from obik_vision.errors import InputError
from obik_vision.evaluate import model_joints_truth, true_actuator_mapping
from obik_vision.identify.pipeline import identify
from obik_vision.io.frames import FramesFolder
from obik_vision.io.model import mechanism_from, model_dict, read_actuation, read_model, with_actuation
from obik_vision.observe.observer import Observer
from obik_vision.sim.groundtruth import groundtruth_tracks, with_wrong_matches
from obik_vision.sim.scene import load_scene, permuted_actuators
from obik_vision.sim.simulator import Simulator

from .helpers import SMALL, one_error_line, run_cli


@pytest.fixture(scope="module")
def model_2r(small_recording):
    folder, result = small_recording
    tracks = groundtruth_tracks(result.groundtruth, FramesFolder(folder).intrinsics, 0.001, np.random.default_rng(0))
    return mechanism_from(identify(tracks, 0.001), tracks), result.groundtruth


def _safety(model, plant: MujocoPlant, **settings) -> Safety:
    from obik_vision.control.safety import SafetySettings

    return Safety(model, plant.command_limits, plant.period_s, 0.001, SafetySettings(**settings))


def test_mapping_and_servo_on_a_reversed_paper_2r(model_2r):
    """Actuators listed in reverse order, the new second one's gear negated: the probed mapping
    is the simulator's, and the servo still converges."""
    model, gt = model_2r
    base = load_scene("paper-2r")
    scene = permuted_actuators(base, [1, 0], [1.0, -1.0])
    assert scene.actuator_names == ("elbow", "shoulder")
    np.testing.assert_array_equal(scene.model.actuator_gear[:, 0], [1.0, -1.0])
    act0, sign0 = true_actuator_mapping(model, gt, base)
    act, sign = true_actuator_mapping(model, gt, scene)
    np.testing.assert_array_equal(act, 1 - act0)  # the same joints, the other actuator
    np.testing.assert_array_equal(sign, sign0 * np.where(act == 1, -1.0, 1.0))
    plant = MujocoPlant(Simulator(scene, **SMALL))
    goal = goal_from_pose(plant, Observer(model), np.array([0.2, 0.3]))
    plant.reset(np.array([0.5, 0.5]))
    mapping = probe(plant, Observer(model), np.array([2.0, 2.0]), GroundTruthEyes())
    np.testing.assert_array_equal(mapping.actuator_of_joint, act)
    np.testing.assert_array_equal(mapping.sign, sign)
    plant.reset(np.array([0.5, 0.5]))
    pid = PID([1.0, 1.0], [0.0, 0.0], [1.0, 0.5], [np.inf, np.inf])
    res = servo(plant, Observer(model), pid, mapping, goal, 150, GroundTruthEyes(), _safety(model, plant))
    plant.sim.close()
    assert np.abs(np.degrees(res.true_joints[-1] - [0.2, 0.3])).max() < 1.0
    # the mapping goes into the model and comes back out
    stored = read_actuation(
        with_actuation(model, mapping, list(scene.actuator_names), "probing"), list(scene.actuator_names)
    )
    np.testing.assert_array_equal(stored.actuator_of_joint, act)
    assert read_actuation(model, list(scene.actuator_names)) is None


def test_wrong_matches_at_most_double_the_joint_error(model_2r):
    """20% of the seen keypoints replaced by wrong matches (another body's point, or anywhere in
    the scene): the RMS joint error against the truth at most doubles."""
    model, gt = model_2r
    sim_joint, sign = model_joints_truth(model, gt, load_scene("paper-2r"))
    truth = sign * (gt.joint_values[:, sim_joint] - gt.joint_values[model.reference_frame, sim_joint])
    for mm in (1.0, 5.0, 10.0):
        err = {0.0: [], 0.2: []}
        for seed in range(3):
            rng = np.random.default_rng(seed)
            clean = np.where(gt.keypoints_visible[..., None], gt.keypoints_cam, np.nan)
            clean = clean + rng.normal(0, mm / 1000, clean.shape)
            bad, wrong = with_wrong_matches(clean, gt.keypoint_body, 0.2, rng)
            assert wrong.sum() == pytest.approx(0.2 * np.isfinite(clean[..., 0]).sum(), rel=0.05)
            for frac, pts in ((0.0, clean), (0.2, bad)):
                obs = Observer(model, np.random.default_rng(seed), sigma_m=mm / 1000)
                est = np.stack([obs.observe(pts[:, k], gt.times[k]).joint_values for k in range(pts.shape[1])])
                err[frac].append((est - truth + np.pi) % (2 * np.pi) - np.pi)
        rms = {f: np.sqrt(np.nanmean(np.concatenate(e) ** 2, axis=0)) for f, e in err.items()}
        assert (rms[0.2] <= 2.0 * rms[0.0]).all(), (mm, np.degrees(rms[0.0]), np.degrees(rms[0.2]))


def test_an_occluded_body_is_missing_gets_no_command_and_the_servo_recovers(model_2r):
    model, _ = model_2r
    scene = load_scene("paper-2r")
    plant = MujocoPlant(Simulator(scene, **SMALL))
    start, goal_q = np.array([0.5, 0.5]), np.array([0.2, 0.3])
    goal = goal_from_pose(plant, Observer(model), goal_q)
    plant.reset(start)
    eyes = GroundTruthEyes(0.001, np.random.default_rng(0))
    mapping = probe(plant, Observer(model), np.array([2.0, 2.0]), eyes)
    plant.reset(start)
    pid = PID([1.0, 1.0], [0.5, 0.5], [1.0, 0.5], [5.0, 5.0])
    plant.occlude((Occlusion(scene.body_names.index("link2"), 0.5, 1.0),))
    res = servo(plant, Observer(model), pid, mapping, goal, 300, eyes, _safety(model, plant))
    plant.sim.close()
    hidden = (res.times >= 0.5) & (res.times < 1.5)
    elbow = [
        j
        for j, jt in enumerate(model.joints)
        if jt.child_body == model.keypoint_body[scene.keypoint_names.index("kp_link2_0")]
    ]
    assert len(elbow) == 1
    e = elbow[0]
    assert hidden.sum() == 30
    assert not res.observed[hidden, e].any() and res.observed[~hidden, e].all()
    assert res.observed[:, 1 - e].all()  # the other joint is still seen
    assert (res.joint_commands[hidden, e] == 0).all()
    assert (res.commands[hidden, mapping.actuator_of_joint[e]] == 0).all()
    first = np.flatnonzero(hidden)[0]
    np.testing.assert_array_equal(res.integral[hidden, e], res.integral[first - 1, e])  # held, no windup
    assert np.abs(np.degrees(res.true_joints[-1] - goal_q)).max() < 1.0  # recovered


def test_probe_refuses_a_start_where_a_body_is_not_found_before_any_motion(model_2r):
    """A joint not observed at the start: its motion under the probes is unknown, and the other
    joint's alone does not decide its actuator (coupled links), so the probe refuses, naming the
    body, before it pushes anything."""
    model, _ = model_2r
    scene = load_scene("paper-2r")
    plant = MujocoPlant(Simulator(scene, **SMALL))
    start = np.array([0.5, 0.5])
    plant.reset(start)
    plant.occlude((Occlusion(scene.body_names.index("link2"), 0.0, 10.0),))
    with pytest.raises(InputError, match=r"start \[0\.5, 0\.5\]: the camera cannot find body\d .*cannot be probed"):
        probe(plant, Observer(model), np.array([2.0, 2.0]), GroundTruthEyes())
    np.testing.assert_array_equal(plant.truth(), start)  # nothing moved
    assert plant.time_s == 0.0
    plant.sim.close()


@pytest.fixture(scope="module")
def rp_model(tmp_path_factory):
    from obik_vision.sim.excitation import make_policy
    from obik_vision.sim.groundtruth import simulate_groundtruth

    sim = Simulator(load_scene("rp"), **SMALL)
    gt = simulate_groundtruth(sim, make_policy("multisine", sim, 60, np.random.default_rng(0)), 60)
    tracks = groundtruth_tracks(gt, sim.intrinsics, 0.001, np.random.default_rng(0))
    sim.close()
    path = tmp_path_factory.mktemp("rp") / "model.json"
    path.write_text(json.dumps(model_dict(mechanism_from(identify(tracks, 0.001), tracks))))
    return path


def test_servo_refuses_a_goal_that_hides_a_body_before_any_motion(tmp_path, rp_model):
    model = read_model(rp_model)
    plant = MujocoPlant(Simulator(load_scene("rp"), 320, 240))
    with pytest.raises(InputError, match="cannot find body"):
        goal_from_pose(plant, Observer(model), np.array([-1.7, 0.3]))  # the jib behind the boom
    plant.sim.close()
    out = tmp_path / "servo"
    proc = run_cli("obik-servo", str(rp_model), "--scene", "rp", "--start=0,0.15", "--goal=-1.7,0.3", "--out", str(out))
    line = one_error_line(proc, "obik-servo")
    assert "goal [-1.7, 0.3]: the camera cannot find body" in line and "have no goal" in line
    assert not out.exists() and not list(tmp_path.iterdir())
    for bad, why in (("link9:1:1", "has no body 'link9'"), ("boom:1", "expected BODY:START:SECONDS")):
        proc = run_cli(
            "obik-servo",
            str(rp_model),
            "--scene",
            "rp",
            "--start=0,0.15",
            "--goal=0,0.15",
            "--occlude",
            bad,
            "--out",
            str(out),
        )
        assert why in one_error_line(proc, "obik-servo")
    assert not out.exists()


def test_servo_refuses_a_goal_image_of_another_size_before_any_motion(tmp_path, rp_model):
    """A goal image that is not the model's camera size: one clear line, exit 1, no output."""
    import cv2

    color, depth = tmp_path / "goal.png", tmp_path / "goal_depth.png"
    cv2.imwrite(str(color), np.zeros((240, 320, 3), np.uint8))
    cv2.imwrite(str(depth), np.full((240, 320), 7500, np.uint16))
    out = tmp_path / "servo"
    args = ("obik-servo", str(rp_model), "--scene", "rp", "--start=0,0.15", "--out", str(out))
    proc = run_cli(*args, "--goal-image", str(color), "--goal-depth", str(depth), "--eyes", "image")
    assert proc.returncode == 1
    assert "320x240" in one_error_line(proc, "obik-servo") and "160x120" in proc.stderr
    assert not out.exists()
    proc = run_cli(*args, "--goal-image", str(color))
    assert "needs its depth image (--goal-depth)" in one_error_line(proc, "obik-servo")
    assert not out.exists()


def test_a_start_that_skips_the_probe_says_what_is_not_found(model_2r):
    """With a stored mapping there is no probe to refuse a start where a body is not found:
    ``unobserved_at_start`` names it (the CLI warns), and says nothing when all is seen."""
    from obik_vision.control.servo import GroundTruthEyes, unobserved_at_start

    model, _ = model_2r
    scene = load_scene("paper-2r")
    plant = MujocoPlant(Simulator(scene, **SMALL))
    plant.reset(np.array([0.5, 0.5]))
    assert unobserved_at_start(plant, Observer(model), GroundTruthEyes()) is None
    link2 = model.keypoint_body == model.joints[-1].child_body

    class Blind(GroundTruthEyes):
        def see(self, plant):
            return np.where(link2[:, None], np.nan, super().see(plant))

    message = unobserved_at_start(plant, Observer(model), Blind())
    plant.sim.close()
    assert message is not None and "cannot find body" in message and "not observed" in message


def test_a_second_answer_a_frame_does_not_rule_out_does_not_make_a_joint_jump(model_2r):
    """Half of the second link's points moved, consistently, to where a pose 40 degrees on would
    put them, and fitting that pose a little better than the true points fit theirs: the frame
    alone does not decide (within 9 sigma^2), and the observer keeps the answer that continues
    the last frame's, not the jump."""
    model, gt = model_2r
    obs = Observer(model, np.random.default_rng(0), sigma_m=1e-3)
    first = obs.observe(np.where(gt.keypoints_visible[:, 0, None], gt.keypoints_cam[:, 0], np.nan), 0.0)
    assert first.observed.all()
    pts = np.where(gt.keypoints_visible[:, 1, None], gt.keypoints_cam[:, 1], np.nan)
    child = obs.joints[-1].child
    link = np.flatnonzero((model.kinematics().keypoint_node == child) & np.isfinite(pts).all(axis=1))
    assert len(link) >= 6
    moved = link[len(link) // 2 :]
    jump = first.joint_values + np.array([0.0, np.radians(40.0)])
    pts[moved] = model.kinematics().keypoints_at(jump, moved)
    pts[link[: len(link) // 2]] += np.random.default_rng(1).normal(0, 3e-4, (len(link) // 2, 3))
    second = obs.observe(pts, 1 / 30)
    sim_joint, sign = model_joints_truth(model, gt, load_scene("paper-2r"))
    truth = sign * (gt.joint_values[1, sim_joint] - gt.joint_values[model.reference_frame, sim_joint])
    err = np.degrees(np.angle(np.exp(1j * (second.joint_values - truth))))
    assert np.abs(err).max() < 1.0, err


def test_run_servo_reports_the_session_and_a_given_mapping_skips_the_probe(model_2r):
    """The session: every frame goes to ``on_step``, the result carries the start, the goal and
    the mapping it probed; without noise, that mapping given back (a mapping stored with the
    model) gives the same run with no probing."""
    from obik_vision.control.session import ServoSettings, run_servo

    model, _ = model_2r
    scene = load_scene("paper-2r")
    settings = ServoSettings(np.ones(2), np.zeros(2), np.array([1.0, 0.5]), np.full(2, np.inf), seconds=1.0)
    start, goal_q = np.array([0.5, 0.5]), np.array([0.2, 0.3])
    steps = []
    first = run_servo(model, scene, start=start, goal_q=goal_q, settings=settings, on_step=steps.append)
    res = first.servo
    assert first.probed and first.fps == 30.0 and first.goal_keypoints_found is None
    assert res.true_joints.shape == (30, 2) and res.estimated.shape == (30, 2) and res.commands.shape == (30, 2)
    np.testing.assert_array_equal(first.start_sim, start)
    np.testing.assert_array_equal(first.goal_sim, goal_q)
    np.testing.assert_array_equal(res.true_joints[0], start)
    assert [s.index for s in steps] == list(range(30)) and {s.n_frames for s in steps} == {30}
    assert steps[3].time_s == pytest.approx(0.1) and steps[0].joint_names == first.joint_names
    np.testing.assert_array_equal(steps[-1].commands, res.commands[-1])
    again = run_servo(model, scene, start=start, goal_q=goal_q, settings=settings, actuation=first.mapping)
    assert not again.probed
    np.testing.assert_array_equal(again.servo.true_joints, res.true_joints)


def test_run_servo_refuses_bad_input_before_any_motion(model_2r):
    from obik_vision.control.session import ServoSettings, run_servo
    from obik_vision.errors import ShapeError

    model, _ = model_2r
    scene = load_scene("paper-2r")
    gains = (np.ones(2), np.zeros(2), np.ones(2), np.full(2, np.inf))
    ok = {"start": np.zeros(2), "goal_q": np.zeros(2), "settings": ServoSettings(*gains)}
    with pytest.raises(ShapeError, match=r"start: expected shape \(2\), got \(3,\)"):
        run_servo(model, scene, **{**ok, "start": np.zeros(3)})
    with pytest.raises(ShapeError, match=r"kp: expected shape \(2\)"):
        run_servo(model, scene, **{**ok, "settings": ServoSettings(np.ones(3), *gains[1:])})
    with pytest.raises(InputError, match=r"the goal: give either"):
        run_servo(model, scene, start=np.zeros(2), settings=ok["settings"])
    with pytest.raises(InputError, match="attached eyes need"):
        run_servo(model, scene, **{**ok, "settings": ServoSettings(*gains, eyes="attached")})
    with pytest.raises(InputError, match="eyes: expected one of keypoints, image, attached"):
        run_servo(model, scene, **{**ok, "settings": ServoSettings(*gains, eyes="ears")})
    other = load_scene("3r")
    with pytest.raises(InputError, match=r"keypoints, scene 3r \d+: identify this scene's recording first"):
        run_servo(model, other, start=np.zeros(3), goal_q=np.zeros(3), settings=ok["settings"])


def test_the_observer_expects_the_eyes_noise():
    """Keypoints and attached eyes: the larger of their noise and the model's; image eyes: the
    noise of keypoints found again in an image; a given value overrides the rule."""
    from obik_vision.control.session import IMAGE_EYES_SIGMA_M, observer_sigma_m

    assert observer_sigma_m("keypoints", 0.005, 0.001) == 0.005
    assert observer_sigma_m("keypoints", 0.0, 0.001) == 0.001
    assert observer_sigma_m("attached", 0.0, 0.002) == 0.002
    assert observer_sigma_m("image", 0.005, 1e-5) == IMAGE_EYES_SIGMA_M
    assert observer_sigma_m("image", 0.005, 1e-5, override_m=0.003) == 0.003
