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

Any MJCF: an actuator's input is what it takes (:func:`input_form`): a force actuator (a
motor) gets the displacement's second derivative, a position servo the displacement itself
about its joint's start, a velocity servo its first derivative. Under gravity, each force
actuator also holds its joint against the weight it carries at the current pose (what a
robot's controller or a user's hand does), so that the excitation moves the joints about their
start instead of letting them fall to a limit; without gravity nothing is added. After
calibration the policy is run once more: a joint that moves less than :func:`wanted_swing`
(a quarter of its range, or 60 degrees when unlimited) gets one warning naming it, how far it
moved and the likely cause.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import mujoco
import numpy as np
from scipy.optimize import least_squares

from obik_vision.errors import InputError, SceneError
from obik_vision.sim.simulator import Simulator

POLICIES = ("paper", "multisine", "still")
log = logging.getLogger(__name__)


@dataclass(frozen=True)
class ConstantInputs:
    """The paper's policy: ``inputs`` (A,) held for every frame."""

    inputs: np.ndarray

    def __call__(self, k: int, t_s: float) -> np.ndarray:
        return self.inputs


@dataclass(frozen=True)
class MultiSine:
    """u_a(t) = offset_a + gain_a * sum_m w_am cos(2 pi f_am t) - v_am sin(2 pi f_am t), a per actuator.

    The weights make the sum a zero-mean displacement that starts at rest at zero, or its first
    or second derivative (see :func:`input_form`), so a joint driven by it oscillates about its
    start with no drift.

    Attributes
    ----------
    gain : (A,) float
    freqs_hz : (A, M) float
    w, v : (A, M) float
    offset : (A,) float, the input that holds the start (a position servo's target there; 0 else)
    """

    gain: np.ndarray
    freqs_hz: np.ndarray
    w: np.ndarray
    v: np.ndarray
    offset: np.ndarray | float = 0.0

    def __call__(self, k: int, t_s: float) -> np.ndarray:
        phase = 2 * np.pi * self.freqs_hz * t_s
        return self.offset + self.gain * (self.w * np.cos(phase) - self.v * np.sin(phase)).sum(axis=1)


class Hold:
    """``policy``'s inputs plus, on each force actuator, what a controller adds to keep its joint
    about its start: the input that holds it against gravity at the simulator's current pose
    (when ``gravity``), and a spring and damper towards its start where ``stiffness`` (A,) is
    non-zero (a slide on a turning arm, flung outwards, that open-loop forces cannot keep).
    The state is read when called: the policy runs on ``sim``.
    """

    def __init__(self, policy, sim: Simulator, gravity: bool, stiffness: np.ndarray | None = None) -> None:
        self.policy = policy
        self.sim = sim
        m = sim.model
        self.gravity = gravity
        self._data = mujoco.MjData(m)
        joint = [_driven_joint(sim, a) for a in range(m.nu)]
        self._dof = np.array([m.jnt_dofadr[j] if j is not None else -1 for j in joint])
        self._qadr = np.array([m.jnt_qposadr[j] if j is not None else -1 for j in joint])
        self._gear = m.actuator_gear[:, 0].copy()
        force = np.array([input_form(m, a) == "force" for a in range(m.nu)])
        self._use = force & (self._dof >= 0) & (self._gear != 0)
        self._q0 = sim.scene.home_qpos
        k = np.zeros(m.nu) if stiffness is None else np.asarray(stiffness, float)
        self._k = np.where(self._use, k, 0.0)
        self._b = 2 * 0.7 * np.sqrt(self._k * _home_inertia(sim)[np.maximum(self._dof, 0)])
        self._rne = np.zeros(m.nv)

    def hold(self) -> np.ndarray:
        """(A,) the inputs added at the current pose (0 off the force actuators)."""
        m, d, use = self.sim.model, self._data, self._use
        force = np.zeros(m.nu)
        if self.gravity:
            d.qpos[:] = self.sim.data.qpos
            d.qvel[:] = 0.0
            mujoco.mj_kinematics(m, d)
            mujoco.mj_comPos(m, d)
            mujoco.mj_rne(m, d, 0, self._rne)  # at rest, no acceleration: gravity's generalised force
            force[use] = self._rne[self._dof[use]]
        if self._k.any():
            q = self.sim.data.qpos[np.maximum(self._qadr, 0)]
            qd = self.sim.data.qvel[np.maximum(self._dof, 0)]
            force -= self._k * (q - self._q0[np.maximum(self._qadr, 0)]) + self._b * qd
        out = np.zeros(m.nu)
        out[use] = force[use] / self._gear[use]
        return out

    def __call__(self, k: int, t_s: float) -> np.ndarray:
        return np.asarray(self.policy(k, t_s), float) + self.hold()


def _home_inertia(sim: Simulator) -> np.ndarray:
    """(nv,) the diagonal of the mass matrix at the home pose."""
    d = mujoco.MjData(sim.model)
    d.qpos[:] = sim.scene.home_qpos
    mujoco.mj_forward(sim.model, d)
    full = np.zeros((sim.model.nv, sim.model.nv))
    mujoco.mj_fullM(sim.model, d, full)
    return np.diag(full).copy()


def input_form(model: mujoco.MjModel, a: int) -> str:
    """What actuator ``a``'s input commands: ``"position"`` (a servo's target: gain kp, bias
    -kp * length), ``"velocity"`` (gain kv, bias -kv * velocity) or ``"force"`` (anything else:
    a motor's force or torque)."""
    if model.actuator_gaintype[a] != mujoco.mjtGain.mjGAIN_FIXED or model.actuator_dyntype[a] != 0:
        return "force"
    gain, bias = model.actuator_gainprm[a, 0], model.actuator_biasprm[a]
    if model.actuator_biastype[a] == mujoco.mjtBias.mjBIAS_AFFINE and gain > 0:
        if np.isclose(bias[1], -gain) and bias[0] == 0:
            return "position"
        if np.isclose(bias[2], -gain) and bias[0] == 0 and bias[1] == 0:
            return "velocity"
    return "force"


def wanted_swing(joint) -> float:
    """How far (rad or m, peak to peak) an excitation should move ``joint`` (a scene Joint): a
    quarter of its range, or 60 degrees for an unlimited revolute joint (10 cm when prismatic)."""
    if joint.range is not None:
        return 0.25 * (joint.range[1] - joint.range[0])
    return np.radians(60.0) if joint.type == "revolute" else 0.1


def make_policy(name: str, sim: Simulator, n_frames: int, rng: np.random.Generator) -> ConstantInputs | MultiSine:
    """Build and calibrate the policy ``name`` (one of :data:`POLICIES`) for ``sim``'s mechanism."""
    if name not in POLICIES:
        raise InputError(f"unknown excitation {name!r}: choose one of {', '.join(POLICIES)}")
    offset = _start_inputs(sim)
    if name == "still":  # a static scene, for noise calibration
        return _held(sim, ConstantInputs(offset))
    targets = _targets(sim, name)
    if name == "paper":
        sign = rng.choice([-1.0, 1.0], size=sim.model.nu)
        base = ConstantInputs(sign * _ctrl_scale(sim.model))
        gains = _calibrate(sim, n_frames, base.inputs, lambda g: _held(sim, ConstantInputs(g)), targets)
        policy = _held(sim, ConstantInputs(gains))
        _warn_short(sim, policy, n_frames, gains)
        return policy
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
    w, v = _input_weights(sim.model, c, s, omega)
    unit = (w**2 + v**2).sum(axis=1) ** 0.5
    w, v = w / unit[:, None], v / unit[:, None]

    def build(g: np.ndarray):
        return _held(sim, MultiSine(g, freqs, w, v, offset))

    gains0 = np.where(_forms(sim.model) == "position", np.nan_to_num(targets, nan=1.0), _ctrl_scale(sim.model))
    pushed = np.zeros(A, bool)
    gains = _calibrate_each(sim, n_frames, gains0, build, targets, pushed)
    policy = build(gains)
    drifting = (pushed | _drifting(sim, policy, n_frames, targets)) & (_forms(sim.model) == "force")
    reached = _reached(sim, policy, n_frames)
    if drifting.any() and reached < 1:
        # a joint flung to its limit by the others held the whole excitation back: steady it
        # towards its start, calibrate again, and keep that where every joint then moves more
        stiffness = np.where(drifting, _home_inertia(sim)[_dofs(sim)] * (2 * np.pi * CENTRING_HZ) ** 2, 0.0)

        def steadied(g: np.ndarray):
            return Hold(MultiSine(g, freqs, w, v, offset), sim, _has_gravity(sim), stiffness)

        gains_s = _calibrate_each(sim, n_frames, gains0, steadied, targets)
        better = _reached(sim, steadied(gains_s), n_frames) > reached
        # correlated inputs (the spring feeds the motion back) only where a joint would move
        # less than half what is wanted without them: a joint unmoved is worse
        if better and (reached < 0.5 or _input_correlation(sim, steadied(gains_s), n_frames) < MAX_INPUT_CORRELATION):
            gains, policy = gains_s, steadied(gains_s)
    _warn_short(sim, policy, n_frames, gains)
    return policy


def _forms(model: mujoco.MjModel) -> np.ndarray:
    return np.array([input_form(model, a) for a in range(model.nu)])


def _input_weights(model: mujoco.MjModel, c: np.ndarray, s: np.ndarray, omega: np.ndarray):
    """(w, v) of the displacement d(t) = sum c cos(wt) + s sin(wt) in each actuator's input form:
    d itself for a position servo, d' for a velocity servo, d'' for a force."""
    forms = _forms(model)[:, None]
    w = np.where(forms == "position", c, np.where(forms == "velocity", s * omega, -c * omega**2))
    v = np.where(forms == "position", -s, np.where(forms == "velocity", c * omega, s * omega**2))
    return w, v


def _start_inputs(sim: Simulator) -> np.ndarray:
    """(A,) the input that keeps each actuator's joint at its start: a position servo's target
    there (its gear times the joint's home value), 0 for the others."""
    out = np.zeros(sim.model.nu)
    home = sim.scene.home_qpos
    for a in range(sim.model.nu):
        j = _driven_joint(sim, a)
        if j is not None and input_form(sim.model, a) == "position":
            out[a] = sim.model.actuator_gear[a, 0] * home[sim.scene.joints[j].qpos_adr]
    return out


def _has_gravity(sim: Simulator) -> bool:
    return bool(np.any(sim.model.opt.gravity != 0))


def _held(sim: Simulator, policy):
    """``policy`` holding the joints against gravity (:class:`Hold`) when the model has
    gravity; as it is otherwise (a weightless mechanism: nothing to add)."""
    return Hold(policy, sim, gravity=True) if _has_gravity(sim) else policy


# A joint carried this far past its target (0.7 of its margin to a limit: to the limit itself)
# is flung there by the others or drifts, whatever its own input does.
FLUNG = 1.0 / 0.7

# The spring that steadies a drifting joint about its start: a natural frequency above the
# excitation's lowest harmonics and above a turning arm's outward pull on a slide along it.
CENTRING_HZ = 2.0


def _dofs(sim: Simulator) -> np.ndarray:
    """(A,) the dof address of each actuator's joint (0 where it drives none)."""
    return np.array(
        [sim.model.jnt_dofadr[j] if (j := _driven_joint(sim, a)) is not None else 0 for a in range(sim.model.nu)]
    )


def _drifting(sim: Simulator, policy, n_frames: int, targets: np.ndarray) -> np.ndarray:
    """(A,) bool: force actuators whose joint the calibrated ``policy`` still carries to its
    limit (FLUNG times its target): drift the inputs do not cause and cannot stop."""
    worst = _excursion(sim, policy, n_frames)[1]
    force = _forms(sim.model) == "force"
    with np.errstate(invalid="ignore"):
        return force & np.isfinite(targets) & (worst > FLUNG * targets)


def _swings(sim: Simulator, policy, n_frames: int) -> np.ndarray:
    """(J,) how far ``policy`` moves each joint over the recording, peak to peak, rad or m; NaN
    where the simulation went unstable (MuJoCo resets the state then, and warns)."""
    sim.reset()
    q0 = sim.joint_values()
    lo, hi = q0.copy(), q0.copy()
    for k in range(n_frames):
        sim.step_frame(policy(k, k / sim.fps))
        q = sim.joint_values()
        lo, hi = np.minimum(lo, q), np.maximum(hi, q)
    # MuJoCo resets an unstable simulation, its clock too: a clock behind the frames says so
    unstable = abs(sim.time_s - n_frames / sim.fps) > 1e-6
    sim.reset()
    return np.full(len(q0), np.nan) if unstable else hi - lo


# The actuators' inputs stay this little correlated, so that their effects can be told apart
# (the steadying spring feeds the joints' motion back into them).
MAX_INPUT_CORRELATION = 0.3


def _input_correlation(sim: Simulator, policy, n_frames: int) -> float:
    """The largest correlation between two actuators' inputs over a run of ``policy``."""
    sim.reset()
    u = []
    for k in range(n_frames):
        u.append(np.asarray(policy(k, k / sim.fps), float))
        sim.step_frame(u[-1])
    sim.reset()
    u = np.array(u)
    if u.shape[1] < 2:
        return 0.0
    with np.errstate(invalid="ignore", divide="ignore"):
        corr = np.nan_to_num(np.corrcoef(u.T))
    return float(np.abs(corr[np.triu_indices(u.shape[1], 1)]).max())


def _reached(sim: Simulator, policy, n_frames: int) -> float:
    """The least, over the joints, of how far ``policy`` moves a joint over :func:`wanted_swing`;
    -1 when the simulation went unstable under it (MuJoCo reset its state)."""
    swings = _swings(sim, policy, n_frames)
    if not np.isfinite(swings).all():
        return -1.0
    return float(min(sw / wanted_swing(j) for sw, j in zip(swings, sim.scene.joints)))


def _warn_short(sim: Simulator, policy, n_frames: int, gains: np.ndarray) -> None:
    """One warning per joint the calibrated ``policy`` moves less than :func:`wanted_swing`."""
    swings = _swings(sim, policy, n_frames)
    fastest = _excursion(sim, policy, n_frames)[2]
    cap = _speed_caps(sim)
    m = sim.model
    ctrl_lo, ctrl_hi = m.actuator_ctrlrange.T
    limit = np.where(m.actuator_ctrllimited.astype(bool), np.maximum(np.abs(ctrl_lo), np.abs(ctrl_hi)), np.inf)
    drivers = {}
    for a in range(m.nu):
        j = _driven_joint(sim, a)
        if j is not None:
            drivers[j] = a
    for j, joint in enumerate(sim.scene.joints):
        swing, wanted = swings[j], wanted_swing(joint)
        if swing >= wanted:
            continue
        a = drivers.get(j)
        if not np.isfinite(swing):
            log.warning(
                "excitation: the simulation went unstable under it; joint %r moved no measurable way", joint.name
            )
            continue
        if a is None:
            why = "no actuator drives it (it moves only by its neighbours' reaction): give it one"
        elif fastest[a] >= 0.95 * cap[a]:
            why = (
                f"it turns as fast as the camera can follow ({np.degrees(cap[a]):.0f} degrees a frame): "
                "record more frames"
            )
        elif input_form(m, a) != "position" and abs(gains[a]) >= 0.999 * limit[a]:
            why = f"its actuator {sim.scene.actuator_names[a]!r} is at its full strength: too weak to excite it more"
        else:
            why = "held back by a limit or by coupling with another joint: excite it more"
        unit = (
            (lambda x: f"{np.degrees(x):.1f} degrees") if joint.type == "revolute" else (lambda x: f"{1000 * x:.1f} mm")
        )
        log.warning(
            "excitation: joint %r moved %s in %d frames, less than the %s wanted: %s",
            joint.name,
            unit(swing),
            n_frames,
            unit(wanted),
            why,
        )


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


def _calibrate_each(
    sim: Simulator, n_frames: int, gains0: np.ndarray, build, targets: np.ndarray, pushed_out: np.ndarray | None = None
) -> np.ndarray:
    """Gains from each actuator alone reaching its joint's target, then scaled down together.

    ``pushed_out`` (A,) bool, if given, is set to the actuators whose joint another actuator
    alone carried to its limit (FLUNG times its target: coupling).

    Each actuator gets a real share of the excitation (least squares on the combined run would
    let a joint be moved by its neighbour's reaction alone). Then, on the combined run, all gains
    come down together while any joint overshoots (coupling: a slewing boom flings its sliding
    link outwards), and the ones that fall short go up while none does.
    """
    lo, hi = sim.model.actuator_ctrlrange.T
    limit = np.where(sim.model.actuator_ctrllimited.astype(bool), np.maximum(np.abs(lo), np.abs(hi)), np.inf)
    gains = np.minimum(np.abs(np.asarray(gains0, float)), limit)
    pushed = np.zeros(len(gains), bool)
    for a in np.flatnonzero(np.isfinite(targets)):
        for _ in range(6):
            alone = np.zeros_like(gains)
            alone[a] = gains[a]
            every = _excursion(sim, build(alone), n_frames)[1]
            with np.errstate(invalid="ignore"):
                pushed |= (np.arange(len(gains)) != a) & (every > FLUNG * targets)
            worst = every[a]
            ratio = targets[a] / worst if worst > 1e-9 else 4.0
            if abs(ratio - 1) < 0.05:
                break
            gains[a] = min(gains[a] * float(np.clip(ratio, 0.1, 10.0)), limit[a])
    feasible = None
    before_cut = None
    for _ in range(12):
        worst = _excursion(sim, build(gains), n_frames)[1]
        ratio = np.where(np.isfinite(targets), targets / np.maximum(worst, 1e-9), 1.0)
        if before_cut is not None and ratio.min() < 0.9 * before_cut[1]:
            # a cut that made the overshoot no better: it is not the excitation's doing (a
            # joint that cannot settle, a limit it rests on): keep the gains from before it
            gains = before_cut[0]
            break
        if ratio.min() >= 1 / 1.05:
            feasible = gains.copy()
            before_cut = None
            if ratio.max() < 1.05:
                break
            # all within their targets: raise the ones that fall short
            gains = np.minimum(gains * np.clip(ratio, 1.0, 2.0), limit)
        else:
            # a joint overshoots, perhaps pushed by a neighbour's reaction: all come down
            before_cut = (gains.copy(), ratio.min()) if before_cut is None else before_cut
            gains = gains * ratio.min()
    gains = feasible if feasible is not None else gains
    gains = _slow_down(sim, n_frames, build, gains, targets)
    sim.reset()
    if pushed_out is not None:
        pushed_out[:] = pushed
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
