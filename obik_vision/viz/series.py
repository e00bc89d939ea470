"""Joint values as they are shown (the rerun view and the report's figures): numpy only.

Revolute values are shown in degrees, prismatic ones in millimetres; an angle over time is
unwrapped (no 360-degree jumps where it passes +-180) and an angle's error is wrapped to
(-180, 180] degrees (a joint 359.9 degrees off is 0.1 degree off).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


def joint_unit(joint_type: str) -> tuple[float, str]:
    """Factor from SI to the shown unit and its name: degrees for revolute, mm for prismatic."""
    return (180.0 / np.pi, "deg") if joint_type == "revolute" else (1000.0, "mm")


def wrap_deg(angle_deg: np.ndarray) -> np.ndarray:
    """Angles wrapped to (-180, 180] degrees (NaN stays NaN)."""
    return 180.0 - np.mod(180.0 - np.asarray(angle_deg, float), 360.0)


def shown(values: np.ndarray, joint_type: str) -> np.ndarray:
    """(T,) joint values in the shown unit; angles unwrapped along time over their finite
    samples (a gap of NaN frames is bridged by the nearest shorter turn)."""
    factor, _ = joint_unit(joint_type)
    out = np.asarray(values, float) * factor
    if joint_type == "revolute":
        ok = np.isfinite(out)
        out = out.copy()
        out[ok] = np.unwrap(out[ok], period=360.0)
    return out


def shown_error(error: np.ndarray, joint_type: str) -> np.ndarray:
    """(T,) differences of joint values (SI) in the shown unit; angles wrapped to (-180, 180]."""
    factor, _ = joint_unit(joint_type)
    out = np.asarray(error, float) * factor
    return wrap_deg(out) if joint_type == "revolute" else out


@dataclass(frozen=True)
class JointPair:
    """A simulator joint and the identified joint the evaluation pairs it with, in shown units.

    Attributes
    ----------
    name : str, the simulator's joint name
    identified : str, the identified joint's name
    type : str, ``"revolute"`` or ``"prismatic"``
    true : (T,) float, the simulator's values (unwrapped degrees, or mm)
    estimated : (T,) float, the identified values in the simulator's sign and zero (sign times
        the value, plus the simulator's value at the reference frame), on the same turn as
        ``true``; NaN where not observed
    error : (T,) float, ``estimated - true`` (degrees wrapped to (-180, 180], or mm)
    """

    name: str
    identified: str
    type: str
    true: np.ndarray
    estimated: np.ndarray
    error: np.ndarray

    @property
    def unit(self) -> str:
        return joint_unit(self.type)[1]


def paired_joints(ident, gt, names: list[str], pairs: list[tuple[int, int, float]]) -> list[JointPair]:
    """The :class:`JointPair` of each ``(simulator joint, identified joint, sign)`` in ``pairs``
    (:func:`obik_vision.evaluate.joint_pairs`) of the identification ``ident``, whose joints
    are named ``names``, against the ground truth ``gt``: the identified value times the sign,
    plus the simulator's value at the identification's reference frame, is the simulator's value."""
    ref, out = ident.poses.reference_frame, []
    for t, j, sign in pairs:
        joint_type, true_si = gt.joint_types[t], gt.joint_values[:, t]
        aligned = sign * ident.trajectory.values[:, j] + true_si[ref]
        true, estimated = shown(true_si, joint_type), shown(aligned, joint_type)
        if joint_type == "revolute" and np.isfinite(estimated).any():
            # the unwrapped estimate starts on its first sample's turn: put it on the truth's
            estimated = estimated - 360.0 * np.round(np.nanmedian(estimated - true) / 360.0)
        error = shown_error(aligned - true_si, joint_type)
        out.append(JointPair(gt.joint_names[t], names[j], joint_type, true, estimated, error))
    return out
