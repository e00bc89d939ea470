"""Benchmark of generality: record -> track -> identify on random mechanisms, every stage scored.

    .venv/bin/python tools/bench_general.py                          # 50 seeds, 100 frames
    .venv/bin/python tools/bench_general.py --seeds 10 --frames 60 --scale 0.5 --workers 1
    .venv/bin/python tools/bench_general.py --frames 900 --first-seed 1000   # held-out seeds

Each case is the mechanism obik_vision.sim.random_mechanism.generate(seed) (seeds first-seed ..
first-seed + seeds - 1), filmed at its own image size (times --scale) with its camera effects
and, where it was drawn with one, the D435 depth model (calib/d435.json; the tracker then gets
its coefficient), under the multisine excitation; tracked and identified with the defaults,
through the same functions as obik-record, obik-track and obik-identify. Scored per stage:

- excitation: each joint's peak-to-peak motion against a quarter of its range (60 degrees
  unlimited), and the warnings the excitation gave;
- tracking: tracks per moving body per frame, purity, drift (obik_vision.tracking.evaluate);
- identification: bodies, joint types and structure right (obik_vision.evaluate), and each
  joint's RMSE against the bound of the tracks' own noise: the Cramer-Rao bound of the
  mechanism's box-corner keypoints at the noise sigma the identification found in the tracks,
  relative to the reference frame as in tools/bench_identify.py;
- time per frame of each stage (one core per case; recording's includes the excitation's
  calibration, simulated runs without rendering).

The table has a row per mechanism; the summary gives the aggregate figures and those of the
subset whose every link is at least 12 px wide in the image (the issue's target: right in 90%).
The cases run through a concurrent.futures.Executor: a process pool of --workers by default;
run_all(..., executor=client) takes any other (a dask.distributed Client's
``get_executor()``). Writes runs/bench/general.json (with the provenance of tools/bench_meta.py).
"""

from __future__ import annotations

import argparse
import json
import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # one core a case: set before numpy loads its BLAS
import logging
import pathlib
import tempfile
import time
from concurrent.futures import Executor, ProcessPoolExecutor

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[1]
MIN_LINK_PX = 12.0  # the target subset: every link at least this wide in the image


class _Collect(logging.Handler):
    """Keeps the messages of the warnings logged while a stage runs."""

    def __init__(self) -> None:
        super().__init__(logging.WARNING)
        self.messages: list[str] = []

    def emit(self, record: logging.LogRecord) -> None:
        self.messages.append(record.getMessage())


def run_case(seed: int, n_frames: int, scale: float = 1.0) -> dict:
    """Record, track and identify the random mechanism of ``seed``; one dict of figures."""
    import cv2

    from obik_vision.cli.identify import IdentifyOptions, identify_to_folder
    from obik_vision.cli.record import RecordOptions, record_scene
    from obik_vision.cli.track import TrackOptions, track_to_file
    from obik_vision.evaluate import cramer_rao_std, evaluate_identification
    from obik_vision.io.frames import FramesFolder
    from obik_vision.sim.excitation import wanted_swing
    from obik_vision.sim.random_mechanism import D435_MODEL, generate
    from obik_vision.sim.scene import load_scene
    from obik_vision.tracking.evaluate import evaluate_tracks, majority_body, track_bodies

    cv2.setNumThreads(1)
    mech = generate(seed)
    width, height = (max(16, int(round(scale * v))) for v in (mech.width, mech.height))
    link_px = mech.link_widths_px * height / mech.height  # fovy is vertical: pixels scale with the height
    out = {
        "seed": seed,
        "frames": n_frames,
        "size": [width, height],
        "kind": mech.kind,
        "joint_types": list(mech.joint_types),
        "actuator": mech.actuator,
        "gravity": mech.gravity,
        "shadows": mech.shadows,
        "depth_noise": mech.depth_noise,
        "effects": mech.effects.as_text(),
        "textures": [link.texture for link in mech.links],
        "fill": mech.fill,
        "min_link_px": float(link_px.min()),
    }
    depth_noise = str(D435_MODEL) if mech.depth_noise else None
    collect = _Collect()
    logging.getLogger("obik_vision").addHandler(collect)
    try:
        with tempfile.TemporaryDirectory() as tmp:
            tmp = pathlib.Path(tmp)
            xml = tmp / f"mechanism{seed}.xml"
            xml.write_text(mech.xml)
            t0 = time.perf_counter()
            rec = record_scene(
                RecordOptions(
                    out=str(tmp / "frames"),
                    model=str(xml),
                    frames=n_frames,
                    width=width,
                    height=height,
                    segmentation=True,
                    depth_noise=depth_noise,
                    seed=seed,
                    noise_seed=seed,
                )
            )
            out["record_ms_per_frame"] = 1000 * (time.perf_counter() - t0) / n_frames
            gt = rec.groundtruth
            scene = load_scene(model_file=xml)
            swing = np.ptp(gt.joint_values, axis=0)
            wanted = np.array([wanted_swing(j) for j in scene.joints])
            out["swing_over_wanted"] = (swing / wanted).tolist()
            out["excitation_ok"] = bool((swing >= wanted).all())
            out["excitation_warnings"] = [m for m in collect.messages if m.startswith("excitation:")]
            t0 = time.perf_counter()
            tracks = track_to_file(
                TrackOptions(source=str(tmp / "frames"), out=str(tmp / "tracks.npz"), depth_noise=depth_noise)
            )
            out["track_ms_per_frame"] = 1000 * (time.perf_counter() - t0) / n_frames
            frames = FramesFolder(tmp / "frames")
            seg = np.stack([frames.read_segmentation(k) for k in range(len(frames))])
            score = evaluate_tracks(tracks, seg, gt)
            body = track_bodies(tracks, seg)
            out.update(
                tracks=score.n_tracks,
                purity=score.purity,
                moving_drift_mm=1000 * score.moving_drift_m,
                tracks_per_moving_body={
                    gt.body_names[b]: float((body == b).sum(axis=0).mean()) for b in score.moving_bodies
                },
                covered={gt.body_names[b]: float(score.covered_fraction[b]) for b in score.moving_bodies},
            )
            t0 = time.perf_counter()
            try:
                ident = identify_to_folder(
                    IdentifyOptions(tracks=str(tmp / "tracks.npz"), out=str(tmp / "identify"), report=False)
                )
            except Exception as exc:  # a failure is a result here
                out.update(error=f"identify: {exc}", bodies_ok=False, structure_ok=False)
                return out
            out["identify_ms_per_frame"] = 1000 * (time.perf_counter() - t0) / n_frames
            true_body = majority_body(body)
            s = evaluate_identification(ident, gt, scene, true_body, tracks.visible.sum(axis=1) >= 2)
            crb = ident.sigma_m * cramer_rao_std(scene, gt, 1.0)
            ref = ident.poses.reference_frame
            bound = np.sqrt(np.nanmean(crb**2 + crb[ref] ** 2, axis=0))
            out.update(
                bodies_ok=s.bodies_ok,
                structure_ok=s.structure_ok,
                ari=s.ari,
                n_bodies=s.n_bodies,
                n_bodies_true=s.n_bodies_true,
                rmse=s.joint_rmse.tolist(),
                bound=bound.tolist(),
                sigma_mm=1000 * ident.sigma_m,
                notes=list(ident.notes),
                complete=ident.structure.complete,
                incomplete=list(ident.structure.incomplete),
            )
    except Exception as exc:  # a stage that fails is a result here, not a crash of the benchmark
        out.update(error=f"{type(exc).__name__}: {exc}", bodies_ok=False, structure_ok=False)
    finally:
        logging.getLogger("obik_vision").removeHandler(collect)
    return out


def run_all(
    seeds: list[int], n_frames: int, scale: float = 1.0, executor: Executor | None = None, workers: int = 1
) -> list[dict]:
    """Every case of ``seeds`` through ``executor`` (any concurrent.futures.Executor; default a
    process pool of ``workers``), in seed order."""
    if executor is not None:
        return list(executor.map(run_case, seeds, [n_frames] * len(seeds), [scale] * len(seeds)))
    with ProcessPoolExecutor(workers) as ex:
        return run_all(seeds, n_frames, scale, ex)


def right(r: dict) -> bool:
    """Bodies, joint types and structure all right."""
    return bool(r.get("bodies_ok") and r.get("structure_ok"))


def silently_wrong(r: dict) -> bool:
    """Not right, yet given out as a whole chain or tree (``Structure.complete``): the worst
    outcome, a model a user would take for the mechanism."""
    return not right(r) and bool(r.get("complete"))


def _ratio(r: dict) -> list[float]:
    return [a / b if b and b > 0 else float("nan") for a, b in zip(r.get("rmse", []), r.get("bound", []))]


def summary(rows: list[dict]) -> dict:
    """Aggregate figures of ``rows``, and of those whose every link is >= MIN_LINK_PX wide."""

    def figures(sel: list[dict]) -> dict:
        if not sel:
            return {"cases": 0}
        ok = [r for r in sel if right(r)]
        ratios = [v for r in ok for v in _ratio(r) if np.isfinite(v)]
        per_body = [v for r in sel for v in r.get("tracks_per_moving_body", {}).values()]
        med = lambda key: float(np.nanmedian([r[key] for r in sel if key in r])) if any(key in r for r in sel) else None  # noqa: E731
        return {
            "cases": len(sel),
            "excitation_ok": sum(bool(r.get("excitation_ok")) for r in sel),
            "right": len(ok),
            "silently_wrong": sum(silently_wrong(r) for r in sel),
            "right_fraction": len(ok) / len(sel),
            "errors": sum("error" in r for r in sel),
            "median_tracks_per_moving_body": float(np.median(per_body)) if per_body else None,
            "median_purity": med("purity"),
            "median_moving_drift_mm": med("moving_drift_mm"),
            "median_rmse_over_bound": float(np.median(ratios)) if ratios else None,
            "record_ms_per_frame": med("record_ms_per_frame"),
            "track_ms_per_frame": med("track_ms_per_frame"),
            "identify_ms_per_frame": med("identify_ms_per_frame"),
        }

    return {
        "all": figures(rows),
        f"links_ge_{MIN_LINK_PX:g}px": figures([r for r in rows if r["min_link_px"] >= MIN_LINK_PX]),
    }


def _line(r: dict) -> str:
    types = "".join(t[0] for t in r["joint_types"])
    moved = min(r.get("swing_over_wanted", [float("nan")]))
    per_body = r.get("tracks_per_moving_body", {})
    tpb = min(per_body.values()) if per_body else float("nan")
    ratio = _ratio(r)
    verdict = (
        "right"
        if right(r)
        else ("ERROR " + r["error"][:60] if "error" in r else "WRONG, given as whole" if silently_wrong(r) else "wrong")
    )
    bodies = f"{r.get('n_bodies', '-')}/{r.get('n_bodies_true', '-')}"
    return (
        f"{r['seed']:4d} | {r['kind']:5s} {types:4s} | {r['size'][0]}x{r['size'][1]} | {r['min_link_px']:5.1f} px | "
        f"{moved:4.2f} | {tpb:5.1f} | {100 * r.get('purity', np.nan):5.1f}% | "
        f"{r.get('moving_drift_mm', np.nan):5.2f} | "
        f"{bodies:5s} | {max(ratio) if ratio else np.nan:6.2f} | "
        f"{r.get('track_ms_per_frame', np.nan):5.0f} | {verdict}"
    )


def print_report(rows: list[dict], agg: dict) -> None:
    print(
        "seed | mechanism  | size     | thinnest | moved | tracks/body | purity | drift mm | bodies | "
        "RMSE/bound | track ms/f | result"
    )
    for r in rows:
        print(_line(r))
    for name, a in agg.items():
        if not a["cases"]:
            print(f"\n{name}: no case")
            continue
        print(
            f"\n{name}: {a['cases']} mechanisms; excitation moved every joint enough in {a['excitation_ok']}; "
            f"bodies, types and structure right in {a['right']} ({100 * a['right_fraction']:.0f}%); "
            f"stage errors {a['errors']}"
        )
        print(
            f"   median tracks per moving body per frame {a['median_tracks_per_moving_body']}, purity "
            f"{a['median_purity']}, moving drift {a['median_moving_drift_mm']} mm; joint RMSE over the bound of "
            f"the tracks' noise (median over right joints) {a['median_rmse_over_bound']}; ms per frame: record "
            f"{a['record_ms_per_frame']}, track {a['track_ms_per_frame']}, identify {a['identify_ms_per_frame']}"
        )


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--seeds", type=int, default=50, help="number of mechanisms (default 50)")
    p.add_argument("--first-seed", type=int, default=0, help="the first seed (default 0)")
    p.add_argument("--frames", type=int, default=100, help="frames per recording (default 100)")
    p.add_argument("--scale", type=float, default=1.0, help="image size over each mechanism's own (default 1)")
    p.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    args = p.parse_args()
    t0 = time.time()
    seeds = list(range(args.first_seed, args.first_seed + args.seeds))
    rows = run_all(seeds, args.frames, args.scale, workers=args.workers)
    agg = summary(rows)
    print_report(rows, agg)
    from bench_meta import provenance  # (tools/ is on the path of a script run from it)

    results = {"cases": rows, "summary": agg, "meta": provenance(time.time() - t0)}
    out = ROOT / "runs" / "bench"
    out.mkdir(parents=True, exist_ok=True)
    (out / "general.json").write_text(json.dumps(results, indent=1))
    print(f"\n(benchmark took {time.time() - t0:.0f} s)")


if __name__ == "__main__":
    main()
