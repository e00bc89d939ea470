"""Failure notes from the tracks alone: a joint that barely moved, a body with few tracks."""

import numpy as np

from obik_vision.diagnosis import failure_notes
from obik_vision.identify.pipeline import identify
from obik_vision.sim.synthetic import SyntheticJoint, synthetic_world

Y = np.array([0.0, 1.0, 0.0])


def _world(amplitude, points):
    joints = (SyntheticJoint(0, "revolute", Y, np.array([0.0, 0.0, 1.5])),)
    return synthetic_world(joints, points, 60, np.random.default_rng(0), sigma_m=0.001, amplitude=amplitude)


def test_a_well_excited_well_tracked_mechanism_has_no_failure_note():
    world = _world((1.0, 0.1), 40)
    assert failure_notes(identify(world.tracks, 0.001), world.tracks) == ()


def test_a_joint_that_barely_moved_is_named_with_its_motion():
    world = _world((0.06, 0.1), 40)  # a few degrees
    ident = identify(world.tracks, 0.001)
    assert len(ident.structure.joints) == 1
    notes = failure_notes(ident, world.tracks)
    assert len(notes) == 1 and notes[0].startswith("joint 1 (revolute) moved ")
    assert notes[0].endswith("degrees: excite it more")


def test_a_body_with_few_tracks_is_named():
    world = _world((1.0, 0.1), [40, 4])
    notes = failure_notes(identify(world.tracks, 0.001), world.tracks)
    assert any("tracks only" in n for n in notes), notes
