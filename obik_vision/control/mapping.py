"""Which actuator drives which joint, and in which direction, from a probing phase.

The identified joints come in chain order with signs fixed by the fitted axes; nothing says
which actuator moves which joint. Probing moves one actuator at a time (a short push and the
same pull back) and watches the estimated joints: the joint that moves most is that actuator's,
the sign of its motion the sign of the mapping. How clearly the data decided is the ratio of
the largest response to the next; a joint no actuator clearly drives is not servoed.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import linear_sum_assignment

MIN_CLARITY = 2.0


@dataclass(frozen=True)
class ActuatorMapping:
    """Attributes
    ----------
    actuator_of_joint : (J,) int, -1 where undecided
    sign : (J,) float, +1 or -1 (0 where undecided)
    clarity : (J,) float, largest response over the next one for that joint's actuator
    response : (A, J) float, joint displacement per unit input, from the probes
    """

    actuator_of_joint: np.ndarray
    sign: np.ndarray
    clarity: np.ndarray
    response: np.ndarray

    @property
    def decided(self) -> np.ndarray:
        return self.actuator_of_joint >= 0

    def inputs(self, joint_torques: np.ndarray, n_actuators: int) -> np.ndarray:
        """(A,) actuator inputs that apply ``joint_torques`` (J,); undecided joints get nothing."""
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


def pd_gains_from_probe(
    mapping: ActuatorMapping, push_s: float, bandwidth_hz: float, damping: float = 1.0
) -> tuple[np.ndarray, np.ndarray]:
    """(kp, kd) per joint, in its actuator's input per rad (or m) and per rad/s, for a closed
    loop of ``bandwidth_hz`` with ``damping`` (1: critically damped), from the probe.

    A push of ``push_s`` from rest moved joint j by ``r`` per unit input of its actuator; as a
    mass (or inertia) from rest, ``r = push_s^2 / (2 m)``: the joint's inertia per unit input is
    ``m = push_s^2 / (2 r)``, and the gains of a second-order loop at omega = 2 pi bandwidth
    are ``kp = m omega^2``, ``kd = 2 damping m omega``. Friction and the actuator's own damping
    make ``r`` smaller and the gains larger, on the side of a stiffer, better damped loop. For
    force and torque actuators; a joint no actuator decides gets zero gains.
    """
    j = np.arange(len(mapping.actuator_of_joint))
    a = np.clip(mapping.actuator_of_joint, 0, None)
    r = np.abs(mapping.response[a, j])
    m = np.where(mapping.decided & (r > 0), push_s**2 / (2.0 * np.where(r > 0, r, 1.0)), 0.0)
    omega = 2.0 * np.pi * bandwidth_hz
    return m * omega**2, 2.0 * damping * m * omega
