"""Benchmark of identification on data it was not tuned on: wrong observations, misstated noise.

    .venv/bin/python tools/bench_robust.py                    # both sections, 1 seed per scene
    .venv/bin/python tools/bench_robust.py --seeds 3 --only outliers

Keypoint (ground-truth) tracks of data/'s paper-2r, 3r, rp, gantry and tree, 1 mm noise per
axis, as tools/bench_identify.py makes them (the same trajectories: paper-2r 100 frames of its
constant torques, the others 150 of multisine, excitation seed = seed).

- ``outliers``: a fraction (0, 5, 20, 35%) of the seen observations replaced by points drawn
  uniformly in the scene's bounding box (the box of every seen keypoint over the recording), the
  way wrong descriptor matches land; identified with the true noise given.
- ``noise``: clean tracks, identified with ``--noise-mm`` at 0.5, 1, 2 and 5 times the true
  noise, and with none given (estimated): the joint types must be the same every time.

Per case: bodies, types and structure right (obik_vision.evaluate), whether identification said
it could not decide (an InputError, a partial structure, or parents it left open), a "wrong"
verdict (decided, but not right), and each joint's RMSE over the clean Cramer-Rao bound
(bench_identify's bound: the joint value relative to the reference frame). Writes
runs/bench/robust.json.
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import time
from concurrent.futures import ProcessPoolExecutor

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[1]
SCENES = ("paper-2r", "3r", "rp", "gantry", "tree")
FRACTIONS = (0.0, 0.05, 0.20, 0.35)
NOISE_FACTORS = (0.5, 1.0, 2.0, 5.0, None)  # None: not given (estimated from the data)
SIGMA_M = 0.001


def _frames(scene_name: str) -> int:
    return 100 if scene_name == "paper-2r" else 150


def _undecided(ident) -> str:
    """Why identification left the model open ('' when it decided everything)."""
    s = ident.structure
    if s.unidentified:
        return f"bodies {list(s.unidentified)} unidentified"
    if any(j.alternatives for j in s.joints):
        return "parents left open"
    undecided = getattr(s, "undecided", ())
    if undecided:
        return "relations undecided"
    return ""


def _score(ident, gt, scene, crb1) -> dict:
    from obik_vision.evaluate import evaluate_identification

    score = evaluate_identification(ident, gt, scene)
    ref = ident.poses.reference_frame
    crb = SIGMA_M * crb1  # the clean bound, at the true noise
    bound = np.sqrt(np.nanmean(crb**2 + crb[ref] ** 2, axis=0))
    right = bool(score.bodies_ok and score.structure_ok)
    undecided = _undecided(ident)
    return {
        "n_bodies": score.n_bodies,
        "n_bodies_true": score.n_bodies_true,
        "ari": score.ari,
        "bodies_ok": bool(score.bodies_ok),
        "structure_ok": bool(score.structure_ok),
        "right": right,
        "undecided": undecided,
        "wrong": not right and not undecided,
        "types": [j.type for j in ident.structure.joints],
        "kind": ident.structure.kind,
        "ratio": (score.joint_rmse / bound).tolist(),
        "sigma_used_mm": 1000 * ident.sigma_m,
    }


def run_scene(scene_name: str, seed: int, fractions, factors) -> list[dict]:
    """Every case of one scene and seed (one simulation)."""
    from dataclasses import replace

    from bench_identify import _simulate  # (tools/ is on the path of a script run from it)

    from obik_vision.errors import InputError
    from obik_vision.evaluate import cramer_rao_std, with_uniform_outliers
    from obik_vision.identify.pipeline import identify
    from obik_vision.sim.groundtruth import groundtruth_tracks

    scene, gt, intr = _simulate(scene_name, seed, _frames(scene_name))
    crb1 = cramer_rao_std(scene, gt, 1.0)
    clean = groundtruth_tracks(gt, intr, SIGMA_M, np.random.default_rng(seed))
    cases = [("outliers", f, 1.0) for f in fractions] + [("noise", 0.0, k) for k in factors]
    out = []
    for section, fraction, factor in cases:
        tracks = clean
        if fraction > 0:
            rng = np.random.default_rng(1000 + seed)
            p, _ = with_uniform_outliers(clean.positions, fraction, rng)
            tracks = replace(clean, positions=p, pixels=intr.project(p).astype(np.float32))
        row = {"section": section, "scene": scene_name, "seed": seed, "fraction": fraction, "factor": factor}
        t0 = time.perf_counter()
        try:
            ident = identify(tracks, None if factor is None else factor * SIGMA_M)
        except InputError as exc:  # identification saying it cannot decide, in one line
            row.update(right=False, undecided=f"error: {exc}", wrong=False, types=[], ratio=[])
        else:
            row.update(_score(ident, gt, scene, crb1))
        row["seconds"] = time.perf_counter() - t0
        out.append(row)
        print(_line(row), flush=True)
    return out


def _verdict(row: dict) -> str:
    if row["right"]:
        return "right"
    return "WRONG" if row["wrong"] else "cannot decide"


def _line(row: dict) -> str:
    case = f"{100 * row['fraction']:4.0f}% wrong" if row["section"] == "outliers" else _factor_words(row["factor"])
    ratio = ", ".join(f"{r:.2f}" for r in row["ratio"]) if row["ratio"] else "-"
    why = f" ({row['undecided']})" if row["undecided"] else ""
    return (
        f"{row['scene']:8s} seed {row['seed']} {case:16s}: {_verdict(row):13s} types {row['types']} "
        f"RMSE/bound {ratio}   [{row['seconds']:.1f} s]{why}"
    )


def _factor_words(factor) -> str:
    return "noise estimated" if factor is None else f"noise given {factor:g}x"


def _summary(rows: list[dict]) -> dict:
    """Per section and case: how many right, undecided, wrong; worst RMSE ratio of the right ones."""
    out = {}
    for section, key, values in (("outliers", "fraction", FRACTIONS), ("noise", "factor", NOISE_FACTORS)):
        sel = [r for r in rows if r["section"] == section]
        if not sel:
            continue
        print(f"\n## {section}: right / cannot decide / WRONG, worst RMSE over the clean bound (right ones)")
        table = {}
        for v in values:
            case = [r for r in sel if r[key] == v]
            if not case:
                continue
            right = [r for r in case if r["right"]]
            ratios = [x for r in right for x in r["ratio"] if np.isfinite(x)]
            entry = {
                "n": len(case),
                "right": len(right),
                "undecided": sum(bool(r["undecided"]) for r in case),
                "wrong": sum(r["wrong"] for r in case),
                "worst_ratio": float(max(ratios)) if ratios else None,
            }
            label = f"{100 * v:.0f}% wrong" if section == "outliers" else _factor_words(v)
            worst = f"{entry['worst_ratio']:.2f}" if ratios else "-"
            print(
                f"{label:16s}: right {entry['right']}/{entry['n']}, cannot decide {entry['undecided']}, "
                f"WRONG {entry['wrong']}; worst ratio {worst}"
            )
            table[str(v)] = entry
        if section == "noise":
            same = _types_same(sel)
            print(f"type decision the same for every noise given (0.5x-5x): {same[0]}/{same[1]} scene-seeds")
            table["types_same"] = {"same": same[0], "of": same[1]}
        out[section] = table
    return out


def _types_same(rows: list[dict]) -> tuple[int, int]:
    """Scene-seeds whose joint types (and verdict) are the same for every stated noise factor."""
    keys = {(r["scene"], r["seed"]) for r in rows}
    same = 0
    for k in keys:
        given = [r for r in rows if (r["scene"], r["seed"]) == k and r["factor"] is not None]
        decisions = {(tuple(r["types"]), r["right"]) for r in given}
        same += len(decisions) == 1
    return same, len(keys)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--seeds", type=int, default=1, help="seeds per scene (default 1)")
    p.add_argument("--scenes", nargs="+", default=list(SCENES), choices=SCENES)
    p.add_argument("--workers", type=int, default=1)
    p.add_argument("--only", choices=("outliers", "noise"))
    args = p.parse_args()
    fractions = FRACTIONS if args.only in (None, "outliers") else ()
    factors = NOISE_FACTORS if args.only in (None, "noise") else ()
    t0 = time.time()
    tasks = [(name, s, fractions, factors) for name in args.scenes for s in range(args.seeds)]
    if args.workers > 1:
        with ProcessPoolExecutor(max_workers=args.workers) as ex:
            rows = [r for f in [ex.submit(run_scene, *t) for t in tasks] for r in f.result()]
    else:
        rows = [r for t in tasks for r in run_scene(*t)]
    results = {"summary": _summary(rows), "cases": rows}
    from bench_meta import provenance

    results["meta"] = provenance(time.time() - t0)
    out = ROOT / "runs" / "bench"
    out.mkdir(parents=True, exist_ok=True)
    (out / f"robust{'-' + args.only if args.only else ''}.json").write_text(json.dumps(results, indent=1))
    print(f"\n(benchmark took {time.time() - t0:.0f} s)")


if __name__ == "__main__":
    os.environ.setdefault("MUJOCO_GL", "egl")
    main()
