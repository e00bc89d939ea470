"""The plant seam: what the servo loop drives, as ``FrameSource`` is what the tracker reads.

A :class:`Plant` is a mechanism under a stationary camera: frames in, actuator commands out,
with its command limits and its period. The servo loop (:func:`obik_vision.control.servo.servo`),
the actuator probe and the goal from an image depend on this protocol alone. :class:`MujocoPlant`
is the simulated one, any MJCF with actuators; a real robot is a class of a dozen lines that
sends commands to its drives and reads its camera (see the README).

Commands are the actuators' own inputs (torques, velocities or positions, whatever the drives
take): the probe maps each estimated joint to the actuator that moves it, so the servo never
needs to know which.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np

from obik_vision.camera import RGBDFrame
from obik_vision.errors import InputError
from obik_vision.sim.simulator import Simulator


@dataclass(frozen=True)
class Occlusion:
    """A simulator body hidden from the camera (painted out of the image, its keypoints unseen)
    for a while.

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


@runtime_checkable
class Plant(Protocol):
    """A mechanism the servo drives.

    Attributes
    ----------
    actuator_names : (A,) str
    command_limits : (A, 2) float, the lowest and highest input each actuator accepts (-inf/inf:
        none); the safety layer never sends one outside
    period_s : float, the time between frames and between commands (a camera at 30 Hz: 1/30)
    time_s : float, the newest frame's time stamp
    """

    actuator_names: tuple[str, ...]
    command_limits: np.ndarray
    period_s: float

    @property
    def time_s(self) -> float:
        """The time stamp of the newest frame, seconds (a clock that only moves forward)."""
        ...

    def frame(self) -> RGBDFrame:
        """The camera's newest colour+depth frame (a real plant waits for the next one)."""
        ...

    def send(self, commands: np.ndarray) -> None:
        """Apply actuator inputs ``commands`` (A,), held until the next call (a simulator steps
        one period)."""
        ...

    def truth(self) -> np.ndarray | None:
        """The true joint values when the plant knows them (a simulator), else None; recorded
        beside the run for evaluation, never used to control."""
        ...


class MujocoPlant:
    """Any MJCF mechanism with actuators, filmed by its camera: a :class:`Plant`.

    Also what only a simulator has, for its own eyes and tests: the simulator itself (``sim``)
    and bodies hidden from the camera for a while (:meth:`occlude`, painted out of the image
    and their keypoints unseen, the way a hand in front of a link hides it).

    Parameters
    ----------
    sim : Simulator
    """

    def __init__(self, sim: Simulator) -> None:
        self.sim = sim
        m = sim.model
        self.actuator_names = tuple(sim.scene.actuator_names)
        limited = m.actuator_ctrllimited.astype(bool)
        self.command_limits = np.where(limited[:, None], m.actuator_ctrlrange, [-np.inf, np.inf]).astype(float)
        self.period_s = 1.0 / sim.fps
        self._occlusions: tuple[Occlusion, ...] = ()
        self.start_q: np.ndarray | None = None
        self._t0 = 0.0
        self._k = 0

    @property
    def time_s(self) -> float:
        """The time of the newest frame, seconds."""
        return self.sim.time_s

    def occlude(self, occlusions: tuple[Occlusion, ...]) -> None:
        """Hide ``occlusions``' bodies from now on, their times counted from now."""
        self._occlusions, self._t0 = tuple(occlusions), self.sim.time_s

    def hidden_bodies(self) -> tuple[int, ...]:
        """The simulator bodies hidden from the camera now."""
        return tuple(o.body for o in self._occlusions if o.active(self.sim.time_s - self._t0))

    def frame(self) -> RGBDFrame:
        hidden = self.hidden_bodies()
        rgb, depth, seg = self.sim.render(segmentation=bool(hidden))
        if hidden:
            mask = np.isin(seg, hidden)
            rgb = rgb.copy()
            rgb[mask] = 0
            depth = np.where(mask, np.nan, depth).astype(np.float32)
        self._k += 1
        return RGBDFrame(self._k, self.sim.time_s, rgb, depth, self.sim.intrinsics)

    def send(self, commands: np.ndarray) -> None:
        u = np.asarray(commands, float)
        if u.shape != (len(self.actuator_names),):
            raise InputError(f"expected {len(self.actuator_names)} actuator commands, got shape {u.shape}")
        self.sim.step_frame(u)

    def truth(self) -> np.ndarray:
        return self.sim.joint_values()

    def reset(self, joint_values: np.ndarray | None = None) -> None:
        """At rest at ``joint_values`` (the simulator's joints; kept as ``start_q``), nothing hidden."""
        self.sim.reset(joint_values)
        self.start_q = None if joint_values is None else np.array(joint_values, float)
        self._occlusions = ()


def simulated(plant: Plant, what: str) -> MujocoPlant:
    """``plant`` as a :class:`MujocoPlant`, for eyes or checks that need the simulator's truth.

    Raises
    ------
    InputError
        Naming ``what`` needs it, when the plant is real (only image eyes see a real one).
    """
    if not isinstance(plant, MujocoPlant):
        raise InputError(f"{what} need a simulated plant (MujocoPlant); a real one is seen with --eyes image")
    return plant
