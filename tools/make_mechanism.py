"""Write the random mechanism of a seed as an MJCF file, and say how to record it.

    .venv/bin/python tools/make_mechanism.py 7 --out runs/mech7.xml
    obik-record --model runs/mech7.xml --width 1280 --height 720 --out runs/mech7/frames ...

The mechanism, its camera and its colour camera's effects are in the file
(obik_vision.sim.random_mechanism); the image size and the D435 depth model it was drawn with
are options of the recording, printed as the obik-record command to use.
"""

from __future__ import annotations

import argparse
import pathlib
import shlex
import sys

from obik_vision.sim.random_mechanism import D435_MODEL, generate


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("seed", type=int, help="the mechanism's seed (0 or more)")
    p.add_argument("--out", required=True, help="the MJCF file to write")
    p.add_argument("--overwrite", action="store_true", help="replace an existing file")
    args = p.parse_args(argv)
    out = pathlib.Path(args.out)
    if args.seed < 0:
        print(f"make_mechanism: seed must be 0 or more, got {args.seed}", file=sys.stderr)
        return 1
    if out.exists() and not args.overwrite:
        print(f"make_mechanism: {out} exists (give --overwrite to replace it)", file=sys.stderr)
        return 1
    mech = generate(args.seed)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(mech.xml)
    record = ["obik-record", "--model", str(out), "--width", str(mech.width), "--height", str(mech.height)]
    if mech.depth_noise:
        record += ["--depth-noise", str(D435_MODEL)]
    record += ["--out", str(out.with_suffix("")) + "-frames"]
    print(
        f"wrote {out}: {mech.kind} of {len(mech.links)} joints ({', '.join(mech.joint_types)}), "
        f"thinnest link {mech.min_link_px:.0f} px at {mech.width}x{mech.height}"
    )
    print("record it with: " + shlex.join(record))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
