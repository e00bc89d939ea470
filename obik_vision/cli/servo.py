"""``obik-servo``: pose-based visual servoing in MuJoCo with the identified model (paper Fig. 7).

    obik-servo runs/demo/identify/model.json --scene paper-2r --start 0.785,0.785 --goal -0.785,-0.785 \\
        --noise-mm 5 --out runs/servo

    obik-servo runs/img/identify/model.json --scene paper-2r --start 0.785,0.785 \\
        --goal-image goal_color.png --goal-depth goal_depth.png --eyes image --out runs/servo-img

The goal is given as the simulator's joint values (the mechanism is shown in that pose, and the
observer turns what it sees into the goal joint vector, as the paper used the goal's keypoints),
or as one colour+depth image of the mechanism in the goal pose (--goal-image: a colour PNG with
--goal-depth, or a recording folder with --goal-frame), in which the model's keypoints are
located by their descriptors and the model's kinematics alone. Each frame the simulated camera's
keypoints (with Gaussian noise of --noise-mm on their 3D positions; --eyes image: the rendered
image, the model's keypoints located and then followed by KLT) go to the observer, a PD/PID per
joint computes torques in the estimated joint space, and the actuators, mapped by a short
probing phase, apply them. Writes servo.npz and a plot.
"""

from __future__ import annotations

import argparse
import logging
import pathlib

import numpy as np

from obik_vision.cli.common import (
    add_common_args,
    nonneg_float,
    nonneg_int,
    number_list,
    positive_float,
    progress,
    run,
    seed,
    viz_from_args,
)
from obik_vision.control.pid import PID
from obik_vision.control.servo import (
    GroundTruthEyes,
    ImageEyes,
    Occlusion,
    goal_from_points,
    goal_from_pose,
    probe,
    servo,
    unobserved_at_start,
)
from obik_vision.errors import InputError
from obik_vision.io.common import check_output_dir, staged_dir, write_npz
from obik_vision.io.model import read_actuation, read_model, with_actuation, write_model
from obik_vision.mechanism import Mechanism
from obik_vision.observe.observer import Observer
from obik_vision.sim.scene import load_scene, scene_names
from obik_vision.sim.simulator import Simulator

log = logging.getLogger("obik_vision.servo")


def _floats(text: str, n: int, what: str) -> np.ndarray:
    try:
        v = np.array([float(x) for x in text.split(",")])
    except ValueError as exc:
        raise InputError(f"--{what}: expected {n} comma-separated numbers, got {text!r}") from exc
    if len(v) == 1:
        v = np.repeat(v, n)
    if len(v) != n:
        raise InputError(f"--{what}: expected {n} values, got {len(v)}")
    return v


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="obik-servo", description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("model_file", help="model.json from obik-identify")
    p.add_argument("--scene", required=True, help=f"the simulated mechanism: {', '.join(scene_names())}")
    p.add_argument(
        "--start",
        required=True,
        type=number_list(),
        help="start joint values of the simulator, comma-separated (rad, m)",
    )
    goal = p.add_mutually_exclusive_group(required=True)
    goal.add_argument("--goal", type=number_list(), help="goal joint values of the simulator, comma-separated")
    goal.add_argument(
        "--goal-image",
        metavar="PATH",
        help="the goal as an image: a colour PNG (with --goal-depth), or a recording folder (with --goal-frame)",
    )
    p.add_argument("--goal-depth", metavar="PNG", help="with a colour --goal-image: its 16-bit depth PNG")
    p.add_argument(
        "--goal-depth-scale", type=positive_float, default=5000.0, help="depth PNG units per metre (default 5000)"
    )
    p.add_argument(
        "--goal-frame", type=nonneg_int, default=0, help="with a recording --goal-image: the frame (default 0)"
    )
    p.add_argument(
        "--eyes",
        choices=("keypoints", "image"),
        default="keypoints",
        help="keypoints: the scene's keypoints with --noise-mm (a model identified from them; default); "
        "image: the rendered image, the model's keypoints found and followed in it",
    )
    p.add_argument("--noise-mm", type=nonneg_float, default=0.0, help="keypoint noise sigma per axis, mm (default 0)")
    p.add_argument(
        "--observer-sigma-mm",
        type=positive_float,
        help="the observer's keypoint noise, mm (RANSAC's tolerance, the filter's noise); default: the larger "
        "of --noise-mm and the model's (keypoints eyes), 1 mm (image eyes)",
    )
    p.add_argument("--seconds", type=positive_float, default=15.0, help="length of the run (default 15)")
    p.add_argument(
        "--kp", type=number_list(0.0), default="1", help="proportional gains per estimated joint (default 1)"
    )
    p.add_argument("--kd", type=number_list(0.0), default="1,0.5", help="derivative gains (default 1,0.5: the paper's)")
    p.add_argument("--ki", type=number_list(0.0), default="0", help="integral gains (default 0: PD)")
    p.add_argument(
        "--limit",
        type=number_list(0.0, above=True, infinite=True),
        default="inf",
        help="torque limits per joint (default none beyond the actuators')",
    )
    p.add_argument("--seed", type=seed, default=0, help="seed of the keypoint noise")
    p.add_argument(
        "--occlude",
        action="append",
        default=[],
        metavar="BODY:START:SECONDS",
        help="hide a simulator body from the camera (all its keypoints) from START s for SECONDS s; repeatable",
    )
    p.add_argument("--out", required=True, help="folder for servo.npz and servo.png")
    add_common_args(p)
    return p


def _goal_frame(args: argparse.Namespace, model: Mechanism):
    """The goal image of ``--goal-image`` as a frame, refused unless the model's camera size."""
    from obik_vision.camera import CameraIntrinsics
    from obik_vision.io.frames import FramesFolder, read_rgbd

    cam = model.camera
    path = pathlib.Path(args.goal_image)
    if path.is_dir():
        frames = FramesFolder(path)
        if not 0 <= args.goal_frame < frames.frame_count:
            raise InputError(f"--goal-frame {args.goal_frame}: {path} has frames 0 to {frames.frame_count - 1}")
        frame = frames.read(args.goal_frame)
    else:
        if args.goal_depth is None:
            raise InputError("--goal-image: a colour image needs its depth image (--goal-depth)")
        if not args.goal_depth_scale > 0:
            raise InputError(f"--goal-depth-scale must be positive, got {args.goal_depth_scale}")
        intr = CameraIntrinsics.from_K(cam.K, cam.width, cam.height)
        frame = read_rgbd(
            path, pathlib.Path(args.goal_depth), intr, args.goal_depth_scale, expected="the model's camera is"
        )
    w, h = frame.intrinsics.width, frame.intrinsics.height
    if (w, h) != (cam.width, cam.height):
        raise InputError(
            f"--goal-image {path}: the goal image is {w}x{h}, the model was identified from "
            f"{cam.width}x{cam.height} images"
        )
    return frame


def servo_cmd(args: argparse.Namespace) -> int:
    from obik_vision.observe.frontend import ModelKeypoints

    model = read_model(args.model_file)
    scene = load_scene(args.scene)
    if args.eyes == "keypoints" and model.n_keypoints != len(scene.keypoint_names):
        raise InputError(
            f"{args.model_file}: the model has {model.n_keypoints} keypoints, scene {args.scene} "
            f"{len(scene.keypoint_names)}: identify this scene's recording first (or servo with --eyes image)"
        )
    n_sim, n_j = len(scene.joints), len(model.joints)
    start = _floats(args.start, n_sim, "start")
    goal_q = None if args.goal is None else _floats(args.goal, n_sim, "goal")
    gains = [_floats(getattr(args, k), n_j, k) for k in ("kp", "ki", "kd", "limit")]
    occlusions = tuple(_occlusion(text, scene) for text in args.occlude)
    if args.observer_sigma_mm is not None and not (args.observer_sigma_mm > 0 and np.isfinite(args.observer_sigma_mm)):
        raise InputError(f"--observer-sigma-mm must be a positive number, got {args.observer_sigma_mm}")
    goal_frame = _goal_frame(args, model) if args.goal_image is not None else None
    check_output_dir(args.out, args.overwrite)  # before anything moves
    sigma = args.noise_mm / 1000.0
    cam = model.camera
    size = (cam.width, cam.height) if args.eyes == "image" or goal_frame is not None else (320, 240)
    sim = Simulator(scene, *size)
    if args.eyes == "image":
        eyes = ImageEyes(ModelKeypoints(model, sim.intrinsics))
        observer_sigma = 1e-3
    else:
        eyes = GroundTruthEyes(sigma, np.random.default_rng(args.seed + 1))
        observer_sigma = max(sigma, model.noise.sigma_m)
    if args.observer_sigma_mm is not None:
        observer_sigma = args.observer_sigma_mm / 1000.0
    what = f"--goal-image {args.goal_image}"
    if goal_frame is None and args.eyes == "image":  # image eyes see the goal pose as an image too
        from obik_vision.camera import RGBDFrame

        sim.reset(goal_q)
        rgb, depth, _ = sim.render()
        goal_frame, what = RGBDFrame(0, 0.0, rgb, depth, sim.intrinsics), f"goal {np.round(goal_q, 4).tolist()}"
    if goal_frame is not None:
        front = ModelKeypoints(model, goal_frame.intrinsics)
        points = front.find(goal_frame)
        goal = goal_from_points(Observer(model, sigma_m=front.found_sigma_m(points)), points, what)
        log.info(
            "goal from %s: %s (keypoints found per body %s)",
            what,
            np.round(goal, 4).tolist(),
            front.last_located.keypoints_found.tolist(),
        )
        if goal_q is None:
            goal_q = np.full(n_sim, np.nan)  # the simulator's goal is not known, only the image's
    else:
        goal = goal_from_pose(sim, Observer(model), goal_q)
    sim.reset(start)
    eyes.restart()
    mapping = read_actuation(model, list(scene.actuator_names))
    if mapping is None:
        # the probe's observer expects the eyes' noise too (the model's own, from its tracks, can be
        # far tighter than keypoints found again in an image: then no probe moves a joint clearly)
        push = np.abs(sim.model.actuator_ctrlrange).max(axis=1) * 0.1
        mapping = probe(sim, Observer(model, sigma_m=observer_sigma), push, eyes=eyes)
    else:
        log.info("actuator mapping from %s (no probing): %s", args.model_file, mapping.actuator_of_joint.tolist())
        unseen = unobserved_at_start(sim, Observer(model, sigma_m=observer_sigma), eyes)
        if unseen is not None:
            log.warning("%s: they are held until it does (the probe would refuse this start)", unseen)
    for j in np.flatnonzero(~mapping.decided):
        log.warning("joint %s: no actuator clearly drives it (clarity %.2f): not servoed", j, mapping.clarity[j])
    sim.reset(start)
    eyes.restart()
    observer = Observer(model, np.random.default_rng(args.seed), sigma_m=observer_sigma)
    pid = PID(*gains)
    frames = max(1, int(round(args.seconds * sim.fps)))  # any positive length runs at least one frame
    with viz_from_args(args, "obik-servo") as viz, staged_dir(args.out, args.overwrite) as stage:
        names = model.joint_names
        bar = progress(iter(range(frames)), frames, "servoing")
        ticks = iter(bar)

        def show(k, obs, u):
            next(ticks, None)
            viz.set_frame(k, k / sim.fps)
            viz.servo_step(names, obs.joint_values, goal, u)

        result = servo(
            sim,
            observer,
            pid,
            mapping,
            goal,
            frames,
            sigma,
            np.random.default_rng(args.seed + 1),
            on_step=show,
            occlusions=occlusions,
            eyes=eyes,
        )
        bar.close()
        write_npz(
            stage / "servo.npz",
            "obik.servo/1",
            times=result.times,
            true_joints=result.true_joints,
            estimated=result.estimated,
            goal=result.goal,
            goal_sim=goal_q,
            start_sim=start,
            commands=result.commands,
            joint_commands=result.joint_commands,
            observed=result.observed,
            actuator_of_joint=mapping.actuator_of_joint,
            sign=mapping.sign,
            clarity=mapping.clarity,
        )
        _plot(stage / "servo.png", result, goal_q, scene, args.noise_mm)
        source = model.actuation.source if model.actuation is not None else "probing"
        write_model(stage / "model.json", with_actuation(model, mapping, list(scene.actuator_names), source))
    if np.isfinite(goal_q).all():
        err = np.degrees(result.true_joints[-1] - goal_q)
        log.info(
            "wrote %s: final error %s (sim joints, deg); mapping %s",
            args.out,
            np.round(err, 3),
            mapping.actuator_of_joint.tolist(),
        )
    else:
        err = np.degrees(result.estimated[-1] - goal)
        log.info(
            "wrote %s: final error %s (estimated joints against the image's goal, deg); "
            "final sim joints %s; mapping %s",
            args.out,
            np.round(err, 3),
            np.round(result.true_joints[-1], 4).tolist(),
            mapping.actuator_of_joint.tolist(),
        )
    return 0


def _occlusion(text: str, scene) -> Occlusion:
    """``BODY:START:SECONDS`` of --occlude, BODY a simulator body name."""
    parts = text.split(":")
    try:
        body, start_s, seconds = parts[0], float(parts[1]), float(parts[2])
        if len(parts) != 3:
            raise ValueError
    except (IndexError, ValueError) as exc:
        raise InputError(f"--occlude: expected BODY:START:SECONDS (e.g. link2:1:1), got {text!r}") from exc
    if body not in scene.body_names[1:]:
        raise InputError(
            f"--occlude: scene {scene.name} has no body {body!r}: one of {', '.join(scene.body_names[1:])}"
        )
    if not (start_s >= 0 and seconds > 0):
        raise InputError(f"--occlude {text}: START must be >= 0 and SECONDS > 0")
    return Occlusion(scene.body_names.index(body), start_s, seconds)


def _plot(path: pathlib.Path, result, goal_q: np.ndarray, scene, noise_mm: float) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 3.5), dpi=100)
    for j, jt in enumerate(scene.joints):
        scale = np.degrees if jt.type == "revolute" else (lambda v: 1000 * v)
        ax.plot(result.times, scale(result.true_joints[:, j]), label=f"{jt.name} (true)")
        ax.axhline(scale(goal_q[j]), ls=":", color="grey")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("joint [deg or mm]")
    ax.set_title(f"PBVS with OBIK, keypoint noise {noise_mm:g} mm (paper Fig. 7)")
    ax.legend(fontsize=7)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    return run("obik-servo", build_parser, servo_cmd, argv)


if __name__ == "__main__":
    raise SystemExit(main())
