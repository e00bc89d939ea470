"""``obik-observe``: virtual encoders, the joint values of an identified mechanism from a camera.

    obik-observe runs/demo/identify/model.json recording.bag --out runs/observe
    obik-observe model.json realsense --out runs/live            # until Ctrl-C, or --frames N
    obik-observe model.json frames/ --out runs/obs --spawn       # rerun, streamed live

SOURCE is anything obik-track takes: a frames/ folder, a RealSense .bag, a TUM RGB-D or Open3D
recorder folder, or ``realsense[:SERIAL]`` for a live camera. Writes OUT/joints.npz (schema
obik.joints/1: values NaN where a joint is not seen, times, observed, velocities, per-body
inliers and residuals, per-frame latency) and OUT/joints.csv. Ctrl-C (or SIGTERM) on a live
camera, or on a long recording, stops the stream: everything seen so far is written, and
joints.npz says the stream was interrupted.
"""

from __future__ import annotations

import argparse
import itertools
import logging
import sys

import numpy as np

from obik_vision.cli.common import (
    Terminated,
    Viewer,
    add_common_args,
    float_range,
    int_range,
    open_viz,
    print_result,
    progress,
    run,
    seed,
)
from obik_vision.errors import InputError
from obik_vision.io.common import check_output_dir, staged_dir
from obik_vision.io.model import read_model
from obik_vision.sources.open import SOURCE_KINDS, detect_kind, open_source

log = logging.getLogger("obik_vision.observe")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="obik-observe", description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("model_file", metavar="MODEL.json", help="an identified model (obik-identify's model.json)")
    p.add_argument("source", help="a frames/ folder, a .bag, a TUM or Open3D-recorder folder, or 'realsense[:SERIAL]'")
    p.add_argument("--out", required=True, help="folder for joints.npz and joints.csv")
    p.add_argument("--source", dest="kind", choices=SOURCE_KINDS, help="the kind of source, if not detected")
    p.add_argument(
        "--frames",
        type=int_range(1),
        help="stop after this many frames (default: the whole recording, or until Ctrl-C)",
    )
    p.add_argument(
        "--sigma-mm",
        type=float_range(0.0, above=True),
        help="keypoint noise at run time, mm (default 1, or the model's if larger): RANSAC tolerance, filter",
    )
    p.add_argument("--seed", type=seed, default=0, help="RANSAC's random samples (default 0)")
    add_common_args(p)
    return p


def observe_cmd(args: argparse.Namespace) -> int:
    from obik_vision.io.observed import write_observed_csv, write_observed_joints
    from obik_vision.observe.stream import ObservedJoints, observe_stream

    mechanism = read_model(args.model_file)
    if not mechanism.joints:
        raise InputError(f"{args.model_file}: the model has no joints: nothing to observe")
    check_output_dir(args.out, args.overwrite)  # before the camera starts
    live = (args.kind or detect_kind(args.source)) == "realsense"
    source = open_source(args.source, args.kind)
    cam = mechanism.camera
    if (source.intrinsics.width, source.intrinsics.height) != (cam.width, cam.height):
        raise InputError(
            f"{args.source}: its images are {source.intrinsics.width}x{source.intrinsics.height}, the model "
            f"{args.model_file} was identified from {cam.width}x{cam.height} images"
        )
    total = args.frames or (None if live else getattr(source, "frame_count", None))
    frames = itertools.islice(iter(source), args.frames) if args.frames else iter(source)
    sigma = None if args.sigma_mm is None else args.sigma_mm / 1000.0
    seen, interrupted = [], ""
    with open_viz(Viewer.from_args(args), "obik-observe") as viz, staged_dir(args.out, args.overwrite) as stage:
        viz.camera(source.intrinsics)
        kin = mechanism.kinematics()
        try:
            stream = observe_stream(mechanism, _shown(frames, viz), sigma_m=sigma, rng=np.random.default_rng(args.seed))
            for f in progress(stream, total, "observing"):
                seen.append(f)
                if viz.enabled:
                    viz.observed(mechanism, kin, f, source.intrinsics)
        except KeyboardInterrupt:  # the stream stops; what was seen is kept
            interrupted = "interrupted (Ctrl-C)"
        except Terminated as exc:
            interrupted = f"stopped ({exc})"
        if not seen:
            raise InputError(
                f"{args.source}: no frames" + (f" ({interrupted} before the first)" if interrupted else "")
            )
        joints = ObservedJoints.collect(seen, len(mechanism.joints), mechanism.n_bodies)
        meta = {
            "model": np.array(str(args.model_file)),
            "source": np.array(str(args.source)),
            "interrupted": np.array(bool(interrupted)),
        }
        write_observed_joints(stage / "joints.npz", mechanism, joints, **meta)
        write_observed_csv(stage / "joints.csv", mechanism, joints)
    seen_frac = joints.observed.mean(axis=0)
    lat = np.median(joints.latency_s[1:]) * 1000 if len(joints.latency_s) > 1 else float("nan")
    summary = ", ".join(f"{j.name} {100 * s:.0f}%" for j, s in zip(mechanism.joints, seen_frac))
    print_result(
        log,
        f"{args.out}: {len(seen)} frames{' (' + interrupted + ')' if interrupted else ''}; joints seen in: "
        f"{summary}; first frame {1000 * joints.latency_s[0]:.0f} ms, then {lat:.1f} ms a frame (median)",
    )
    return 0


def _shown(frames, viz):
    """The frames, each logged to rerun (colour, depth) before it is observed."""
    for frame in frames:
        viz.frame(frame)
        yield frame


def main(argv: list[str] | None = None) -> int:
    return run("obik-observe", build_parser, observe_cmd, argv)


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
