"""The identified mechanism as one typed, frozen value: what ``model.json`` holds.

Identification produces it (:func:`obik_vision.io.model.mechanism_from`), ``model.json`` stores
it (:func:`obik_vision.io.model.read_model` parses and validates it once, at the edge), and every
run-time stage reads it: the observer, the image front end, the servo, evaluation and the report.
Its kinematics are :class:`obik_vision.kinematics.KinematicModel` (:meth:`Mechanism.kinematics`).

Node numbering, the one convention every array indexed by node follows: node 0 is the camera
(the static ground), node ``b + 1`` is body ``b``. :attr:`Joint.parent_body` and
:attr:`Joint.child_body` give the body indices so callers never write ``node - 1``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np

JointType = Literal["revolute", "prismatic"]
JOINT_TYPES: tuple[str, ...] = ("revolute", "prismatic")
CAMERA_NODE = 0


def node_of_body(body: int) -> int:
    """The node of body ``body`` (node 0 is the camera)."""
    return body + 1


def body_of_node(node: int) -> int | None:
    """The body at node ``node``; None for the camera (node 0)."""
    return None if node == CAMERA_NODE else node - 1


def _freeze(obj, *names: str) -> None:
    """Replace the arrays ``names`` of a frozen dataclass by read-only copies: a mechanism is a
    value, and its kinematics (built once) would disagree with an array changed in place."""
    for name in names:
        value = getattr(obj, name)
        if value is not None:
            arr = np.array(value)
            arr.setflags(write=False)
            object.__setattr__(obj, name, arr)


def node_name(node: int) -> str:
    """``camera`` for node 0, ``body<b>`` for body b's node."""
    return "camera" if node == CAMERA_NODE else f"body{node - 1}"


@dataclass(frozen=True, eq=False)
class Body:
    """One rigid body of the mechanism.

    Attributes
    ----------
    id : int, the body's index b (its node is b + 1)
    static : bool, does not move against the camera
    keypoints : (n,) int64, indices of its keypoints into the tracks (and the observer's input)
    reference_positions_m : (n, 3) float64, metres, camera frame at the reference configuration;
        NaN where a keypoint was never placed
    descriptors : (n, 32) uint8, each keypoint's ORB descriptor (all zero: none)
    view_keypoint : (V,) int64, the keypoint of each further ORB view taken along its track
    view_descriptors : (V, 32) uint8
    frames_with_pose : int, frames of the identification recording where the body had a pose
    """

    id: int
    static: bool
    keypoints: np.ndarray
    reference_positions_m: np.ndarray
    descriptors: np.ndarray
    view_keypoint: np.ndarray
    view_descriptors: np.ndarray
    frames_with_pose: int

    def __post_init__(self) -> None:
        _freeze(self, "keypoints", "reference_positions_m", "descriptors", "view_keypoint", "view_descriptors")

    @property
    def node(self) -> int:
        return node_of_body(self.id)


@dataclass(frozen=True, eq=False)
class JointEvidence:
    """What decided a joint's type: the singular values of the relative motion's rotations,
    translations and pivot fit, against the threshold, over so many frames."""

    frames: int
    threshold: float
    singular_values_rotation: np.ndarray
    singular_values_translation: np.ndarray
    singular_values_pivot: np.ndarray

    def __post_init__(self) -> None:
        _freeze(self, "singular_values_rotation", "singular_values_translation", "singular_values_pivot")


@dataclass(frozen=True, eq=False)
class Joint:
    """One single-DoF joint between two nodes.

    Attributes
    ----------
    id : int, its column in joint-value arrays
    name : str, ``<parent node name>-<child node name>``
    parent, child : int, nodes (0 the camera, b + 1 body b)
    type : ``"revolute"`` or ``"prismatic"``
    axis : (3,) float64, unit axis (revolute) or direction (prismatic), camera frame at the
        reference configuration
    pivot_m : (3,) float64, a point on a revolute axis, metres, same frame; NaN for prismatic
    observed_range : (lo, hi) or None, rad or m, the values seen during identification
    frames_observed : int
    alternative_parents : tuple of int, other nodes the data could not rule out as the parent
    decided_by : JointEvidence or None
    """

    id: int
    name: str
    parent: int
    child: int
    type: JointType
    axis: np.ndarray
    pivot_m: np.ndarray
    observed_range: tuple[float, float] | None = None
    frames_observed: int = 0
    alternative_parents: tuple[int, ...] = ()
    decided_by: JointEvidence | None = None

    def __post_init__(self) -> None:
        _freeze(self, "axis", "pivot_m")

    @property
    def revolute(self) -> bool:
        return self.type == "revolute"

    @property
    def unit(self) -> str:
        """``rad`` or ``m``: the unit of this joint's values."""
        return "rad" if self.revolute else "m"

    @property
    def parent_body(self) -> int | None:
        """The parent's body index; None when the parent is the camera."""
        return body_of_node(self.parent)

    @property
    def child_body(self) -> int:
        """The child's body index (a joint's child is always a body)."""
        return self.child - 1


@dataclass(frozen=True, eq=False)
class Camera:
    """The camera the mechanism was identified from: image size and (3, 3) intrinsics K, pixels."""

    width: int
    height: int
    K: np.ndarray

    def __post_init__(self) -> None:
        _freeze(self, "K")


@dataclass(frozen=True)
class Noise:
    """Keypoint noise per axis (metres) identification used, and where it came from
    (``given``, ``calibration``, ``estimated``); ``data_sigma_m``: what the data show (the
    estimate, also when a noise was given; None where it could not be made)."""

    sigma_m: float
    source: str
    data_sigma_m: float | None = None


@dataclass(frozen=True)
class Structure:
    """How the bodies are joined: ``kind`` (``chain``, ``tree``, ``partial``, ``static``...), the
    static bodies, the bodies no joint explains, the child node of each joint in order, and why
    the model may not be the whole mechanism (``incomplete``, in words; empty: nothing says so)."""

    kind: str
    static_bodies: tuple[int, ...]
    unidentified_bodies: tuple[int, ...]
    chain_order: tuple[int, ...]
    root: str = "camera"
    incomplete: tuple[str, ...] = ()

    @property
    def complete(self) -> bool:
        """A whole chain or tree with nothing in the tracks against it."""
        return self.kind in ("chain", "tree") and not self.incomplete


@dataclass(frozen=True, eq=False)
class DofMatrix:
    """Relative degrees of freedom between every pair of nodes (2 meaning two or more)."""

    nodes: tuple[str, ...]
    F: np.ndarray

    def __post_init__(self) -> None:
        _freeze(self, "F")


@dataclass(frozen=True)
class IdentificationSummary:
    """Figures of the identification run: clustering threshold, whether the values were refined,
    the refinement's RMS residual per point (metres, NaN without one), points used and discarded."""

    threshold: float
    refined: bool
    rms_residual_m: float
    points_used: int
    points_discarded: int


@dataclass(frozen=True, eq=False)
class Actuation:
    """Which actuator drives each joint, found by probing (an optional section of model.json).

    Attributes
    ----------
    source : str, how it was found (``probing``)
    actuator_names : tuple of str (A,)
    actuator_of_joint : (J,) int64, -1 where undecided (the joint is not servoed)
    sign : (J,) float64, +1/-1, 0 undecided
    clarity : (J,) float64, best assignment's score over the best that gives the joint another actuator
    response : (A, J) float64, joint motion per unit input; NaN where not measured
    """

    source: str
    actuator_names: tuple[str, ...]
    actuator_of_joint: np.ndarray
    sign: np.ndarray
    clarity: np.ndarray
    response: np.ndarray

    def __post_init__(self) -> None:
        _freeze(self, "actuator_of_joint", "sign", "clarity", "response")


@dataclass(frozen=True, eq=False)
class Mechanism:
    """An identified mechanism (``model.json``, schema ``obik.model/1``).

    Attributes
    ----------
    bodies : tuple of Body, indexed by body id
    joints : tuple of Joint, in chain order (a joint's parent is the camera or an earlier joint's child)
    n_keypoints : int, keypoints the observer takes per frame (the tracks' count)
    keypoint_body : (N,) int64, the body of each keypoint, -1 for none
    noise : Noise
    camera : Camera
    reference_frame : int, the frame of the identification recording where every joint is 0
    reference_time_s : float
    structure : Structure
    dof_matrix : DofMatrix
    identification : IdentificationSummary
    notes : tuple of str, what identification could not decide, for the user
    tracks : str, the tracks file it came from
    version : str, obik-vision's version that wrote it
    actuation : Actuation or None
    """

    bodies: tuple[Body, ...]
    joints: tuple[Joint, ...]
    n_keypoints: int
    keypoint_body: np.ndarray
    noise: Noise
    camera: Camera
    reference_frame: int
    reference_time_s: float
    structure: Structure
    dof_matrix: DofMatrix
    identification: IdentificationSummary
    notes: tuple[str, ...] = ()
    tracks: str = ""
    version: str = ""
    actuation: Actuation | None = None
    _kinematics: list = field(default_factory=list, init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        _freeze(self, "keypoint_body")

    @property
    def n_bodies(self) -> int:
        return len(self.bodies)

    @property
    def n_nodes(self) -> int:
        """Bodies plus the camera."""
        return len(self.bodies) + 1

    @property
    def joint_names(self) -> list[str]:
        return [j.name for j in self.joints]

    @property
    def joint_types(self) -> list[str]:
        return [j.type for j in self.joints]

    @property
    def static_nodes(self) -> set[int]:
        return {node_of_body(b) for b in self.structure.static_bodies}

    def body_keypoints(self, node: int) -> np.ndarray:
        """(n,) int64 keypoint indices on the body at ``node`` (none for the camera)."""
        b = body_of_node(node)
        return np.zeros(0, np.int64) if b is None else self.bodies[b].keypoints

    def kinematics(self):
        """The mechanism's :class:`~obik_vision.kinematics.KinematicModel` (built once)."""
        if not self._kinematics:
            from obik_vision.kinematics import KinematicModel

            self._kinematics.append(KinematicModel.from_mechanism(self))
        return self._kinematics[0]
