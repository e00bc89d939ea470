"""Benchmark of identification: the paper's experiment, its Fig. 6 beaten, other mechanisms, speed.

    .venv/bin/python tools/bench_identify.py                 # everything (about 15 minutes on 2 cores)
    .venv/bin/python tools/bench_identify.py --seeds 20      # fewer seeds
    .venv/bin/python tools/bench_identify.py --only speed    # one section: paper, d435, fig6, mechanisms, speed

Ground truth is simulated at 640x480 (depth rendered for the keypoints' visibility, as the paper
did) and tracks get Gaussian noise per axis. Joint values are relative to the reference frame,
so their error includes the reference frame's own: the bound printed beside each RMSE is the
Cramer-Rao bound of that difference, RMS over frames of sqrt(CRB_k^2 + CRB_ref^2), with CRB_k
from the Fisher information of the visible keypoints (MuJoCo's mj_jac). ``offset-free`` is the
RMSE once each joint's constant offset is removed, against CRB_k alone. ``the true model's fit``
(other mechanisms) is each frame's least-squares joint values with the model known, on the same
noise: the estimator the bound describes, so the RMSE over it is the loss of not knowing the
model, free of the one reference frame's draw that the bound's ratio carries over a few seeds.
Writes runs/bench/identify.json and docs/figures/fig6_joint_rmse.png.
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[1]
NOISE_MM = (0.0, 0.5, 1.0, 2.0, 5.0, 10.0, 20.0)
MECHANISMS = ("3r", "rp", "gantry", "tree")


def _simulate(scene_name: str, excitation_seed: int, n_frames: int):
    from obik_vision.sim.excitation import make_policy
    from obik_vision.sim.groundtruth import simulate_groundtruth
    from obik_vision.sim.scene import load_scene
    from obik_vision.sim.simulator import Simulator

    scene = load_scene(scene_name)
    sim = Simulator(scene, 640, 480)
    policy = make_policy(scene.default_excitation, sim, n_frames, np.random.default_rng(excitation_seed))
    gt = simulate_groundtruth(sim, policy, n_frames)
    intr = sim.intrinsics
    sim.close()
    return scene, gt, intr


def run_cases(scene_name: str, excitation_seed: int, noise_seeds: list[int], noise_mm: list[float], n_frames: int):
    """Identify one simulated trajectory under several noise levels and seeds; one dict a case."""
    from obik_vision.evaluate import cramer_rao_std, evaluate_identification
    from obik_vision.identify.pipeline import identify
    from obik_vision.sim.groundtruth import groundtruth_tracks

    scene, gt, intr = _simulate(scene_name, excitation_seed, n_frames)
    crb1 = cramer_rao_std(scene, gt, 1.0)  # (T, J) at sigma = 1 m; the bound scales with sigma
    out = []
    for seed in noise_seeds:
        for mm in noise_mm:
            if mm == "d435":
                tracks, sigma = _depth_noise_tracks(gt, intr, np.random.default_rng(seed))
            else:
                sigma = mm / 1000.0
                tracks = groundtruth_tracks(gt, intr, sigma, np.random.default_rng(seed))
            t0 = time.perf_counter()
            try:
                ident = identify(tracks, sigma)
            except Exception as exc:  # a failure is a result here, not a crash of the benchmark
                out.append({"scene": scene_name, "seed": seed, "noise_mm": mm, "error": str(exc)})
                continue
            dt = time.perf_counter() - t0
            score = evaluate_identification(ident, gt, scene)
            ref = ident.poses.reference_frame
            crb = sigma * crb1
            bound_rel = np.sqrt(np.nanmean(crb**2 + crb[ref] ** 2, axis=0))
            offset_free = np.full(len(scene.joints), np.nan)
            # offset-free error: per joint, the error less its mean
            for t_idx in range(len(scene.joints)):
                offset_free[t_idx] = _offset_free_rmse(ident, gt, scene, t_idx)
            out.append(
                {
                    "scene": scene_name,
                    "seed": seed,
                    "noise_mm": mm,
                    "n_bodies": score.n_bodies,
                    "n_bodies_true": score.n_bodies_true,
                    "ari": score.ari,
                    "bodies_ok": score.bodies_ok,
                    "structure_ok": score.structure_ok,
                    "joint_types": [j.type for j in scene.joints],
                    "rmse": score.joint_rmse.tolist(),
                    "closed_form_rmse": score.closed_form_rmse.tolist(),
                    "bound": bound_rel.tolist(),
                    "offset_free_rmse": offset_free.tolist(),
                    "crb": np.sqrt(np.nanmean(crb**2, axis=0)).tolist(),
                    "oracle_rmse": _oracle_rmse(scene, gt, tracks, ref).tolist(),
                    "seconds": dt,
                }
            )
    return out


def _depth_noise_tracks(gt, intr, rng):
    """The keypoints as a RealSense D435 sees them (``calib/d435.json``): each moved along its
    camera ray by the depth error ``sigma_z = c z^2``; sigma for identification as
    ``obik-calibrate-noise`` reports it (RMS per axis at the median depth)."""
    from dataclasses import replace

    from obik_vision.io.model import read_depth_noise
    from obik_vision.resources import CALIB_DIR
    from obik_vision.sim.groundtruth import groundtruth_tracks

    c = read_depth_noise(CALIB_DIR / "d435.json").coefficient_per_m
    tracks = groundtruth_tracks(gt, intr, 0.0, rng)
    p = tracks.positions
    z = p[..., 2]
    scale = (z + rng.standard_normal(z.shape) * c * z**2) / z
    p = p * scale[..., None]
    sigma = float(c * np.nanmedian(z) ** 2 / np.sqrt(3))
    return replace(tracks, positions=p, pixels=intr.project(p).astype(np.float32)), sigma


def _oracle_rmse(scene, gt, tracks, ref: int) -> np.ndarray:
    """(J,) RMS over frames of the errors of the true model's own estimate on these tracks' noise:
    each frame's joint values fitted by least squares to its keypoints with the kinematics, the
    axes and the keypoints' places on their bodies known (to first order, (A^T A)^-1 A^T n with
    A the keypoints' Jacobians, MuJoCo's mj_jac, in the camera frame, and n their noise), relative
    to the reference frame. The bound is this estimator's expected error; on one run's noise it
    is the floor that run allows. Its reference frame's error is one draw per run, common to
    every frame, so over a few seeds the bound and the RMSE differ by that draw's luck, and the
    RMSE over this figure tells the estimator's own loss from it."""
    import mujoco

    from obik_vision.evaluate import keypoint_jacobians

    d = mujoco.MjData(scene.model)
    eps = np.full(gt.joint_values.shape, np.nan)
    for k in range(len(eps)):
        seen = np.flatnonzero(gt.keypoints_visible[:, k] & tracks.visible[:, k])
        if not len(seen):
            continue
        R_cam_from_world = gt.T_cam_from_body[k, 0, :3, :3]  # body 0 is MuJoCo's world
        A = np.einsum("ij,njk->nik", R_cam_from_world, keypoint_jacobians(scene, gt, k, seen, d)).reshape(
            -1, eps.shape[1]
        )
        cols = np.abs(A).sum(axis=0) > 0
        noise = (tracks.positions[seen, k] - gt.keypoints_cam[seen, k]).reshape(-1)
        eps[k, cols] = np.linalg.lstsq(A[:, cols], noise, rcond=None)[0]
    return np.sqrt(np.nanmean((eps - eps[ref]) ** 2, axis=0))  # (zero at the reference, as the RMSE's)


def _offset_free_rmse(ident, gt, scene, t_idx):
    from obik_vision.evaluate import true_joints

    truth = true_joints(scene)
    labels = ident.clustering.labels
    # the identified joint whose child holds most of the true child body's points
    child = truth[t_idx][1]
    best, best_n = None, 0
    for j, jt in enumerate(ident.structure.joints):
        n = int(((labels == jt.child - 1) & (gt.keypoint_body == child)).sum())
        if n > best_n:
            best, best_n = j, n
    if best is None:
        return np.nan
    jt = ident.structure.joints[best]
    ref = ident.poses.reference_frame
    sign = np.sign(jt.axis @ gt.joint_axes_cam[ref, t_idx]) or 1.0
    err = sign * ident.trajectory.values[:, best] - (gt.joint_values[:, t_idx] - gt.joint_values[ref, t_idx])
    if jt.type == "revolute":
        err = (err + np.pi) % (2 * np.pi) - np.pi
    err = err - np.nanmean(err)
    return float(np.sqrt(np.nanmean(err**2)))


def _unit(joint_type: str, value: float) -> str:
    return f"{np.degrees(value):.3f} deg" if joint_type == "revolute" else f"{1000 * value:.3f} mm"


def _parallel(tasks, workers):
    with ProcessPoolExecutor(max_workers=workers) as ex:
        futures = [ex.submit(run_cases, *t) for t in tasks]
        return [r for f in futures for r in f.result()]


def _chunks(seq, n):
    return [list(seq[i::n]) for i in range(n) if list(seq[i::n])]


def section_paper(seeds: int, workers: int) -> dict:
    """paper-2r, 100 frames at 30 Hz, 1 mm: clustering exact and structure right, over seeds."""
    rows = _parallel([("paper-2r", 0, c, [1.0], 100) for c in _chunks(range(seeds), workers)], workers)
    ok = [r for r in rows if "error" not in r]
    exact = sum(r["ari"] == 1.0 and r["bodies_ok"] for r in ok)
    struct = sum(r["structure_ok"] for r in ok)
    print(f"\n## paper-2r at 1 mm, {seeds} noise seeds (constant-torque excitation, 100 frames)")
    print(f"clustering exact (ARI 1.0, 3 bodies): {exact}/{seeds}   structure right: {struct}/{seeds}")
    return {"seeds": seeds, "clustering_exact": exact, "structure_right": struct, "failures": len(rows) - len(ok)}


def section_d435(seeds: int, workers: int) -> dict:
    """paper-2r with the keypoints' depth as a D435 measures it, beside 1 mm isotropic noise."""
    rows = _parallel([("paper-2r", 0, c, ["d435"], 100) for c in _chunks(range(seeds), workers)], workers)
    ok = [r for r in rows if "error" not in r]
    exact = sum(r["ari"] == 1.0 and r["bodies_ok"] for r in ok)
    right = [r for r in ok if r["structure_ok"] and r["bodies_ok"]]
    rm = np.sqrt(np.nanmean(np.square([r["rmse"] for r in right]), axis=0)) if right else [np.nan, np.nan]
    bound = np.sqrt(np.nanmean(np.square([r["bound"] for r in right]), axis=0)) if right else [np.nan, np.nan]
    print(f"\n## paper-2r, keypoint depth with the D435 noise model (calib/d435.json), {seeds} noise seeds")
    print(
        f"clustering exact: {exact}/{seeds}   bodies and structure right: {len(right)}/{seeds}   joint RMSE "
        + ", ".join(f"{np.degrees(v):.3f} deg (bound {np.degrees(b):.3f})" for v, b in zip(rm, bound))
    )
    return {
        "seeds": seeds,
        "clustering_exact": exact,
        "structure_right": len(right),
        "rmse": [float(v) for v in rm],
        "bound": [float(v) for v in bound],
        "failures": len(rows) - len(ok),
    }


def section_fig6(seeds: int, workers: int) -> dict:
    """Joint RMSE against noise, with the bound, closed form vs refined (the paper's Fig. 6)."""
    rows = _parallel([("paper-2r", 0, c, list(NOISE_MM), 100) for c in _chunks(range(seeds), workers)], workers)
    table = {}
    print(f"\n## Fig. 6: paper-2r joint RMSE over {seeds} seeds (relative to the reference frame)")
    print("noise  | joint | RMSE refined | bound | ratio | closed form | offset-free | CRB | ratio")
    for mm in NOISE_MM:
        sel = [r for r in rows if r["noise_mm"] == mm and "error" not in r and r["structure_ok"]]
        if not sel:
            continue
        entry = {}
        for j in range(2):
            rm = float(np.sqrt(np.mean([r["rmse"][j] ** 2 for r in sel])))
            bd = float(np.sqrt(np.mean([r["bound"][j] ** 2 for r in sel])))
            cf = float(np.sqrt(np.mean([r["closed_form_rmse"][j] ** 2 for r in sel])))
            of = float(np.sqrt(np.mean([r["offset_free_rmse"][j] ** 2 for r in sel])))
            cr = float(np.sqrt(np.mean([r["crb"][j] ** 2 for r in sel])))
            entry[f"joint{j}"] = {"rmse": rm, "bound": bd, "closed_form": cf, "offset_free": of, "crb": cr}
            ratio = rm / bd if bd > 0 else float("nan")
            ratio_of = of / cr if cr > 0 else float("nan")
            print(
                f"{mm:5.1f}mm | {j} | {np.degrees(rm):.4f} deg | {np.degrees(bd):.4f} | {ratio:.2f} | "
                f"{np.degrees(cf):.4f} | {np.degrees(of):.4f} | {np.degrees(cr):.4f} | {ratio_of:.2f}"
                f"   (structure right {len(sel)}/{seeds})"
            )
        table[mm] = entry
    _plot_fig6(table)
    return {str(k): v for k, v in table.items()}


def _plot_fig6(table: dict) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4), dpi=100)
    mm = np.array(sorted(table))
    for j, c in ((0, "tab:blue"), (1, "tab:orange")):
        ax.plot(
            mm, [np.degrees(table[m][f"joint{j}"]["rmse"]) for m in mm], "o-", color=c, label=f"joint {j + 1}, refined"
        )
        ax.plot(
            mm,
            [np.degrees(table[m][f"joint{j}"]["closed_form"]) for m in mm],
            "s--",
            color=c,
            alpha=0.6,
            label=f"joint {j + 1}, closed form (paper)",
        )
        ax.plot(
            mm, [np.degrees(table[m][f"joint{j}"]["bound"]) for m in mm], ":", color=c, label=f"joint {j + 1}, bound"
        )
    ax.set_xlabel("keypoint noise sigma per axis [mm]")
    ax.set_ylabel("joint RMSE [deg]")
    ax.set_title("paper-2r: joint RMSE vs. noise (Fig. 6)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    (ROOT / "docs" / "figures").mkdir(parents=True, exist_ok=True)
    fig.savefig(ROOT / "docs" / "figures" / "fig6_joint_rmse.png")
    plt.close(fig)


def section_mechanisms(seeds: int, workers: int) -> dict:
    """3r, rp, gantry, tree at 1 mm: bodies, assignment, types and topology; RMSE vs bound."""
    tasks = [(name, s, [s], [1.0], 150) for name in MECHANISMS for s in range(seeds)]
    rows = _parallel(tasks, workers)
    out = {}
    print(f"\n## other mechanisms at 1 mm, {seeds} seeds each (multisine excitation, 150 frames)")
    for name in MECHANISMS:
        sel = [r for r in rows if r["scene"] == name]
        ok = [r for r in sel if "error" not in r]
        good = [r for r in ok if r["structure_ok"] and r["ari"] == 1.0 and r["bodies_ok"]]
        types = ok[0]["joint_types"] if ok else []
        line = f"{name:7s}: all right {len(good)}/{seeds} (bodies {sum(r['bodies_ok'] for r in ok)}, ARI 1.0 "
        line += f"{sum(r['ari'] == 1.0 for r in ok)}, structure {sum(r['structure_ok'] for r in ok)})"
        print(line)
        joints = []
        for j, ty in enumerate(types):
            rm = float(np.sqrt(np.nanmean([r["rmse"][j] ** 2 for r in good]))) if good else float("nan")
            bd = float(np.sqrt(np.nanmean([r["bound"][j] ** 2 for r in good]))) if good else float("nan")
            of = float(np.sqrt(np.nanmean([r["offset_free_rmse"][j] ** 2 for r in good]))) if good else float("nan")
            cr = float(np.sqrt(np.nanmean([r["crb"][j] ** 2 for r in good]))) if good else float("nan")
            orc = float(np.sqrt(np.nanmean([r["oracle_rmse"][j] ** 2 for r in good]))) if good else float("nan")
            print(
                f"   joint {j} {ty:9s}: RMSE {_unit(ty, rm)}, bound {_unit(ty, bd)}, ratio {rm / bd:.2f}; "
                f"offset-free {_unit(ty, of)} vs CRB {_unit(ty, cr)}, ratio {of / cr:.2f}; "
                f"the true model's fit on the same noise {_unit(ty, orc)}, ratio {rm / orc:.2f}"
            )
            joints.append({"type": ty, "rmse": rm, "bound": bd, "offset_free": of, "crb": cr, "oracle": orc})
        out[name] = {"seeds": seeds, "all_right": len(good), "joints": joints}
    return out


_SPEED_CHILD = r"""
import json, resource, sys, time
import numpy as np
from obik_vision.io.tracks import read_tracks
from obik_vision.identify.pipeline import identify
from obik_vision.identify.rigidity import pair_stats
tracks = read_tracks(sys.argv[1])
P, V = tracks.positions, tracks.visible
t0 = time.perf_counter(); ident = identify(tracks, 0.001); t_identify = time.perf_counter() - t0
peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
t0 = time.perf_counter(); pair_stats(P, V); t_pairs = time.perf_counter() - t0
# the floor: one numpy pass computing all N^2 T pairwise distances (row by row, bounded memory)
t0 = time.perf_counter()
for i in range(len(P)):
    np.sqrt(((P[i][None] - P) ** 2).sum(axis=2))
t_floor = time.perf_counter() - t0
print(json.dumps({"identify_s": t_identify, "peak_mb": peak_mb, "pairs_s": t_pairs, "floor_s": t_floor,
                  "bodies": ident.clustering.n_bodies, "kind": ident.structure.kind,
                  "joints": [j.type for j in ident.structure.joints]}))
"""


def section_speed() -> dict:
    """N = 1000 keypoints, T = 1000 frames, 20% missing: time, peak memory, pairwise ratio."""
    from obik_vision.io.tracks import write_tracks
    from obik_vision.sim.synthetic import SyntheticJoint, synthetic_world

    joints = (
        SyntheticJoint(0, "revolute", np.array([0.0, 1.0, 0.0]), np.array([0.0, 0.0, 1.5])),
        SyntheticJoint(1, "revolute", np.array([0.0, 1.0, 0.0]), np.array([0.3, 0.0, 1.5])),
        SyntheticJoint(2, "prismatic", np.array([1.0, 0.0, 0.0]), np.zeros(3)),
    )
    world = synthetic_world(joints, 250, 1000, np.random.default_rng(0), sigma_m=0.001, missing=0.2)
    with tempfile.TemporaryDirectory() as tmp:
        path = pathlib.Path(tmp) / "tracks.npz"
        write_tracks(path, world.tracks)
        env = dict(os.environ)
        proc = subprocess.run([sys.executable, "-c", _SPEED_CHILD, str(path)], capture_output=True, text=True, env=env)
    if proc.returncode != 0:
        raise SystemExit(proc.stderr)
    res = json.loads(proc.stdout.strip().splitlines()[-1])
    res["ratio_pairs_to_floor"] = res["pairs_s"] / res["floor_s"]
    print("\n## speed: N=1000 keypoints, T=1000 frames, 20% missing (synthetic 4-body chain), 2 cores")
    print(
        f"identify: {res['identify_s']:.2f} s, peak memory {res['peak_mb']:.0f} MB, found {res['bodies']} bodies, "
        f"{res['kind']} {res['joints']}"
    )
    print(
        f"pairwise statistics {res['pairs_s']:.2f} s vs floor (one numpy pass over all N^2 T distances) "
        f"{res['floor_s']:.2f} s: ratio {res['ratio_pairs_to_floor']:.2f}"
    )
    return res


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--seeds", type=int, default=100, help="seeds for the paper sections (default 100)")
    p.add_argument("--mechanism-seeds", type=int, default=20, help="seeds per other mechanism (default 20)")
    p.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    p.add_argument("--only", choices=("paper", "d435", "fig6", "mechanisms", "speed"))
    args = p.parse_args()
    results = {}
    t0 = time.time()
    if args.only in (None, "paper"):
        results["paper"] = section_paper(args.seeds, args.workers)
    if args.only in (None, "d435"):
        results["d435"] = section_d435(args.seeds, args.workers)
    if args.only in (None, "fig6"):
        results["fig6"] = section_fig6(args.seeds, args.workers)
    if args.only in (None, "mechanisms"):
        results["mechanisms"] = section_mechanisms(args.mechanism_seeds, args.workers)
    if args.only in (None, "speed"):
        results["speed"] = section_speed()
    from bench_meta import provenance  # (tools/ is on the path of a script run from it)

    results["meta"] = provenance(time.time() - t0)
    out = ROOT / "runs" / "bench"
    out.mkdir(parents=True, exist_ok=True)
    (out / f"identify{'-' + args.only if args.only else ''}.json").write_text(json.dumps(results, indent=1))
    print(f"\n(benchmark took {time.time() - t0:.0f} s)")


if __name__ == "__main__":
    main()
