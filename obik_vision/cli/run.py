"""``obik-run``: the whole product in one command, from a pipeline file.

    obik-run paper-2r --out runs/paper-2r --set record.frames=40 --overwrite
    obik-run my-pipeline.toml

A pipeline is a file, or the name of one shipped with obik-vision: PIPELINES.

Records the mechanism under excitation, makes keypoint tracks (ground truth with noise, or the
image tracker), identifies bodies and joints, and servoes the mechanism to a goal, each stage
as its own command runs it (obik-record, obik-gt-tracks or obik-track, obik-identify, obik-servo),
all into one run folder with one rerun recording (OUT/run.rrd unless --rrd PATH or --no-rrd):

    OUT/pipeline.toml    the pipeline as given      OUT/resolved.json  every setting, defaults filled in
    OUT/frames/          the recording              OUT/tracks.npz     keypoint tracks
    OUT/identify/        model.json, joints.npz, report.md
    OUT/servo/           servo.npz, servo.png
    OUT/run.json         per stage: status, seconds, the equivalent command, key figures
    OUT/run.rrd          every stage on one recording, with a blueprint

A stage that fails ends the run: the folder keeps the stages done, run.json says which stage
failed and why, and the exit code is 1. An identification that cannot decide the structure
(partial, static, an undecided parent) is reported and the servo stage is skipped, not forced.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import logging
import os
import pathlib
import shlex
import shutil
import sys
import time
import traceback
from collections.abc import Callable, Iterator
from typing import Any

import numpy as np

from obik_vision.cli import gt_tracks as gt_tracks_cli
from obik_vision.cli import identify as identify_cli
from obik_vision.cli import record as record_cli
from obik_vision.cli import servo as servo_cli
from obik_vision.cli import track as track_cli
from obik_vision.cli.common import add_common_args, as_stage, print_result, run
from obik_vision.errors import InputError, ObikError, StageError
from obik_vision.io.common import check_output_dir, read_npz, staged_dir, write_json
from obik_vision.io.model import joint_names
from obik_vision.io.pipeline import Pipeline, read_pipeline
from obik_vision.resources import shipped_names, user_file
from obik_vision.sim.scene import Scene, load_scene

log = logging.getLogger("obik_vision.run")
RUN_SCHEMA = "obik.run/1"
STAGES = ("record", "tracks", "identify", "servo")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="obik-run",
        description=__doc__.replace("PIPELINES", ", ".join(shipped_names("pipelines"))),
        formatter_class=argparse.RawTextHelpFormatter,
    )
    p.add_argument("pipeline", help="a pipeline file (TOML), or the name of a shipped one, e.g. paper-2r")
    p.add_argument("--out", help="the run folder (default runs/<pipeline name>)")
    p.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="SECTION.KEY=VALUE",
        help="override a pipeline setting, e.g. --set record.frames=40 --set tracks.method=image (repeatable)",
    )
    p.add_argument("--no-rrd", action="store_true", help="no rerun recording (default: OUT/run.rrd)")
    add_common_args(p)
    return p


@contextlib.contextmanager
def _in_folder(folder: pathlib.Path) -> Iterator[None]:
    """Run a stage in the run folder: its paths, and so the provenance and messages it writes,
    are relative to the run folder, as if its command had been typed there."""
    saved = os.getcwd()
    os.chdir(folder)
    try:
        yield
    finally:
        os.chdir(saved)


def _stated(x: float) -> float:
    """``x`` as a stage's command line states it (``%g``: six significant digits), so that the
    command recorded in run.json repeats the stage exactly."""
    return float(f"{x:g}")


def _stage_error(exc: Exception) -> str:
    """What run.json says of a stage's failure: the message of a known error, else its type too."""
    if isinstance(exc, ObikError):
        return str(exc)
    if isinstance(exc, OSError):
        from obik_vision.cli.common import os_error_line

        return os_error_line(exc)
    return f"{type(exc).__name__}: {exc} (a bug: the traceback is in run.json)"


def _in_units(values: np.ndarray, types: list[str]) -> list[float]:
    """Radians to degrees, metres to millimetres, per joint type."""
    return [round(float(np.degrees(v) if t == "revolute" else 1000 * v), 4) for v, t in zip(values, types)]


def _unit(joint_type: str) -> str:
    return "deg" if joint_type == "revolute" else "mm"


class Run:
    """One pipeline run in ``folder`` (the staging folder), logging into ``viz``."""

    def __init__(self, pipe: Pipeline, scene: Scene, folder: pathlib.Path, viz) -> None:
        self.pipe, self.scene, self.folder, self.viz = pipe, scene, folder, viz
        self.stages: dict[str, dict[str, Any]] = {s: {"status": "not run"} for s in STAGES}
        if pipe.servo is None:
            self.stages["servo"] = {"status": "not in pipeline"}
        self.ident = None

    def layout(self, mechanism: np.ndarray) -> None:
        """Send the run's blueprint; the keypoints ``mechanism`` (N, 3) centre its 3D view."""
        joints = [(j.name, j.type) for j in self.scene.joints]
        self.viz.run_layout(joints, self.pipe.servo is not None, self.pipe.tracks["method"] == "image", mechanism)

    def stage(self, name: str, prog: str, argv: list[str], body: Callable[[str], dict | None]) -> None:
        """Run one stage (``body``, given its equivalent command line); its figures, timing and
        that command line go into run.json."""
        entry = self.stages[name]
        command = shlex.join([prog, *argv])
        entry.update(command=command)
        log.info("stage %s: %s", name, command)
        t0 = time.perf_counter()
        try:
            with _in_folder(self.folder), as_stage():
                figures = body(command) or {}
        except Exception as exc:  # any failure is the stage's: run.json says so (a bug's traceback too)
            entry.update(status="failed", seconds=round(time.perf_counter() - t0, 2), error=_stage_error(exc))
            if not isinstance(exc, ObikError | OSError):
                entry["traceback"] = traceback.format_exc()
            raise StageError(f"stage {name} failed: {entry['error']}") from exc
        entry.update(status=figures.pop("status", "done"), seconds=round(time.perf_counter() - t0, 2), **figures)

    # -- the stages ------------------------------------------------------------------------------
    def record(self) -> None:
        r = self.pipe.record
        options = record_cli.RecordOptions(
            out="frames",
            scene=r["scene"],
            model=None if r["scene"] else str(r["model"]),
            frames=r["frames"],
            fps=_stated(r["fps"]),
            width=r["width"],
            height=r["height"],
            camera=r["camera"] or None,
            excitation=r["excitation"] or None,
            seed=r["seed"],
            segmentation=r["segmentation"],
            depth_noise=str(r["depth_noise"]) if r["depth_noise"] else None,
            noise_seed=r["noise_seed"] if r["depth_noise"] else 0,
        )

        def body(command: str) -> dict:
            record_cli.record_scene(options, viz=self.viz.part(), command=command)
            if self.viz.enabled:
                # once, centred on the mechanism: a viewer opening the .rrd takes its first blueprint
                from obik_vision.io.groundtruth import read_groundtruth

                self.layout(read_groundtruth(self.folder / "frames" / "groundtruth.npz").keypoints_cam.reshape(-1, 3))
            meta = json.loads((self.folder / "frames" / "meta.json").read_text())
            return {
                "frames": meta["frame_count"],
                "image": f"{r['width']}x{r['height']}",
                "fps": meta["fps"],
                "scene": meta["source"]["scene"],
                "excitation": meta["source"]["excitation"],
            }

        self.stage("record", "obik-record", options.argv(), body)

    def tracks(self) -> None:
        t = self.pipe.tracks
        if t["method"] == "groundtruth":
            g = t["groundtruth"]
            prog = "obik-gt-tracks"
            options = gt_tracks_cli.GtTracksOptions(
                frames="frames", out="tracks.npz", noise_mm=_stated(g["noise_mm"]), seed=g["seed"]
            )
            make = gt_tracks_cli.write_groundtruth_tracks
        else:
            i = t["image"]
            prog = "obik-track"
            depth_noise = i["depth_noise"] or self.pipe.record["depth_noise"]
            options = track_cli.TrackOptions(
                source="frames",
                out="tracks.npz",
                max_tracks=i["max_tracks"],
                min_distance=i["min_distance"],
                depth_noise=str(depth_noise) if depth_noise else None,
            )
            make = track_cli.track_to_file

        def body(command: str) -> dict:
            # the recording stage has logged the images of these frames already
            make(options, viz=self.viz.part(images=False), command=command)
            from obik_vision.io.tracks import read_tracks

            tracks = read_tracks(self.folder / "tracks.npz")
            return {
                "method": t["method"],
                "tracks": tracks.n_points,
                "visible_per_frame": round(float(tracks.visible.sum(axis=0).mean()), 1),
            }

        self.stage("tracks", prog, options.argv(), body)

    def identify(self) -> None:
        i = self.pipe.identify
        options = identify_cli.IdentifyOptions(
            tracks="tracks.npz",
            out="identify",
            noise_mm=None if i["noise_mm"] is None else _stated(i["noise_mm"]),
            noise=str(i["noise"]) if i["noise_mm"] is None and i["noise"] is not None else None,
            refine=i["refine"],
            report=i["report"],
        )

        def body(command: str) -> dict:
            ident = identify_cli.identify_to_folder(options, viz=self.viz.part())
            self.ident = ident
            st = ident.structure
            names = joint_names(ident)
            figures: dict[str, Any] = {
                "bodies": ident.clustering.n_bodies,
                "static_bodies": len(st.static_bodies),
                "structure": st.kind,
                "joints": [{"name": n, "type": j.type} for n, j in zip(names, st.joints)],
                "noise_sigma_mm": round(1000 * ident.sigma_m, 4),
                "noise_source": ident.sigma_source,
            }
            undecided = list(st.notes) + [f"incomplete: {why}" for why in st.incomplete]
            if st.kind not in ("chain", "tree"):
                undecided.insert(0, f"the structure is {st.kind}: no joint chain or tree to servo")
            if undecided:
                figures.update(status="undecided", undecided=undecided)
            score = self._score(ident)
            if score:
                figures["vs_simulator"] = score
            return figures

        self.stage("identify", "obik-identify", options.argv(), body)

    def _score(self, ident) -> dict | None:
        """The identification against the simulator's ground truth, when the recording has one."""
        gt_path = self.folder / "frames" / "groundtruth.npz"
        if not gt_path.is_file():
            return None
        from obik_vision.evaluate import evaluate_identification
        from obik_vision.io.groundtruth import read_groundtruth

        gt = read_groundtruth(gt_path)
        if self.pipe.tracks["method"] == "groundtruth":
            score = evaluate_identification(ident, gt, self.scene)
            self._show_pairs(ident, gt, None)
        elif self.pipe.record["segmentation"]:
            from obik_vision.io.frames import FramesFolder
            from obik_vision.io.tracks import read_tracks
            from obik_vision.tracking.evaluate import majority_body, track_bodies

            frames = FramesFolder(self.folder / "frames")
            tracks = read_tracks(self.folder / "tracks.npz")
            seg = np.stack([frames.read_segmentation(k) for k in range(len(frames))])
            true_body = majority_body(track_bodies(tracks, seg))
            score = evaluate_identification(ident, gt, self.scene, true_body, tracks.visible.sum(axis=1) >= 2)
            self._show_pairs(ident, gt, true_body)
        else:
            return {"note": "image tracks are scored only with record.segmentation = true (each track's body)"}
        types = [j.type for j in self.scene.joints]
        return {
            "bodies_ok": score.bodies_ok,
            "structure_ok": score.structure_ok,
            "bodies_true": score.n_bodies_true,
            "adjusted_rand_index": round(score.ari, 4),
            "joint_rmse": {
                f"{j.name}_{_unit(j.type)}": (v if np.isfinite(v) else None)
                for j, v in zip(self.scene.joints, _in_units(score.joint_rmse, types))
            },
        }

    def _show_pairs(self, ident, gt, true_body: np.ndarray | None) -> None:
        """Each identified joint beside the simulator joint the evaluation pairs it with."""
        from obik_vision.evaluate import joint_pairs
        from obik_vision.viz.series import paired_joints

        pairs = paired_joints(ident, gt, joint_names(ident), joint_pairs(ident, gt, self.scene, true_body))
        self.viz.joint_pairs(ident.trajectory.times, pairs)

    def servo(self) -> None:
        s = self.pipe.servo
        if s is None:
            return
        if self.stages["identify"]["status"] != "done":
            reason = "identification could not decide the structure: " + "; ".join(self.stages["identify"]["undecided"])
            self.stages["servo"] = {"status": "skipped", "reason": reason}
            log.warning("stage servo skipped: %s", reason)
            return
        n_model, n_sim = len(self.ident.structure.joints), len(self.scene.joints)
        if n_model != n_sim:
            reason = f"identified {n_model} joints, the scene has {n_sim}: not every joint can be servoed"
            self.stages["servo"] = {"status": "skipped", "reason": reason}
            log.warning("stage servo skipped: %s", reason)
            return

        options = servo_cli.ServoOptions(
            model_file="identify/model.json",
            scene=self.pipe.record["scene"],
            mjcf=None if self.pipe.record["scene"] else str(self.pipe.record["model"]),
            camera=self.pipe.record["camera"],
            out="servo",
            start=tuple(_stated(x) for x in s["start"]),
            goal=tuple(_stated(x) for x in s["goal"]),
            kp=tuple(_stated(x) for x in s["kp"]),
            kd=tuple(_stated(x) for x in s["kd"]),
            ki=tuple(_stated(x) for x in s["ki"]),
            limit=tuple(_stated(x) for x in s["limit"]),
            noise_mm=_stated(s["noise_mm"]),
            seconds=_stated(s["seconds"]),
            seed=s["seed"],
            eyes=s["eyes"],
        )

        def body(command: str) -> dict:
            part = self.viz.part("servo_frame", "servo_time", also_default=True)
            session = servo_cli.servo_to_folder(options, viz=part)
            if session.servo.stop is not None:  # the files are written: the run up to the stop
                raise StageError(f"{session.servo.stop}; commands zeroed")
            data = read_npz(self.folder / "servo" / "servo.npz", "obik.servo/1", ("times", "true_joints", "goal_sim"))
            times, q, goal = data["times"], data["true_joints"], data["goal_sim"]
            types = [j.type for j in self.scene.joints]
            err = q - goal
            last = times >= times[-1] - 1.0
            names = [f"{j.name}_{_unit(j.type)}" for j in self.scene.joints]
            return {
                "seconds_simulated": round(float(times[-1] - times[0]), 3),
                "final_error": dict(zip(names, _in_units(err[-1], types))),
                "largest_error_last_1s": dict(zip(names, _in_units(np.abs(err[last]).max(axis=0), types))),
            }

        self.stage("servo", "obik-servo", options.argv(), body)


def _preflight(pipe: Pipeline) -> Scene:
    """Load the mechanism and check the servo vectors against it, before any work."""
    r = pipe.record
    try:
        scene = load_scene(r["scene"], r["model"], r["camera"])
    except ObikError as exc:
        raise InputError(f"{pipe.path}: [record]: {exc}") from exc
    if pipe.servo is not None:
        n = len(scene.joints)
        for k in ("start", "goal", "kp", "kd", "ki", "limit"):
            if len(pipe.servo[k]) not in (1, n):
                raise InputError(
                    f"{pipe.path}: servo.{k}: {len(pipe.servo[k])} values, scene {scene.name} has {n} joints"
                )
    return scene


def run_cmd(args: argparse.Namespace) -> int:
    pipe = read_pipeline(user_file("pipelines", args.pipeline), tuple(args.overrides))
    scene = _preflight(pipe)
    out = pathlib.Path(args.out or pathlib.Path("runs") / pipe.name).absolute()
    check_output_dir(out, args.overwrite, pipe.input_paths())  # fail before any work
    from obik_vision.viz.rerun_viz import Viz, run_summary_markdown

    t0 = time.perf_counter()
    summary: dict[str, Any] = {
        "schema": RUN_SCHEMA,
        "pipeline": pipe.name,
        "pipeline_file": str(pipe.path),
        "command": shlex.join(["obik-run", *sys.argv[1:]]),
        "status": "running",
    }
    failure: StageError | None = None
    with staged_dir(out, args.overwrite, pipe.input_paths()) as stage:
        shutil.copyfile(pipe.path, stage / "pipeline.toml")
        write_json(stage / "resolved.json", pipe.as_dict())
        rrd = None if args.no_rrd else str(pathlib.Path(args.rrd).absolute() if args.rrd else stage / "run.rrd")
        with Viz(
            rrd=rrd, spawn=args.spawn, connect=args.connect, name=f"obik-run {pipe.name}", app_id="obik-run"
        ) as viz:
            job = Run(pipe, scene, stage, viz)
            try:
                job.record()
                job.tracks()
                job.identify()
                job.servo()
            except StageError as exc:
                failure = exc
            statuses = [st["status"] for st in job.stages.values()]
            summary["status"] = "failed" if failure else "undecided" if "undecided" in statuses else "complete"
            summary["stages"] = job.stages
            summary["seconds"] = round(time.perf_counter() - t0, 2)
            viz.document("run", run_summary_markdown(summary))
        write_json(stage / "run.json", summary)
    if failure is not None:
        raise StageError(f"{failure}; the stages before it are in {out} (see run.json)")
    print_result(log, "wrote %s: %s in %.1f s", out, summary["status"], summary["seconds"])
    for name, st in summary["stages"].items():
        print_result(log, "  %-8s %-15s %s", name, st["status"], f"{st['seconds']:.1f} s" if "seconds" in st else "")
    return 0


def main(argv: list[str] | None = None) -> int:
    return run("obik-run", build_parser, run_cmd, argv)


if __name__ == "__main__":
    raise SystemExit(main())
