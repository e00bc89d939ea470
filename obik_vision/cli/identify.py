"""``obik-identify``: a mechanism model from keypoint tracks (the paper's sections 4.1-4.3).

    obik-identify runs/demo/tracks.npz --out runs/demo/identify [--noise-mm 1 | --noise calib/FILE.json]

Writes model.json, joints.npz, report.md with its figures; the noise sigma is given, read from a
calibration, or estimated from the static points, and always reported.
"""

from __future__ import annotations

import argparse
import logging

from obik_vision.cli.common import add_common_args, positive_float, run, viz_from_args
from obik_vision.errors import InputError
from obik_vision.identify.pipeline import IdentifySettings, identify
from obik_vision.identify.types import Identification
from obik_vision.io.common import staged_dir
from obik_vision.io.model import joint_names, mechanism_from, read_noise_calibration, write_joints, write_model
from obik_vision.io.tracks import read_tracks

log = logging.getLogger("obik_vision.identify")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="obik-identify", description=__doc__, formatter_class=argparse.RawTextHelpFormatter
    )
    p.add_argument("tracks", help="a tracks.npz (obik-gt-tracks, obik-track)")
    p.add_argument("--out", required=True, help="the folder to write model.json, joints.npz and report.md into")
    noise = p.add_mutually_exclusive_group()
    noise.add_argument("--noise-mm", type=positive_float, help="keypoint noise sigma per axis, millimetres")
    noise.add_argument("--noise", metavar="FILE.json", help="a noise calibration (obik.noise/1)")
    p.add_argument("--no-refine", action="store_true", help="skip the maximum-likelihood refinement")
    p.add_argument("--no-report", action="store_true", help="skip report.md and its figures")
    add_common_args(p)
    return p


def identify_cmd(args: argparse.Namespace) -> int:
    identify_and_write(args)
    return 0


def identify_and_write(args: argparse.Namespace) -> Identification:
    """The command's work (parsed arguments in), returning the identification it wrote."""
    tracks = read_tracks(args.tracks)
    if args.noise_mm is not None:
        sigma = args.noise_mm / 1000.0
    elif args.noise:
        sigma = read_noise_calibration(args.noise)
    else:
        sigma = None
    try:
        ident = identify(tracks, sigma, IdentifySettings(refine=not args.no_refine))
    except InputError as exc:
        raise InputError(f"{args.tracks}: {exc}") from exc
    names = joint_names(ident)
    with viz_from_args(args, "obik-identify") as viz, staged_dir(args.out, args.overwrite) as stage:
        write_model(stage / "model.json", mechanism_from(ident, tracks, str(args.tracks)))
        write_joints(stage / "joints.npz", ident)
        if not args.no_report:
            from obik_vision.report.identify_report import write_identify_report

            write_identify_report(stage, ident, tracks)
            viz.document("report", (stage / "report.md").read_text())
        viz.camera(tracks.intrinsics)
        viz.identification(ident, tracks, names)
    st = ident.structure
    log.info(
        "%s: %d bodies (%d static), %s with %d joints (%s); noise sigma %.3g mm (%s)",
        args.out,
        ident.clustering.n_bodies,
        len(st.static_bodies),
        st.kind,
        len(st.joints),
        ", ".join(j.type for j in st.joints) or "none",
        1000 * ident.sigma_m,
        ident.sigma_source,
    )
    for note in ident.notes:  # what the data could not decide is a warning; bookkeeping is not
        (log.warning if note in st.notes else log.info)("%s", note)
    return ident


def main(argv: list[str] | None = None) -> int:
    return run("obik-identify", build_parser, identify_cmd, argv)


if __name__ == "__main__":
    raise SystemExit(main())
