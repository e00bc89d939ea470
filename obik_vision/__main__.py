"""``python -m obik_vision``: the commands, one line each (``COMMAND --help`` tells the rest)."""

from __future__ import annotations

import importlib
import importlib.metadata
import sys

from obik_vision import __version__


def commands() -> dict[str, str]:
    """Each console script of the package and the first line of its module's docstring."""
    scripts = importlib.metadata.distribution("obik-vision").entry_points.select(group="console_scripts")
    out = {}
    for ep in sorted(scripts, key=lambda e: e.name):
        doc = importlib.import_module(ep.module).__doc__ or ""
        # the docstring opens ``obik-x``: what it does.
        out[ep.name] = doc.strip().splitlines()[0].split(": ", 1)[-1].replace("``", "").rstrip(".")
    return out


def main() -> int:
    print(f"obik-vision {__version__}: a camera-only joint observer for articulated mechanisms\n")
    found = commands()
    width = max(map(len, found))
    for name, line in found.items():
        print(f"  {name:<{width}}  {line}")
    print("\nCOMMAND --help for its options and examples")
    return 0


if __name__ == "__main__":
    sys.exit(main())
