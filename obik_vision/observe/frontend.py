"""The observer's eyes on images, by the names they had when they were one module.

The front end is three modules: :mod:`obik_vision.observe.matching` (the model's keypoints by
their descriptors), :mod:`obik_vision.observe.locating` (a frame with no history) and
:mod:`obik_vision.observe.following` (the keypoints followed through a stream, the region the
tracker looks in). Import from those; this module keeps the front end's public names.
"""

from obik_vision.observe.following import FocusSettings, FollowSettings, MatchSettings, ModelKeypoints
from obik_vision.observe.locating import Located, LocateSettings
from obik_vision.observe.matching import model_descriptors

__all__ = [
    "FocusSettings",
    "FollowSettings",
    "LocateSettings",
    "Located",
    "MatchSettings",
    "ModelKeypoints",
    "model_descriptors",
]
