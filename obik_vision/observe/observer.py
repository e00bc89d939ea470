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

RANSAC_ROUNDS = 32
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
    """

    def __init__(self, model: dict, rng: np.random.Generator | None = None) -> None:
        self.sigma_m = max(float(model["noise"]["sigma_m"]), 1e-4)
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
        std = np.array([1e-3 if j.type == "revolute" else 1e-4 for j in self.joints])
        self._last = np.full(len(self.joints), np.nan)
        self.filter = JointKalman(len(self.joints), std * max(self.sigma_m / 1e-3, 0.1), std * 1e3)

    def body_pose(self, b: int, points_cam: np.ndarray) -> tuple[np.ndarray | None, int, float]:
        """RANSAC Kabsch of body ``b``'s reference shape to ``points_cam`` (N, 3); (T or None, inliers, rms)."""
        idx, ref = self.bodies[b]
        ok = np.isfinite(points_cam[idx]).all(axis=1) & np.isfinite(ref).all(axis=1)
        src, dst = ref[ok], points_cam[idx][ok]
        n = len(src)
        if n < MIN_POINTS:
            return None, n, np.nan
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
            if best.sum() < MIN_POINTS:
                return None, int(best.sum()), np.nan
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
        return T, int(best.sum()), float(np.sqrt(np.mean(res**2)))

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
        for b in range(nb):
            pose, used[b], rms[b] = self.body_pose(b, points_cam)
            if pose is not None:
                T[b] = pose
        nodes = np.concatenate([np.eye(4)[None], T])
        values = np.full(len(self.joints), np.nan)
        for j, jt in enumerate(self.joints):
            Tp, Tc = nodes[jt.parent], nodes[jt.child]
            if not (np.isfinite(Tp).all() and np.isfinite(Tc).all()):
                continue
            M = np.linalg.inv(Tp) @ Tc
            if jt.type == "revolute":
                q = Rotation.from_matrix(M[:3, :3]).as_quat()
                angle = 2 * np.arctan2(q[:3] @ jt.axis, q[3])
                # continuous over frames: the turn nearest the last value seen (a joint that turns
                # past pi keeps counting, as in identification)
                last = self._last[j]
                values[j] = angle + 2 * np.pi * np.round((last - angle) / (2 * np.pi)) if np.isfinite(last) else angle
            else:
                ref = self.bodies[jt.child - 1][1]
                c = ref[np.isfinite(ref).all(axis=1)].mean(axis=0)
                values[j] = (M[:3, :3] @ c + M[:3, 3] - c) @ jt.axis
        self._last = np.where(np.isfinite(values), values, self._last)
        velocities = self.filter.update(time_s, values)
        return Observation(values, velocities, np.isfinite(values), used, rms, T)
