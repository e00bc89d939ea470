"""Pipeline files (TOML): one run of the whole product, declared stage by stage.

A pipeline has the sections ``[record]``, ``[tracks]`` (with the settings of each method in
``[tracks.groundtruth]`` and ``[tracks.image]``, so that ``method`` alone switches), ``[identify]``
and optionally ``[servo]``, and the top-level keys ``name`` and ``description``. :data:`SECTIONS`
lists every key with its type and default; anything else (an unknown section or key, a wrong
type, a number out of its range, a missing required key) is one :class:`InputError` naming the
file and the key. Numbers are finite (``inf`` only where a key says so).

A pipeline is a file that may come from anyone, so what it names stays near it: ``name`` is a
plain name (the run folder ``runs/<name>``, never a path), and its paths are relative to the
pipeline file's folder and stay inside that folder or the one above it (a project's
``pipelines/`` beside its ``calib/`` and ``data/``: ``../calib/d435.json``). A ``--set`` override
is the user's own command line and may name any path.
"""

from __future__ import annotations

import math
import os
import pathlib
import re
import tomllib
from dataclasses import dataclass
from typing import Any

from obik_vision.errors import InputError
from obik_vision.io.common import IMAGE_SIDE_MAX, IMAGE_SIDE_MIN

REQUIRED = object()
PIPELINE_KEYS = {"name": "str", "description": "str"}


@dataclass(frozen=True)
class Key:
    """One pipeline key: its type, default, allowed values or range, and where it applies. The
    ranges are those of the commands the stages run (obik-record --width, ...), so a pipeline
    that reads is one its stages accept.

    ``kind``: ``"int"``, ``"float"``, ``"bool"``, ``"str"``, ``"path"`` (a string, resolved
    against the pipeline's folder) or ``"floats"`` (a number or a list of numbers).
    """

    kind: str
    default: Any = None
    choices: tuple[str, ...] | None = None
    minimum: float | None = None
    help: str = ""
    maximum: float | None = None
    above: bool = False  # strictly above the minimum
    infinite: bool = False  # "floats" only: +inf allowed (no limit)


SECTIONS: dict[str, dict[str, Key]] = {
    "record": {
        "scene": Key("str", help="a mechanism in data/ (or give model)"),
        "model": Key("path", help="any MJCF with actuators and hinge/slide joints (or give scene)"),
        "frames": Key("int", 100, minimum=2),
        "fps": Key("float", 30.0, minimum=0.0, above=True),
        "width": Key("int", 640, minimum=IMAGE_SIDE_MIN, maximum=IMAGE_SIDE_MAX),
        "height": Key("int", 480, minimum=IMAGE_SIDE_MIN, maximum=IMAGE_SIDE_MAX),
        "camera": Key("str", help="MJCF camera (default obik_camera, else the first, else one is placed)"),
        "excitation": Key("str", choices=("paper", "multisine", "still"), help="default: the scene's own"),
        "seed": Key("int", 0, minimum=0),
        "depth_noise": Key("path", help="a depth noise model, e.g. calib/d435.json"),
        "noise_seed": Key("int", 0, minimum=0),
        "segmentation": Key("bool", False, help="per-pixel body ids (scores image tracks against the truth)"),
    },
    "tracks": {
        "method": Key("str", REQUIRED, choices=("groundtruth", "image"), help="obik-gt-tracks or obik-track"),
    },
    "tracks.groundtruth": {
        "noise_mm": Key("float", 0.0, minimum=0.0, help="Gaussian noise per axis on the simulator's keypoints"),
        "seed": Key("int", 0, minimum=0),
    },
    "tracks.image": {
        "max_tracks": Key("int", 300, minimum=1),
        "min_distance": Key("int", 8, minimum=1, help="track spacing, pixels"),
        "depth_noise": Key(
            "path", help="the camera's depth noise for the tracker's tolerances (default: record.depth_noise)"
        ),
    },
    "identify": {
        "noise_mm": Key("float", minimum=0.0, above=True, help="keypoint noise sigma (else noise, else estimated)"),
        "noise": Key("path", help="a noise calibration (obik.noise/1)"),
        "refine": Key("bool", True),
        "report": Key("bool", True),
    },
    "servo": {
        "start": Key("floats", REQUIRED, help="the simulator's start joint values (rad, m)"),
        "goal": Key("floats", REQUIRED, help="the simulator's goal joint values"),
        "noise_mm": Key("float", 0.0, minimum=0.0),
        "eyes": Key(
            "str",
            "keypoints",
            choices=("keypoints", "image"),
            help="what the observer sees: the simulator's keypoints (with noise_mm), or the rendered image "
            "(the model's keypoints found and followed in it; the goal pose shown as an image)",
        ),
        "seconds": Key("float", 15.0, minimum=0.0, above=True),
        "kp": Key("floats", [1.0], minimum=0.0),
        "kd": Key("floats", [1.0, 0.5], minimum=0.0),
        "ki": Key("floats", [0.0], minimum=0.0),
        "limit": Key("floats", [math.inf], minimum=0.0, above=True, infinite=True),
        "seed": Key("int", 0, minimum=0),
    },
}
TOP_SECTIONS = tuple(s for s in SECTIONS if "." not in s)
REQUIRED_SECTIONS = ("record", "tracks", "identify")


@dataclass(frozen=True)
class Pipeline:
    """A checked pipeline: every key of every given section, defaults filled in, paths absolute.

    ``tracks`` holds ``method`` and the settings of both methods as ``tracks["groundtruth"]`` and
    ``tracks["image"]``; ``servo`` is ``None`` when the pipeline has no ``[servo]`` section.
    """

    path: pathlib.Path
    name: str
    description: str
    record: dict[str, Any]
    tracks: dict[str, Any]
    identify: dict[str, Any]
    servo: dict[str, Any] | None

    def input_paths(self) -> list[pathlib.Path]:
        """The pipeline file and every file it names: what a run reads, which its output must not replace."""

        def paths(v: Any) -> list[pathlib.Path]:
            if isinstance(v, pathlib.Path):
                return [v]
            if isinstance(v, dict):
                return [p for x in v.values() for p in paths(x)]
            return []

        return [self.path, *(p for s in TOP_SECTIONS for p in paths(getattr(self, s)))]

    def as_dict(self) -> dict[str, Any]:
        """The resolved settings (JSON-ready; paths as strings, infinities as "inf")."""

        def plain(v: Any) -> Any:
            if isinstance(v, pathlib.Path):
                return str(v)
            if isinstance(v, list):
                return [plain(x) for x in v]
            if isinstance(v, dict):
                return {k: plain(x) for k, x in v.items()}
            if isinstance(v, float) and not math.isfinite(v):
                return str(v)
            return v

        out: dict[str, Any] = {"name": self.name, "description": self.description, "file": str(self.path)}
        for s in TOP_SECTIONS:
            sec = getattr(self, s)
            if sec is not None:
                out[s] = plain(sec)
        return out


def parse_override(text: str) -> tuple[str, str, Any]:
    """``section.key=value`` from the command line (``tracks.image.max_tracks=200`` for a
    subsection); the value is read as TOML (``40``, ``true``, ``[0.1, 0.2]``, ``"x"``), or taken
    as a plain string when it is not TOML (``image``)."""
    head, eq, value = text.partition("=")
    section, dot, key = head.strip().rpartition(".")
    if not eq or not dot or not section or not key:
        raise InputError(f"--set {text}: expected SECTION.KEY=VALUE, e.g. record.frames=40")
    try:
        parsed = tomllib.loads(f"v = {value}")["v"]
    except tomllib.TOMLDecodeError:
        parsed = value.strip()
    return section, key.strip(), parsed


def read_pipeline(path: pathlib.Path | str, overrides: tuple[str, ...] = ()) -> Pipeline:
    """Read and check a pipeline file; ``overrides`` are ``section.key=value`` strings applied on top.

    Raises
    ------
    InputError
        One line naming the file (or the ``--set`` override) and the key at fault.
    """
    path = pathlib.Path(path)
    if not path.is_file():
        raise InputError(f"{path}: not found" if not path.exists() else f"{path}: not a file")
    try:
        doc = tomllib.loads(path.read_text())
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"{path}: cannot be read ({exc})") from exc
    except tomllib.TOMLDecodeError as exc:
        raise InputError(f"{path}: not valid TOML: {exc}") from exc
    overridden: set[str] = set()
    for text in overrides:
        section, key, value = parse_override(text)
        if section not in SECTIONS:
            raise InputError(f"--set {text}: unknown section [{section}] (known: {', '.join(SECTIONS)})")
        sec = doc
        for part in section.split("."):
            sec = sec.setdefault(part, {})
            if not isinstance(sec, dict):
                raise InputError(f"{path}: {section} must be a section [{section}], got a {_type_name(sec)}")
        sec[key] = value
        overridden.add(f"{section}.{key}")

    def where(name: str) -> str:
        return f"--set {name}" if name in overridden else f"{path}: {name}"

    for key, value in doc.items():
        if key in TOP_SECTIONS:
            if not isinstance(value, dict):
                raise InputError(f"{path}: {key} must be a section [{key}], got a {_type_name(value)}")
        elif key in PIPELINE_KEYS:
            if not isinstance(value, str):
                raise InputError(f"{path}: {key}: expected a string, got {_describe(value)}")
        else:
            what = f"section [{key}]" if isinstance(value, dict) else f"key {key}"
            known = ", ".join([*PIPELINE_KEYS, *(f"[{s}]" for s in TOP_SECTIONS)])
            raise InputError(f"{path}: unknown {what} (known: {known})")
    for s in REQUIRED_SECTIONS:
        if s not in doc:
            raise InputError(f"{path}: missing section [{s}]")
    base = path.resolve().parent
    sections = {s: _section(s, doc[s], base, where) if s in doc else None for s in TOP_SECTIONS}

    rec = sections["record"]
    if (rec["scene"] is None) == (rec["model"] is None):
        raise InputError(f"{path}: [record] needs exactly one of scene (a mechanism in data/) or model (an MJCF file)")
    ident = sections["identify"]
    if ident["noise_mm"] is not None and ident["noise"] is not None:
        raise InputError(f"{path}: [identify] takes noise_mm or noise, not both")
    name = check_run_name(f"{path}: name" if "name" in doc else f"{path}: the file name", doc.get("name", path.stem))
    return Pipeline(path, name, doc.get("description", ""), **sections)


def _section(name: str, values: dict, base: pathlib.Path, where) -> dict[str, Any]:
    """One section's settings, defaults filled in; its subsections (``[tracks.image]``) nested."""
    keys = SECTIONS[name]
    subs = {s.rpartition(".")[2]: s for s in SECTIONS if s.rpartition(".")[0] == name}
    for k, v in values.items():
        if k in subs:
            if not isinstance(v, dict):
                raise InputError(f"{where(f'{name}.{k}')}: must be a section [{subs[k]}], got {_describe(v)}")
        elif k not in keys:
            known = ", ".join([*keys, *(f"[{s}]" for s in subs.values())])
            raise InputError(f"{where(f'{name}.{k}')}: unknown key in [{name}] (known: {known})")
    out: dict[str, Any] = {}
    for k, spec in keys.items():
        if k not in values:
            if spec.default is REQUIRED:
                raise InputError(f"{where(f'{name}.{k}')}: missing (required in [{name}])")
            out[k] = spec.default
            continue
        label = where(f"{name}.{k}")
        out[k] = _value(label, values[k], spec, base, from_file=not label.startswith("--set "))
    for k, sub in subs.items():
        out[k] = _section(sub, values.get(k, {}), base, where)
    return out


def _value(where: str, v: Any, spec: Key, base: pathlib.Path, from_file: bool = True) -> Any:
    kind = spec.kind
    if kind == "bool":
        if not isinstance(v, bool):
            raise InputError(f"{where}: expected true or false, got {_describe(v)}")
        return v
    if kind in ("str", "path"):
        if not isinstance(v, str) or not v:
            raise InputError(f"{where}: expected a non-empty string, got {_describe(v)}")
        if spec.choices and v not in spec.choices:
            raise InputError(f"{where}: {v!r} is not one of {', '.join(spec.choices)}")
        if kind == "path":
            p = base / pathlib.Path(v).expanduser()
            if from_file:
                _check_near(where, v, base)
            if not p.exists():
                raise InputError(f"{where}: {p} not found (paths are relative to the pipeline's folder)")
            return p
        return v
    if kind == "floats":
        items = v if isinstance(v, list) else [v]
        if not items or not all(_is_number(x) for x in items):
            raise InputError(f"{where}: expected a number or a list of numbers, got {_describe(v)}")
        for x in items:
            _check_range(where, float(x), spec)
        return [float(x) for x in items]
    if kind == "int":
        if isinstance(v, bool) or not isinstance(v, int):
            raise InputError(f"{where}: expected an integer, got {_describe(v)}")
    elif kind == "float":
        if not _is_number(v):
            raise InputError(f"{where}: expected a number, got {_describe(v)}")
        v = float(v)
    _check_range(where, v, spec)
    return v


def _check_range(where: str, v: float, spec: Key) -> None:
    if isinstance(v, float) and not (math.isfinite(v) or (spec.infinite and v == math.inf)):
        raise InputError(f"{where}: expected a finite number, got {v}")
    if spec.minimum is not None and (v < spec.minimum or (spec.above and v == spec.minimum)):
        raise InputError(f"{where}: {v} is {'not above' if spec.above else 'below'} the minimum {spec.minimum:g}")
    if spec.maximum is not None and v > spec.maximum:
        raise InputError(f"{where}: {v} is above the maximum {spec.maximum:g}")


def _check_near(where: str, text: str, base: pathlib.Path) -> None:
    """A path written in a pipeline file: relative, and inside its folder or the one above."""
    if pathlib.Path(text).expanduser().is_absolute():
        raise InputError(f"{where}: {text} is an absolute path; a pipeline names files relative to its folder")
    target = pathlib.Path(os.path.normpath(base / text))
    if not (base.parent == target or base.parent in target.parents):
        raise InputError(
            f"{where}: {text} leads out of the pipeline's project ({base.parent}); "
            "a pipeline names files in its folder or the one above it"
        )


_PLAIN_NAME = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_.+-]{0,99}")


def check_run_name(where: str, name: str) -> str:
    """A run's name, which becomes the folder ``runs/<name>``: letters, digits and ``_ . + -``,
    not starting with a dot, at most 100 characters (never a path: no ``/``, no ``..``)."""
    if not _PLAIN_NAME.fullmatch(name):
        raise InputError(
            f"{where}: {name!r} is not a plain name (letters, digits, _ . + -, not starting with a dot; "
            "it names the run folder runs/<name>)"
        )
    return name


def _is_number(v: Any) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool)


def _type_name(v: Any) -> str:
    return {bool: "boolean", int: "integer", float: "number", str: "string", list: "list", dict: "table"}.get(
        type(v), type(v).__name__
    )


def _describe(v: Any) -> str:
    return f"{_type_name(v)} {v!r}" if not isinstance(v, dict) else "a table"
