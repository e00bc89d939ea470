"""The servo session: an identified model, a simulated mechanism, a goal; a servo run (paper Fig. 7).

:func:`run_servo` is the whole policy between a command line (or a pipeline, or a benchmark)
and the closed loop of :func:`obik_vision.control.servo.servo`:

- the eyes: ``"keypoints"``, the scene's own keypoints with Gaussian noise (a model identified
  from them); ``"image"``, the rendered image, in which the model's keypoints are found by
  descriptor and followed by KLT; ``"attached"``, points fixed on the simulator's bodies where
  the model's image keypoints lay at its reference frame, with Gaussian noise (the paper's
  experiment for a model identified from image tracks);
- the observer's keypoint noise (:func:`observer_sigma_m`);
- the goal in the estimated joint space: the mechanism shown in a simulator pose, or one
  colour+depth image of it in the goal pose (image eyes see a goal pose as an image too);
- the start: where the camera does not find a body there, the probe refuses before any motion;
- the actuator mapping: probed (each actuator pushed alone, through the same eyes), or given
  (a mapping stored with the model);
- the control loop, and its result.

It reads and writes no file and logs nothing to a viewer: ``on_step`` is called with each
frame's :class:`ServoStep` (what a viewer or a progress bar shows).
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

import numpy as np

from obik_vision.camera import RGBDFrame
from obik_vision.checks import check_array
from obik_vision.control.mapping import ActuatorMapping, gains_from_probe
from obik_vision.control.pid import PID
from obik_vision.control.plant import MujocoPlant, Occlusion, Plant
from obik_vision.control.safety import Safety, SafetySettings
from obik_vision.control.servo import (
    AttachedEyes,
    GroundTruthEyes,
    ImageEyes,
    ServoResult,
    goal_from_points,
    goal_from_pose,
    probe,
    servo,
    unobserved_at_start,
)
from obik_vision.errors import InputError
from obik_vision.mechanism import Mechanism
from obik_vision.observe.observer import Observation, Observer
from obik_vision.sim.scene import Scene
from obik_vision.sim.simulator import Simulator

log = logging.getLogger(__name__)

Eyes = Literal["keypoints", "image", "attached"]
EYES: tuple[str, ...] = ("keypoints", "image", "attached")
# Keypoints found again in an image scatter by about a millimetre at arm's length: far more
# than a model's own tracks (followed frame to frame) can show, so the observer expects that.
IMAGE_EYES_SIGMA_M = 1e-3
# Each actuator is probed with this fraction of its largest command: enough to move a joint
# clearly through the observer's noise, little enough to stay near the start.
PROBE_FRACTION = 0.1
# Keypoints eyes without a goal image need no camera of the model's size: a small one suffices.
KEYPOINTS_IMAGE_SIZE = (320, 240)


@dataclass(frozen=True)
class ServoSettings:
    """How a servo session runs.

    Attributes
    ----------
    kp, ki, kd : (J,) float, PID gains per estimated joint (N m per rad, N per m)
    limit : (J,) float, |torque| bound per joint (inf: none beyond the actuators')
    eyes : "keypoints", "image" or "attached" (see the module's description)
    noise_m : float, Gaussian noise per axis on the keypoints of keypoints and attached eyes, metres
    observer_sigma_m : float, optional, the observer's keypoint noise, metres (default:
        :func:`observer_sigma_m`'s rule)
    seconds : float, length of the servo run
    seed : int, the observer's RANSAC draws (``seed``) and the keypoint noise (``seed + 1``)
    occlusions : simulator bodies hidden from the camera for a while
    reference_q : (J_sim,) float, optional, attached eyes only: the simulator's joint values at
        the model's reference frame (where its keypoints lay on the bodies)
    safety : SafetySettings, the limits every command passes (:mod:`obik_vision.control.safety`)
    bandwidth_hz : float, optional, PID gains from the probe for a critically damped loop of this
        bandwidth, every actuator countering the others' coupling
        (:func:`~obik_vision.control.mapping.gains_from_probe`, from the probe's full response)
        instead of ``kp``, ``ki`` and ``kd``; torque and force actuators
    """

    kp: np.ndarray
    ki: np.ndarray
    kd: np.ndarray
    limit: np.ndarray
    eyes: Eyes = "keypoints"
    noise_m: float = 0.0
    observer_sigma_m: float | None = None
    seconds: float = 15.0
    seed: int = 0
    occlusions: tuple[Occlusion, ...] = ()
    reference_q: np.ndarray | None = None
    safety: SafetySettings = SafetySettings()
    bandwidth_hz: float | None = None


@dataclass(frozen=True)
class ServoStep:
    """One frame of the servo run, as ``on_step`` sees it.

    Attributes
    ----------
    index : int, frame of the servo run (0 first)
    n_frames : int, frames in the run
    time_s : float, ``index`` over the camera rate: seconds since the run started
    observation : Observation, what the observer made of the frame
    goal : (J,) float, the goal in the estimated joint space
    commands : (A,) float, the actuator inputs applied for the frame
    joint_names : (J,) str
    """

    index: int
    n_frames: int
    time_s: float
    observation: Observation
    goal: np.ndarray
    commands: np.ndarray
    joint_names: tuple[str, ...]


@dataclass(frozen=True)
class ServoRun:
    """A servo session's result.

    Attributes
    ----------
    servo : ServoResult, the control loop's record (times, true and estimated joints, commands,
        the goal in the estimated joint space, the actuator mapping)
    start_sim : (J_sim,) float, the simulator's start joint values (rad, m)
    goal_sim : (J_sim,) float, the simulator's goal joint values; NaN when the goal was an image
    probed : bool, the mapping came from probing (False: it was given)
    observer_sigma_m : float, the observer's keypoint noise, metres
    goal_keypoints_found : (B,) int, optional, per model body the keypoints found in the goal
        image (None: the goal was a pose shown to keypoints or attached eyes)
    fps : float, camera rate
    joint_names : (J,) str
    """

    servo: ServoResult
    start_sim: np.ndarray
    goal_sim: np.ndarray
    probed: bool
    observer_sigma_m: float
    goal_keypoints_found: np.ndarray | None
    fps: float
    joint_names: tuple[str, ...]

    @property
    def mapping(self) -> ActuatorMapping:
        return self.servo.mapping


def check_eyes(model: Mechanism, scene: Scene, eyes: Eyes) -> None:
    """Refuse eyes that cannot see ``model`` on ``scene``: keypoints eyes show the scene's own
    keypoints, so the model must have been identified from them (the same number, in order).

    Raises
    ------
    InputError
        Naming the counts and what to do.
    """
    if eyes not in EYES:
        raise InputError(f"eyes: expected one of {', '.join(EYES)}, got {eyes!r}")
    n = model.n_keypoints
    if eyes == "keypoints" and n != len(scene.keypoint_names):
        raise InputError(
            f"the model has {n} keypoints, scene {scene.name} {len(scene.keypoint_names)}: "
            "identify this scene's recording first (or servo with --eyes image)"
        )


def observer_sigma_m(eyes: Eyes, noise_m: float, model_sigma_m: float, override_m: float | None = None) -> float:
    """The observer's keypoint noise (RANSAC's tolerance, the filter's measurement noise), metres.

    Keypoints and attached eyes: the larger of the noise on the keypoints and the model's own
    (the observer cannot expect points tighter than those the model was identified from);
    image eyes: :data:`IMAGE_EYES_SIGMA_M`. ``override_m`` replaces the rule.
    """
    if override_m is not None:
        return override_m
    if eyes == "image":
        return IMAGE_EYES_SIGMA_M
    return max(noise_m, model_sigma_m)


def run_servo(
    model: Mechanism,
    scene: Scene,
    *,
    start: np.ndarray,
    settings: ServoSettings,
    goal_q: np.ndarray | None = None,
    goal_image: RGBDFrame | None = None,
    goal_name: str = "the goal image",
    actuation: ActuatorMapping | None = None,
    on_step: Callable[[ServoStep], None] | None = None,
) -> ServoRun:
    """Servo the simulated ``scene`` from ``start`` to a goal with the identified ``model``.

    Parameters
    ----------
    model : the identified mechanism (``model.json`` as read by ``io.model.read_model``)
    scene : Scene, the simulated mechanism
    start : (J_sim,) float, the simulator's start joint values (rad, m)
    settings : ServoSettings
    goal_q : (J_sim,) float, the goal as simulator joint values: the mechanism is shown in that
        pose and the observer turns what it sees into the goal (give this or ``goal_image``)
    goal_image : RGBDFrame, the goal as one colour+depth image of the mechanism, of the model's
        camera size, in which the model's keypoints are located by descriptor and kinematics
    goal_name : how messages name ``goal_image`` (e.g. the option and file it came from)
    actuation : ActuatorMapping, optional, a mapping stored with the model: no probing
    on_step : called with every frame's :class:`ServoStep`

    Raises
    ------
    InputError
        Before any motion: vectors of the wrong length, keypoints eyes with a model of another
        mechanism's keypoints, attached eyes without ``reference_q``, a goal in which a body
        cannot be found, a start from which the probe cannot map the actuators.
    """
    s = settings
    n_sim, n_j = len(scene.joints), len(model.joints)
    check_eyes(model, scene, s.eyes)
    if (goal_q is None) == (goal_image is None):
        raise InputError("the goal: give either simulator joint values (goal_q) or an image (goal_image)")
    if s.eyes == "attached" and s.reference_q is None:
        raise InputError("attached eyes need the simulator's joint values at the model's reference frame")
    if s.observer_sigma_m is not None and not (s.observer_sigma_m > 0 and np.isfinite(s.observer_sigma_m)):
        raise InputError(f"the observer's keypoint noise must be a positive number, got {s.observer_sigma_m} m")
    if s.bandwidth_hz is not None and not (s.bandwidth_hz > 0 and np.isfinite(s.bandwidth_hz)):
        raise InputError(f"the loop's bandwidth must be a positive number, got {s.bandwidth_hz} Hz")
    start = check_array("start", start, (n_sim,), float)
    if goal_q is not None:
        goal_q = check_array("goal", goal_q, (n_sim,), float)
    for k in ("kp", "ki", "kd", "limit"):  # before anything renders
        check_array(k, getattr(s, k), (n_j,), float)
    sigma = s.noise_m
    observer_sigma = observer_sigma_m(s.eyes, sigma, model.noise.sigma_m, s.observer_sigma_m)

    image_sized = s.eyes in ("image", "attached") or goal_image is not None
    sim = Simulator(scene, *((model.camera.width, model.camera.height) if image_sized else KEYPOINTS_IMAGE_SIZE))
    plant = MujocoPlant(sim)
    try:
        if s.eyes == "image":
            from obik_vision.observe.following import ModelKeypoints

            eyes = ImageEyes(ModelKeypoints(model, sim.intrinsics))
        elif s.eyes == "attached":
            eyes = AttachedEyes.from_model(
                model, sim, s.reference_q, sigma_m=sigma, rng=np.random.default_rng(s.seed + 1)
            )
        else:
            eyes = GroundTruthEyes(sigma, np.random.default_rng(s.seed + 1))

        found = None
        if goal_image is None and s.eyes == "image":  # image eyes see a goal pose as an image too
            plant.reset(goal_q)
            goal_image, goal_name = plant.frame(), f"goal {np.round(goal_q, 4).tolist()}"
        if goal_image is not None:
            goal, found = goal_from_image(model, goal_image, goal_name)
        else:  # keypoints and attached eyes see the goal pose without noise
            goal = goal_from_pose(plant, Observer(model), goal_q, eyes)
        goal_sim = goal_q if goal_q is not None else np.full(n_sim, np.nan)  # an image's pose is unknown

        plant.reset(start)
        result = servo_plant(
            model, plant, goal, s, eyes=eyes, observer_sigma_m=observer_sigma, actuation=actuation, on_step=on_step
        )
        return ServoRun(
            servo=result,
            start_sim=start,
            goal_sim=goal_sim,
            probed=actuation is None,
            observer_sigma_m=observer_sigma,
            goal_keypoints_found=found,
            fps=sim.fps,
            joint_names=tuple(model.joint_names),
        )
    finally:
        sim.close()


def servo_plant(
    model: Mechanism,
    plant: Plant,
    goal: np.ndarray,
    settings: ServoSettings,
    *,
    eyes=None,
    observer_sigma_m: float = IMAGE_EYES_SIGMA_M,
    actuation: ActuatorMapping | None = None,
    on_step: Callable[[ServoStep], None] | None = None,
) -> ServoResult:
    """Servo any ``plant`` (a real robot's included) to ``goal`` with the identified ``model``.

    Probes the actuators through the plant (unless ``actuation`` maps them), then runs the loop
    for ``settings.seconds`` with the safety layer of ``settings.safety``. The commands are zeroed
    whenever the loop ends, a stop or an interrupt included.

    Parameters
    ----------
    model : the identified mechanism
    plant : Plant, where it stands now is the start
    goal : (J,) float, the goal in the estimated joint space (:func:`goal_from_image`)
    settings : ServoSettings (``eyes``, ``noise_m`` and ``reference_q`` are the caller's: see
        ``eyes``; ``occlusions`` need a simulated plant)
    eyes : how the plant's camera is seen; default the image, through the model's front end
    observer_sigma_m : the observer's keypoint noise, metres
    actuation : ActuatorMapping, optional, a stored mapping: no probing
    on_step : called with every frame's :class:`ServoStep`
    """
    s = settings
    gains = [check_array(k, getattr(s, k), (len(model.joints),), float) for k in ("kp", "ki", "kd", "limit")]
    goal = check_array("goal", goal, (len(model.joints),), float)
    # refused before anything moves
    if s.bandwidth_hz is not None and actuation is not None:
        raise InputError("gains from the probe (bandwidth_hz) need a probe: not with a stored actuator mapping")
    if s.occlusions and not isinstance(plant, MujocoPlant):
        raise InputError("occlusions are a simulated plant's (MujocoPlant)")
    if eyes is None:
        from obik_vision.observe.following import ModelKeypoints

        eyes = ImageEyes(ModelKeypoints(model, plant.frame().intrinsics))
    eyes.restart()
    # the probe's observer expects the eyes' noise too (the model's own, from its tracks, can
    # be far tighter than keypoints found again in an image: then no probe moves a joint clearly)
    if actuation is None:
        push = np.where(np.isfinite(plant.command_limits), np.abs(plant.command_limits), 0.0).max(axis=1)
        if not (push > 0).all():
            raise InputError("probing needs finite command limits on every actuator: give the plant's limits")
        mapping = probe(plant, Observer(model, sigma_m=observer_sigma_m), push * PROBE_FRACTION, eyes)
    else:
        mapping = actuation
        log.info("actuator mapping stored with the model (no probing): %s", mapping.actuator_of_joint.tolist())
        unseen = unobserved_at_start(plant, Observer(model, sigma_m=observer_sigma_m), eyes)
        if unseen is not None:
            log.warning("%s: they are held until it does (the probe would refuse this start)", unseen)
    for j in np.flatnonzero(~mapping.decided):
        log.warning("joint %s: no actuator clearly drives it (clarity %.2f): not servoed", j, mapping.clarity[j])
    if s.bandwidth_hz is not None:
        gains[0], gains[1], gains[2], mapping = gains_from_probe(mapping, s.bandwidth_hz)
        log.info(
            "PID gains from the probe at %g Hz: kp %s, ki %s, kd %s (joint accelerations), inputs per acceleration %s",
            s.bandwidth_hz,
            _g(gains[0]),
            _g(gains[1]),
            _g(gains[2]),
            np.round(mapping.input_matrix, 4).tolist(),
        )

    if isinstance(plant, MujocoPlant):
        plant.reset(plant.start_q)  # a simulator runs from where the probe started, at rest
    eyes.restart()
    if s.occlusions:
        plant.occlude(s.occlusions)
    observer = Observer(model, np.random.default_rng(s.seed), sigma_m=observer_sigma_m)
    frames = int(round(s.seconds / plant.period_s))
    safety = Safety(model, plant.command_limits, plant.period_s, observer_sigma_m, s.safety)

    def step(k: int, obs: Observation, u: np.ndarray) -> None:
        on_step(ServoStep(k, frames, k * plant.period_s, obs, goal, u, tuple(model.joint_names)))

    log.info("servoing: %d frames (%.1f s) with the safety layer on", frames, frames * plant.period_s)

    return servo(
        plant, observer, PID(*gains), mapping, goal, frames, eyes, safety, on_step=None if on_step is None else step
    )


def goal_from_image(model: Mechanism, image: RGBDFrame, what: str = "the goal image") -> tuple[np.ndarray, np.ndarray]:
    """(J,) the goal in the estimated joint space from one colour+depth ``image`` of the
    mechanism in the goal pose, of the model's camera size (its keypoints located by descriptor
    and the kinematics), and the keypoints found per model body.

    Raises
    ------
    InputError
        When a body cannot be found in the image (``what`` names it in the message).
    """
    from obik_vision.observe.following import ModelKeypoints

    front = ModelKeypoints(model, image.intrinsics)
    points = front.find(image)
    goal = goal_from_points(Observer(model, sigma_m=front.found_sigma_m(points)), points, what)
    found = front.last_located.keypoints_found
    log.info("goal from %s: %s (keypoints found per body %s)", what, np.round(goal, 4).tolist(), found.tolist())
    return goal, found


def _g(values: np.ndarray) -> str:
    return ", ".join(f"{v:.3g}" for v in values)
