"""Benchmark of tracking: track quality, from pixels to joints, and speed.

    .venv/bin/python tools/bench_track.py                  # all (about 10 minutes)
    .venv/bin/python tools/bench_track.py --only speed     # one section: quality, joints, d435, speed
    .venv/bin/python tools/bench_track.py --seeds 20       # seeds for the pixels-to-joints runs

Recordings are simulated at 640x480 and 30 Hz with per-pixel body ids (the ground truth that
says which body a track sits on) and tracked with the default settings. Speed is measured on one
core (cv2.setNumThreads(1), numpy's BLAS on one thread) on frames already in memory, with room
for 360 tracks so that about 300 are live (the default 300 holds about 256: new corners come
when fewer than 90% are left); the floor is the time the same run
spends inside the OpenCV calls the tracker makes (colour conversion, KLT forward and backward,
the depth-change mask, FAST, keypoint conversions, ORB, and the alignment's remaps), measured
in the same run. The d435 section puts the RealSense D435 depth noise model (calib/d435.json)
on the simulated camera and gives the tracker its coefficient, as
`obik-track --depth-noise calib/d435.json` does. Writes runs/bench/track.json.
"""

from __future__ import annotations

import argparse
import json
import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # one core: set before numpy loads its BLAS
import pathlib
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor

import numpy as np

from obik_vision.resources import CALIB_DIR

ROOT = pathlib.Path(__file__).resolve().parents[1]
SCENES = ("paper-2r", "3r", "rp", "gantry", "tree")
SPEED_MAX_TRACKS = 360  # about 300 live
D435 = CALIB_DIR / "d435.json"


def _record(scene_name: str, seed: int, n_frames: int, folder: pathlib.Path, depth_noise: bool = False):
    from obik_vision.io.model import read_depth_noise
    from obik_vision.io.recorder import record_simulation
    from obik_vision.sim.excitation import make_policy
    from obik_vision.sim.scene import load_scene
    from obik_vision.sim.simulator import SimulatedSource, Simulator

    scene = load_scene(scene_name)
    sim = Simulator(scene, 640, 480)
    policy = make_policy(scene.default_excitation, sim, n_frames, np.random.default_rng(seed))
    noise = read_depth_noise(D435) if depth_noise else None
    source = SimulatedSource(
        sim, policy, n_frames, segmentation=True, depth_noise=noise, noise_rng=np.random.default_rng(1000 + seed)
    )
    result = record_simulation(source, folder, {"kind": "mujoco"})
    sim.close()
    return scene, result.groundtruth


def run_case(scene_name: str, seed: int, n_frames: int, identify_too: bool, depth_noise: bool = False) -> dict:
    import cv2

    from obik_vision.evaluate import evaluate_identification
    from obik_vision.identify.pipeline import identify
    from obik_vision.io.frames import FramesFolder
    from obik_vision.io.model import read_depth_coefficient
    from obik_vision.tracking.evaluate import evaluate_tracks, majority_body, track_bodies
    from obik_vision.tracking.tracker import TrackerSettings, track_source

    cv2.setNumThreads(1)
    with tempfile.TemporaryDirectory() as tmp:
        folder = pathlib.Path(tmp) / "frames"
        scene, gt = _record(scene_name, seed, n_frames, folder, depth_noise)
        frames = FramesFolder(folder)
        seg = np.stack([frames.read_segmentation(k) for k in range(len(frames))])
        # with the camera's depth noise, as `obik-track --depth-noise calib/d435.json` does
        c = read_depth_coefficient(D435) if depth_noise else 0.0
        tracks = track_source(frames, frames.intrinsics, TrackerSettings(depth_noise_per_m=c))
    score = evaluate_tracks(tracks, seg, gt)
    out = {
        "scene": scene_name,
        "seed": seed,
        "tracks": score.n_tracks,
        "purity": score.purity,
        "median_drift_mm": 1000 * score.median_drift_m,
        "moving_drift_mm": 1000 * score.moving_drift_m,
        "median_length": score.median_length,
        "covered": {gt.body_names[b]: float(score.covered_fraction[b]) for b in score.moving_bodies},
        "reid_fraction": score.reid_fraction,
        "tracks_per_frame": score.tracks_per_frame,
    }
    if identify_too:
        true_body = majority_body(track_bodies(tracks, seg))
        try:
            ident = identify(tracks)
            s = evaluate_identification(ident, gt, scene, true_body, tracks.visible.sum(axis=1) >= 2)
            out.update(
                bodies_ok=s.bodies_ok,
                structure_ok=s.structure_ok,
                ari=s.ari,
                n_bodies=s.n_bodies,
                n_bodies_true=s.n_bodies_true,
                rmse=s.joint_rmse.tolist(),
                observed=s.observed.tolist(),
                joint_types=[j.type for j in scene.joints],
                sigma_mm=1000 * ident.sigma_m,
            )
        except Exception as exc:  # a failure is a result here
            out.update(error=str(exc), bodies_ok=False, structure_ok=False)
    return out


def section_quality(workers: int) -> list[dict]:
    with ProcessPoolExecutor(workers) as ex:
        rows = list(ex.map(run_case, SCENES, [0] * len(SCENES), [100] * len(SCENES), [False] * len(SCENES)))
    print("\n## track quality, 640x480, 100 frames, seed 0")
    print(
        "scene    | tracks | purity | median drift (on moving bodies) | median length | frames with >= 8 tracks | re-id"
    )
    for r in rows:
        print(_quality_line(r))
    return rows


def _quality_line(r: dict) -> str:
    cov = ", ".join(f"{k} {100 * v:.0f}%" for k, v in r["covered"].items())
    return (
        f"{r['scene']:8s} | {r['tracks']:6d} | {100 * r['purity']:.1f}% | {r['median_drift_mm']:.2f} mm "
        f"({r['moving_drift_mm']:.1f} mm) | "
        f"{r['median_length']:.0f} | {cov} | {100 * r['reid_fraction']:.0f}%"
    )


def _joints_line(name: str, sel: list[dict]) -> str:
    ok = [r for r in sel if r.get("structure_ok") and r.get("bodies_ok")]
    line = f"{name:8s}: bodies and structure right {len(ok)}/{len(sel)}"
    if ok:
        types = ok[0]["joint_types"]
        rm = np.sqrt(np.nanmean(np.square([r["rmse"] for r in ok]), axis=0))
        line += "; joint RMSE " + _units(rm, types)
        per_seed = np.array([r["rmse"] for r in ok])
        line += "; median seed " + _units(np.median(per_seed, axis=0), types)
        line += ", worst " + _units(per_seed.max(axis=0), types)
        seen = np.array([r["observed"] for r in ok])
        if (seen < 1).any():  # the RMSE is over the frames with a value
            line += "; frames with a value, fewest: " + " / ".join(f"{100 * v:.0f}%" for v in seen.min(axis=0))
    bodies = [f"{r.get('n_bodies', '-')}/{r.get('n_bodies_true', '-')}" for r in sel]
    return line + f"   (bodies found/true per seed: {' '.join(bodies)})"


def _units(values, types) -> str:
    return " / ".join(
        f"{np.degrees(v):.3f} deg" if t == "revolute" else f"{1000 * v:.2f} mm" for v, t in zip(values, types)
    )


def section_joints(seeds: int, workers: int) -> list[dict]:
    tasks = [(name, s) for name in ("paper-2r", "3r", "rp", "tree") for s in range(seeds)]
    with ProcessPoolExecutor(workers) as ex:
        rows = list(
            ex.map(run_case, [t[0] for t in tasks], [t[1] for t in tasks], [100] * len(tasks), [True] * len(tasks))
        )
    print(f"\n## from pixels to joints: record, track, identify (noise estimated), {seeds} seeds")
    for name in ("paper-2r", "3r", "rp", "tree"):
        print(_joints_line(name, [r for r in rows if r["scene"] == name]))
    return rows


def section_d435(seeds: int, workers: int) -> list[dict]:
    """paper-2r with the D435's depth noise (calib/d435.json) on the simulated camera and in the
    tracker's tolerances: track quality of seed 0 and pixels to joints over seeds."""
    n = seeds
    with ProcessPoolExecutor(workers) as ex:
        rows = list(ex.map(run_case, ["paper-2r"] * n, range(seeds), [100] * n, [True] * n, [True] * n))
    print("\n## paper-2r with D435 depth noise (calib/d435.json), 640x480, 100 frames")
    print(
        "scene    | tracks | purity | median drift (on moving bodies) | median length | frames with >= 8 tracks | re-id"
    )
    print(_quality_line(rows[0]) + "   (seed 0)")
    print(_joints_line("paper-2r", rows) + f"   ({seeds} seeds)")
    return rows


def section_speed() -> dict:
    import cv2

    from obik_vision.io.frames import FramesFolder
    from obik_vision.tracking.tracker import KeypointTracker, TrackerSettings

    cv2.setNumThreads(1)
    with tempfile.TemporaryDirectory() as tmp:
        folder = pathlib.Path(tmp) / "frames"
        _record("paper-2r", 0, 100, folder)
        ff = FramesFolder(folder)
        frames = list(ff)
    best = None
    for _ in range(3):  # best of three: the machine is shared
        tracker = KeypointTracker(ff.intrinsics, TrackerSettings(max_tracks=SPEED_MAX_TRACKS))
        live = []
        t0 = time.perf_counter()
        for f in frames:
            live.append(len(tracker.step(f).ids))
        total = time.perf_counter() - t0
        if best is None or total < best[0]:
            best = (total, tracker.opencv_s, float(np.mean(live)))
    total, floor, live = best
    res = {
        "ms_per_frame": 1000 * total / len(frames),
        "fps": len(frames) / total,
        "floor_ms_per_frame": 1000 * floor / len(frames),
        "ratio_to_floor": total / floor,
        "live_tracks": live,
    }
    print("\n## speed: paper-2r, 640x480, one core (OpenCV single-threaded), frames in memory")
    print(
        f"{res['ms_per_frame']:.2f} ms per frame = {res['fps']:.0f} fps with {live:.0f} live tracks; "
        f"inside OpenCV {res['floor_ms_per_frame']:.2f} ms (the floor): ratio {res['ratio_to_floor']:.2f}"
    )
    return res


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--seeds", type=int, default=5)
    p.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    p.add_argument("--only", choices=("quality", "joints", "d435", "speed"))
    args = p.parse_args()
    t0 = time.time()
    results = {}
    if args.only in (None, "quality"):
        results["quality"] = section_quality(args.workers)
    if args.only in (None, "joints"):
        results["joints"] = section_joints(args.seeds, args.workers)
    if args.only in (None, "d435"):
        results["d435"] = section_d435(args.seeds, args.workers)
    if args.only in (None, "speed"):
        results["speed"] = section_speed()
    from bench_meta import provenance  # (tools/ is on the path of a script run from it)

    results["meta"] = provenance(time.time() - t0)
    out = ROOT / "runs" / "bench"
    out.mkdir(parents=True, exist_ok=True)
    (out / f"track{'-' + args.only if args.only else ''}.json").write_text(json.dumps(results, indent=1))
    print(f"\n(benchmark took {time.time() - t0:.0f} s)")


if __name__ == "__main__":
    main()
