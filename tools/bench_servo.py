"""Benchmark of the run-time observer and the servo: the paper's Fig. 7 experiment, and latency.

    .venv/bin/python tools/bench_servo.py                # about 2 minutes

paper-2r is recorded under the paper's excitation (100 frames), identified from ground-truth
keypoints with 1 mm noise, then servoed from (pi/4, pi/4) to (-pi/4, -pi/4) for 15 s with the
paper's PD gains (Kp 1, Kd 1 and 0.5), the goal shown to the observer, at keypoint noise 0, 1, 5,
10 and 20 mm. Reported per joint: the final error and the largest over the last 2 s (settling),
the overshoot past the goal, the settling time to 1 degree. Latency: the observer's time per
frame on the same keypoints (one core). Writes runs/bench/servo.json and docs/figures/fig7_servo.png.
"""

from __future__ import annotations

import json
import pathlib
import time

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[1]
NOISE_MM = (0.0, 1.0, 5.0, 10.0, 20.0)


def identified_model() -> dict:
    from obik_vision.identify.pipeline import identify
    from obik_vision.io.model import model_dict
    from obik_vision.sim.excitation import make_policy
    from obik_vision.sim.groundtruth import groundtruth_tracks, simulate_groundtruth
    from obik_vision.sim.scene import load_scene
    from obik_vision.sim.simulator import Simulator

    scene = load_scene("paper-2r")
    sim = Simulator(scene, 640, 480)
    gt = simulate_groundtruth(sim, make_policy("paper", sim, 100, np.random.default_rng(0)), 100)
    tracks = groundtruth_tracks(gt, sim.intrinsics, 0.001, np.random.default_rng(0))
    sim.close()
    return model_dict(identify(tracks, 0.001), tracks)


def run(model: dict, noise_mm: float):
    from obik_vision.control.pid import PID
    from obik_vision.control.servo import keypoints_seen, probe, servo
    from obik_vision.observe.observer import Observer
    from obik_vision.sim.scene import load_scene
    from obik_vision.sim.simulator import Simulator

    scene = load_scene("paper-2r")
    sim = Simulator(scene, 320, 240)
    start, goal_q = np.array([np.pi / 4, np.pi / 4]), np.array([-np.pi / 4, -np.pi / 4])
    sim.reset(goal_q)
    goal = Observer(model).observe(keypoints_seen(sim, 0.0, np.random.default_rng(0)), 0.0).joint_values
    sim.reset(start)
    mapping = probe(sim, Observer(model), np.array([2.0, 2.0]))
    sim.reset(start)
    sigma = noise_mm / 1000.0
    obs = Observer(model, np.random.default_rng(1), sigma_m=max(sigma, 1e-3))
    res = servo(
        sim, obs, PID([1, 1], [0, 0], [1, 0.5], [np.inf, np.inf]), mapping, goal, 450, sigma, np.random.default_rng(2)
    )
    sim.close()
    # unlimited revolute joints: a full turn away is the same pose
    wrapped = (res.true_joints - goal_q + np.pi) % (2 * np.pi) - np.pi
    err = np.degrees(wrapped)
    over = np.degrees(np.maximum(0, -wrapped * np.sign(start - goal_q))).max(axis=0)
    out = {
        "final_deg": err[-1].tolist(),
        "last2s_max_deg": np.abs(err[-60:]).max(axis=0).tolist(),
        "overshoot_deg": over.tolist(),
        "mapping": mapping.actuator_of_joint.tolist(),
    }
    settle = []
    for j in range(2):
        bad = np.flatnonzero(np.abs(err[:, j]) >= 1.0)
        settle.append(
            float(res.times[bad[-1] + 1])
            if len(bad) and bad[-1] + 1 < len(res.times)
            else (float("inf") if len(bad) else 0.0)
        )
    out["settle_1deg_s"] = settle
    return out, res


def latency(model: dict) -> dict:
    from obik_vision.observe.observer import Observer
    from obik_vision.sim.excitation import make_policy
    from obik_vision.sim.groundtruth import simulate_groundtruth
    from obik_vision.sim.scene import load_scene
    from obik_vision.sim.simulator import Simulator

    scene = load_scene("paper-2r")
    sim = Simulator(scene, 320, 240)
    gt = simulate_groundtruth(sim, make_policy("paper", sim, 100, np.random.default_rng(0)), 100)
    sim.close()
    pts = np.where(gt.keypoints_visible[..., None], gt.keypoints_cam, np.nan)
    pts = pts + np.random.default_rng(0).normal(0, 0.001, pts.shape)
    obs = Observer(model)
    best = np.inf
    for _ in range(3):
        t0 = time.perf_counter()
        for k in range(pts.shape[1]):
            obs.observe(pts[:, k], k / 30)
        best = min(best, (time.perf_counter() - t0) / pts.shape[1])
    return {"ms_per_frame": 1000 * best, "keypoints": int(pts.shape[0])}


def main() -> None:
    t0 = time.time()
    model = identified_model()
    rows, trajectories = {}, {}
    print("## paper-2r PBVS from (pi/4, pi/4) to (-pi/4, -pi/4), PD Kp 1, Kd 1 / 0.5, 15 s")
    print("noise | final error (deg) | max |error| in the last 2 s | overshoot | settling to 1 deg (s)")
    for mm in NOISE_MM:
        r, res = run(model, mm)
        rows[str(mm)] = r
        trajectories[mm] = res
        print(
            f"{mm:4.0f} mm | {r['final_deg'][0]:+.2f} {r['final_deg'][1]:+.2f} | "
            f"{r['last2s_max_deg'][0]:.2f} {r['last2s_max_deg'][1]:.2f} | "
            f"{r['overshoot_deg'][0]:.2f} {r['overshoot_deg'][1]:.2f} | "
            f"{r['settle_1deg_s'][0]:.1f} {r['settle_1deg_s'][1]:.1f}"
        )
    lat = latency(model)
    print(f"\nobserver latency: {lat['ms_per_frame']:.2f} ms per frame with {lat['keypoints']} keypoints (one process)")
    _plot(trajectories)
    out = ROOT / "runs" / "bench"
    out.mkdir(parents=True, exist_ok=True)
    (out / "servo.json").write_text(json.dumps({"servo": rows, "latency": lat}, indent=1))
    print(f"\n(benchmark took {time.time() - t0:.0f} s)")


def _plot(trajectories) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 3.5), dpi=100, sharey=True)
    for mm, res in trajectories.items():
        for j, ax in enumerate(axes):
            ax.plot(res.times, np.degrees(res.true_joints[:, j]), label=f"{mm:g} mm")
    for j, ax in enumerate(axes):
        ax.axhline(-45, ls=":", color="grey")
        ax.set_title(f"joint {j + 1} (true), PBVS with OBIK")
        ax.set_xlabel("time [s]")
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("angle [deg]")
    axes[1].legend(title="keypoint noise", fontsize=7)
    fig.tight_layout()
    (ROOT / "docs" / "figures").mkdir(parents=True, exist_ok=True)
    fig.savefig(ROOT / "docs" / "figures" / "fig7_servo.png")
    plt.close(fig)


if __name__ == "__main__":
    main()
