"""``obik-identify``: a mechanism model from keypoint tracks (the paper's sections 4.1-4.3).

    obik-identify runs/demo/tracks.npz --out runs/demo/identify --noise-mm 1
    obik-identify tracks.npz --out identify --noise calib/my_camera.json   # a noise calibration
    obik-identify tracks.npz --out identify                                # noise from the data
    obik-identify --poses door.txt --out door                              # TUM pose trajectories, one a part

Writes model.json, joints.npz, report.md with its figures; the noise sigma is given, read from a
calibration, or estimated from the static points, and always reported.
"""

from __future__ import annotations

import argparse
import logging
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING

from obik_vision.cli.common import Viewer, add_common_args, open_viz, positive_float, print_result, progress_steps, run
from obik_vision.diagnosis import diagnose
from obik_vision.errors import InputError
from obik_vision.identify.from_poses import identify_poses
from obik_vision.identify.pipeline import IdentifySettings, identify
from obik_vision.identify.types import Identification
from obik_vision.io.common import staged_dir
from obik_vision.io.model import joint_names, mechanism_from, read_noise_calibration, write_joints, write_model
from obik_vision.io.poses import read_tum_trajectory
from obik_vision.io.tracks import read_tracks

if TYPE_CHECKING:
    from obik_vision.viz.rerun_viz import Viz

log = logging.getLogger("obik_vision.identify")
# the steps of obik-identify's progress bar (identify() itself is one: it reports no steps)
STEPS = ("bodies, joints, values", "model", "report, figures", "viewer")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="obik-identify", description=__doc__, formatter_class=argparse.RawTextHelpFormatter
    )
    p.add_argument("tracks", nargs="?", help="a tracks.npz (obik-gt-tracks, obik-track)")
    p.add_argument(
        "--poses",
        nargs="+",
        metavar="PART.txt",
        help="instead of tracks: one TUM trajectory a part (timestamp tx ty tz qx qy qz qw, metres, one "
        "common frame, the ground); the types are decided by evidence, the noise is the poses' jitter",
    )
    p.add_argument("--out", required=True, help="the folder to write model.json, joints.npz and report.md into")
    noise = p.add_mutually_exclusive_group()
    noise.add_argument("--noise-mm", type=positive_float, help="keypoint noise sigma per axis, millimetres")
    noise.add_argument("--noise", metavar="FILE.json", help="a noise calibration (obik.noise/1)")
    p.add_argument("--no-refine", action="store_true", help="skip the maximum-likelihood refinement")
    p.add_argument("--no-report", action="store_true", help="skip report.md and its figures")
    add_common_args(p)
    return p


@dataclass(frozen=True)
class IdentifyOptions:
    """obik-identify's options, typed: what its command line states.

    The noise sigma is ``noise_mm``, else read from the calibration file ``noise``, else
    estimated from the static points (give one of the two at most).
    """

    tracks: str | None
    out: str
    noise_mm: float | None = None
    noise: str | None = None
    refine: bool = True
    report: bool = True
    poses: tuple[str, ...] = ()

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> IdentifyOptions:
        return cls(
            tracks=args.tracks,
            out=args.out,
            noise_mm=args.noise_mm,
            noise=args.noise,
            refine=not args.no_refine,
            report=not args.no_report,
            poses=tuple(args.poses or ()),
        )

    def argv(self) -> list[str]:
        """The command line that states these options (after ``obik-identify``)."""
        argv = ([self.tracks] if self.tracks else ["--poses", *self.poses]) + ["--out", self.out]
        if self.noise_mm is not None:
            argv += ["--noise-mm", f"{self.noise_mm:g}"]
        elif self.noise is not None:
            argv += ["--noise", self.noise]
        if not self.refine:
            argv += ["--no-refine"]
        if not self.report:
            argv += ["--no-report"]
        return argv


def identify_to_folder(
    options: IdentifyOptions, *, overwrite: bool = False, viz: Viz | Viewer | None = None
) -> Identification:
    """Identify the mechanism of the tracks ``options.tracks``; write model.json, joints.npz and
    (unless ``options.report`` is false) report.md into ``options.out``, which appears complete
    or not at all. The identification is logged to ``viz`` (see
    :func:`obik_vision.cli.common.open_viz`). Returns the identification written."""
    o = options
    if o.noise_mm is not None and o.noise is not None:
        raise InputError("give the noise sigma (noise_mm) or a noise calibration (noise), not both")
    if (o.tracks is None) == (not o.poses):
        raise InputError("give a tracks.npz or --poses PART.txt [...], one of the two")
    if o.noise_mm is not None:
        sigma = o.noise_mm / 1000.0
    elif o.noise:
        sigma = read_noise_calibration(o.noise)
    else:
        sigma = None
    source = o.tracks or " ".join(o.poses)
    trajectories = [read_tum_trajectory(p) for p in o.poses]  # (its errors name the file and line)
    tracks = None if o.poses else read_tracks(o.tracks)
    with progress_steps("identifying", STEPS) as step:
        step("bodies, joints, values")
        try:
            if o.poses:
                ident, tracks = identify_poses(trajectories, sigma, IdentifySettings(refine=o.refine))
            else:
                ident = identify(tracks, sigma, IdentifySettings(refine=o.refine))
        except InputError as exc:
            raise InputError(f"{source}: {exc}") from exc
        # what limits it, in words: into model.json and the log; and whether the structure is whole
        found = diagnose(ident, tracks)
        failures = found.notes
        ident = replace(
            ident, notes=ident.notes + failures, structure=replace(ident.structure, incomplete=found.incomplete)
        )
        names = joint_names(ident)
        with open_viz(viz, "obik-identify") as v, staged_dir(o.out, overwrite) as stage:
            step("model")
            write_model(stage / "model.json", mechanism_from(ident, tracks, source))
            write_joints(stage / "joints.npz", ident)
            if o.report:
                from obik_vision.report.identify_report import write_identify_report

                step("report, figures")
                write_identify_report(stage, ident, tracks)
                v.document("report", (stage / "report.md").read_text())
            step("viewer")
            v.camera(tracks.intrinsics)
            v.identification(ident, tracks, names)
    st = ident.structure
    print_result(
        log,
        "%s: %d bodies (%d static), %s with %d joints (%s); noise sigma %.3g mm (%s)%s",
        o.out,
        ident.clustering.n_bodies,
        len(st.static_bodies),
        st.kind if st.complete or st.kind not in ("chain", "tree") else f"incomplete {st.kind}",
        len(st.joints),
        ", ".join(j.type for j in st.joints) or "none",
        1000 * ident.sigma_m,
        ident.sigma_source
        + (
            f"; the data show {1000 * ident.sigma_data_m:.3g} mm"
            if ident.sigma_source == "given" and ident.sigma_data_m
            else ""
        ),
        f"; INCOMPLETE: {st.incomplete[0]}" if st.incomplete else "",
    )
    for note in ident.notes:  # what the data could not decide is a warning; bookkeeping is not
        (log.warning if note in st.notes or note in failures else log.info)("%s", note)
    return ident


def identify_cmd(args: argparse.Namespace) -> int:
    identify_to_folder(IdentifyOptions.from_args(args), overwrite=args.overwrite, viz=Viewer.from_args(args))
    return 0


def main(argv: list[str] | None = None) -> int:
    return run("obik-identify", build_parser, identify_cmd, argv)


if __name__ == "__main__":
    raise SystemExit(main())
