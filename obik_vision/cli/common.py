"""What every command shares: viewer flags, argument types, logging, progress bars, error handling."""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import logging
import math
import pathlib
import shlex
import signal
import sys
import threading
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, TypeVar

from tqdm import tqdm

from obik_vision.errors import InputError, ObikError, Terminated
from obik_vision.io.common import IMAGE_SIDE_MAX, IMAGE_SIDE_MIN, check_not_an_input, check_output_file, user_path

if TYPE_CHECKING:
    from obik_vision.viz.rerun_viz import Viz

T = TypeVar("T")
log = logging.getLogger("obik_vision")

# -- argument types: every number a command takes is checked where it is parsed -------------------


def _number(text: str, kind: type) -> float | int:
    try:
        value = kind(text)
    except ValueError:
        what = "an integer" if kind is int else "a number"
        raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}") from None
    if kind is float and not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"expected a finite number, got {text!r}")
    return value


def int_range(low: int, high: int | None = None) -> Callable[[str], int]:
    """An argparse type: an integer in [low, high]."""

    def parse(text: str) -> int:
        value = _number(text, int)
        if value < low or (high is not None and value > high):
            want = f"from {low} to {high}" if high is not None else f"{low} or more"
            raise argparse.ArgumentTypeError(f"expected an integer {want}, got {text!r}")
        return value

    parse.__name__ = "integer"
    return parse


def float_range(low: float, *, above: bool = False) -> Callable[[str], float]:
    """An argparse type: a finite number >= ``low`` (> ``low`` with ``above``)."""

    def parse(text: str) -> float:
        value = _number(text, float)
        if value < low or (above and value == low):
            raise argparse.ArgumentTypeError(
                f"expected a number {'above' if above else 'of at least'} {low:g}, got {text!r}"
            )
        return value

    parse.__name__ = "number"
    return parse


positive_int = int_range(1)
nonneg_int = int_range(0)
image_side = int_range(IMAGE_SIDE_MIN, IMAGE_SIDE_MAX)  # the simulated camera's image
positive_float = float_range(0.0, above=True)
nonneg_float = float_range(0.0)
seed = nonneg_int  # numpy's generators take seeds >= 0


def number_list(low: float | None = None, *, above: bool = False, infinite: bool = False) -> Callable[[str], str]:
    """An argparse type: comma-separated numbers (``0.5,0.5``), finite unless ``infinite`` allows
    ``inf``, each >= ``low`` (> with ``above``); the text itself is passed on."""

    def parse(text: str) -> str:
        for item in text.split(","):
            try:
                value = float(item)
            except ValueError:
                raise argparse.ArgumentTypeError(f"expected comma-separated numbers, got {text!r}") from None
            if math.isnan(value) or (math.isinf(value) and not (infinite and value > 0)):
                raise argparse.ArgumentTypeError(f"expected finite numbers, got {text!r}")
            if low is not None and (value < low or (above and value == low)):
                raise argparse.ArgumentTypeError(f"expected numbers {'above' if above else 'of at least'} {low:g}")
        return text

    parse.__name__ = "numbers"
    return parse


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


def options_from_args(cls: type[T], args: argparse.Namespace) -> T:
    """A stage's options dataclass from a command line whose destinations carry its field names."""
    return cls(**{f.name: getattr(args, f.name) for f in dataclasses.fields(cls)})


def command_line(prog: str) -> str:
    """The command as typed (its provenance in the files it writes)."""
    return shlex.join([prog, *sys.argv[1:]])


_QUIET = False


def progress(items: Iterable[T], total: int | None, desc: str) -> Iterable[T]:
    """A progress bar on stderr (off with ``--quiet`` or when stderr is not a terminal)."""
    return tqdm(items, total=total, desc=desc, unit="frame", disable=True if _QUIET else None, leave=False)


# -- outputs: never an input, never a surprise ------------------------------------------------------

OUTPUT_ARGS = ("out", "rrd")


def _named_paths(args: argparse.Namespace) -> list[pathlib.Path]:
    """Every existing file or folder named by an argument other than the outputs: the inputs."""
    found = []
    for key, value in vars(args).items():
        if key in OUTPUT_ARGS:
            continue
        for v in value if isinstance(value, list) else [value]:
            if isinstance(v, str) and v and pathlib.Path(v).exists():
                found.append(pathlib.Path(v))
    return found


def check_outputs(args: argparse.Namespace) -> None:
    """Before any work: ``--out`` and ``--rrd`` must not be (or hold) a path another argument names
    (a command never replaces its own input), ``--rrd`` must not be inside ``--out`` (which is
    replaced as a whole) nor an existing file without ``--overwrite``."""
    inputs = _named_paths(args)
    out, rrd = getattr(args, "out", None), getattr(args, "rrd", None)
    if out:
        check_not_an_input(out, inputs, "--out ")
    if rrd:
        if out:
            rrd_real, out_real = pathlib.Path(rrd).resolve(), pathlib.Path(out).resolve()
            if rrd_real == out_real or out_real in rrd_real.parents:
                raise InputError(f"--rrd {rrd}: is --out {out} or inside it (written as a whole); save it elsewhere")
        check_output_file(rrd, getattr(args, "overwrite", False), inputs)


# -- running a command ------------------------------------------------------------------------------


class _UsageError(Exception):
    """A command line argparse refuses."""


def _terminate(signum, frame) -> None:
    signal.signal(signum, signal.SIG_IGN)  # a second signal must not cut the clean-up short
    raise Terminated(signal.Signals(signum).name)


def os_error_line(exc: OSError) -> str:
    """An OS error as ``PATH: what`` (the path the user gave, not its staging name)."""
    what = exc.strerror or str(exc)
    if exc.filename is None:
        return what
    where = pathlib.Path(user_path(str(exc.filename)))
    with contextlib.suppress(ValueError):  # a path inside the current folder, as the user would write it
        where = where.relative_to(pathlib.Path.cwd()) if where.is_absolute() else where
    return f"{where}: {what}"


def run(
    prog: str,
    build: Callable[[], argparse.ArgumentParser],
    body: Callable[[argparse.Namespace], int | None],
    argv: Sequence[str] | None = None,
) -> int:
    """Parse, set up logging, run ``body``. Known errors (bad input, a file system that refuses a
    write, SIGTERM) become one line ``PROG: error: ...`` and exit code 1; staged output is
    removed on the way out. Anything else is a bug and shows its traceback."""
    global _QUIET
    parser = build()

    def usage_error(message: str):
        raise _UsageError(message)

    parser.error = usage_error  # one line and exit code 1, as for any other bad input
    try:
        args = parser.parse_args(argv)
    except _UsageError as exc:
        print(f"{prog}: error: {exc} (see {prog} --help)", file=sys.stderr)
        return 1
    _QUIET = bool(getattr(args, "quiet", False))
    level = logging.DEBUG if getattr(args, "verbose", False) else logging.WARNING if _QUIET else logging.INFO
    logging.basicConfig(level=level, format=f"{prog}: %(message)s", stream=sys.stderr, force=True)
    # signal handlers can be set only in the main thread (a command run from a worker thread keeps the defaults)
    handled = (signal.SIGTERM, signal.SIGHUP) if threading.current_thread() is threading.main_thread() else ()
    saved = {s: signal.signal(s, _terminate) for s in handled}
    try:
        check_outputs(args)
        return int(body(args) or 0)
    except ObikError as exc:
        print(f"{prog}: error: {exc}", file=sys.stderr)
        return 1
    except OSError as exc:
        print(f"{prog}: error: {os_error_line(exc)}; no output was written", file=sys.stderr)
        return 1
    except Terminated as exc:
        print(f"{prog}: error: terminated ({exc}); no output was written", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"{prog}: interrupted; no output was written", file=sys.stderr)
        return 130
    finally:
        for s, handler in saved.items():
            signal.signal(s, handler)
