"""Benchmark of identification on long recordings made of short tracklets (identify.tracklets).

    .venv/bin/python tools/bench_long.py                       # T = 750, 1500, 3000; N = 20,000 at 3000
    .venv/bin/python tools/bench_long.py --frames 3000 --mechanisms chain2r
    .venv/bin/python tools/bench_long.py --tracks-per-frame 300 --frames 750 1500   # smaller, faster
    .venv/bin/python tools/bench_long.py --recordings 3r=/tmp/rec/3r900   # from pixels (see --help)
    .venv/bin/python tools/bench_long.py --noise d435 jitter --frames 750 --tracks-per-frame 300

Synthetic mechanisms in numpy (``sim.synthetic``): keypoints on every body under smooth joint
motion with Gaussian noise per axis, each keypoint's life cut into tracklets of 20 to 200 frames
with new ids, up to 10 frames apart (``sim.synthetic.tracklets_of``), as an image tracker loses and
finds its tracks. The number of tracklets grows with T at a fixed number live per frame, so the
time per frame shows how the cost grows with T. Every case runs in its own process: its peak
memory (``ru_maxrss``) holds the tracks themselves and everything identification adds.

The floor, measured in the same process before identification: one pass over the tracks that
computes every frame's centroid of the visible points (numpy, O(N T)); identification's CPU time
(``time.process_time``, which a loaded machine's other work does not inflate as it does the
wall clock) is printed as a multiple of it, which carries over between machines better than
seconds.

Scored against the truth: bodies (their number, and the adjusted Rand index of the tracklets in
bodies), joint types and structure (every true joint found between the bodies holding its
parent's and child's tracklets, with its type, and no other, and no body unidentified), and the
joint values' RMSE.

The noise (``--noise``, one case per kind):

- ``flat``: 1 mm per axis on every keypoint, given.
- ``d435``: a RealSense D435's depth error per axis (``c z^2``, c = 0.0025 / m / sqrt(3), over
  0.3 mm; tests/test_noise_model.py's), and a static background as large as one body, its
  points receding from the mechanism's depth (1.5 m) to twice it: 3.2 mm a coordinate at the
  mechanism, 13 mm at the far points; no noise given (estimated).
- ``jitter``: 0.3 mm per axis of each keypoint's own (given), and the base's points sharing one
  random offset a frame, 0.5 mm per axis (a depth frame's offset, a blurred frame's shift).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys

import numpy as np

MECHANISMS = ("chain2r", "chain3r", "rp", "tree", "random0", "random1")
NOISES = ("flat", "d435", "jitter")
# tests/test_noise_model.py's D435: c z^2 per axis over a lateral floor
_C_PER_AXIS, _FLOOR_M = 0.0025 / np.sqrt(3.0), 0.0003
_JITTER_M, _OWN_M = 0.0005, 0.0003

_CHILD = r"""
import json, resource, sys, time
import numpy as np
sys.path.insert(0, sys.argv[1])
from bench_long import make_case, score
name, n_frames, per_frame, seed, noise = sys.argv[2], int(sys.argv[3]), int(sys.argv[4]), int(sys.argv[5]), sys.argv[6]
world, tracks, keypoint, sigma = make_case(name, n_frames, per_frame, seed, noise)
held_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
c0 = time.process_time()
P, V = tracks.positions, tracks.visible
for k in range(P.shape[1]):
    P[V[:, k], k].mean(axis=0)
floor = time.process_time() - c0
from obik_vision.identify.pipeline import identify
t0, c0 = time.perf_counter(), time.process_time()
try:
    ident = identify(tracks, sigma)
    error = None
except Exception as exc:
    ident, error = None, str(exc)
dt, cpu = time.perf_counter() - t0, time.process_time() - c0
peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
out = {"mechanism": name, "noise": noise, "frames": n_frames, "tracklets": tracks.n_points,
       "live_per_frame": float(V.sum(axis=0).mean()), "mean_life": float(V.sum(axis=1).mean()),
       "identify_s": dt, "cpu_s": cpu, "floor_s": floor, "held_mb": held_mb, "peak_mb": peak_mb, "error": error}
if ident is not None:
    out.update(score(ident, world, keypoint))
print(json.dumps(out))
"""


def _joints(name: str, rng: np.random.Generator):
    """The joints of a named mechanism (``randomK``: 1-3 joints, types, parents and axes drawn)."""
    from obik_vision.sim.synthetic import SyntheticJoint

    def j(parent, kind, axis, pivot):
        a = np.asarray(axis, float)
        return SyntheticJoint(parent, kind, a / np.linalg.norm(a), np.asarray(pivot, float))

    fixed = {
        "chain2r": (j(0, "revolute", [0, 0, 1], [0, 0, 1.5]), j(1, "revolute", [0, 1, 0], [0.25, 0, 1.5])),
        "chain3r": (
            j(0, "revolute", [0, 1, 0], [0, 0, 1.5]),
            j(1, "revolute", [0, 1, 0], [0.3, 0, 1.5]),
            j(2, "revolute", [1, 0, 0], [0.6, 0, 1.5]),
        ),
        "rp": (j(0, "revolute", [0, 0, 1], [0, 0, 1.5]), j(1, "prismatic", [1, 0, 0], [0, 0, 0])),
        "tree": (
            j(0, "revolute", [0, 0, 1], [0, 0, 1.5]),
            j(1, "revolute", [0, 1, 0], [0.3, 0, 1.5]),
            j(1, "revolute", [1, 0, 0], [-0.3, 0, 1.5]),
        ),
    }
    if name in fixed:
        return fixed[name]
    n = int(rng.integers(1, 4))
    out = []
    for k in range(n):
        parent = int(rng.integers(0, k + 1))
        kind = "prismatic" if rng.random() < 0.3 else "revolute"
        pivot = np.array([0.3 * k * (1 if rng.random() < 0.5 else -1), 0.0, 1.5]) + rng.normal(0, 0.05, 3)
        out.append(j(parent, kind, rng.normal(size=3), pivot))
    return tuple(out)


def make_case(name: str, n_frames: int, per_frame: int, seed: int, noise: str = "flat"):
    """(world, tracklets, each tracklet's keypoint, the sigma given or None): ``per_frame``
    tracklets live per frame on average, over ``n_frames`` frames, the noise of the module's
    ``--noise`` kind."""
    from obik_vision.sim.synthetic import synthetic_world, tracklets_of

    rng = np.random.default_rng(seed)
    joints = _joints(name, np.random.default_rng(1000 + int(name[6:]) if name.startswith("random") else 0))
    n_bodies = len(joints) + 1
    # a tracklet lives 110 frames on average and the next one of its keypoint starts 5 later
    keypoints = int(np.ceil(per_frame * 115 / 110))
    per_body = -(-keypoints // n_bodies)
    if noise == "flat":
        world = synthetic_world(joints, per_body, n_frames, rng, sigma_m=0.001)
        sigma = 0.001
    elif noise == "d435":
        world, sigma = _with_background(synthetic_world(joints, per_body, n_frames, rng), per_body, rng), None
    else:
        world, sigma = _with_jitter(synthetic_world(joints, per_body, n_frames, rng, sigma_m=_OWN_M), rng), _OWN_M
    tracks, keypoint = tracklets_of(world, rng)
    return world, tracks, keypoint, sigma


def _with_background(world, n: int, rng: np.random.Generator):
    """``world`` (noise-free) with ``n`` static points receding from the mechanism's depth to
    twice it, on the base, and the D435's depth error per axis on every point."""
    from dataclasses import replace

    from obik_vision.sim.synthetic import DEFAULT_INTRINSICS

    t = world.tracks
    z0 = float(np.nanmedian(t.positions[..., 2]))
    z = rng.uniform(z0, 2 * z0, n)
    still = np.stack([rng.uniform(-0.4, 0.4, n) * z, rng.uniform(-0.3, 0.3, n) * z, z], axis=1)
    P = np.concatenate([t.positions, np.repeat(still[:, None], t.n_frames, axis=1)])
    P = P + rng.standard_normal(P.shape) * np.hypot(_FLOOR_M, _C_PER_AXIS * P[..., 2:3] ** 2)
    visible = np.concatenate([t.visible, np.ones((n, t.n_frames), bool)])
    P[~visible] = np.nan
    desc = np.concatenate([t.descriptors, rng.integers(0, 256, (n, t.descriptors.shape[1]), dtype=np.uint8)])
    tracks = replace(
        t, positions=P, visible=visible, pixels=DEFAULT_INTRINSICS.project(P).astype(np.float32), descriptors=desc
    )
    body = np.concatenate([world.body, np.zeros(n, np.int64)])
    return replace(world, tracks=tracks, body=body, points_ref=np.concatenate([world.points_ref, still]))


def _with_jitter(world, rng: np.random.Generator):
    """``world`` with its base's points sharing one random offset a frame, ``_JITTER_M`` per axis."""
    from dataclasses import replace

    from obik_vision.sim.synthetic import DEFAULT_INTRINSICS

    t = world.tracks
    shift = rng.standard_normal((1, t.n_frames, 3)) * _JITTER_M * (world.body == 0)[:, None, None]
    P = t.positions + shift
    return replace(world, tracks=replace(t, positions=P, pixels=DEFAULT_INTRINSICS.project(P).astype(np.float32)))


def score(ident, world, keypoint) -> dict:
    """Bodies, types, structure and joint RMSE of ``ident`` against ``world``'s truth."""
    from obik_vision.identify.clustering import adjusted_rand_index

    labels = ident.clustering.labels
    truth = world.body[keypoint]
    kept = labels >= 0
    n_true = len(world.joints) + 1
    # each found body's true body: the one most of its tracklets are on
    true_of = {b: int(np.bincount(truth[labels == b]).argmax()) for b in range(ident.clustering.n_bodies)}
    node = {0: None, **{b + 1: true_of[b] for b in true_of}}
    static = set(ident.structure.static_bodies)
    ground = {0} | {b + 1 for b in static}

    def true_node(n):
        return 0 if n in ground or node[n] == 0 else node[n]

    found = {(true_node(jt.parent), true_node(jt.child), jt.type) for jt in ident.structure.joints}
    wanted = {(jt.parent, k + 1, jt.type) for k, jt in enumerate(world.joints)}
    rmse = []
    for k in range(len(world.joints)):
        hits = [j for j, f in enumerate(ident.structure.joints) if true_node(f.child) == k + 1]
        if not hits:
            rmse.append(None)
            continue
        est = ident.trajectory.values[:, hits[0]]
        ref = ident.poses.reference_frame
        true_rel = world.values[:, k] - world.values[ref, k]
        errs = [np.nanmean((s * est - true_rel) ** 2) for s in (1.0, -1.0)]
        rmse.append(float(np.sqrt(min(errs))))
    return {
        "bodies": ident.clustering.n_bodies,
        "bodies_true": n_true,
        "ari": float(adjusted_rand_index(labels[kept], truth[kept])) if kept.any() else 0.0,
        "in_bodies": float(kept.mean()),
        # and no body left unidentified (a ground whose jitter reads as motion has no joint)
        "structure_ok": found == wanted
        and len(ident.structure.joints) == len(world.joints)
        and not ident.structure.unidentified,
        "kind": ident.structure.kind,
        "joints": [jt.type for jt in ident.structure.joints],
        "true_joints": [jt.type for jt in world.joints],
        "rmse": rmse,
    }


def run_case(name: str, n_frames: int, per_frame: int, seed: int, noise: str = "flat") -> dict:
    """One case in its own process (its own peak memory)."""
    here = os.path.dirname(os.path.abspath(__file__))
    proc = subprocess.run(
        [sys.executable, "-c", _CHILD, here, name, str(n_frames), str(per_frame), str(seed), noise],
        capture_output=True,
        text=True,
    )
    if proc.returncode != 0:
        raise SystemExit(proc.stderr)
    return json.loads(proc.stdout.strip().splitlines()[-1])


def _line(r: dict) -> str:
    head = (
        f"{r['mechanism']:8s} {r['noise']:6s} T={r['frames']:5d} N={r['tracklets']:6d} "
        f"({r['live_per_frame']:.0f} live/frame, "
        f"life {r['mean_life']:.0f}): {r['identify_s']:6.1f} s wall, {r['cpu_s']:6.1f} s CPU = "
        f"{r['cpu_s'] / r['floor_s']:5.0f} x floor ({r['floor_s']:.2f} s CPU), {1000 * r['cpu_s'] / r['frames']:5.1f} "
        f"ms CPU/frame, peak {r['peak_mb']:5.0f} MB "
        f"(tracks held {r['held_mb']:.0f} MB)"
    )
    if r["error"]:
        return head + f"\n    FAILED: {r['error']}"
    rm = ", ".join(
        "-" if e is None else (f"{np.degrees(e):.3f} deg" if t == "revolute" else f"{1000 * e:.3f} mm")
        for e, t in zip(r["rmse"], r["true_joints"])
    )
    return head + (
        f"\n    bodies {r['bodies']}/{r['bodies_true']} (ARI {r['ari']:.3f}, {100 * r['in_bodies']:.1f}% of tracklets "
        f"in bodies); structure {'right' if r['structure_ok'] else 'WRONG'}: {r['kind']} {r['joints']} "
        f"(true {r['true_joints']}); joint RMSE {rm}"
    )


def score_recording(folder: str, scene_name: str) -> dict:
    """Identify a recording's tracks (``FOLDER/tracks.npz`` of ``FOLDER/frames``, recorded with
    ``--segmentation``) as obik-identify does, and score it against its ground truth."""
    import pathlib
    import time

    from obik_vision.evaluate import evaluate_identification
    from obik_vision.identify.pipeline import identify
    from obik_vision.io.frames import FramesFolder
    from obik_vision.io.groundtruth import read_groundtruth
    from obik_vision.io.tracks import read_tracks
    from obik_vision.sim.scene import load_scene
    from obik_vision.tracking.evaluate import majority_body, track_bodies

    root = pathlib.Path(folder)
    tracks = read_tracks(root / "tracks.npz")
    frames = FramesFolder(root / "frames")
    seg = np.stack([frames.read_segmentation(k) for k in range(len(frames))])
    gt, scene = read_groundtruth(root / "frames" / "groundtruth.npz"), load_scene(scene_name)
    c0 = time.process_time()
    ident = identify(tracks)
    cpu = time.process_time() - c0
    s = evaluate_identification(
        ident, gt, scene, majority_body(track_bodies(tracks, seg)), tracks.visible.sum(axis=1) >= 2
    )
    return {
        "recording": folder,
        "frames": tracks.n_frames,
        "tracks": tracks.n_points,
        "cpu_s": cpu,
        "bodies": s.n_bodies,
        "bodies_true": s.n_bodies_true,
        "ari": s.ari,
        "structure_ok": s.structure_ok,
        "kind": ident.structure.kind,
        "joints": [j.type for j in ident.structure.joints],
        "rmse": s.joint_rmse.tolist(),
        "true_joints": [j.type for j in scene.joints],
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--frames", type=int, nargs="+", default=[750, 1500, 3000])
    p.add_argument("--mechanisms", nargs="+", default=list(MECHANISMS), choices=MECHANISMS)
    p.add_argument(
        "--tracks-per-frame",
        type=int,
        default=733,
        help="tracklets live per frame (default 733: N = 20,000 tracklets at T = 3000)",
    )
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--noise", nargs="+", default=["flat"], choices=NOISES, help="the noise of the cases (see above)")
    p.add_argument(
        "--recordings",
        nargs="+",
        metavar="SCENE=FOLDER",
        default=[],
        help="instead: score recordings from pixels (FOLDER/frames recorded with --segmentation, FOLDER/tracks.npz)",
    )
    args = p.parse_args()
    if args.recordings:
        for item in args.recordings:
            scene_name, folder = item.split("=", 1)
            r = score_recording(folder, scene_name)
            rm = ", ".join(
                "-" if not np.isfinite(e) else (f"{np.degrees(e):.3f} deg" if t == "revolute" else f"{1000 * e:.3f} mm")
                for e, t in zip(r["rmse"], r["true_joints"])
            )
            print(
                f"{scene_name} {folder}: {r['tracks']} tracks over {r['frames']} frames, {r['cpu_s']:.1f} s CPU; "
                f"bodies {r['bodies']}/{r['bodies_true']} (ARI {r['ari']:.3f}); structure "
                f"{'right' if r['structure_ok'] else 'WRONG'}: {r['kind']} {r['joints']}; joint RMSE {rm}",
                flush=True,
            )
        return
    rows = []
    for noise in args.noise:
        for name in args.mechanisms:
            for n_frames in args.frames:
                r = run_case(name, n_frames, args.tracks_per_frame, args.seed, noise)
                print(_line(r), flush=True)
                rows.append(r)
    ok = [r for r in rows if not r["error"] and r["bodies"] == r["bodies_true"] and r["structure_ok"]]
    print(f"\nright bodies and structure: {len(ok)} of {len(rows)}")
    print(_growth(rows))


def _growth(rows: list[dict]) -> str:
    """How the CPU time per frame grows with T, per mechanism: each length's against the
    shortest's (1 everywhere: linear in T at a fixed number of live tracklets)."""
    out = ["CPU time per frame against the shortest recording's (linear in T: 1.0):"]
    for name, noise in dict.fromkeys((r["mechanism"], r["noise"]) for r in rows):
        mine = sorted((r for r in rows if (r["mechanism"], r["noise"]) == (name, noise)), key=lambda r: r["frames"])
        base = mine[0]["cpu_s"] / mine[0]["frames"]
        out.append(
            f"  {name:8s} {noise:6s} "
            + ", ".join(f"T={r['frames']}: {r['cpu_s'] / r['frames'] / base:.2f}" for r in mine)
        )
    return "\n".join(out)


if __name__ == "__main__":
    main()
