"""Compiled kinematics of a chain (numba): points at joint values, and the joint fit.

The observer and the image front end fit joint values to a few dozen points several times a
frame (Gauss-Newton, a handful of steps each). In numpy every step is some twenty calls on
arrays of a few dozen numbers, and their fixed cost is the step; here a whole fit is one call.
The arithmetic is :mod:`obik_vision.kinematics.chain`'s (``motions``, ``KinematicModel.points``),
which stays the reference the tests tie these to; compiled once per machine and cached beside
the module.

The chain is given as arrays, joints in chain order (parents first): ``parent``, ``child``
(J,) int64 nodes (0: the camera, b + 1: body b), ``revolute`` (J,) bool, ``axis``, ``pivot``
(J, 3) in the reference configuration, and ``moves`` (J, nodes) bool, the nodes each joint moves.
"""

from __future__ import annotations

import numpy as np
from numba import njit

# the normal equations' eigenvalues below this fraction of the largest carry no step (a joint
# that moves none of the points, two joints that move them alike): the least-norm answer
_RANK_TOL = 1e-14


@njit(cache=True)
def _motion(theta, parent, child, revolute, axis, pivot, n_nodes):
    """Every node's rotation (n_nodes, 3, 3) and translation (n_nodes, 3) from the reference
    configuration, and every joint's axis and a point on it (J, 3) where its parent is now."""
    R = np.zeros((n_nodes, 3, 3))
    t = np.zeros((n_nodes, 3))
    for k in range(n_nodes):
        R[k, 0, 0] = R[k, 1, 1] = R[k, 2, 2] = 1.0
    J = len(parent)
    axes = np.empty((J, 3))
    pivots = np.zeros((J, 3))
    Rj = np.empty((3, 3))
    for j in range(J):
        p, c = parent[j], child[j]
        a = axis[j]
        for i in range(3):
            axes[j, i] = R[p, i, 0] * a[0] + R[p, i, 1] * a[1] + R[p, i, 2] * a[2]
        if revolute[j]:
            # Rodrigues: I + sin K + (1 - cos) K^2, K the cross-product matrix of the axis
            s, q = np.sin(theta[j]), 1.0 - np.cos(theta[j])
            x, y, z = a[0], a[1], a[2]
            Rj[0, 0] = 1.0 - q * (y * y + z * z)
            Rj[0, 1] = -s * z + q * x * y
            Rj[0, 2] = s * y + q * x * z
            Rj[1, 0] = s * z + q * x * y
            Rj[1, 1] = 1.0 - q * (x * x + z * z)
            Rj[1, 2] = -s * x + q * y * z
            Rj[2, 0] = -s * y + q * x * z
            Rj[2, 1] = s * x + q * y * z
            Rj[2, 2] = 1.0 - q * (x * x + y * y)
            pv = pivot[j]
            d = np.empty(3)  # pivot - Rj pivot
            for i in range(3):
                d[i] = pv[i] - (Rj[i, 0] * pv[0] + Rj[i, 1] * pv[1] + Rj[i, 2] * pv[2])
            for i in range(3):
                pivots[j, i] = R[p, i, 0] * pv[0] + R[p, i, 1] * pv[1] + R[p, i, 2] * pv[2] + t[p, i]
                t[c, i] = R[p, i, 0] * d[0] + R[p, i, 1] * d[1] + R[p, i, 2] * d[2] + t[p, i]
                for k in range(3):
                    R[c, i, k] = R[p, i, 0] * Rj[0, k] + R[p, i, 1] * Rj[1, k] + R[p, i, 2] * Rj[2, k]
        else:
            for i in range(3):
                t[c, i] = t[p, i] + theta[j] * axes[j, i]
                for k in range(3):
                    R[c, i, k] = R[p, i, k]
    return R, t, axes, pivots


@njit(cache=True)
def chain_points(theta, x, node, parent, child, revolute, axis, pivot, n_nodes):
    """(n, 3) where points at ``x`` (n, 3, reference configuration) on nodes ``node`` (n,) are
    at joint values ``theta`` (J,)."""
    R, t, _, _ = _motion(theta, parent, child, revolute, axis, pivot, n_nodes)
    y = np.empty((len(x), 3))
    for m in range(len(x)):
        k = node[m]
        for i in range(3):
            y[m, i] = R[k, i, 0] * x[m, 0] + R[k, i, 1] * x[m, 1] + R[k, i, 2] * x[m, 2] + t[k, i]
    return y


@njit(cache=True)
def chain_fit(theta, free, x, p, node, parent, child, revolute, axis, pivot, moves, iterations, stop):
    """Gauss-Newton of joints ``free`` (F,) from ``theta`` (J,): points ``x`` (n, 3) on nodes
    ``node`` (n,) to ``p`` (n, 3). Each step is the least-norm solution of the linearised
    problem (a joint that moves no point does not move); the fit stops after ``iterations``
    steps or when no joint moves by more than ``stop``; points with a non-finite position are
    left out. Returns the joint values (J,)."""
    theta = theta.copy()
    F, n = len(free), len(x)
    n_nodes = moves.shape[1]
    jac = np.empty((F, 3))
    N = np.empty((F, F))
    b = np.empty(F)
    for _ in range(iterations):
        R, t, axes, pivots = _motion(theta, parent, child, revolute, axis, pivot, n_nodes)
        N[:] = 0.0
        b[:] = 0.0
        y = np.empty(3)
        for m in range(n):
            # a point with no position (unseen, or a keypoint without a reference) says nothing
            if not (np.isfinite(p[m]).all() and np.isfinite(x[m]).all()):
                continue
            k = node[m]
            for i in range(3):
                y[i] = R[k, i, 0] * x[m, 0] + R[k, i, 1] * x[m, 1] + R[k, i, 2] * x[m, 2] + t[k, i]
            for f in range(F):
                j = free[f]
                if not moves[j, k]:
                    jac[f, 0] = jac[f, 1] = jac[f, 2] = 0.0
                elif revolute[j]:  # axis x (y - pivot) per radian
                    v0, v1, v2 = y[0] - pivots[j, 0], y[1] - pivots[j, 1], y[2] - pivots[j, 2]
                    jac[f, 0] = axes[j, 1] * v2 - axes[j, 2] * v1
                    jac[f, 1] = axes[j, 2] * v0 - axes[j, 0] * v2
                    jac[f, 2] = axes[j, 0] * v1 - axes[j, 1] * v0
                else:  # the axis per metre
                    jac[f, 0], jac[f, 1], jac[f, 2] = axes[j, 0], axes[j, 1], axes[j, 2]
            for f in range(F):
                for g in range(F):
                    N[f, g] += jac[f, 0] * jac[g, 0] + jac[f, 1] * jac[g, 1] + jac[f, 2] * jac[g, 2]
                b[f] += jac[f, 0] * (p[m, 0] - y[0]) + jac[f, 1] * (p[m, 1] - y[1]) + jac[f, 2] * (p[m, 2] - y[2])
        if not (np.isfinite(N).all() and np.isfinite(b).all()):
            break  # the motion itself is undefined here (a joint value or an axis not finite)
        w, V = np.linalg.eigh(N)
        top = max(w[-1], 0.0)
        delta = np.zeros(F)
        for e in range(F):
            if w[e] > _RANK_TOL * top and w[e] > 0.0:
                c = 0.0
                for f in range(F):
                    c += V[f, e] * b[f]
                c /= w[e]
                for f in range(F):
                    delta[f] += c * V[f, e]
        biggest = 0.0
        for f in range(F):
            theta[free[f]] += delta[f]
            biggest = max(biggest, abs(delta[f]))
        if biggest < stop:
            break
    return theta
