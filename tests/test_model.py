"""model.json: the typed Mechanism, its round trip, and every malformed field refused by name."""

import copy
import json

import numpy as np
import pytest

from obik_vision.errors import InputError
from obik_vision.identify.pipeline import identify
from obik_vision.io.frames import FramesFolder
from obik_vision.io.model import mechanism_from, model_dict, parse_model, read_model, write_model
from obik_vision.sim.groundtruth import groundtruth_tracks


@pytest.fixture(scope="module")
def doc(small_recording):
    folder, result = small_recording
    tracks = groundtruth_tracks(result.groundtruth, FramesFolder(folder).intrinsics, 0.001, np.random.default_rng(0))
    return model_dict(mechanism_from(identify(tracks, 0.001), tracks))


def test_model_json_round_trips_through_the_typed_mechanism(tmp_path, doc):
    path = tmp_path / "model.json"
    path.write_text(json.dumps(doc, indent=1) + "\n")
    mech = read_model(path)
    assert mech.structure.kind == "chain" and mech.joint_types == ["revolute", "revolute"]
    assert [j.child_body for j in mech.joints] == [j["child"] - 1 for j in doc["joints"]]
    assert mech.joints[0].parent_body is None or mech.joints[0].parent_body >= 0
    again = tmp_path / "again.json"
    write_model(again, mech)
    assert again.read_text() == path.read_text()


def _set(doc, where, value):
    """``doc`` with the field at ``where`` (keys and indices) set to ``value`` (``...``: deleted)."""
    out = copy.deepcopy(doc)
    node = out
    for k in where[:-1]:
        node = node[k]
    if value is ...:
        del node[where[-1]]
    else:
        node[where[-1]] = value
    return out


BAD = [
    (("n_keypoints",), ..., "missing n_keypoints"),
    (("n_keypoints",), -1, "n_keypoints"),
    (("n_keypoints",), "24", "n_keypoints: expected an integer"),
    (("noise", "sigma_m"), ..., "noise.sigma_m: missing"),
    (("noise", "sigma_m"), -0.001, "noise.sigma_m: must be at least 0"),
    (("noise", "sigma_m"), float("nan"), "noise.sigma_m: expected a finite number"),
    (("camera", "width"), 0, "camera.width"),
    (("camera", "K"), [[1, 0, 0], [0, 1, 0]], "camera.K: expected 3 entries"),
    (("joints", 0, "pivot_m"), ..., "joints[0].pivot_m: missing"),
    (("joints", 0, "pivot_m"), [0.0, 1.0], "joints[0].pivot_m: expected 3 entries"),
    (("joints", 0, "axis"), [0.0, 1.0], "joints[0].axis: expected 3 entries"),
    (("joints", 0, "axis"), [0.0, None, 1.0], "joints[0].axis[1]: expected a finite number"),
    (("joints", 0, "axis"), [0.0, 0.0, 0.0], "joints[0].axis: must be a unit vector"),
    (("joints", 0, "axis"), "up", "joints[0].axis: expected a list"),
    (("joints", 0, "type"), "helical", "joints[0].type: 'helical' is not one of revolute, prismatic"),
    (("joints", 0, "parent"), 9, "joints[0].parent: 9 is outside"),
    (("joints", 0, "parent"), 2, "joints[0].parent: node 2 is not the camera"),
    (("joints", 1, "child"), 2, "joints[1].child: node 2 already has a parent"),
    (("joints", 0, "child"), 0, "joints[0].child: 0 is outside"),
    (("joints", 0, "observed_range"), [1.0, -1.0], "joints[0].observed_range: [1.0, -1.0] is reversed"),
    (("bodies", 1, "keypoints", 0), 10_000, "bodies[1].keypoints[0]: 10000 is outside"),
    (("bodies", 1, "reference_positions_m"), [], "bodies[1].reference_positions_m: expected"),
    (("bodies", 1, "descriptors", 0), "zz", "bodies[1].descriptors[0]: expected a hexadecimal"),
    (("bodies",), {}, "bodies: expected a list"),
    (("keypoint_body", 0), 7, "keypoint_body[0]: 7 is outside"),
    (("schema",), "obik.tracks/1", "expected 'obik.model/1'"),
    (("reference_frame",), -2, "reference_frame"),
]


@pytest.mark.parametrize(
    ("where", "value", "message"), BAD, ids=[".".join(map(str, w)) + f"={v!r}"[:30] for w, v, _ in BAD]
)
def test_a_malformed_model_is_refused_naming_the_field(tmp_path, doc, where, value, message):
    path = tmp_path / "model.json"
    path.write_text(json.dumps(_set(doc, where, value)))
    with pytest.raises(InputError, match="model.json") as err:
        read_model(path)
    assert message in str(err.value)


def test_a_cyclic_parent_is_refused(doc):
    bad = copy.deepcopy(doc)
    bad["joints"][0]["parent"], bad["joints"][0]["child"] = 3, 2  # body2 -> body1 -> body2
    bad["joints"][1]["parent"], bad["joints"][1]["child"] = 2, 3
    with pytest.raises(InputError, match="not the camera"):
        parse_model(bad)
