"""The closed loop in MuJoCo: render the keypoints, observe, control, actuate, step.

The simulator stands in for the camera and the mechanism: each frame, the keypoints it shows
(the visible ones, with optional Gaussian noise on their 3D positions, the paper's experiment)
go to the observer; the controller's joint torques go to the actuators through the probed
mapping. Ground truth is recorded beside, for evaluation only.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from obik_vision.control.mapping import ActuatorMapping, mapping_from_response
from obik_vision.control.pid import PID
from obik_vision.observe.observer import Observation, Observer
from obik_vision.sim.simulator import Simulator


@dataclass(frozen=True)
class ServoResult:
    """Attributes
    ----------
    times : (T,) s
    true_joints : (T, J_sim) simulator joint values
    estimated : (T, J) observer joint values (NaN where unseen)
    goal : (J,) goal in the estimated joint space
    commands : (T, A) actuator inputs
    mapping : ActuatorMapping
    """

    times: np.ndarray
    true_joints: np.ndarray
    estimated: np.ndarray
    goal: np.ndarray
    commands: np.ndarray
    mapping: ActuatorMapping


def keypoints_seen(sim: Simulator, sigma_m: float, rng: np.random.Generator) -> np.ndarray:
    """(N, 3) the keypoints the camera sees now (NaN where hidden), with noise sigma per axis."""
    truth = sim.truth(sim.render_depth())
    p = np.where(truth.keypoints_visible[:, None], truth.keypoints_cam, np.nan)
    return p + rng.normal(0.0, sigma_m, p.shape) if sigma_m > 0 else p


def probe(sim: Simulator, observer: Observer, amplitude: np.ndarray, frames: int = 6) -> ActuatorMapping:
    """Push each actuator alone for ``frames`` frames and pull back as long; map from the motion."""
    n_act = sim.model.nu
    response = np.zeros((n_act, len(observer.joints)))
    for a in range(n_act):
        q0 = observer.observe(keypoints_seen(sim, 0.0, np.random.default_rng(0)), sim.time_s).joint_values
        for sign in (1.0, -1.0):
            u = np.zeros(n_act)
            u[a] = sign * amplitude[a]
            for _ in range(frames):
                sim.step_frame(u)
            if sign > 0:
                q1 = observer.observe(keypoints_seen(sim, 0.0, np.random.default_rng(0)), sim.time_s).joint_values
        for _ in range(frames):  # let it settle
            sim.step_frame(np.zeros(n_act))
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
) -> ServoResult:
    """Drive the estimated joints to ``goal`` for ``n_frames`` camera frames."""
    dt = 1.0 / sim.fps
    revolute = np.array([j.type == "revolute" for j in observer.joints])
    times, true_q, est, cmds = [], [], [], []
    for k in range(n_frames):
        obs = observer.observe(keypoints_seen(sim, sigma_m, rng), sim.time_s)
        error = np.where(mapping.decided, goal - obs.joint_values, np.nan)
        # revolute joints: the goal the shortest way round (the estimated angles count turns)
        error = np.where(revolute, (error + np.pi) % (2 * np.pi) - np.pi, error)
        torque = controller.command(error, obs.joint_velocities, dt)
        u = mapping.inputs(torque, sim.model.nu)
        times.append(sim.time_s)
        true_q.append(sim.joint_values())
        est.append(obs.joint_values)
        cmds.append(u)
        if on_step is not None:
            on_step(k, obs, u)
        sim.step_frame(u)
    return ServoResult(np.array(times), np.array(true_q), np.array(est), np.asarray(goal), np.array(cmds), mapping)
