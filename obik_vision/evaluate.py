"""Evaluation against the simulator's ground truth (never used by a stage).

- :func:`evaluate_identification`: bodies, point assignment (adjusted Rand index), joint types
  and topology against the MJCF, and each joint's RMSE against the simulator's joint values
  (sign fixed by the true axis, values relative to the reference frame).
- :func:`with_uniform_outliers`: wrong observations as the robustness benchmark and tests make
  them.
- :func:`cramer_rao_std`: the physical limit. Per frame, the Fisher information of the joint
  values from the visible keypoints, sum_i J_i^T J_i / sigma^2 with J_i = d p_i / d q from
  MuJoCo's ``mj_jac``; its inverse's diagonal is the variance bound of an unbiased estimate.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from obik_vision.identify.clustering import adjusted_rand_index
from obik_vision.identify.noise import NoiseModel
from obik_vision.identify.types import Identification
from obik_vision.mechanism import Mechanism
from obik_vision.sim.groundtruth import GroundTruth
from obik_vision.sim.scene import Scene


@dataclass(frozen=True)
class IdentificationScore:
    """How an identification compares with the truth.

    Attributes
    ----------
    n_bodies, n_bodies_true : int
    ari : float, adjusted Rand index of the kept points' bodies
    bodies_ok, structure_ok : bool
        Right number of bodies; joint types and topology (parent and child bodies) all right.
    joint_rmse : (J_true,) float64, per true joint, rad or m; NaN if the joint was not found
    closed_form_rmse : (J_true,) float64, the same for the unrefined estimate
    observed : (J_true,) float64, fraction of frames with a value (the RMSE is over those); NaN
        if the joint was not found
    """

    n_bodies: int
    n_bodies_true: int
    ari: float
    bodies_ok: bool
    structure_ok: bool
    joint_rmse: np.ndarray
    closed_form_rmse: np.ndarray
    observed: np.ndarray


def _ground_bodies(scene: Scene) -> set[int]:
    """Bodies welded to the world (no joint between them and the world)."""
    m = scene.model
    ground = {0}
    for b in range(1, m.nbody):
        if m.body_jntnum[b] == 0 and int(m.body_parentid[b]) in ground:
            ground.add(b)
    return ground


def true_joints(scene: Scene) -> list[tuple[int, int, str]]:
    """(parent body or -1 for the ground, child body, type) of every joint, in model order."""
    m = scene.model
    ground = _ground_bodies(scene)
    out = []
    for jt in scene.joints:
        child = int(m.jnt_bodyid[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, jt.name)])
        parent = int(m.body_parentid[child])
        out.append((-1 if parent in ground else parent, child, jt.type))
    return out


def _true_nodes(labels: np.ndarray, true_group: np.ndarray, n_bodies: int) -> dict[int, int]:
    """{node: true body} for the camera (-1, the ground) and each identified body: the true body
    most of its points sit on."""
    node_true = {0: -1}
    for b in range(n_bodies):
        vals, counts = np.unique(true_group[labels == b], return_counts=True)
        node_true[b + 1] = int(vals[np.argmax(counts)]) if len(vals) else -2
    return node_true


def model_joints_truth(model: Mechanism, gt: GroundTruth, scene: Scene) -> tuple[np.ndarray, np.ndarray]:
    """Which simulator joint each joint of an identified ``model`` is.

    Each model joint is the simulator joint with the same parent and child bodies (each model
    body being the true body most of its points sit on) and type; its sign is that of its axis
    on the true one at the model's reference frame, so that sign * (q_sim - q_sim at the
    reference frame) is the model's joint value.

    Returns
    -------
    sim_joint : (J,) int, index into ``scene.joints``; -1 where the model joint is none of them
    sign : (J,) float, +1 or -1 (0 where none)
    """
    true_group = _true_group(scene, gt.keypoint_body)
    node_true = _true_nodes(model.keypoint_body, true_group, model.n_bodies)
    truth = true_joints(scene)
    ref = model.reference_frame
    sim_joint = np.full(len(model.joints), -1)
    sign = np.zeros(len(model.joints))
    for j, jt in enumerate(model.joints):
        key = (node_true[jt.parent], node_true[jt.child], jt.type)
        if key in truth:
            sim_joint[j] = truth.index(key)
            sign[j] = np.sign(jt.axis @ gt.joint_axes_cam[ref, sim_joint[j]]) or 1.0
    return sim_joint, sign


def true_actuator_mapping(model: Mechanism, gt: GroundTruth, scene: Scene) -> tuple[np.ndarray, np.ndarray]:
    """What the actuator mapping of an identified ``model`` should be.

    Actuator a drives the joint it is attached to (MuJoCo's transmission) in the sense of its
    gear; a positive torque on model joint j is then sign = axis sign (see
    :func:`model_joints_truth`) * gear sign on that actuator.

    Returns
    -------
    actuator_of_joint : (J,) int, -1 where the model joint is no simulator joint or no actuator drives it
    sign : (J,) float, +1 or -1 (0 where undecided)
    """
    m = scene.model
    sim_joint, axis_sign = model_joints_truth(model, gt, scene)
    jids = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, j.name) for j in scene.joints]
    actuator_of_joint = np.full(len(sim_joint), -1)
    sign = np.zeros(len(sim_joint))
    for j, t_idx in enumerate(sim_joint):
        for a in range(m.nu):
            if (
                t_idx >= 0
                and m.actuator_trntype[a] == mujoco.mjtTrn.mjTRN_JOINT
                and m.actuator_trnid[a, 0] == jids[t_idx]
            ):
                actuator_of_joint[j], sign[j] = a, axis_sign[j] * np.sign(m.actuator_gear[a, 0])
    return actuator_of_joint, sign


def _true_group(scene: Scene, true_body: np.ndarray) -> np.ndarray:
    """Each point's true body, -1 for the ground (the bodies welded to the world)."""
    ground = _ground_bodies(scene)
    return np.array([-1 if b in ground else b for b in true_body])


def _found_joints(ident: Identification, true_group: np.ndarray) -> dict[tuple[int, int, str], int]:
    """{(true parent, true child, type): identified joint} over the identified joints."""
    node_true = _true_nodes(ident.clustering.labels, true_group, ident.clustering.n_bodies)
    return {(node_true[jt.parent], node_true[jt.child], jt.type): j for j, jt in enumerate(ident.structure.joints)}


def joint_pairs(
    ident: Identification, gt: GroundTruth, scene: Scene, true_body: np.ndarray | None = None
) -> list[tuple[int, int, float]]:
    """Which identified joint is which simulator joint, as :func:`evaluate_identification`
    scores them: ``(simulator joint, identified joint, sign)`` for every simulator joint found,
    in model order. The identified joint's value times ``sign`` is the simulator's value less
    its value at the identification's reference frame. ``true_body`` as there."""
    true_group = _true_group(scene, gt.keypoint_body if true_body is None else np.asarray(true_body))
    found = _found_joints(ident, true_group)
    ref = ident.poses.reference_frame
    pairs = []
    for t_idx, key in enumerate(true_joints(scene)):
        if key in found:
            j = found[key]
            sign = np.sign(ident.structure.joints[j].axis @ gt.joint_axes_cam[ref, t_idx]) or 1.0
            pairs.append((t_idx, j, float(sign)))
    return pairs


def evaluate_identification(
    ident: Identification,
    gt: GroundTruth,
    scene: Scene,
    true_body: np.ndarray | None = None,
    seen: np.ndarray | None = None,
) -> IdentificationScore:
    """Score ``ident``; by default its points are the ground-truth keypoints, else give each
    track's true body (``true_body`` (N,), -1 for none) and which tracks count (``seen`` (N,))."""
    labels = ident.clustering.labels
    true_body = gt.keypoint_body if true_body is None else np.asarray(true_body)
    true_group = _true_group(scene, true_body)
    if seen is None:
        seen = gt.keypoints_visible.sum(axis=1) >= 2
    kept = (labels >= 0) & seen
    n_true = len({int(g) for g in true_group[seen]})
    ari = adjusted_rand_index(labels[kept], true_group[kept]) if kept.any() else 0.0
    found = _found_joints(ident, true_group)
    truth = true_joints(scene)
    structure_ok = set(found) == set(truth) and len(found) == len(ident.structure.joints)
    ref = ident.poses.reference_frame
    rmse = np.full(len(truth), np.nan)
    rmse0 = np.full(len(truth), np.nan)
    observed = np.full(len(truth), np.nan)
    for t_idx, j, sign in joint_pairs(ident, gt, scene, true_body):
        jt = ident.structure.joints[j]
        true_rel = gt.joint_values[:, t_idx] - gt.joint_values[ref, t_idx]
        observed[t_idx] = float(np.isfinite(ident.trajectory.values[:, j]).mean())
        for est, out in ((ident.trajectory.values[:, j], rmse), (ident.trajectory.closed_form[:, j], rmse0)):
            err = sign * est - true_rel
            if jt.type == "revolute":
                err = (err + np.pi) % (2 * np.pi) - np.pi
            out[t_idx] = float(np.sqrt(np.nanmean(err**2)))
    return IdentificationScore(
        ident.clustering.n_bodies,
        n_true,
        float(ari),
        ident.clustering.n_bodies == n_true,
        structure_ok,
        rmse,
        rmse0,
        observed,
    )


def keypoint_jacobians(scene: Scene, gt: GroundTruth, k: int, points: np.ndarray, data) -> np.ndarray:
    """(len(points), 3, J) world-frame Jacobians of keypoints ``points`` in frame k with respect
    to the joint values (MuJoCo's mj_jac at the true configuration); ``data`` a scratch MjData."""
    m = scene.model
    data.qpos[:] = scene.home_qpos
    for jt, q in zip(scene.joints, gt.joint_values[k]):
        data.qpos[jt.qpos_adr] = q
    mujoco.mj_kinematics(m, data)
    mujoco.mj_comPos(m, data)
    dofs = np.array([jt.dof_adr for jt in scene.joints])
    jacp = np.zeros((3, m.nv))
    out = np.zeros((len(points), 3, len(dofs)))
    for n, i in enumerate(points):
        b = int(scene.keypoint_body[i])
        point = data.xpos[b] + data.xmat[b].reshape(3, 3) @ scene.keypoint_local[i]
        mujoco.mj_jac(m, data, jacp, None, point, b)
        out[n] = jacp[:, dofs]
    return out


def cramer_rao_std(scene: Scene, gt: GroundTruth, sigma_m: float | NoiseModel) -> np.ndarray:
    """(T, J) lower bound on the std of each joint value per frame (rad or m); NaN where unobservable.

    The bound for an estimator that knows the kinematic model and the keypoints' positions on
    their bodies: what any camera-only estimate of the joints from these keypoints, with
    isotropic noise per axis, cannot beat: ``sigma_m`` for every keypoint, or a noise model's
    at each keypoint's true depth in each frame (noise that grows with depth: each keypoint's
    information is weighed by its own 1 / sigma^2).
    """
    noise = NoiseModel.of(sigma_m)
    d = mujoco.MjData(scene.model)
    n_frames, n_j = gt.joint_values.shape
    out = np.full((n_frames, n_j), np.nan)
    for k in range(n_frames):
        seen = np.flatnonzero(gt.keypoints_visible[:, k])
        J = keypoint_jacobians(scene, gt, k, seen, d)
        if noise.depth is None:
            info = np.einsum("nij,nik->jk", J, J) / max(noise.sigma_m, 1e-12) ** 2
        else:
            w = 1.0 / np.maximum(noise.at(gt.keypoints_cam[seen, k, 2]), 1e-12) ** 2
            info = np.einsum("n,nij,nik->jk", w, J, J)
        observable = np.abs(info).sum(axis=1) > 0
        if observable.any():
            sub = np.ix_(observable, observable)
            cov = np.linalg.pinv(info[sub])
            out[k, observable] = np.sqrt(np.maximum(np.diag(cov), 0.0))
    return out


def with_uniform_outliers(
    positions: np.ndarray, fraction: float, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """``fraction`` of the seen observations replaced by points drawn uniformly in the box of all
    seen positions (the scene's), the way wrong descriptor matches land.

    Returns the new positions (N, T, 3) and which entries were replaced (N, T)."""
    out = np.array(positions, float, copy=True)
    seen = np.isfinite(out).all(axis=2)
    lo, hi = out[seen].min(axis=0), out[seen].max(axis=0)
    idx = np.flatnonzero(seen.ravel())
    wrong = np.zeros(seen.size, bool)
    wrong[rng.choice(idx, int(round(fraction * len(idx))), replace=False)] = True
    wrong = wrong.reshape(seen.shape)
    out[wrong] = rng.uniform(lo, hi, (int(wrong.sum()), 3))
    return out, wrong
