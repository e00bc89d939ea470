"""``obik-record``: film a simulated mechanism under excitation into a ``frames/`` recording.

    obik-record --scene paper-2r --frames 100 --out runs/demo/frames --rrd runs/demo/record.rrd
    obik-record --model my_arm.xml --excitation multisine --frames 300 --out frames/
    obik-record --scene paper-2r --depth-noise d435 --out runs/d435/frames   # a D435's depth noise
    obik-record --source capture.bag --out frames/                          # a recording converted

--source takes anything obik-track takes (a camera, a .bag, a TUM or Open3D recorder folder).
"""

from __future__ import annotations

import argparse
import itertools
import logging
import shlex
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from obik_vision.cli.common import (
    Viewer,
    add_common_args,
    command_line,
    image_side,
    open_viz,
    options_from_args,
    positive_float,
    positive_int,
    print_result,
    progress,
    run,
    seed,
)
from obik_vision.errors import InputError
from obik_vision.io.common import check_output_dir, staged_dir
from obik_vision.io.frames import DEFAULT_DEPTH_SCALE, FramesWriter
from obik_vision.io.model import read_depth_noise
from obik_vision.io.recorder import RecordingResult, record_simulation
from obik_vision.resources import user_file
from obik_vision.sim.excitation import POLICIES, make_policy
from obik_vision.sim.scene import load_scene, scene_names
from obik_vision.sim.simulator import SimSample, SimulatedSource, Simulator
from obik_vision.sources.open import open_source

if TYPE_CHECKING:
    from obik_vision.viz.rerun_viz import Viz

log = logging.getLogger("obik_vision.record")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="obik-record", description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--scene", help=f"a shipped mechanism: {', '.join(scene_names())}")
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
    p.add_argument(
        "--depth-noise", metavar="FILE.json", help="a camera's depth noise: a file, or a shipped model by name (d435)"
    )
    p.add_argument("--noise-seed", type=seed, default=0, help="seed of the depth noise (default 0)")
    p.add_argument(
        "--depth-scale",
        type=positive_float,
        default=DEFAULT_DEPTH_SCALE,
        help=f"depth PNG units per metre ({DEFAULT_DEPTH_SCALE:g})",
    )
    add_common_args(p)
    return p


@dataclass(frozen=True)
class RecordOptions:
    """obik-record's options for a simulated mechanism, typed: what its command line states.

    ``scene`` (a shipped mechanism) or ``model`` (any MJCF); ``depth_noise``: a depth noise
    model file; ``excitation``: None for the scene's own.
    """

    out: str
    scene: str | None = None
    model: str | None = None
    frames: int = 100
    fps: float = 30.0
    width: int = 640
    height: int = 480
    camera: str | None = None
    excitation: str | None = None
    seed: int = 0
    segmentation: bool = False
    depth_noise: str | None = None
    noise_seed: int = 0
    depth_scale: float = DEFAULT_DEPTH_SCALE

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> RecordOptions:
        return options_from_args(cls, args)

    def argv(self) -> list[str]:
        """The command line that states these options (after ``obik-record``)."""
        argv = ["--scene", self.scene] if self.scene else ["--model", str(self.model)]
        argv += ["--out", self.out, "--frames", str(self.frames), "--fps", f"{self.fps:g}"]
        argv += ["--width", str(self.width), "--height", str(self.height), "--seed", str(self.seed)]
        if self.camera:
            argv += ["--camera", self.camera]
        if self.excitation:
            argv += ["--excitation", self.excitation]
        if self.depth_noise:
            argv += ["--depth-noise", self.depth_noise, "--noise-seed", str(self.noise_seed)]
        if self.segmentation:
            argv += ["--segmentation"]
        if self.depth_scale != DEFAULT_DEPTH_SCALE:
            argv += ["--depth-scale", f"{self.depth_scale:g}"]
        return argv


def record_camera(
    *,
    source: str,
    out: str,
    frames: int | None = 100,
    fps: float = 30.0,
    depth_scale: float = DEFAULT_DEPTH_SCALE,
    overwrite: bool = False,
    viz: Viz | Viewer | None = None,
    command: str = "",
) -> int:
    """A real camera's (or another format's) frames into a ``frames/`` recording at ``out``:
    at most ``frames`` (None or 0: all), ``fps`` where the source does not say; ``command`` is
    the provenance written into meta.json. Returns the number of frames written."""
    check_output_dir(out, overwrite)
    src = open_source(source)
    total = frames if frames else getattr(src, "frame_count", None)
    info = {"kind": "camera", "spec": source, "command": command}
    n = 0
    with open_viz(viz, "obik-record") as v, staged_dir(out, overwrite) as stage:
        v.camera(src.intrinsics)
        writer = FramesWriter(stage, src.intrinsics, float(getattr(src, "fps", 0.0) or fps), info, depth_scale)
        for frame in progress(itertools.islice(iter(src), frames), total, "recording"):
            writer.write(frame)
            v.frame(frame)
            n += 1
        if n == 0:
            raise InputError(f"{source}: no frames")
        writer.finish()
    print_result(log, "wrote %s: %d frames from %s", out, n, source)
    return n


def record_scene(
    options: RecordOptions, *, overwrite: bool = False, viz: Viz | Viewer | None = None, command: str | None = None
) -> RecordingResult:
    """Film the simulated mechanism of ``options`` under excitation into ``options.out``.

    ``command`` is the provenance written into meta.json (default: the command line that
    states ``options``); every frame is logged to ``viz`` (see :func:`obik_vision.cli.common.open_viz`).
    """
    o = options
    scene = load_scene(o.scene, o.model, o.camera)
    check_output_dir(o.out, overwrite)  # fail before any work
    noise = read_depth_noise(user_file("calib", o.depth_noise)) if o.depth_noise else None
    sim = Simulator(scene, o.width, o.height, o.fps)
    excitation = o.excitation or scene.default_excitation
    policy = make_policy(excitation, sim, o.frames, np.random.default_rng(o.seed))
    source = SimulatedSource(
        sim, policy, o.frames, o.segmentation, depth_noise=noise, noise_rng=np.random.default_rng(o.noise_seed)
    )
    info = {
        "kind": "mujoco",
        "scene": scene.name,
        "model_file": str(scene.path),
        "camera": scene.camera_name,
        "excitation": excitation,
        "seed": o.seed,
        "depth_noise": noise.as_dict() if noise else None,
        "noise_seed": o.noise_seed if noise else None,
        "command": command if command is not None else shlex.join(["obik-record", *o.argv()]),
    }
    with open_viz(viz, "obik-record") as v:
        v.camera(sim.intrinsics)

        def show(s: SimSample) -> None:
            v.frame(s.frame)
            pixels = sim.intrinsics.project(s.truth.keypoints_cam)
            v.keypoints("groundtruth", s.truth.keypoints_cam, pixels, s.truth.keypoints_visible, scene.keypoint_body)
            v.body_poses(scene.body_names[1:], s.truth.T_cam_from_body[1:])

        result = record_simulation(
            source,
            o.out,
            info,
            overwrite=overwrite,
            depth_scale=o.depth_scale,
            on_sample=show if v.enabled else None,
            wrap=lambda it: progress(it, o.frames, "recording"),
        )
        gt = result.groundtruth
        v.joint_truth(gt.times, gt.joint_values, gt.joint_names, gt.joint_types)
        v.series("plot/commands", gt.times, result.commands, scene.actuator_names)
    if result.depth_beyond_range:
        log.warning("%d depth readings beyond the 16-bit range were stored as 0", result.depth_beyond_range)
    sim.close()
    seen = gt.keypoints_visible.mean()
    print_result(
        log,
        "wrote %s: %d frames %dx%d of %s (%s excitation), %d keypoints visible %.0f%% of the time",
        o.out,
        o.frames,
        o.width,
        o.height,
        scene.name,
        excitation,
        len(scene.keypoint_names),
        100 * seen,
    )
    return result


def record(args: argparse.Namespace) -> int:
    viewer, command = Viewer.from_args(args), command_line("obik-record")
    if args.source:
        record_camera(
            source=args.source,
            out=args.out,
            frames=args.frames,
            fps=args.fps,
            depth_scale=args.depth_scale,
            overwrite=args.overwrite,
            viz=viewer,
            command=command,
        )
        return 0
    record_scene(RecordOptions.from_args(args), overwrite=args.overwrite, viz=viewer, command=command)
    return 0


def main(argv: list[str] | None = None) -> int:
    return run("obik-record", build_parser, record, argv)


if __name__ == "__main__":
    raise SystemExit(main())
