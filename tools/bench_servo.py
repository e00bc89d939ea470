"""Benchmark of the run-time observer and the servo: Fig. 7, every mechanism, robustness, latency.

    .venv/bin/python tools/bench_servo.py                    # everything (about 5 minutes)
    .venv/bin/python tools/bench_servo.py --only latency     # one section: fig7, mechanisms, wrong,
                                                             # occlusion, latency, image

fig7: paper-2r recorded under the paper's excitation (100 frames), identified from ground-truth
keypoints with 1 mm noise, then servoed from (pi/4, pi/4) to (-pi/4, -pi/4) for 15 s with the
paper's PD gains (Kp 1, Kd 1 and 0.5), the goal shown to the observer, at keypoint noise 0, 1, 5,
10 and 20 mm: per joint the final error and the largest over the last 2 s, the overshoot past
the goal, the settling time to 1 degree.
mechanisms: every scene in data/ and paper-2r with its actuators reversed and one gear negated,
each identified from its own ground-truth keypoints (1 mm; multisine, 150 frames, except
paper-2r's 100 of the paper's excitation), probed, compared with the simulator's actuator
mapping, and servoed 15 s at 1 mm between two poses within the joint limits (GAINS per type).
wrong: RMS joint error against the truth with 0% and 20% wrong matches, at 1 to 10 mm.
occlusion: a link hidden for 1 s mid-motion under PID: missing joints, their commands and integrators.
latency: the observer's time per frame with ~100 keypoints (one core), against the floor of its
own numpy linear algebra replayed bare.
image: the same experiment from pixels: paper-2r identified from image tracks, the goal shown as
a rendered colour+depth image (keypoints found by descriptor alone), and in the loop each frame
rendered at 640x480, its keypoints followed by KLT and found again by descriptor; then with a
link hidden for 1 s in the images (painted out), how soon it is found again.
Then paper-2r identified from recordings with other excitation seeds and servoed from other
starts (10 s each), or refused before any motion where a body is not found at the start.
Every servo run is obik-servo's own session (``control.session.run_servo``: the observer's
noise, the goal, the probe through the same eyes, the loop), so the figures are the command's.
Writes runs/bench/servo.json and docs/figures/fig7_servo.png.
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
NOISE_MM = (0.0, 1.0, 5.0, 10.0, 20.0)


def identified_model(scene_name: str = "paper-2r", scene=None, frames: int | None = None, seed: int = 0):
    """(model dict, ground truth, scene): ``scene_name`` (or a given Scene) recorded under its own
    excitation at 640x480 (the paper's 100 frames for paper-2r, else 150 of multisine), identified
    from its ground-truth keypoints with 1 mm noise."""
    from obik_vision.identify.pipeline import identify
    from obik_vision.io.model import mechanism_from
    from obik_vision.sim.excitation import make_policy
    from obik_vision.sim.groundtruth import groundtruth_tracks, simulate_groundtruth
    from obik_vision.sim.scene import load_scene
    from obik_vision.sim.simulator import Simulator

    scene = scene or load_scene(scene_name)
    excitation = scene.default_excitation
    frames = frames or (100 if excitation == "paper" else 150)
    sim = Simulator(scene, 640, 480)
    gt = simulate_groundtruth(sim, make_policy(excitation, sim, frames, np.random.default_rng(seed)), frames)
    tracks = groundtruth_tracks(gt, sim.intrinsics, 0.001, np.random.default_rng(seed))
    sim.close()
    return mechanism_from(identify(tracks, 0.001), tracks), gt, scene


def servo_case(
    model,
    scene,
    start,
    goal_q,
    gains,
    noise_mm,
    seconds=15.0,
    occlusions=(),
    seed=1,
    eyes="keypoints",
    goal_image=None,
    reference_q=None,
    bandwidth_hz=None,
):
    """Servo ``scene`` from ``start`` to ``goal_q`` (simulator joints) as obik-servo does: its
    session (``control.session.run_servo``: the eyes, the observer's noise, the goal, the probe
    through the same eyes, the loop). ``gains``: (kp, ki, kd, limit); ``goal_image``: the goal
    as an image instead of the pose ``goal_q``; ``reference_q``: attached eyes' reference pose.
    Returns the loop's ServoResult."""
    from obik_vision.control.session import ServoSettings, run_servo

    settings = ServoSettings(
        *(np.asarray(g, float) for g in gains),
        eyes=eyes,
        noise_m=noise_mm / 1000.0,
        seconds=seconds,
        seed=seed,
        occlusions=tuple(occlusions),
        reference_q=reference_q,
        bandwidth_hz=bandwidth_hz,
    )
    goal = dict(goal_q=goal_q) if goal_image is None else dict(goal_image=goal_image)
    return run_servo(model, scene, start=start, settings=settings, **goal).servo


def scores(scene, res, start, goal_q, tol_deg: float = 1.0) -> dict:
    """Per simulator joint: final error, largest in the last 2 s, overshoot past the goal and the
    settling time (from then on within the tolerance to the end) to ``tol_deg`` (revolute) or 5
    mm (prismatic), in degrees or millimetres."""
    revolute = np.array([j.type == "revolute" for j in scene.joints])
    err = res.true_joints - goal_q
    # unlimited revolute joints: a full turn away is the same pose
    err = np.where(revolute, (err + np.pi) % (2 * np.pi) - np.pi, err)
    scale = np.where(revolute, 180 / np.pi, 1000.0)
    over = (np.maximum(0, -err * np.sign(start - goal_q)) * scale).max(axis=0)
    tol = np.where(revolute, np.radians(tol_deg), 0.005)
    settle = []
    for j in range(len(goal_q)):
        bad = np.flatnonzero(np.abs(err[:, j]) >= tol[j])
        settle.append(
            float(res.times[bad[-1] + 1] - res.times[0])
            if len(bad) and bad[-1] + 1 < len(res.times)
            else (float("inf") if len(bad) else 0.0)
        )
    return {
        "units": ["deg" if r else "mm" for r in revolute],
        "final": (err[-1] * scale).tolist(),
        "last2s_max": (np.abs(err[-60:]) * scale).max(axis=0).tolist(),
        "overshoot": over.tolist(),
        "settle_s": settle,
        "converged": bool((np.abs(err[-1]) < tol).all()),
    }


def run(model: dict, noise_mm: float):
    from obik_vision.sim.scene import load_scene

    scene = load_scene("paper-2r")
    start, goal_q = np.array([np.pi / 4, np.pi / 4]), np.array([-np.pi / 4, -np.pi / 4])
    res = servo_case(model, scene, start, goal_q, ([1, 1], [0, 0], [1, 0.5], [np.inf, np.inf]), noise_mm)
    s = scores(scene, res, start, goal_q)
    out = {
        "final_deg": s["final"],
        "last2s_max_deg": s["last2s_max"],
        "overshoot_deg": s["overshoot"],
        "settle_1deg_s": s["settle_s"],
        "settle_3deg_s": scores(scene, res, start, goal_q, tol_deg=3.0)["settle_s"],
        "mapping": res.mapping.actuator_of_joint.tolist(),
    }
    return out, res


# PD/PID gains (kp, ki, kd, limit) per joint type and mechanism: revolute N m per rad, prismatic N
# per m; rp's jib is held out by a spring (150 N/m about 0.15 m), which only an integrator cancels.
GAINS = {
    "paper-2r": {"revolute": (1.0, 0.0, 1.0, np.inf)},
    "3r": {"revolute": (1.0, 0.0, 1.0, np.inf)},
    "rp": {"revolute": (1.0, 0.0, 1.0, np.inf), "prismatic": (300.0, 600.0, 20.0, 50.0)},
    "gantry": {"revolute": (1.0, 0.0, 1.0, np.inf), "prismatic": (60.0, 0.0, 40.0, 50.0)},
    "tree": {"revolute": (1.0, 0.0, 1.0, np.inf)},
}
PERMUTED = ("paper-2r", [1, 0], [1.0, -1.0])  # actuators in reverse order, the (new) second's gear negated


def start_goal(scene) -> tuple[np.ndarray, np.ndarray]:
    """A reachable start and goal: 30% of the way from home to each limit (an eighth of a turn
    either side of home for an unlimited joint), every other joint the other way."""
    home = np.array([scene.home_qpos[j.qpos_adr] for j in scene.joints])
    start, goal = home.copy(), home.copy()
    for k, j in enumerate(scene.joints):
        lo, hi = j.range if j.range is not None else (home[k] - 2.62, home[k] + 2.62)
        a, b = home[k] + 0.3 * (lo - home[k]), home[k] + 0.3 * (hi - home[k])
        start[k], goal[k] = (b, a) if k % 2 == 0 else (a, b)
    return start, goal


def section_mechanisms(noise_mm: float = 1.0) -> dict:
    from obik_vision.evaluate import true_actuator_mapping
    from obik_vision.sim.scene import load_scene, permuted_actuators, scene_names

    cases = [(name, load_scene(name)) for name in scene_names()]
    base = load_scene(PERMUTED[0])
    cases.append((PERMUTED[0], permuted_actuators(base, PERMUTED[1], PERMUTED[2])))
    print(f"\n## every mechanism (and {cases[-1][1].name}: actuators {PERMUTED[1]}, gear signs {PERMUTED[2]}):")
    print(f"identified from ground-truth keypoints (1 mm), probed, servoed 15 s at {noise_mm:g} mm keypoint noise")
    print(
        "scene | mapping (actuator:sign per model joint) | truth | right | clarity | final error | overshoot "
        "| settling (1 deg / 5 mm) | converged"
    )
    out = {}
    for gains_of, scene in cases:
        model, gt, scene = identified_model(scene=scene)
        truth_act, truth_sign = true_actuator_mapping(model, gt, scene)
        start, goal_q = start_goal(scene)
        types = model.joint_types
        gains = [np.array([GAINS[gains_of][t][g] for t in types]) for g in range(4)]
        res = servo_case(model, scene, start, goal_q, gains, noise_mm)
        m = res.mapping
        right = bool((m.actuator_of_joint == truth_act).all() and (m.sign == truth_sign).all())
        s = scores(scene, res, start, goal_q)
        s.update(
            mapping=m.actuator_of_joint.tolist(),
            sign=m.sign.tolist(),
            truth=truth_act.tolist(),
            truth_sign=truth_sign.tolist(),
            clarity=m.clarity.tolist(),
            mapping_right=right,
            start=start.tolist(),
            goal=goal_q.tolist(),
        )
        out[scene.name] = s

        def fmt(v, u):
            return " / ".join(f"{x:+.2f} {y}" for x, y in zip(v, u))

        print(
            f"{scene.name} | {_mapping_str(m.actuator_of_joint, m.sign)} | {_mapping_str(truth_act, truth_sign)} | "
            f"{'yes' if right else 'NO'} | {_join(m.clarity, '.3g')} | {fmt(s['final'], s['units'])} | "
            f"{_join(s['overshoot'], '.2f')} | {_join(s['settle_s'], '.1f')} s | {'yes' if s['converged'] else 'NO'}"
        )
    return out


def _join(values, spec: str) -> str:
    return " / ".join(format(v, spec) for v in values)


def _mapping_str(act, sign) -> str:
    return ", ".join(f"{a}:{'+' if s > 0 else '-' if s < 0 else '?'}" for a, s in zip(act, sign))


def section_wrong_matches(model, gt_ident, scene, noise_mm=(1.0, 2.0, 5.0, 10.0), seeds=5) -> dict:
    """RMS joint error of the observer against the truth, without and with 20% wrong matches, on a
    recording it was not identified from (the paper's excitation, seed 1)."""
    from obik_vision.evaluate import model_joints_truth
    from obik_vision.observe.observer import Observer
    from obik_vision.sim.excitation import make_policy
    from obik_vision.sim.groundtruth import simulate_groundtruth, with_wrong_matches
    from obik_vision.sim.simulator import Simulator

    sim = Simulator(scene, 640, 480)
    gt = simulate_groundtruth(sim, make_policy(scene.default_excitation, sim, 100, np.random.default_rng(1)), 100)
    sim.close()
    sim_joint, sign = model_joints_truth(model, gt_ident, scene)
    ref = model.reference_frame
    truth = sign * (gt.joint_values[:, sim_joint] - gt_ident.joint_values[ref, sim_joint])
    revolute = np.array([j.revolute for j in model.joints])
    scale = np.where(revolute, 180 / np.pi, 1000.0)
    print(f"\n## wrong matches: {scene.name}, 20% of the seen keypoints per frame replaced (half by another body's")
    print(f"point, half at random in the frame's box), RMS joint error over 100 frames x {seeds} seeds")
    print("noise | RMS error, no wrong matches | with 20% | ratio | frames observed (with)")
    out = {}
    for mm in noise_mm:
        sq = {0.0: [], 0.2: []}
        seen_with = []
        for seed in range(seeds):
            rng = np.random.default_rng(100 + seed)
            clean = np.where(gt.keypoints_visible[..., None], gt.keypoints_cam, np.nan)
            clean = clean + rng.normal(0, mm / 1000, clean.shape)
            bad, _ = with_wrong_matches(clean, gt.keypoint_body, 0.2, rng)
            for frac, pts in ((0.0, clean), (0.2, bad)):
                obs = Observer(model, np.random.default_rng(seed), sigma_m=max(mm / 1000, model.noise.sigma_m))
                est = np.stack([obs.observe(pts[:, k], gt.times[k]).joint_values for k in range(pts.shape[1])])
                err = est - truth
                err = np.where(revolute, (err + np.pi) % (2 * np.pi) - np.pi, err)
                sq[frac].append(err)
                if frac:
                    seen_with.append(np.isfinite(est).mean())
        rms = {f: np.sqrt(np.nanmean(np.concatenate(v) ** 2, axis=0)) * scale for f, v in sq.items()}
        ratio = rms[0.2] / rms[0.0]
        out[str(mm)] = {"rms_clean": rms[0.0].tolist(), "rms_wrong": rms[0.2].tolist(), "ratio": ratio.tolist()}
        units = ["deg" if r else "mm" for r in revolute]
        print(
            f"{mm:g} mm | {' / '.join(f'{v:.3f} {u}' for v, u in zip(rms[0.0], units))} | "
            f"{' / '.join(f'{v:.3f}' for v in rms[0.2])} | {_join(ratio, '.2f')} | {np.mean(seen_with):.1%}"
        )
    return out


def section_occlusion(model, scene) -> dict:
    """A body hidden for one second in the middle of the motion: its joints are missing, their
    commands zero and integrators held, and the servo recovers."""
    from obik_vision.control.plant import Occlusion

    start, goal_q = np.array([np.pi / 4, np.pi / 4]), np.array([-np.pi / 4, -np.pi / 4])
    gains = ([1.0, 1.0], [0.3, 0.3], [1.0, 0.5], [5.0, 5.0])  # PID, so that windup would show
    print("\n## occlusion: paper-2r, PID Kp 1, Ki 0.3, Kd 1 / 0.5, limit 5; a body hidden from 1.0 s to 2.0 s, 1 mm")
    print(
        "hidden | joints missing while hidden | largest |command| on them while hidden | integrator change "
        "while hidden | final error (deg) | settling to 1 deg (s)"
    )
    out = {}
    for body in ("link2", "link1"):
        occ = Occlusion(scene.body_names.index(body), 1.0, 1.0)
        res = servo_case(model, scene, start, goal_q, gains, 1.0, occlusions=(occ,))
        during = (res.times >= 1.0) & (res.times < 2.0)
        lost = ~res.observed[during].any(axis=0)  # the joints not seen once while hidden
        acts = res.mapping.actuator_of_joint[lost]
        s = scores(scene, res, start, goal_q)
        first, last = np.flatnonzero(during)[[0, -1]]
        drift = np.abs(res.integral[last, lost] - res.integral[first - 1, lost])
        row = {
            "joints_missing": [model.joints[j].name for j in np.flatnonzero(lost)],
            "frames_hidden": int(during.sum()),
            "missing_frames": (~res.observed[during]).sum(axis=0).tolist(),
            "max_command_hidden": float(np.abs(res.commands[during][:, acts]).max()) if len(acts) else 0.0,
            "integrator_change_hidden": drift.tolist(),
            **s,
        }
        out[body] = row
        print(
            f"{body} | {', '.join(row['joints_missing'])} ({row['missing_frames']} of {row['frames_hidden']} frames) | "
            f"{row['max_command_hidden']:.3g} | {_join(drift, '.3g')} | {_join(s['final'], '+.2f')} | "
            f"{_join(s['settle_s'], '.1f')}"
        )
    return out


def hundred_point_model(points_per_body: int = 34):
    """An identified 3-body chain (two revolute joints) with about 100 keypoints, and its tracks."""
    from obik_vision.identify.pipeline import identify
    from obik_vision.io.model import mechanism_from
    from obik_vision.sim.synthetic import SyntheticJoint, synthetic_world

    y = np.array([0.0, 1.0, 0.0])
    joints = (
        SyntheticJoint(0, "revolute", y, np.array([0.0, 0.0, 1.5])),
        SyntheticJoint(1, "revolute", y, np.array([0.3, 0.0, 1.5])),
    )
    world = synthetic_world(joints, points_per_body, 200, np.random.default_rng(0), sigma_m=0.001, missing=0.1)
    return mechanism_from(identify(world.tracks, 0.001), world.tracks), world


def _time_observer(model, pts, rounds=3) -> float:
    """Best of ``rounds`` passes over the frames of ``pts`` (N, T, 3): seconds per frame."""
    from obik_vision.observe.observer import Observer

    best = np.inf
    for _ in range(rounds):
        obs = Observer(model, np.random.default_rng(0))
        t0 = time.perf_counter()
        for k in range(pts.shape[1]):
            obs.observe(pts[:, k], k / 30)
        best = min(best, (time.perf_counter() - t0) / pts.shape[1])
    return best


def _linalg_floor(model, pts, rounds=3) -> tuple[float, dict]:
    """The floor: the numpy linear algebra the observer calls on these frames (every SVD, det,
    inverse, least-squares solve and norm, recorded with its arguments on one pass), replayed bare."""
    from obik_vision.observe.observer import Observer

    names = ("svd", "det", "inv", "lstsq", "norm")
    real = {n: getattr(np.linalg, n) for n in names}
    calls = []

    def recorder(name):
        def call(*args, **kwargs):
            calls.append((real[name], [np.array(a) if isinstance(a, np.ndarray) else a for a in args], kwargs))
            return real[name](*args, **kwargs)

        return call

    for n in names:
        setattr(np.linalg, n, recorder(n))
    try:
        obs = Observer(model, np.random.default_rng(0))
        calls.clear()
        for k in range(pts.shape[1]):
            obs.observe(pts[:, k], k / 30)
    finally:
        for n in names:
            setattr(np.linalg, n, real[n])
    counts = {n: sum(1 for f, _, _ in calls if f is real[n]) / pts.shape[1] for n in names}
    best = np.inf
    for _ in range(rounds):
        t0 = time.perf_counter()
        for f, args, kwargs in calls:
            f(*args, **kwargs)
        best = min(best, (time.perf_counter() - t0) / pts.shape[1])
    return best, counts


def section_latency(model_2r) -> dict:
    """The observer's time per frame (one core, no rendering) and its ratio to the floor."""
    from obik_vision.sim.groundtruth import with_wrong_matches

    model, world = hundred_point_model()
    clean = world.tracks.positions
    bad, _ = with_wrong_matches(clean, world.body, 0.2, np.random.default_rng(1))
    print(f"\n## observer latency, one core: a {model.n_keypoints}-keypoint 3-body chain (two revolute joints),")
    print("200 frames, 10% of the points hidden, 1 mm; best of three passes")
    print("input | ms per frame | floor (its numpy linear algebra, replayed) | ratio | linear-algebra calls per frame")
    out = {"keypoints": model.n_keypoints}
    for name, pts in (("no wrong matches", clean), ("20% wrong matches", bad)):
        t = _time_observer(model, pts)
        floor, counts = _linalg_floor(model, pts)
        out[name] = {"ms_per_frame": 1000 * t, "floor_ms": 1000 * floor, "ratio": t / floor, "calls": counts}
        print(
            f"{name} | {1000 * t:.2f} | {1000 * floor:.2f} | {t / floor:.2f} | "
            + ", ".join(f"{k} {v:.1f}" for k, v in counts.items())
        )
    from obik_vision.sim.excitation import make_policy
    from obik_vision.sim.groundtruth import simulate_groundtruth
    from obik_vision.sim.scene import load_scene
    from obik_vision.sim.simulator import Simulator

    sim = Simulator(load_scene("paper-2r"), 320, 240)
    gt = simulate_groundtruth(sim, make_policy("paper", sim, 100, np.random.default_rng(0)), 100)
    sim.close()
    pts = np.where(gt.keypoints_visible[..., None], gt.keypoints_cam, np.nan)
    pts = pts + np.random.default_rng(0).normal(0, 0.001, pts.shape)
    out["paper-2r_ms_per_frame"] = 1000 * _time_observer(model_2r, pts)
    print(f"paper-2r ({pts.shape[0]} keypoints, 1 mm) | {out['paper-2r_ms_per_frame']:.2f} | | |")
    return out


IMAGE_SIZE = (640, 480)
IMAGE_SCENES = ("3r", "rp", "tree")


def image_model(scene_name: str, seed: int = 0):
    """(model, identification, scene, simulator joints at the model's reference frame):
    ``scene_name`` recorded at 640x480 under its own excitation (paper-2r: the paper's 100
    frames, else 150 of multisine; excitation seed ``seed``), tracked in the images and
    identified from those tracks."""
    from obik_vision.identify.pipeline import identify
    from obik_vision.io.model import mechanism_from
    from obik_vision.sim.excitation import make_policy
    from obik_vision.sim.groundtruth import simulate_groundtruth
    from obik_vision.sim.scene import load_scene
    from obik_vision.sim.simulator import SimulatedSource, Simulator
    from obik_vision.tracking.tracker import track_source

    scene = load_scene(scene_name)
    frames = 100 if scene.default_excitation == "paper" else 150
    sim = Simulator(scene, *IMAGE_SIZE)
    policy = make_policy(scene.default_excitation, sim, frames, np.random.default_rng(seed))
    tracks = track_source(SimulatedSource(sim, policy, frames), sim.intrinsics)
    ident = identify(tracks)
    model = mechanism_from(ident, tracks)
    # the same excitation again, for the joints at the reference frame (the physics is deterministic)
    gt = simulate_groundtruth(
        sim, make_policy(scene.default_excitation, sim, frames, np.random.default_rng(seed)), frames
    )
    sim.close()
    return model, ident, scene, gt.joint_values[model.reference_frame]


def image_goal(model, scene, goal_q, q_ref) -> tuple[dict, object]:
    """One rendered colour+depth frame at ``goal_q``, and what the goal found in it (descriptors
    and the model's kinematics, no history, as the servo session finds it) is: the keypoints per
    body, the time, and how far it is from the observer's value on the true positions of the
    model's keypoints in that pose. Raises InputError where a body is not found."""
    from obik_vision.camera import RGBDFrame
    from obik_vision.control.plant import MujocoPlant
    from obik_vision.control.servo import AttachedEyes, goal_from_points
    from obik_vision.errors import InputError
    from obik_vision.observe.following import ModelKeypoints
    from obik_vision.observe.observer import Observer
    from obik_vision.sim.simulator import Simulator

    sim = Simulator(scene, *IMAGE_SIZE)
    exact_eyes = AttachedEyes.from_model(model, sim, q_ref)
    plant = MujocoPlant(sim)
    plant.reset(goal_q)
    exact = Observer(model).observe(exact_eyes.see(plant), 0.0).joint_values
    rgb, depth, _ = sim.render()
    sim.close()
    frame = RGBDFrame(0, 0.0, rgb, depth, sim.intrinsics)
    front = ModelKeypoints(model, sim.intrinsics)
    t0 = time.perf_counter()
    points = front.find(frame)
    seconds = time.perf_counter() - t0
    found = front.last_located
    if found is None:
        raise InputError("the model has no joints to locate its bodies by")
    info = {"find_s": seconds, "keypoints_found": found.keypoints_found.tolist(), "support": found.support.tolist()}
    goal = goal_from_points(Observer(model, sigma_m=front.found_sigma_m(points)), points, "the goal image")
    revolute = np.array([j.revolute for j in model.joints])
    err = goal - exact
    err = np.where(revolute, (err + np.pi) % (2 * np.pi) - np.pi, err)
    info["goal_error"] = (err * np.where(revolute, 180 / np.pi, 1000.0)).tolist()
    return info, frame


def _row(s: dict) -> str:
    def fmt(v):
        return " / ".join(f"{x:+.2f}" for x in v)

    settle = " / ".join("not settled" if not np.isfinite(t) else f"{t:.1f}" for t in s["settle_s"])
    return (
        f"{fmt(s['final'])} {s['units'][0]}{'' if len(set(s['units'])) == 1 else ' (' + '/'.join(s['units']) + ')'} | "
        f"{_join(s['last2s_max'], '.2f')} | {_join(s['overshoot'], '.2f')} | {settle} s"
    )


def _servo_attached(model, scene, start, goal_q, gains, noise_mm, seconds, goal_image, q_ref):
    """Servo on the true positions of an image model's keypoints (``noise_mm``) to the goal image."""
    return servo_case(
        model, scene, start, goal_q, gains, noise_mm, seconds, eyes="attached", goal_image=goal_image, reference_q=q_ref
    )


def section_image(seconds: float = 15.0) -> dict:
    """The paper's experiment and the other mechanisms with models identified from image tracks
    and the goal given as a rendered colour+depth image."""
    import cv2

    from obik_vision.control.servo import ImageEyes
    from obik_vision.errors import InputError
    from obik_vision.sim.scene import load_scene

    cv2.setNumThreads(1)
    out = {}
    print("\n## goal as an image: models identified from image tracks (640x480), the goal one rendered frame")
    print("(keypoints located by descriptors swept over angles and the model's kinematics, no tracking history);")
    print("in the loop either the true positions of the model's keypoints with noise, or image tracking")
    model, ident, scene, q_ref = image_model("paper-2r")
    start, goal_q = np.array([np.pi / 4, np.pi / 4]), np.array([-np.pi / 4, -np.pi / 4])
    info, goal_image = image_goal(model, scene, goal_q, q_ref)
    print(
        f"paper-2r: {ident.clustering.n_bodies} bodies ({ident.structure.kind}); goal found in {info['find_s']:.2f} s, "
        f"keypoints per body {info['keypoints_found']}, goal error {_join(info['goal_error'], '+.2f')} deg"
    )
    gains = ([1, 1], [0, 0], [1, 0.5], [np.inf, np.inf])
    print("eyes | final error | max |error| in the last 2 s | overshoot | settling to 1 deg")
    rows = {}
    for mm in NOISE_MM:
        res = _servo_attached(model, scene, start, goal_q, gains, mm, seconds, goal_image, q_ref)
        rows[str(mm)] = scores(scene, res, start, goal_q)
        print(f"keypoints, {mm:g} mm | {_row(rows[str(mm)])}")
    front_s, front_cpu_s, observe_s = [], [], []

    real_see = ImageEyes.see

    def timed_see(self, sim, hidden_bodies=()):
        frame = self._frame(sim, hidden_bodies)
        t0, c0 = time.perf_counter(), time.thread_time()
        points = self.front.step(frame)
        front_s.append(time.perf_counter() - t0)
        front_cpu_s.append(time.thread_time() - c0)  # (on a shared machine: without the waits)
        return points

    from obik_vision.observe import observer as observer_module

    real = observer_module.Observer.observe

    def timed(self, points, t):
        t0 = time.perf_counter()
        o = real(self, points, t)
        observe_s.append(time.perf_counter() - t0)
        return o

    # the session builds its own eyes and observers: time the front end's step and the
    # observer's frame where every instance calls them
    ImageEyes.see, observer_module.Observer.observe = timed_see, timed
    try:
        res = servo_case(model, scene, start, goal_q, gains, 0.0, seconds, eyes="image")
    finally:
        ImageEyes.see, observer_module.Observer.observe = real_see, real
    image = scores(scene, res, start, goal_q)
    steady = np.array(front_s[5:])  # the first frame after each reset is located (about 0.5 s)
    steady_cpu = np.array(front_cpu_s[5:])
    image.update(
        observed_fraction=float(res.observed.all(axis=1).mean()),
        front_ms_median=1000 * float(np.median(steady)),
        front_ms_p90=1000 * float(np.percentile(steady, 90)),
        front_cpu_ms_median=1000 * float(np.median(steady_cpu)),
        front_cpu_ms_p90=1000 * float(np.percentile(steady_cpu, 90)),
        observer_ms_median=1000 * float(np.median(observe_s)),
        mapping=res.mapping.actuator_of_joint.tolist(),
    )
    print(f"image tracking | {_row(image)} (mapping {image['mapping']})")
    print(
        f"image tracking: joints observed in {100 * image['observed_fraction']:.0f}% of frames; per frame (one core, "
        f"median) front end {image['front_ms_median']:.1f} ms (90%: {image['front_ms_p90']:.1f}; CPU time "
        f"{image['front_cpu_ms_median']:.1f} ms, 90%: {image['front_cpu_ms_p90']:.1f}), "
        f"observer {image['observer_ms_median']:.2f} ms"
    )
    out["paper-2r"] = {"goal": info, "keypoints": rows, "image_tracking": image, "bodies": ident.clustering.n_bodies}
    out["paper-2r"]["image_occlusion"] = section_image_occlusion(model, scene, start, goal_q, gains)
    out["paper-2r"]["other_cases"] = section_image_cases(model, q_ref, goal_q, gains)

    print("\nother mechanisms, goal from an image, servoed 15 s on the true keypoints with 1 mm noise (GAINS):")
    print(
        "scene | bodies | keypoints found per body | goal error | final error | max |error| last 2 s | overshoot "
        "| settling (1 deg / 5 mm)"
    )
    for name in IMAGE_SCENES:
        model, ident, scene, q_ref = image_model(name)
        start, goal_q = start_goal(load_scene(name))
        types = model.joint_types
        row = {"bodies": ident.clustering.n_bodies, "structure": ident.structure.kind}
        try:
            gains = [np.array([GAINS[name][t][g] for t in types]) for g in range(4)]
            info, goal_image = image_goal(model, scene, goal_q, q_ref)
        except (InputError, KeyError) as exc:
            row["refused"] = str(exc)
            print(f"{name} | {row['bodies']} ({row['structure']}) | goal refused: {exc}")
            out[name] = row
            continue
        res = _servo_attached(model, scene, start, goal_q, gains, 1.0, seconds, goal_image, q_ref)
        row.update(goal=info, **scores(scene, res, start, goal_q))
        out[name] = row
        print(
            f"{name} | {row['bodies']} ({row['structure']}) | {info['keypoints_found']} | "
            f"{_join(info['goal_error'], '+.2f')} | {_row(row)}"
        )
    return out


def section_image_occlusion(model, scene, start, goal_q, gains, seconds: float = 10.0) -> dict:
    """Image tracking in the loop with a link hidden (its pixels painted out) from 1.0 to 2.0 s:
    its joints missing while hidden (or observed through the link below it), and how soon the
    front end finds it again once it is back."""
    from obik_vision.control.plant import Occlusion

    print("\nimage tracking with a link hidden from 1.0 to 2.0 s (paper-2r, PD, 10 s):")
    print("hidden | frames without a value while hidden | after it is back | final error | settling to 1 deg")
    out = {}
    for body in ("link2", "link1"):
        occ = Occlusion(scene.body_names.index(body), 1.0, 1.0)
        res = servo_case(model, scene, start, goal_q, gains, 0.0, seconds, occlusions=(occ,), eyes="image")
        during, after = (res.times >= 1.0) & (res.times < 2.0), res.times >= 2.0
        row = {
            "missing_hidden": (~res.observed[during]).sum(axis=0).tolist(),
            "missing_after": (~res.observed[after]).sum(axis=0).tolist(),
            **scores(scene, res, start, goal_q),
        }
        out[body] = row
        settle = " / ".join(f"{v:.1f}" if np.isfinite(v) else "not settled" for v in row["settle_s"])
        hidden_n, after_n = _join(row["missing_hidden"], "d"), _join(row["missing_after"], "d")
        final = _join(row["final"], "+.2f")
        print(f"{body} | {hidden_n} of {int(during.sum())} | {after_n} | {final} deg | {settle} s")
    return out


# (excitation seed of the recording the model is identified from, start) for the robustness rows
IMAGE_CASES = (
    (0, (np.pi / 4 + 0.05, np.pi / 4 - 0.05)),
    (1, (np.pi / 4, np.pi / 4)),
    (2, (np.pi / 4, np.pi / 4)),
    (3, (np.pi / 4, np.pi / 4)),
    (1, (np.pi / 4, -np.pi / 4)),
    (2, (np.pi / 4, -np.pi / 4)),
)
CASE_SECONDS = 10.0


def section_image_cases(model0, q_ref0, goal_q, gains) -> list[dict]:
    """Image tracking in the loop with paper-2r identified from other excitation seeds, and from
    other starts: servoed ``CASE_SECONDS`` to the goal image at ``goal_q``, or refused before any
    motion when a body is not found at the start (the probe cannot map a joint it does not see)."""
    from obik_vision.errors import InputError
    from obik_vision.sim.scene import load_scene

    scene = load_scene("paper-2r")
    print(f"\npaper-2r, image tracking from other recordings and starts (to the same goal, {CASE_SECONDS:g} s):")
    print("recording seed | start (deg) | goal error | final error | max |error| last 2 s | overshoot | settling")
    rows, models = [], {0: (model0, q_ref0)}
    for seed, start in IMAGE_CASES:
        start = np.array(start)
        if seed not in models:
            model, _, _, q_ref = image_model("paper-2r", seed)
            models[seed] = (model, q_ref)
        model, q_ref = models[seed]
        row = {"seed": seed, "start_deg": np.degrees(start).round(2).tolist()}
        head = f"{seed} | {_join(row['start_deg'], '.1f')}"
        try:
            info, _ = image_goal(model, scene, goal_q, q_ref)
            row["goal_error"] = info["goal_error"]
            res = servo_case(model, scene, start, goal_q, gains, 0.0, CASE_SECONDS, eyes="image")
        except InputError as exc:
            row["refused"] = str(exc)
            print(f"{head} | refused: {exc}")
            rows.append(row)
            continue
        row.update(scores(scene, res, start, goal_q), mapping=res.mapping.actuator_of_joint.tolist())
        print(f"{head} | {_join(row['goal_error'], '+.2f')} | {_row(row)} (mapping {row['mapping']})")
        rows.append(row)
    return rows


def section_outside(seconds: float = 15.0) -> dict:
    """A mechanism from outside data/, servoed with image eyes to an image goal: the random
    generator's first mechanism of two joints or more, every link 12 px wide or more at 640x480
    and painted textures (bench_observe.first_random), identified from pixels (150 frames of
    multisine, seed 0); the start is the recording's first frame, the goal image is rendered at
    its frame 100 (a pose the model saw). PID gains from the probe for a critically damped loop
    of 0.5 Hz, every actuator countering the others' coupling (obik-servo --bandwidth-hz 0.5,
    control.mapping.gains_from_probe): the generator sizes each actuator to its link, so no one
    gain suits them all."""
    from bench_observe import first_random, scene_of

    from obik_vision.identify.pipeline import identify
    from obik_vision.io.model import mechanism_from
    from obik_vision.sim.excitation import make_policy
    from obik_vision.sim.groundtruth import simulate_groundtruth
    from obik_vision.sim.simulator import SimulatedSource, Simulator
    from obik_vision.tracking.tracker import track_source

    seed = first_random(2, 12.0, textures=("painted",))
    scene = scene_of(f"random:{seed}")
    frames = 150
    sim = Simulator(scene, *IMAGE_SIZE)
    tracks = track_source(
        SimulatedSource(sim, make_policy("multisine", sim, frames, np.random.default_rng(0)), frames), sim.intrinsics
    )
    model = mechanism_from(identify(tracks), tracks)
    gt = simulate_groundtruth(sim, make_policy("multisine", sim, frames, np.random.default_rng(0)), frames)
    sim.close()
    types = ", ".join(j.type for j in scene.joints)
    print(f"\n## outside data/: random mechanism {seed} ({types}), image eyes, image goal")
    out = {"seed": seed, "bodies": model.n_bodies, "structure": model.structure.kind}
    if model.n_bodies != len(scene.joints) + 1:
        out["error"] = f"identified {model.n_bodies} bodies, the mechanism has {len(scene.joints) + 1}"
        print(out["error"])
        return out
    n = len(model.joints)
    gains = (np.ones(n), np.zeros(n), np.ones(n), np.full(n, np.inf))  # kp, kd replaced from the probe
    start, goal_q = gt.joint_values[0], gt.joint_values[100]
    res = servo_case(model, scene, start, goal_q, gains, 0.0, seconds, eyes="image", bandwidth_hz=0.5)
    row = scores(scene, res, start, goal_q)
    out.update(row, start=start.tolist(), goal=goal_q.tolist(), stop=res.stop)
    settle = " / ".join(f"{v:.1f}" if np.isfinite(v) else "not settled" for v in row["settle_s"])
    final = " / ".join(f"{v:+.2f} {u}" for v, u in zip(row["final"], row["units"]))
    print("joints | final error | settling to 1 deg / 5 mm (s) | safety stop")
    print(f"{', '.join(j.name for j in scene.joints)} | {final} | {settle} | {res.stop or 'none'}")
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--only", choices=("fig7", "mechanisms", "wrong", "occlusion", "latency", "image", "outside"))
    args = p.parse_args()
    t0 = time.time()
    results = {}
    needs_2r = args.only in (None, "fig7", "wrong", "occlusion", "latency")
    if needs_2r:
        model, gt, scene = identified_model()
    if args.only in (None, "fig7"):
        rows, trajectories = {}, {}
        print("## paper-2r PBVS from (pi/4, pi/4) to (-pi/4, -pi/4), PD Kp 1, Kd 1 / 0.5, 15 s")
        print("noise | final error (deg) | max |error| in the last 2 s | overshoot | settling to 1 deg | to 3 deg (s)")
        for mm in NOISE_MM:
            r, res = run(model, mm)
            rows[str(mm)] = r
            trajectories[mm] = res
            print(
                f"{mm:4.0f} mm | {r['final_deg'][0]:+.2f} {r['final_deg'][1]:+.2f} | "
                f"{r['last2s_max_deg'][0]:.2f} {r['last2s_max_deg'][1]:.2f} | "
                f"{r['overshoot_deg'][0]:.2f} {r['overshoot_deg'][1]:.2f} | "
                f"{r['settle_1deg_s'][0]:.1f} {r['settle_1deg_s'][1]:.1f} | "
                f"{r['settle_3deg_s'][0]:.1f} {r['settle_3deg_s'][1]:.1f}"
            )
        _plot(trajectories)
        results["servo"] = rows
    if args.only in (None, "mechanisms"):
        results["mechanisms"] = section_mechanisms()
    if args.only in (None, "wrong"):
        results["wrong_matches"] = section_wrong_matches(model, gt, scene)
    if args.only in (None, "occlusion"):
        results["occlusion"] = section_occlusion(model, scene)
    if args.only in (None, "latency"):
        results["latency"] = section_latency(model)
    if args.only in (None, "image"):
        results["image"] = section_image()
    if args.only in (None, "outside"):
        results["outside"] = section_outside()
    from bench_meta import provenance  # (tools/ is on the path of a script run from it)

    results["meta"] = provenance(time.time() - t0)
    out = ROOT / "runs" / "bench"
    out.mkdir(parents=True, exist_ok=True)
    (out / f"servo{'-' + args.only if args.only else ''}.json").write_text(json.dumps(results, indent=1))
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
