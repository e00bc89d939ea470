"""The model's keypoints followed through a stream of RGB-D frames (the observer's eyes on images).

A :class:`~obik_vision.tracking.tracker.KeypointTracker` follows corners from frame to frame
(KLT, each track aligned to the patch where it was born, robust depth); every track it starts,
or re-identifies, is matched against the model's descriptors
(:class:`~obik_vision.observe.matching.KeypointMatcher`) and, when the match is unambiguous,
carries that keypoint while it lives. Each frame the model's joint values are fitted to the
keypoints followed, and a track that carries no keypoint takes the one the kinematics predict
at it when its descriptor is near. So a keypoint found once is followed by KLT, not matched
again every frame, and one lost is found again by its descriptor or its place. Wrong matches
are the observer's problem: RANSAC on each body drops them.

The first frame (no history) is located (:mod:`obik_vision.observe.locating`), and so is, every
few frames, a body the kinematics no longer place. The tracker follows only the bodies the
joints need, and looks for new corners only around them (:class:`FocusSettings`).
"""

from __future__ import annotations

import time
from collections.abc import Generator
from dataclasses import dataclass, replace

import cv2
import numpy as np

from obik_vision.camera import CameraIntrinsics, RGBDFrame
from obik_vision.errors import InputError
from obik_vision.kinematics import KinematicModel
from obik_vision.mechanism import Mechanism
from obik_vision.observe.locating import Located, LocateSettings, Locator, prismatic_range
from obik_vision.observe.matching import KeypointMatcher, Swept
from obik_vision.tracking.tracker import KeypointTracker, TrackedFrame, TrackerSettings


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
        ``ratio``, where it lies decides). A turning link's tracks end every few seconds, and
        the corners that replace them are seen turned from every view the model has of them
        (unoriented ORB), so they seldom pass the descriptor test alone: by descriptor alone a
        link that keeps turning loses its keypoints as fast as its tracks end, and is soon
        followed by too few to be placed.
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
class FollowSettings:
    """Placing the bodies from the keypoints followed, and looking again for those not placed.

    Attributes
    ----------
    min_followed : int
        Keypoints of a body followed for the kinematics to place it.
    relocate_after, relocate_every : int
        A body not placed is looked for where it was last placed; after ``relocate_after``
        frames, corners are taken over the whole image and the body is searched for as in a
        frame with no history (near where it could be), and again ``relocate_every`` frames
        after a search that did not find it.
    search_every : int
        A search costs many frames' following (a link searched with the joint above it: every
        pair of their values), so no frame pays for it whole: it is run a piece at a time on one
        frame in this many ...
    search_budget_s : float
        ... for this long (wall time; the piece under way is finished, and one piece at least
        is done), on the corners of the
        frame it started on; what it finds is taken for the tracks that still live. A body the
        model lacks is searched for all along, and the frames keep their latency.
    """

    min_followed: int = 3
    relocate_after: int = 5
    relocate_every: int = 6
    search_every: int = 3
    search_budget_s: float = 0.008


class ModelKeypoints:
    """Follows the model's keypoints through a stream of RGB-D frames.

    Parameters
    ----------
    mechanism : Mechanism, from ``model.json``
    intrinsics : CameraIntrinsics, the stream's (its size must be the model's camera's)
    tracker : TrackerSettings, optional
    matching : MatchSettings, optional
    locate : LocateSettings, optional
    focus : FocusSettings, optional
    follow : FollowSettings, optional
    """

    def __init__(
        self,
        mechanism: Mechanism,
        intrinsics: CameraIntrinsics,
        tracker: TrackerSettings | None = None,
        matching: MatchSettings | None = None,
        locate: LocateSettings | None = None,
        focus: FocusSettings | None = None,
        follow: FollowSettings | None = None,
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
        self.matcher = KeypointMatcher(mechanism)
        self.intrinsics = intrinsics
        self.tracker_settings = tracker or TrackerSettings()
        self.matching = matching or MatchSettings()
        self.locating = locate or LocateSettings()
        self.focus = focus or FocusSettings()
        self.follow = follow or FollowSettings()
        # the kinematics that place the bodies (a model without joints: descriptors alone)
        self.kinematics: KinematicModel | None = mechanism.kinematics() if mechanism.joints else None
        self.static_nodes = mechanism.static_nodes
        self.locator = Locator(mechanism, intrinsics, self.matcher, self.locating) if mechanism.joints else None
        # the keypoints of the bodies a joint joins (without joints: every keypoint)
        if self.kinematics is not None:
            needed = {jt.child for jt in self.joints} | {jt.parent for jt in self.joints}
            self._needed = np.isin(self.kinematics.keypoint_node, list(needed - {0}))
        else:
            self._needed = np.ones(self.n_keypoints, bool)
        self.last_located: Located | None = None
        self.reset()

    @property
    def keypoint_of_track(self) -> dict[int, int]:
        """{track id: model keypoint} of the live tracks that carry one (a copy)."""
        return dict(self._keypoint_of)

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
        # track id -> its descriptor at the sweep's angles (:meth:`KeypointMatcher.sweep`), taken once
        self._near: dict[int, Swept] = {}
        self._dropped: set[int] = set()  # track ids that carry no keypoint again
        # a search for the bodies not placed (:meth:`_relocate`), under way over frames: its steps
        # and the track ids of the corners it searches; frames since one ended, and since started
        self._search: tuple[Generator[None, None, Located], np.ndarray] | None = None
        self._since_search = self.follow.relocate_every
        self._search_frames = 0

    def _match(self, track_ids: np.ndarray, allowed: np.ndarray | None = None) -> None:
        """Give new tracks the model keypoint their descriptor picks out, when unambiguous
        (among the keypoints ``allowed``, (N,) bool: default all)."""
        if len(track_ids) == 0 or self.matcher.n_views == 0 or (allowed is not None and not allowed.any()):
            return
        m = self.matching
        desc = np.stack([self.tracker.descriptors[int(i)] for i in track_ids])
        free = ~self._carried()  # (a keypoint a track carries is taken)
        rows, kps = self.matcher.match(desc, m.max_hamming, m.ratio, free if allowed is None else free & allowed)
        for tid, kp in zip(track_ids[rows], kps):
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
            placed = self._relocate(frame, tf, placed)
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

    def _relocate(self, frame: RGBDFrame, tf: TrackedFrame, placed: np.ndarray) -> np.ndarray:
        """Locate the bodies the joints do not place now (a body that was hidden, and moved
        meanwhile) as in a frame with no history (:meth:`locate`, the joints placed now taken
        as they are), on the corners that carry no keypoint within the reach of the missing
        joints: a search started ``relocate_after`` frames after a body was lost (a frame of
        corners over the whole image first), run a piece at a time (:class:`FollowSettings`).
        Returns (N,) bool, the keypoints of the bodies placed now: ``placed``, and those the
        search found when it ends on this frame."""
        f = self.follow
        if self._unplaced_for == 0:  # every body placed: nothing to look for
            self._search = None
            return placed
        if self._search is None:
            self._since_search += 1
            if self._unplaced_for <= f.relocate_after or self._since_search <= f.relocate_every:
                return placed
            rows = np.flatnonzero(~_member(tf.ids, self._keypoint_of, self._dropped) & self._within_reach(tf.pixels))
            sub = replace(tf, ids=tf.ids[rows], pixels=tf.pixels[rows], points_cam=tf.points_cam[rows])
            gray = cv2.cvtColor(frame.rgb, cv2.COLOR_RGB2GRAY)
            self._search, self._search_frames = (self.locator.search(gray, sub, given=self._theta.copy()), sub.ids), 0
        self._search_frames += 1
        if (self._search_frames - 1) % f.search_every:
            return placed
        steps, ids = self._search
        start = time.perf_counter()
        try:
            next(steps)  # (a piece at least: a search always ends)
            while time.perf_counter() - start < f.search_budget_s:
                next(steps)
            return placed
        except StopIteration as done:
            self._search, self._since_search = None, 0
            self.last_located = done.value
            return self._adopt(done.value, ids, tf)

    def _adopt(self, found: Located, ids: np.ndarray, tf: TrackedFrame) -> np.ndarray:
        """Take a search's answer (``found``, on the corners of the tracks ``ids`` of the frame it
        started on): the joints not placed now that it found clearly, and their keypoints for the
        tracks that still live (``tf``, this frame's). Returns (N,) bool, the keypoints of the
        bodies placed now."""
        node = self.kinematics.keypoint_node
        missing = ~np.isfinite(self._theta) & np.isfinite(found.joint_values)
        if missing.any():
            self._theta = np.where(missing, found.joint_values, self._theta)
            self._held = np.where(np.isfinite(self._theta), self._theta, self._held)
            bodies = {self.joints[j].child for j in np.flatnonzero(missing)}
            carried, live = self._carried(), set(tf.ids.tolist())
            for kp in np.flatnonzero(found.corner_of_keypoint >= 0):
                track = int(ids[found.corner_of_keypoint[kp]])
                if node[kp] in bodies and not carried[kp] and track in live and track not in self._keypoint_of:
                    self._keypoint_of[track] = int(kp)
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
                lo, hi = prismatic_range(jt)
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
        if not np.isfinite(guess).all() or not self._needed.any() or self._unplaced_for >= self.follow.relocate_after:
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
        least = self.follow.min_followed
        # joint by joint, parents first: the child's keypoints followed fit the joint
        for j, jt in enumerate(self.joints):
            on = node[kps] == jt.child
            if jt.parent not in known or on.sum() < least:
                theta[j] = np.nan
                continue
            if not np.isfinite(theta[j]):  # lost, and found again: from a few starts and the last value
                theta[j] = self._restart(theta, j, kps[on], pts[on], tol)
            use = on.copy()
            for _ in range(3):  # fit, keep the keypoints within the gate of the fit, again
                if use.sum() < least:
                    break
                theta = kin.fit_joints(theta, [j], kps[use], pts[use])
                r = np.linalg.norm(kin.keypoints_at(np.where(np.isfinite(theta), theta, 0.0), kps) - pts, axis=1)
                again = on & (r < tol * pts[:, 2])
                if (again == use).all():
                    break
                use = again
            if use.sum() >= least:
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
            lo, hi = prismatic_range(jt)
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

    def _label_predicted(self, tf: TrackedFrame, theta: np.ndarray, placed: np.ndarray, gray: np.ndarray) -> None:
        """Tracks without a keypoint take the free keypoint of a placed body predicted nearest
        them, within ``MatchSettings.gate_px`` and with a near descriptor; one each way."""
        m = self.matching
        free_kp = np.flatnonzero(placed & self._wanted & ~self._carried())
        cand = np.flatnonzero(
            ~_member(tf.ids, self._keypoint_of, self._dropped) & np.isfinite(tf.points_cam).all(axis=1)
        )
        if len(free_kp) == 0 or len(cand) == 0 or self.matcher.n_views == 0:
            return
        pts = tf.points_cam[cand]
        pred = self.kinematics.keypoints_at(np.where(np.isfinite(theta), theta, 0.0), free_kp)
        d2 = ((pts[:, None, :] - pred[None]) ** 2).sum(axis=2)
        gate2 = (m.gate_px * pts[:, 2] / self.intrinsics.fx) ** 2
        inside = d2 < gate2[:, None]
        # descriptors swept over angles (as in locating), once a track, for the tracks with a
        # free keypoint predicted near them, and compared with those keypoints' views alone
        rows = np.flatnonzero(inside.any(axis=1))
        fresh = rows[~_member(tf.ids[cand[rows]], self._near)]
        if len(fresh):
            # (on the part of the image around them: the same descriptors, without the whole
            # image's pyramid)
            swept = self.matcher.sweep(gray, tf.pixels[cand[fresh]], self.locating.angle_step_deg, crop=True)
            for i, t in enumerate(tf.ids[cand[fresh]].tolist()):
                self._near[int(t)] = Swept(swept.words[i : i + 1], swept.kept[i : i + 1])
        near = np.zeros_like(inside)
        if len(rows):
            held = [self._near[int(t)] for t in tf.ids[cand[rows]].tolist()]
            swept = Swept(np.concatenate([h.words for h in held]), np.concatenate([h.kept for h in held]))
            r, c = np.nonzero(inside[rows])
            near[rows[r], c] = self.matcher.near_pairs(swept, r, free_kp[c], m.near_hamming)
        d2 = np.where(near, d2, np.inf)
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

    def locate(self, frame: RGBDFrame, tracked: TrackedFrame, given: np.ndarray | None = None) -> Located:
        """Which of ``tracked``'s corners (the tracker's step on ``frame``) are which model
        keypoints (:meth:`~obik_vision.observe.locating.Locator.locate`; the joints with a finite
        value in ``given`` (J,) are taken at it); kept as :attr:`last_located`."""
        gray = cv2.cvtColor(frame.rgb, cv2.COLOR_RGB2GRAY)
        self.last_located = self.locator.locate(gray, tracked, given)
        return self.last_located

    @property
    def _unplaced(self) -> np.ndarray:
        """(N,) bool, keypoints on bodies the kinematics do not reach (neither static nor the
        child of a joint): all of them without kinematics."""
        if self.kinematics is None:
            return np.ones(self.n_keypoints, bool)
        placed = self.static_nodes | {jt.child for jt in self.joints}
        return ~np.isin(self.kinematics.keypoint_node, list(placed))


def _member(ids: np.ndarray, *keys) -> np.ndarray:
    """(K,) bool, which of the track ``ids`` are keys of one of ``keys`` (dicts or sets): a
    lookup each (``np.isin`` sorts both sides, which costs more than that on a few dozen ids)."""
    return np.fromiter((any(i in k for k in keys) for i in ids.tolist()), bool, len(ids))


def _nodes_in(node: np.ndarray, nodes: set[int]) -> np.ndarray:
    """(N,) bool, which entries of ``node`` (N,) are among ``nodes``."""
    table = np.zeros(int(node.max(initial=0)) + 1, bool)
    table[[n for n in nodes if n < len(table)]] = True
    return table[node]
