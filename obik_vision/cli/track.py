"""``obik-track``: 3D keypoint tracks from an RGB-D recording or camera.

    obik-track runs/demo/frames --out runs/demo/tracks.npz --rrd track.rrd
    obik-track capture.bag --out tracks.npz --depth-noise d435   # a RealSense recording
    obik-track tum_sequence/ --out tracks.npz                    # a TUM RGB-D folder

The source is detected from what is there (``--source`` says it outright): an obik ``frames/``
folder, a RealSense ``.bag``, a TUM RGB-D folder, an Open3D recorder folder, or ``realsense``
for a live camera (with ``--frames``).
"""

from __future__ import annotations

import argparse
import itertools
import logging
import shlex
from collections import deque
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING

import numpy as np

from obik_vision.cli.common import (
    Viewer,
    add_common_args,
    command_line,
    open_viz,
    options_from_args,
    positive_int,
    print_result,
    progress,
    run,
)
from obik_vision.errors import InputError
from obik_vision.io.common import check_output_file
from obik_vision.io.model import read_depth_coefficient
from obik_vision.io.tracks import write_tracks
from obik_vision.resources import user_file
from obik_vision.sources.open import SOURCE_KINDS, detect_kind, open_source
from obik_vision.tracking.tracker import TrackerSettings, track_source
from obik_vision.tracks import Tracks

if TYPE_CHECKING:
    from obik_vision.viz.rerun_viz import Viz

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
        help="the camera's depth noise, so depth tolerances follow it: a model (a file, or a shipped one "
        "by name: d435) or a calibration by obik-calibrate-noise",
    )
    add_common_args(p)
    return p


@dataclass(frozen=True)
class TrackOptions:
    """obik-track's options, typed: what its command line states.

    ``kind``: the source's kind (None: detected); ``frames``: at most this many (None: all);
    ``depth_noise``: a depth noise model or calibration file, for the depth tolerances.
    """

    source: str
    out: str
    kind: str | None = None
    frames: int | None = None
    max_tracks: int = TrackerSettings.max_tracks
    min_distance: int = TrackerSettings.min_distance_px
    depth_noise: str | None = None

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> TrackOptions:
        return options_from_args(cls, args)

    def argv(self) -> list[str]:
        """The command line that states these options (after ``obik-track``)."""
        argv = [self.source, "--out", self.out]
        argv += ["--max-tracks", str(self.max_tracks), "--min-distance", str(self.min_distance)]
        if self.depth_noise:
            argv += ["--depth-noise", self.depth_noise]
        if self.kind:
            argv += ["--source", self.kind]
        if self.frames:
            argv += ["--frames", str(self.frames)]
        return argv


def track_to_file(
    options: TrackOptions, *, overwrite: bool = False, viz: Viz | Viewer | None = None, command: str | None = None
) -> Tracks:
    """Track ``options.source`` into tracks.npz at ``options.out``.

    ``command`` is the provenance written into the tracks' meta (default: the command line
    that states ``options``); every frame and its tracks are logged to ``viz`` (see
    :func:`obik_vision.cli.common.open_viz`). Returns the tracks written.
    """
    o = options
    out = check_output_file(o.out, overwrite)  # fail before any work
    if (o.kind or detect_kind(o.source)) == "realsense" and not o.frames:
        raise InputError("a live camera needs --frames N (how many frames to track)")
    c = read_depth_coefficient(user_file("calib", o.depth_noise)) if o.depth_noise else 0.0
    source = open_source(o.source, o.kind)
    settings = TrackerSettings(max_tracks=o.max_tracks, min_distance_px=o.min_distance, depth_noise_per_m=c)
    total = o.frames or getattr(source, "frame_count", None)
    frames = itertools.islice(iter(source), o.frames) if o.frames else iter(source)
    with open_viz(viz, "obik-track") as v:
        v.camera(source.intrinsics)
        trails: dict[int, deque] = {}

        def show(frame, tf) -> None:
            v.frame(frame)
            for i, uv in zip(tf.ids.tolist(), tf.pixels):
                trails.setdefault(i, deque(maxlen=TRAIL_FRAMES)).append(uv)
            for i in tf.lost.tolist():
                trails.pop(i, None)
            v.tracked(tf, {i: np.array(t) for i, t in trails.items()})

        tracks = track_source(
            progress(frames, total, "tracking"), source.intrinsics, settings, on_frame=show if v.enabled else None
        )
        if tracks.n_frames == 0:
            raise InputError(f"{o.source}: no frames")
        if command is None:
            command = shlex.join(["obik-track", *o.argv()])
        tracks = replace(tracks, meta={**tracks.meta, "recording": str(o.source), "command": command})
        write_tracks(out, tracks)
    if tracks.n_points == 0:
        log.warning("no trackable corners in any frame (images without texture?): wrote %s with 0 tracks", out)
    else:
        print_result(
            log,
            "wrote %s: %d tracks over %d frames, %.0f visible per frame",
            out,
            tracks.n_points,
            tracks.n_frames,
            tracks.visible.sum(axis=0).mean(),
        )
    return tracks


def track_cmd(args: argparse.Namespace) -> int:
    track_to_file(
        TrackOptions.from_args(args),
        overwrite=args.overwrite,
        viz=Viewer.from_args(args),
        command=command_line("obik-track"),
    )
    return 0


def main(argv: list[str] | None = None) -> int:
    return run("obik-track", build_parser, track_cmd, argv)


if __name__ == "__main__":
    raise SystemExit(main())
