"""``obik-gt-tracks``: tracks.npz from a simulated recording's ground-truth keypoints.

The paper's own experimental setting: the vertex keypoints straight from the simulator, with
their depth-buffer visibility, plus Gaussian noise of a chosen sigma on the 3D positions.

    obik-gt-tracks runs/demo/frames --noise-mm 1 --seed 0 --out runs/demo/tracks.npz
"""

from __future__ import annotations

import argparse
import logging
import pathlib
import shlex
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from obik_vision.cli.common import (
    Viewer,
    add_common_args,
    command_line,
    nonneg_float,
    open_viz,
    options_from_args,
    print_result,
    progress,
    run,
    seed,
)
from obik_vision.errors import InputError
from obik_vision.features import orb_descriptors_at
from obik_vision.io.common import check_output_file
from obik_vision.io.frames import FramesFolder
from obik_vision.io.groundtruth import read_groundtruth
from obik_vision.io.tracks import write_tracks
from obik_vision.sim.groundtruth import GroundTruth, groundtruth_tracks
from obik_vision.tracks import DESCRIPTOR_BYTES, Tracks

if TYPE_CHECKING:
    from obik_vision.viz.rerun_viz import Viz

log = logging.getLogger("obik_vision.gt_tracks")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="obik-gt-tracks", description=__doc__, formatter_class=argparse.RawTextHelpFormatter
    )
    p.add_argument("frames", help="a simulated recording (frames/ folder with groundtruth.npz)")
    p.add_argument("--out", required=True, help="the tracks.npz to write")
    p.add_argument(
        "--noise-mm", type=nonneg_float, default=0.0, help="sigma of the noise per axis, millimetres (default 0)"
    )
    p.add_argument("--seed", type=seed, default=0, help="seed of the noise (default 0)")
    add_common_args(p)
    return p


def keypoint_descriptors(frames: FramesFolder, gt: GroundTruth) -> tuple[np.ndarray, int]:
    """ORB descriptor of each keypoint at its first visible frame; and how many have none."""
    n = len(gt.keypoint_names)
    desc = np.zeros((n, DESCRIPTOR_BYTES), np.uint8)
    have = np.zeros(n, bool)
    first = np.where(gt.keypoints_visible.any(axis=1), gt.keypoints_visible.argmax(axis=1), -1)
    for k in progress(np.unique(first[first >= 0]), None, "descriptors"):
        ids = np.flatnonzero(first == k)
        pixels = frames.intrinsics.project(gt.keypoints_cam[ids, k])
        desc[ids], have[ids] = orb_descriptors_at(frames.read(int(k)).rgb, pixels)
    return desc, int((~have).sum())


@dataclass(frozen=True)
class GtTracksOptions:
    """obik-gt-tracks' options, typed: what its command line states."""

    frames: str
    out: str
    noise_mm: float = 0.0
    seed: int = 0

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> GtTracksOptions:
        return options_from_args(cls, args)

    def argv(self) -> list[str]:
        """The command line that states these options (after ``obik-gt-tracks``)."""
        return [self.frames, "--out", self.out, "--noise-mm", f"{self.noise_mm:g}", "--seed", str(self.seed)]


def write_groundtruth_tracks(
    options: GtTracksOptions, *, overwrite: bool = False, viz: Viz | Viewer | None = None, command: str | None = None
) -> Tracks:
    """tracks.npz at ``options.out`` from the ground truth of the recording ``options.frames``.

    ``command`` is the provenance written into the tracks' meta (default: the command line
    that states ``options``); the tracks are logged to ``viz`` (see
    :func:`obik_vision.cli.common.open_viz`). Returns the tracks written.
    """
    o = options
    frames = FramesFolder(o.frames)
    gt_path = pathlib.Path(o.frames) / "groundtruth.npz"
    if not gt_path.is_file():
        raise InputError(f"{gt_path}: not found: ground-truth tracks need a simulated recording (obik-record)")
    gt = read_groundtruth(gt_path)
    out = check_output_file(o.out, overwrite)
    if gt.times.shape != frames.times.shape:
        raise InputError(f"{gt_path}: {len(gt.times)} frames, but the recording has {frames.frame_count}")
    desc, missing = keypoint_descriptors(frames, gt)
    if missing:
        log.info("%d keypoints have no ORB descriptor (never seen, or too near the image border)", missing)
    tracks = groundtruth_tracks(
        gt,
        frames.intrinsics,
        o.noise_mm / 1000.0,
        np.random.default_rng(o.seed),
        desc,
        meta={
            "recording": str(o.frames),
            "seed": o.seed,
            "keypoints_without_descriptor": missing,
            "command": command if command is not None else shlex.join(["obik-gt-tracks", *o.argv()]),
        },
    )
    with open_viz(viz, "obik-gt-tracks") as v:
        v.camera(frames.intrinsics)
        for k in range(tracks.n_frames):
            v.set_frame(k, float(tracks.times[k]))
            v.keypoints("tracks", tracks.positions[:, k], tracks.pixels[:, k], tracks.visible[:, k], gt.keypoint_body)
        write_tracks(out, tracks)
    print_result(
        log,
        "wrote %s: %d keypoints x %d frames, %.0f%% visible, noise sigma %.3g mm",
        out,
        tracks.n_points,
        tracks.n_frames,
        100 * tracks.visible.mean(),
        o.noise_mm,
    )
    return tracks


def gt_tracks(args: argparse.Namespace) -> int:
    write_groundtruth_tracks(
        GtTracksOptions.from_args(args),
        overwrite=args.overwrite,
        viz=Viewer.from_args(args),
        command=command_line("obik-gt-tracks"),
    )
    return 0


def main(argv: list[str] | None = None) -> int:
    return run("obik-gt-tracks", build_parser, gt_tracks, argv)


if __name__ == "__main__":
    raise SystemExit(main())
