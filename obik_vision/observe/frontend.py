"""The observer's eyes on images: the model's keypoints found in RGB-D frames.

Identification gave every keypoint of every body an ORB descriptor (from the image track it
came from). At run time a :class:`~obik_vision.tracking.tracker.KeypointTracker` follows
corners from frame to frame (KLT, each track aligned to the patch where it was born, robust
depth); every track it starts, or re-identifies, is matched against the model's descriptors
(Hamming distance, Lowe's ratio, one model keypoint per track and one track per keypoint) and,
when the match is unambiguous, carries that keypoint while it lives. So a keypoint found once is
followed by KLT, not matched again every frame, and one lost is found again by its descriptor.
Wrong matches are the observer's problem: RANSAC on each body drops them.

The goal image is the same with no history: every corner of one frame is new and matched.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from obik_vision.camera import CameraIntrinsics, RGBDFrame
from obik_vision.errors import InputError
from obik_vision.tracking.tracker import KeypointTracker, TrackerSettings, hamming


@dataclass(frozen=True)
class MatchSettings:
    """Descriptor matching of new tracks to the model's keypoints.

    Attributes
    ----------
    max_hamming : int
        Largest ORB distance (bits of 256) of a match.
    ratio : float
        Best over second-best distance must be below this.
    """

    max_hamming: int = 50
    ratio: float = 0.8


def model_descriptors(model: dict) -> tuple[np.ndarray, np.ndarray]:
    """Every ORB view of the model's keypoints: (V, 32) uint8 descriptors and (V,) keypoint of
    each (a keypoint's first descriptor, then the views taken along its track)."""
    desc, owner = [], []
    for b in model["bodies"]:
        for i, hexd in zip(b["keypoints"], b.get("descriptors") or []):
            if hexd and any(c != "0" for c in hexd):
                desc.append(np.frombuffer(bytes.fromhex(hexd), np.uint8))
                owner.append(int(i))
        for i, hexd in b.get("descriptor_views") or []:
            desc.append(np.frombuffer(bytes.fromhex(hexd), np.uint8))
            owner.append(int(i))
    if not desc:
        return np.zeros((0, 32), np.uint8), np.zeros(0, np.int64)
    return np.stack(desc), np.asarray(owner, np.int64)


class ModelKeypoints:
    """Follows the model's keypoints through a stream of RGB-D frames.

    Parameters
    ----------
    model : dict, from ``model.json``
    intrinsics : CameraIntrinsics, the stream's (its size must be the model's camera's)
    tracker : TrackerSettings, optional
    matching : MatchSettings, optional
    """

    def __init__(
        self,
        model: dict,
        intrinsics: CameraIntrinsics,
        tracker: TrackerSettings | None = None,
        matching: MatchSettings | None = None,
    ) -> None:
        cam = model.get("camera") or {}
        if (cam.get("width"), cam.get("height")) != (intrinsics.width, intrinsics.height):
            raise InputError(
                f"the model was identified from {cam.get('width')}x{cam.get('height')} images, "
                f"these are {intrinsics.width}x{intrinsics.height}"
            )
        self.n_keypoints = int(model["n_keypoints"])
        self.descriptors, self.owner = model_descriptors(model)
        self.intrinsics = intrinsics
        self.tracker_settings = tracker or TrackerSettings()
        self.matching = matching or MatchSettings()
        self.reset()

    def reset(self) -> None:
        """Forget every track (a new stream, or a jump in time)."""
        self.tracker = KeypointTracker(self.intrinsics, self.tracker_settings)
        self._keypoint_of: dict[int, int] = {}  # track id -> model keypoint

    def _match(self, track_ids: np.ndarray) -> None:
        """Give new tracks the model keypoint their descriptor picks out, when unambiguous."""
        if len(track_ids) == 0 or len(self.descriptors) == 0:
            return
        m = self.matching
        desc = np.stack([self.tracker.descriptors[int(i)] for i in track_ids])
        # distance to each keypoint: to the nearest of its views
        dv = hamming(desc, self.descriptors)
        d = np.full((len(desc), self.n_keypoints), 10_000, np.int32)
        np.minimum.at(d.T, self.owner, dv.T)
        d[:, list(self._keypoint_of.values())] = 10_000  # taken
        order = np.argsort(d, axis=1)
        best = order[:, 0]
        d1 = d[np.arange(len(d)), best]
        d2 = d[np.arange(len(d)), order[:, 1]] if d.shape[1] > 1 else np.full(len(d), 10_000)
        good = (d1 <= m.max_hamming) & (d1 < m.ratio * d2)
        claims = np.bincount(best[good], minlength=self.n_keypoints)
        good &= claims[best] == 1  # a keypoint two tracks want goes to neither
        for tid, kp in zip(track_ids[good], best[good]):
            self._keypoint_of[int(tid)] = int(kp)

    def step(self, frame: RGBDFrame) -> np.ndarray:
        """(N, 3) the model's keypoints in ``frame``, camera frame, metres; NaN where not found."""
        tf = self.tracker.step(frame)
        for i in tf.lost:
            self._keypoint_of.pop(int(i), None)
        live = set(tf.ids.tolist())
        for i in [i for i in self._keypoint_of if i not in live]:
            del self._keypoint_of[i]
        self._match(tf.ids[(tf.born | tf.reidentified) & ~np.isin(tf.ids, list(self._keypoint_of))])
        out = np.full((self.n_keypoints, 3), np.nan)
        for row, tid in enumerate(tf.ids.tolist()):
            kp = self._keypoint_of.get(tid)
            if kp is not None and np.isfinite(tf.points_cam[row]).all():
                out[kp] = tf.points_cam[row]
        return out

    def find(self, frame: RGBDFrame) -> np.ndarray:
        """(N, 3) the model's keypoints in one frame alone, by descriptors only (a goal image)."""
        self.reset()
        out = self.step(frame)
        self.reset()
        return out
