"""What produced a benchmark's figures, for the JSON it writes (read by tools/benchmarks_doc.py).

from bench_meta import provenance          # in a script run as tools/bench_*.py
results["meta"] = provenance(seconds)
"""

from __future__ import annotations

import datetime
import pathlib
import shlex
import subprocess
import sys

ROOT = pathlib.Path(__file__).resolve().parents[1]


def _git(*args: str) -> str | None:
    try:
        out = subprocess.run(["git", *args], cwd=ROOT, capture_output=True, text=True, check=True)
    except (OSError, subprocess.CalledProcessError):
        return None
    return out.stdout.strip()


def provenance(seconds: float | None = None) -> dict:
    """The commit (``git rev-parse HEAD``; ``dirty`` when tracked files differ from it), the date
    (UTC, ISO 8601), the command line as run from the repository's root, and the run's length."""
    status = _git("status", "--porcelain", "--untracked-files=no")
    script = pathlib.Path(sys.argv[0]).resolve()
    try:
        script = script.relative_to(ROOT)
    except ValueError:
        pass
    return {
        "commit": _git("rev-parse", "HEAD"),
        "dirty": bool(status) if status is not None else None,
        "date": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        "command": shlex.join([".venv/bin/python", str(script), *sys.argv[1:]]),
        "seconds": None if seconds is None else round(float(seconds), 1),
    }
