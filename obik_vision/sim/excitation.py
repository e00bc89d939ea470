"""Excitation policies: what the simulated user commands while the camera records.

Both policies are open loop (a real user has no encoders) and seedable. Their amplitudes are
calibrated once, by simulating the mechanism without rendering, so that every joint moves as
much as intended: this stands in for the user who turns the amplitude knob until the mechanism
moves well.

- ``paper``: constant inputs for the whole recording (the paper's T = 100 frames at 30 Hz),
  each revolute joint turning about once; a limited joint travels most of the way from its start
  to the limit in the chosen direction.
- ``still``: no input at all: a static scene (for noise calibration).
- ``multisine``: per actuator, a sum of sinusoids (harmonics of the recording's length, random
  amplitudes and phases, disjoint frequency sets across actuators) shaped so that the joint
  oscillates about its start without drifting, within its limits; prismatic joints included;
  no revolute joint turning faster than the camera can follow (MAX_TURN_PER_FRAME_RAD).
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np
from scipy.optimize import least_squares

from obik_vision.errors import InputError, SceneError
from obik_vision.sim.simulator import Simulator

POLICIES = ("paper", "multisine", "still")


@dataclass(frozen=True)
class ConstantInputs:
    """The paper's policy: ``inputs`` (A,) held for every frame."""

    inputs: np.ndarray

    def __call__(self, k: int, t_s: float) -> np.ndarray:
        return self.inputs


@dataclass(frozen=True)
class MultiSine:
    """u_a(t) = gain_a * sum_m w_am cos(2 pi f_am t) - v_am sin(2 pi f_am t), a per actuator.

    The weights make the sum the second derivative of a zero-mean displacement that starts at
    rest at zero, so a mass driven by it oscillates about its start with no drift.

    Attributes
    ----------
    gain : (A,) float
    freqs_hz : (A, M) float
    w, v : (A, M) float
    """

    gain: np.ndarray
    freqs_hz: np.ndarray
    w: np.ndarray
    v: np.ndarray

    def __call__(self, k: int, t_s: float) -> np.ndarray:
        phase = 2 * np.pi * self.freqs_hz * t_s
        return self.gain * (self.w * np.cos(phase) - self.v * np.sin(phase)).sum(axis=1)


def make_policy(name: str, sim: Simulator, n_frames: int, rng: np.random.Generator) -> ConstantInputs | MultiSine:
    """Build and calibrate the policy ``name`` (one of :data:`POLICIES`) for ``sim``'s mechanism."""
    if name not in POLICIES:
        raise InputError(f"unknown excitation {name!r}: choose one of {', '.join(POLICIES)}")
    if name == "still":  # a static scene, for noise calibration
        return ConstantInputs(np.zeros(sim.model.nu))
    targets = _targets(sim, name)
    if name == "paper":
        sign = rng.choice([-1.0, 1.0], size=sim.model.nu)
        base = ConstantInputs(sign * _ctrl_scale(sim.model))
        gains = _calibrate(sim, n_frames, base.inputs, ConstantInputs, targets)
        return ConstantInputs(gains)
    A = sim.model.nu
    n_harm = 4
    # Disjoint harmonics per actuator so that the inputs are uncorrelated (one actuator's effect
    # can be told from another's); the lowest is one period over the recording.
    harmonics = rng.permutation(np.arange(1, 1 + n_harm * A)).reshape(A, n_harm)
    duration = n_frames / sim.fps
    freqs = harmonics / duration
    omega = 2 * np.pi * freqs
    c = rng.normal(size=(A, n_harm)) / harmonics  # lower harmonics carry more displacement
    s = rng.normal(size=(A, n_harm)) / harmonics
    # Displacement d(t) = sum_m c cos(wt) + s sin(wt), zero-mean over the recording; it starts
    # where the joint is, at rest: d(0) = sum_m c = 0 and d'(0) = sum_m s w = 0.
    c -= c.mean(axis=1, keepdims=True)
    s -= (s * omega).sum(axis=1, keepdims=True) * omega / (omega**2).sum(axis=1, keepdims=True)
    w, v = -c * omega**2, s * omega**2  # the input is proportional to d''(t)
    unit = (w**2 + v**2).sum(axis=1) ** 0.5
    w, v = w / unit[:, None], v / unit[:, None]

    def build(g: np.ndarray) -> MultiSine:
        return MultiSine(g, freqs, w, v)

    return build(_calibrate_each(sim, n_frames, _ctrl_scale(sim.model), build, targets))


def _ctrl_scale(model: mujoco.MjModel) -> np.ndarray:
    """A starting input magnitude per actuator: a tenth of its control range, or 1."""
    lo, hi = model.actuator_ctrlrange.T
    span = np.where(model.actuator_ctrllimited.astype(bool), np.maximum(np.abs(lo), np.abs(hi)), 10.0)
    return 0.1 * span


def _driven_joint(sim: Simulator, a: int) -> int | None:
    """Index into ``scene.joints`` of the joint actuator ``a`` drives, if it drives one."""
    m = sim.model
    if m.actuator_trntype[a] != mujoco.mjtTrn.mjTRN_JOINT:
        return None
    return int(m.actuator_trnid[a, 0])


def _targets(sim: Simulator, policy: str) -> np.ndarray:
    """(A,) wanted excursion of each actuator's joint from its start: rad or m; NaN = not calibrated."""
    home = sim.scene.home_qpos
    out = np.full(sim.model.nu, np.nan)
    for a in range(sim.model.nu):
        j = _driven_joint(sim, a)
        if j is None:
            continue
        joint = sim.scene.joints[j]
        if joint.range is None:
            out[a] = 2 * np.pi if policy == "paper" else 1.5  # one turn; or +-1.5 rad about the start
            continue
        lo, hi = joint.range
        q0 = home[joint.qpos_adr]
        margin = min(q0 - lo, hi - q0)
        if policy == "paper":
            out[a] = 0.8 * max(q0 - lo, hi - q0)
        elif margin < 0.05 * (hi - lo):
            raise SceneError(
                f"{sim.scene.path}: joint {joint.name!r} starts at its limit; the multisine excitation "
                "oscillates about the start pose: give the model a keyframe 'home' away from the limits"
            )
        else:
            out[a] = 0.7 * margin
    return out


# Fastest a revolute joint may turn between two frames. A patch turned further than this leaves
# KLT's window and the templates' predicted warp, and a light link driven faster turns edge-on
# and back within a few frames: its tracks live one or two frames, too few for identification.
# A camera at 30 Hz cannot follow such an excitation, and nobody exciting a mechanism by hand
# drives it so.
MAX_TURN_PER_FRAME_RAD = np.radians(20.0)


def _speed_caps(sim: Simulator) -> np.ndarray:
    """(A,) fastest change a frame of each actuator's joint: MAX_TURN_PER_FRAME_RAD for a
    revolute joint, none (inf) otherwise."""
    out = np.full(sim.model.nu, np.inf)
    for a in range(sim.model.nu):
        j = _driven_joint(sim, a)
        if j is not None and sim.scene.joints[j].type == "revolute":
            out[a] = MAX_TURN_PER_FRAME_RAD
    return out


def _excursion(sim: Simulator, policy, n_frames: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Run without rendering; per actuator's joint: (final q - start q, largest |q - start q|,
    largest change of q from one frame to the next)."""
    sim.reset()
    q0 = sim.joint_values()
    worst = np.zeros(len(q0))
    fastest = np.zeros(len(q0))
    q = q0
    for k in range(n_frames):
        sim.step_frame(policy(k, k / sim.fps))
        q, last = sim.joint_values(), q
        worst = np.maximum(worst, np.abs(q - q0))
        fastest = np.maximum(fastest, np.abs(q - last))
    final = q - q0
    joint = [_driven_joint(sim, a) for a in range(sim.model.nu)]
    pick = [j if j is not None else 0 for j in joint]
    missing = np.array([j is None for j in joint])
    return tuple(np.where(missing, np.nan, x[pick]) for x in (final, worst, fastest))


def _calibrate_each(sim: Simulator, n_frames: int, gains0: np.ndarray, build, targets: np.ndarray) -> np.ndarray:
    """Gains from each actuator alone reaching its joint's target, then scaled down together.

    Each actuator gets a real share of the excitation (least squares on the combined run would
    let a joint be moved by its neighbour's reaction alone). Then, on the combined run, all gains
    come down together while any joint overshoots (coupling: a slewing boom flings its sliding
    link outwards), and the ones that fall short go up while none does.
    """
    lo, hi = sim.model.actuator_ctrlrange.T
    limit = np.where(sim.model.actuator_ctrllimited.astype(bool), np.maximum(np.abs(lo), np.abs(hi)), np.inf)
    gains = np.minimum(np.abs(np.asarray(gains0, float)), limit)
    for a in np.flatnonzero(np.isfinite(targets)):
        for _ in range(6):
            alone = np.zeros_like(gains)
            alone[a] = gains[a]
            worst = _excursion(sim, build(alone), n_frames)[1][a]
            ratio = targets[a] / worst if worst > 1e-9 else 4.0
            if abs(ratio - 1) < 0.05:
                break
            gains[a] = min(gains[a] * float(np.clip(ratio, 0.1, 10.0)), limit[a])
    feasible = None
    for _ in range(12):
        worst = _excursion(sim, build(gains), n_frames)[1]
        ratio = np.where(np.isfinite(targets), targets / np.maximum(worst, 1e-9), 1.0)
        if ratio.min() >= 1 / 1.05:
            feasible = gains.copy()
            if ratio.max() < 1.05:
                break
            # all within their targets: raise the ones that fall short
            gains = np.minimum(gains * np.clip(ratio, 1.0, 2.0), limit)
        else:
            # a joint overshoots, perhaps pushed by a neighbour's reaction: all come down
            gains = gains * ratio.min()
    gains = feasible if feasible is not None else gains
    gains = _slow_down(sim, n_frames, build, gains, targets)
    sim.reset()
    return gains


def _slow_down(sim: Simulator, n_frames: int, build, gains: np.ndarray, targets: np.ndarray) -> np.ndarray:
    """``gains`` with each actuator whose revolute joint turns faster than the camera can follow
    (MAX_TURN_PER_FRAME_RAD between frames) brought down, alone first, then all of them with it
    (a joint flung by its neighbour); the others keep theirs, so a mechanism that never turns
    so fast is excited as before."""
    cap = _speed_caps(sim)
    for cut in range(8):
        fastest = _excursion(sim, build(gains), n_frames)[2]
        speed = np.where(np.isfinite(targets), cap / np.maximum(fastest, 1e-12), np.inf)
        if speed.min() >= 1 / 1.05:
            break
        gains = gains * (np.minimum(speed, 1.0) if cut < 4 else speed.min())
    return gains


def _calibrate(sim: Simulator, n_frames: int, gains0: np.ndarray, build, targets: np.ndarray) -> np.ndarray:
    """Solve for the gains that give each actuator's joint its target final displacement.

    The joints are dynamically coupled (a link's reaction turns its neighbour), so all gains are
    solved together by least squares on simulated runs; the direction is the sign of ``gains0``.
    """
    lo, hi = sim.model.actuator_ctrlrange.T
    limit = np.where(sim.model.actuator_ctrllimited.astype(bool), np.maximum(np.abs(lo), np.abs(hi)), np.inf)
    sign = np.where(np.asarray(gains0) < 0, -1.0, 1.0)
    free = np.isfinite(targets)
    mag0 = np.minimum(np.abs(gains0), 0.5 * limit)

    def gains_of(x: np.ndarray) -> np.ndarray:
        g = mag0.copy()
        g[free] = x
        return sign * g

    def residual(x: np.ndarray) -> np.ndarray:
        final = _excursion(sim, build(gains_of(x)), n_frames)[0]
        return (sign * final - targets)[free] / np.maximum(targets[free], 1e-6)

    if free.any():
        fit = least_squares(
            residual, mag0[free], bounds=(np.zeros(free.sum()), limit[free]), diff_step=1e-3, max_nfev=60, xtol=1e-4
        )
        gains = gains_of(fit.x)
    else:
        gains = gains_of(np.empty(0))
    sim.reset()
    return gains
