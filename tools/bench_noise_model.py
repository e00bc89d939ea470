"""Benchmark of the noise model in identification's tests: one sigma against the model, same data.

    .venv/bin/python tools/bench_noise_model.py              # 10 seeds a case (about 3 minutes)
    .venv/bin/python tools/bench_noise_model.py --seeds 3

- ``depth``: a two-revolute chain at 0.8 m before 40 static points receding to 1.6 m, every
  point with a D435's depth error per axis (``c z^2``, c = 0.0025 / m / sqrt(3), over 0.3 mm):
  0.97 mm a coordinate at the chain, 3.7 mm at the far points; joints swinging by 0.2 and 0.3 rad
  (multisine amplitude), no noise given (estimated).
- ``jitter``: tests/test_noise.py's chain, its static base's 12 points sharing a random offset a
  frame (0.25, 0.5, 1 mm per axis) over 0.3 mm of their own, the true 0.3 mm given.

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


if __name__ == "__main__":
    main()
