"""The closed loop in MuJoCo: render the keypoints, observe, control, actuate, step.

The simulator stands in for the camera and the mechanism: each frame, the keypoints it shows go
to the observer, through one of two pairs of eyes: :class:`GroundTruthEyes`, the visible
keypoints with optional Gaussian noise on their 3D positions (the paper's experiment), or
:class:`ImageEyes`, the rendered colour and depth image, in which the model's keypoints are
found by descriptor and followed by KLT (``observe.following``), as with a real camera. The
controller's joint torques go to the actuators through the probed mapping. Ground truth is
recorded beside, for evaluation only.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from obik_vision.control.mapping import ActuatorMapping, mapping_from_response
from obik_vision.control.pid import PID
from obik_vision.errors import InputError
from obik_vision.mechanism import Mechanism
from obik_vision.observe.observer import Observation, Observer
from obik_vision.sim.simulator import Simulator


@dataclass(frozen=True)
class Occlusion:
    """A simulator body hidden from the camera (all its keypoints dropped) for a while.

    Attributes
    ----------
    body : int, simulator body index (``Scene.body_names``)
    start_s : float, from the start of the servo run
    seconds : float
    """

    body: int
    start_s: float
    seconds: float

    def active(self, t_s: float) -> bool:
        return self.start_s <= t_s < self.start_s + self.seconds


@dataclass(frozen=True)
class ServoResult:
    """Attributes
    ----------
    times : (T,) s
    true_joints : (T, J_sim) simulator joint values
    estimated : (T, J) observer joint values (NaN where unseen)
    observed : (T, J) bool, the observer saw the joint
    goal : (J,) goal in the estimated joint space
    commands : (T, A) actuator inputs
    joint_commands : (T, J) the controller's output per estimated joint (0 where unseen)
    integral : (T, J) the controller's integrator after each frame
    mapping : ActuatorMapping
    """

    times: np.ndarray
    true_joints: np.ndarray
    estimated: np.ndarray
    observed: np.ndarray
    goal: np.ndarray
    commands: np.ndarray
    joint_commands: np.ndarray
    integral: np.ndarray
    mapping: ActuatorMapping


class GroundTruthEyes:
    """The simulator's own keypoints (a model identified from them), with noise sigma per axis."""

    def __init__(self, sigma_m: float = 0.0, rng: np.random.Generator | None = None) -> None:
        self.sigma_m = sigma_m
        self.rng = rng or np.random.default_rng(0)

    def see(self, sim: Simulator, hidden_bodies: tuple[int, ...] = ()) -> np.ndarray:
        return keypoints_seen(sim, self.sigma_m, self.rng, hidden_bodies)

    def goal(self, sim: Simulator) -> np.ndarray:
        return keypoints_seen(sim, 0.0, np.random.default_rng(0))

    def restart(self) -> None:
        pass


class ImageEyes:
    """The rendered colour and depth image, through the model's image front end.

    A hidden body's pixels are painted out of the depth and colour (its keypoints cannot be
    found), the way a hand in front of it would hide it.
    """

    def __init__(self, front) -> None:
        self.front = front  # observe.following.ModelKeypoints
        self._k = 0

    def _frame(self, sim: Simulator, hidden_bodies: tuple[int, ...]):
        from obik_vision.camera import RGBDFrame

        rgb, depth, seg = sim.render(segmentation=bool(hidden_bodies))
        if hidden_bodies:
            mask = np.isin(seg, hidden_bodies)
            rgb = rgb.copy()
            rgb[mask] = 0
            depth = np.where(mask, np.nan, depth).astype(np.float32)
        self._k += 1
        return RGBDFrame(self._k, sim.time_s, rgb, depth, sim.intrinsics)

    def see(self, sim: Simulator, hidden_bodies: tuple[int, ...] = ()) -> np.ndarray:
        return self.front.step(self._frame(sim, hidden_bodies))

    def goal(self, sim: Simulator) -> np.ndarray:
        return self.front.find(self._frame(sim, ()))

    def restart(self) -> None:
        """A jump in time (the simulator reset): the tracks are no longer where they were."""
        self.front.reset()


class AttachedEyes:
    """Points fixed on the simulator's bodies (the true positions of a model's image keypoints),
    seen where visible, with Gaussian noise sigma per axis: the paper's experiment for a model
    identified from image tracks (its keypoints are points on the bodies, not the scene's sites).

    Parameters
    ----------
    body : (N,) int, simulator body of each point (-1: none, never seen)
    local : (N, 3) float, each point in its body's frame, metres
    """

    def __init__(self, body: np.ndarray, local: np.ndarray, sigma_m: float = 0.0, rng=None) -> None:
        self.body, self.local = np.asarray(body, int), np.asarray(local, float)
        self.sigma_m = sigma_m
        self.rng = rng or np.random.default_rng(0)

    @classmethod
    def from_model(cls, mechanism: Mechanism, sim: Simulator, reference_q: np.ndarray, **kwargs) -> AttachedEyes:
        """Each model keypoint attached to the body it lay on at the model's reference frame
        (simulator joint values ``reference_q``): the body the segmentation shows at its pixel."""
        sim.reset(reference_q)
        _, depth, seg = sim.render(segmentation=True)
        T = sim.truth(depth).T_cam_from_body
        ref = np.array(mechanism.kinematics().keypoint_ref)
        ok = np.isfinite(ref).all(axis=1)
        uv = np.rint(sim.intrinsics.project(np.where(ok[:, None], ref, 1.0))).astype(int)
        h, w = seg.shape
        ok &= (uv[:, 0] >= 0) & (uv[:, 0] < w) & (uv[:, 1] >= 0) & (uv[:, 1] < h)
        body = np.full(len(ref), -1)
        body[ok] = seg[uv[ok, 1], uv[ok, 0]]
        local = np.full_like(ref, np.nan)
        for i in np.flatnonzero(body >= 0):
            Tb = T[body[i]]
            local[i] = Tb[:3, :3].T @ (ref[i] - Tb[:3, 3])
        return cls(body, local, **kwargs)

    def see(self, sim: Simulator, hidden_bodies: tuple[int, ...] = ()) -> np.ndarray:
        depth = sim.render_depth()
        T = sim.truth(depth).T_cam_from_body[np.clip(self.body, 0, None)]
        p = np.einsum("nij,nj->ni", T[:, :3, :3], self.local) + T[:, :3, 3]
        seen = (self.body >= 0) & ~np.isin(self.body, hidden_bodies) & np.isfinite(p).all(axis=1)
        seen[seen] = sim.visible(p[seen], depth)
        p = np.where(seen[:, None], p, np.nan)
        return p + self.rng.normal(0.0, self.sigma_m, p.shape) if self.sigma_m > 0 else p

    def goal(self, sim: Simulator) -> np.ndarray:
        """The points seen now without noise (the goal pose shown to the camera)."""
        return AttachedEyes(self.body, self.local).see(sim)

    def restart(self) -> None:
        pass


def keypoints_seen(
    sim: Simulator, sigma_m: float, rng: np.random.Generator, hidden_bodies: tuple[int, ...] = ()
) -> np.ndarray:
    """(N, 3) the keypoints the camera sees now (NaN where hidden), with noise sigma per axis;
    the keypoints of ``hidden_bodies`` (simulator body indices) are not seen at all."""
    truth = sim.truth(sim.render_depth())
    seen = truth.keypoints_visible & ~np.isin(sim.scene.keypoint_body, hidden_bodies)
    p = np.where(seen[:, None], truth.keypoints_cam, np.nan)
    return p + rng.normal(0.0, sigma_m, p.shape) if sigma_m > 0 else p


def goal_from_pose(sim: Simulator, observer: Observer, goal_q: np.ndarray, eyes=None) -> np.ndarray:
    """(J,) the goal in the estimated joint space: the mechanism shown at simulator joint values
    ``goal_q`` (J_sim,), observed without noise (``eyes``: ground-truth keypoints by default,
    :class:`AttachedEyes`, or :class:`ImageEyes` for a goal image rendered there); the
    simulator is left in that pose.

    Raises
    ------
    InputError
        When a body in the goal pose cannot be found (too few of its keypoints seen): the goal
        of its joints is unknown, and the servo must not start.
    """
    eyes = eyes or GroundTruthEyes()
    sim.reset(goal_q)
    eyes.restart()
    return goal_from_points(observer, eyes.goal(sim), f"goal {np.round(goal_q, 4).tolist()}")


def goal_from_points(observer: Observer, points: np.ndarray, what: str = "the goal") -> np.ndarray:
    """(J,) the joint values the observer makes of the goal's keypoints ``points`` (N, 3).

    Raises
    ------
    InputError
        Naming the bodies that cannot be found (``what``: how the goal was given) and the
        joints left with no goal.
    """
    obs = observer.observe(points, 0.0)
    if obs.observed.all():
        return obs.joint_values
    bodies, joints = not_found(observer, obs)
    raise InputError(f"{what}: the camera cannot find {bodies} in that pose, so joints {joints} have no goal")


def not_found(observer: Observer, obs: Observation) -> tuple[str, str]:
    """The bodies ``obs`` has no pose of (with the keypoints of each it could use), and the joints
    it did not observe, for a message."""
    lost = sorted(
        {b for j, jt in enumerate(observer.joints) if not obs.observed[j] for b in (jt.parent_body, jt.child_body)}
        - {None}
    )
    lost = [b for b in lost if not np.isfinite(obs.T_cam_from_ref[b]).all()]
    bodies = ", ".join(
        f"body{b} ({obs.body_points[b]} of its {len(observer.bodies[b][0])} keypoints usable)" for b in lost
    )
    joints = ", ".join(observer.names[j] for j in np.flatnonzero(~obs.observed))
    return bodies, joints


def unobserved_at_start(sim: Simulator, observer: Observer, eyes=None) -> str | None:
    """What the camera does not find in the simulator's pose now, as :func:`probe` would refuse
    it (None: every joint is observed); for a start that skips the probe (a stored mapping),
    whose joints not observed are held. Looks once: reset the eyes before servoing."""
    obs = observer.observe((eyes or GroundTruthEyes()).see(sim), sim.time_s)
    if obs.observed.all():
        return None
    bodies, joints = not_found(observer, obs)
    return (
        f"start {np.round(sim.joint_values(), 4).tolist()}: the camera cannot find {bodies} in that pose, "
        f"so joints {joints} are not observed"
    )


def probe(sim: Simulator, observer: Observer, amplitude: np.ndarray, frames: int = 6, eyes=None) -> ActuatorMapping:
    """Push each actuator alone for ``frames`` frames and pull back as long; map from the motion.

    Raises
    ------
    InputError
        Before anything moves, when a joint is not observed at the start (a body the camera
        cannot find there). The links are dynamically coupled: a joint's motion under each
        actuator alone does not tell its own actuator from another's reaction (a joint's own
        motor can move it less than a neighbour's reaction does), so with a joint unseen no
        joint can be mapped, and the servo would not move. Probing from another pose, or a
        model identified from a recording that shows this pose, can.
    """
    eyes = eyes or GroundTruthEyes()
    n_act = sim.model.nu
    response = np.zeros((n_act, len(observer.joints)))
    for a in range(n_act):
        first = observer.observe(eyes.see(sim), sim.time_s)
        if a == 0 and not first.observed.all():
            bodies, joints = not_found(observer, first)
            raise InputError(
                f"start {np.round(sim.joint_values(), 4).tolist()}: the camera cannot find {bodies} in that pose, "
                f"so joints {joints} are not observed and the actuators cannot be probed (a joint's motion alone "
                "does not tell its actuator from the others' reaction): start from a pose where every body is "
                "found, or identify from a recording that shows the mechanism in this pose"
            )
        q0 = first.joint_values
        for sign in (1.0, -1.0):
            u = np.zeros(n_act)
            u[a] = sign * amplitude[a]
            for _ in range(frames):
                sim.step_frame(u)
                eyes.see(sim)  # image eyes follow the motion frame by frame
            if sign > 0:
                q1 = observer.observe(eyes.see(sim), sim.time_s).joint_values
        for _ in range(frames):  # let it settle
            sim.step_frame(np.zeros(n_act))
            eyes.see(sim)
        response[a] = (q1 - q0) / amplitude[a]
    return mapping_from_response(response)


def servo(
    sim: Simulator,
    observer: Observer,
    controller: PID,
    mapping: ActuatorMapping,
    goal: np.ndarray,
    n_frames: int,
    sigma_m: float,
    rng: np.random.Generator,
    on_step: Callable[[int, Observation, np.ndarray], None] | None = None,
    occlusions: tuple[Occlusion, ...] = (),
    eyes=None,
) -> ServoResult:
    """Drive the estimated joints to ``goal`` for ``n_frames`` camera frames.

    ``occlusions`` hide bodies from the camera for a while: their joints come back missing from
    the observer, and the controller gives them no command and holds their integrators.
    ``eyes`` (default: the simulator's keypoints with noise ``sigma_m``) is how the camera sees.
    """
    eyes = eyes or GroundTruthEyes(sigma_m, rng)
    dt = 1.0 / sim.fps
    t0 = sim.time_s
    revolute = np.array([j.type == "revolute" for j in observer.joints])
    rows: dict[str, list] = {k: [] for k in ("times", "true", "est", "cmd", "torque", "integral")}
    for k in range(n_frames):
        hidden = tuple(o.body for o in occlusions if o.active(sim.time_s - t0))
        obs = observer.observe(eyes.see(sim, hidden), sim.time_s)
        error = np.where(mapping.decided, goal - obs.joint_values, np.nan)
        # revolute joints: the goal the shortest way round (the estimated angles count turns)
        error = np.where(revolute, (error + np.pi) % (2 * np.pi) - np.pi, error)
        torque = controller.command(error, obs.joint_velocities, dt)
        u = mapping.inputs(torque, sim.model.nu)
        for key, value in zip(
            rows, (sim.time_s, sim.joint_values(), obs.joint_values, u, torque, controller.integral.copy())
        ):
            rows[key].append(value)
        if on_step is not None:
            on_step(k, obs, u)
        sim.step_frame(u)
    est = np.array(rows["est"])
    return ServoResult(
        np.array(rows["times"]),
        np.array(rows["true"]),
        est,
        np.isfinite(est),
        np.asarray(goal),
        np.array(rows["cmd"]),
        np.array(rows["torque"]),
        np.array(rows["integral"]),
        mapping,
    )
