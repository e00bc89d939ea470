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
from obik_vision.identify.values import AMBIGUOUS_CHI2, AMBIGUOUS_DEG
from obik_vision.kinematics import KinematicModel, relative_joint_value
from obik_vision.mechanism import Mechanism
from obik_vision.observe.msac import kabsch_of, msac_inliers, refit, rms_residual, within


@dataclass(frozen=True)
class ObserverSettings:
    """The observer's knobs.

    Attributes
    ----------
    ransac_rounds : int
        Minimal samples (three points) tried for each body's pose.
    inlier_sigmas : float
        A point is an inlier within this many sigma of the pose's prediction, in 3D (4.6:
        chi-square with 3 degrees of freedom at 99.99%).
    min_points : int
        Inlier points for a body's pose (three fix a rigid motion).
    accel_std_revolute, accel_std_prismatic : float
        The joint filter's process noise, rad/s^2 and m/s^2.
    ambiguous_m : float
        A prismatic joint's ``AMBIGUOUS_DEG`` (identification's rule for values not decided):
        two fits this far apart that explain the points as well leave the joint missing.
    min_sigma_m : float
        Floor of the keypoint noise, metres: the inlier tolerance and the filter's
        measurement noise stay finite for a model identified from exact points.
    start_step_deg : float
        Starts of a fit with no estimate (a body with no pose between two joints): a revolute
        joint every this many degrees all round ...
    prismatic_starts : int
        ... a prismatic one this many across its observed range.
    """

    ransac_rounds: int = 32
    inlier_sigmas: float = 4.6
    min_points: int = 3
    accel_std_revolute: float = 3.0
    accel_std_prismatic: float = 0.5
    ambiguous_m: float = 0.02
    min_sigma_m: float = 1e-4
    start_step_deg: float = 45.0
    prismatic_starts: int = 5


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
    """Joint values of new frames, from an identified mechanism.

    Parameters
    ----------
    mechanism : Mechanism
        As read by :func:`obik_vision.io.model.read_model`.
    rng : numpy.random.Generator, optional
        For RANSAC's samples (seeded: a run is reproducible).
    sigma_m : float, optional
        Keypoint noise at run time, metres, when it differs from the model's (another camera, a
        calibration): it sets RANSAC's inlier tolerance and the filter's measurement noise.
    settings : ObserverSettings, optional
    """

    def __init__(
        self,
        mechanism: Mechanism,
        rng: np.random.Generator | None = None,
        sigma_m: float | None = None,
        settings: ObserverSettings | None = None,
    ) -> None:
        self.mechanism = mechanism
        self.settings = s = settings or ObserverSettings()
        sigma = mechanism.noise.sigma_m if sigma_m is None else float(sigma_m)
        self.sigma_m = max(sigma, s.min_sigma_m)
        self.tol_m = s.inlier_sigmas * self.sigma_m
        self.n_keypoints = mechanism.n_keypoints
        self.bodies = [(b.keypoints, b.reference_positions_m) for b in mechanism.bodies]
        self.joints = mechanism.joints
        self.names = mechanism.joint_names
        self._ranges = [j.observed_range or (-0.1, 0.1) for j in mechanism.joints]
        self.kinematics: KinematicModel = mechanism.kinematics()
        self.rng = rng or np.random.default_rng(0)
        self._last = np.full(len(self.joints), np.nan)
        self._moving = {jt.child for jt in self.joints}
        kin = self.kinematics
        self._kp_ref, self._kp_node = kin.keypoint_ref, kin.keypoint_node
        self._kp_moving = np.isin(self._kp_node, list(self._moving))
        self._moves = kin.moves
        accel_std = np.array(
            [s.accel_std_prismatic if j.type == "prismatic" else s.accel_std_revolute for j in self.joints]
        )
        self.filter = JointKalman(len(self.joints), self.measurement_std(), accel_std)

    def measurement_std(self) -> np.ndarray:
        """(J,) expected per-frame std of each joint value: sigma over the root of the summed
        squared lever arms of the child's points about the axis (revolute), sigma / sqrt(n)
        (prismatic)."""
        out = np.empty(len(self.joints))
        for j, jt in enumerate(self.joints):
            ref = self.bodies[jt.child_body][1]
            ref = ref[np.isfinite(ref).all(axis=1)]
            if jt.type == "revolute":
                lever = np.cross(ref - jt.pivot_m, jt.axis)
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
        least = self.settings.min_points
        if n < least:
            return None, n, np.nan, none
        tol = self.tol_m
        src, dst = np.ascontiguousarray(src), np.ascontiguousarray(dst)
        R, t = kabsch_of(src, dst, np.ones(n, bool))
        best = within(src, dst, R, t, tol)
        if n >= 4 and not best.all():  # with four points one wrong match can already be outvoted
            # every round's minimal sample at once: 3 of the n points, without replacement
            pick = np.argpartition(self.rng.random((self.settings.ransac_rounds, n)), 3, axis=1)[:, :3]
            # MSAC: the sample whose truncated squared residuals sum least (a tie in inlier
            # counts between the true pose and one that fits a wrong match goes to the closer fit)
            best = msac_inliers(src, dst, pick, tol**2)
            if best.sum() < least:
                return None, int(best.sum()), np.nan, none
            R, t, best = refit(src, dst, best, tol, least)  # on the inliers, then the refit's
        elif not best.all():
            # three points that a rigid motion of the body's shape does not bring within the
            # tolerance: a wrong match among them, and nothing to outvote it; no pose rather
            # than a wrong one
            return None, n, np.nan, none
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = R, t
        return T, int(best.sum()), float(rms_residual(src, dst, R, t, best)), idx[ok][best]

    def _where(self, theta: np.ndarray, x: np.ndarray, node: np.ndarray) -> np.ndarray:
        return self.kinematics.points(theta, x, node)

    def _fit(self, theta: np.ndarray, free: np.ndarray, x: np.ndarray, p: np.ndarray, node: np.ndarray) -> np.ndarray:
        return self.kinematics.fit(theta, free, x, p, node)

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
                use = np.concatenate([inliers[kt.child_body], np.flatnonzero(self._kp_node == jt.child)])
                use = use[np.isfinite(points_cam[use]).all(axis=1) & np.isfinite(self._kp_ref[use]).all(axis=1)]
                if len(use) < 3:  # two joints' values from fewer points: nothing to fit (singular)
                    break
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
        """Whether a fit ``fits`` (S, 2) far from the best (AMBIGUOUS_DEG or ``ambiguous_m`` in a joint)
        explains the points within AMBIGUOUS_CHI2 sigma^2 of the best's cost ``costs`` (S,), as in
        identification (a few points of the lower link can fit two ways: no value rather than a
        wrong one)."""
        far = self._apart(fits, fits[best], joints)
        return bool((far & (costs < costs[best] + AMBIGUOUS_CHI2 * self.sigma_m**2)).any())

    def _apart(self, values: np.ndarray, other: np.ndarray, joints) -> np.ndarray:
        """(...,) bool, whether ``values`` (..., F) of ``joints`` (F,) are more than AMBIGUOUS_DEG
        (revolute, a turn apart the same) or ``ambiguous_m`` (prismatic) from ``other`` in a joint."""
        revolute = np.array([self.joints[j].type == "revolute" for j in joints])
        d = values - other
        d = np.where(revolute, np.abs(np.angle(np.exp(1j * d))), np.abs(d))
        return (d > np.where(revolute, np.radians(AMBIGUOUS_DEG), self.settings.ambiguous_m)).any(axis=-1)

    def _starts(self, j: int) -> np.ndarray:
        """Starting values of joint ``j`` for a fit with no estimate: every ``start_step_deg`` all
        round, or ``prismatic_starts`` across a prismatic joint's observed range."""
        s = self.settings
        if self.joints[j].type == "revolute":
            return np.radians(np.arange(-180.0, 180.0, s.start_step_deg))
        lo, hi = self._ranges[j]
        return np.linspace(lo, hi, s.prismatic_starts)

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
        least = self.settings.min_points

        def robust_fit(theta: np.ndarray, use: np.ndarray) -> tuple[np.ndarray, float, np.ndarray]:
            """(theta, MSAC cost, the inliers of theta itself): fitted to ``use``, then again to
            the inliers of that fit where they differ and are enough."""
            theta = self._fit(theta, free, x[use], p[use], node[use])
            r2 = ((self._where(theta, x, node) - p) ** 2).sum(axis=1)
            again = r2 < tol2
            if (again != use).any() and again.sum() >= least:
                theta = self._fit(theta, free, x[again], p[again], node[again])
                r2 = ((self._where(theta, x, node) - p) ** 2).sum(axis=1)
            return theta, float(np.minimum(r2, tol2).sum()), r2 < tol2

        theta, cost, use = robust_fit(np.where(seen, values, 0.0), first)
        last = self._last
        if np.isfinite(last[free]).all():
            start = np.where(seen, last, 0.0)
            r2 = ((self._where(start, x, node) - p) ** 2).sum(axis=1)
            # when the fit jumped from the last values, the fit that continues them is taken if
            # it explains the points as well, within AMBIGUOUS_CHI2 sigma^2: one frame's points
            # do not decide between the two (on a link of few points a few wrong matches can
            # make a second answer far from the first, as well explained), and a joint does not
            # turn AMBIGUOUS_DEG between frames unseen; otherwise only if it explains them better
            jumped = bool(self._apart(theta[free], last[free], free))
            margin = AMBIGUOUS_CHI2 * self.sigma_m**2 if jumped else 0.0
            if (jumped or np.minimum(r2, tol2).sum() < cost) and (r2 < tol2).sum() >= least:
                other = robust_fit(start, r2 < tol2)
                if other[1] < cost + margin:
                    theta, cost, use = other
        # the inliers of the answer itself: a fit that the points no longer support (its start a
        # wrong body pose, the points it was fitted to rejected on the way) is no answer; a joint
        # is observed where at least min_points inliers move with it
        seen &= self._moves[:, node[use]].sum(axis=1) >= least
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
            ref = self.bodies[jt.child_body][1]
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
