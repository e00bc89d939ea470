"""``obik-servo``: pose-based visual servoing in MuJoCo with the identified model (paper Fig. 7).

    obik-servo runs/demo/identify/model.json --scene paper-2r --start=0.785,0.785 --goal=-0.785,-0.785 \\
        --noise-mm 5 --out runs/servo

    obik-servo runs/img/identify/model.json --scene paper-2r --start=0.785,0.785 \\
        --goal-image goal_color.png --goal-depth goal_depth.png --eyes image --out runs/servo-img

(Joint values take ``=``: ``--goal=-0.785,-0.785``, since a value starting with a minus would
read as an option.)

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
import contextlib
import logging
import math
import pathlib
import sys
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from obik_vision.cli.common import (
    Viewer,
    add_common_args,
    joint_figures,
    nonneg_float,
    nonneg_int,
    number_list,
    open_viz,
    positive_float,
    print_result,
    progress,
    progress_steps,
    run,
    seed,
)
from obik_vision.control.plant import Occlusion
from obik_vision.control.session import ServoRun, ServoSettings, ServoStep, check_eyes, run_servo
from obik_vision.errors import InputError, ObikError
from obik_vision.io.common import check_output_dir, staged_dir, write_npz
from obik_vision.io.model import read_actuation, read_model, with_actuation, write_model
from obik_vision.sim.scene import load_scene, scene_names

if TYPE_CHECKING:
    from obik_vision.viz.rerun_viz import Viz

log = logging.getLogger("obik_vision.servo")


@dataclass(frozen=True)
class ServoOptions:
    """obik-servo's options, typed: what its command line states.

    Vectors hold one value for every joint, or one per joint (``start``, ``goal``: the
    simulator's joints, rad or m; the gains and ``limit``: the model's, in chain order).
    ``occlude``: ``BODY:START:SECONDS`` each, BODY a simulator body.
    """

    model_file: str
    scene: str | None
    out: str
    start: tuple[float, ...]
    goal: tuple[float, ...] | None = None
    goal_image: str | None = None
    goal_depth: str | None = None
    goal_depth_scale: float = 5000.0
    goal_frame: int = 0
    eyes: str = "keypoints"
    noise_mm: float = 0.0
    observer_sigma_mm: float | None = None
    seconds: float = 15.0
    kp: tuple[float, ...] = (1.0,)
    kd: tuple[float, ...] = (1.0, 0.5)
    ki: tuple[float, ...] = (0.0,)
    limit: tuple[float, ...] = (math.inf,)
    seed: int = 0
    occlude: tuple[str, ...] = ()
    mjcf: str | None = None
    camera: str | None = None
    bandwidth_hz: float | None = None

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> ServoOptions:
        return cls(
            model_file=args.model_file,
            scene=args.scene,
            out=args.out,
            start=_numbers(args.start, "start"),
            goal=None if args.goal is None else _numbers(args.goal, "goal"),
            goal_image=args.goal_image,
            goal_depth=args.goal_depth,
            goal_depth_scale=args.goal_depth_scale,
            goal_frame=args.goal_frame,
            eyes=args.eyes,
            noise_mm=args.noise_mm,
            observer_sigma_mm=args.observer_sigma_mm,
            seconds=args.seconds,
            kp=_numbers(args.kp, "kp"),
            kd=_numbers(args.kd, "kd"),
            ki=_numbers(args.ki, "ki"),
            limit=_numbers(args.limit, "limit"),
            seed=args.seed,
            occlude=tuple(args.occlude),
            mjcf=args.mjcf,
            camera=args.camera,
            bandwidth_hz=args.bandwidth_hz,
        )

    def argv(self) -> list[str]:
        """The command line that states these options (after ``obik-servo``)."""

        def vec(v: tuple[float, ...]) -> str:
            return ",".join(f"{x:g}" for x in v)

        plant = ["--scene", self.scene] if self.mjcf is None else ["--model", self.mjcf]
        argv = [self.model_file, *plant, "--out", self.out, f"--start={vec(self.start)}"]
        if self.camera is not None:
            argv += ["--camera", self.camera]
        if self.goal is not None:
            argv += [f"--goal={vec(self.goal)}"]
        argv += [f"--{k}={vec(getattr(self, k))}" for k in ("kp", "kd", "ki", "limit")]
        argv += ["--noise-mm", f"{self.noise_mm:g}", "--seconds", f"{self.seconds:g}", "--seed", str(self.seed)]
        argv += ["--eyes", self.eyes]
        if self.goal_image is not None:
            argv += ["--goal-image", self.goal_image]
            if self.goal_depth is not None:
                argv += ["--goal-depth", self.goal_depth, "--goal-depth-scale", f"{self.goal_depth_scale:g}"]
            else:
                argv += ["--goal-frame", str(self.goal_frame)]
        if self.observer_sigma_mm is not None:
            argv += ["--observer-sigma-mm", f"{self.observer_sigma_mm:g}"]
        if self.bandwidth_hz is not None:
            argv += ["--bandwidth-hz", f"{self.bandwidth_hz:g}"]
        for text in self.occlude:
            argv += ["--occlude", text]
        return argv


def _numbers(text: str, what: str) -> tuple[float, ...]:
    try:
        return tuple(float(x) for x in text.split(","))
    except ValueError as exc:
        raise InputError(f"--{what}: expected comma-separated numbers, got {text!r}") from exc


def _per_joint(values: tuple[float, ...], n: int, what: str) -> np.ndarray:
    """(n,) ``values``: one for every joint, or one per joint."""
    v = np.array(values, float)
    if len(v) == 1:
        v = np.repeat(v, n)
    if len(v) != n:
        raise InputError(f"--{what}: expected {n} values, got {len(v)}")
    return v


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="obik-servo", description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("model_file", help="model.json from obik-identify")
    plant = p.add_mutually_exclusive_group(required=True)
    plant.add_argument("--scene", help=f"the simulated mechanism: {', '.join(scene_names())}")
    plant.add_argument(
        "--model", dest="mjcf", metavar="FILE.xml", help="the simulated mechanism: any MJCF with actuators"
    )
    p.add_argument("--camera", help="with --model: the MJCF camera that films it (default as obik-record's)")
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
        "--bandwidth-hz",
        type=positive_float,
        help="PID gains from the probe (the joints' accelerations per unit input of every actuator) for a "
        "critically damped loop of this bandwidth, instead of --kp, --ki and --kd: torque and force actuators",
    )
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


def _goal_frame(o: ServoOptions, model):
    """The goal image of ``--goal-image`` as a frame, refused unless the model's camera size."""
    from obik_vision.camera import CameraIntrinsics
    from obik_vision.io.frames import FramesFolder, read_rgbd

    cam_w, cam_h = model.camera.width, model.camera.height
    path = pathlib.Path(o.goal_image)
    if path.is_dir():
        frames = FramesFolder(path)
        if not 0 <= o.goal_frame < frames.frame_count:
            raise InputError(f"--goal-frame {o.goal_frame}: {path} has frames 0 to {frames.frame_count - 1}")
        frame = frames.read(o.goal_frame)
    else:
        if o.goal_depth is None:
            raise InputError("--goal-image: a colour image needs its depth image (--goal-depth)")
        if not o.goal_depth_scale > 0:
            raise InputError(f"--goal-depth-scale must be positive, got {o.goal_depth_scale}")
        intr = CameraIntrinsics.from_K(model.camera.K, cam_w, cam_h)
        frame = read_rgbd(path, pathlib.Path(o.goal_depth), intr, o.goal_depth_scale, expected="the model's camera is")
    w, h = frame.intrinsics.width, frame.intrinsics.height
    if (w, h) != (cam_w, cam_h):
        raise InputError(
            f"--goal-image {path}: the goal image is {w}x{h}, the model was identified from {cam_w}x{cam_h} images"
        )
    return frame


def servo_to_folder(options: ServoOptions, *, overwrite: bool = False, viz: Viz | Viewer | None = None) -> ServoRun:
    """obik-servo's work: read the model (and the goal image), servo, write ``options.out``.

    Writes servo.npz, servo.png and model.json (the model with the actuator mapping it used)
    into ``options.out``, which appears complete or not at all; logs every frame to ``viz``
    (see :func:`obik_vision.cli.common.open_viz`).
    """
    o = options
    model = read_model(o.model_file)
    scene = load_scene(o.scene, o.mjcf, o.camera)
    try:
        check_eyes(model, scene, o.eyes)
    except InputError as exc:
        raise InputError(f"{o.model_file}: {exc}") from exc
    n_sim, n_j = len(scene.joints), len(model.joints)
    start = _per_joint(o.start, n_sim, "start")
    goal_q = None if o.goal is None else _per_joint(o.goal, n_sim, "goal")
    gains = [_per_joint(getattr(o, k), n_j, k) for k in ("kp", "ki", "kd", "limit")]
    occlusions = tuple(_occlusion(text, scene) for text in o.occlude)
    if o.observer_sigma_mm is not None and not (o.observer_sigma_mm > 0 and np.isfinite(o.observer_sigma_mm)):
        raise InputError(f"--observer-sigma-mm must be a positive number, got {o.observer_sigma_mm}")
    goal_image = _goal_frame(o, model) if o.goal_image is not None else None
    check_output_dir(o.out, overwrite)  # before anything moves
    actuation = read_actuation(model, list(scene.actuator_names))
    settings = ServoSettings(
        *gains,
        eyes=o.eyes,
        noise_m=o.noise_mm / 1000.0,
        observer_sigma_m=None if o.observer_sigma_mm is None else o.observer_sigma_mm / 1000.0,
        seconds=o.seconds,
        seed=o.seed,
        occlusions=occlusions,
        bandwidth_hz=o.bandwidth_hz,
    )
    with open_viz(viz, "obik-servo") as v, contextlib.ExitStack() as before:
        # the goal and the probe (seconds with image eyes) show their elapsed time until the
        # loop's first frame, then the loop's own bar takes over
        before.enter_context(progress_steps("servo", ["goal and probe"]))("goal and probe")
        bar = None

        def show(step: ServoStep) -> None:
            nonlocal bar
            if bar is None:
                before.close()
                bar = progress(None, step.n_frames, "servoing")
            bar.update()
            v.set_frame(step.index, step.time_s)
            types = [j.type for j in model.joints]
            v.servo_step(step.joint_names, types, step.observation.joint_values, step.goal, step.commands)

        session = run_servo(
            model,
            scene,
            start=start,
            settings=settings,
            goal_q=goal_q,
            goal_image=goal_image,
            goal_name=f"--goal-image {o.goal_image}",
            actuation=actuation,
            on_step=show,
        )
        if bar is not None:
            bar.close()
        result, mapping = session.servo, session.mapping
        with staged_dir(o.out, overwrite) as stage:
            write_npz(
                stage / "servo.npz",
                "obik.servo/1",
                times=result.times,
                true_joints=result.true_joints,
                estimated=result.estimated,
                goal=result.goal,
                goal_sim=session.goal_sim,
                start_sim=session.start_sim,
                commands=result.commands,
                joint_commands=result.joint_commands,
                observed=result.observed,
                held=result.held,
                stop=np.array(result.stop or ""),
                actuator_of_joint=mapping.actuator_of_joint,
                sign=mapping.sign,
                clarity=mapping.clarity,
            )
            _plot(stage / "servo.png", result, session.goal_sim, scene, o.noise_mm)
            source = model.actuation.source if model.actuation is not None else "probing"
            write_model(stage / "model.json", with_actuation(model, mapping, list(scene.actuator_names), source))
    goal_q = session.goal_sim
    sim_names, sim_types = [j.name for j in scene.joints], [j.type for j in scene.joints]
    actuators = _driven([j.name for j in model.joints], list(scene.actuator_names), mapping.actuator_of_joint)
    if np.isfinite(goal_q).all():
        err = joint_figures(sim_names, sim_types, result.true_joints[-1] - goal_q, wrap=True)
        print_result(log, "wrote %s: final error (simulator's joints): %s; driven: %s", o.out, err, actuators)
    else:
        model_names, model_types = [j.name for j in model.joints], [j.type for j in model.joints]
        err = joint_figures(model_names, model_types, result.estimated[-1] - result.goal, wrap=True)
        print_result(
            log,
            "wrote %s: final error (estimated joints against the image's goal): %s; final simulator joints: %s; "
            "driven: %s",
            o.out,
            err,
            joint_figures(sim_names, sim_types, result.true_joints[-1]),
            actuators,
        )
    return session


def _driven(joints: list[str], actuators: list[str], actuator_of_joint: np.ndarray) -> str:
    """Which actuator drives each identified joint, in words (``body0-body1 by shoulder_motor``)."""
    return ", ".join(
        f"{j} by {actuators[a]}" if a >= 0 else f"{j} by no actuator" for j, a in zip(joints, actuator_of_joint)
    )


# a run that ended early exits as the signal that ended it would have (128 + its number)
_INTERRUPT_CODES = {"Ctrl-C": 130, "SIGTERM": 143, "SIGHUP": 129}


def servo_cmd(args: argparse.Namespace) -> int:
    session = servo_to_folder(ServoOptions.from_args(args), overwrite=args.overwrite, viz=Viewer.from_args(args))
    result = session.servo
    if result.stop is None:
        return 0
    where = f"the run up to it is in {args.out}"
    if result.interrupted_by is not None:
        print(f"obik-servo: {result.stop}: commands zeroed; {where}", file=sys.stderr)
        return _INTERRUPT_CODES[result.interrupted_by]
    raise SafetyStopError(f"safety stop: {result.stop}; commands zeroed; {where}")


class SafetyStopError(ObikError):
    """The safety layer ended the run (its files are written)."""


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
