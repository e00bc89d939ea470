"""What every format shares: schema strings, npz reading with clear errors, atomic output."""

from __future__ import annotations

import contextlib
import json
import math
import os
import pathlib
import re
import shutil
import tempfile
import zipfile
from collections.abc import Iterable, Iterator
from typing import Any

import numpy as np

from obik_vision.errors import InputError, OutputExistsError, SchemaError

_UMASK = os.umask(0)
os.umask(_UMASK)

FRAMES_SCHEMA = "obik.frames/1"
TRACKS_SCHEMA = "obik.tracks/1"
GROUNDTRUTH_SCHEMA = "obik.groundtruth/1"
COMMANDS_SCHEMA = "obik.commands/1"
# No camera makes images 65536 pixels a side: a larger size in a file is corruption (and would
# exhaust memory before anything else went wrong).
MAX_IMAGE_SIDE = 65535
# The simulated camera renders each frame in one offscreen buffer: 8192 pixels a side is within
# what OpenGL drivers guarantee (Mesa's llvmpipe allows 16384) and beyond any real camera's image.
IMAGE_SIDE_MIN, IMAGE_SIDE_MAX = 16, 8192


def check_schema(path: pathlib.Path | str, found: Any, expected: str) -> None:
    """Raise :class:`SchemaError` unless ``found`` is the schema string ``expected``."""
    if found != expected:
        what = "no schema" if found is None else f"schema {found!r}"
        raise SchemaError(f"{path}: has {what}, expected {expected!r}")


def read_json(path: pathlib.Path) -> dict:
    """A JSON object from ``path``, or one clear :class:`InputError`."""
    if not path.is_file():
        raise InputError(f"{path}: not found")
    try:
        value = json.loads(path.read_text())
    except (OSError, ValueError, RecursionError) as exc:  # ValueError: bad JSON, text or a 5000-digit number
        raise InputError(f"{path}: not valid JSON ({exc})") from exc
    if not isinstance(value, dict):
        raise InputError(f"{path}: expected a JSON object, got {type(value).__name__}")
    return value


def json_number(where: str, value: Any, minimum: float | None = None, above: bool = False) -> float:
    """``value`` of a JSON file as a finite number (not a boolean, not text), at least
    ``minimum`` (above it with ``above``); else an :class:`InputError` starting with ``where``."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise InputError(f"{where}: expected a finite number, got {value!r:.40}")
    number = float(value) if abs(value) <= 1e308 else math.inf  # float() of a 400-digit integer raises
    if not math.isfinite(number):
        raise InputError(f"{where}: expected a finite number, got {value!r:.40}")
    if minimum is not None and (number < minimum or (above and number == minimum)):
        raise InputError(f"{where}: expected a number {'above' if above else 'of at least'} {minimum:g}, got {value!r}")
    return number


def json_int(where: str, value: Any, minimum: int | None = None, maximum: int | None = None) -> int:
    """``value`` of a JSON file as an integer in [minimum, maximum] (not a boolean, not 2.5)."""
    if isinstance(value, bool) or not isinstance(value, int):
        raise InputError(f"{where}: expected an integer, got {value!r}")
    if (minimum is not None and value < minimum) or (maximum is not None and value > maximum):
        raise InputError(f"{where}: expected an integer from {minimum} to {maximum}, got {value!r}")
    return value


def check_times(where: str, times: np.ndarray) -> np.ndarray:
    """(T,) float64 seconds, refused unless finite and strictly increasing: each frame is later
    than the one before (velocities and gaps divide by the differences)."""
    if not (np.isfinite(times).all() and (np.diff(times) > 0).all()):
        raise InputError(f"{where}: time stamps must be finite and strictly increasing (seconds, one per frame)")
    return times


def read_npz(path: pathlib.Path | str, schema: str, keys: tuple[str, ...]) -> dict[str, np.ndarray]:
    """Load an ``.npz`` of ``schema``, checking that ``keys`` are all there."""
    path = pathlib.Path(path)
    if not path.is_file():
        raise InputError(f"{path}: not found")
    try:
        with np.load(path, allow_pickle=False) as npz:
            data = {k: npz[k] for k in npz.files}
    except (OSError, ValueError, zipfile.BadZipFile, EOFError) as exc:
        raise InputError(f"{path}: not a readable .npz file ({exc})") from exc
    found = str(data["schema"]) if "schema" in data else None
    check_schema(path, found, schema)
    missing = [k for k in keys if k not in data]
    if missing:
        raise InputError(f"{path}: missing array(s) {', '.join(missing)}")
    return data


def write_npz(path: pathlib.Path | str, schema: str, **arrays: Any) -> None:
    """Write an ``.npz`` atomically (to a staging file beside it, then renamed into place)."""
    with StagedFile(path) as tmp, tmp.open("wb") as fh:
        np.savez_compressed(fh, schema=np.array(schema), **arrays)


def write_json(path: pathlib.Path, value: dict) -> None:
    """Write a JSON file atomically (a reader never sees half of it)."""
    with StagedFile(path) as tmp:
        tmp.write_text(json.dumps(value, indent=2) + "\n")


# -- output safety -------------------------------------------------------------------------------
#
# An output appears complete or not at all: it is written to a staging path beside it,
# ``.NAME.PID.XXXXXXXX.partial``, and renamed into place when complete; on any error or signal the
# staging is removed. The writer's process id is in the name so that the next run can tell the
# staging of a killed run (its process is gone) from that of a run still at work, and remove it.

_STAGING = ".partial"


def _staging_prefix(path: pathlib.Path) -> str:
    return f".{path.name}.{os.getpid()}."


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except (PermissionError, OverflowError):
        return True  # another user's process (or no pid at all: leave it)
    return True


def remove_stale_staging(path: pathlib.Path | str) -> None:
    """Remove the staging of ``path`` left beside it by runs that were killed (their process is gone)."""
    path = pathlib.Path(os.path.abspath(path))
    head = f".{path.name}."
    try:
        entries = list(path.parent.iterdir())
    except OSError:
        return
    for entry in entries:
        rest = entry.name[len(head) :] if entry.name.startswith(head) else ""
        pid, _, tail = rest.partition(".")
        if not (pid.isdigit() and tail.endswith(_STAGING) and "." not in tail[: -len(_STAGING)]):
            continue
        if _alive(int(pid)):
            continue
        if entry.is_dir() and not entry.is_symlink():
            shutil.rmtree(entry, ignore_errors=True)
        else:
            with contextlib.suppress(OSError):
                entry.unlink()


def user_path(text: str) -> str:
    """``text`` with staging names (``.NAME.PID.XXXXXXXX.partial``) put back as the ``NAME`` the user gave."""
    return _STAGING_RE.sub(lambda m: m["name"], text)


_STAGING_RE = re.compile(r"\.(?P<name>[^/]+?)\.\d+\.[a-z0-9_]{8}\.partial")


def _make_parents(folder: pathlib.Path) -> list[pathlib.Path]:
    """Create ``folder`` and its missing parents; the ones created, deepest first."""
    missing = []
    p = folder
    while not p.exists() and p != p.parent:
        missing.append(p)
        p = p.parent
    folder.mkdir(parents=True, exist_ok=True)
    return missing


def _remove_empty(folders: list[pathlib.Path]) -> None:
    for f in folders:
        with contextlib.suppress(OSError):
            f.rmdir()


class StagedFile:
    """A file path that appears at ``path`` complete or not at all (an existing ``path`` replaced).

    ``tmp`` is a staging path beside ``path`` for the caller to write; :meth:`commit` renames it
    into place, :meth:`discard` removes it (with any folders made for it). As a context manager
    it yields ``tmp`` and commits when the block ends without error, discards otherwise.
    """

    def __init__(self, path: pathlib.Path | str) -> None:
        self.path = pathlib.Path(path)
        self._created = _make_parents(self.path.parent)
        try:
            remove_stale_staging(self.path)
            fd, name = tempfile.mkstemp(prefix=_staging_prefix(self.path), suffix=_STAGING, dir=self.path.parent)
            os.close(fd)
            self.tmp = pathlib.Path(name)
            os.chmod(self.tmp, 0o666 & ~_UMASK)  # mkstemp makes it private; give it the usual mode
        except BaseException:
            _remove_empty(self._created)
            raise

    def commit(self) -> None:
        try:
            os.replace(self.tmp, self.path)
        except BaseException:
            self.discard()
            raise

    def discard(self) -> None:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(self.tmp)
        _remove_empty(self._created)

    def __enter__(self) -> pathlib.Path:
        return self.tmp

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.commit()
            return
        self.discard()
        named_os_error(exc, self.path)


def named_os_error(exc: BaseException | None, path: pathlib.Path) -> None:
    """Raise an OS error that names no file (a write to an open file failed: the disk is full)
    again naming ``path``, the output it was writing; anything else is left to propagate."""
    if isinstance(exc, OSError) and exc.filename is None:
        raise OSError(exc.errno, exc.strerror or str(exc), str(path)) from exc


def _resolved(path: pathlib.Path | str) -> pathlib.Path:
    return pathlib.Path(os.path.realpath(path))


def _within(inner: pathlib.Path, outer: pathlib.Path) -> bool:
    return inner == outer or outer in inner.parents


def _same(a: pathlib.Path, b: pathlib.Path) -> bool:
    try:
        return os.path.samefile(a, b)
    except OSError:
        return _resolved(a) == _resolved(b)


def _protected() -> list[tuple[pathlib.Path, str]]:
    """Folders an output folder must never replace or hold, and what each is."""
    package = pathlib.Path(__file__).resolve().parents[1]  # its scenes, pipelines and calib/ included
    return [
        (_resolved(os.getcwd()), "the current folder"),
        (_resolved(pathlib.Path.home()), "your home folder"),
        (package, "obik-vision's own files"),
    ]


def check_not_an_input(path: pathlib.Path | str, inputs: Iterable[pathlib.Path | str], what: str = "") -> None:
    """Refuse an output ``path`` that is one of ``inputs``, a folder holding one, or an existing
    part of an input folder: writing it would replace the command's own input. (A new file in an
    input folder replaces nothing.)"""
    path = pathlib.Path(path)
    real = _resolved(path)
    for given in inputs:
        given = pathlib.Path(given)
        if not given.exists():
            continue
        if path.exists() and _same(path, given):
            raise InputError(f"{what}{path}: is an input of this command ({given}); write the output elsewhere")
        if _within(_resolved(given), real):
            raise InputError(f"{what}{path}: holds {given}, an input of this command; write the output elsewhere")
        if path.exists() and _within(real, _resolved(given)):
            raise InputError(f"{what}{path}: is part of {given}, an input of this command; write the output elsewhere")


def _check_writable(path: pathlib.Path) -> None:
    """Fail before any work where ``path`` cannot be created: under a file, or in a folder that
    cannot be written (a read-only or virtual file system, no permission)."""
    p = pathlib.Path(os.path.abspath(path)).parent
    while not p.exists() and p != p.parent:
        p = p.parent
    if not p.is_dir():
        raise InputError(f"{path}: {p} is a file, not a folder")
    try:
        fd, probe = tempfile.mkstemp(prefix=".obik-write-test.", dir=p)
    except OSError as exc:
        raise InputError(f"{path}: cannot write in {p} ({exc.strerror})") from exc
    os.close(fd)
    os.unlink(probe)


def check_output_file(
    path: pathlib.Path | str, overwrite: bool, inputs: Iterable[pathlib.Path | str] = ()
) -> pathlib.Path:
    """Fail early, before any work, where the file ``path`` cannot or must not be written: it
    exists and ``overwrite`` is off, it is a folder or not a regular file, it is one of
    ``inputs``, or its folder cannot be written."""
    path = pathlib.Path(path)
    if path.name in ("", ".", ".."):
        raise InputError(f"{path}: expected a file path")
    if path.exists() or path.is_symlink():
        if path.is_dir():
            raise InputError(f"{path}: is a folder, expected a file path")
        if path.exists() and not path.is_file():
            raise InputError(f"{path}: is not a regular file (a device or a pipe); expected a file path")
        if not overwrite:
            raise OutputExistsError(f"{path}: already exists (give --overwrite to replace it)")
    check_not_an_input(path, inputs)
    _check_writable(path)
    return path


def check_output_dir(
    path: pathlib.Path | str, overwrite: bool, inputs: Iterable[pathlib.Path | str] = ()
) -> pathlib.Path:
    """Fail early, before any work, if the folder ``path`` already holds something (and
    ``overwrite`` is off), must not be replaced (it holds the current folder, your home folder,
    the program's own files or one of ``inputs``), or cannot be written."""
    path = pathlib.Path(path)
    if path.is_symlink():
        raise InputError(f"{path}: is a symbolic link; give the folder itself")
    if path.exists() and not path.is_dir():
        raise InputError(f"{path}: exists and is not a folder")
    real = _resolved(path)
    for folder, what in _protected():
        if _within(folder, real):
            raise InputError(f"{path}: holds {what} ({folder}); give a folder of its own for the output")
    if real == pathlib.Path(real.anchor):
        raise InputError(f"{path}: is the root of the file system; give a folder of its own for the output")
    if path.is_dir() and any(path.iterdir()) and not overwrite:
        raise OutputExistsError(f"{path}: already holds files (give --overwrite to replace them)")
    check_not_an_input(path, inputs)
    _check_writable(path)
    return path


@contextlib.contextmanager
def staged_dir(
    path: pathlib.Path | str, overwrite: bool, inputs: Iterable[pathlib.Path | str] = ()
) -> Iterator[pathlib.Path]:
    """A folder that appears at ``path`` complete or not at all.

    Yields a staging folder beside ``path``; on success it replaces ``path`` (which must be
    empty or absent unless ``overwrite``), on any error or signal it is deleted, with any parent
    folders made for it. The staging of earlier runs that were killed is removed first.
    """
    inputs = tuple(inputs)
    given = check_output_dir(path, overwrite, inputs)
    path = pathlib.Path(os.path.abspath(given))
    created: list[pathlib.Path] = []
    stage = old = None
    try:
        created = _make_parents(path.parent)
        remove_stale_staging(path)
        stage = pathlib.Path(tempfile.mkdtemp(prefix=_staging_prefix(path), suffix=_STAGING, dir=path.parent))
        os.chmod(stage, 0o777 & ~_UMASK)
        yield stage
        check_output_dir(given, overwrite, inputs)
        if path.exists():  # the old folder is moved aside, then the new one in: one of them is always in place
            old = pathlib.Path(tempfile.mkdtemp(prefix=_staging_prefix(path), suffix=_STAGING, dir=path.parent))
            os.replace(path, old)
        os.replace(stage, path)
        stage = None
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
    except BaseException as exc:
        if old is not None and not path.exists():
            with contextlib.suppress(OSError):  # interrupted between the two renames: the old output back
                os.replace(old, path)
        if stage is not None:
            shutil.rmtree(stage, ignore_errors=True)
        _remove_empty(created)
        named_os_error(exc, pathlib.Path(given))
        raise
