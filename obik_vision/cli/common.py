"""What every command shares: viewer flags, logging, progress bars, and error handling."""

from __future__ import annotations

import argparse
import logging
import shlex
import sys
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, TypeVar

from tqdm import tqdm

from obik_vision.errors import ObikError

if TYPE_CHECKING:
    from obik_vision.viz.rerun_viz import Viz

T = TypeVar("T")
log = logging.getLogger("obik_vision")


def add_viewer_args(parser: argparse.ArgumentParser) -> None:
    """The same rerun flags on every command."""
    g = parser.add_argument_group("rerun viewer")
    g.add_argument("--rrd", metavar="PATH", help="save the rerun recording to PATH (open with: rerun PATH)")
    g.add_argument("--spawn", action="store_true", help="start a rerun viewer and stream to it")
    g.add_argument(
        "--connect", nargs="?", const="", metavar="URL", help="stream to a running rerun viewer (default URL if none)"
    )


def add_common_args(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--overwrite", action="store_true", help="replace existing output")
    parser.add_argument("-q", "--quiet", action="store_true", help="only warnings and errors, no progress bar")
    parser.add_argument("-v", "--verbose", action="store_true", help="debug messages")
    add_viewer_args(parser)


@dataclass(frozen=True)
class Viewer:
    """A command's viewer flags: where its own rerun recording goes (nowhere by default)."""

    rrd: str | None = None
    spawn: bool = False
    connect: str | None = None

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> Viewer:
        return cls(rrd=args.rrd, spawn=args.spawn, connect=args.connect)


def open_viz(viz: Viz | Viewer | None, name: str) -> Viz:
    """The recording a stage logs into, for a ``with`` block: ``viz`` itself when it is one (a
    stage of obik-run: a part of the run's recording, which the stage leaves open), else one
    opened now from the viewer flags (none given: a no-op), finished when the block ends."""
    from obik_vision.viz.rerun_viz import Viz

    if isinstance(viz, Viz):
        return viz
    v = viz or Viewer()
    return Viz(rrd=v.rrd, spawn=v.spawn, connect=v.connect, name=name)


def command_line(prog: str) -> str:
    """The command as typed (its provenance in the files it writes)."""
    return shlex.join([prog, *sys.argv[1:]])


_QUIET = False


def progress(items: Iterable[T], total: int | None, desc: str) -> Iterable[T]:
    """A progress bar on stderr (off with ``--quiet`` or when stderr is not a terminal)."""
    return tqdm(items, total=total, desc=desc, unit="frame", disable=True if _QUIET else None, leave=False)


def run(
    prog: str,
    build: Callable[[], argparse.ArgumentParser],
    body: Callable[[argparse.Namespace], int | None],
    argv: Sequence[str] | None = None,
) -> int:
    """Parse, set up logging, run ``body``; known errors become one line and exit code 1."""
    global _QUIET
    args = build().parse_args(argv)
    _QUIET = bool(getattr(args, "quiet", False))
    level = logging.DEBUG if getattr(args, "verbose", False) else logging.WARNING if _QUIET else logging.INFO
    logging.basicConfig(level=level, format=f"{prog}: %(message)s", stream=sys.stderr, force=True)
    try:
        return int(body(args) or 0)
    except ObikError as exc:
        print(f"{prog}: error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"{prog}: interrupted; no output was written", file=sys.stderr)
        return 130
