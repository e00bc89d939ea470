"""``obik-calibrate-noise``: how much tracked keypoints move when nothing moves.

    obik-calibrate-noise static_frames/ --out calib/my_camera.json
    obik-identify tracks.npz --noise calib/my_camera.json --out identify/

Tracks a recording of a static scene (any source obik-track takes) and writes a noise
calibration (``obik.noise/1``): per-axis noise, its growth with depth (sigma_z = c z^2), and the
sigma that obik-identify uses.
"""

from __future__ import annotations

import argparse
import itertools
import logging

from obik_vision.cli.common import add_common_args, positive_int, print_result, progress, run
from obik_vision.errors import InputError
from obik_vision.io.common import check_output_file
from obik_vision.io.model import write_noise_calibration
from obik_vision.sources.open import SOURCE_KINDS, open_source
from obik_vision.tracking.noise_calibration import calibrate_noise
from obik_vision.tracking.tracker import track_source

log = logging.getLogger("obik_vision.calibrate_noise")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="obik-calibrate-noise", description=__doc__, formatter_class=argparse.RawTextHelpFormatter
    )
    p.add_argument("source", help="a recording of a static scene (frames/, .bag, TUM, Open3D recorder, realsense)")
    p.add_argument("--out", required=True, help="the calibration file to write (calib/NAME.json)")
    p.add_argument("--source", dest="kind", choices=SOURCE_KINDS, help="the kind of source, if not detected")
    p.add_argument("--frames", type=positive_int, help="at most this many frames (needed for a live camera)")
    add_common_args(p)
    return p


def calibrate_cmd(args: argparse.Namespace) -> int:
    out = check_output_file(args.out, args.overwrite)
    source = open_source(args.source, args.kind)
    frames = itertools.islice(iter(source), args.frames) if args.frames else iter(source)
    tracks = track_source(
        progress(frames, args.frames or getattr(source, "frame_count", None), "tracking"), source.intrinsics
    )
    try:
        cal = calibrate_noise(tracks)
    except InputError as exc:
        raise InputError(f"{args.source}: {exc}") from exc
    write_noise_calibration(out, {**cal.as_dict(), "source": str(args.source)})
    print_result(
        log,
        "wrote %s: sigma %.3g mm per axis (x %.3g, y %.3g, z %.3g mm at %.2f m; z grows as %.4g z^2 /m), "
        "%d tracks over %d frames (%d moving, left out)",
        out,
        1000 * cal.sigma_m,
        *(1000 * cal.sigma_axes_m),
        cal.median_depth_m,
        cal.depth_coefficient_per_m,
        cal.tracks,
        cal.frames,
        cal.outliers,
    )
    return 0


def main(argv: list[str] | None = None) -> int:
    return run("obik-calibrate-noise", build_parser, calibrate_cmd, argv)


if __name__ == "__main__":
    raise SystemExit(main())
