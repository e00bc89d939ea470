"""Which actuator drives which joint, and in which direction, from a probing phase.

The identified joints come in chain order with signs fixed by the fitted axes; nothing says
which actuator moves which joint. Probing moves one actuator at a time (a short push and the
same pull back) and watches the estimated joints: the joint that moves most is that actuator's,
the sign of its motion the sign of the mapping. How clearly the data decided is the ratio of
the largest response to the next; a joint no actuator clearly drives is not servoed.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from scipy.optimize import linear_sum_assignment

from obik_vision.errors import InputError

MIN_CLARITY = 2.0


@dataclass(frozen=True)
class ActuatorMapping:
    """Attributes
    ----------
    actuator_of_joint : (J,) int, -1 where undecided
    sign : (J,) float, +1 or -1 (0 where undecided)
    clarity : (J,) float, largest response over the next one for that joint's actuator
    response : (A, J) float, joint displacement per unit input, from the probes
    early_response : (A, J) float, optional, the same ``early_s`` into each push (None: not
        measured, e.g. a mapping stored with the model)
    early_s : float, optional
    push_s : float, optional, how long each push of ``response`` lasted
    input_matrix : (A, J) float, optional, the actuator inputs per unit acceleration of each
        joint (:func:`gains_from_probe`): then the controller's output per joint is the
        acceleration it wants, and every actuator takes its share of every joint's (None: each
        joint's output goes to its own actuator, with its sign)
    """

    actuator_of_joint: np.ndarray
    sign: np.ndarray
    clarity: np.ndarray
    response: np.ndarray
    early_response: np.ndarray | None = None
    early_s: float | None = None
    push_s: float | None = None
    input_matrix: np.ndarray | None = None

    @property
    def decided(self) -> np.ndarray:
        return self.actuator_of_joint >= 0

    def inputs(self, joint_torques: np.ndarray, n_actuators: int) -> np.ndarray:
        """(A,) actuator inputs that apply ``joint_torques`` (J,) (accelerations, with an
        ``input_matrix``); undecided joints get nothing."""
        if self.input_matrix is not None:
            return self.input_matrix @ np.where(self.decided, joint_torques, 0.0)
        u = np.zeros(n_actuators)
        for j, a in enumerate(self.actuator_of_joint):
            if a >= 0:
                u[a] += self.sign[j] * joint_torques[j]
        return u


def mapping_from_response(response: np.ndarray, min_clarity: float = MIN_CLARITY) -> ActuatorMapping:
    """Decide the mapping from ``response`` (A, J): joint displacement per unit input of each actuator.

    The links are dynamically coupled: the response is the inverse inertia times the
    transmission, and pushing the elbow swings the shoulder back about as much as the shoulder's
    own motor turns it. What stays true is that the inverse inertia is positive definite, so
    the product of its diagonal beats the product of any other pairing: the assignment of
    actuators to joints maximising the product of |responses| (Hungarian algorithm on logs) is
    taken, the sign of each joint's own response is the mapping's sign, and a joint is decided
    when the best assignment that gives it another actuator scores ``min_clarity`` times less.
    """
    response = np.asarray(response, float)
    n_act, n_j = response.shape
    score = np.log(np.maximum(np.abs(np.nan_to_num(response)), 1e-300))

    def best(s: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
        rows, cols = linear_sum_assignment(-s)
        return rows, cols, float(s[rows, cols].sum())

    rows, cols, top = best(score)
    actuator_of_joint = np.full(n_j, -1)
    sign = np.zeros(n_j)
    clarity = np.zeros(n_j)
    for a, j in zip(rows, cols):
        forbidden = score.copy()
        forbidden[a, j] = -1e6  # the best pairing in which joint j has another actuator
        alt = best(forbidden)[2]
        clarity[j] = float(np.exp(min(top - alt, 700.0)))
        if clarity[j] >= min_clarity and response[a, j] != 0:
            actuator_of_joint[j], sign[j] = a, np.sign(response[a, j])
    return ActuatorMapping(actuator_of_joint, sign, clarity, response)


def gains_from_probe(
    mapping: ActuatorMapping, bandwidth_hz: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, ActuatorMapping]:
    """(kp, ki, kd) per joint, per rad (or m), rad s and rad/s of the acceleration it wants, for
    a closed loop of ``bandwidth_hz`` on every joint, and ``mapping`` with the ``input_matrix``
    that turns those accelerations into actuator inputs, from the probe's full response.

    ``early_s`` into a push from rest, each actuator's unit input had moved every joint (the
    probe's ``early_response`` (A, J)); from rest, a constant input gives ``dq = G u t^2 / 2``,
    so the joints' accelerations per unit input are ``G = 2 early^T / early_s^2`` (J, A): the
    mechanism's inverse inertia times the transmission, with its coupling (a heavy slider's push
    flings the light hinge it carries). The inputs that give the accelerations ``a`` are then
    ``pinv(G) a``, every actuator countering what the others do to its joints, and each joint is
    a double integrator. Gravity and springs push a joint with a force no probe of a few frames
    sees (a light hinge hangs far from where it is held), so the loop has an integrator: PID
    with its three poles at omega = 2 pi bandwidth, ``kp = 3 omega^2``, ``ki = omega^3``,
    ``kd = 3 omega``. The accelerations are read early in the push, because a joint limit or the
    link's damping later holds the motion back; an entry not seen then (a small link lost in a
    fast start) is taken from the whole push (``response`` over ``push_s``). For force and
    torque actuators; a joint no actuator decides gets zero gains and no inputs.

    Raises
    ------
    InputError
        When the mapping has no early response (it was not probed here).
    """
    if mapping.early_response is None or mapping.early_s is None or mapping.push_s is None:
        raise InputError("gains from the probe need a probe: this actuator mapping was not measured here")
    early = np.asarray(mapping.early_response, float)
    accel = np.where(np.isfinite(early), 2.0 * early / mapping.early_s**2, 2.0 * mapping.response / mapping.push_s**2)
    accel = np.nan_to_num(accel).T  # (J, A)
    ok = mapping.decided & (np.abs(accel).max(axis=1, initial=0.0) > 0)
    matrix = np.zeros(accel.T.shape)
    if ok.any():
        matrix[:, ok] = np.linalg.pinv(accel[ok])
    omega = 2.0 * np.pi * bandwidth_hz
    kp, ki, kd = (np.where(ok, g, 0.0) for g in (3.0 * omega**2, omega**3, 3.0 * omega))
    return kp, ki, kd, replace(mapping, input_matrix=matrix)
