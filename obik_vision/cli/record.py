"""``obik-record``: film a simulated mechanism under excitation into a ``frames/`` recording.

obik-record --scene paper-2r --frames 100 --out runs/demo/frames [--rrd runs/demo/record.rrd]
obik-record --model my_arm.xml --excitation multisine --frames 300 --out frames/
"""

from __future__ import annotations

import argparse
import itertools
import logging
import shlex
import sys

import numpy as np

from obik_vision.cli.common import (
    add_common_args,
    image_side,
    positive_float,
    positive_int,
    progress,
    run,
    seed,
    viz_from_args,
)
from obik_vision.errors import InputError
from obik_vision.io.common import check_output_dir, staged_dir
from obik_vision.io.frames import DEFAULT_DEPTH_SCALE, FramesWriter
from obik_vision.io.model import read_depth_noise
from obik_vision.io.recorder import record_simulation
from obik_vision.sim.excitation import POLICIES, make_policy
from obik_vision.sim.scene import load_scene, scene_names
from obik_vision.sim.simulator import SimSample, SimulatedSource, Simulator
from obik_vision.sources.open import open_source

log = logging.getLogger("obik_vision.record")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="obik-record", description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--scene", help=f"a mechanism in data/: {', '.join(scene_names())}")
    src.add_argument("--model", metavar="FILE.xml", help="any MJCF with actuators and hinge/slide joints")
    src.add_argument(
        "--source",
        metavar="SPEC",
        help="a real camera or recording instead: realsense[:SERIAL], a .bag, a TUM or Open3D-recorder folder",
    )
    p.add_argument("--out", required=True, help="the recording folder to write")
    p.add_argument(
        "--frames", type=positive_int, default=100, help="number of frames (default 100; with --source, at most)"
    )
    p.add_argument("--fps", type=positive_float, default=30.0, help="camera rate in Hz (default 30)")
    p.add_argument("--width", type=image_side, default=640, help="image width in pixels (default 640)")
    p.add_argument("--height", type=image_side, default=480, help="image height in pixels (default 480)")
    p.add_argument("--camera", help="MJCF camera name (default obik_camera, else the first, else one is placed)")
    p.add_argument(
        "--excitation", choices=POLICIES, help="excitation policy (default: the scene's own, else multisine)"
    )
    p.add_argument("--seed", type=seed, default=0, help="seed of the excitation (default 0)")
    p.add_argument("--segmentation", action="store_true", help="also write per-pixel body ids")
    p.add_argument("--depth-noise", metavar="FILE.json", help="a real camera's depth noise, e.g. calib/d435.json")
    p.add_argument("--noise-seed", type=seed, default=0, help="seed of the depth noise (default 0)")
    p.add_argument(
        "--depth-scale",
        type=positive_float,
        default=DEFAULT_DEPTH_SCALE,
        help=f"depth PNG units per metre ({DEFAULT_DEPTH_SCALE:g})",
    )
    add_common_args(p)
    return p


def record_real(args: argparse.Namespace) -> int:
    """A real camera's (or another format's) frames into a ``frames/`` recording."""
    check_output_dir(args.out, args.overwrite)
    source = open_source(args.source)
    total = args.frames if args.frames else getattr(source, "frame_count", None)
    info = {"kind": "camera", "spec": args.source, "command": shlex.join(["obik-record", *sys.argv[1:]])}
    n = 0
    with viz_from_args(args, "obik-record") as viz, staged_dir(args.out, args.overwrite) as stage:
        viz.camera(source.intrinsics)
        writer = FramesWriter(
            stage, source.intrinsics, float(getattr(source, "fps", 0.0) or args.fps), info, args.depth_scale
        )
        for frame in progress(itertools.islice(iter(source), args.frames), total, "recording"):
            writer.write(frame)
            viz.frame(frame)
            n += 1
        if n == 0:
            raise InputError(f"{args.source}: no frames")
        writer.finish()
    log.info("wrote %s: %d frames from %s", args.out, n, args.source)
    return 0


def record(args: argparse.Namespace) -> int:
    if args.source:
        return record_real(args)
    scene = load_scene(args.scene, args.model, args.camera)
    check_output_dir(args.out, args.overwrite)  # fail before any work
    noise = read_depth_noise(args.depth_noise) if args.depth_noise else None
    sim = Simulator(scene, args.width, args.height, args.fps)
    excitation = args.excitation or scene.default_excitation
    policy = make_policy(excitation, sim, args.frames, np.random.default_rng(args.seed))
    source = SimulatedSource(
        sim, policy, args.frames, args.segmentation, depth_noise=noise, noise_rng=np.random.default_rng(args.noise_seed)
    )
    info = {
        "kind": "mujoco",
        "scene": scene.name,
        "model_file": str(scene.path),
        "camera": scene.camera_name,
        "excitation": excitation,
        "seed": args.seed,
        "depth_noise": noise.as_dict() if noise else None,
        "noise_seed": args.noise_seed if noise else None,
        "command": shlex.join(["obik-record", *sys.argv[1:]]),
    }
    with viz_from_args(args, "obik-record") as viz:
        viz.camera(sim.intrinsics)

        def show(s: SimSample) -> None:
            viz.frame(s.frame)
            pixels = sim.intrinsics.project(s.truth.keypoints_cam)
            viz.keypoints("groundtruth", s.truth.keypoints_cam, pixels, s.truth.keypoints_visible, scene.keypoint_body)
            viz.body_poses(scene.body_names[1:], s.truth.T_cam_from_body[1:])

        result = record_simulation(
            source,
            args.out,
            info,
            overwrite=args.overwrite,
            depth_scale=args.depth_scale,
            on_sample=show if viz.enabled else None,
            wrap=lambda it: progress(it, args.frames, "recording"),
        )
        gt = result.groundtruth
        viz.series("plot/joints/groundtruth", gt.times, gt.joint_values, gt.joint_names)
        viz.series("plot/commands", gt.times, result.commands, scene.actuator_names)
    if result.depth_beyond_range:
        log.warning("%d depth readings beyond the 16-bit range were stored as 0", result.depth_beyond_range)
    sim.close()
    seen = gt.keypoints_visible.mean()
    log.info(
        "wrote %s: %d frames %dx%d of %s (%s excitation), %d keypoints visible %.0f%% of the time",
        args.out,
        args.frames,
        args.width,
        args.height,
        scene.name,
        excitation,
        len(scene.keypoint_names),
        100 * seen,
    )
    return 0


def main(argv: list[str] | None = None) -> int:
    return run("obik-record", build_parser, record, argv)


if __name__ == "__main__":
    raise SystemExit(main())
