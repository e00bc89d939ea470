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
from scipy.spatial.transform import Rotation

from obik_vision.errors import InputError
from obik_vision.identify.poses import kabsch
from obik_vision.identify.values import relative_joint_value

RANSAC_ROUNDS = 32
ACCEL_STD = np.array([3.0, 0.5])  # Kalman process noise: revolute rad/s^2, prismatic m/s^2
INLIER_SIGMAS = 4.0
MIN_POINTS = 3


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
        self.rng = rng or np.random.default_rng(0)
        self._last = np.full(len(self.joints), np.nan)
        self._moving = {jt.child for jt in self.joints}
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
        tol = INLIER_SIGMAS * np.sqrt(3) * self.sigma_m  # a 3D residual of sqrt(3) sigma is typical
        best = np.ones(n, bool)
        if n >= 4:  # with four points one wrong match can already be outvoted
            best_count = -1
            for _ in range(RANSAC_ROUNDS):
                pick = self.rng.choice(n, 3, replace=False)
                R, t = kabsch(src[pick], dst[pick])
                inl = np.linalg.norm(src @ R.T + t - dst, axis=1) < tol
                if inl.sum() > best_count:
                    best, best_count = inl, int(inl.sum())
                    if best_count == n:  # everything agrees: no outlier to find
                        break
            if best.sum() < MIN_POINTS:
                return None, int(best.sum()), np.nan, none
            for _ in range(2):  # refit on the inliers, take the inliers of the refit
                R, t = kabsch(src[best], dst[best])
                inl = np.linalg.norm(src @ R.T + t - dst, axis=1) < tol
                if inl.sum() < MIN_POINTS:
                    break
                best = inl
        R, t = kabsch(src[best], dst[best])
        res = np.linalg.norm(src[best] @ R.T + t - dst[best], axis=1)
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = R, t
        return T, int(best.sum()), float(np.sqrt(np.mean(res**2))), idx[ok][best]

    def _motion(self, theta: np.ndarray) -> dict[int, np.ndarray]:
        """{node: 4x4 motion from the reference configuration} at joint values ``theta``."""
        motion = {0: np.eye(4)}
        for j, jt in enumerate(self.joints):
            J = np.eye(4)
            if jt.type == "revolute":
                R = Rotation.from_rotvec(theta[j] * jt.axis).as_matrix()
                J[:3, :3], J[:3, 3] = R, jt.pivot - R @ jt.pivot
            else:
                J[:3, 3] = theta[j] * jt.axis
            motion[jt.child] = motion[jt.parent] @ J
        return motion

    def _refine(self, values: np.ndarray, points_cam: np.ndarray, inliers: dict[int, np.ndarray]) -> np.ndarray:
        """Joint values fitted to every inlier point of the moving bodies at once (Gauss-Newton).

        Two independent 6-DoF poses per joint, each from a handful of points, waste what the
        model knows: the child turns about one fixed axis of its parent. Fitting the joint
        values of the whole chain to all inlier points, with each point's position in its body
        known from identification, is the per-frame maximum-likelihood estimate; the closed
        form starts it. Joints whose child has no inlier stay missing.
        """
        seen = np.isfinite(values)
        if not seen.any():
            return values
        x, p, node = [], [], []
        for b, inl in inliers.items():
            if b + 1 in self._moving:
                ref_of = dict(zip(self.bodies[b][0].tolist(), self.bodies[b][1]))
                x.extend(ref_of[i] for i in inl)
                p.extend(points_cam[inl])
                node.extend([b + 1] * len(inl))
        if not x:
            return values
        x, p, node = np.asarray(x), np.asarray(p), np.asarray(node)
        theta = np.where(seen, values, 0.0)
        free = np.flatnonzero(seen)

        def residual(th: np.ndarray) -> np.ndarray:
            m = self._motion(th)
            return np.concatenate(
                [(x[node == n] @ m[n][:3, :3].T + m[n][:3, 3] - p[node == n]).ravel() for n in np.unique(node)]
            )

        for _ in range(5):
            r0 = residual(theta)
            J = np.empty((len(r0), len(free)))
            for c, j in enumerate(free):
                step = np.zeros_like(theta)
                step[j] = 1e-6
                J[:, c] = (residual(theta + step) - r0) / 1e-6
            delta = np.linalg.lstsq(J, -r0, rcond=None)[0]
            theta[free] += delta
            if np.abs(delta).max() < 1e-7:
                break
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
        values = self._refine(values, points_cam, inliers)
        self._last = np.where(np.isfinite(values), values, self._last)
        velocities = self.filter.update(time_s, values)
        return Observation(values, velocities, np.isfinite(values), used, rms, T)
