"""Locating with no history: descriptors at a sweep of angles, compared only where a corner
could be the keypoint."""

import numpy as np
import pytest

from obik_vision.camera import RGBDFrame
from obik_vision.features import OrbAtPixels, hamming
from obik_vision.observe.following import ModelKeypoints
from obik_vision.observe.locating import Locator
from obik_vision.observe.matching import KeypointMatcher
from obik_vision.sim.scene import load_scene
from obik_vision.sim.simulator import Simulator

from .helpers import TOL, one_frame_model

Q_REF, Q_SEEN = np.array([0.3, 0.5]), np.array([0.9, -0.2])


@pytest.fixture(scope="module")
def seen():
    """paper-2r's model from one 640x480 frame at Q_REF, and a frame at Q_SEEN (smaller, the
    second link shows too few corners to be a model of it)."""
    sim = Simulator(load_scene("paper-2r"), 640, 480)
    model = one_frame_model(sim, Q_REF)
    sim.reset(Q_SEEN)
    rgb, depth, _ = sim.render()
    sim.close()
    return model, RGBDFrame(0, 0.0, rgb, depth, sim.intrinsics)


def test_near_pairs_are_every_angle_against_every_view(seen):
    """A corner is near a keypoint when one of its descriptors at the sweep's angles is within
    the distance of one of the keypoint's views: the compiled pairs give what the full distance
    matrix gives, on the whole image and on a crop; and so do the compiled nearest views."""
    import cv2

    model, frame = seen
    matcher = KeypointMatcher(model)
    front = ModelKeypoints(model, frame.intrinsics)
    pixels = front.tracker.step(frame).pixels
    gray = cv2.cvtColor(frame.rgb, cv2.COLOR_RGB2GRAY)
    rows, desc = OrbAtPixels().compute(gray, pixels, angles_deg=np.arange(0.0, 360.0, 10.0))
    within = hamming(desc, matcher.descriptors) <= 64
    expected = np.zeros((len(pixels), matcher.n_keypoints), bool)
    r, v = np.nonzero(within)
    expected[rows[r], matcher.owner[v]] = True
    assert expected.sum() > 100
    corner, keypoint = (a.ravel() for a in np.indices(expected.shape))
    near = matcher.near_pairs(matcher.sweep(gray, pixels, 10.0), corner, keypoint, 64)
    np.testing.assert_array_equal(near.reshape(expected.shape), expected)
    corner, keypoint = (a.ravel() for a in np.indices(expected[:20].shape))
    near = matcher.near_pairs(matcher.sweep(gray, pixels[:20], 10.0, crop=True), corner, keypoint, 64)
    np.testing.assert_array_equal(near.reshape(20, -1), expected[:20])
    # the nearest view of each keypoint, one descriptor each (new tracks' ratio test)
    nearest = np.full((len(desc), matcher.n_keypoints), np.inf)
    np.minimum.at(nearest.T, matcher.owner, hamming(desc, matcher.descriptors).T)
    np.testing.assert_array_equal(matcher.distances(desc), nearest)


def test_locating_compares_descriptors_only_where_a_corner_could_be_the_keypoint(seen, monkeypatch):
    """The static keypoints against the corners within their gate, each link's against those
    on the circles they sweep: a small share of all (corner, keypoint) pairs, and the same
    joint values, right, as with every pair compared."""
    model, frame = seen
    asked, corners = [], []
    pairs, locate = KeypointMatcher.near_pairs, Locator.locate

    def counted(self, swept, rows, keypoints, max_hamming):
        asked.append(len(rows))
        return pairs(self, swept, rows, keypoints, max_hamming)

    def located(self, gray, tracked, given=None):
        corners.append(len(tracked.pixels))
        return locate(self, gray, tracked, given)

    monkeypatch.setattr(KeypointMatcher, "near_pairs", counted)
    monkeypatch.setattr(Locator, "locate", located)
    front = ModelKeypoints(model, frame.intrinsics)
    front.find(frame)
    few = front.last_located
    assert sum(asked) < 0.1 * corners[0] * model.n_keypoints, (sum(asked), corners[0] * model.n_keypoints)
    for name in ("_gated", "_swept_by", "_within_reach"):  # every pair asked
        monkeypatch.setattr(Locator, name, lambda self, theta, *a: np.ones((len(a[-3]), len(a[-2])), bool))
    front = ModelKeypoints(model, frame.intrinsics)
    front.find(frame)
    every = front.last_located
    np.testing.assert_allclose(few.joint_values, every.joint_values, atol=1e-9)
    err = np.degrees(few.joint_values - (Q_SEEN - Q_REF))
    assert np.abs(err).max() < TOL["image_joint_deg"], err
