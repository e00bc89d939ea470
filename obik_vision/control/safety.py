"""The safety layer: every command passes it before it leaves the servo loop.

A camera-only servo acts on what it sees, and what it sees can be wrong: a link hidden, wrong
matches, a model extrapolated past the motion it was identified from (ViSP's users reported a
servo loop that drove a UR3 into dangerous poses). Each frame, in this order:

- **range stop**: a joint more than a margin outside the range it was identified over ends the
  run (commands zeroed): the model has no evidence there, and the next command may be wrong;
- **watchdog**: when a joint has not been seen for ``unseen_s``, or a body's fit residual jumps
  to ``residual_jump`` times its recent level (wrong points the fit took in), the commands are
  zeroed and the loop holds (the controller's integrators do not run) until every joint has
  been seen cleanly for ``resume_frames`` frames;
- **limits**: each command is clipped to ``command_fraction`` of the plant's limits, and its
  change per frame to ``rate_per_s`` times the limit span per second. A zeroing goes out at
  once: it is the safe side of every limit.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np

from obik_vision.mechanism import Mechanism
from obik_vision.observe.observer import Observation


@dataclass(frozen=True)
class SafetySettings:
    """The safety layer's limits.

    Attributes
    ----------
    command_fraction : float, |command| at most this fraction of the plant's limits
    max_command : (A,) float, optional, |command| bound per actuator, in the actuator's units
        (applied with the plant's limits; inf: none)
    rate_per_s : float, a command changes by at most this many times its limit span per second
        (5: across the whole span in 0.2 s); actuators without finite limits are not rate-limited
        unless ``max_rate`` says so
    max_rate : (A,) float, optional, change per second per actuator, in its units
    unseen_s : float, the watchdog trips when a joint has not been seen for this long (at 30 Hz,
        0.05 s: on the second frame without it)
    residual_jump : float, ... or when a body's RMS fit residual exceeds this many times its
        recent median (and the observer's noise)
    residual_window : int, frames of a body's residual its recent median is taken over
    resume_frames : int, clean frames (every joint seen, no jump) before commands resume
    range_margin : float, a joint may leave its identified range by this fraction of the range ...
    range_margin_deg, range_margin_mm : float, ... or by this much, whichever is larger
    """

    command_fraction: float = 1.0
    max_command: np.ndarray | None = None
    rate_per_s: float = 5.0
    max_rate: np.ndarray | None = None
    unseen_s: float = 0.05
    residual_jump: float = 3.0
    residual_window: int = 30
    resume_frames: int = 3
    range_margin: float = 0.25
    range_margin_deg: float = 10.0
    range_margin_mm: float = 20.0


@dataclass(frozen=True)
class Verdict:
    """What the safety layer makes of one frame's observation.

    Attributes
    ----------
    hold : bool, the watchdog holds: commands zero, the controller does not run
    stop : str or None, why the run must end now (a joint out of its range), else None
    reason : str, why it holds or stops ('' when neither)
    """

    hold: bool
    stop: str | None
    reason: str

    @property
    def clear(self) -> bool:
        return not (self.hold or self.stop)


class Safety:
    """The safety layer of one run.

    Parameters
    ----------
    mechanism : Mechanism, the identified model (its joints' observed ranges)
    command_limits : (A, 2) float, the plant's
    period_s : float, the plant's
    observer_sigma_m : float, the observer's keypoint noise: a residual below a few of it is
        never a jump
    settings : SafetySettings
    """

    def __init__(
        self,
        mechanism: Mechanism,
        command_limits: np.ndarray,
        period_s: float,
        observer_sigma_m: float,
        settings: SafetySettings | None = None,
    ) -> None:
        self.settings = s = settings or SafetySettings()
        lo, hi = np.asarray(command_limits, float).T
        self.low, self.high = lo * s.command_fraction, hi * s.command_fraction
        if s.max_command is not None:
            bound = np.asarray(s.max_command, float)
            self.low, self.high = np.maximum(self.low, -bound), np.minimum(self.high, bound)
        span = hi - lo
        rate = np.where(np.isfinite(span), s.rate_per_s * span, np.inf)
        if s.max_rate is not None:
            rate = np.minimum(rate, np.asarray(s.max_rate, float))
        self.step_max = rate * period_s
        self.period_s = period_s
        self.floor_m = 3.0 * observer_sigma_m
        self.names = mechanism.joint_names
        self.ranges = [_allowed(j, s) for j in mechanism.joints]
        self.revolute = np.array([j.type == "revolute" for j in mechanism.joints])
        self.last = np.zeros(len(lo))
        self.last_seen_s: float | None = None
        self.clean = 0
        self.holding = False
        self.reason = ""
        self.history: list[deque] = [deque(maxlen=s.residual_window) for _ in range(mechanism.n_bodies)]

    def assess(self, obs: Observation, time_s: float) -> Verdict:
        """Whether this frame's observation ``obs`` lets the controller's commands out."""
        stop = self._out_of_range(obs)
        if stop is not None:
            return Verdict(True, stop, stop)
        problem = self._watch(obs, time_s)
        if problem:
            self.clean = 0
            if not self.holding:
                self.holding, self.reason = True, problem
            return Verdict(True, None, problem)
        if self.holding:
            self.clean += 1
            if self.clean < self.settings.resume_frames:
                return Verdict(True, None, self.reason)
            self.holding, self.reason = False, ""
        return Verdict(False, None, "")

    def limit(self, commands: np.ndarray) -> np.ndarray:
        """``commands`` (A,) within the magnitude limits, and within the rate limits of the last
        commands that went out."""
        u = np.clip(np.asarray(commands, float), self.low, self.high)
        u = np.clip(u, self.last - self.step_max, self.last + self.step_max)
        self.last = u
        return u.copy()

    def zero(self) -> np.ndarray:
        """Zero commands (the rate limits count from them)."""
        self.last = np.zeros_like(self.last)
        return self.last.copy()

    def _watch(self, obs: Observation, time_s: float) -> str:
        """Why the watchdog holds in this frame ('' when it does not)."""
        if obs.observed.all():
            self.last_seen_s = time_s
        elif self.last_seen_s is None or time_s - self.last_seen_s >= self.settings.unseen_s - 1e-9:
            unseen = [self.names[j] for j in np.flatnonzero(~obs.observed)]
            return f"joint {', '.join(unseen)} not seen"
        else:
            return ""  # unseen for less than unseen_s: those joints get no command already
        jumped = []
        for b, r in enumerate(obs.body_residual_m):
            if not np.isfinite(r):
                continue
            past = self.history[b]
            if len(past) >= 5 and r > max(self.settings.residual_jump * np.median(past), self.floor_m):
                jumped.append(f"body{b} {1000 * r:.1f} mm against {1000 * np.median(past):.1f} mm")
                continue  # a jump does not become the new normal
            past.append(r)
        return "fit residual jumped: " + ", ".join(jumped) if jumped else ""

    def _out_of_range(self, obs: Observation) -> str | None:
        for j, (lo, hi) in enumerate(self.ranges):
            q = obs.joint_values[j]
            if np.isfinite(q) and not lo <= q <= hi:
                scale, unit = (np.degrees(1.0), "deg") if self.revolute[j] else (1000.0, "mm")
                return (
                    f"joint {self.names[j]} at {scale * q:.1f} {unit} left its identified range "
                    f"[{scale * lo:.1f}, {scale * hi:.1f}] {unit} (margin included)"
                )
        return None


def _allowed(joint, s: SafetySettings) -> tuple[float, float]:
    """A joint's identified range widened by the margin; unbounded when it has none."""
    if joint.observed_range is None:
        return -np.inf, np.inf
    lo, hi = joint.observed_range
    least = np.radians(s.range_margin_deg) if joint.type == "revolute" else s.range_margin_mm / 1000.0
    margin = max(s.range_margin * (hi - lo), least)
    return lo - margin, hi + margin
