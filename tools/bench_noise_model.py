"""Benchmark of the noise model in identification's tests: one sigma against the model, same data.

    .venv/bin/python tools/bench_noise_model.py              # 10 seeds a case (about 3 minutes)
    .venv/bin/python tools/bench_noise_model.py --seeds 3

- ``depth``: a two-revolute chain at 0.8 m before 40 static points receding to 1.6 m, every
  point with a D435's depth error per axis (``c z^2``, c = 0.0025 / m / sqrt(3), over 0.3 mm):
  0.97 mm a coordinate at the chain, 3.7 mm at the far points; joints swinging by 0.2 and 0.3 rad
  (multisine amplitude), no noise given (estimated).
- ``jitter``: tests/test_noise.py's chain, its static base's 12 points sharing a random offset a
  frame (0.25, 0.5, 1 mm per axis) over 0.3 mm of their own, the true 0.3 mm given.
- ``bound``: ground-truth keypoints of 3r (as tools/bench_identify.py simulates it, 150 frames,
  excitation seed 0; static points at 1.5-1.7 m, moving ones at 0.9-1.7 m) with the same depth
  error per axis, no noise given: each joint's RMSE over the true bound (the Cramer-Rao bound of
  the value relative to the reference frame, each keypoint weighed by its own noise) over the
  seeds whose bodies and structure are right; the offset-free RMSE (each joint's constant offset
  removed, as tools/bench_identify.py) over the true per-frame CRB, free of the reference frame's
  own draw (the model's bodies can choose another reference frame, which alone moves the first
  ratio by tens of percent); and the bound one sigma gives (the sigma identification reports,
  every keypoint alike) over the true.

Each case identified with the model off (``noise.min_depth_growth`` and ``noise.jitter_ratio``
out of reach: one sigma, as before the model) and on (the defaults). Right: three bodies, each
one true body's points, base-link1-link2 by revolute joints, the base static.
"""

from __future__ import annotations

import argparse
import pathlib
import sys
from dataclasses import replace

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tools"))


def _right(ident, body) -> bool:
    from tests.test_noise_model import _chain_found

    return _chain_found(ident, body) and ident.structure.static_bodies == (0,)


def _count(cases, settings) -> tuple[int, int]:
    """(right, cannot decide) over (tracks, sigma, true body) cases."""
    from obik_vision.errors import InputError
    from obik_vision.identify.pipeline import identify

    right = undecided = 0
    for tracks, sigma, body in cases:
        try:
            right += _right(identify(tracks, sigma, settings), body)
        except InputError:
            undecided += 1
    return right, undecided


def _relative(crb: np.ndarray, ref: int) -> np.ndarray:
    """(J,) the bound of values relative to frame ``ref``: RMS over frames of sqrt(CRB_k^2 + CRB_ref^2)."""
    return np.sqrt(np.nanmean(crb**2 + crb[ref] ** 2, axis=0))


def _bound_rows(seeds: int, settings_by_label: dict) -> None:
    """The ``bound`` section's rows (see the module)."""
    from bench_identify import _offset_free_rmse, _simulate

    from obik_vision.evaluate import cramer_rao_std, evaluate_identification
    from obik_vision.identify.noise import DepthNoise, NoiseModel
    from obik_vision.identify.pipeline import identify
    from obik_vision.sim.groundtruth import groundtruth_tracks
    from tests.test_noise_model import _C_PER_AXIS, _FLOOR_M

    scene, gt, intr = _simulate("3r", 0, 150)
    crb_true = cramer_rao_std(scene, gt, NoiseModel(_FLOOR_M, DepthNoise(_FLOOR_M, _C_PER_AXIS, (0.0, 0.0), 0)))
    crb1 = cramer_rao_std(scene, gt, 1.0)
    crb_k = np.sqrt(np.nanmean(crb_true**2, axis=0))
    ratios = {label: [] for label in settings_by_label}
    right = dict.fromkeys(settings_by_label, 0)
    exact = dict.fromkeys(settings_by_label, 0)
    for seed in range(seeds):
        rng = np.random.default_rng(seed)
        tracks = groundtruth_tracks(gt, intr, 0.0, rng)
        p = tracks.positions
        p = p + rng.standard_normal(p.shape) * np.hypot(_FLOOR_M, _C_PER_AXIS * p[..., 2:3] ** 2)
        tracks = replace(tracks, positions=p, pixels=intr.project(p).astype(np.float32))
        for label, settings in settings_by_label.items():
            ident = identify(tracks, None, settings)
            score = evaluate_identification(ident, gt, scene)
            exact[label] += score.bodies_ok and score.structure_ok and score.ari == 1.0
            if not (score.bodies_ok and score.structure_ok):
                continue
            right[label] += 1
            true = _relative(crb_true, ident.poses.reference_frame)
            one = _relative(ident.sigma_m * crb1, ident.poses.reference_frame)
            free = np.array([_offset_free_rmse(ident, gt, scene, t) for t in range(len(crb_k))]) / crb_k
            ratios[label].append((score.joint_rmse / true, one / true, free))
    for label in settings_by_label:
        rm = np.sqrt(np.nanmean(np.square([r[0] for r in ratios[label]]), axis=0))
        one = np.mean([r[1] for r in ratios[label]], axis=0)
        free = np.sqrt(np.nanmean(np.square([r[2] for r in ratios[label]]), axis=0))
        print(
            f"bound, 3r, {label} | bodies and structure right {right[label]}/{seeds} (and ARI 1.0 "
            f"{exact[label]}) | RMSE over the true bound (those right) "
            + " / ".join(f"{v:.2f}" for v in rm)
            + " | offset-free over the true CRB "
            + " / ".join(f"{v:.2f}" for v in free)
            + " | one sigma's bound over the true "
            + " / ".join(f"{v:.2f}" for v in one)
        )


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--seeds", type=int, default=10)
    args = p.parse_args()
    from obik_vision.identify.settings import DEFAULT_SETTINGS
    from tests.test_noise import _jittered_world
    from tests.test_noise_model import _near_chain_far_wall

    off = replace(DEFAULT_SETTINGS, noise=replace(DEFAULT_SETTINGS.noise, min_depth_growth=np.inf, jitter_ratio=np.inf))
    print(f"case | one sigma: right (cannot decide) | model: right (cannot decide) | of {args.seeds} seeds")
    for amp in (0.2, 0.3):
        cases = [(t, None, b) for t, b in (_near_chain_far_wall(s, amp) for s in range(args.seeds))]
        (r0, u0), (r1, u1) = _count(cases, off), _count(cases, DEFAULT_SETTINGS)
        print(f"depth, {amp} rad | {r0} ({u0}) | {r1} ({u1})")
    for mm in (0.25, 0.5, 1.0):
        body = np.repeat([0, 1, 2], 12)
        cases = [(_jittered_world(mm / 1000, s), 0.0003, body) for s in range(args.seeds)]
        (r0, u0), (r1, u1) = _count(cases, off), _count(cases, DEFAULT_SETTINGS)
        print(f"jitter, {mm} mm | {r0} ({u0}) | {r1} ({u1})")
    _bound_rows(args.seeds, {"one sigma": off, "model": DEFAULT_SETTINGS})


if __name__ == "__main__":
    main()
