"""What every format shares: schema strings, npz reading with clear errors, atomic output."""

from __future__ import annotations

import contextlib
import json
import os
import pathlib
import shutil
import tempfile
import zipfile
from collections.abc import Iterator
from typing import Any

import numpy as np

from obik_vision.errors import InputError, OutputExistsError, SchemaError

_UMASK = os.umask(0)
os.umask(_UMASK)

FRAMES_SCHEMA = "obik.frames/1"
TRACKS_SCHEMA = "obik.tracks/1"
GROUNDTRUTH_SCHEMA = "obik.groundtruth/1"
COMMANDS_SCHEMA = "obik.commands/1"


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
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise InputError(f"{path}: not valid JSON ({exc})") from exc
    if not isinstance(value, dict):
        raise InputError(f"{path}: expected a JSON object, got {type(value).__name__}")
    return value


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
    """Write an ``.npz`` atomically (to a temporary file, then renamed into place)."""
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".partial", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            np.savez_compressed(fh, schema=np.array(schema), **arrays)
        os.chmod(tmp, 0o666 & ~_UMASK)  # mkstemp makes it private; give it the usual mode
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def write_json(path: pathlib.Path, value: dict) -> None:
    path.write_text(json.dumps(value, indent=2) + "\n")


def check_output_file(path: pathlib.Path | str, overwrite: bool) -> pathlib.Path:
    """Fail early, before any work, if ``path`` exists and ``overwrite`` is off."""
    path = pathlib.Path(path)
    if path.exists() and not overwrite:
        raise OutputExistsError(f"{path}: already exists (give --overwrite to replace it)")
    if path.is_dir():
        raise InputError(f"{path}: is a folder, expected a file path")
    return path


def check_output_dir(path: pathlib.Path | str, overwrite: bool) -> pathlib.Path:
    """Fail early, before any work, if the folder ``path`` already holds something."""
    path = pathlib.Path(path)
    if path.exists() and not path.is_dir():
        raise InputError(f"{path}: exists and is not a folder")
    if path.is_dir() and any(path.iterdir()) and not overwrite:
        raise OutputExistsError(f"{path}: already holds files (give --overwrite to replace them)")
    return path


@contextlib.contextmanager
def staged_dir(path: pathlib.Path | str, overwrite: bool) -> Iterator[pathlib.Path]:
    """A folder that appears at ``path`` complete or not at all.

    Yields a staging folder beside ``path``; on success it replaces ``path`` (which must be
    empty or absent unless ``overwrite``), on any error it is deleted.
    """
    path = check_output_dir(path, overwrite)
    path.parent.mkdir(parents=True, exist_ok=True)
    stage = pathlib.Path(tempfile.mkdtemp(prefix=f".{path.name}.", suffix=".partial", dir=path.parent))
    os.chmod(stage, 0o777 & ~_UMASK)
    try:
        yield stage
        check_output_dir(path, overwrite)
        if path.exists():
            shutil.rmtree(path)
        os.replace(stage, path)
    except BaseException:
        shutil.rmtree(stage, ignore_errors=True)
        raise
