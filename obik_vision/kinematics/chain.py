"""Forward kinematics of an identified chain or tree, and the fit of joint values to points.

One formula for every stage: a revolute joint turns its child (and everything below it) about
its axis through its pivot, a prismatic one slides it along its direction; each joint's axis,
pivot and the points of its bodies are given in the camera frame at the reference configuration
(every joint value 0), so a node's motion is the product of its joints' motions from the root.

Identification's refinement asks :func:`motions` for every frame at once (with the geometry it
is refining); the observer, the image front end and the servo ask :class:`KinematicModel` for
one configuration at a time. The per-configuration point evaluation and the Gauss-Newton fit
are compiled (:mod:`obik_vision.kinematics.compiled`); the numpy forms here are their reference.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from obik_vision.kinematics.compiled import chain_fit, chain_points

FIT_ITERATIONS = 5  # Gauss-Newton steps of a per-frame fit: from a near start it converges in 2-3
FIT_STOP = 1e-7  # rad or m: a step this small ends the fit


def rotation_about(axis: np.ndarray, angle_rad) -> np.ndarray:
    """(..., 3, 3) rotations by ``angle_rad`` (scalar or (...,)) about the unit ``axis`` (3,) (Rodrigues)."""
    axis = np.asarray(axis, float)
    k = np.array([[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]], [-axis[1], axis[0], 0.0]])
    a = np.asarray(angle_rad, float)
    s, c = np.sin(a)[..., None, None], np.cos(a)[..., None, None]
    return np.eye(3) + s * k + (1.0 - c) * (k @ k)


def relative_joint_value(M: np.ndarray, joint_type: str, axis: np.ndarray, child_centroid: np.ndarray) -> np.ndarray:
    """Joint values from relative motions ``M`` (..., 4, 4) of the child seen from its parent.

    Revolute: the angle of the rotation about ``axis``, in (-pi, pi]. Prismatic: the displacement
    of the child's own centroid along ``axis``; a translation taken at the camera's origin would
    add the rotation noise times 1-2 m of lever arm.
    """
    if joint_type == "revolute":
        q = _quaternion(M[..., :3, :3])
        return 2 * np.arctan2(q[..., :3] @ axis, q[..., 3])
    return (M[..., :3, :3] @ child_centroid + M[..., :3, 3] - child_centroid) @ axis


def _quaternion(R: np.ndarray) -> np.ndarray:
    """(..., 4) x y z w, a positive multiple of the unit quaternion of rotations ``R`` (..., 3, 3).

    Shepperd's method, as scipy's ``Rotation.from_matrix`` takes it (the same branch, so the same
    sign): from the largest of the diagonal and the trace, where the division is well
    conditioned. Written out because the observer asks for one rotation a frame, and scipy's
    call costs a millisecond of checks around microseconds of arithmetic.
    """
    R = np.asarray(R, float)
    if R.ndim == 2:  # one rotation (the observer's per frame): plain floats
        return _one_quaternion(R.tolist())
    tr = R[..., 0, 0] + R[..., 1, 1] + R[..., 2, 2]
    choice = np.argmax(np.stack([R[..., 0, 0], R[..., 1, 1], R[..., 2, 2], tr], axis=-1), axis=-1)
    q = np.empty((*R.shape[:-2], 4))
    for i in range(3):
        j, k = (i + 1) % 3, (i + 2) % 3
        c = choice == i
        q[c, i] = 1 - tr[c] + 2 * R[c, i, i]
        q[c, j] = R[c, j, i] + R[c, i, j]
        q[c, k] = R[c, k, i] + R[c, i, k]
        q[c, 3] = R[c, k, j] - R[c, j, k]
    c = choice == 3
    q[c, 0] = R[c, 2, 1] - R[c, 1, 2]
    q[c, 1] = R[c, 0, 2] - R[c, 2, 0]
    q[c, 2] = R[c, 1, 0] - R[c, 0, 1]
    q[c, 3] = 1 + tr[c]
    return q


def _one_quaternion(R: list[list[float]]) -> np.ndarray:
    """:func:`_quaternion` of one rotation given as nested lists."""
    tr = R[0][0] + R[1][1] + R[2][2]
    decision = (R[0][0], R[1][1], R[2][2], tr)
    i = max(range(4), key=decision.__getitem__)  # the first of equals, as argmax
    q = [0.0] * 4
    if i == 3:
        q = [R[2][1] - R[1][2], R[0][2] - R[2][0], R[1][0] - R[0][1], 1 + tr]
    else:
        j, k = (i + 1) % 3, (i + 2) % 3
        q[i] = 1 - tr + 2 * R[i][i]
        q[j] = R[j][i] + R[i][j]
        q[k] = R[k][i] + R[i][k]
        q[3] = R[k][j] - R[j][k]
    return np.array(q)


def motions(
    theta: np.ndarray,
    parent: np.ndarray,
    child: np.ndarray,
    revolute: np.ndarray,
    axis: np.ndarray,
    pivot: np.ndarray,
    n_nodes: int,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Every node's motion from the reference configuration at joint values ``theta``.

    Parameters
    ----------
    theta : (..., J) float64, rad or m; any leading shape (frames, candidates)
    parent, child : (J,) int, nodes, joints in chain order (parents first)
    revolute : (J,) bool
    axis, pivot : (J, 3) float64, camera frame at the reference configuration (pivot unused for
        a prismatic joint)
    n_nodes : int

    Returns
    -------
    R : (..., n_nodes, 3, 3), t : (..., n_nodes, 3)
        x on node n at the reference configuration is at ``R[n] @ x + t[n]``.
    axes, pivots : (..., J, 3)
        Each joint's axis and a point on it (revolute; 0 for prismatic) where its parent is now.
    """
    theta = np.asarray(theta, float)
    lead = theta.shape[:-1]
    n_j = len(parent)
    R = np.broadcast_to(np.eye(3), (*lead, n_nodes, 3, 3)).copy()
    t = np.zeros((*lead, n_nodes, 3))
    axes, pivots = np.empty((*lead, n_j, 3)), np.zeros((*lead, n_j, 3))
    for j in range(n_j):
        p, c = parent[j], child[j]
        Rp, tp = R[..., p, :, :], t[..., p, :]
        axes[..., j, :] = Rp @ axis[j]
        if revolute[j]:
            Rj = rotation_about(axis[j], theta[..., j])
            pivots[..., j, :] = Rp @ pivot[j] + tp
            d = pivot[j] - Rj @ pivot[j]
            R[..., c, :, :], t[..., c, :] = Rp @ Rj, (Rp @ d if d.ndim == 1 else (Rp @ d[..., None])[..., 0]) + tp
        else:
            R[..., c, :, :], t[..., c, :] = Rp, tp + theta[..., j, None] * axes[..., j, :]
    return R, t, axes, pivots


class KinematicModel:
    """The kinematics of an identified mechanism: where its points are at given joint values, its
    joint axes there, and joint values fitted to points.

    Parameters
    ----------
    parent, child : (J,) int, nodes (0 the camera, b + 1 body b), joints in chain order
    revolute : (J,) bool
    axis : (J, 3) float64, unit axes or directions, camera frame at the reference configuration
    pivot : (J, 3) float64, metres, a point on each revolute axis (NaN for prismatic)
    n_nodes : int
    keypoint_ref : (N, 3) float64, optional, each keypoint on its body at the reference
        configuration, metres (NaN: on no body)
    keypoint_node : (N,) int64, optional, the node of each keypoint (0: on no body)
    """

    def __init__(
        self,
        parent: Sequence[int],
        child: Sequence[int],
        revolute: Sequence[bool],
        axis: np.ndarray,
        pivot: np.ndarray,
        n_nodes: int,
        keypoint_ref: np.ndarray | None = None,
        keypoint_node: np.ndarray | None = None,
    ) -> None:
        self.parent = np.array(parent, np.int64).reshape(-1)
        self.child = np.array(child, np.int64).reshape(-1)
        self.revolute = np.array(revolute, bool).reshape(-1)
        self.axis = np.array(axis, float).reshape(-1, 3)
        self.pivot = np.array(pivot, float).reshape(-1, 3)
        self.n_nodes = int(n_nodes)
        n_kp = 0 if keypoint_ref is None else len(keypoint_ref)
        self.keypoint_ref = np.zeros((0, 3)) if keypoint_ref is None else np.array(keypoint_ref, float)
        self.keypoint_node = np.zeros(n_kp, np.int64) if keypoint_node is None else np.array(keypoint_node, np.int64)
        norms = np.linalg.norm(self.axis, axis=1)
        if not (np.abs(norms - 1.0) < 1e-6).all():
            raise ValueError(f"joint axes must be unit vectors, their norms are {norms.tolist()}")
        # each joint's child's placed keypoints: where a prismatic joint's motion is seen
        placed = np.isfinite(self.keypoint_ref).all(axis=1)
        self._child_keypoints = [np.flatnonzero((self.keypoint_node == c) & placed) for c in self.child]
        # which nodes each joint moves: its child and everything below it (parents come first)
        self._moves = np.zeros((self.n_joints, self.n_nodes), bool)
        for j in range(self.n_joints):
            self._moves[j, self.child[j]] = True
            for k in range(j + 1, self.n_joints):
                if self._moves[j, self.parent[k]]:
                    self._moves[j, self.child[k]] = True
        for a in (
            self.parent,
            self.child,
            self.revolute,
            self.axis,
            self.pivot,
            self._moves,
            self.keypoint_ref,
            self.keypoint_node,
        ):
            a.setflags(write=False)
        self._last_motion: tuple[bytes, tuple[np.ndarray, ...]] | None = None

    @classmethod
    def from_joints(cls, joints, n_nodes: int, keypoint_ref=None, keypoint_node=None) -> KinematicModel:
        """From joints with ``parent``, ``child``, ``type``, ``axis`` and ``pivot`` (identification's
        :class:`~obik_vision.identify.types.Joint`) or ``pivot_m`` (a :class:`~obik_vision.mechanism.Joint`)."""
        pivots = [getattr(j, "pivot_m", None) if hasattr(j, "pivot_m") else j.pivot for j in joints]
        return cls(
            [j.parent for j in joints],
            [j.child for j in joints],
            [j.type == "revolute" for j in joints],
            np.array([j.axis for j in joints], float).reshape(-1, 3),
            np.array([np.full(3, np.nan) if p is None else p for p in pivots], float).reshape(-1, 3),
            n_nodes,
            keypoint_ref,
            keypoint_node,
        )

    @classmethod
    def from_mechanism(cls, mechanism) -> KinematicModel:
        """The kinematics of a :class:`~obik_vision.mechanism.Mechanism`, with its keypoints."""
        ref = np.full((mechanism.n_keypoints, 3), np.nan)
        node = np.zeros(mechanism.n_keypoints, np.int64)
        for b in mechanism.bodies:
            ref[b.keypoints], node[b.keypoints] = b.reference_positions_m, b.node
        return cls.from_joints(mechanism.joints, mechanism.n_nodes, ref, node)

    def with_geometry(self, axis: np.ndarray, pivot: np.ndarray) -> KinematicModel:
        """The same chain with other axes and pivots (J, 3) (identification's refinement)."""
        return KinematicModel(
            self.parent, self.child, self.revolute, axis, pivot, self.n_nodes, self.keypoint_ref, self.keypoint_node
        )

    @property
    def n_joints(self) -> int:
        return len(self.parent)

    @property
    def n_keypoints(self) -> int:
        return len(self.keypoint_ref)

    @property
    def moves(self) -> np.ndarray:
        """(J, n_nodes) bool, read-only: the nodes each joint moves (its child and all below)."""
        return self._moves

    def moved_by(self, joint: int) -> np.ndarray:
        """(n_nodes,) bool, the nodes joint ``joint`` moves: its child and everything below it."""
        return self._moves[joint].copy()

    def motions(self, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """:func:`motions` of this chain at ``theta`` (..., J)."""
        return motions(theta, self.parent, self.child, self.revolute, self.axis, self.pivot, self.n_nodes)

    def motion(self, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """:func:`motions` at one configuration ``theta`` (J,), read-only arrays (the last answer
        is kept: a fit's final values are asked for next)."""
        theta = np.asarray(theta, float)
        key, last = theta.tobytes(), self._last_motion  # one read: another thread may replace it
        if last is not None and last[0] == key:
            return last[1]
        out = self.motions(theta)
        for a in out:
            a.setflags(write=False)
        self._last_motion = (key, out)
        return out

    def points(self, theta: np.ndarray, x: np.ndarray, node: np.ndarray) -> np.ndarray:
        """(n, 3) where points at ``x`` (n, 3, reference configuration) on nodes ``node`` (n,) are
        at joint values ``theta`` (J,), camera frame, metres (compiled)."""
        x = np.ascontiguousarray(x, float).reshape(-1, 3)
        return chain_points(
            np.asarray(theta, float),
            x,
            np.asarray(node, np.int64),
            self.parent,
            self.child,
            self.revolute,
            self.axis,
            self.pivot,
            self.n_nodes,
        )

    def points_and_axes(self, theta: np.ndarray, x: np.ndarray, node: np.ndarray) -> tuple[np.ndarray, ...]:
        """:meth:`points` in numpy, with each joint's axis and pivot there (J, 3) each."""
        R, t, axes, pivots = self.motion(theta)
        node = np.asarray(node, int)
        return np.einsum("nij,nj->ni", R[node], x) + t[node], axes, pivots

    def keypoints_at(self, theta: np.ndarray, keypoints: np.ndarray | None = None) -> np.ndarray:
        """(n, 3) where the model puts its ``keypoints`` (default all; NaN for a keypoint on no
        body) at joint values ``theta`` (J,), camera frame, metres."""
        idx = np.arange(self.n_keypoints) if keypoints is None else np.asarray(keypoints, int)
        return self.points(theta, self.keypoint_ref[idx], self.keypoint_node[idx])

    def keypoints_along(self, theta: np.ndarray, joint: int, values: np.ndarray, keypoints: np.ndarray) -> np.ndarray:
        """(G, n, 3) where the model puts its ``keypoints`` (n,) when joint ``joint`` takes each of
        ``values`` (G,) (rad or m) and the others their values in ``theta`` (J,), camera frame,
        metres (one pass of the kinematics: the joint turns, or slides, what is below it about its
        axis where its parent is)."""
        idx = np.asarray(keypoints, int)
        th = np.asarray(theta, float).copy()
        th[joint] = 0.0
        y, axes, pivots = self.points_and_axes(th, self.keypoint_ref[idx], self.keypoint_node[idx])
        moved = self._moves[joint, self.keypoint_node[idx]]
        values = np.asarray(values, float)
        out = np.broadcast_to(y, (len(values), *y.shape)).copy()
        a = axes[joint] / np.linalg.norm(axes[joint])
        if self.revolute[joint]:
            r = y[moved] - pivots[joint]
            c, s = np.cos(values)[:, None, None], np.sin(values)[:, None, None]
            along = (r @ a)[None, :, None] * a
            out[:, moved] = pivots[joint] + c * r + s * np.cross(a, r) + (1.0 - c) * along  # Rodrigues
        else:
            out[:, moved] += values[:, None, None] * axes[joint]
        return out

    def joint_axis_at(self, theta: np.ndarray, joint: int) -> tuple[np.ndarray, np.ndarray]:
        """Joint ``joint``'s unit axis (3,) and a point on it (3,), camera frame, metres, at joint
        values ``theta`` (J,). A prismatic joint has a direction, not a line: its point is where its
        child's keypoints are centred (where the motion is seen), or, for a child without
        keypoints, where the parent's origin has moved."""
        theta = np.asarray(theta, float)
        _, t, axes, pivots = self.motion(theta)
        axis = axes[joint] / np.linalg.norm(axes[joint])
        if self.revolute[joint]:
            return axis, pivots[joint]
        on = self._child_keypoints[joint]
        if len(on) == 0:
            return axis, t[self.parent[joint]]
        return axis, self.keypoints_at(theta, on).mean(axis=0)

    def fit(
        self,
        theta: np.ndarray,
        free: np.ndarray,
        x: np.ndarray,
        p: np.ndarray,
        node: np.ndarray,
        iterations: int = FIT_ITERATIONS,
        stop: float = FIT_STOP,
    ) -> np.ndarray:
        """(J,) joint values: Gauss-Newton on joints ``free`` from ``theta`` so that points ``x``
        (n, 3, reference configuration) on nodes ``node`` (n,) come to ``p`` (n, 3); the other
        joints as given. Each step is the least-norm solution of the linearised problem (a joint
        that moves no point does not move). The Jacobian is exact: a point y moves by
        axis x (y - pivot) per radian of a revolute joint above it, by the axis per metre of a
        prismatic one (compiled)."""
        return chain_fit(
            np.asarray(theta, float),
            np.asarray(free, np.int64),
            np.ascontiguousarray(x, float).reshape(-1, 3),
            np.ascontiguousarray(p, float).reshape(-1, 3),
            np.asarray(node, np.int64),
            self.parent,
            self.child,
            self.revolute,
            self.axis,
            self.pivot,
            self._moves,
            iterations,
            stop,
        )

    def fit_joints(self, theta: np.ndarray, free: np.ndarray, keypoints: np.ndarray, points: np.ndarray) -> np.ndarray:
        """Joint values ``theta`` (J,) with joints ``free`` moved so that the model's ``keypoints``
        (n,) come to ``points`` (n, 3); the others as given."""
        idx = np.asarray(keypoints, int)
        return self.fit(theta, free, self.keypoint_ref[idx], points, self.keypoint_node[idx])
