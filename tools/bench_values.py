"""Benchmark of the joint-value refinement's solver: scipy's least_squares against our former
Levenberg-Marquardt.

    .venv/bin/python tools/bench_values.py                 # every case (a few minutes on 2 cores)
    .venv/bin/python tools/bench_values.py --no-images     # keypoint-track cases only

Each case is the refinement problem identification builds (``identify.values._Model``, taken
from the last ``refine`` call of ``identify``), solved from the same start by:

- ``lm``: the sparse Levenberg-Marquardt on the normal equations with a Schur complement that
  ``refine`` ran until it took scipy's solver (kept here, below, as the reference);
- ``scipy``: ``least_squares(method="trf", x_scale="jac")`` with our sparse analytic Jacobian
  (``tr_solver="lsmr"``), as ``refine`` runs it;
- ``scipy-fd``: the same with ``jac_sparsity`` (finite differences grouped by the Jacobian's
  sparsity pattern) in place of our Jacobian.

Both scipy runs scale the unknowns by the Jacobian's columns (``x_scale="jac"``): unscaled, its
iterative trust-region steps took 1.5 to 45 times the Levenberg-Marquardt's on these cases and
stopped at higher costs; ``tr_solver="exact"`` (a dense SVD a step) took 100 times.

Cases: simulated ground-truth keypoint tracks (1 mm noise) of every scene in data/,
bench_identify's speed case (a synthetic 4-body chain, 1000 keypoints, 1000 frames), and one
image-track model (paper-2r rendered at 640x480, tracked with the default tracker, noise
estimated). Printed per case and solver: time (best of ``--repeats``), its ratio to ``lm``'s,
the cost (sum of squared normalised residuals) less ``lm``'s, and the largest joint-value
difference from ``lm``'s (degrees for revolute joints, wrapped to a half turn; mm for
prismatic), and whether the solver converged within ``values.max_nfev``. Writes
runs/bench/values.json.
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import tempfile
import time

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[1]
SCENES = (("paper-2r", 100), ("3r", 150), ("rp", 150), ("gantry", 150), ("tree", 150))


def keypoint_tracks(scene_name: str, n_frames: int, seed: int = 0):
    """Ground-truth tracks of a simulated run with 1 mm Gaussian noise, and that sigma."""
    from bench_identify import _simulate  # (tools/ is on the path of a script run from it)

    from obik_vision.sim.groundtruth import groundtruth_tracks

    _, gt, intrinsics = _simulate(scene_name, seed, n_frames)
    return groundtruth_tracks(gt, intrinsics, 0.001, np.random.default_rng(seed)), 0.001


def image_tracks(scene_name: str = "paper-2r", n_frames: int = 100, seed: int = 0):
    """Tracks from rendered images (the default tracker); sigma None: identification estimates it."""
    from obik_vision.io.frames import FramesFolder
    from obik_vision.io.recorder import record_simulation
    from obik_vision.sim.excitation import make_policy
    from obik_vision.sim.scene import load_scene
    from obik_vision.sim.simulator import SimulatedSource, Simulator
    from obik_vision.tracking.tracker import track_source

    scene = load_scene(scene_name)
    sim = Simulator(scene, 640, 480)
    policy = make_policy(scene.default_excitation, sim, n_frames, np.random.default_rng(seed))
    with tempfile.TemporaryDirectory() as tmp:
        folder = pathlib.Path(tmp) / "frames"
        record_simulation(SimulatedSource(sim, policy, n_frames), folder, {"kind": "mujoco"})
        sim.close()
        frames = FramesFolder(folder)
        return track_source(frames, frames.intrinsics), None


def chain_tracks():
    """bench_identify's speed case: a synthetic 4-body chain, 1000 keypoints, 1000 frames, 20%
    missing, 1 mm noise."""
    from obik_vision.sim.synthetic import SyntheticJoint, synthetic_world

    joints = (
        SyntheticJoint(0, "revolute", np.array([0.0, 1.0, 0.0]), np.array([0.0, 0.0, 1.5])),
        SyntheticJoint(1, "revolute", np.array([0.0, 1.0, 0.0]), np.array([0.3, 0.0, 1.5])),
        SyntheticJoint(2, "prismatic", np.array([1.0, 0.0, 0.0]), np.zeros(3)),
    )
    world = synthetic_world(joints, 250, 1000, np.random.default_rng(0), sigma_m=0.001, missing=0.2)
    return world.tracks, 0.001


def refinement_problem(tracks, sigma):
    """The arguments of the last ``refine`` call ``identify`` makes (its chosen structure)."""
    import obik_vision.identify.pipeline as pipeline

    calls = []
    original = pipeline.refine

    def recording(*args, **kwargs):
        calls.append((args, kwargs))
        return original(*args, **kwargs)

    pipeline.refine = recording
    try:
        pipeline.identify(tracks, sigma)
    finally:
        pipeline.refine = original
    if not calls:
        raise RuntimeError("identification found no joint to refine")
    return calls[-1]


def _joint_values(model, x) -> tuple[np.ndarray, np.ndarray]:
    """Joint values at ``x`` over each joint's frames, degrees (revolute) or mm (prismatic), and
    which are angles."""
    _, _, thetas, _ = model.unpack(x)
    values, angle = [], []
    for jt, th, frames in zip(model.joints, thetas, model.theta_frames):
        revolute = jt.type == "revolute"
        values.append((np.degrees(1.0) if revolute else 1000.0) * th[frames])
        angle.append(np.full(len(frames), revolute))
    return np.concatenate(values), np.concatenate(angle)


def _value_diff(a: tuple[np.ndarray, np.ndarray], b: tuple[np.ndarray, np.ndarray]) -> float:
    d = a[0] - b[0]
    d = np.where(a[1], (d + 180.0) % 360.0 - 180.0, d)  # an angle a turn away is the same angle
    return float(np.max(np.abs(d), initial=0.0))


def schur_solve(model, A, b: np.ndarray) -> np.ndarray:
    """Solve A x = b by eliminating the joint values, whose blocks are per frame (J x J).

    Joint values of different frames never share an observation, so A restricted to them is
    block diagonal: invert it frame by frame, solve the small dense system that remains for the
    geometry and the points, then back-substitute.
    """
    from scipy.sparse import csr_matrix

    th = np.arange(model.geom_off[-1], model.pts_off)
    g = np.setdiff1d(np.arange(A.shape[0]), th)
    theta_frame = np.concatenate(model.theta_frames).astype(int)
    theta_joint = np.concatenate([np.full(len(f), j) for j, f in enumerate(model.theta_frames)]).astype(int)
    A = A.tocsr()
    Att = A[th][:, th].tocoo()
    n_j, n_f = len(model.joints), model.n_frames
    B = np.zeros((n_f, n_j, n_j))  # identity padding for absent (joint, frame) pairs
    present = np.zeros((n_f, n_j), bool)
    present[theta_frame, theta_joint] = True
    B[:, np.arange(n_j), np.arange(n_j)] = np.where(present, 0.0, 1.0)
    np.add.at(B, (theta_frame[Att.row], theta_joint[Att.row], theta_joint[Att.col]), Att.data)
    Binv = np.linalg.inv(B)
    # the inverse as a sparse matrix over the theta columns
    f, jr, jc = np.nonzero(present[:, :, None] & present[:, None, :])
    pos = np.full((n_f, n_j), -1)
    pos[theta_frame, theta_joint] = np.arange(len(th))
    Tinv = csr_matrix((Binv[f, jr, jc], (pos[f, jr], pos[f, jc])), shape=(len(th), len(th)))
    Agt = A[g][:, th]
    Agg = A[g][:, g].toarray()
    AgtTinv = Agt @ Tinv
    S = Agg - (AgtTinv @ Agt.T).toarray()
    xg = np.linalg.solve(S, b[g] - AgtTinv @ b[th])
    out = np.empty_like(b)
    out[g], out[th] = xg, Tinv @ (b[th] - Agt.T @ xg)
    return out


def levenberg_marquardt(fun, jac, x0: np.ndarray, solve, max_iter: int, rtol: float = 1e-7):
    """Sparse Levenberg-Marquardt on the normal equations (J^T J + lambda diag(J^T J)), each
    damped system solved by ``solve(A, b)``: (x, converged)."""
    from scipy.sparse import diags

    x = np.asarray(x0, float).copy()
    r = fun(x)
    cost = float(r @ r)
    lam = 1e-3
    for _ in range(max_iter):
        J = jac(x)
        A = (J.T @ J).tocsr()
        g = J.T @ r
        diag = A.diagonal()
        diag = np.where(diag > 0, diag, 1.0)
        while True:
            step = solve(A + diags(lam * diag), -g)
            r_new = fun(x + step)
            cost_new = float(r_new @ r_new)
            if np.isfinite(cost_new) and cost_new <= cost:
                break
            lam *= 10.0
            if lam > 1e12:
                return x, True
        gain = (cost - cost_new) / max(cost, 1e-300)
        x, r, cost = x + step, r_new, cost_new
        lam = max(lam / 10.0, 1e-12)
        if gain < rtol or np.linalg.norm(step) < rtol * (1 + np.linalg.norm(x)):
            return x, True
    return x, False


def _best_time(run, repeats: int):
    best, out = np.inf, None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = run()
        best = min(best, time.perf_counter() - t0)
    return best, out


def solve_all(args, kwargs, repeats: int) -> dict:
    """Each solver's time, cost and joint values on one refinement problem."""
    from scipy.optimize import least_squares

    from obik_vision.identify.settings import DEFAULT_SETTINGS
    from obik_vision.identify.values import _Model

    structure, clustering, poses, positions, visible, sigma_m, values0, _times = args[:8]
    settings = kwargs.get("settings", args[8] if len(args) > 8 else DEFAULT_SETTINGS)
    model = _Model(structure, clustering, poses, positions, visible, values0, settings, sigma_m)
    sigma = max(sigma_m, settings.rigidity.sigma_floor_m)
    n_max = settings.values.max_nfev

    def fun(x):
        return model.residuals(x, sigma)

    def jac(x):
        return model.jacobian(x, sigma)

    def scipy_fit(**how):
        fit = least_squares(fun, model.x0, method="trf", x_scale="jac", max_nfev=n_max, **how)
        return fit.x, bool(fit.success)

    pattern = jac(model.x0) != 0
    solvers = {
        "lm": lambda: levenberg_marquardt(fun, jac, model.x0, lambda A, b: schur_solve(model, A, b), n_max),
        "scipy": lambda: scipy_fit(jac=jac, tr_solver="lsmr"),
        "scipy-fd": lambda: scipy_fit(jac_sparsity=pattern),
    }
    out = {"unknowns": int(model.x0.size), "residuals": int(3 * len(model.obs)), "joints": len(model.joints)}
    values = {}
    for name, run in solvers.items():
        seconds, (x, converged) = _best_time(run, repeats)
        r = fun(x)
        out[name] = {"s": seconds, "cost": float(r @ r), "converged": converged}
        values[name] = _joint_values(model, x)
    for name in solvers:
        s = out[name]
        s["ratio"] = s["s"] / out["lm"]["s"]
        s["cost_minus_lm"] = s["cost"] - out["lm"]["cost"]
        s["max_value_diff"] = _value_diff(values[name], values["lm"])
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--no-images", action="store_true", help="skip the image-track case (its tracking takes a minute)")
    p.add_argument("--repeats", type=int, default=2, help="runs of each solver; the best time is kept (default 2)")
    p.add_argument("--case", help="only the cases whose name contains this (e.g. chain, image, 3r)")
    a = p.parse_args()
    cases = [(f"{name} keypoints", lambda n=name, f=frames: keypoint_tracks(n, f)) for name, frames in SCENES]
    cases.append(("chain N=1000 T=1000", chain_tracks))
    if not a.no_images:
        cases.append(("paper-2r image tracks", image_tracks))
    cases = [(label, make) for label, make in cases if a.case is None or a.case in label]
    print(
        "case                   | unknowns | solver   | time s | ratio | cost - lm   | max joint diff (deg/mm) "
        "| converged"
    )
    results = {}
    for label, make in cases:
        tracks, sigma = make()
        r = solve_all(*refinement_problem(tracks, sigma), a.repeats)
        results[label] = r
        for name in ("lm", "scipy", "scipy-fd"):
            s = r[name]
            print(
                f"{label:22s} | {r['unknowns']:8d} | {name:8s} | {s['s']:6.3f} | {s['ratio']:5.2f} | "
                f"{s['cost_minus_lm']:+11.3g} | {s['max_value_diff']:23.2g} | {s['converged']}"
            )
    out = ROOT / "runs" / "bench"
    out.mkdir(parents=True, exist_ok=True)
    (out / "values.json").write_text(json.dumps(results, indent=1))


if __name__ == "__main__":
    os.environ.setdefault("MUJOCO_GL", "egl")
    main()
