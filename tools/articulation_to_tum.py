"""Convert Sturm et al.'s articulation logs to TUM trajectories, one file per log.

    .venv/bin/python tools/articulation_to_tum.py ../shared/realdata/articulation/{*.txt,*.log} --out runs/articulation

A log has one pose a line, ``x y z qx qy qz qw`` (``door.txt`` and ``drawer.txt`` add the part's
width and height, which are dropped), no time stamps; the recordings were made at about 30 Hz,
so pose i is given the time i / 30 s. Each log becomes ``OUT/NAME.txt`` for
``obik-identify --poses``.
"""

from __future__ import annotations

import argparse
import pathlib
import sys

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from obik_vision.errors import InputError  # noqa: E402
from obik_vision.io.poses import read_articulation_log, write_tum_trajectory  # noqa: E402

RATE_HZ = 30.0  # the logs' frame rate (Sturm et al.'s recordings)


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("logs", nargs="+", type=pathlib.Path)
    p.add_argument("--out", required=True, type=pathlib.Path)
    args = p.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    try:
        for log in args.logs:
            t, q = read_articulation_log(log)
            write_tum_trajectory(args.out / f"{log.stem}.txt", np.arange(len(t)) / RATE_HZ, t, q)
            print(f"{log} -> {args.out / (log.stem + '.txt')}: {len(t)} poses")
    except InputError as exc:
        print(f"articulation_to_tum: {exc}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
