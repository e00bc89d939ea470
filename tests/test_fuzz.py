"""Property-based tests of the readers: a malformed file gives InputError, never another exception.

Each reader gets a valid file made here, then mutated by hypothesis (a field replaced by any
JSON value or any array, a field removed, bytes cut, flipped or overwritten), and must either
refuse it with :class:`InputError` or return something that keeps the format's rules. The
examples are derandomized so that CI sees the same ones every run; HYPOTHESIS_PROFILE=long
searches further with fresh random examples.
"""

from __future__ import annotations

import copy
import json
import math
import os
import pathlib
import shutil
import struct

import cv2
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from obik_vision.camera import CameraIntrinsics, RGBDFrame
from obik_vision.errors import InputError
from obik_vision.io.frames import FramesFolder, FramesWriter
from obik_vision.io.model import (
    mechanism_from,
    read_depth_coefficient,
    read_depth_noise,
    read_model,
    read_noise_calibration,
    write_model,
)
from obik_vision.io.pipeline import read_pipeline
from obik_vision.io.tracks import read_tracks, write_tracks
from obik_vision.resources import CALIB_DIR

from .helpers import chain_world
from .rosbag_synth import synthetic_bag

settings.register_profile(
    "ci",
    max_examples=60,
    deadline=None,
    derandomize=True,
    database=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)
settings.register_profile("long", parent=settings.get_profile("ci"), max_examples=1000, derandomize=False)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))

# any JSON value: what a hand-edited or corrupted file may hold where a field should be
json_values = st.recursive(
    st.none()
    | st.booleans()
    | st.integers(min_value=-(10**30), max_value=10**30)
    | st.floats(allow_nan=True, allow_infinity=True)
    | st.text(max_size=12),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=6), inner, max_size=4),
    max_leaves=12,
)


def _write_json(path: pathlib.Path, doc) -> None:
    path.write_text(json.dumps(doc, allow_nan=True))


def _refuses_or_reads(read, *args):
    """``read(*args)``: InputError is a pass; any other exception fails the test. The result or None."""
    try:
        return read(*args)
    except InputError:
        return None


def _mutate(doc: dict, data, keys) -> dict:
    """``doc`` with one of ``keys`` (a path of keys and list indices) removed or set to any JSON value."""
    doc = copy.deepcopy(doc)
    where = data.draw(st.sampled_from(keys), label="field")
    parent = doc
    for k in where[:-1]:
        parent = parent[k]
    if data.draw(st.booleans(), label="remove"):
        if isinstance(parent, dict):
            parent.pop(where[-1], None)
        else:
            parent[where[-1]] = None
    else:
        parent[where[-1]] = data.draw(json_values, label="value")
    return doc


def _leaves(doc, prefix=()) -> list[tuple]:
    """Every key path in a JSON document (dict keys and list indices), shallow ones included."""
    out = []
    items = doc.items() if isinstance(doc, dict) else enumerate(doc) if isinstance(doc, list) else []
    for k, v in items:
        out.append((*prefix, k))
        if len(prefix) < 3:
            out += _leaves(v, (*prefix, k))[:40]
    return out


# ---------------------------------------------------------------------------------------------
# tracks.npz


@pytest.fixture(scope="module")
def tracks_file(tmp_path_factory):
    """A valid tracks.npz of a synthetic chain (10 points per body, 12 frames) with view descriptors."""
    folder = tmp_path_factory.mktemp("fuzz-tracks")
    world = chain_world(n_frames=12, points=4)
    tracks = world.tracks
    path = folder / "tracks.npz"
    write_tracks(path, tracks)
    with np.load(path) as npz:
        arrays = {k: npz[k] for k in npz.files}
    arrays["view_descriptors"] = np.zeros((2, 32), np.uint8)
    arrays["view_track"] = np.array([0, 1], np.int64)
    np.savez(path, **arrays)
    read_tracks(path)  # the starting point is valid
    return path, arrays


_dtypes = st.sampled_from([np.float64, np.float32, np.int64, np.uint8, np.bool_, np.complex128, "U4"])
_arrays = _dtypes.flatmap(lambda dt: hnp.arrays(dt, hnp.array_shapes(min_dims=0, max_dims=3, min_side=0, max_side=5)))


@given(data=st.data())
def test_tracks_reader_refuses_or_reads_a_valid_file(tracks_file, data):
    path, arrays = tracks_file
    arrays = dict(arrays)
    for _ in range(data.draw(st.integers(1, 3), label="changes")):
        key = data.draw(st.sampled_from([*arrays, "meta", "times"]), label="key")
        action = data.draw(st.sampled_from(["array", "drop", "meta", "time order"]), label="action")
        if action == "drop":
            arrays.pop(key, None)
        elif action == "meta":
            arrays["meta"] = np.array(json.dumps(data.draw(json_values, label="meta"), allow_nan=True))
        elif (
            action == "time order" and "times" in arrays and arrays["times"].dtype.kind == "f" and arrays["times"].size
        ):
            t = arrays["times"].copy()
            t.reshape(-1)[data.draw(st.integers(0, t.size - 1))] = data.draw(
                st.floats(allow_nan=True, allow_infinity=True)
            )
            arrays["times"] = t
        else:
            arrays[key] = data.draw(_arrays, label="array")
    bad = path.with_name("bad.npz")
    np.savez(bad, **arrays)
    tracks = _refuses_or_reads(read_tracks, bad)
    if tracks is not None:  # what the reader lets through keeps the format's rules
        assert np.isfinite(tracks.times).all() and (np.diff(tracks.times) > 0).all()
        assert tracks.positions.dtype == np.float64 and isinstance(tracks.meta, dict)
        assert np.array_equal(np.isfinite(tracks.positions).all(axis=2), tracks.visible)


@given(cut=st.integers(0, 10_000), noise=st.binary(min_size=1, max_size=64), at=st.integers(0, 10_000))
def test_tracks_reader_refuses_damaged_bytes(tracks_file, cut, noise, at):
    path, _ = tracks_file
    raw = bytearray(path.read_bytes())
    raw[at % len(raw) : at % len(raw) + len(noise)] = noise
    bad = path.with_name("damaged.npz")
    bad.write_bytes(bytes(raw[: max(cut, 1)]) if cut < len(raw) else bytes(raw))
    _refuses_or_reads(read_tracks, bad)


# ---------------------------------------------------------------------------------------------
# model.json (read_model: its typed parse, the Mechanism)


@pytest.fixture(scope="module")
def model_doc(tmp_path_factory):
    from obik_vision.identify.pipeline import identify

    world = chain_world(n_frames=40)
    ident = identify(world.tracks, 0.0005)
    path = tmp_path_factory.mktemp("fuzz-model") / "model.json"
    write_model(path, mechanism_from(ident, world.tracks))
    doc = json.loads(path.read_text())
    assert len(doc["joints"]) == 2
    return path, doc


@given(data=st.data())
def test_model_reader_never_raises_another_exception(model_doc, data):
    path, doc = model_doc
    bad = path.with_name("fuzzed.json")
    _write_json(bad, _mutate(doc, data, _leaves(doc)))
    _refuses_or_reads(read_model, bad)


def _set(path_of_keys, value):
    def change(doc):
        parent = doc
        for k in path_of_keys[:-1]:
            parent = parent[k]
        if value is _DROP:
            parent.pop(path_of_keys[-1])
        else:
            parent[path_of_keys[-1]] = value(parent[path_of_keys[-1]]) if callable(value) else value

    return change


_DROP = object()
_BAD_VALUES = st.one_of(
    st.sampled_from([None, "x", [], {}, True, -1, math.nan, math.inf]),
    st.floats(allow_nan=True, allow_infinity=True).filter(lambda v: not math.isfinite(v)),
)
# every model.json fault of the issue, with hypothesis choosing the joint, body and bad value
_MODEL_FAULTS = st.one_of(
    st.just(_set(("n_keypoints",), _DROP)),
    st.just(_set(("noise", "sigma_m"), _DROP)),
    st.sampled_from([0, 1]).map(lambda j: _set(("joints", j, "pivot_m"), _DROP)),
    st.tuples(st.sampled_from([0, 1]), st.sampled_from([[0, 1], [math.nan, 0, 1], [0, 0, 0], "z", [None, 0, 1]])).map(
        lambda a: _set(("joints", a[0], "axis"), a[1])
    ),
    st.tuples(st.sampled_from([0, 1]), st.sampled_from(["helical", "screw", "", 3])).map(
        lambda a: _set(("joints", a[0], "type"), a[1])
    ),
    st.tuples(st.sampled_from([0, 1]), st.integers(4, 10**6) | st.integers(-(10**6), -1)).map(
        lambda a: _set(("joints", a[0], "parent"), a[1])
    ),
    st.tuples(st.sampled_from([1, 2]), st.integers(10**3, 10**9) | st.integers(-(10**6), -1)).map(
        lambda a: _set(("bodies", a[0], "keypoints"), lambda ks: [a[1], *ks[1:]])
    ),
    st.floats(max_value=-1e-12, allow_infinity=True).map(lambda s: _set(("noise", "sigma_m"), s)),
    _BAD_VALUES.map(lambda v: _set(("n_keypoints",), v)),
    st.just(lambda doc: doc["joints"][0].update(parent=doc["joints"][1]["child"])),  # a cycle
)


@given(fault=_MODEL_FAULTS)
def test_model_reader_refuses_every_fault(model_doc, fault):
    path, doc = model_doc
    doc = copy.deepcopy(doc)
    fault(doc)
    bad = path.with_name("faulty.json")
    _write_json(bad, doc)
    with pytest.raises(InputError):
        read_model(bad)


# ---------------------------------------------------------------------------------------------
# frames/ (meta.json, intrinsic.json and the images)


@pytest.fixture(scope="module")
def frames_folder(tmp_path_factory):
    """A valid 3-frame recording of 32x24 images, written by FramesWriter."""
    folder = tmp_path_factory.mktemp("fuzz-frames") / "frames"
    intr = CameraIntrinsics(32, 24, 30.0, 30.0, 15.5, 11.5)
    writer = FramesWriter(folder, intr, 30.0, {"kind": "test"})
    rng = np.random.default_rng(0)
    for k in range(3):
        rgb = rng.integers(0, 255, (24, 32, 3), dtype=np.uint8)
        writer.write(RGBDFrame(k, k / 30.0, rgb, np.full((24, 32), 1.5, np.float32), intr))
    writer.finish()
    FramesFolder(folder)
    return folder


def _read_all(folder: pathlib.Path) -> FramesFolder:
    frames = FramesFolder(folder)
    for frame in frames:
        assert frame.rgb.shape == (*frames.intrinsics.image_size, 3)
    return frames


@given(data=st.data(), which=st.sampled_from(["meta.json", "intrinsic.json"]))
def test_frames_reader_refuses_or_reads_fuzzed_json(frames_folder, tmp_path_factory, data, which):
    folder = tmp_path_factory.mktemp("frames-case") / "frames"
    shutil.copytree(frames_folder, folder)
    doc = json.loads((folder / which).read_text())
    _write_json(folder / which, _mutate(doc, data, _leaves(doc)))
    frames = _refuses_or_reads(_read_all, folder)
    if frames is not None:
        assert math.isfinite(frames.fps) and frames.fps > 0
        assert math.isfinite(frames.depth_scale) and frames.depth_scale > 0
        assert np.isfinite(frames.times).all() and (np.diff(frames.times) > 0).all()
        assert frames.times.shape == (frames.frame_count,) and len(frames) >= 1


@given(
    name=st.sampled_from(["color/000001.png", "depth/000002.png"]),
    content=st.sampled_from(["bytes", "8-bit", "small", "colour"]),
    noise=st.binary(max_size=200),
)
def test_frames_reader_refuses_damaged_images(frames_folder, tmp_path_factory, name, content, noise):
    folder = tmp_path_factory.mktemp("frames-img") / "frames"
    shutil.copytree(frames_folder, folder)
    target = folder / name
    if content == "bytes":
        target.write_bytes(noise)
    else:
        image = {
            "8-bit": np.zeros((24, 32), np.uint8),
            "small": np.zeros((12, 16), np.uint16),
            "colour": np.zeros((24, 32, 3), np.uint16),
        }[content]
        cv2.imwrite(str(target), image)
    _refuses_or_reads(_read_all, folder)


# ---------------------------------------------------------------------------------------------
# pipelines (TOML)


def _toml(v) -> str:
    """A TOML value (inline): what tomllib reads back as ``v``."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return "nan" if math.isnan(v) else ("inf" if v > 0 else "-inf") if math.isinf(v) else repr(v)
    if isinstance(v, str):
        return json.dumps(v).replace("\x7f", "\\u007f")
    if isinstance(v, list):
        return "[" + ", ".join(_toml(x) for x in v) + "]"
    return "{" + ", ".join(f"{json.dumps(k)} = {_toml(x)}" for k, x in v.items()) + "}"


def _toml_doc(doc: dict) -> str:
    top = [f"{json.dumps(k)} = {_toml(v)}" for k, v in doc.items() if not isinstance(v, dict)]
    lines = [*top]
    for section, body in doc.items():
        if isinstance(body, dict):
            lines.append(f"[{section}]")
            lines += [f"{json.dumps(k)} = {_toml(v)}" for k, v in body.items() if not isinstance(v, dict)]
            for sub, inner in body.items():
                if isinstance(inner, dict):
                    lines.append(f"[{section}.{json.dumps(sub)}]")
                    lines += [f"{json.dumps(k)} = {_toml(v)}" for k, v in inner.items()]
    return "\n".join(lines) + "\n"


VALID_PIPELINE = {
    "name": "fuzz",
    "record": {"scene": "paper-2r", "frames": 12, "width": 160, "height": 120},
    "tracks": {"method": "groundtruth", "groundtruth": {"noise_mm": 1.0}, "image": {"max_tracks": 50}},
    "identify": {"noise_mm": 1.0},
    "servo": {"start": [0.5, 0.5], "goal": 0.0, "seconds": 2.0, "limit": math.inf},
}
_PATHS = st.sampled_from(["mine.xml", "../mine.xml", "../../mine.xml", "/etc/hostname", "sub/none.json", ".."])
_toml_values = st.recursive(
    st.booleans()
    | st.integers(min_value=-(2**63), max_value=2**63 - 1)
    | st.floats(allow_nan=True, allow_infinity=True)
    | st.text(max_size=10)
    | _PATHS,
    lambda inner: st.lists(inner, max_size=3) | st.dictionaries(st.text(min_size=1, max_size=5), inner, max_size=2),
    max_leaves=6,
)
_KEYS = {
    "": ["name", "description", "junk"],
    "record": ["scene", "model", "frames", "fps", "width", "height", "camera", "excitation", "seed", "depth_noise"],
    "tracks": ["method", "junk"],
    "identify": ["noise_mm", "noise", "refine", "report"],
    "servo": ["start", "goal", "noise_mm", "eyes", "seconds", "kp", "kd", "ki", "limit", "seed"],
}


@pytest.fixture(scope="module")
def pipeline_folder(tmp_path_factory):
    """pipelines/ inside a project folder holding mine.xml, beside a file outside the project."""
    root = tmp_path_factory.mktemp("fuzz-pipe")
    (root / "project" / "pipelines").mkdir(parents=True)
    (root / "project" / "mine.xml").write_text("<mujoco/>")
    (root / "project" / "pipelines" / "mine.xml").write_text("<mujoco/>")
    (root / "mine.xml").write_text("<mujoco/>")
    return root / "project" / "pipelines"


@given(data=st.data())
def test_pipeline_reader_refuses_or_reads_fuzzed_settings(pipeline_folder, data):
    doc = copy.deepcopy(VALID_PIPELINE)
    for _ in range(data.draw(st.integers(1, 3), label="changes")):
        section = data.draw(st.sampled_from(list(_KEYS)), label="section")
        key = data.draw(st.sampled_from(_KEYS[section]), label="key")
        target = doc if section == "" else doc.setdefault(section, {})
        if data.draw(st.booleans(), label="remove"):
            target.pop(key, None)
        else:
            target[key] = data.draw(_toml_values, label="value")
    path = pipeline_folder / "fuzz.toml"
    path.write_text(_toml_doc(doc))
    pipe = _refuses_or_reads(read_pipeline, path)
    if pipe is None:
        return
    assert pipe.name and "/" not in pipe.name and not pipe.name.startswith(".")
    project = pipeline_folder.resolve().parent
    for p in pipe.input_paths()[1:]:
        assert p.exists() and project in pathlib.Path(os.path.normpath(p)).parents
    r = pipe.record
    assert math.isfinite(r["fps"]) and r["fps"] > 0 and 16 <= r["width"] <= 8192 and r["seed"] >= 0
    if pipe.servo is not None:
        for k in ("start", "goal", "kp", "kd", "ki"):
            assert all(math.isfinite(v) for v in pipe.servo[k]), k
        assert math.isfinite(pipe.servo["seconds"]) and pipe.servo["seconds"] > 0


@given(text=st.text(max_size=300))
def test_pipeline_reader_refuses_any_text(pipeline_folder, text):
    path = pipeline_folder / "text.toml"
    path.write_text(text)
    _refuses_or_reads(read_pipeline, path)


# ---------------------------------------------------------------------------------------------
# noise calibrations and depth noise models


@given(doc=st.dictionaries(st.sampled_from(["schema", "sigma_m", "depth_coefficient_per_m", "x"]), json_values))
def test_noise_calibration_readers(tmp_path_factory, doc):
    path = tmp_path_factory.mktemp("noise") / "n.json"
    doc["schema"] = "obik.noise/1"
    _write_json(path, doc)
    sigma = _refuses_or_reads(read_noise_calibration, path)
    assert sigma is None or (math.isfinite(sigma) and sigma > 0)
    c = _refuses_or_reads(read_depth_coefficient, path)
    assert c is None or (math.isfinite(c) and c >= 0)


_D435 = json.loads((CALIB_DIR / "d435.json").read_text())


@given(data=st.data())
def test_depth_noise_reader(tmp_path_factory, data):
    path = tmp_path_factory.mktemp("depth-noise") / "d.json"
    _write_json(path, _mutate(_D435, data, _leaves(_D435)))
    model = _refuses_or_reads(read_depth_noise, path)
    if model is not None:
        assert math.isfinite(model.coefficient_per_m) and model.coefficient_per_m >= 0
        assert 0 <= model.dark_hole_prob <= 1 and model.focal_px > 0 and model.baseline_m > 0


# ---------------------------------------------------------------------------------------------
# RealSense .bag files


@pytest.fixture(scope="module")
def bag_bytes(tmp_path_factory):
    """A valid 3-frame RealSense bag (32x24), its connection records made up."""
    path = synthetic_bag(tmp_path_factory.mktemp("fuzz-bag") / "ok.bag", None, [0.0, 1 / 30, 2 / 30])
    from obik_vision.sources import RSBagSource

    assert len(list(RSBagSource(path))) == 3
    return path.read_bytes()


def _read_bag(path: pathlib.Path) -> list:
    from obik_vision.sources import RSBagSource

    return list(RSBagSource(path))


@given(
    edits=st.lists(
        st.tuples(
            st.sampled_from(["cut", "bytes", "length"]),
            st.integers(0, 30_000),
            st.binary(min_size=1, max_size=16),
            st.integers(0, 2**32 - 1),
        ),
        min_size=1,
        max_size=3,
    )
)
def test_bag_reader_refuses_damaged_bags(bag_bytes, tmp_path_factory, edits):
    raw = bytearray(bag_bytes)
    for kind, at, noise, number in edits:
        at %= max(len(raw), 1)
        if kind == "cut":
            raw = raw[:at]
        elif kind == "bytes":
            raw[at : at + len(noise)] = noise
        else:  # a record's length field (4 bytes, little-endian) set to any number
            raw[at : at + 4] = struct.pack("<I", number)
    path = tmp_path_factory.mktemp("bag") / "damaged.bag"
    path.write_bytes(bytes(raw))
    _refuses_or_reads(_read_bag, path)
