"""Kinematics of identified mechanisms: one formula for identification, the observer, the image
front end and the servo (:class:`KinematicModel`, :func:`motions`)."""

from obik_vision.kinematics.chain import KinematicModel, motions, relative_joint_value, rotation_about

__all__ = ["KinematicModel", "motions", "relative_joint_value", "rotation_about"]
