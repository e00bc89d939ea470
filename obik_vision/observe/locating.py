"""A frame with no history (a goal image, a stream's first frame): the model's bodies located.

The bodies are placed one joint at a time, parents first, by the joint value whose predicted
keypoints land on the most corners with a near descriptor. The tracker's ORB is unoriented and
a link that turned in the image shows its corners turned, so each corner's descriptor is taken
at a sweep of keypoint angles and the nearest of them counts; the background shows through a
thin link's patch and changes with the pose, so a descriptor only has to be near
(``LocateSettings.max_hamming``), not unambiguous: where the corner lies decides. A body whose
joint value no corners agree on is not found. A link that shows too few keypoints to be placed
alone (a small turret at the root of a chain) is placed together with a link below it, both
joints searched at once: the lower link's keypoints turn with both.

Descriptors are compared only where the geometry lets a corner be a keypoint (a sweep of
angles is 36 descriptors a corner): a static body's keypoint with the corners within the gate
of where identification saw it; a joint's child's keypoints, once its parent is placed, with
the corners within the gate of the circle (or line) each sweeps as the joint moves; and a link
searched with the joint above it, with the corners within the reach of that joint's axis.
No other corner could count for the keypoint at any value the search tries.
"""

from __future__ import annotations

from collections.abc import Generator
from dataclasses import dataclass

import numpy as np

from obik_vision.camera import CameraIntrinsics
from obik_vision.mechanism import Joint, Mechanism
from obik_vision.observe.matching import KeypointMatcher, Swept
from obik_vision.tracking.tracker import TrackedFrame
from obik_vision.tracks import DESCRIPTOR_BYTES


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
        The noise of re-found corners per axis, pixels at their depth: a corner found again
        with no history is a FAST corner on the same texture, at the pixel where it is detected
        again, not the tracked point followed to a fraction of a pixel, so it is off by up to
        about a pixel; :meth:`ModelKeypoints.found_sigma_m` turns it into metres for the observer.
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
        distance from the axis: a turn moves a keypoint by its distance from the axis times the
        angle, so the keypoints of a short link (or near its axis) stay within the gate of their
        corners over more than ``distinct_deg`` either side of the best value; its peak is that
        wide, and its flank is not a second answer.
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
        searched together (:meth:`Locator._locate_pair`) both rows are the pair's
    """

    corner_of_keypoint: np.ndarray
    joint_values: np.ndarray
    keypoints_found: np.ndarray
    support: np.ndarray


def prismatic_range(joint: Joint) -> tuple[float, float]:
    """A prismatic joint's observed range, metres (+-0.1 m where identification saw none)."""
    return joint.observed_range or (-0.1, 0.1)


class Locator:
    """Locates the model's bodies among a frame's corners, with no history.

    Parameters
    ----------
    mechanism : Mechanism, with joints
    intrinsics : CameraIntrinsics
    matcher : KeypointMatcher, the model's keypoints by their descriptors
    settings : LocateSettings, optional
    """

    def __init__(
        self,
        mechanism: Mechanism,
        intrinsics: CameraIntrinsics,
        matcher: KeypointMatcher,
        settings: LocateSettings | None = None,
    ) -> None:
        self.mechanism = mechanism
        self.joints = mechanism.joints
        self.n_keypoints = mechanism.n_keypoints
        self.intrinsics = intrinsics
        self.matcher = matcher
        self.settings = settings or LocateSettings()
        self.kinematics = mechanism.kinematics()
        self.static_nodes = mechanism.static_nodes
        self._placed = np.isfinite(self.kinematics.keypoint_ref).all(axis=1)  # keypoints with a place
        self._reach = [self._reach_of(j) for j in range(len(self.joints))]

    def _reach_of(self, j: int) -> float:
        """How far from joint ``j``'s point (:meth:`KinematicModel.joint_axis_at` at the
        reference configuration) the keypoints below it can be, at any joint values the search
        tries, metres: distances on a rigid body keep, so its own keypoints' distance, or a
        joint below's distance plus that joint's reach (the triangle inequality); a prismatic
        joint adds its widest travel."""
        kin = self.kinematics
        zero = np.zeros(len(self.joints))
        _, point = kin.joint_axis_at(zero, j)
        child = self.joints[j].child
        own = kin.keypoint_ref[(kin.keypoint_node == child) & np.isfinite(kin.keypoint_ref).all(axis=1)]
        r = float(np.linalg.norm(own - point, axis=1).max(initial=0.0))
        for k, kt in enumerate(self.joints):
            if kt.parent == child:
                r = max(r, float(np.linalg.norm(kin.joint_axis_at(zero, k)[1] - point)) + self._reach_of(k))
        if self.joints[j].type == "prismatic":
            r += float(np.abs(self._grid(j)).max())
        return r

    def locate(self, gray: np.ndarray, tracked: TrackedFrame, given: np.ndarray | None = None) -> Located:
        """:meth:`search` run to its end."""
        return finish(self.search(gray, tracked, given))

    def search(
        self, gray: np.ndarray, tracked: TrackedFrame, given: np.ndarray | None = None
    ) -> Generator[None, None, Located]:
        """Which of ``tracked``'s corners (the tracker's step on the frame whose grey image is
        ``gray`` (H, W) uint8) are which model keypoints, by the model's kinematics and descriptors.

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

        A generator: it yields after each small piece of work (a few corners described, a few
        values of a joint pair scored) and returns the :class:`Located`, so a caller can spread
        one search over many frames (:func:`finish` runs it whole).
        """
        kin, s = self.kinematics, self.settings
        points = tracked.points_cam
        node = kin.keypoint_node
        theta = np.zeros(len(self.joints))
        support = np.zeros((len(self.joints), 2), np.int64)
        known = {0} | self.static_nodes
        gate2 = (s.gate_px * points[:, 2] / self.intrinsics.fx) ** 2  # (K,), NaN where no point
        pairs = _Pairs(self.matcher, gray, tracked.pixels, np.isfinite(points).all(axis=1), s)
        near = pairs.near  # (K, N) bool, filled as the search asks (see the module's note)
        static = np.flatnonzero(_nodes_in(node, self.static_nodes))
        yield from pairs.ask(static, self._gated(theta, static, points, gate2))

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
            child = np.flatnonzero((node == jt.child) & self._placed)
            if given is not None and np.isfinite(given[j]):  # placed already: taken as it is
                theta[j] = given[j]
                known.add(jt.child)
                yield from pairs.ask(child, self._gated(theta, child, points, gate2))
                continue
            yield from pairs.ask(child, self._swept_by(theta, j, child, points, gate2))
            kps = child[near[:, child].any(axis=0)]
            if len(kps) >= s.min_keypoints:
                ck, cc = np.nonzero(near[:, kps].T)  # candidate pairs: keypoint (of kps), corner
                grid = self._grid(j)
                score = yield from self._scores(theta, j, grid, kps, ck, points[cc], gate2[cc])
                top = int(np.argmax(score))
                theta[j] = grid[top]
                support[j] = score[top], score[self._far(theta, j, grid, child)].max(initial=0)
                theta, corner = refine(theta, [j], kps)
                if clear(*support[j]) and (corner >= 0).sum() >= s.min_keypoints:
                    known.add(jt.child)
                    continue
            # a small link (a turret, a wrist) shows too few keypoints to be placed alone: placed
            # with a link below it, whose keypoints both joints move
            for k in [k for k, kt in enumerate(self.joints) if kt.parent == jt.child and k > j]:
                lower = np.flatnonzero((node == self.joints[k].child) & self._placed)
                yield from pairs.ask(lower, self._within_reach(theta, j, lower, points, gate2))
                pair = yield from self._locate_pair(theta, j, k, near, points, gate2)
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
        return Located(out, theta, found.astype(np.int64), support)

    def _gated(self, theta: np.ndarray, kps: np.ndarray, points: np.ndarray, gate2: np.ndarray) -> np.ndarray:
        """(n, K) bool, the corners (``points`` (K, 3), squared gates ``gate2`` (K,)) within the
        gate of where ``theta`` puts each of the keypoints ``kps`` (n,)."""
        pred = self.kinematics.keypoints_at(np.where(np.isfinite(theta), theta, 0.0), kps)
        return ((pred[:, None, :] - points[None]) ** 2).sum(axis=2) < gate2[None]

    def _swept_by(
        self, theta: np.ndarray, j: int, kps: np.ndarray, points: np.ndarray, gate2: np.ndarray
    ) -> np.ndarray:
        """(n, K) bool, the corners within the gate of the circle (revolute joint ``j``) or the
        line (prismatic) each keypoint of ``kps`` (n,) sweeps as joint ``j`` moves, the joints
        above it at ``theta``."""
        kin = self.kinematics
        th = theta.copy()
        th[j] = 0.0
        y = kin.keypoints_at(th, kps)
        axis, pivot = kin.joint_axis_at(th, j)
        rc, ry = points - pivot, y - pivot  # (K, 3), (n, 3)
        if self.joints[j].type == "revolute":  # distance from the corner to the keypoint's circle
            hc, hy = rc @ axis, ry @ axis
            dc = np.linalg.norm(rc - hc[:, None] * axis, axis=1)
            dy = np.linalg.norm(ry - hy[:, None] * axis, axis=1)
            d2 = (hc[None] - hy[:, None]) ** 2 + (dc[None] - dy[:, None]) ** 2
        else:  # ... to its line
            off = rc[None] - ry[:, None]
            d2 = ((off - (off @ axis)[..., None] * axis) ** 2).sum(axis=2)
        return d2 < gate2[None]

    def _within_reach(
        self, theta: np.ndarray, j: int, kps: np.ndarray, points: np.ndarray, gate2: np.ndarray
    ) -> np.ndarray:
        """(n, K) bool, for each of ``kps`` (n,) (below joint ``j``) the corners within the
        reach of joint ``j``'s point (:meth:`_reach_of`) and the gate, the joints above at ``theta``."""
        _, point = self.kinematics.joint_axis_at(np.where(np.isfinite(theta), theta, 0.0), j)
        r = self._reach[j] + np.sqrt(gate2)
        inside = np.linalg.norm(points - point, axis=1) < r
        return np.broadcast_to(inside, (len(kps), len(points)))

    def _scores(
        self,
        theta: np.ndarray,
        j: int,
        grid: np.ndarray,
        kps: np.ndarray,
        pair_kp: np.ndarray,
        pair_point: np.ndarray,
        pair_gate2: np.ndarray,
    ) -> Generator[None, None, np.ndarray]:
        """(G,) per value of joint ``j`` on ``grid``, how many of ``kps`` land within the gate of a
        candidate corner: the pairs' keypoint (P,) (row of ``kps``), the corner's point (P, 3) and
        squared gate (P,), metres. Yields after each piece of the grid (:meth:`search`)."""
        out = np.zeros(len(grid), np.int64)
        step = max(1, 20_000 // max(len(pair_kp), 1))  # grid values at a time: bounded memory and time
        for g in range(0, len(grid), step):
            pred = self.kinematics.keypoints_along(theta, j, grid[g : g + step], kps)[:, pair_kp]
            out[g : g + step] = _distinct_hits(((pred - pair_point) ** 2).sum(axis=2) < pair_gate2, pair_kp, len(kps))
            yield
        return out

    def _apart(self, j: int, values: np.ndarray, value: float) -> np.ndarray:
        """(G,) bool, the ``values`` of joint ``j`` more than ``distinct_deg`` / ``distinct_m`` from ``value``."""
        s = self.settings
        if self.joints[j].type == "revolute":
            return np.abs(np.angle(np.exp(1j * (values - value)))) > np.radians(s.distinct_deg)
        return np.abs(values - value) > s.distinct_m

    def _far(self, theta: np.ndarray, j: int, values: np.ndarray, kps: np.ndarray) -> np.ndarray:
        """(G,) bool, the ``values`` of joint ``j`` far from its value in ``theta``: by more than
        ``distinct_deg`` / ``distinct_m``, and than moves the keypoints ``kps`` it turns (or slides)
        ``distinct_gates`` gates at their RMS distance from the axis (a short link, or keypoints
        near its axis, stay on their corners over a wider peak; a value on that peak's flank is the
        same answer, not a second one)."""
        s, kin = self.settings, self.kinematics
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
    ) -> Generator[None, None, tuple[np.ndarray, np.ndarray] | None]:
        """Joints ``j`` and ``k`` (``k``'s parent is ``j``'s child) searched together: every pair of
        their grid values, scored by the keypoints of both children on agreeing corners.

        Returns the joint values with the best pair set, and (best, runner-up) support, the
        runner-up being the best pair with either value far from the best's; None when the
        children have fewer than ``min_keypoints`` keypoints with a near corner between them.
        For each value of ``j``, a (keypoint, corner) candidate is kept only when the corner lies
        within the gate of the circle (revolute ``k``; line, prismatic) the keypoint sweeps as
        ``k`` moves: an exact test, and few pass it."""
        kin, s = self.kinematics, self.settings
        node = kin.keypoint_node
        kj = np.flatnonzero((node == self.joints[j].child) & near.any(axis=0))
        kk = np.flatnonzero((node == self.joints[k].child) & near.any(axis=0))
        if len(kj) + len(kk) < s.min_keypoints or len(kk) == 0:
            return None
        grid_j, grid_k = self._grid(j), self._grid(k)
        # the child of j alone: its keypoints do not move with k
        cj, dj = np.nonzero(near[:, kj].T)
        score_j = yield from self._scores(theta, j, grid_j, kj, cj, points[dj], gate2[dj])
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
                score[g] = yield from self._scores(th, k, grid_k, kk, ck[keep], points[dk[keep]], gate2[dk[keep]])
            else:
                yield
            score[g] += score_j[g]
        a, b = np.unravel_index(int(np.argmax(score)), score.shape)
        out = theta.copy()
        out[j], out[k] = grid_j[a], grid_k[b]
        # the runner-up: the best pair that puts the keypoints elsewhere, distinct_gates gates
        # RMS from where the best puts them (the pair's peak is a ridge: one joint turned, the
        # other back, the lower link barely moves), and one of the values distinct from the best's
        both = np.flatnonzero(np.isin(node, [self.joints[j].child, self.joints[k].child]) & self._placed)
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
            yield
        return out, np.array([score[a, b], score[far].max(initial=0)], np.int64)

    def _grid(self, j: int) -> np.ndarray:
        """The values of joint ``j`` the search tries."""
        s, jt = self.settings, self.joints[j]
        if jt.type == "revolute":
            return np.radians(np.arange(-180.0, 180.0, s.revolute_step_deg))
        lo, hi = prismatic_range(jt)
        pad = s.prismatic_margin * (hi - lo)
        return np.arange(lo - pad, hi + pad + s.prismatic_step_m, s.prismatic_step_m)


# corners described at a time in a search (each 36 ORB descriptors): a piece of a frame's budget
SWEEP_CHUNK = 16


class _Pairs:
    """Which (corner, keypoint) pairs are near by descriptor (``LocateSettings.max_hamming``,
    at any of the sweep's angles), found for the pairs asked: each corner swept once, when a
    pair first needs it, and compared with its keypoint's views alone.

    Attributes
    ----------
    near : (K, N) bool, the answer for the pairs asked (False for the others)
    """

    def __init__(
        self, matcher: KeypointMatcher, gray: np.ndarray, pixels: np.ndarray, usable: np.ndarray, s: LocateSettings
    ) -> None:
        self.matcher, self.gray, self.pixels, self.usable, self.settings = matcher, gray, pixels, usable, s
        self.near = np.zeros((len(pixels), matcher.n_keypoints), bool)
        self._asked = np.zeros_like(self.near)
        n_angles = len(np.arange(0.0, 360.0, s.angle_step_deg))  # (as the sweep takes them)
        self._swept = Swept(
            np.zeros((len(pixels), n_angles, DESCRIPTOR_BYTES // 8), np.uint64), np.zeros((len(pixels), n_angles), bool)
        )
        self._done = np.zeros(len(pixels), bool)  # corners swept

    def ask(self, kps: np.ndarray, candidates: np.ndarray) -> Generator[None, None, None]:
        """Settle the pairs of keypoints ``kps`` (n,) and the corners ``candidates`` (n, K) bool
        marks, with a 3D point, not settled already; yields after each ``SWEEP_CHUNK`` corners
        described (:meth:`Locator.search`)."""
        k, c = np.nonzero(candidates & self.usable[None] & ~self._asked[:, kps].T)
        if len(k) == 0:
            return
        kp = kps[k]
        self._asked[c, kp] = True
        new = np.unique(c[~self._done[c]])
        for i in range(0, len(new), SWEEP_CHUNK):  # (on the part of the image around them: the same descriptors)
            rows = new[i : i + SWEEP_CHUNK]
            swept = self.matcher.sweep(self.gray, self.pixels[rows], self.settings.angle_step_deg, crop=True)
            self._swept.words[rows], self._swept.kept[rows] = swept.words, swept.kept
            self._done[rows] = True
            yield
        self.near[c, kp] = self.matcher.near_pairs(self._swept, c, kp, self.settings.max_hamming)


def finish(steps: Generator[None, None, Located]) -> Located:
    """The answer of a search (:meth:`Locator.search`) run to its end."""
    while True:
        try:
            next(steps)
        except StopIteration as done:
            return done.value


def _nodes_in(node: np.ndarray, nodes: set[int]) -> np.ndarray:
    """(N,) bool, which entries of ``node`` (N,) are among ``nodes``."""
    return np.isin(node, list(nodes)) if nodes else np.zeros(len(node), bool)


def _distinct_hits(inside: np.ndarray, keypoint: np.ndarray, n: int) -> np.ndarray:
    """(G,) how many distinct keypoints have a candidate inside the gate: ``inside`` (G, P) bool
    per candidate pair, ``keypoint`` (P,) the pair's keypoint (of ``n``)."""
    if inside.shape[1] == 0:
        return np.zeros(len(inside), np.int64)
    per = np.zeros((len(inside), n), bool)
    rows, cols = np.nonzero(inside)
    per[rows, keypoint[cols]] = True
    return per.sum(axis=1)
