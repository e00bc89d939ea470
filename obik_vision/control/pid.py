"""PD/PID per joint with output limits and anti-windup, in the estimated joint space.

The derivative term uses the observer's filtered joint velocity (not a difference of noisy
angles). A joint that is not observed this frame gets a zero command and its integrator holds:
the controller never acts on a stale estimate.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class PID:
    """Independent PID per joint.

    Attributes
    ----------
    kp, ki, kd : (J,) float, gains
    limit : (J,) float, |output| bound (inf for none)
    integral : (J,) float, the integrator state (conditional integration: frozen while the output
        saturates in the direction the error pushes, so it does not wind up)
    """

    kp: np.ndarray
    ki: np.ndarray
    kd: np.ndarray
    limit: np.ndarray
    integral: np.ndarray = field(default=None)

    def __post_init__(self) -> None:
        self.kp, self.ki, self.kd = (np.asarray(v, float) for v in (self.kp, self.ki, self.kd))
        self.limit = np.broadcast_to(np.asarray(self.limit, float), self.kp.shape).copy()
        if self.integral is None:
            self.integral = np.zeros_like(self.kp)

    def command(self, error: np.ndarray, velocity: np.ndarray, dt: float) -> np.ndarray:
        """(J,) output for ``error`` = goal - estimate and the estimated ``velocity``; 0 where unseen.

        Parameters
        ----------
        error : (J,) float, NaN where the joint is not observed
        velocity : (J,) float, NaN where unknown (no derivative term then)
        dt : float, seconds since the last command
        """
        seen = np.isfinite(error)
        e = np.where(seen, error, 0.0)
        v = np.where(np.isfinite(velocity), velocity, 0.0)
        raw = self.kp * e + self.ki * (self.integral + e * dt) - self.kd * v
        out = np.clip(raw, -self.limit, self.limit)
        saturated = (out != raw) & (np.sign(raw) == np.sign(e))
        grow = seen & ~saturated
        self.integral = np.where(grow, self.integral + e * dt, self.integral)
        out = np.clip(self.kp * e + self.ki * self.integral - self.kd * v, -self.limit, self.limit)
        return np.where(seen, out, 0.0)
