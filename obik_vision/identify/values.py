"""Joint values: the closed-form estimate, then a maximum-likelihood refinement of the model.

Closed form (the paper): per frame, the angle of the relative rotation about the fitted axis,
or the displacement along the fitted direction, relative to the reference frame.

Refinement (past the paper): one sparse nonlinear least-squares problem over all frames whose
unknowns are every moving keypoint's position in its body (at the reference configuration, in
the camera frame), every joint's axis and pivot (revolute) or direction (prismatic), and every
frame's joint values; its residuals are the keypoint observations over sigma. Each child's
motion is thereby constrained to its single identified DoF, about one axis fitted to all frames,
and frames where a body shows only three or four points borrow strength from the rest: this is
what approaches the Cramer-Rao bound. The gauge is fixed by zero joint values at the reference
frame and pivots kept perpendicular to the initial axis. scipy's trust-region least squares
solves it on the sparse Jacobian (``refine``; tools/bench_values.py compares solvers).
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
from scipy.optimize import least_squares
from scipy.sparse import csr_matrix, diags

from obik_vision.identify.joints import node_poses
from obik_vision.identify.noise import NoiseModel
from obik_vision.identify.settings import DEFAULT_SETTINGS, IdentifySettings
from obik_vision.identify.types import BodyPoses, Clustering, JointTrajectory, Structure
from obik_vision.kinematics import KinematicModel, relative_joint_value

# identification's rule for values a frame's points do not decide, at its defaults, for the
# observer, which applies the same rule at run time (ValueSettings.ambiguous_rad, ambiguous_chi2)
AMBIGUOUS_DEG = math.degrees(DEFAULT_SETTINGS.values.ambiguous_rad)
AMBIGUOUS_CHI2 = DEFAULT_SETTINGS.values.ambiguous_chi2


def closed_form_values(poses: BodyPoses, structure: Structure) -> np.ndarray:
    """(T, J) joint values from the per-frame poses; NaN where either pose is missing."""
    T, valid, _ = node_poses(poses)
    n_frames = T.shape[0]
    out = np.full((n_frames, len(structure.joints)), np.nan)
    for j, jt in enumerate(structure.joints):
        ok = valid[:, jt.parent] & valid[:, jt.child]
        M = np.linalg.inv(T[ok, jt.parent]) @ T[ok, jt.child]
        c = np.nanmean(poses.reference[jt.child - 1], axis=0)
        v = relative_joint_value(M, jt.type, jt.axis, c)
        out[ok, j] = np.unwrap(v) if jt.type == "revolute" else v
        # relative to the reference frame (where the model's zero is)
        if ok[poses.reference_frame]:
            out[:, j] -= out[poses.reference_frame, j]
    return out


def _fill_gaps(values: np.ndarray, angle: bool) -> np.ndarray:
    """A start for the frames where the closed form has no value (a parent body without a pose
    there): linear interpolation over time between the frames that have one (unwrapped angles);
    zero if no frame has one. Zero itself can sit half a turn from the answer, where the
    refinement starts in the wrong basin."""
    v = np.asarray(values, float)
    ok = np.isfinite(v)
    if ok.all() or not ok.any():
        return np.nan_to_num(v)
    k = np.arange(len(v))
    known = np.unwrap(v[ok]) if angle else v[ok]
    return np.interp(k, k[ok], known)


def _perp_basis(a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    e1 = np.cross(a, [1.0, 0, 0] if abs(a[0]) < 0.9 else [0, 1.0, 0])
    e1 /= np.linalg.norm(e1)
    return e1, np.cross(a, e1)


class _Model:
    """Parameter layout and forward kinematics of the refinement problem."""

    def __init__(self, structure, clustering, poses, positions, visible, values0, settings, sigma_m=0.0):
        self.joints = structure.joints
        self.settings = settings
        noise = NoiseModel.of(sigma_m)
        self.sigma_m = noise.sigma_m
        max_points = settings.values.max_refine_points
        self.ambiguous: dict[int, list[int]] = {}  # frame -> joints whose value there is not decided
        self.n_frames = visible.shape[1]
        self.ref = poses.reference_frame
        self.order = [jt.child for jt in self.joints]  # parents before children
        self.parent_of = {jt.child: jt.parent for jt in self.joints}
        self.joint_of = {jt.child: j for j, jt in enumerate(self.joints)}
        self.basis = [_perp_basis(jt.axis) for jt in self.joints]
        self.kinematics = KinematicModel.from_joints(self.joints, clustering.n_bodies + 1)
        # points of attached (moving) bodies, with their reference positions as the start
        self.pt_node, self.pt_index, x0 = [], [], []
        for node in self.order:
            b = node - 1
            idx = np.flatnonzero(clustering.labels == b)
            shape = poses.reference[b]
            keep = np.flatnonzero(np.isfinite(shape).all(axis=1))
            if len(keep) > max_points:  # the best-seen points carry the joints; the rest follow
                keep = np.sort(keep[np.argsort(-visible[idx[keep]].sum(axis=1), kind="stable")[:max_points]])
            self.pt_index.extend(idx[keep])
            self.pt_node.extend([node] * len(keep))
            x0.append(shape[keep])
        self.pt_index = np.asarray(self.pt_index, int)
        self.pt_node = np.asarray(self.pt_node, int)
        x0 = np.concatenate(x0) if x0 else np.zeros((0, 3))
        obs_mask = visible[self.pt_index]  # (P, T)
        self.obs_p, self.obs_k = np.nonzero(obs_mask)
        self.obs = positions[self.pt_index[self.obs_p], self.obs_k]
        # each observation's noise at its depth (O,); None where the noise does not grow with depth
        floor = settings.rigidity.sigma_floor_m
        self.obs_sigma = None if noise.depth is None else np.maximum(noise.at(self.obs[:, 2]), floor)
        self.weight = np.ones(len(self.obs))  # 0: an observation set aside (see refine)
        self.obs_node = self.pt_node[self.obs_p]
        self.node_obs = {n: np.flatnonzero(self.obs_node == n) for n in self.order}
        # which frames each joint's value is observable in: any point of its subtree visible
        sub = {n: {n} for n in self.order}
        for n in reversed(self.order):
            if self.parent_of[n] in sub:
                sub[self.parent_of[n]] |= sub[n]
        self.subtree = sub
        self.in_subtree = [np.isin(self.obs_node, list(sub[jt.child])) for jt in self.joints]
        self.theta_frames = []
        for jt in self.joints:
            seen = obs_mask[np.isin(self.pt_node, list(sub[jt.child]))].any(axis=0)
            seen[self.ref] = False  # the gauge: zero at the reference frame
            self.theta_frames.append(np.flatnonzero(seen))
        # parameter vector: [per joint: 2 axis + (2 pivot if revolute)] [joint values] [points]
        self.n_geom = [4 if jt.type == "revolute" else 2 for jt in self.joints]
        self.geom_off = np.concatenate([[0], np.cumsum(self.n_geom)]).astype(int)
        self.theta_off = self.geom_off[-1] + np.concatenate([[0], np.cumsum([len(f) for f in self.theta_frames])])
        self.pts_off = int(self.theta_off[-1])
        theta0 = [
            _fill_gaps(values0[:, j], jt.type == "revolute")[f]
            for j, (f, jt) in enumerate(zip(self.theta_frames, self.joints))
        ]
        self.x0 = np.concatenate([np.zeros(self.geom_off[-1]), *theta0, x0.reshape(-1)])
        self._seed_gaps(values0)

    def _seed_gaps(self, values0: np.ndarray) -> None:
        """Start the frames without a closed-form value from the best joint values for that
        frame's own points: an exhaustive grid (``values.gap_grid_steps`` over a turn) over up to
        two missing revolute joints at once, at the start geometry (interpolation over time alone
        can put a link that had no pose for a second of fast motion half a turn off, and the
        refinement stays in that basin).

        The same frames say whether they decide those values at all: where two or more joints
        in series have no value and their subtree shows fewer points than a pose needs
        (``poses.min_points``), or where values more than ``values.ambiguous_rad`` from the
        grid's best explain the frame's points within ``values.ambiguous_chi2`` sigma^2 of it,
        the frame's values of those joints are recorded in ``ambiguous`` and not reported. Two
        points fix a link only up to a turn about the line through them, and with a parent
        that shows no point either, noise of a few millimetres lets a chain's values fit the
        points tens of degrees, or half a turn, from the truth, with nothing else saying so."""
        missing = ~np.isfinite(values0)
        if not missing.any():
            return
        s = self.settings
        steps = s.values.gap_grid_steps
        n_j = len(self.joints)
        pts0 = self.x0[self.pts_off :].reshape(-1, 3)
        col = {}
        for j, frames in enumerate(self.theta_frames):
            for i, f in enumerate(frames):
                col[(j, int(f))] = self.theta_off[j] + i
        g1 = np.linspace(-np.pi, np.pi, steps, endpoint=False)
        for k in np.flatnonzero(missing.any(axis=1)):
            sel = np.flatnonzero(self.obs_k == k)
            # two or more missing joints in series resting on fewer points than a pose needs
            few = self._series_on_few_points(k, sel, [j for j in range(n_j) if missing[k, j] and (j, k) in col])
            if few:
                self.ambiguous[int(k)] = few
            todo = [j for j in range(n_j) if missing[k, j] and (j, k) in col and self.joints[j].type == "revolute"]
            if not todo or len(todo) > 2 or len(sel) == 0:
                continue
            theta = np.array([self.x0[col[(j, k)]] if (j, k) in col else 0.0 for j in range(n_j)])
            if len(todo) == 1:
                cand = np.repeat(theta[None], steps, axis=0)
                cand[:, todo[0]] = g1
            else:
                a, b = np.meshgrid(g1, g1, indexing="ij")
                cand = np.repeat(theta[None], steps * steps, axis=0)
                cand[:, todo[0]], cand[:, todo[1]] = a.ravel(), b.ravel()
            cand = np.concatenate([theta[None], cand])  # the interpolated start competes too
            # motions of every node for every candidate (G, nodes, ...), at the start geometry
            R, t, _, _ = self.kinematics.motions(cand)
            cost = np.zeros(len(cand))
            for n in set(self.obs_node[sel].tolist()):
                o = sel[self.obs_node[sel] == n]
                pred = np.einsum("gij,oj->goi", R[:, n], pts0[self.obs_p[o]]) + t[:, None, n]
                r2 = (pred - self.obs[o][None]) ** 2
                cost += (r2 if self.obs_sigma is None else r2 / self.obs_sigma[o][None, :, None] ** 2).sum(axis=(1, 2))
            i_best = int(np.argmin(cost))
            best = cand[i_best]
            gap = np.abs((cand[:, todo] - best[todo] + np.pi) % (2 * np.pi) - np.pi).max(axis=1)
            far = gap > s.values.ambiguous_rad
            unit = self.sigma_m**2 if self.obs_sigma is None else 1.0  # (the cost is in units of the noise already)
            if far.any() and cost[far].min() < cost[i_best] + s.values.ambiguous_chi2 * unit:
                self.ambiguous[int(k)] = sorted(set(todo) | set(self.ambiguous.get(int(k), [])))
            if len(sel) < s.poses.min_points:  # too few points to start from: the interpolation stays
                continue
            for j in todo:
                self.x0[col[(j, k)]] = best[j]

    def _series_on_few_points(self, k: int, sel: np.ndarray, missing: list[int]) -> list[int]:
        """The joints of ``missing`` (no closed-form value in frame ``k``) in runs of two or more
        in series (a joint whose parent joint is missing too) whose subtree shows fewer than
        ``poses.min_points`` points in the frame (``sel``, its observations)."""
        miss = set(missing)
        out = []
        for j in missing:
            parent = self.joint_of.get(self.joints[j].parent)
            if parent in miss:
                continue  # not the top of its run
            run, stack = [j], [j]
            while stack:  # the missing joints below j, joined to it through missing joints
                child = self.joints[stack.pop()].child
                below = [c for c in miss if self.joints[c].parent == child]
                run += below
                stack += below
            if len(run) >= 2 and self.in_subtree[j][sel].sum() < self.settings.poses.min_points:
                out += run
        return sorted(out)

    def unpack(self, x):
        axes, pivots, thetas = [], [], []
        for j, jt in enumerate(self.joints):
            g = x[self.geom_off[j] : self.geom_off[j + 1]]
            e1, e2 = self.basis[j]
            a = jt.axis + g[0] * e1 + g[1] * e2
            axes.append(a / np.linalg.norm(a))
            pivots.append(jt.pivot + g[2] * e1 + g[3] * e2 if jt.type == "revolute" else None)
            th = np.zeros(self.n_frames)
            th[self.theta_frames[j]] = x[self.theta_off[j] : self.theta_off[j + 1]]
            thetas.append(th)
        pts = x[self.pts_off :].reshape(-1, 3)
        return axes, pivots, thetas, pts

    def node_motion(self, x):
        """{node: (T, 4, 4) motion from the reference configuration} at parameters ``x``."""
        axes, pivots, thetas, _ = self.unpack(x)
        pivots = [np.full(3, np.nan) if p is None else p for p in pivots]
        kin = self.kinematics.with_geometry(np.array(axes).reshape(-1, 3), np.array(pivots).reshape(-1, 3))
        R, t, _, _ = kin.motions(np.array(thetas).reshape(len(self.joints), self.n_frames).T)
        M = np.zeros((self.n_frames, kin.n_nodes, 4, 4))
        M[..., :3, :3], M[..., :3, 3], M[..., 3, 3] = R, t, 1.0
        return {n: M[:, n] for n in range(kin.n_nodes)}

    def predict(self, x):
        """(O, 3) predicted positions of the observations, and the motions used."""
        motion = self.node_motion(x)
        pts = x[self.pts_off :].reshape(-1, 3)
        pred = np.empty_like(self.obs)
        for n, sel in self.node_obs.items():
            M = motion[n][self.obs_k[sel]]
            pred[sel] = np.einsum("kij,kj->ki", M[:, :3, :3], pts[self.obs_p[sel]]) + M[:, :3, 3]
        return pred, motion

    def residuals(self, x, sigma):
        return ((self.predict(x)[0] - self.obs) * (self.weight / sigma)[:, None]).reshape(-1)

    def jacobian(self, x, sigma):
        """Sparse Jacobian: analytic for points and joint values, finite differences for geometry."""
        pred, motion = self.predict(x)
        axes, pivots, _, _ = self.unpack(x)
        n_obs = len(self.obs)
        rows3 = np.arange(3 * n_obs).reshape(n_obs, 3)
        data, rows, cols = [], [], []
        # d pred / d point = R_body(k)
        R_obs = np.empty((n_obs, 3, 3))
        for n, sel in self.node_obs.items():
            R_obs[sel] = motion[n][self.obs_k[sel], :3, :3]
        for c in range(3):
            data.append(R_obs[:, :, c].reshape(-1))
            rows.append(rows3.reshape(-1))
            cols.append(np.repeat(self.pts_off + 3 * self.obs_p + c, 3))
        # d pred / d theta_j(k): the joint's axis in the current frame, crossed with the lever
        for j, jt in enumerate(self.joints):
            sel = np.flatnonzero(self.in_subtree[j])
            col_of_frame = np.full(self.n_frames, -1)
            col_of_frame[self.theta_frames[j]] = self.theta_off[j] + np.arange(len(self.theta_frames[j]))
            col = col_of_frame[self.obs_k[sel]]
            keep = col >= 0
            sel, col = sel[keep], col[keep]
            Mp = motion[jt.parent][self.obs_k[sel]]
            a_w = Mp[:, :3, :3] @ axes[j]
            if jt.type == "revolute":
                q_w = Mp[:, :3, :3] @ pivots[j] + Mp[:, :3, 3]
                d = np.cross(a_w, pred[sel] - q_w)
            else:
                d = a_w
            data.append(d.reshape(-1))
            rows.append(rows3[sel].reshape(-1))
            cols.append(np.repeat(col, 3))
        # axis and pivot parameters: few, dense columns; central differences
        for j in range(len(self.joints)):
            sel = np.flatnonzero(self.in_subtree[j])
            for c in range(self.geom_off[j], self.geom_off[j + 1]):
                h = 1e-6
                xp, xm = x.copy(), x.copy()
                xp[c] += h
                xm[c] -= h
                d = (self.predict(xp)[0][sel] - self.predict(xm)[0][sel]) / (2 * h)
                data.append(d.reshape(-1))
                rows.append(rows3[sel].reshape(-1))
                cols.append(np.full(3 * len(sel), c))
        rows = np.concatenate(rows)
        scale = sigma if np.ndim(sigma) == 0 else np.repeat(sigma, 3)[rows]  # (each observation's own noise)
        J = csr_matrix((np.concatenate(data) / scale, (rows, np.concatenate(cols))), shape=(3 * n_obs, len(x)))
        return J if self.weight.all() else diags(np.repeat(self.weight, 3)) @ J


def _solve(model: _Model, x0: np.ndarray, sigma: float | np.ndarray, settings: IdentifySettings):
    """scipy's ``least_squares`` result for ``model`` from ``x0``, residuals over ``sigma`` (one
    figure, or each observation's (O,))."""
    # scipy's trust-region solver on the sparse Jacobian, unknowns scaled by its columns (axis
    # and pivot offsets, joint values in radians and points in metres differ in scale by orders
    # of magnitude). tools/bench_values.py measured it against the Levenberg-Marquardt with a
    # Schur complement it replaced, from the same start: the same cost (within 3e-7 relative)
    # and joint values (within 0.02 degrees or mm) on ground-truth keypoint tracks of every
    # scene and of a 1000-keypoint, 1000-frame chain, at 1.1 to 1.8 times its time (7.0 s
    # against 5.0 s on the chain); on an image-track model it converged (a lower cost, values
    # within 0.06 degrees) in a quarter to a third of the time the Levenberg-Marquardt took to
    # use its 50 iterations unconverged.
    return least_squares(
        lambda x: model.residuals(x, sigma),
        x0,
        jac=lambda x: model.jacobian(x, sigma),
        method="trf",
        tr_solver="lsmr",
        x_scale="jac",
        max_nfev=settings.values.max_nfev,
    )


def _off_observations(model: _Model, x: np.ndarray, sigma: float, settings: IdentifySettings) -> np.ndarray:
    """(O,) bool: the model's observations more than ``values.robust_gate`` times the bodies'
    level off the motion ``x`` predicts (3D distances). The level is the lower median over the
    moving bodies of each one's median residual, and at least the noise's (sqrt(3) ``sigma``):
    a body's own median is no scale where a stray track pulls a small body's whole fit; the
    noise alone is none for image tracks, whose bodies jitter as a whole by more than it; and a
    body seen on three points a frame fits them exactly, a median of nothing. A body whose
    observations would be half or more off is left whole: that is the motion failing them (a
    wrong parent tried), not them failing the motion."""
    r = np.linalg.norm(model.predict(x)[0] - model.obs, axis=1)
    medians = [float(np.median(r[sel])) for sel in model.node_obs.values() if len(sel)]
    off = np.zeros(len(r), bool)
    if not medians:
        return off
    level = max(np.sqrt(3.0) * sigma, float(np.percentile(medians, 50, method="lower")))
    for sel in model.node_obs.values():
        out = r[sel] > settings.values.robust_gate * level
        if out.mean() < 0.5:
            off[sel] = out
    return off


def refine(
    structure: Structure,
    clustering: Clustering,
    poses: BodyPoses,
    positions: np.ndarray,
    visible: np.ndarray,
    sigma_m: NoiseModel | float,
    values0: np.ndarray,
    times: np.ndarray,
    settings: IdentifySettings = DEFAULT_SETTINGS,
) -> tuple[Structure, JointTrajectory, BodyPoses]:
    """Maximum-likelihood refinement of joints, joint values and keypoint positions.

    Returns the structure with refined axes and pivots, the joint trajectory (NaN where a
    joint's subtree shows no point, and where a frame's points leave its values undecided: see
    ``_Model._seed_gaps``), and poses whose reference shapes hold the refined points.
    ``settings.values``: the iterations allowed, the points carried, the undecided frames' rule.
    Each observation is weighed by the noise model's noise at its depth (maximum likelihood under
    noise that grows with depth), by one sigma where the noise does not grow with depth.
    """
    if not structure.joints:
        return structure, JointTrajectory(values0.copy(), values0.copy(), times, False, np.nan), poses
    model = _Model(structure, clustering, poses, positions, visible, values0, settings, sigma_m)
    sigma = max(model.sigma_m, settings.rigidity.sigma_floor_m)
    weights = sigma if model.obs_sigma is None else model.obs_sigma
    fit = _solve(model, model.x0, weights, settings)
    for _ in range(settings.values.robust_rounds):
        # the same again, from there, without the observations far off the fitted motion
        keep = ~_off_observations(model, fit.x, sigma, settings)
        if np.array_equal(keep, model.weight > 0):
            break
        model.weight = keep.astype(float)
        fit = _solve(model, fit.x, weights, settings)
    axes, pivots, thetas, _ = model.unpack(fit.x)
    values = np.full_like(values0, np.nan)
    for j, f in enumerate(model.theta_frames):
        values[f, j] = thetas[j][f]
        values[model.ref, j] = 0.0
        # a frame whose every observation of the joint's subtree was set aside decides nothing
        kept = np.zeros(model.n_frames, bool)
        kept[model.obs_k[model.in_subtree[j] & (model.weight > 0)]] = True
        kept[model.ref] = True
        values[~kept, j] = np.nan
    for k, js in model.ambiguous.items():
        values[k, js] = np.nan
    lone = np.stack(
        [
            visible[np.isin(clustering.labels, [n - 1 for n in model.subtree[jt.child]])].sum(axis=0) == 1
            for jt in model.joints
        ],
        axis=1,
    )
    lone[model.ref] = False
    values[lone] = np.nan
    joints = tuple(
        replace(jt, axis=axes[j], pivot=(pivots[j] if pivots[j] is not None else np.full(3, np.nan)))
        for j, jt in enumerate(structure.joints)
    )
    # every moving point's reference position under the refined motion (closed form: the mean of
    # its back-transformed observations; the same as the fit for the points that were in it)
    motion = model.node_motion(fit.x)
    off = model.weight == 0
    if off.any():
        visible = visible.copy()
        visible[model.pt_index[model.obs_p[off]], model.obs_k[off]] = False
    reference = [r.copy() for r in poses.reference]
    for node in model.order:
        b = node - 1
        idx = np.flatnonzero(clustering.labels == b)
        M = motion[node]
        V = visible[idx]
        back = np.einsum("tji,ntj->nti", M[:, :3, :3], np.where(V[..., None], positions[idx], 0.0) - M[None, :, :3, 3])
        cnt = V.sum(axis=1)
        reference[b] = np.where(
            cnt[:, None] > 0, (back * V[..., None]).sum(axis=1) / np.maximum(cnt, 1)[:, None], np.nan
        )
    # per point, in 3D, over every observation, also those set aside: trees are compared on it,
    # and one that sheds what it cannot explain must not gain by it
    rms = float(np.sqrt(np.mean(((model.predict(fit.x)[0] - model.obs) ** 2).sum(axis=1))))
    traj = JointTrajectory(values, values0.copy(), times, bool(fit.success), rms)
    notes = structure.notes
    if model.ambiguous:
        names = sorted({j for js in model.ambiguous.values() for j in js})
        notes = notes + (
            f"{len(model.ambiguous)} frames where a parent body shows no pose: their values of joint(s) "
            f"{', '.join(str(j) for j in names)} are not reported (joints in series on fewer than "
            f"{settings.poses.min_points} points, or values {math.degrees(settings.values.ambiguous_rad):.0f} deg "
            "apart or more explaining the points seen there within the noise)",
        )
    if lone.any():
        notes = notes + (
            f"{int(lone.any(axis=1).sum())} frames where a joint's bodies show a single keypoint: its values there "
            f"(joint(s) {', '.join(str(j) for j in np.flatnonzero(lone.any(axis=0)))}) are not reported (nothing "
            "checks one point: a track that slides along its link moves the value with no residual to show it)",
        )
    return replace(structure, joints=joints, notes=notes), traj, replace(poses, reference=reference)
