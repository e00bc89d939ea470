"""The closed loop on a plant: see the keypoints, observe, control, check, command.

The plant (:class:`obik_vision.control.plant.Plant`) stands in for the camera and the
mechanism: each frame, the keypoints it shows go to the observer through a pair of eyes:
:class:`ImageEyes`, the camera's colour and depth image, in which the model's keypoints are
found by descriptor and followed by KLT (``observe.following``): the eyes of a real plant; or,
in simulation only, :class:`GroundTruthEyes`, the visible keypoints with optional Gaussian noise
on their 3D positions (the paper's experiment), and :class:`AttachedEyes`. The controller's joint
commands go to the actuators through the probed mapping and the safety layer
(:mod:`obik_vision.control.safety`). The plant's ground truth, where it has one, is recorded
beside, for evaluation only.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np

from obik_vision.control.mapping import ActuatorMapping, mapping_from_response
from obik_vision.control.pid import PID
from obik_vision.control.plant import MujocoPlant, Plant, simulated
from obik_vision.control.safety import Safety
from obik_vision.errors import InputError, Terminated
from obik_vision.mechanism import Mechanism
from obik_vision.observe.observer import Observation, Observer
from obik_vision.sim.simulator import Simulator

log = logging.getLogger(__name__)

# The probe also reads the joints this many frames into each push: the motion from rest before
# a joint limit or the link's own damping bends it, for the gains (pd_gains_from_probe).
EARLY_FRAMES = 2


@dataclass(frozen=True)
class ServoResult:
    """Attributes
    ----------
    times : (T,) s
    true_joints : (T, J_sim) the plant's true joint values (NaN where it has none: a real plant)
    estimated : (T, J) observer joint values (NaN where unseen)
    observed : (T, J) bool, the observer saw the joint
    goal : (J,) goal in the estimated joint space
    commands : (T, A) actuator inputs sent (after the safety layer)
    joint_commands : (T, J) the controller's output per estimated joint (0 where unseen or held)
    integral : (T, J) the controller's integrator after each frame
    held : (T,) bool, the safety layer's watchdog held the mechanism (commands zero)
    mapping : ActuatorMapping
    stop : str or None, why the run ended before its frames ran out (a joint out of its
        identified range, an interrupt), else None
    interrupted_by : str or None, what interrupted it ("Ctrl-C", "SIGTERM", "SIGHUP"); None for
        a run that ran out or a safety stop
    """

    times: np.ndarray
    true_joints: np.ndarray
    estimated: np.ndarray
    observed: np.ndarray
    goal: np.ndarray
    commands: np.ndarray
    joint_commands: np.ndarray
    integral: np.ndarray
    held: np.ndarray
    mapping: ActuatorMapping
    stop: str | None = None
    interrupted_by: str | None = None


class GroundTruthEyes:
    """The simulator's own keypoints (a model identified from them), with noise sigma per axis."""

    def __init__(self, sigma_m: float = 0.0, rng: np.random.Generator | None = None) -> None:
        self.sigma_m = sigma_m
        self.rng = rng or np.random.default_rng(0)

    def see(self, plant: Plant) -> np.ndarray:
        sim = simulated(plant, "keypoints eyes")
        return keypoints_seen(sim.sim, self.sigma_m, self.rng, sim.hidden_bodies())

    def goal(self, plant: Plant) -> np.ndarray:
        return keypoints_seen(simulated(plant, "keypoints eyes").sim, 0.0, np.random.default_rng(0))

    def restart(self) -> None:
        pass


class ImageEyes:
    """The plant's colour and depth image, through the model's image front end: the eyes of
    any plant, a real one included."""

    def __init__(self, front) -> None:
        self.front = front  # observe.following.ModelKeypoints

    def see(self, plant: Plant) -> np.ndarray:
        return self.front.step(plant.frame())

    def goal(self, plant: Plant) -> np.ndarray:
        return self.front.find(plant.frame())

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

    def see(self, plant: Plant) -> np.ndarray:
        return self._points(simulated(plant, "attached eyes"), self.sigma_m)

    def goal(self, plant: Plant) -> np.ndarray:
        """The points seen now without noise (the goal pose shown to the camera)."""
        return self._points(simulated(plant, "attached eyes"), 0.0)

    def _points(self, plant: MujocoPlant, sigma_m: float) -> np.ndarray:
        sim = plant.sim
        depth = sim.render_depth()
        T = sim.truth(depth).T_cam_from_body[np.clip(self.body, 0, None)]
        p = np.einsum("nij,nj->ni", T[:, :3, :3], self.local) + T[:, :3, 3]
        seen = (self.body >= 0) & ~np.isin(self.body, plant.hidden_bodies()) & np.isfinite(p).all(axis=1)
        seen[seen] = sim.visible(p[seen], depth)
        p = np.where(seen[:, None], p, np.nan)
        return p + self.rng.normal(0.0, sigma_m, p.shape) if sigma_m > 0 else p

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


def goal_from_pose(plant: MujocoPlant, observer: Observer, goal_q: np.ndarray, eyes=None) -> np.ndarray:
    """(J,) the goal in the estimated joint space: the simulated mechanism shown at its joint
    values ``goal_q`` (J_sim,), observed without noise (``eyes``: ground-truth keypoints by
    default, :class:`AttachedEyes`, or :class:`ImageEyes` for a goal image rendered there); the
    plant is left in that pose.

    Raises
    ------
    InputError
        When a body in the goal pose cannot be found (too few of its keypoints seen): the goal
        of its joints is unknown, and the servo must not start.
    """
    eyes = eyes or GroundTruthEyes()
    plant.reset(goal_q)
    eyes.restart()
    return goal_from_points(observer, eyes.goal(plant), f"goal {np.round(goal_q, 4).tolist()}")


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


def _where(plant: Plant) -> str:
    """The plant's pose for a message: its true joint values where it knows them."""
    truth = plant.truth()
    return "the start" if truth is None else f"start {np.round(truth, 4).tolist()}"


def unobserved_at_start(plant: Plant, observer: Observer, eyes) -> str | None:
    """What the camera does not find in the plant's pose now, as :func:`probe` would refuse it
    (None: every joint is observed); for a start that skips the probe (a stored mapping), whose
    joints not observed are held. Looks once: reset the eyes before servoing."""
    obs = observer.observe(eyes.see(plant), plant.time_s)
    if obs.observed.all():
        return None
    bodies, joints = not_found(observer, obs)
    return f"{_where(plant)}: the camera cannot find {bodies} in that pose, so joints {joints} are not observed"


def probe(plant: Plant, observer: Observer, amplitude: np.ndarray, eyes, frames: int = 6) -> ActuatorMapping:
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
    n_act = len(plant.actuator_names)
    response = np.zeros((n_act, len(observer.joints)))
    early = np.zeros_like(response)
    first = observer.observe(eyes.see(plant), plant.time_s)
    if not first.observed.all():
        bodies, joints = not_found(observer, first)
        raise InputError(
            f"{_where(plant)}: the camera cannot find {bodies} in that pose, so joints {joints} are not "
            "observed and the actuators cannot be probed (a joint's motion alone does not tell its "
            "actuator from the others' reaction): start from a pose where every body is found, or "
            "identify from a recording that shows the mechanism in this pose"
        )
    try:
        for a in range(n_act):
            if a > 0:
                first = observer.observe(eyes.see(plant), plant.time_s)
            q0 = first.joint_values
            for sign in (1.0, -1.0):
                u = np.zeros(n_act)
                u[a] = sign * amplitude[a]
                for k in range(frames):
                    plant.send(u)
                    points = eyes.see(plant)  # image eyes follow the motion frame by frame
                    if sign > 0 and k + 1 == EARLY_FRAMES:
                        early[a] = (observer.observe(points, plant.time_s).joint_values - q0) / amplitude[a]
                if sign > 0:
                    q1 = observer.observe(eyes.see(plant), plant.time_s).joint_values
            for _ in range(frames):  # let it settle
                plant.send(np.zeros(n_act))
                eyes.see(plant)
            response[a] = (q1 - q0) / amplitude[a]
    except BaseException:
        plant.send(np.zeros(n_act))  # nothing keeps pushing after a failure or an interrupt
        raise
    mapping = mapping_from_response(response)
    return replace(mapping, early_response=early, early_s=EARLY_FRAMES * plant.period_s, push_s=frames * plant.period_s)


def servo(
    plant: Plant,
    observer: Observer,
    controller: PID,
    mapping: ActuatorMapping,
    goal: np.ndarray,
    n_frames: int,
    eyes,
    safety: Safety,
    on_step: Callable[[int, Observation, np.ndarray], None] | None = None,
) -> ServoResult:
    """Drive the estimated joints to ``goal`` for ``n_frames`` frames of the plant.

    Each frame: the eyes' keypoints to the observer, the controller's joint commands (none for
    a joint not observed: its integrator holds) to actuator inputs through ``mapping``, and
    those through ``safety`` (limits; the watchdog's hold; the range stop) to the plant. Ctrl-C
    or SIGTERM ends the run like a range stop: commands zeroed, the frames so far returned
    with ``stop`` saying why (the caller writes them, then exits as interrupted).
    """
    revolute = np.array([j.type == "revolute" for j in observer.joints])
    n_act = len(plant.actuator_names)
    rows: dict[str, list] = {k: [] for k in ("times", "true", "est", "cmd", "torque", "integral", "held")}
    n_sim = None
    stop = interrupted_by = None
    last_t = None
    try:
        for k in range(n_frames):
            obs = observer.observe(eyes.see(plant), plant.time_s)
            t = plant.time_s
            dt = plant.period_s if last_t is None else max(t - last_t, 1e-6)
            last_t = t
            error = np.where(mapping.decided, goal - obs.joint_values, np.nan)
            # revolute joints: the goal the shortest way round (the estimated angles count turns)
            error = np.where(revolute, (error + np.pi) % (2 * np.pi) - np.pi, error)
            verdict = safety.assess(obs, t)
            if verdict.clear:
                torque = controller.command(error, obs.joint_velocities, dt)
                u = safety.limit(mapping.inputs(torque, n_act))
            else:  # the controller does not run: its integrators hold
                torque, u = np.zeros(len(goal)), safety.zero()
            truth = plant.truth()
            n_sim = n_sim if truth is None else len(truth)
            values = (t, truth, obs.joint_values, u, torque, controller.integral.copy(), verdict.hold)
            for key, value in zip(rows, values):
                rows[key].append(value)
            if on_step is not None:
                on_step(k, obs, u)
            plant.send(u)
            if verdict.stop is not None:
                stop = verdict.stop
                log.error("safety stop at %.2f s: %s; commands zeroed", t, stop)
                break
    except (KeyboardInterrupt, Terminated) as exc:
        plant.send(np.zeros(n_act))
        interrupted_by = str(exc) if isinstance(exc, Terminated) else "Ctrl-C"
        stop = f"interrupted ({interrupted_by})"
        log.warning("%s: commands zeroed after %d frames", stop, len(rows["times"]))
    except BaseException:
        plant.send(np.zeros(n_act))  # nothing keeps pushing after a failure
        raise
    n = len(rows["times"])
    true = [np.full(n_sim or 0, np.nan) if v is None else v for v in rows["true"]]
    est = np.array(rows["est"]).reshape(n, len(goal))
    return ServoResult(
        np.array(rows["times"], float),
        np.array(true, float).reshape(n, n_sim or 0),
        est,
        np.isfinite(est),
        np.asarray(goal),
        np.array(rows["cmd"], float).reshape(n, n_act),
        np.array(rows["torque"], float).reshape(n, len(goal)),
        np.array(rows["integral"], float).reshape(n, len(goal)),
        np.array(rows["held"], bool),
        mapping,
        stop,
        interrupted_by,
    )
