"""The run-time observer and the joint-space controller."""

import numpy as np
import pytest

from obik_vision.control.pid import PID
from obik_vision.errors import InputError
from obik_vision.identify.pipeline import identify
from obik_vision.io.frames import FramesFolder
from obik_vision.io.model import mechanism_from, model_dict, parse_model
from obik_vision.kinematics import KinematicModel
from obik_vision.observe.observer import JointKalman, Observer
from obik_vision.sim.groundtruth import groundtruth_tracks
from obik_vision.sim.scene import load_scene
from obik_vision.sim.simulator import Simulator

from .helpers import TOL, mechanism_doc, one_frame_doc, one_frame_model


@pytest.fixture(scope="module")
def identified(small_recording):
    folder, result = small_recording
    tracks = groundtruth_tracks(result.groundtruth, FramesFolder(folder).intrinsics, 0.001, np.random.default_rng(0))
    ident = identify(tracks, 0.001)
    return tracks, ident, mechanism_from(ident, tracks)


def _observe_all(model, positions, times, seed=0):
    obs = Observer(model, np.random.default_rng(seed))
    return np.stack([obs.observe(positions[:, k], times[k]).joint_values for k in range(positions.shape[1])])


def test_observer_reproduces_the_identified_joint_values(identified):
    tracks, ident, model = identified
    values = _observe_all(model, tracks.positions, tracks.times)
    diff = (values - ident.trajectory.values + np.pi) % (2 * np.pi) - np.pi
    assert np.isfinite(values).mean() > 0.95
    assert np.sqrt(np.nanmean(diff**2)) < np.radians(0.3)
    assert np.nanmax(np.abs(diff)) < np.radians(1.0)


def test_wrong_matches_do_not_move_the_answer(identified):
    """With 20% of the keypoints replaced by wrong positions, RANSAC answers as if they were
    simply missing (what is left is the fewer correct points' own noise)."""
    tracks, ident, model = identified
    rng = np.random.default_rng(5)
    wrong = rng.random(tracks.visible.shape) < 0.2
    bad = tracks.positions.copy()
    bad[wrong] += rng.uniform(-0.3, 0.3, (int(wrong.sum()), 3))
    missing = np.where(wrong[..., None], np.nan, tracks.positions)
    with_wrong = _observe_all(model, bad, tracks.times)
    without = _observe_all(model, missing, tracks.times)
    both = np.isfinite(with_wrong) & np.isfinite(without)
    assert both.mean() > 0.8
    diff = (with_wrong - without + np.pi) % (2 * np.pi) - np.pi
    assert np.abs(diff[both]).max() < np.radians(0.05)


def test_a_hidden_body_gives_missing_joints_not_stale_ones(identified):
    tracks, ident, model = identified
    obs = Observer(model)
    first = obs.observe(tracks.positions[:, 0], 0.0)
    assert first.observed.all()
    hidden = tracks.positions[:, 1].copy()
    child = ident.structure.joints[-1].child - 1
    hidden[ident.clustering.labels == child] = np.nan
    second = obs.observe(hidden, 1 / 30)
    assert not second.observed[-1] and np.isnan(second.joint_values[-1])
    assert second.observed[0]
    with pytest.raises(InputError, match="expected"):
        obs.observe(np.zeros((3, 3)), 0.1)


def test_points_no_joint_value_explains_give_no_value_not_a_wrong_one(identified):
    """Every moving body's points moved rigidly 5 cm along the first joint's axis: each body
    still fits its own shape, so each has a pose and the closed form gives values, but no
    joint values put the points there, and the chain fit rejects them all. A fit the points do
    not support is no answer. (On 3r's new recording a turret pose from three nearly collinear
    points started such a fit, which then kept the inliers it had rejected: 16-21 degrees
    wrong, reported as seen.)"""
    tracks, ident, model = identified
    obs = Observer(model)
    assert obs.observe(tracks.positions[:, 0], 0.0).observed.all()
    moved = tracks.positions[:, 1].copy()
    moving = np.isin(model.keypoint_body, [j.child_body for j in model.joints])
    moved[moving] += 0.05 * np.asarray(model.joints[0].axis)
    seen = obs.observe(moved, 1 / 30)
    assert np.isfinite(seen.T_cam_from_ref[[j.child_body for j in model.joints]]).all()  # each body fits
    assert not seen.observed.any() and np.isnan(seen.joint_values).all()


def test_observer_settings_are_its_knobs():
    """``ObserverSettings`` defaults are the observer's; a body with fewer inliers than
    ``min_points`` has no pose."""
    from obik_vision.observe.observer import ObserverSettings

    model = _chain_model(np.random.default_rng(3))
    points = model.kinematics().keypoints_at(np.array([0.2, 0.05, -0.3]), np.arange(24))
    a = Observer(model, np.random.default_rng(0)).observe(points, 0.0)
    b = Observer(model, np.random.default_rng(0), settings=ObserverSettings()).observe(points, 0.0)
    np.testing.assert_array_equal(a.joint_values, b.joint_values)
    strict = Observer(model, settings=ObserverSettings(min_points=7))  # six keypoints a body
    assert strict.body_pose(1, points)[0] is None
    assert Observer(model).body_pose(1, points)[0] is not None


def _chain_model(rng):
    """A revolute-prismatic-revolute chain on a static base, 6 keypoints a body."""
    axes = [[0.0, 0.6, 0.8], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]
    pivots = [[0.0, 0.0, 1.5], None, [0.3, 0.1, 1.4]]
    bodies = [
        {
            "keypoints": list(range(6 * b, 6 * b + 6)),
            "reference_positions_m": (rng.normal(0, 0.15, (6, 3)) + [0, 0, 1.5]).tolist(),
        }
        for b in range(4)
    ]
    links = ((0, 2, "revolute"), (2, 3, "prismatic"), (3, 4, "revolute"))
    joints = [
        {"name": f"j{j}", "parent": p, "child": c, "type": t, "axis": axes[j], "pivot_m": pivots[j]}
        for j, (p, c, t) in enumerate(links)
    ]
    return parse_model(mechanism_doc(24, bodies, joints, 1e-3, static_bodies=(0,)))


def _numpy_fit(kin: KinematicModel, theta, free, x, p, node):
    """The joint fit in plain numpy (the arithmetic the compiled one replaced): Gauss-Newton,
    each step numpy's least-norm least squares."""
    theta = theta.copy()
    revolute = kin.revolute[free]
    on = kin.moves[free][:, node]
    for _ in range(5):
        y, axes, pivots = kin.points_and_axes(theta, x, node)
        ax, pv = axes[free][:, None], pivots[free][:, None]
        jac = np.where(revolute[:, None, None], np.cross(ax, y - pv), ax) * on[..., None]
        delta = np.linalg.lstsq(jac.reshape(len(free), -1).T, (p - y).ravel(), rcond=None)[0]
        theta[free] += delta
        if np.abs(delta).max() < 1e-7:
            break
    return theta


def test_the_compiled_kinematics_are_the_reference_arithmetic(identified):
    """The compiled chain (obik_vision.kinematics.compiled) puts points where the numpy
    kinematics put them, to rounding, and its joint fit lands where numpy's least squares does,
    on a revolute-prismatic-revolute chain and on the identified model; a joint that moves none
    of the points does not move."""
    rng = np.random.default_rng(8)
    for model in (_chain_model(rng), identified[2]):
        kin = model.kinematics()
        J = kin.n_joints
        kps = np.flatnonzero(np.isfinite(kin.keypoint_ref).all(axis=1) & (kin.keypoint_node > 0))
        x, node = kin.keypoint_ref[kps], kin.keypoint_node[kps]
        for _ in range(5):
            theta = rng.uniform(-1.0, 1.0, J) * np.where(kin.revolute, 1.0, 0.1)
            np.testing.assert_allclose(
                kin.points(theta, x, node), kin.points_and_axes(theta, x, node)[0], rtol=0, atol=TOL["rounding"]
            )
            R, t, _, _ = kin.motions(theta[None])  # the batched form, as identification's refinement asks it
            np.testing.assert_allclose(
                np.einsum("nij,nj->ni", R[0][node], x) + t[0][node],
                kin.points(theta, x, node),
                rtol=0,
                atol=TOL["rounding"],
            )
            target = kin.points_and_axes(theta, x, node)[0] + rng.normal(0, 1e-3, x.shape)
            start = theta + rng.normal(0, 0.05, J)
            free = np.arange(J)
            np.testing.assert_allclose(
                kin.fit(start, free, x, target, node),
                _numpy_fit(kin, start, free, x, target, node),
                rtol=0,
                atol=TOL["iterative"],
            )
        last = np.flatnonzero(node != model.joints[-1].child)  # none of the last joint's points
        fitted = kin.fit(start, free, x[last], target[last], node[last])
        assert fitted[-1] == start[-1]


def test_revolute_joint_values_are_scipys_quaternion_twist():
    """The twist about an axis from the rotation's quaternion, taken as scipy takes it (the
    same branch, the same sign), one rotation at a time and in batches."""
    from scipy.spatial.transform import Rotation

    from obik_vision.kinematics import relative_joint_value

    rng = np.random.default_rng(4)
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    rotations = np.concatenate(
        [
            Rotation.random(500, random_state=5).as_matrix(),
            Rotation.from_rotvec(np.outer([np.pi, 0.0], axis)).as_matrix(),
        ]
    )
    M = np.tile(np.eye(4), (len(rotations), 1, 1))
    M[:, :3, :3] = rotations
    q = Rotation.from_matrix(rotations).as_quat()
    want = 2 * np.arctan2(q[:, :3] @ axis, q[:, 3])
    batch = relative_joint_value(M, "revolute", axis, np.zeros(3))
    one = np.array([relative_joint_value(m, "revolute", axis, np.zeros(3)) for m in M])
    np.testing.assert_allclose(batch, want, rtol=0, atol=TOL["rounding"])
    np.testing.assert_allclose(one, want, rtol=0, atol=TOL["rounding"])


def _moved_points(rng, n: int, wrong_m: float) -> tuple[np.ndarray, np.ndarray]:
    """``n`` points and the same turned and moved, with 1 mm noise and a fifth of them off by
    about ``wrong_m``."""
    src = rng.normal(0, 0.1, (n, 3))
    R, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    R *= np.sign(np.linalg.det(R))
    dst = src @ R.T + rng.normal(0, 0.5, 3) + rng.normal(0, 1e-3, (n, 3))
    wrong = rng.random(n) < 0.2
    dst[wrong] += rng.normal(0, wrong_m, (wrong.sum(), 3))
    return src, dst


def test_ransac_hypotheses_are_scored_as_numpys_kabsch_scores_them():
    """The compiled MSAC scoring picks the hypothesis the batched numpy Kabsch picks, on bodies
    with a fifth of their matches wrong."""
    from obik_vision.identify.poses import kabsch
    from obik_vision.observe.msac import msac_inliers

    rng = np.random.default_rng(11)
    for _ in range(20):
        n = int(rng.integers(5, 40))
        src, dst = _moved_points(rng, n, 0.05)
        pick = np.argpartition(rng.random((32, n)), 3, axis=1)[:, :3]
        Rs, ts = kabsch(src[pick], dst[pick])
        r2 = ((src @ np.swapaxes(Rs, 1, 2) + ts[:, None] - dst) ** 2).sum(axis=2)
        tol2 = (4.6e-3) ** 2
        expected = r2[np.argmin(np.minimum(r2, tol2).sum(axis=1))] < tol2
        np.testing.assert_array_equal(msac_inliers(src, dst, pick, tol2), expected)


def test_compiled_pose_fits_are_numpys_kabsch_and_its_refits():
    """The compiled Kabsch on a subset of points is numpy's on those points; the refit keeps the
    inliers of the fit to the last inliers (at most two refits), as written out in numpy."""
    from obik_vision.identify.poses import kabsch
    from obik_vision.observe.msac import kabsch_of, refit, rms_residual, within

    rng = np.random.default_rng(12)
    for _ in range(50):
        n = int(rng.integers(4, 40))
        src, dst = _moved_points(rng, n, 0.01)
        use = rng.random(n) < 0.7
        use[:3] = True
        R, t = kabsch(src[use], dst[use])
        Rc, tc = kabsch_of(src, dst, use)
        np.testing.assert_allclose(Rc, R, atol=1e-12)
        np.testing.assert_allclose(tc, t, atol=1e-12)
        tol = 4e-3
        best = use.copy()
        for _ in range(2):
            R, t = kabsch(src[best], dst[best])
            inl = np.linalg.norm(src @ R.T + t - dst, axis=1) < tol
            if (inl == best).all() or inl.sum() < 3:
                break
            best = inl
        R, t = kabsch(src[best], dst[best])
        Rc, tc, bc = refit(src, dst, use, tol, 3)
        np.testing.assert_array_equal(bc, best)
        np.testing.assert_allclose(Rc, R, atol=1e-12)
        np.testing.assert_array_equal(within(src, dst, R, t, tol), np.linalg.norm(src @ R.T + t - dst, axis=1) < tol)
        rms = np.sqrt(np.mean(np.sum((src[best] @ R.T + t - dst[best]) ** 2, axis=1)))
        assert rms_residual(src, dst, R, t, best) == pytest.approx(rms, rel=1e-12)


def test_joint_fit_answers_do_not_depend_on_what_was_asked_before(identified):
    """The node motions kept for the last joint values are the ones computed afresh."""
    _, _, model = identified
    kin, fresh = model.kinematics(), KinematicModel.from_mechanism(model)
    theta = np.full(kin.n_joints, 0.3)
    kps = np.arange(kin.n_keypoints)
    values = np.linspace(-1.0, 1.0, 5)
    kin.keypoints_along(theta + 0.1, 0, values, kps)
    first = kin.keypoints_along(theta, 0, values, kps)
    again = kin.keypoints_along(theta, 0, values, kps)
    assert np.array_equal(first, again, equal_nan=True)
    assert np.array_equal(first, fresh.keypoints_along(theta, 0, values, kps), equal_nan=True)
    assert np.array_equal(kin.joint_axis_at(theta, 1)[1], fresh.joint_axis_at(theta, 1)[1])


def test_kalman_velocity_of_a_steady_joint():
    kf = JointKalman(1, np.array([0.001]), np.array([1.0]))
    rng = np.random.default_rng(0)
    for k in range(60):
        v = kf.update(k / 30, np.array([0.5 * k / 30 + rng.normal(0, 0.001)]))
    assert v[0] == pytest.approx(0.5, abs=0.02)


def test_pid_step_response_and_anti_windup():
    # a unit inertia driven by the controller's torque, at 30 Hz
    pid = PID(kp=[4.0], ki=[1.0], kd=[4.0], limit=[1.0])
    q, qd, dt = np.zeros(1), np.zeros(1), 1 / 30
    peak = 0.0
    for _ in range(30 * 20):
        u = pid.command(1.0 - q, qd, dt)
        assert abs(u[0]) <= 1.0 + 1e-12
        qd = qd + u * dt
        q = q + qd * dt
        peak = max(peak, q[0])
    assert q[0] == pytest.approx(1.0, abs=1e-3)
    assert peak < 1.15  # saturated for a while, yet the integrator did not wind up into a big overshoot
    # an unobserved joint: zero command, integrator held
    held = pid.integral.copy()
    assert pid.command(np.array([np.nan]), np.array([np.nan]), dt)[0] == 0.0
    np.testing.assert_array_equal(pid.integral, held)


@pytest.mark.slow
def test_servo_command_converges_and_refuses_bad_models(tmp_path, identified):
    import json

    from .helpers import one_error_line, run_cli

    model = model_dict(identified[2])
    (tmp_path / "model.json").write_text(json.dumps(model))
    out = tmp_path / "servo"
    proc = run_cli(
        "obik-servo",
        str(tmp_path / "model.json"),
        "--scene",
        "paper-2r",
        "--start=0.5,0.5",
        "--goal=0.2,0.3",
        "--seconds",
        "6",
        "--out",
        str(out),
        "-q",
    )
    assert proc.returncode == 0, proc.stderr
    with np.load(out / "servo.npz") as z:
        err = np.degrees(z["true_joints"][-1] - z["goal_sim"])
        assert np.abs(err).max() < TOL["settled_deg"]
        assert list(z["actuator_of_joint"]) == [0, 1]
    assert (out / "servo.png").is_file()
    stored = json.loads((out / "model.json").read_text())  # the model, now with its actuator mapping
    assert stored["actuation"]["actuator_of_joint"] == [0, 1] and stored["joints"] == model["joints"]
    (tmp_path / "bad.json").write_text(json.dumps({**model, "schema": "obik.tracks/1"}))
    proc = run_cli(
        "obik-servo",
        str(tmp_path / "bad.json"),
        "--scene",
        "paper-2r",
        "--start=0,0",
        "--goal=0,0",
        "--out",
        str(tmp_path / "x"),
    )
    line = one_error_line(proc, "obik-servo")
    assert "bad.json" in line and "expected 'obik.model/1'" in line
    proc = run_cli(
        "obik-servo",
        str(tmp_path / "model.json"),
        "--scene",
        "3r",
        "--start=0,0,0",
        "--goal=0,0,0",
        "--out",
        str(tmp_path / "x"),
    )
    assert "identify this scene's recording first" in one_error_line(proc, "obik-servo")
    assert not (tmp_path / "x").exists()


def test_model_keypoints_are_found_by_descriptor_and_followed_by_klt():
    """The image front end: a model whose keypoints carry ORB descriptors finds them in a frame
    by descriptors alone, and follows them through a moving frame with KLT."""
    import cv2

    from obik_vision.camera import CameraIntrinsics, RGBDFrame
    from obik_vision.observe.following import ModelKeypoints
    from obik_vision.tracking.tracker import track_source

    intr = CameraIntrinsics(320, 240, 300.0, 300.0, 159.5, 119.5)
    rng = np.random.default_rng(2)
    img = np.full((240, 320, 3), 128, np.uint8)
    for _ in range(400):
        x, y, s = rng.integers(0, 320), rng.integers(0, 240), rng.integers(4, 14)
        cv2.rectangle(
            img, (int(x), int(y)), (int(x + s), int(y + s)), tuple(int(c) for c in rng.integers(0, 256, 3)), -1
        )
    img = cv2.GaussianBlur(img, (3, 3), 0.8)
    depth = np.full((240, 320), 1.0, np.float32)

    def frame(k, dx):
        M = np.float32([[1, 0, dx], [0, 1, 0]])
        return RGBDFrame(k, k / 30.0, cv2.warpAffine(img, M, (320, 240), borderMode=cv2.BORDER_REFLECT), depth, intr)

    tracks = track_source([frame(0, 0.0)], intr)
    n = tracks.n_points
    body = {
        "keypoints": list(range(n)),
        "reference_positions_m": tracks.positions[:, 0].tolist(),
        "descriptors": [bytes(d).hex() for d in tracks.descriptors],
    }
    model = parse_model(mechanism_doc(n, [body], [], 1e-3, camera={"width": 320, "height": 240, "K": intr.K.tolist()}))
    mk = ModelKeypoints(model, intr)
    found = mk.find(frame(0, 0.0))
    ok = np.isfinite(found).all(axis=1)
    assert ok.mean() > 0.8, ok.mean()
    np.testing.assert_allclose(found[ok], tracks.positions[ok, 0], atol=1e-6)
    # followed from the first frame while the image slides 1.5 px a frame: 30 px in all, 0.1 m
    for k in range(21):
        p = mk.step(frame(k, 1.5 * k))
    ok = np.isfinite(p).all(axis=1)
    assert ok.mean() > 0.6, ok.mean()
    shift = p[ok] - tracks.positions[ok, 0]
    right = (np.abs(shift[:, 0] - 30.0 / 300.0) < 1e-3) & (np.abs(shift[:, 1:]).max(axis=1) < 1e-3)
    assert right.mean() > 0.95, right.mean()  # a wrong match or two is RANSAC's to drop


def test_model_keypoints_refuse_another_camera_size():
    from obik_vision.camera import CameraIntrinsics
    from obik_vision.observe.following import ModelKeypoints

    model = parse_model(mechanism_doc(0, [], [], 1e-3))  # a 640x480 camera
    with pytest.raises(InputError, match="640x480"):
        ModelKeypoints(model, CameraIntrinsics(320, 240, 300.0, 300.0, 159.5, 119.5))


@pytest.mark.slow
def test_goal_from_one_rendered_image_of_a_known_pose():
    """The goal from one colour+depth frame alone: the links turned 34 and 17 degrees from the
    only view the model has of them are located (descriptors swept over angles, the model's
    kinematics) and the joint values come out within 0.5 degree; without the sweep (ORB at
    angle 0 only, as the tracker takes it) the turned link shows too few keypoints to be
    located alone, and is placed only together with the link below it.
    640x480: at 160x120 paper-2r's links show no corners of their own."""
    from obik_vision.camera import RGBDFrame
    from obik_vision.control.servo import goal_from_points
    from obik_vision.observe.following import ModelKeypoints
    from obik_vision.observe.locating import LocateSettings

    sim = Simulator(load_scene("paper-2r"), 640, 480)
    q_ref, q_goal = np.array([0.3, 0.5]), np.array([0.9, 0.2])
    model = one_frame_model(sim, q_ref)
    sim.reset(q_goal)
    rgb, depth, _ = sim.render()
    sim.close()
    frame = RGBDFrame(0, 0.0, rgb, depth, sim.intrinsics)
    front = ModelKeypoints(model, sim.intrinsics)
    points = front.find(frame)
    goal = goal_from_points(Observer(model, sigma_m=front.found_sigma_m(points)), points)
    assert np.abs(np.degrees(goal - (q_goal - q_ref))).max() < TOL["image_joint_deg"], np.degrees(
        goal - (q_goal - q_ref)
    )
    assert (front.last_located.keypoints_found[1:] >= 10).all()
    unswept = ModelKeypoints(model, sim.intrinsics, locate=LocateSettings(angle_step_deg=360.0))
    points = unswept.find(frame)
    # the turned link shows too few near keypoints to be located alone: only with the link below
    assert unswept.last_located.keypoints_found[1] < 10
    np.testing.assert_array_equal(unswept.last_located.support[0], unswept.last_located.support[1])


@pytest.mark.slow
def test_a_link_with_too_few_keypoints_is_placed_with_the_link_below_it():
    """A small link near the root (3r's turret) shows too few keypoints to be located alone:
    paper-2r's first link kept with 2 of them, it is placed together with the second link (both
    joints searched at once), and the observer fits both joints to the second link's points
    (the first has no pose of its own): the goal within 0.5 degree."""
    from obik_vision.camera import RGBDFrame
    from obik_vision.control.servo import goal_from_points
    from obik_vision.observe.following import ModelKeypoints

    sim = Simulator(load_scene("paper-2r"), 640, 480)
    q_ref, q_goal = np.array([0.3, 0.5]), np.array([0.9, 0.2])
    doc = one_frame_doc(sim, q_ref)
    link1 = doc["bodies"][1]
    for key in ("keypoints", "reference_positions_m", "descriptors"):
        link1[key] = link1[key][:2]
    model = parse_model(doc)
    sim.reset(q_goal)
    rgb, depth, _ = sim.render()
    sim.close()
    front = ModelKeypoints(model, sim.intrinsics)
    points = front.find(RGBDFrame(0, 0.0, rgb, depth, sim.intrinsics))
    found = front.last_located
    assert found.keypoints_found[1] < 3 and found.keypoints_found[2] >= 10
    np.testing.assert_array_equal(found.support[0], found.support[1])  # searched as a pair
    obs = Observer(model, sigma_m=front.found_sigma_m(points))
    assert obs.body_pose(1, points)[0] is None  # the first link has no pose of its own
    goal = goal_from_points(obs, points)
    assert np.abs(np.degrees(goal - (q_goal - q_ref))).max() < TOL["image_joint_deg"], np.degrees(
        goal - (q_goal - q_ref)
    )


def test_the_front_end_follows_only_the_bodies_the_joints_need():
    """At run time the static base, which no joint hangs from (the first joint's axis is fixed
    to the camera), feeds nothing: the front end follows the links' keypoints only, and looks
    for new corners only around them. The base's keypoints come out missing, the tracker holds
    a fraction of the tracks, and the joints read as with every track followed."""
    from obik_vision.camera import RGBDFrame
    from obik_vision.observe.following import FocusSettings, ModelKeypoints

    sim = Simulator(load_scene("paper-2r"), 640, 480)
    q_ref = np.array([0.3, 0.5])
    model = one_frame_model(sim, q_ref)
    fronts = {on: ModelKeypoints(model, sim.intrinsics, focus=FocusSettings(enabled=on)) for on in (True, False)}
    observers = {on: Observer(model, sigma_m=1e-3) for on in fronts}
    base = model.bodies[0].keypoints
    live, values = {True: [], False: []}, {True: [], False: []}
    truth = []
    for k in range(12):
        q = q_ref + np.radians([1.5, -2.0]) * k
        sim.reset(q)
        rgb, depth, _ = sim.render()
        frame = RGBDFrame(k, k / 30.0, rgb, depth, sim.intrinsics)
        truth.append(q - q_ref)
        for on, front in fronts.items():
            points = front.step(frame)
            if on:
                assert not np.isfinite(points[base]).any()
                region = front.tracker.region
                if k > 0:  # every live track carries a link's keypoint or lies in the region
                    x0, y0, x1, y1 = region
                    u, v = front.tracker.pixels.T
                    inside = (u >= x0) & (v >= y0) & (u < x1) & (v < y1)
                    carried = np.isin(front.tracker.ids, list(front.keypoint_of_track))
                    assert (inside | carried).all()
            live[on].append(len(front.tracker.ids))
            values[on].append(observers[on].observe(points, k / 30.0).joint_values)
    sim.close()
    assert np.mean(live[True]) < 0.5 * np.mean(live[False]), (np.mean(live[True]), np.mean(live[False]))
    for on in fronts:
        err = np.degrees(np.array(values[on]) - np.array(truth))
        assert np.isfinite(err).all() and np.abs(err).max() < TOL["image_joint_deg"], (on, err)


@pytest.mark.slow
def _hidden_while_it_moved(follow, n_frames):
    """paper-2r's second link hidden (its pixels painted out) in frames 3 to 11 while the joints
    turn 12 and 36 degrees, then still, seen by the image front end with ``follow``: per frame
    (n_frames, 2) whether each joint is observed and its error, degrees; and the search's pieces
    run on each frame (:meth:`Locator.search`'s steps)."""
    from obik_vision.control.plant import MujocoPlant, Occlusion
    from obik_vision.control.servo import ImageEyes
    from obik_vision.observe.following import ModelKeypoints
    from obik_vision.observe.locating import Locator

    sim = Simulator(load_scene("paper-2r"), 640, 480)
    plant = MujocoPlant(sim)
    q_ref = np.array([0.3, 0.5])
    model = one_frame_model(sim, q_ref)
    front = ModelKeypoints(model, sim.intrinsics, follow=follow)
    eyes = ImageEyes(front)
    obs = Observer(model, sigma_m=1e-3)
    link2 = sim.scene.body_names.index("link2")
    errors, seen, pieces = [], [], []
    search = Locator.search

    def counted(self, *args, **kwargs):  # the pieces of each search, counted on the frame they run
        steps = search(self, *args, **kwargs)
        while True:
            try:
                next(steps)
            except StopIteration as done:
                return done.value
            pieces[-1] += 1
            yield

    Locator.search = counted
    try:
        for k in range(n_frames):
            pieces.append(0)
            q = q_ref + np.radians([1.0, -3.0]) * min(k, 12)
            plant.reset(q)
            if 3 <= k < 12:
                plant.occlude((Occlusion(link2, 0.0, 1.0),))
            o = obs.observe(eyes.see(plant), k / 30.0)
            seen.append(o.observed.copy())
            errors.append(np.degrees(o.joint_values - (q - q_ref)))
    finally:
        Locator.search = search
        sim.close()
    return np.array(seen), np.array(errors), np.array(pieces)


def test_a_link_hidden_while_it_moved_is_found_again_when_it_returns():
    """The link's joint is missing while it is hidden, and once it is back the front end looks
    for it as in a frame with no history and follows it again (the last value it was seen at is
    too far by then): with no budget, on the frame the next search starts."""
    from obik_vision.observe.following import FollowSettings

    follow = FollowSettings(search_budget_s=np.inf)
    seen, errors, _ = _hidden_while_it_moved(follow, 24)
    assert seen[:3].all() and not seen[4:12, 1].any() and seen[:12, 0].all()
    back = 12 + follow.relocate_every + 1  # (the next search once it is back)
    assert back < 22
    assert seen[back:].all(), seen[12:]
    assert np.abs(errors[back:]).max() < TOL["image_joint_deg"], errors[back:]


def test_a_search_is_spread_over_frames():
    """With no time for it (a piece a frame, on one frame in ``search_every``), the searches
    for the link run over many frames, no frame does more than one piece, no two frames in a
    row do one, and the link is found all the same once it is back."""
    from obik_vision.observe.following import FollowSettings

    follow = FollowSettings(search_budget_s=0.0, search_every=2)
    seen, errors, pieces = _hidden_while_it_moved(follow, 60)
    later = pieces[1:]  # (the first frame is located whole)
    assert later.max() == 1 and later.sum() > 10 and (later[:-1] + later[1:]).max() == 1, pieces
    back = int(np.flatnonzero(~seen[:, 1])[-1]) + 1
    assert 12 + follow.relocate_every + 1 < back < 60 - 5, seen[:, 1]
    assert seen[back:].all() and np.abs(errors[back:]).max() < TOL["image_joint_deg"], errors[back:]
