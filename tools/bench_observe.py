"""Benchmark of obik-observe (virtual encoders): accuracy against the bound, coverage, latency.

    .venv/bin/python tools/bench_observe.py                      # paper-2r, 3r, random (about 8 minutes)
    .venv/bin/python tools/bench_observe.py --scenes paper-2r --frames 120

Per scene: a model identified from pixels (the scene's own excitation, seed 0, 640x480:
the paper's 100 frames for paper-2r, 150 of multisine otherwise, tracked by obik-track's tracker
and identified with the noise estimated), then a new recording (multisine, seed 7, 300 frames)
observed by :func:`obik_vision.observe.stream.observe_stream` on one core, frames already in
memory.

- Joint RMSE against the simulator (each model joint paired with the simulator joint its
  child's keypoints lie on, sign from the axes at the model's reference pose), next to the
  bound: per frame the Cramer-Rao bound of the joint values given the model's kinematics and
  the keypoints the front end found, with the tracks' own noise (the observer's RMS inlier
  residual per axis over the moving bodies); RMS over the frames. ``offset-free`` removes each
  joint's mean error (what identification's reference configuration contributes).
- Coverage: the share of frames where a joint has a value, among the frames where its bodies
  are visible (at least 3 of the simulator's keypoints of each moving body seen).
- Latency per frame (front end and observer, wall time on one core): median, 99th percentile
  (frames where a lost body is searched for again included) and the first frame (located with
  no history); the floor is OpenCV's least work of a KLT front end on the same frames (colour
  to grey, and pyramidal KLT of 40 points, forward), measured in the same run.

``random`` is the random generator's first mechanism of two joints or more whose every link is
12 px wide or more at 640x480 (:func:`first_random`), recorded with the camera effects its MJCF
asks for.
Writes runs/bench/observe.json.
"""

from __future__ import annotations

import argparse
import json
import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # one core: set before numpy loads its BLAS
import pathlib
import time

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[1]
SIZE = (640, 480)


def first_random(min_joints: int = 2, min_link_px: float = 12.0, textures: tuple[str, ...] | None = None) -> int:
    """The first seed of the random generator whose mechanism has ``min_joints`` joints or more,
    every link ``min_link_px`` wide or more in a 640x480 image (the population issue #15's
    targets are stated for) and, given ``textures``, every link's texture of those families: a
    rule, not a mechanism picked because it passes."""
    from obik_vision.sim.random_mechanism import generate

    seed = 0
    while True:
        m = generate(seed)
        wide = m.min_link_px * SIZE[1] / m.height >= min_link_px
        textured = textures is None or all(link.texture in textures for link in m.links)
        if len(m.links) >= min_joints and wide and textured:
            return seed
        seed += 1


def scene_of(name: str):
    """A scene of ``data/`` by name; ``random:SEED``, the random generator's mechanism of that
    seed (obik_vision.sim.random_mechanism), written under runs/bench/mechanisms/; ``random``,
    that of :func:`first_random`."""
    from obik_vision.sim.scene import load_scene

    if not name.startswith("random"):
        return load_scene(name)
    from obik_vision.sim.random_mechanism import generate

    mech = generate(int(name.split(":", 1)[1]) if ":" in name else first_random())
    path = ROOT / "runs" / "bench" / "mechanisms" / f"random-{mech.seed}.xml"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(mech.xml)
    return load_scene(model_file=path)


def identified(scene_name: str, seed: int = 0):
    """(mechanism, scene, simulator joints at its reference frame), identified from pixels."""
    from obik_vision.identify.pipeline import identify
    from obik_vision.io.model import mechanism_from
    from obik_vision.sim.excitation import make_policy
    from obik_vision.sim.groundtruth import simulate_groundtruth
    from obik_vision.sim.simulator import SimulatedSource, Simulator
    from obik_vision.tracking.tracker import track_source

    scene = scene_of(scene_name)
    frames = 100 if scene.default_excitation == "paper" else 150
    sim = Simulator(scene, *SIZE)
    tracks = track_source(
        SimulatedSource(sim, make_policy(scene.default_excitation, sim, frames, np.random.default_rng(seed)), frames),
        sim.intrinsics,
    )
    mech = mechanism_from(identify(tracks), tracks)
    policy = make_policy(scene.default_excitation, sim, frames, np.random.default_rng(seed))
    gt = simulate_groundtruth(sim, policy, frames)  # the same motion again: deterministic physics
    sim.close()
    return mech, scene, gt.joint_values[mech.reference_frame]


def joint_pairing(mech, scene, q_ref) -> tuple[np.ndarray, np.ndarray]:
    """(J,) the simulator joint of each model joint (-1: none) and its sign, from the bodies the
    model's keypoints lie on at its reference pose."""
    from obik_vision.control.servo import AttachedEyes
    from obik_vision.evaluate import true_joints
    from obik_vision.sim.simulator import Simulator

    sim = Simulator(scene, *SIZE)
    eyes = AttachedEyes.from_model(mech, sim, q_ref)
    sim.reset(q_ref)
    truth = sim.truth(sim.render_depth())
    sim.close()
    children = [child for _, child, _ in true_joints(scene)]
    sim_joint, sign = np.full(len(mech.joints), -1), np.zeros(len(mech.joints))
    for j, jt in enumerate(mech.joints):
        on = eyes.body[mech.bodies[jt.child_body].keypoints]
        on = on[on >= 0]
        if len(on) == 0:
            continue
        body = int(np.bincount(on).argmax())
        if body in children:
            sim_joint[j] = children.index(body)
            sign[j] = np.sign(jt.axis @ truth.joint_axes_cam[sim_joint[j]]) or 1.0
    return sim_joint, sign


def bound(mech, values: np.ndarray, points: np.ndarray, sigma_m: float) -> np.ndarray:
    """(T, J) Cramer-Rao bound of each frame's joint values given the model's kinematics and
    the keypoints found (``points`` (T, N, 3), NaN where not), noise ``sigma_m`` per axis."""
    kin = mech.kinematics()
    n_frames, n_j = values.shape
    out = np.full((n_frames, n_j), np.nan)
    moving = np.isin(kin.keypoint_node, [jt.child for jt in mech.joints])
    h = 1e-6
    for k in range(n_frames):
        theta = np.nan_to_num(values[k])
        idx = np.flatnonzero(moving & np.isfinite(points[k]).all(axis=1))
        if len(idx) == 0:
            continue
        x, node = kin.keypoint_ref[idx], kin.keypoint_node[idx]
        jac = np.empty((len(idx), 3, n_j))
        for j in range(n_j):
            d = np.zeros(n_j)
            d[j] = h
            jac[:, :, j] = (kin.points(theta + d, x, node) - kin.points(theta - d, x, node)) / (2 * h)
        info = np.einsum("nij,nik->jk", jac, jac) / sigma_m**2
        seen = np.isfinite(values[k])
        if seen.any() and np.isfinite(info).all():  # (no bound where the tracks' noise is unknown)
            sub = np.ix_(seen, seen)
            out[k, seen] = np.sqrt(np.maximum(np.diag(np.linalg.pinv(info[sub])), 0.0))
    return out


def klt_floor(frames) -> float:
    """Median seconds a frame of OpenCV's least KLT work: colour to grey, 40 points forward."""
    import cv2

    times, prev, pts = [], None, None
    for f in frames:
        t0 = time.perf_counter()
        grey = cv2.cvtColor(f.rgb, cv2.COLOR_RGB2GRAY)
        if prev is not None:
            cv2.calcOpticalFlowPyrLK(prev, grey, pts, None, winSize=(21, 21), maxLevel=3)
        times.append(time.perf_counter() - t0)
        if pts is None:
            pts = cv2.goodFeaturesToTrack(grey, 40, 0.01, 8)
        prev = grey
    return float(np.median(times[1:]))


def run_scene(scene_name: str, n_frames: int) -> dict:
    import cv2

    from obik_vision.observe.stream import ObservedJoints, observe_stream
    from obik_vision.sim.excitation import make_policy
    from obik_vision.sim.simulator import SimulatedSource, Simulator

    cv2.setNumThreads(1)
    mech, scene, q_ref = identified(scene_name)
    sim_joint, sign = joint_pairing(mech, scene, q_ref)
    sim = Simulator(scene, *SIZE)
    source = SimulatedSource(sim, make_policy("multisine", sim, n_frames, np.random.default_rng(7)), n_frames)
    samples = list(source.samples())
    sim.close()
    frames = [s.frame for s in samples]
    seen = list(observe_stream(mech, frames))
    obs = ObservedJoints.collect(seen, len(mech.joints), mech.n_bodies)
    floor = klt_floor(frames)
    true_q = np.array([s.truth.joint_values for s in samples])
    # the bodies a joint joins are visible where the simulator shows 3 of their keypoints
    vis = np.array([s.truth.keypoints_visible for s in samples])
    kp_body = scene.keypoint_body
    from obik_vision.evaluate import true_joints

    tj = true_joints(scene)
    moving = [mech.joints[j].child for j in range(len(mech.joints))]
    residual = obs.body_residual_m[:, [n - 1 for n in moving]]
    sigma = float(np.sqrt(np.nanmean(residual**2) / 3.0))
    crb = bound(mech, obs.values, np.array([f.points_cam for f in seen]), sigma)
    joints = []
    for j, jt in enumerate(mech.joints):
        row = {"name": jt.name, "type": jt.type, "sim_joint": int(sim_joint[j])}
        scale = np.degrees(1.0) if jt.revolute else 1000.0
        if sim_joint[j] >= 0:
            s = sim_joint[j]
            truth = sign[j] * (true_q[:, s] - q_ref[s])
            err = obs.values[:, j] - truth
            if jt.revolute:
                err = (err + np.pi) % (2 * np.pi) - np.pi
            ok = np.isfinite(err)
            parent, child, _ = tj[s]
            bodies_seen = (vis[:, kp_body == child].sum(axis=1) >= 3) & (
                parent < 0 or (vis[:, kp_body == parent].sum(axis=1) >= 3)
            )
            rmse = float(np.sqrt(np.mean(err[ok] ** 2)))
            centred = float(np.sqrt(np.mean((err[ok] - err[ok].mean()) ** 2)))
            b = float(np.sqrt(np.nanmean(crb[ok, j] ** 2)))
            row.update(
                rmse=rmse * scale,
                offset_free=centred * scale,
                bound=b * scale,
                ratio=rmse / b,
                ratio_offset_free=centred / b,
                coverage=float(ok[bodies_seen].mean()) if bodies_seen.any() else float("nan"),
                unit="deg" if jt.revolute else "mm",
            )
        joints.append(row)
    lat = obs.latency_s
    return {
        "scene": scene_name,
        "frames": n_frames,
        "bodies": mech.n_bodies,
        "structure": mech.structure.kind,
        "tracks_sigma_mm": 1000 * sigma,
        "joints": joints,
        "latency_ms": {
            "median": 1000 * float(np.median(lat[1:])),
            "p99": 1000 * float(np.percentile(lat[1:], 99)),
            "max": 1000 * float(lat[1:].max()),
            "first_frame": 1000 * float(lat[0]),
            "floor_median": 1000 * floor,
            "ratio_median_to_floor": float(np.median(lat[1:]) / floor),
        },
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--scenes", nargs="+", default=["paper-2r", "3r", "random"])
    p.add_argument("--frames", type=int, default=300)
    args = p.parse_args()
    t0 = time.time()
    out = []
    for name in args.scenes:
        r = run_scene(name, args.frames)
        out.append(r)
        print(f"\n## {name}: {r['bodies']} bodies ({r['structure']}), tracks' noise {r['tracks_sigma_mm']:.2f} mm")
        print("joint | RMSE | offset-free | bound | ratio (offset-free) | coverage")
        for j in r["joints"]:
            if "rmse" not in j:
                print(f"{j['name']} | no simulator joint")
                continue
            u = j["unit"]
            print(
                f"{j['name']} ({j['type']}) | {j['rmse']:.3f} {u} | {j['offset_free']:.3f} {u} | "
                f"{j['bound']:.3f} {u} | {j['ratio']:.2f} ({j['ratio_offset_free']:.2f}) | {100 * j['coverage']:.1f}%"
            )
        lat = r["latency_ms"]
        print(
            f"latency: median {lat['median']:.2f} ms (floor {lat['floor_median']:.2f} ms, ratio "
            f"{lat['ratio_median_to_floor']:.2f}), p99 {lat['p99']:.2f} ms, max {lat['max']:.1f} ms, "
            f"first frame {lat['first_frame']:.0f} ms"
        )
    from bench_meta import provenance

    dest = ROOT / "runs" / "bench"
    dest.mkdir(parents=True, exist_ok=True)
    results = {"scenes": out, "meta": provenance(time.time() - t0)}
    (dest / "observe.json").write_text(json.dumps(results, indent=1))
    print(f"\n(benchmark took {time.time() - t0:.0f} s)")


if __name__ == "__main__":
    main()
