"""The camera-only joint observer (paper section 2, steps (b) to (d)) built from ``model.json``.

For each new frame of keypoint positions: each body's pose against its reference shape by
Kabsch-Umeyama inside RANSAC (a few wrong matches do not move the answer), then every joint's
value from the relative pose of its child to its parent, constrained to the identified axis
(the rotation about it, or the child centroid's displacement along the direction), relative
to the reference configuration as in identification. A joint whose parent or child pose is
missing is reported missing, never held at a stale value. Joint velocities come from a
constant-velocity Kalman filter per joint.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from obik_vision.errors import InputError
from obik_vision.identify.poses import kabsch
from obik_vision.identify.values import AMBIGUOUS_CHI2, AMBIGUOUS_DEG, relative_joint_value
from obik_vision.observe.chain import chain_fit, chain_points, msac_inliers

RANSAC_ROUNDS = 32
ACCEL_STD = np.array([3.0, 0.5])  # Kalman process noise: revolute rad/s^2, prismatic m/s^2
INLIER_SIGMAS = 4.6  # a point is an inlier within 4.6 sigma in 3D: chi-square (3 dof) at 99.99%
MIN_POINTS = 3
AMBIGUOUS_M = 0.02  # a prismatic joint's AMBIGUOUS_DEG (identification's rule for values not decided)


def _rotation_about(axis: np.ndarray, angle_rad: float) -> np.ndarray:
    """(3, 3) rotation by ``angle_rad`` about the unit ``axis`` (Rodrigues)."""
    k = np.array([[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]], [-axis[1], axis[0], 0.0]])
    return np.eye(3) + np.sin(angle_rad) * k + (1.0 - np.cos(angle_rad)) * (k @ k)


@dataclass(frozen=True)
class ModelJoint:
    parent: int  # node: 0 camera, b + 1 body b
    child: int
    type: str
    axis: np.ndarray
    pivot: np.ndarray


@dataclass(frozen=True)
class Observation:
    """What the observer saw in one frame.

    Attributes
    ----------
    joint_values : (J,) float64, rad or m relative to the reference configuration; NaN if unseen
    joint_velocities : (J,) float64, rad/s or m/s from the filter; NaN until seen twice
    observed : (J,) bool
    body_points : (B,) int64, inlier points used per body
    body_residual_m : (B,) float64, RMS inlier residual per body; NaN where no pose
    T_cam_from_ref : (B, 4, 4) float64, NaN where no pose
    """

    joint_values: np.ndarray
    joint_velocities: np.ndarray
    observed: np.ndarray
    body_points: np.ndarray
    body_residual_m: np.ndarray
    T_cam_from_ref: np.ndarray


class JointKalman:
    """Constant-velocity Kalman filter per joint: state (q, qdot), measurement q.

    Parameters
    ----------
    n : int, joints
    measurement_std : (n,) float, rad or m
    accel_std : (n,) float, process noise (rad/s^2 or m/s^2)
    """

    def __init__(self, n: int, measurement_std: np.ndarray, accel_std: np.ndarray) -> None:
        self.r = np.asarray(measurement_std, float) ** 2
        self.qa = np.asarray(accel_std, float) ** 2
        self.x = np.full((n, 2), np.nan)
        self.P = np.tile(np.eye(2), (n, 1, 1))
        self.t: float | None = None

    def update(self, t_s: float, z: np.ndarray) -> np.ndarray:
        """Fold in measurements ``z`` (n,) at time ``t_s`` (NaN: none); returns velocities (n,)."""
        dt = 0.0 if self.t is None else max(t_s - self.t, 0.0)
        self.t = t_s
        F = np.array([[1.0, dt], [0.0, 1.0]])
        Q = np.array([[dt**4 / 4, dt**3 / 2], [dt**3 / 2, dt**2]])
        for j in range(len(z)):
            if np.isnan(self.x[j, 0]):
                if np.isfinite(z[j]):
                    self.x[j] = (z[j], np.nan)
                    self.P[j] = np.diag([self.r[j], 1e6])
                continue
            if np.isnan(self.x[j, 1]):  # second sighting: a finite difference starts the velocity
                if np.isfinite(z[j]) and dt > 0:
                    self.x[j] = (z[j], (z[j] - self.x[j, 0]) / dt)
                    self.P[j] = np.diag([self.r[j], 2 * self.r[j] / dt**2])
                continue
            self.x[j] = F @ self.x[j]
            self.P[j] = F @ self.P[j] @ F.T + self.qa[j] * Q
            if np.isfinite(z[j]):
                S = self.P[j, 0, 0] + self.r[j]
                K = self.P[j, :, 0] / S
                self.x[j] = self.x[j] + K * (z[j] - self.x[j, 0])
                self.P[j] = self.P[j] - np.outer(K, self.P[j, 0])
        return self.x[:, 1].copy()


class Observer:
    """Joint values of new frames, from an identified model.

    Parameters
    ----------
    model : dict
        A ``model.json`` as read by :func:`obik_vision.io.model.read_model`.
    rng : numpy.random.Generator, optional
        For RANSAC's samples (seeded: a run is reproducible).
    sigma_m : float, optional
        Keypoint noise at run time, metres, when it differs from the model's (another camera, a
        calibration): it sets RANSAC's inlier tolerance and the filter's measurement noise.
    """

    def __init__(self, model: dict, rng: np.random.Generator | None = None, sigma_m: float | None = None) -> None:
        sigma = float(model["noise"]["sigma_m"]) if sigma_m is None else float(sigma_m)
        self.sigma_m = max(sigma, 1e-4)
        self.tol_m = INLIER_SIGMAS * self.sigma_m
        self.n_keypoints = int(model["n_keypoints"])
        self.bodies = [
            (np.asarray(b["keypoints"], int), np.asarray(b["reference_positions_m"], float)) for b in model["bodies"]
        ]
        self.joints = [
            ModelJoint(
                int(j["parent"]),
                int(j["child"]),
                j["type"],
                np.asarray(j["axis"], float),
                np.asarray(j["pivot_m"] if j["pivot_m"] is not None else [np.nan] * 3, float),
            )
            for j in model["joints"]
        ]
        self.names = [j["name"] for j in model["joints"]]
        self._ranges = [tuple(j.get("observed_range") or (-0.1, 0.1)) for j in model["joints"]]
        self.rng = rng or np.random.default_rng(0)
        self._last = np.full(len(self.joints), np.nan)
        self._last_motion = None  # (joint values as bytes, _motion's answer)
        self._moving = {jt.child for jt in self.joints}
        # per keypoint: its position on its body (reference frame) and its node, for the joint fit
        self._kp_ref = np.full((self.n_keypoints, 3), np.nan)
        self._kp_node = np.zeros(self.n_keypoints, np.int64)
        for b, (idx, ref) in enumerate(self.bodies):
            self._kp_ref[idx], self._kp_node[idx] = ref, b + 1
        self._kp_moving = np.isin(self._kp_node, list(self._moving))
        # which nodes each joint moves: its child and everything below it
        n_nodes = len(self.bodies) + 1
        self._moves = np.zeros((len(self.joints), n_nodes), bool)
        for j, jt in enumerate(self.joints):
            self._moves[j, jt.child] = True
            for k in range(j + 1, len(self.joints)):  # chain order: parents come first
                if self._moves[j, self.joints[k].parent]:
                    self._moves[j, self.joints[k].child] = True
        # the chain as arrays, for the compiled kinematics (obik_vision.observe.chain)
        self._chain = (
            np.array([jt.parent for jt in self.joints], np.int64),
            np.array([jt.child for jt in self.joints], np.int64),
            np.array([jt.type == "revolute" for jt in self.joints], bool),
            np.array([jt.axis for jt in self.joints], float).reshape(-1, 3),
            np.array([jt.pivot for jt in self.joints], float).reshape(-1, 3),
        )
        kinds = np.array([int(j.type == "prismatic") for j in self.joints], int)
        self.filter = JointKalman(len(self.joints), self.measurement_std(), ACCEL_STD[kinds])

    def measurement_std(self) -> np.ndarray:
        """(J,) expected per-frame std of each joint value: sigma over the root of the summed
        squared lever arms of the child's points about the axis (revolute), sigma / sqrt(n)
        (prismatic)."""
        out = np.empty(len(self.joints))
        for j, jt in enumerate(self.joints):
            ref = self.bodies[jt.child - 1][1]
            ref = ref[np.isfinite(ref).all(axis=1)]
            if jt.type == "revolute":
                lever = np.cross(ref - jt.pivot, jt.axis)
                out[j] = self.sigma_m / np.sqrt(max((lever**2).sum(), 1e-12))
            else:
                out[j] = self.sigma_m / np.sqrt(max(len(ref), 1))
        return out

    def body_pose(self, b: int, points_cam: np.ndarray) -> tuple[np.ndarray | None, int, float, np.ndarray]:
        """RANSAC Kabsch of body ``b``'s reference shape to ``points_cam`` (N, 3).

        Returns (T or None, inliers used, RMS residual, inlier keypoint indices).
        """
        idx, ref = self.bodies[b]
        ok = np.isfinite(points_cam[idx]).all(axis=1) & np.isfinite(ref).all(axis=1)
        src, dst = ref[ok], points_cam[idx][ok]
        n = len(src)
        none = np.zeros(0, int)
        if n < MIN_POINTS:
            return None, n, np.nan, none
        tol = self.tol_m
        R, t = kabsch(src, dst)
        best = np.linalg.norm(src @ R.T + t - dst, axis=1) < tol
        if n >= 4 and not best.all():  # with four points one wrong match can already be outvoted
            # every round's minimal sample at once: 3 of the n points, without replacement
            pick = np.argpartition(self.rng.random((RANSAC_ROUNDS, n)), 3, axis=1)[:, :3]
            # MSAC: the sample whose truncated squared residuals sum least (a tie in inlier
            # counts between the true pose and one that fits a wrong match goes to the closer fit)
            best = msac_inliers(np.ascontiguousarray(src), np.ascontiguousarray(dst), pick, tol**2)
            if best.sum() < MIN_POINTS:
                return None, int(best.sum()), np.nan, none
            fitted = False  # (R, t) is the fit to the points in best
            for _ in range(2):  # refit on the inliers, take the inliers of the refit
                R, t = kabsch(src[best], dst[best])
                inl = np.linalg.norm(src @ R.T + t - dst, axis=1) < tol
                fitted = bool((inl == best).all())
                if fitted or inl.sum() < MIN_POINTS:
                    break
                best = inl
            if not fitted:
                R, t = kabsch(src[best], dst[best])
        elif not best.all():
            best[:] = True  # three points: nothing to outvote
        res = np.linalg.norm(src[best] @ R.T + t - dst[best], axis=1)
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = R, t
        return T, int(best.sum()), float(np.sqrt(np.mean(res**2))), idx[ok][best]

    def _motion(self, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Every node's motion from the reference configuration at joint values ``theta`` (J,):
        rotations (n_nodes, 3, 3) and translations (n_nodes, 3); and every joint's axis (J, 3)
        and a point on it (J, 3) where its parent is now."""
        key = theta.tobytes()  # (the last answer again: a fit's final values are asked for next)
        if self._last_motion is not None and self._last_motion[0] == key:
            return self._last_motion[1]
        n_nodes = len(self.bodies) + 1
        R = np.repeat(np.eye(3)[None], n_nodes, axis=0)
        t = np.zeros((n_nodes, 3))
        axes, pivots = np.empty((len(self.joints), 3)), np.zeros((len(self.joints), 3))
        for j, jt in enumerate(self.joints):
            Rp, tp = R[jt.parent], t[jt.parent]
            axes[j] = Rp @ jt.axis
            if jt.type == "revolute":
                Rj = _rotation_about(jt.axis, theta[j])
                pivots[j] = Rp @ jt.pivot + tp
                R[jt.child], t[jt.child] = Rp @ Rj, Rp @ (jt.pivot - Rj @ jt.pivot) + tp
            else:
                R[jt.child], t[jt.child] = Rp, tp + theta[j] * axes[j]
        for a in (R, t, axes, pivots):
            a.setflags(write=False)
        self._last_motion = (key, (R, t, axes, pivots))
        return R, t, axes, pivots

    def _where(self, theta: np.ndarray, x: np.ndarray, node: np.ndarray) -> np.ndarray:
        """(n, 3) where points at ``x`` (n, 3) on nodes ``node`` (n,) are at joint values ``theta``
        (the compiled :meth:`_points`)."""
        x = np.ascontiguousarray(x, float).reshape(-1, 3)
        return chain_points(np.asarray(theta, float), x, np.asarray(node, np.int64), *self._chain, self._moves.shape[1])

    def _points(self, theta: np.ndarray, x: np.ndarray, node: np.ndarray) -> tuple[np.ndarray, ...]:
        """Where points at ``x`` (n, 3) on nodes ``node`` (n,) are at joint values ``theta``:
        (n, 3), and each joint's axis and pivot there."""
        R, t, axes, pivots = self._motion(theta)
        return np.einsum("nij,nj->ni", R[node], x) + t[node], axes, pivots

    def keypoints_at(self, theta: np.ndarray, keypoints: np.ndarray | None = None) -> np.ndarray:
        """(n, 3) where the model puts its ``keypoints`` (default all; NaN for a keypoint on no
        body) at joint values ``theta`` (J,), camera frame, metres."""
        idx = np.arange(self.n_keypoints) if keypoints is None else np.asarray(keypoints, int)
        return self._where(theta, self._kp_ref[idx], self._kp_node[idx])

    def keypoints_along(self, theta: np.ndarray, joint: int, values: np.ndarray, keypoints: np.ndarray) -> np.ndarray:
        """(G, n, 3) where the model puts its ``keypoints`` (n,) when joint ``joint`` takes each of
        ``values`` (G,) (rad or m) and the others their values in ``theta`` (J,), camera frame,
        metres (one pass of the kinematics: the joint turns, or slides, what is below it about its
        axis where its parent is)."""
        idx = np.asarray(keypoints, int)
        th = np.asarray(theta, float).copy()
        th[joint] = 0.0
        y, axes, pivots = self._points(th, self._kp_ref[idx], self._kp_node[idx])
        moved = self._moves[joint, self._kp_node[idx]]
        values = np.asarray(values, float)
        out = np.broadcast_to(y, (len(values), *y.shape)).copy()
        a = axes[joint] / np.linalg.norm(axes[joint])
        if self.joints[joint].type == "revolute":
            r = y[moved] - pivots[joint]
            c, s = np.cos(values)[:, None, None], np.sin(values)[:, None, None]
            along = (r @ a)[None, :, None] * a
            out[:, moved] = pivots[joint] + c * r + s * np.cross(a, r) + (1.0 - c) * along  # Rodrigues
        else:
            out[:, moved] += values[:, None, None] * axes[joint]
        return out

    def joint_axis_at(self, theta: np.ndarray, joint: int) -> tuple[np.ndarray, np.ndarray]:
        """Joint ``joint``'s unit axis (3,) and a point on it (3,) (metres; for a prismatic joint
        where its parent's origin is), camera frame, at joint values ``theta`` (J,)."""
        _, t, axes, pivots = self._motion(np.asarray(theta, float))
        point = pivots[joint] if self.joints[joint].type == "revolute" else t[self.joints[joint].parent]
        return axes[joint] / np.linalg.norm(axes[joint]), point

    def moved_by(self, joint: int) -> np.ndarray:
        """(nodes,) bool, the nodes joint ``joint`` moves: its child and everything below it."""
        return self._moves[joint].copy()

    def keypoint_nodes(self) -> np.ndarray:
        """(N,) the node each keypoint is on (0: on no body; b + 1: body b)."""
        return self._kp_node.copy()

    def fit_joints(self, theta: np.ndarray, free: np.ndarray, keypoints: np.ndarray, points: np.ndarray) -> np.ndarray:
        """Joint values ``theta`` (J,) with joints ``free`` moved (Gauss-Newton) so that the model's
        ``keypoints`` (n,) come to ``points`` (n, 3); the others as given."""
        idx = np.asarray(keypoints, int)
        return self._fit(np.asarray(theta, float), np.asarray(free, int), self._kp_ref[idx], points, self._kp_node[idx])

    def _fit(self, theta: np.ndarray, free: np.ndarray, x: np.ndarray, p: np.ndarray, node: np.ndarray) -> np.ndarray:
        """Gauss-Newton on joints ``free`` from ``theta``: points ``x`` on nodes ``node`` to ``p``
        (at most 5 steps, each the least-norm solution of the linearised problem; compiled,
        :func:`obik_vision.observe.chain.chain_fit`). The Jacobian is exact: a point y moves by
        axis x (y - pivot) per radian of a revolute joint above it, by the axis per metre of a
        prismatic one."""
        return chain_fit(
            np.asarray(theta, float),
            np.asarray(free, np.int64),
            np.ascontiguousarray(x, float).reshape(-1, 3),
            np.ascontiguousarray(p, float).reshape(-1, 3),
            np.asarray(node, np.int64),
            *self._chain,
            self._moves,
            5,
            1e-7,
        )

    def _bridge(self, values: np.ndarray, points_cam: np.ndarray, inliers: dict[int, np.ndarray]) -> np.ndarray:
        """Values of the two joints on either side of a body with no pose (too few of its points
        seen: a small turret, a hidden link) whose parent's pose is known and whose child's is:
        the child's points fix both (its pose has six degrees of freedom, the two joints two).

        Gauss-Newton of the pair on the child's inliers (and what is seen of the body between),
        from every eighth of a turn of each revolute joint (a prismatic one: its observed range)
        and from the last values seen; the start that fits best is kept unless another far from
        it fits as well (:meth:`_ambiguous`: the pair stays missing), and the whole chain is
        then refined with the others (:meth:`_refine`)."""
        posed = {b + 1 for b in inliers}
        known = {0} | {jt.child for j, jt in enumerate(self.joints) if np.isfinite(values[j])}
        out = values.copy()
        for j, jt in enumerate(self.joints):
            if np.isfinite(out[j]) or jt.parent not in known or jt.child in posed:
                continue
            for k, kt in enumerate(self.joints):
                if kt.parent != jt.child or kt.child not in posed or np.isfinite(out[k]):
                    continue
                use = np.concatenate([inliers[kt.child - 1], np.flatnonzero(self._kp_node == jt.child)])
                use = use[np.isfinite(points_cam[use]).all(axis=1)]
                x, p, node = self._kp_ref[use], points_cam[use], self._kp_node[use]
                starts = [self._starts(j), self._starts(k)]
                grid = np.stack(np.meshgrid(*starts, indexing="ij"), axis=-1).reshape(-1, 2)
                if np.isfinite(self._last[[j, k]]).all():
                    grid = np.concatenate([self._last[[j, k]][None], grid])
                fits, costs = [], []
                for start in grid:
                    theta = np.where(np.isfinite(out), out, 0.0)
                    theta[[j, k]] = start
                    theta = self._fit(theta, np.array([j, k]), x, p, node)
                    fits.append(theta[[j, k]])
                    r2 = ((self._where(theta, x, node) - p) ** 2).sum(axis=1)
                    costs.append(np.minimum(r2, self.tol_m**2).sum())
                fits, costs = np.array(fits), np.array(costs)
                best = int(np.argmin(costs))
                if not self._ambiguous(fits, costs, best, [j, k]):
                    out[[j, k]] = fits[best]
                    known |= {jt.child, kt.child}
                break
        return out

    def _ambiguous(self, fits: np.ndarray, costs: np.ndarray, best: int, joints: list[int]) -> bool:
        """Whether a fit ``fits`` (S, 2) far from the best (AMBIGUOUS_DEG or AMBIGUOUS_M in a joint)
        explains the points within AMBIGUOUS_CHI2 sigma^2 of the best's cost ``costs`` (S,), as in
        identification (a few points of the lower link can fit two ways: no value rather than a
        wrong one)."""
        far = self._apart(fits, fits[best], joints)
        return bool((far & (costs < costs[best] + AMBIGUOUS_CHI2 * self.sigma_m**2)).any())

    def _apart(self, values: np.ndarray, other: np.ndarray, joints) -> np.ndarray:
        """(...,) bool, whether ``values`` (..., F) of ``joints`` (F,) are more than AMBIGUOUS_DEG
        (revolute, a turn apart the same) or AMBIGUOUS_M (prismatic) from ``other`` in a joint."""
        revolute = np.array([self.joints[j].type == "revolute" for j in joints])
        d = values - other
        d = np.where(revolute, np.abs(np.angle(np.exp(1j * d))), np.abs(d))
        return (d > np.where(revolute, np.radians(AMBIGUOUS_DEG), AMBIGUOUS_M)).any(axis=-1)

    def _starts(self, j: int) -> np.ndarray:
        """Starting values of joint ``j`` for a fit with no estimate: every eighth of a turn, or
        five across a prismatic joint's observed range."""
        if self.joints[j].type == "revolute":
            return np.radians(np.arange(-180.0, 180.0, 45.0))
        lo, hi = self._ranges[j]
        return np.linspace(lo, hi, 5)

    def _refine(self, values: np.ndarray, points_cam: np.ndarray, inliers: dict[int, np.ndarray]) -> np.ndarray:
        """Joint values fitted to the points of the moving bodies at once (robust Gauss-Newton).

        Two independent 6-DoF poses per joint, each from a handful of points, waste what the
        model knows: the child turns about one fixed axis of its parent. Fitting the joint
        values of the whole chain to all inlier points, with each point's position in its body
        known from identification, is the per-frame maximum-likelihood estimate; the closed
        form starts it. The Jacobian is exact: a point y moves by axis x (y - pivot) per radian
        of a revolute joint above it, by the axis per metre of a prismatic one.

        The chain has far fewer degrees of freedom than the bodies' poses, so it tells wrong
        matches better: after the fit on the bodies' RANSAC inliers, the inliers are chosen
        again among all seen points of the moving bodies and the fit repeated. A body pose that
        RANSAC got wrong (a small body, few right points) starts the fit in the wrong place: the
        last frame's values start a second fit, kept when it explains the points better (MSAC
        cost); they are a starting point only, never the answer. Joints whose child has no
        inlier stay missing.
        """
        seen = np.isfinite(values)
        if not seen.any() or not inliers:
            return values
        cand = np.flatnonzero(self._kp_moving & np.isfinite(points_cam).all(axis=1))
        x, p, node = self._kp_ref[cand], points_cam[cand], self._kp_node[cand]
        first = np.zeros(self.n_keypoints, bool)
        first[np.concatenate(list(inliers.values()))] = True
        first = first[cand]
        free = np.flatnonzero(seen)
        tol2 = self.tol_m**2

        def robust_fit(theta: np.ndarray, use: np.ndarray) -> tuple[np.ndarray, float, np.ndarray]:
            theta = self._fit(theta, free, x[use], p[use], node[use])
            r2 = ((self._where(theta, x, node) - p) ** 2).sum(axis=1)
            again = r2 < tol2
            if (again != use).any() and again.sum() >= MIN_POINTS:
                theta = self._fit(theta, free, x[again], p[again], node[again])
                r2 = ((self._where(theta, x, node) - p) ** 2).sum(axis=1)
                use = r2 < tol2
            return theta, float(np.minimum(r2, tol2).sum()), use

        theta, cost, use = robust_fit(np.where(seen, values, 0.0), first)
        last = self._last
        if np.isfinite(last[free]).all():
            start = np.where(seen, last, 0.0)
            r2 = ((self._where(start, x, node) - p) ** 2).sum(axis=1)
            # when the fit jumped from the last values, the fit that continues them is taken if
            # it explains the points as well, within AMBIGUOUS_CHI2 sigma^2: one frame's points
            # do not decide between the two (a few wrong matches on a link of six points, at 10
            # mm, made a second answer 44 degrees off), and a joint does not turn 10 degrees
            # between frames unseen; otherwise only if it explains them better
            jumped = bool(self._apart(theta[free], last[free], free))
            margin = AMBIGUOUS_CHI2 * self.sigma_m**2 if jumped else 0.0
            if (jumped or np.minimum(r2, tol2).sum() < cost) and (r2 < tol2).sum() >= MIN_POINTS:
                other = robust_fit(start, r2 < tol2)
                if other[1] < cost + margin:
                    theta, cost, use = other
        # a joint that moves no inlier point is not observed in this frame
        seen &= self._moves[:, node[use]].any(axis=1)
        return np.where(seen, theta, np.nan)

    def observe(self, points_cam: np.ndarray, time_s: float) -> Observation:
        """Joint values of one frame.

        Parameters
        ----------
        points_cam : (N, 3) float64, the model's keypoints in this frame, metres; NaN where not found
        time_s : float
        """
        points_cam = np.asarray(points_cam, float)
        if points_cam.shape != (self.n_keypoints, 3):
            raise InputError(f"observer: expected ({self.n_keypoints}, 3) keypoints, got {points_cam.shape}")
        nb = len(self.bodies)
        T = np.full((nb, 4, 4), np.nan)
        used = np.zeros(nb, np.int64)
        rms = np.full(nb, np.nan)
        inliers: dict[int, np.ndarray] = {}
        for b in range(nb):
            pose, used[b], rms[b], inl = self.body_pose(b, points_cam)
            if pose is not None:
                T[b] = pose
                inliers[b] = inl
        nodes = np.concatenate([np.eye(4)[None], T])
        values = np.full(len(self.joints), np.nan)
        for j, jt in enumerate(self.joints):
            Tp, Tc = nodes[jt.parent], nodes[jt.child]
            if not (np.isfinite(Tp).all() and np.isfinite(Tc).all()):
                continue
            ref = self.bodies[jt.child - 1][1]
            value = float(
                relative_joint_value(
                    np.linalg.inv(Tp) @ Tc, jt.type, jt.axis, ref[np.isfinite(ref).all(axis=1)].mean(0)
                )
            )
            last = self._last[j]
            if jt.type == "revolute" and np.isfinite(last):
                # continuous over frames: the turn nearest the last value seen (a joint that turns
                # past pi keeps counting, as in identification)
                value += 2 * np.pi * np.round((last - value) / (2 * np.pi))
            values[j] = value
        values = self._bridge(values, points_cam, inliers)
        values = self._refine(values, points_cam, inliers)
        self._last = np.where(np.isfinite(values), values, self._last)
        velocities = self.filter.update(time_s, values)
        return Observation(values, velocities, np.isfinite(values), used, rms, T)
