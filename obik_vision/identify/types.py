"""Stage results of identification: small frozen dataclasses of numpy arrays."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

# The kinds of relative motion a pair can have: names written into model.json and the report
# (a format, not a tuned number, so no setting).
JOINT_TYPES = ("rigid", "prismatic", "revolute", "more")


@dataclass(frozen=True)
class PairStats:
    """Pairwise distance statistics over co-visible frames (paper eqs. 1-3).

    Attributes
    ----------
    used : (N,) bool
        Points kept after the greedy exclusion (every kept pair shares at least
        ``rigidity.min_shared_frames`` frames, 2 by default).
    counts : (N, N) int64
        T_ij, frames where both points are visible.
    mean_m : (N, N) float64
        Mean distance, metres (NaN where T_ij < 2).
    std_m : (N, N) float64
        Sample standard deviation of the distance, metres (NaN where T_ij < 2).
    """

    used: np.ndarray
    counts: np.ndarray
    mean_m: np.ndarray
    std_m: np.ndarray


@dataclass(frozen=True)
class Dissimilarity:
    """Rigidity dissimilarities between pairs of used points.

    Attributes
    ----------
    std_m : (n, n) float64
        The paper's first: standard deviation of the distance, metres.
    q_paper : (n, n) float64
        The paper's F-test q-value, CDF_F(s^2 / (2 sigma^2); T_ij - 1, T_ij - 1), with the
        distance's noise variance 2 sigma^2 in place of the paper's sigma^2.
    surprise : (n, n) float64
        What clustering uses: -log10 of the chi-square p-value of s^2 against the distance's
        noise variance 2 sigma^2, less log10 of the number of pairs (a family-wise, Bonferroni
        scale): a same-body pair exceeds 2 with probability 1% over the whole scene, whatever
        the bodies' sizes and the number of frames. NaN for pairs seen together in fewer than
        ``rigidity.min_shared_frames`` frames (untested).
    sigma_m : float
        The keypoint noise (per axis) the tests assumed.
    """

    std_m: np.ndarray
    q_paper: np.ndarray
    surprise: np.ndarray
    sigma_m: float


@dataclass(frozen=True)
class Clustering:
    """Assignment of points to rigid bodies.

    Attributes
    ----------
    labels : (N,) int64
        Body index of every point, -1 for points excluded or in discarded clusters.
    linkage : (m - 1, 4) float64
        scipy linkage matrix over the well-seen points ``linkage_points`` (for dendrograms).
    used_points : (n,) int64
        Point indices of the rows of the dissimilarity matrices (every used point).
    threshold : float
        Where the dendrogram was cut (on the surprise scale).
    discarded : (K,) int64
        Used points in no body: in clusters of fewer than ``clustering.min_body_points``, or
        seen too little to join exactly one body.
    linkage_points : (m,) int64
        The well-seen points the dendrogram was built over (the leaves of ``linkage``).
    """

    labels: np.ndarray
    linkage: np.ndarray
    used_points: np.ndarray
    threshold: float
    discarded: np.ndarray
    linkage_points: np.ndarray

    @property
    def n_bodies(self) -> int:
        return int(self.labels.max()) + 1 if (self.labels >= 0).any() else 0


@dataclass(frozen=True)
class BodyPoses:
    """Pose of every body in every frame, relative to its reference pose.

    ``p_ik ~ R_bk @ x_i + t_bk`` for point i of body b, with ``x_i`` its reference position.

    Attributes
    ----------
    T_cam_from_ref : (T, B, 4, 4) float64
        Motion of each body from its reference pose, in the camera frame; NaN where missing.
    valid : (T, B) bool
    reference : list of (n_b, 3) float64
        Reference positions of each body's points (camera frame at the reference frame), m.
    n_visible : (T, B) int64
        Points used per pose (the robust fit's inliers).
    rms_residual_m : (T, B) float64
        RMS residual of the fit over its inliers, metres (NaN where missing).
    rot_std_rad : (T, B) float64
        Predicted rotation uncertainty per axis from the noise and the visible points' spread.
    reference_frame : int
    n_rejected : (T, B) int64
        The body's points seen in the frame that the robust fit set aside.
    """

    T_cam_from_ref: np.ndarray
    valid: np.ndarray
    reference: list
    n_visible: np.ndarray
    rms_residual_m: np.ndarray
    rot_std_rad: np.ndarray
    reference_frame: int
    n_rejected: np.ndarray


@dataclass(frozen=True)
class PairMotion:
    """Relative motion of body ``child`` seen from body ``parent`` (0 = the camera).

    Attributes
    ----------
    parent, child : int
        Node indices: 0 is the camera, body b is node b + 1.
    kind : str
        One of :data:`JOINT_TYPES`.
    dof : int
        Relative degrees of freedom decided (0, 1, or 2 for "2 or more").
    sv_rotation, sv_translation, sv_pivot : (3,) float64
        Singular values of the noise-whitened axis-angle, centroid-translation and
        centre-of-rotation residual matrices; rank = how many exceed ``threshold``.
    threshold : float
        Noise-derived rank threshold on the whitened scale.
    axis : (3,) float64
        Rotation axis or sliding direction (camera frame at the reference), unit; NaN for rigid.
    pivot : (3,) float64
        A point on a revolute axis (camera frame at the reference), metres; NaN otherwise.
    frames : int
        Frames where both poses were valid.
    evidence : Evidence or None
        The fits that decided the type, where it was decided by evidence (``joints.by_evidence``).
    """

    parent: int
    child: int
    kind: str
    dof: int
    sv_rotation: np.ndarray
    sv_translation: np.ndarray
    sv_pivot: np.ndarray
    threshold: float
    axis: np.ndarray
    pivot: np.ndarray
    frames: int
    evidence: Any = None  # identify.evidence.Evidence (that module imports this one)


@dataclass(frozen=True)
class Joint:
    """An identified 1-DoF joint between two nodes (0 = the static ground/camera).

    Attributes
    ----------
    parent, child : int
        Node indices (0 ground, b + 1 body b).
    type : str
        ``"revolute"`` (values in radians) or ``"prismatic"`` (metres).
    axis : (3,) float64
        Unit axis or direction in the camera frame at the reference configuration.
    pivot : (3,) float64
        Point on the axis (revolute), metres; NaN for prismatic.
    alternatives : tuple of int
        Other candidate parents the data could not rule out (empty when decided).
    """

    parent: int
    child: int
    type: str
    axis: np.ndarray
    pivot: np.ndarray
    alternatives: tuple[int, ...] = ()


@dataclass(frozen=True)
class Structure:
    """The kinematic structure over the bodies.

    Attributes
    ----------
    static_bodies : tuple of int
        Bodies that do not move relative to the camera (the ground).
    joints : tuple of Joint
        One per moving body that could be attached, parents before children.
    unidentified : tuple of int
        Moving bodies with no 1-DoF relation to any candidate parent.
    kind : str
        ``"chain"``, ``"tree"``, ``"static"`` or ``"partial"`` (some bodies unidentified).
    notes : tuple of str
        What the data could not decide, in words, for the model and the report.
    dof_matrix : (n + 1, n + 1) int64
        F: relative DoF between every pair of nodes (node 0 = camera), 2 meaning "2 or more".
    incomplete : tuple of str
        Why the model may leave out part of the mechanism or mistake a joint, from what the
        tracks show (:func:`obik_vision.diagnosis.diagnose`): a moving region in no body, a
        joint that barely moved. Empty when nothing says so.
    """

    static_bodies: tuple[int, ...]
    joints: tuple[Joint, ...]
    unidentified: tuple[int, ...]
    kind: str
    notes: tuple[str, ...]
    dof_matrix: np.ndarray
    incomplete: tuple[str, ...] = ()

    @property
    def complete(self) -> bool:
        """A whole chain or tree with nothing in the tracks against it: the only structure a
        user may take as the mechanism (a servo, an observer of every joint)."""
        return self.kind in ("chain", "tree") and not self.incomplete


@dataclass(frozen=True)
class JointTrajectory:
    """Joint values at every frame.

    Attributes
    ----------
    values : (T, J) float64
        Radians or metres relative to the reference frame; NaN where not observable.
    closed_form : (T, J) float64
        The unconstrained per-frame estimate, before refinement (for comparison).
    times : (T,) float64, seconds
    refined : bool
        Whether the maximum-likelihood refinement ran and converged.
    rms_residual_m : float
        RMS keypoint residual of the final model, metres.
    """

    values: np.ndarray
    closed_form: np.ndarray
    times: np.ndarray
    refined: bool
    rms_residual_m: float


@dataclass(frozen=True)
class Identification:
    """Everything identification decided, stage by stage.

    ``noise`` is the model every test after clustering was stated in
    (:class:`~obik_vision.identify.noise.NoiseModel`: ``sigma_m``, its growth with depth, the
    bodies' jitter), for whatever judges the result afterwards (``diagnosis.diagnose``); None
    where identification did not make one (one sigma, ``sigma_m``, is then the whole model).
    """

    sigma_m: float
    sigma_source: str
    stats: PairStats
    dissimilarity: Dissimilarity
    clustering: Clustering
    poses: BodyPoses
    pairs: tuple[PairMotion, ...]
    structure: Structure
    trajectory: JointTrajectory
    notes: tuple[str, ...] = field(default_factory=tuple)
    sigma_data_m: float | None = None  # the noise the data show (also when one was given); None: not estimable
    noise: Any = None  # identify.noise.NoiseModel (that module imports this one)
