"""``obik-track``: 3D keypoint tracks from an RGB-D recording or camera.

    obik-track runs/demo/frames --out runs/demo/tracks.npz [--rrd track.rrd]
    obik-track capture.bag --out tracks.npz           (RealSense recording)
    obik-track tum_sequence/ --out tracks.npz         (TUM RGB-D folder)

The source is detected from what is there (``--source`` says it outright): an obik ``frames/``
folder, a RealSense ``.bag``, a TUM RGB-D folder, an Open3D recorder folder, or ``realsense``
for a live camera (with ``--frames``).
"""

from __future__ import annotations

import argparse
import itertools
import logging
import shlex
import sys
from collections import deque
from dataclasses import replace

import numpy as np

from obik_vision.cli.common import add_common_args, positive_int, progress, run, viz_from_args
from obik_vision.errors import InputError
from obik_vision.io.common import check_output_file
from obik_vision.io.model import read_depth_coefficient
from obik_vision.io.tracks import write_tracks
from obik_vision.sources.open import SOURCE_KINDS, detect_kind, open_source
from obik_vision.tracking.tracker import TrackerSettings, track_source

log = logging.getLogger("obik_vision.track")
TRAIL_FRAMES = 10


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="obik-track", description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("source", help="a frames/ folder, a .bag, a TUM or Open3D-recorder folder, or 'realsense'")
    p.add_argument("--out", required=True, help="the tracks.npz to write")
    p.add_argument("--source", dest="kind", choices=SOURCE_KINDS, help="the kind of source, if not detected")
    p.add_argument("--frames", type=positive_int, help="stop after this many frames (needed for a live camera)")
    p.add_argument("--max-tracks", type=positive_int, default=TrackerSettings.max_tracks, help="most live tracks (300)")
    p.add_argument(
        "--min-distance", type=positive_int, default=TrackerSettings.min_distance_px, help="track spacing, px (8)"
    )
    p.add_argument(
        "--depth-noise",
        metavar="FILE.json",
        help="the camera's depth noise, so depth tolerances follow it: a model (calib/d435.json) "
        "or a calibration by obik-calibrate-noise",
    )
    add_common_args(p)
    return p


def track_cmd(args: argparse.Namespace) -> int:
    out = check_output_file(args.out, args.overwrite)  # fail before any work
    if (args.kind or detect_kind(args.source)) == "realsense" and not args.frames:
        raise InputError("a live camera needs --frames N (how many frames to track)")
    c = read_depth_coefficient(args.depth_noise) if args.depth_noise else 0.0
    source = open_source(args.source, args.kind)
    settings = TrackerSettings(max_tracks=args.max_tracks, min_distance_px=args.min_distance, depth_noise_per_m=c)
    total = args.frames or getattr(source, "frame_count", None)
    frames = itertools.islice(iter(source), args.frames) if args.frames else iter(source)
    with viz_from_args(args, "obik-track") as viz:
        viz.camera(source.intrinsics)
        trails: dict[int, deque] = {}

        def show(frame, tf) -> None:
            viz.frame(frame)
            for i, uv in zip(tf.ids.tolist(), tf.pixels):
                trails.setdefault(i, deque(maxlen=TRAIL_FRAMES)).append(uv)
            for i in tf.lost.tolist():
                trails.pop(i, None)
            viz.tracked(tf, {i: np.array(t) for i, t in trails.items()})

        tracks = track_source(
            progress(frames, total, "tracking"), source.intrinsics, settings, on_frame=show if viz.enabled else None
        )
        if tracks.n_frames == 0:
            raise InputError(f"{args.source}: no frames")
        command = shlex.join(["obik-track", *sys.argv[1:]])
        tracks = replace(tracks, meta={**tracks.meta, "recording": str(args.source), "command": command})
        write_tracks(out, tracks)
    if tracks.n_points == 0:
        log.warning("no trackable corners in any frame (images without texture?): wrote %s with 0 tracks", out)
    else:
        log.info(
            "wrote %s: %d tracks over %d frames, %.0f visible per frame",
            out,
            tracks.n_points,
            tracks.n_frames,
            tracks.visible.sum(axis=0).mean(),
        )
    return 0


def main(argv: list[str] | None = None) -> int:
    return run("obik-track", build_parser, track_cmd, argv)


if __name__ == "__main__":
    raise SystemExit(main())
