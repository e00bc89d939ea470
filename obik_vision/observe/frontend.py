"""The observer's eyes on images: the model's keypoints found in RGB-D frames.

Identification gave every keypoint of every body an ORB descriptor (from the image track it
came from). At run time a :class:`~obik_vision.tracking.tracker.KeypointTracker` follows
corners from frame to frame (KLT, each track aligned to the patch where it was born, robust
depth); every track it starts, or re-identifies, is matched against the model's descriptors
(Hamming distance, Lowe's ratio, one model keypoint per track and one track per keypoint) and,
when the match is unambiguous, carries that keypoint while it lives. So a keypoint found once is
followed by KLT, not matched again every frame, and one lost is found again by its descriptor.
Wrong matches are the observer's problem: RANSAC on each body drops them.

A frame with no history (the goal image, or the first frame of a stream) is located instead:
the model's bodies are placed one joint at a time, parents first, by the joint value whose
predicted keypoints land on the most corners with a near descriptor. The tracker's ORB is
unoriented and a link that turned in the image shows its corners turned, so each corner's
descriptor is taken at a sweep of keypoint angles and the nearest of them counts; the background
shows through a thin link's patch and changes with the pose, so a descriptor only has to be
near (``LocateSettings.max_hamming``), not unambiguous: where the corner lies decides. A body
whose joint value no corners agree on is not found. A link that shows too few keypoints to be
placed alone (a small turret at the root of a chain) is placed together with a link below it,
both joints searched at once: the lower link's keypoints turn with both.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import cv2
import numpy as np

from obik_vision.camera import CameraIntrinsics, RGBDFrame
from obik_vision.errors import InputError
from obik_vision.features import ORB_PATCH_PX, hamming
from obik_vision.kinematics import KinematicModel
from obik_vision.mechanism import Mechanism
from obik_vision.tracking.tracker import KeypointTracker, TrackedFrame, TrackerSettings

MIN_FOLLOWED = 3  # keypoints of a body followed for the kinematics to place it
# a body not placed is looked for where it was last placed; after this many frames, corners
# are taken over the whole image and the body is searched for as in a frame with no history
# (locating near where it could be, some 50 ms), and again every so many frames while it is not found
RELOCATE_AFTER, RELOCATE_EVERY = 5, 6


@dataclass(frozen=True)
class MatchSettings:
    """Descriptor matching of new tracks to the model's keypoints.

    Attributes
    ----------
    max_hamming : int
        Largest ORB distance (bits of 256) of a match.
    ratio : float
        Best over second-best distance must be below this.
    gate_px : float
        Where the model's kinematics place a body (the joint values fitted to the keypoints
        already followed, this frame), a track that carries no keypoint takes the unfollowed
        keypoint predicted nearest it within this 3D distance (pixels at the track's depth) ...
    near_hamming : int
        ... when its descriptor is within this many bits of one of the keypoint's views (as in
        locating: a new corner on a turned link is not near enough for ``max_hamming`` and
        ``ratio``, where it lies decides). A turning link's tracks end every few seconds and
        the new corners on it seldom pass the descriptor test alone: without this, paper-2r's
        second link was followed by 3 of its 89 keypoints after 4 s of servoing.
    drop_px : float
        A track further than this from where the fit puts its keypoint (pixels at its depth)
        no longer carries it, and carries none again: a wrong match, or a track left behind by
        its point.
    """

    max_hamming: int = 50
    ratio: float = 0.8
    gate_px: float = 4.0
    near_hamming: int = 64
    drop_px: float = 8.0


@dataclass(frozen=True)
class FocusSettings:
    """Following only what the joints need.

    The joints' values come from the bodies they join; a static body no joint hangs from (the
    table, a base the first joint's axis is fixed to the camera through) feeds nothing at run
    time, yet its corners are most of the image's. So the tracker follows the keypoints of the
    bodies the joints need, and looks for new corners only around them.

    A track takes a keypoint by descriptor alone only for a body the kinematics do not place,
    and otherwise only within ``MatchSettings.gate_px`` of where they predict a keypoint no
    track carries; so once every needed body is placed, new corners are looked for only near
    those predictions, and a track that carries no keypoint and has none predicted near it
    ends.

    Attributes
    ----------
    enabled : bool
    pad_px : int
        Depth changes are tested in the box around where the model's kinematics put the needed
        bodies' keypoints at the last frame's joint values, this far beyond it (the whole image
        while a needed body is not placed, and new corners anywhere).
    seed_radius_px : int
        New corners within this many pixels (a square) of where the kinematics put a keypoint no
        track carries, at the last frame's joint values; and a track that carries no keypoint
        ends when no such keypoint is predicted this near it at this frame's.
    """

    enabled: bool = True
    pad_px: int = 32
    seed_radius_px: int = 8


@dataclass(frozen=True)
class LocateSettings:
    """Locating the model's bodies in a frame with no history (a goal image, a stream's first frame).

    Attributes
    ----------
    angle_step_deg : float
        Each corner's ORB descriptor is taken at keypoint angles this far apart (all round).
    max_hamming : int
        Largest ORB distance (bits of 256) of a corner to a keypoint's nearest view for the
        corner to count for that keypoint where the keypoint is predicted.
    gate_px : float
        A corner counts for a keypoint within this 3D distance of where the keypoint is
        predicted, in pixels at the corner's depth (a re-found corner is not the tracked point
        to the pixel: it is another FAST corner of the same texture, on a patch seen turned).
    sigma_px : float
        The noise of re-found corners per axis, pixels at their depth (measured on paper-2r at
        640x480: 2.2 to 3.3 mm RMS 3D residual from the model's shapes at 1.5 m, about 0.7 px a
        coordinate); :meth:`ModelKeypoints.found_sigma_m` turns it into metres for the observer.
    revolute_step_deg, prismatic_step_m : float
        Steps of the search over a joint's value: a revolute joint all round, a prismatic one
        over its observed range widened by ``prismatic_margin`` of it each way.
    prismatic_margin : float
    min_keypoints : int
        A body is found when at least this many of its keypoints are ...
    distinct_deg, distinct_m : float
        ... and its joint's value is clear: the best value places at least ``min_margin`` more
        of them, and ``1 / max_runner_up`` times as many, as any value more than this far from it
        (a link seen end-on, or mostly hidden, or symmetric, can look alike at two values: not
        found, rather than found wrong) ...
    distinct_gates : float
        ... and far enough that its keypoints moved this many gates (``gate_px``) at their RMS
        distance from the axis: on a short link the best value's own peak is wider than
        ``distinct_deg`` (measured on tree's links at 640x480: the score 5 degrees from the
        best still 80% of it), and its flank is not a second answer.
    min_margin : int
    max_runner_up : float
    max_corners, corner_spacing_px : int
        Corners detected in a goal image (:meth:`ModelKeypoints.find`), and their least spacing:
        denser than the tracker's, for more of a thin link's keypoints.
    """

    angle_step_deg: float = 10.0
    max_hamming: int = 64
    gate_px: float = 4.0
    sigma_px: float = 1.0
    revolute_step_deg: float = 1.0
    prismatic_step_m: float = 0.002
    prismatic_margin: float = 0.5
    min_keypoints: int = 4
    distinct_deg: float = 5.0
    distinct_m: float = 0.02
    distinct_gates: float = 2.0
    min_margin: int = 3
    max_runner_up: float = 0.75
    max_corners: int = 1500
    corner_spacing_px: int = 4


@dataclass(frozen=True)
class Located:
    """What locating found in one frame.

    Attributes
    ----------
    corner_of_keypoint : (N,) int64, row of the frame's corners each model keypoint is (-1: none)
    joint_values : (J,) float64, the search's joint values (NaN: the child not found)
    keypoints_found : (B,) int64, per model body
    support : (J, 2) int64, per joint the child's keypoints the best value placed on corners,
        and the most any value placed that is not near it (the runner-up); for two joints
        searched together (:meth:`ModelKeypoints._locate_pair`) both rows are the pair's
    """

    corner_of_keypoint: np.ndarray
    joint_values: np.ndarray
    keypoints_found: np.ndarray
    support: np.ndarray


def model_descriptors(mechanism: Mechanism) -> tuple[np.ndarray, np.ndarray]:
    """Every ORB view of the model's keypoints: (V, 32) uint8 descriptors and (V,) keypoint of
    each (a keypoint's first descriptor where it has one, then the views taken along its track)."""
    desc, owner = [], []
    for b in mechanism.bodies:
        has = b.descriptors.any(axis=1)
        desc += [b.descriptors[has], b.view_descriptors]
        owner += [b.keypoints[has], b.view_keypoint]
    desc, owner = np.concatenate(desc).reshape(-1, 32), np.concatenate(owner).astype(np.int64)
    return np.ascontiguousarray(desc, np.uint8), owner


class ModelKeypoints:
    """Follows the model's keypoints through a stream of RGB-D frames.

    Parameters
    ----------
    mechanism : Mechanism, from ``model.json``
    intrinsics : CameraIntrinsics, the stream's (its size must be the model's camera's)
    tracker : TrackerSettings, optional
    matching : MatchSettings, optional
    locate : LocateSettings, optional
    """

    def __init__(
        self,
        mechanism: Mechanism,
        intrinsics: CameraIntrinsics,
        tracker: TrackerSettings | None = None,
        matching: MatchSettings | None = None,
        locate: LocateSettings | None = None,
        focus: FocusSettings | None = None,
    ) -> None:
        cam = mechanism.camera
        if (cam.width, cam.height) != (intrinsics.width, intrinsics.height):
            raise InputError(
                f"the model was identified from {cam.width}x{cam.height} images, "
                f"these are {intrinsics.width}x{intrinsics.height}"
            )
        self.mechanism = mechanism
        self.joints = mechanism.joints
        self.n_keypoints = mechanism.n_keypoints
        self.descriptors, self.owner = model_descriptors(mechanism)
        self.intrinsics = intrinsics
        self.tracker_settings = tracker or TrackerSettings()
        self.matching = matching or MatchSettings()
        self.locating = locate or LocateSettings()
        self.focus = focus or FocusSettings()
        # the kinematics that place the bodies (a model without joints: descriptors alone)
        self.kinematics: KinematicModel | None = mechanism.kinematics() if mechanism.joints else None
        self.static_nodes = mechanism.static_nodes
        # the keypoints of the bodies a joint joins (without joints: every keypoint)
        if self.kinematics is not None:
            needed = {jt.child for jt in self.joints} | {jt.parent for jt in self.joints}
            self._needed = np.isin(self.kinematics.keypoint_node, list(needed - {0}))
        else:
            self._needed = np.ones(self.n_keypoints, bool)
        self._prismatic_range = {
            j: jt.observed_range or (-0.1, 0.1) for j, jt in enumerate(self.joints) if jt.type == "prismatic"
        }
        self._orb = cv2.ORB_create(edgeThreshold=ORB_PATCH_PX, patchSize=ORB_PATCH_PX)
        self._bf = cv2.BFMatcher(cv2.NORM_HAMMING)
        self.last_located: Located | None = None
        self.reset()

    def reset(self) -> None:
        """Forget every track (a new stream, or a jump in time): the next frame is located."""
        # the tracks' later ORB views are for identification (``Tracks.views``); nothing here
        # reads them, and taking them costs an ORB pass over every live track each few frames
        self.tracker = KeypointTracker(self.intrinsics, replace(self.tracker_settings, view_every=0))
        self._keypoint_of: dict[int, int] = {}  # track id -> model keypoint
        self._fresh = True
        self._theta = np.full(len(self.joints) if self.kinematics is not None else 0, np.nan)
        # each joint's last value placed: where a hidden body's keypoints are looked for again
        # (the controller holds a joint it does not see), never reported
        self._held = self._theta.copy()
        self._unplaced_for = 0  # frames since every joint was placed
        # the focus this frame ended with (:meth:`_unfocus`): the next frame's region and seeds
        self._next_focus: tuple[tuple[int, int, int, int] | None, np.ndarray | None] = (None, None)
        self._near: dict[int, np.ndarray] = {}  # track id -> (N,) bool, keypoints near by descriptor
        self._dropped: set[int] = set()  # track ids that carry no keypoint again

    def _match(self, track_ids: np.ndarray, allowed: np.ndarray | None = None) -> None:
        """Give new tracks the model keypoint their descriptor picks out, when unambiguous
        (among the keypoints ``allowed``, (N,) bool: default all)."""
        if len(track_ids) == 0 or len(self.descriptors) == 0 or (allowed is not None and not allowed.any()):
            return
        m = self.matching
        desc = np.stack([self.tracker.descriptors[int(i)] for i in track_ids])
        # distance to each keypoint: to the nearest of its views
        dv = hamming(desc, self.descriptors)
        d = np.full((len(desc), self.n_keypoints), 10_000, np.int32)
        np.minimum.at(d.T, self.owner, dv.T)
        d[:, list(self._keypoint_of.values())] = 10_000  # taken
        if allowed is not None:
            d[:, ~allowed] = 10_000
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
        """(N, 3) the model's keypoints in ``frame``, camera frame, metres; NaN where not found.

        The first frame after :meth:`reset` is located (:meth:`locate`); later ones follow the
        tracks, fit the model's joint values to the keypoints followed, give tracks that carry
        no keypoint the one the kinematics predict there (:class:`MatchSettings`), and match
        the other new tracks by descriptor."""
        focus = self.focus.enabled and self.kinematics is not None
        region, free_uv = self._next_focus if focus and not self._fresh else (None, None)
        tf = self.tracker.step(frame, region=region, seeds=free_uv, seed_radius_px=self.focus.seed_radius_px)
        for i in tf.lost:
            self._keypoint_of.pop(int(i), None)
        live = set(tf.ids.tolist())
        for i in [i for i in self._keypoint_of if i not in live]:
            del self._keypoint_of[i]
        self._dropped &= live
        for i in [i for i in self._near if i not in live]:
            del self._near[i]
        if self._fresh and self.kinematics is not None:
            self._fresh = False
            found = self.locate(frame, tf)
            for kp in np.flatnonzero(found.corner_of_keypoint >= 0):
                self._keypoint_of[int(tf.ids[found.corner_of_keypoint[kp]])] = int(kp)
            self._theta = found.joint_values.copy()
            self._held = self._theta.copy()
            unlabelled = ~_member(tf.ids, self._keypoint_of)
            # bodies the kinematics cannot place (no joint to them): descriptors alone
            self._match(tf.ids[unlabelled], self._unplaced & self._wanted)
        elif self.kinematics is not None:
            placed = self._follow(tf, self.tracker.gray)
            self._unplaced_for = 0 if np.isfinite(self._theta).all() else self._unplaced_for + 1
            k = self._unplaced_for - RELOCATE_AFTER - 1  # (a frame of corners over the whole image first)
            if k >= 0 and k % RELOCATE_EVERY == 0:
                placed = self._relocate(frame, tf)
            new = (tf.born | tf.reidentified) & ~_member(tf.ids, self._keypoint_of, self._dropped)
            # descriptors alone where the kinematics do not place the body now
            self._match(tf.ids[new], ~placed & self._wanted)
        else:
            self._fresh = False
            self._match(tf.ids[(tf.born | tf.reidentified) & ~_member(tf.ids, self._keypoint_of)])
        out = np.full((self.n_keypoints, 3), np.nan)
        kp = np.array([self._keypoint_of.get(t, -1) for t in tf.ids.tolist()], np.int64)
        if focus:
            kp = self._unfocus(tf, kp)
        rows = np.flatnonzero((kp >= 0) & np.isfinite(tf.points_cam).all(axis=1))
        out[kp[rows]] = tf.points_cam[rows]
        return out

    def _relocate(self, frame: RGBDFrame, tf: TrackedFrame) -> np.ndarray:
        """Locate the bodies the joints do not place now (a body that was hidden, and moved
        meanwhile) as in a frame with no history (:meth:`locate`, the joints placed now taken
        as they are), on the corners that carry no keypoint within the reach of the missing
        joints, and take the joints it finds clearly; their keypoints go to the corners
        locating gave them. Returns (N,) bool, the keypoints of the bodies placed now."""
        kin = self.kinematics
        node = kin.keypoint_node
        rows = np.flatnonzero(~_member(tf.ids, self._keypoint_of, self._dropped) & self._within_reach(tf.pixels))
        sub = replace(tf, ids=tf.ids[rows], pixels=tf.pixels[rows], points_cam=tf.points_cam[rows])
        found = self.locate(frame, sub, given=self._theta)
        missing = ~np.isfinite(self._theta) & np.isfinite(found.joint_values)
        if missing.any():
            self._theta = np.where(missing, found.joint_values, self._theta)
            self._held = np.where(np.isfinite(self._theta), self._theta, self._held)
            bodies = {self.joints[j].child for j in np.flatnonzero(missing)}
            carried = self._carried()
            for kp in np.flatnonzero(found.corner_of_keypoint >= 0):
                if node[kp] in bodies and not carried[kp]:
                    self._keypoint_of[int(sub.ids[found.corner_of_keypoint[kp]])] = int(kp)
        known = {0} | self.static_nodes
        for j, jt in enumerate(self.joints):
            if jt.parent in known and np.isfinite(self._theta[j]):
                known.add(jt.child)
        return _nodes_in(node, known - {0})

    def _within_reach(self, pixels: np.ndarray) -> np.ndarray:
        """(K,) bool, the ``pixels`` (K, 2) a body not placed now could show at: within the disc
        (a square) about each missing joint whose parent is placed, as wide as that joint's
        keypoints below it reach from its axis (a prismatic joint: and its observed travel), at
        the nearest depth they could have, plus the gate."""
        kin, theta = self.kinematics, self._theta
        node = kin.keypoint_node
        guess = np.where(np.isfinite(theta), theta, np.where(np.isfinite(self._held), self._held, 0.0))
        known = {0} | self.static_nodes
        for j, jt in enumerate(self.joints):
            if jt.parent in known and np.isfinite(theta[j]):
                known.add(jt.child)
        out = np.zeros(len(pixels), bool)
        for j, jt in enumerate(self.joints):
            if jt.parent not in known or np.isfinite(theta[j]):
                continue
            _, pivot = kin.joint_axis_at(guess, j)
            kps = np.flatnonzero(kin.moved_by(j)[node])
            if len(kps) == 0:
                continue
            r = np.linalg.norm(kin.keypoints_at(guess, kps) - pivot, axis=1).max()
            if jt.type == "prismatic":
                lo, hi = self._prismatic_range[j]
                r += 2 * (hi - lo)
            z = max(float(pivot[2]) - r, 0.05)
            c = self.intrinsics.project(pivot)
            half = self.intrinsics.fx * r / z + 2 * self.matching.gate_px
            out |= (np.abs(pixels - c) <= half).all(axis=1)
        return out

    def _carried(self) -> np.ndarray:
        """(N,) bool, the keypoints a track carries."""
        out = np.zeros(self.n_keypoints, bool)
        out[list(self._keypoint_of.values())] = True
        return out

    @property
    def _wanted(self) -> np.ndarray:
        """(N,) bool, the keypoints this front end follows (:class:`FocusSettings`)."""
        return self._needed if self.focus.enabled else np.ones(self.n_keypoints, bool)

    def _focus_region(self) -> tuple[tuple[int, int, int, int] | None, np.ndarray | None]:
        """Where the kinematics put the needed bodies' keypoints at the current joint values:
        the box around them, padded (:class:`FocusSettings`), and (S, 2) the pixels of those no
        track carries; (None, None) while a joint's value is unknown."""
        guess = np.where(np.isfinite(self._theta), self._theta, self._held)
        if not np.isfinite(guess).all() or not self._needed.any() or self._unplaced_for >= RELOCATE_AFTER:
            return None, None
        kps = np.flatnonzero(self._needed)
        uv = self.intrinsics.project(self.kinematics.keypoints_at(guess, kps))
        seen = np.isfinite(uv).all(axis=1)
        if not seen.any():
            return None, None
        pad = self.focus.pad_px
        lo, hi = np.floor(uv[seen].min(axis=0)) - pad, np.ceil(uv[seen].max(axis=0)) + pad + 1
        free = seen & ~self._carried()[kps]
        return (int(lo[0]), int(lo[1]), int(hi[0]), int(hi[1])), uv[free]

    def _unfocus(self, tf: TrackedFrame, kp: np.ndarray) -> np.ndarray:
        """End the tracks that feed nothing: those carrying a keypoint no joint needs, and,
        once the joints place every needed body, those that carry none and have no free
        keypoint predicted within ``FocusSettings.seed_radius_px``. Returns ``kp`` (each
        track's keypoint, -1: none) with the ended tracks' set to -1."""
        end = (kp >= 0) & ~self._needed[np.maximum(kp, 0)]
        self._next_focus = self._focus_region()  # (retiring below changes no keypoint's carrier)
        free_uv = self._next_focus[1]
        if free_uv is not None:
            loose = np.flatnonzero(kp < 0)
            r = self.focus.seed_radius_px
            if len(free_uv) and len(loose):
                gap = np.abs(tf.pixels[loose, None, :] - free_uv[None]).max(axis=2)  # (square)
                end[loose[(gap > r).all(axis=1)]] = True
            else:
                end[loose] = True
        if end.any():
            ids = tf.ids[end]
            self.tracker.retire(ids)
            for t in ids.tolist():
                self._keypoint_of.pop(t, None)
                self._near.pop(t, None)
            kp = np.where(end, -1, kp)
        return kp

    def _follow(self, tf: TrackedFrame, gray: np.ndarray) -> np.ndarray:
        """Fit the joint values to this frame's followed keypoints, drop the tracks far from
        where the fit puts their keypoint, and give tracks without a keypoint the one predicted
        at them; returns (N,) bool, the keypoints of the bodies placed now."""
        kin, m = self.kinematics, self.matching
        node = kin.keypoint_node
        of = np.array([self._keypoint_of.get(t, -1) for t in tf.ids.tolist()], np.int64)
        rows = np.flatnonzero(of >= 0)
        kps = of[rows]
        ok = np.isfinite(tf.points_cam[rows]).all(axis=1) if len(rows) else np.zeros(0, bool)
        rows, kps = rows[ok], kps[ok]
        pts = tf.points_cam[rows]
        theta = self._theta.copy()
        known = {0} | self.static_nodes
        tol = m.gate_px / self.intrinsics.fx  # metres per metre of depth
        # joint by joint, parents first: the child's keypoints followed fit the joint
        for j, jt in enumerate(self.joints):
            on = node[kps] == jt.child
            if jt.parent not in known or on.sum() < MIN_FOLLOWED:
                theta[j] = np.nan
                continue
            if not np.isfinite(theta[j]):  # lost, and found again: from a few starts and the last value
                theta[j] = self._restart(theta, j, kps[on], pts[on], tol)
            use = on.copy()
            for _ in range(3):  # fit, keep the keypoints within the gate of the fit, again
                if use.sum() < MIN_FOLLOWED:
                    break
                theta = kin.fit_joints(theta, [j], kps[use], pts[use])
                r = np.linalg.norm(kin.keypoints_at(np.where(np.isfinite(theta), theta, 0.0), kps) - pts, axis=1)
                again = on & (r < tol * pts[:, 2])
                if (again == use).all():
                    break
                use = again
            if use.sum() >= MIN_FOLLOWED:
                known.add(jt.child)
            else:
                theta[j] = np.nan
        self._theta = theta
        self._held = np.where(np.isfinite(theta), theta, self._held)
        placed = _nodes_in(node, known - {0})
        if len(kps):
            # the tracks far from where the fit puts their keypoint carry it no longer
            safe = np.where(np.isfinite(theta), theta, 0.0)
            r = np.linalg.norm(kin.keypoints_at(safe, kps) - pts, axis=1)
            far = placed[kps] & (r > m.drop_px / self.intrinsics.fx * pts[:, 2])
            for tid in tf.ids[rows[far]].tolist():
                del self._keypoint_of[int(tid)]
                self._dropped.add(int(tid))
        # a body not placed now is looked for where it was last placed (its joint held there)
        guess = np.where(np.isfinite(theta), theta, self._held)
        hoped = set(known)
        for j, jt in enumerate(self.joints):
            if jt.parent in hoped and np.isfinite(guess[j]):
                hoped.add(jt.child)
        self._label_predicted(tf, guess, _nodes_in(node, hoped - {0}), gray)
        return placed

    def _restart(self, theta: np.ndarray, j: int, kps: np.ndarray, pts: np.ndarray, tol: float) -> float:
        """Joint ``j``'s value that best fits its child's keypoints ``kps`` at ``pts`` (robust cost,
        Gauss-Newton from every eighth of a turn, or a tenth of the observed range)."""
        kin, jt = self.kinematics, self.joints[j]
        if jt.type == "revolute":
            starts = np.radians(np.arange(-180.0, 180.0, 45.0))
        else:
            lo, hi = self._prismatic_range[j]
            starts = np.linspace(lo, hi, 10)
        if np.isfinite(self._held[j]):
            starts = np.concatenate([[self._held[j]], starts])
        best, cost = np.nan, np.inf
        gate2 = (tol * pts[:, 2]) ** 2
        for v in starts:
            th = theta.copy()
            th[j] = v
            th = kin.fit_joints(np.where(np.isfinite(th), th, 0.0), [j], kps, pts)
            c = np.minimum(((kin.keypoints_at(th, kps) - pts) ** 2).sum(axis=1), gate2).sum()
            if c < cost:
                best, cost = float(th[j]), c
        return best

    def _swept_distances(self, gray: np.ndarray, pixels: np.ndarray) -> np.ndarray:
        """(K, N) :meth:`corner_distances` of corners at ``pixels`` (K, 2), on the part of the
        image around them (the same descriptors, without the whole image's pyramid each angle)."""
        h, w = gray.shape
        pad = 2 * ORB_PATCH_PX
        lo = np.maximum(np.floor(pixels.min(axis=0)).astype(int) - pad, 0)
        hi = np.minimum(np.ceil(pixels.max(axis=0)).astype(int) + pad + 1, (w, h))
        crop = np.ascontiguousarray(gray[lo[1] : hi[1], lo[0] : hi[0]])
        # a corner the crop's edge cuts off would be dropped by ORB as at the image's edge
        return self.corner_distances(crop, pixels - lo, self.matching.near_hamming)

    def _label_predicted(self, tf: TrackedFrame, theta: np.ndarray, placed: np.ndarray, gray: np.ndarray) -> None:
        """Tracks without a keypoint take the free keypoint of a placed body predicted nearest
        them, within ``MatchSettings.gate_px`` and with a near descriptor; one each way."""
        m = self.matching
        free_kp = np.flatnonzero(placed & self._wanted & ~self._carried())
        cand = np.flatnonzero(
            ~_member(tf.ids, self._keypoint_of, self._dropped) & np.isfinite(tf.points_cam).all(axis=1)
        )
        if len(free_kp) == 0 or len(cand) == 0 or len(self.descriptors) == 0:
            return
        pts = tf.points_cam[cand]
        pred = self.kinematics.keypoints_at(np.where(np.isfinite(theta), theta, 0.0), free_kp)
        d2 = ((pts[:, None, :] - pred[None]) ** 2).sum(axis=2)
        gate2 = (m.gate_px * pts[:, 2] / self.intrinsics.fx) ** 2
        inside = d2 < gate2[:, None]
        # descriptors swept over angles (as in locating), once a track, for the tracks with a
        # free keypoint predicted near them
        fresh = np.flatnonzero(inside.any(axis=1) & ~_member(tf.ids[cand], self._near))
        if len(fresh):
            d = self._swept_distances(gray, tf.pixels[cand[fresh]])
            for t, row in zip(tf.ids[cand[fresh]].tolist(), d <= m.near_hamming):
                self._near[int(t)] = row
        none = np.zeros(len(free_kp), bool)
        near = np.stack([self._near[int(t)][free_kp] if int(t) in self._near else none for t in tf.ids[cand]])
        d2 = np.where(near & inside, d2, np.inf)
        # nearest pairs first, each track and each keypoint once
        order = np.argsort(d2, axis=None)
        used_t, used_k = set(), set()
        for flat in order[: int(np.isfinite(d2).sum())]:
            r, c = divmod(int(flat), len(free_kp))
            if r in used_t or c in used_k:
                continue
            used_t.add(r)
            used_k.add(c)
            self._keypoint_of[int(tf.ids[cand[r]])] = int(free_kp[c])

    def find(self, frame: RGBDFrame) -> np.ndarray:
        """(N, 3) the model's keypoints in one frame alone, with no history (a goal image)."""
        settings = self.tracker_settings
        self.tracker_settings = replace(
            settings, max_tracks=self.locating.max_corners, min_distance_px=self.locating.corner_spacing_px
        )
        try:
            self.reset()
            out = self.step(frame)
        finally:
            self.tracker_settings = settings
            self.reset()
        return out

    def found_sigma_m(self, points: np.ndarray) -> float:
        """Noise per axis (metres) of keypoints re-found in one frame (:meth:`find`), at the
        median depth of ``points`` (N, 3): ``LocateSettings.sigma_px`` pixels there."""
        z = points[np.isfinite(points).all(axis=1), 2]
        return float(self.locating.sigma_px * (np.median(z) if len(z) else 1.0) / self.intrinsics.fx)

    # -- locating ------------------------------------------------------------------------------
    @property
    def _unplaced(self) -> np.ndarray:
        """(N,) bool, keypoints on bodies the kinematics do not reach (neither static nor the
        child of a joint): all of them without kinematics."""
        if self.kinematics is None:
            return np.ones(self.n_keypoints, bool)
        placed = self.static_nodes | {jt.child for jt in self.joints}
        return ~np.isin(self.kinematics.keypoint_node, list(placed))

    def corner_distances(self, gray: np.ndarray, pixels: np.ndarray, max_hamming: int) -> np.ndarray:
        """(K, N) ORB distance of each corner at ``pixels`` (K, 2) to each model keypoint, the
        least over the keypoint's views and the corner's descriptors at the sweep of angles,
        where it is at most ``max_hamming`` (10_000 elsewhere)."""
        out = np.full((len(pixels), self.n_keypoints), 10_000, np.int32)
        if len(pixels) == 0 or len(self.descriptors) == 0:
            return out
        # every corner at every angle in one call: ORB describes each given keypoint on its own,
        # and the image's pyramid and blur are then made once, not once an angle
        angles = np.arange(0.0, 360.0, self.locating.angle_step_deg).tolist()
        uv = np.asarray(pixels, float).tolist()
        kps = [cv2.KeyPoint(u, v, ORB_PATCH_PX, a, 0, 0, i) for a in angles for i, (u, v) in enumerate(uv)]
        kept, desc = self._orb.compute(gray, kps)
        if desc is None or not kept:
            return out
        rows = np.array([k.class_id for k in kept])
        pairs = [
            (rows[i + m.queryIdx], m.trainIdx, m.distance)
            for i in range(0, len(desc), 512)  # (the matcher slows down on many queries at once)
            for ms in self._bf.radiusMatch(desc[i : i + 512], self.descriptors, max_hamming + 0.5)
            for m in ms
        ]
        if pairs:
            r, v, d = (np.array(x) for x in zip(*pairs))
            np.minimum.at(out, (r, self.owner[v]), np.rint(d).astype(np.int32))
        return out

    def locate(self, frame: RGBDFrame, tracked: TrackedFrame, given: np.ndarray | None = None) -> Located:
        """Which of ``tracked``'s corners (the tracker's first step on ``frame``) are which model
        keypoints, by the model's kinematics and descriptors.

        The static bodies' keypoints are predicted where identification saw them; then, joint by
        joint with parents first, every value of the joint on a grid (revolute: all round) puts
        the child's keypoints somewhere, and the value that puts most of them within
        ``gate_m`` of a corner whose descriptor is near theirs (at any of the sweep's angles)
        wins; Gauss-Newton on those corners refines it before the children below are searched.
        A joint whose child is not found so (fewer than ``min_keypoints``, or a runner-up too
        near) is searched again together with a joint below it (:meth:`_locate_pair`, the same
        rule on the pair); failing that it is left unknown, and so is all below it. Each keypoint
        then takes the nearest agreeing corner, each corner one keypoint. Joints with a finite
        value in ``given`` (J,) are taken at it, not searched.
        """
        kin, s = self.kinematics, self.locating
        gray = cv2.cvtColor(frame.rgb, cv2.COLOR_RGB2GRAY)
        points = tracked.points_cam
        near = self.corner_distances(gray, tracked.pixels, s.max_hamming) <= s.max_hamming
        near &= np.isfinite(points).all(axis=1)[:, None]
        node = kin.keypoint_node
        theta = np.zeros(len(self.joints))
        support = np.zeros((len(self.joints), 2), np.int64)
        known = {0} | self.static_nodes
        gate2 = (s.gate_px * points[:, 2] / self.intrinsics.fx) ** 2  # (K,), NaN where no point

        def hits(th: np.ndarray, kps: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            """Per keypoint of ``kps`` its nearest agreeing corner within the gate (-1: none)."""
            pred = kin.keypoints_at(th, kps)
            d2 = ((pred[:, None, :] - points[None]) ** 2).sum(axis=2)
            d2 = np.where(near[:, kps].T & (d2 < gate2[None]), d2, np.inf)
            best = np.argmin(d2, axis=1) if len(points) else np.zeros(len(kps), int)
            ok = np.isfinite(d2[np.arange(len(kps)), best]) if len(points) else np.zeros(len(kps), bool)
            return np.where(ok, best, -1), d2

        def refine(theta: np.ndarray, free: list[int], kps: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            """Gauss-Newton of joints ``free`` on the corners the keypoints ``kps`` agree with,
            then those corners taken again; returns theta and each keypoint's corner."""
            for _ in range(3):
                corner, _ = hits(theta, kps)
                ok = corner >= 0
                if ok.sum() < s.min_keypoints:
                    break
                theta = kin.fit_joints(theta, free, kps[ok], points[corner[ok]])
            return theta, hits(theta, kps)[0]

        def clear(best: int, runner_up: int) -> bool:
            return best - runner_up >= s.min_margin and runner_up <= s.max_runner_up * best

        paired: set[int] = set()  # joints placed together with their parent joint
        for j, jt in enumerate(self.joints):
            if j in paired:
                continue
            if jt.parent not in known:
                theta[j] = np.nan
                continue
            if given is not None and np.isfinite(given[j]):  # placed already: taken as it is
                theta[j] = given[j]
                known.add(jt.child)
                continue
            kps = np.flatnonzero((node == jt.child) & near.any(axis=0))
            if len(kps) >= s.min_keypoints:
                ck, cc = np.nonzero(near[:, kps].T)  # candidate pairs: keypoint (of kps), corner
                grid = self._grid(j)
                score = self._scores(theta, j, grid, kps, ck, points[cc], gate2[cc])
                top = int(np.argmax(score))
                theta[j] = grid[top]
                support[j] = score[top], score[self._far(theta, j, grid, kps)].max(initial=0)
                theta, corner = refine(theta, [j], kps)
                if clear(*support[j]) and (corner >= 0).sum() >= s.min_keypoints:
                    known.add(jt.child)
                    continue
            # a small link (a turret, a wrist) shows too few keypoints to be placed alone: placed
            # with a link below it, whose keypoints both joints move
            for k in [k for k, kt in enumerate(self.joints) if kt.parent == jt.child and k > j]:
                pair = self._locate_pair(theta, j, k, near, points, gate2)
                if pair is None:
                    continue
                th, sup = pair
                both = np.flatnonzero(np.isin(node, [jt.child, self.joints[k].child]) & near.any(axis=0))
                below = np.flatnonzero((node == self.joints[k].child) & near.any(axis=0))
                th, _ = refine(th, [j, k], both)
                support[j] = support[k] = sup
                if clear(*sup) and (hits(th, below)[0] >= 0).sum() >= s.min_keypoints:
                    theta = th
                    known |= {jt.child, self.joints[k].child}
                    paired.add(k)
                    break
            else:
                theta[j] = np.nan
        placed = np.flatnonzero(np.isin(node, list(known - {0})))
        safe = np.where(np.isfinite(theta), theta, 0.0)
        corner, d2 = hits(safe, placed)
        # one keypoint a corner: the nearest keeps it
        claim = np.full(len(points), np.inf)
        np.minimum.at(claim, corner[corner >= 0], d2[np.flatnonzero(corner >= 0), corner[corner >= 0]])
        keep = corner >= 0
        keep[keep] = d2[np.flatnonzero(keep), corner[keep]] <= claim[corner[keep]]
        out = np.full(self.n_keypoints, -1, np.int64)
        out[placed[keep]] = corner[keep]
        found = (
            np.bincount(node[out >= 0] - 1, minlength=self.mechanism.n_bodies)
            if (out >= 0).any()
            else np.zeros(self.mechanism.n_bodies, int)
        )
        self.last_located = Located(out, theta, found.astype(np.int64), support)
        return self.last_located

    def _scores(
        self,
        theta: np.ndarray,
        j: int,
        grid: np.ndarray,
        kps: np.ndarray,
        pair_kp: np.ndarray,
        pair_point: np.ndarray,
        pair_gate2: np.ndarray,
    ) -> np.ndarray:
        """(G,) per value of joint ``j`` on ``grid``, how many of ``kps`` land within the gate of a
        candidate corner: the pairs' keypoint (P,) (row of ``kps``), the corner's point (P, 3) and
        squared gate (P,), metres."""
        out = np.zeros(len(grid), np.int64)
        step = max(1, 200_000 // max(len(pair_kp), 1))  # grid values at a time: bounded memory
        for g in range(0, len(grid), step):
            pred = self.kinematics.keypoints_along(theta, j, grid[g : g + step], kps)[:, pair_kp]
            out[g : g + step] = _distinct_hits(((pred - pair_point) ** 2).sum(axis=2) < pair_gate2, pair_kp, len(kps))
        return out

    def _apart(self, j: int, values: np.ndarray, value: float) -> np.ndarray:
        """(G,) bool, the ``values`` of joint ``j`` more than ``distinct_deg`` / ``distinct_m`` from ``value``."""
        s = self.locating
        if self.joints[j].type == "revolute":
            return np.abs(np.angle(np.exp(1j * (values - value)))) > np.radians(s.distinct_deg)
        return np.abs(values - value) > s.distinct_m

    def _far(self, theta: np.ndarray, j: int, values: np.ndarray, kps: np.ndarray) -> np.ndarray:
        """(G,) bool, the ``values`` of joint ``j`` far from its value in ``theta``: by more than
        ``distinct_deg`` / ``distinct_m``, and than moves the keypoints ``kps`` it turns (or slides)
        ``distinct_gates`` gates at their RMS distance from the axis (a short link, or keypoints
        near its axis, stay on their corners over a wider peak; a value on that peak's flank is the
        same answer, not a second one)."""
        s, kin = self.locating, self.kinematics
        gate_m = s.gate_px / self.intrinsics.fx * np.median(kin.keypoints_at(theta, kps)[:, 2]) if len(kps) else 0.0
        if self.joints[j].type == "revolute":
            axis, point = kin.joint_axis_at(theta, j)
            r = kin.keypoints_at(theta, kps) - point
            radius = np.sqrt(np.mean(np.sum(np.cross(r, axis) ** 2, axis=1))) if len(kps) else np.inf
            distinct = max(np.radians(s.distinct_deg), s.distinct_gates * gate_m / max(radius, 1e-6))
            return np.abs(np.angle(np.exp(1j * (values - theta[j])))) > distinct
        return np.abs(values - theta[j]) > max(s.distinct_m, s.distinct_gates * gate_m)

    def _locate_pair(
        self, theta: np.ndarray, j: int, k: int, near: np.ndarray, points: np.ndarray, gate2: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray] | None:
        """Joints ``j`` and ``k`` (``k``'s parent is ``j``'s child) searched together: every pair of
        their grid values, scored by the keypoints of both children on agreeing corners.

        Returns the joint values with the best pair set, and (best, runner-up) support, the
        runner-up being the best pair with either value far from the best's; None when the
        children have fewer than ``min_keypoints`` keypoints with a near corner between them.
        For each value of ``j``, a (keypoint, corner) candidate is kept only when the corner lies
        within the gate of the circle (revolute ``k``; line, prismatic) the keypoint sweeps as
        ``k`` moves: an exact test, and few pass it."""
        kin, s = self.kinematics, self.locating
        node = kin.keypoint_node
        kj = np.flatnonzero((node == self.joints[j].child) & near.any(axis=0))
        kk = np.flatnonzero((node == self.joints[k].child) & near.any(axis=0))
        if len(kj) + len(kk) < s.min_keypoints or len(kk) == 0:
            return None
        grid_j, grid_k = self._grid(j), self._grid(k)
        # the child of j alone: its keypoints do not move with k
        cj, dj = np.nonzero(near[:, kj].T)
        score_j = self._scores(theta, j, grid_j, kj, cj, points[dj], gate2[dj])
        ck, dk = np.nonzero(near[:, kk].T)
        gate = np.sqrt(gate2[dk])
        revolute = self.joints[k].type == "revolute"
        score = np.zeros((len(grid_j), len(grid_k)), np.int64)
        th = theta.copy()
        for g, value in enumerate(grid_j):
            th[j], th[k] = value, 0.0
            y = kin.keypoints_at(th, kk)  # at k = 0
            axis, pivot = kin.joint_axis_at(th, k)
            rc, ry = points[dk] - pivot, y[ck] - pivot
            if revolute:  # distance from the corner to the circle the keypoint sweeps
                hc, hy = rc @ axis, ry @ axis
                dc = np.linalg.norm(rc - hc[:, None] * axis, axis=1)
                dy = np.linalg.norm(ry - hy[:, None] * axis, axis=1)
                keep = (hc - hy) ** 2 + (dc - dy) ** 2 < gate**2
            else:  # ... to the line it slides along
                off = rc - ry
                keep = np.linalg.norm(off - (off @ axis)[:, None] * axis, axis=1) < gate
            if keep.any():
                score[g] = self._scores(th, k, grid_k, kk, ck[keep], points[dk[keep]], gate2[dk[keep]])
            score[g] += score_j[g]
        a, b = np.unravel_index(int(np.argmax(score)), score.shape)
        out = theta.copy()
        out[j], out[k] = grid_j[a], grid_k[b]
        # the runner-up: the best pair that puts the keypoints elsewhere, distinct_gates gates
        # RMS from where the best puts them (the pair's peak is a ridge: one joint turned, the
        # other back, the lower link barely moves), and one of the values distinct from the best's
        both = np.concatenate([kj, kk])
        best_at = kin.keypoints_at(out, both)
        gate_m = s.gate_px / self.intrinsics.fx * np.median(best_at[:, 2])
        apart = self._apart(j, grid_j, out[j])[:, None] | self._apart(k, grid_k, out[k])[None, :]
        # (counted where it could matter to the rule, or is at least half the best)
        contender = apart & (score >= min(0.5 * score[a, b], score[a, b] - s.min_margin + 1))
        far = np.zeros_like(contender)
        for g in np.flatnonzero(contender.any(axis=1)):
            th[j], th[k] = grid_j[g], 0.0
            moved = kin.keypoints_along(th, k, grid_k, both) - best_at  # (G_k, n, 3)
            far[g] = contender[g] & (np.sqrt((moved**2).sum(axis=2).mean(axis=1)) > s.distinct_gates * gate_m)
        return out, np.array([score[a, b], score[far].max(initial=0)], np.int64)

    def _grid(self, j: int) -> np.ndarray:
        """The values of joint ``j`` the search tries."""
        s, jt = self.locating, self.joints[j]
        if jt.type == "revolute":
            return np.radians(np.arange(-180.0, 180.0, s.revolute_step_deg))
        lo, hi = self._prismatic_range[j]
        pad = s.prismatic_margin * (hi - lo)
        return np.arange(lo - pad, hi + pad + s.prismatic_step_m, s.prismatic_step_m)


def _member(ids: np.ndarray, *keys) -> np.ndarray:
    """(K,) bool, which of the track ``ids`` are keys of one of ``keys`` (dicts or sets): a
    lookup each (``np.isin`` sorts both sides, some 50 us on a few dozen)."""
    return np.fromiter((any(i in k for k in keys) for i in ids.tolist()), bool, len(ids))


def _nodes_in(node: np.ndarray, nodes: set[int]) -> np.ndarray:
    """(N,) bool, which entries of ``node`` (N,) are among ``nodes``."""
    table = np.zeros(int(node.max(initial=0)) + 1, bool)
    table[[n for n in nodes if n < len(table)]] = True
    return table[node]


def _distinct_hits(inside: np.ndarray, keypoint: np.ndarray, n: int) -> np.ndarray:
    """(G,) how many distinct keypoints have a candidate inside the gate: ``inside`` (G, P) bool
    per candidate pair, ``keypoint`` (P,) the pair's keypoint (of ``n``)."""
    if inside.shape[1] == 0:
        return np.zeros(len(inside), np.int64)
    per = np.zeros((len(inside), n), bool)
    rows, cols = np.nonzero(inside)
    per[rows, keypoint[cols]] = True
    return per.sum(axis=1)
