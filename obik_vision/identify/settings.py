"""Settings of identification: every tuned number of its stages, with its unit and its reason.

One small frozen dataclass per stage, gathered in :class:`IdentifySettings`, which
:func:`~obik_vision.identify.pipeline.identify` passes to every stage function (each takes it
as the keyword ``settings``, :data:`DEFAULT_SETTINGS` when not given). The defaults do not
depend on the scene: they are stated on scales the data set themselves (the keypoint noise,
the number of frames, the rank tests' noise level), so a change is for data unlike the
defaults' assumptions (a much noisier camera, a far longer or shorter recording), not for one
mechanism. Change one with :func:`dataclasses.replace`::

    s = IdentifySettings(clustering=ClusteringSettings(min_body_points=6))
    identify(tracks, settings=s)
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field


@dataclass(frozen=True)
class RigiditySettings:
    """The pairwise rigidity test (``rigidity``).

    Attributes
    ----------
    min_shared_frames : int
        Fewest frames two points must be seen together in for their distance to be tested; a
        point short of it with others is excluded (greedily, see ``rigidity.exclude_points``).
        Two: a distance's variance needs two observations (the paper's rule).
    sigma_floor_m : float
        Smallest keypoint noise per axis the tests assume, metres. Positions a metre or two
        from the camera carry rounding near 1e-16 m; on noise-free data a zero sigma would make
        that rounding non-rigid. A micrometre is far below any camera's noise and far above
        rounding.
    """

    min_shared_frames: int = 2
    sigma_floor_m: float = 1e-6


@dataclass(frozen=True)
class NoiseSettings:
    """Keypoint noise estimated from the data (``noise``, and each point's own noise in
    ``rigidity.point_noise``).

    Attributes
    ----------
    min_static_points : int
        Fewest static points (or points with rigid partners) an estimate is made from. Four,
        the smallest group that is a body at all (``clustering.min_body_points``): fewer still
        points are more likely a link that rested than a background.
    min_static_frames : int
        Fewest frames a point must be seen in to count for the static estimate: its temporal
        variance then has at least two degrees of freedom per axis, so one pair of close
        observations does not pass for a noise-free point.
    static_reference_quantile : float
        Quantile of the points' temporal variances taken as the variance of a still point
        (0.1: the least-moving tenth), which holds whenever a tenth of the points or more are
        on the static background.
    static_spread : float
        A point is static when its temporal variance is within this factor of that reference
        (a variance ratio). Static points scatter by the noise alone, which differs from point
        to point by a few times (depth, texture, distance); moving points scatter by
        centimetres, orders of magnitude more.
    noise_quantile : float
        Quantile of the static points' variances taken as sigma^2. Image tracks are not equally
        noisy: a high quantile keeps the rigidity test from calling a noisier-than-typical
        point non-rigid.
    pair_noise_quantile : float
        Quantile over points of half the variance of each point's ``partner_rank``-th most
        rigid distance, taken as sigma^2 when the noise is estimated from rigid distances.
        Higher than ``noise_quantile``: this estimate also sees the moving links' points,
        which jitter more than the background's, and it must cover them.
    misstated_ratio : float
        A noise given that is this many times larger or smaller than the data's estimate is
        replaced by it, with a warning: the estimate is within a factor of about 1.5 of the true
        noise (a high quantile over points), so a factor of 2 leaves room for that, while a
        noise stated 5 times too large or too small changes the rank tests' verdicts.
    partner_rank : int
        The rigid partner a point's own noise is read from: its k-th most rigid distance. A
        point of a body of ``clustering.min_body_points`` (4) has 3 partners whose distance
        varies by the two points' noise alone.
    min_depth_ratio : float
        The noise is fitted against depth (``noise.depth_noise``) only where the static points'
        farthest is this many times their nearest: a depth camera's error, growing as z^2, then
        grows by 1.44 times or more across them, which the variances of a few dozen points show.
    min_depth_growth : float
        The fit is taken (each point then tested on the noise at its depth) only where the noise
        it gives grows by this factor or more across the static points: points equally noisy at
        every depth fit a small growth by chance (their variances scatter by texture and by
        their few frames), 1.1 times or so, which would only reshuffle the tests.
    depth_fit_trim : float
        Static points whose variance is beyond this many times the depth fit's at their depth are
        left out of the next fit (three rounds): a link that barely moved passes for static, its
        variance its motion's. A static point's variance over 20 frames or more is within 2 times
        its noise's, and image tracks' points differ by a few times (texture): 4 keeps them.
    jitter_ratio : float
        A body that holds still jitters as a whole where its pose scatters from frame to frame
        by this many times what its points' noise predicts (``attach.body_jitter``); the excess
        is then added to the noise of its relative poses. Pure noise reads 1 within a few
        percent over a few dozen frames; the rank tests' own margin (``joints.rank_factor``) is
        2, so a jitter above 1.5 is where they begin to see it as motion.
    """

    min_static_points: int = 4
    min_static_frames: int = 3
    static_reference_quantile: float = 0.1
    static_spread: float = 30.0
    noise_quantile: float = 0.75
    pair_noise_quantile: float = 0.9
    misstated_ratio: float = 2.0
    partner_rank: int = 3
    min_depth_ratio: float = 1.2
    min_depth_growth: float = 1.5
    depth_fit_trim: float = 4.0
    jitter_ratio: float = 1.5


@dataclass(frozen=True)
class OutlierSettings:
    """Wrong observations found before clustering (``outliers``, see ``identify.robust``).

    Attributes
    ----------
    max_frames : int
        Frames (evenly spaced) a pair's distance mode is taken over: the mode needs a few dozen
        values, and the work grows with N^2 times this.
    mode_fraction : float
        Fraction of a pair's co-visible frames its mode interval holds. A quarter: a rigid pair's
        clean frames form that peak while a quarter or more of them are clean for both points,
        which holds up to half of all observations wrong (0.5^2).
    min_frames : int
        Fewest sampled co-visible frames for a pair's mode: its quarter must be five values or
        more, or the shortest interval is narrow by chance.
    partners : int
        Smallest-scale partners each observation is judged against ...
    partner_scale_ratio : float
        ... those of them whose scale is at most this many times the ``min_agree``-th smallest
        (one small by chance sets no bound): a body's own pairs have scales within a factor of
        about 1.5 of each other (the noise and the wrong observations of two points), a pair
        across a joint several times more ...
    partner_support_ratio : float
        ... and whose support (the fraction of frames at the mode) is at least this fraction of
        the best's: a body's own pairs hold their mode wherever both points are right, a pair
        across a joint only while the joint rests ...
    min_agree : int
        ... of which this many, seen in the frame, must be at their mode distance: three distances
        fix a point relative to a body (up to a mirror image), and with 35% of observations wrong
        a point has three clean partners of eight in all but a few frames in a hundred.
    gate : float
        An agreeing distance is within this many of its pair's scale of its mode. Eight: noise
        alone does not go so far, nor do image tracks' distances, which drift by a fraction of a
        pixel as KLT follows them (at five, paper-2r from pixels lost its elbow: 385
        observations of 25,527 set aside, and the elbow's relation was no longer single-DoF).
    band : float
        The values within this many mode-interval widths of the mode are the pair's clean
        ones, whose median absolute deviation is its scale: five, about 3 standard deviations
        where every frame is clean (no truncation to speak of) and 8 where two fifths are.
    max_rejected_fraction : float
        A point whose observations disagree with its partners in more than this fraction of the
        frames it is judged in is not judged: its partners are not its body. Three quarters:
        with 35% of observations wrong, a right one of a body of six loses a quarter of its
        frames to its partners' wrong ones, so half of a point's frames can go.
    """

    max_frames: int = 150
    mode_fraction: float = 0.25
    min_frames: int = 20
    partners: int = 8
    partner_scale_ratio: float = 2.0
    partner_support_ratio: float = 0.7
    min_agree: int = 3
    gate: float = 8.0
    band: float = 5.0
    max_rejected_fraction: float = 0.75


@dataclass(frozen=True)
class ClusteringSettings:
    """Agglomerative clustering into rigid bodies (``clustering``).

    Attributes
    ----------
    threshold : float
        Where the dendrogram is cut on the family-wise surprise scale (-log10 of a pair's
        chi-square p-value less log10 of the number of pairs): a pair of one body crosses 2
        with probability 1% over the whole scene, whatever its size or length.
    min_body_points : int
        Smallest group of points kept as a body: fewer cannot give a reliable pose (the
        paper's rule).
    min_core_frames : int
        Points seen in fewer frames (or in fewer than ``core_fraction`` of the best-seen
        point's) join a body after the dendrogram is cut, not while it is built: seen
        together in a few frames, a pair barely moves, passes the rigidity test whichever
        bodies its points are on, and under complete linkage one such point can keep the two
        halves of its true body apart.
    core_fraction : float
        The same bound relative to the best-seen point's frames, so that it grows with the
        recording.
    min_attach_pairs : int
        Tested pairs with a body's well-seen points that a point seen too little needs to join
        that body: distances to three points fix a point relative to a body (up to a mirror
        image), while a point on another body turning about the line through two of them keeps
        its distances to those two.
    """

    threshold: float = 2.0
    min_body_points: int = 4
    min_core_frames: int = 10
    core_fraction: float = 0.2
    min_attach_pairs: int = 3


@dataclass(frozen=True)
class PoseSettings:
    """Per-frame body poses (``poses``).

    Attributes
    ----------
    min_points : int
        Fewest points a frame's pose is fitted to: three points off a line fix a rigid
        motion. Also what a frame's points must number to decide joint values without a pose
        (``values``).
    min_spread_m : float
        The second principal spread of a frame's points (RMS distance from their best line),
        metres, below which they are collinear and rotation about their line is free. A
        geometric test, independent of the noise (``max_rot_std_rad`` is the one that scales
        with it).
    max_rot_std_rad : float
        Predicted rotation standard deviation (worst axis: sigma over the root of the points'
        smallest principal inertia), radians, beyond which a frame's pose is not used. About
        17 degrees: a pose that uncertain says next to nothing of a joint's axis, and would
        weigh in the rank tests through a noise model (first order in the rotation error) that
        no longer holds there.
    gpa_rounds : int
        Generalised Procrustes rounds refining each body's reference shape: the first fills
        in the points hidden in the reference frame, the next average the noise over every
        frame; further rounds move the shape by much less than the noise.
    robust_min_points : int
        Fewest points a frame's fit judges (see ``poses``'s robust fits): with fewer, a
        three-point fit explains too many of them exactly to tell a stray one.
    robust_hypotheses : int
        Three-point fits tried a frame: with a third of a body's points off it, 32 draws all
        miss a clean triple once in 10^5 frames.
    robust_gate : float
        An observation is off its body's pose beyond this many times the body's typical
        (median) residual: 7.7 sigma for Gaussian noise in 3D.
    """

    min_points: int = 3
    min_spread_m: float = 1e-3
    max_rot_std_rad: float = 0.3
    gpa_rounds: int = 3
    robust_min_points: int = 6
    robust_hypotheses: int = 32
    robust_gate: float = 5.0


@dataclass(frozen=True)
class JointSettings:
    """Relative motion of pairs of bodies: how many DoF, which joint (``joints``).

    Attributes
    ----------
    rank_factor : float
        The rank threshold on the noise-whitened scale is ``rank_factor (sqrt(K) + sqrt(3))``
        for K frames: pure noise in a 3 x K matrix has its largest singular value near
        ``sqrt(K) + sqrt(3)``; twice that leaves room for noise heavier than predicted, while
        a real DoF's singular value grows with its motion.
    near_factor : float
        A relation tested as 2 or more DoF whose second rotation singular value (and its
        pivot's, where tested) is under this many thresholds is near a revolute joint, and
        is also fitted whole as one (``joints.near_revolute``): a link whose few points, or a
        few wrong ones among them, tilt its poses by a degree or two misses by less than that.
    min_pair_frames : int
        Fewest frames with both poses for a relation to be tested; with fewer it is reported
        as 2 or more DoF (untested): a rank of a 3 x K matrix needs K well above 3.
    by_evidence : bool
        Decide each relation's type by evidence (``identify.evidence``: rigid, prismatic and
        revolute fitted and compared by BIC) instead of by the ranks, which need the noise:
        for pose trajectories, whose points are exactly rigid and show no noise of their own.
    by_ranks : bool
        Where the noise is known (keypoint tracks), the type by the rank tests alone, the rule
        before evidence (``evidence.noise_evidence``) decided it; for comparison.
    """

    rank_factor: float = 2.0
    near_factor: float = 2.0
    min_pair_frames: int = 5
    by_evidence: bool = False
    by_ranks: bool = False


@dataclass(frozen=True)
class EvidenceSettings:
    """The joint type by evidence (``evidence``, see ``identify.evidence``).

    Attributes
    ----------
    outlier_factor : float
        A frame whose RMS residual under the better single-DoF fit is beyond this many times its
        median over frames is set aside (a pose jump): five, as the other outlier bounds.
    decisive_bic : float
        The best model's BIC must beat the next one's by this much, or the evidence does not
        decide: 10, "very strong" evidence on Kass and Raftery's scale (a likelihood ratio of
        about 150).
    max_points : int
        The fits of a keypoint relation (``evidence.noise_evidence``) use at most this many of
        the child's points, evenly spread over its list: its pose, not its points, carries the
        motion, and 24 span a body as well as 1000 at a fortieth of the cost.
    arc_chi2 : float
        Where the noise is known, a revolute fit that the BIC does not decisively prefer to a
        prismatic one is in doubt only if its likelihood ratio over the line is beyond this
        (chi-square of its 2 more parameters at 1%): otherwise the arc is the line's limit, a
        pivot far away turning by what the noise hides, and the joint prismatic.
    """

    outlier_factor: float = 5.0
    decisive_bic: float = 10.0
    max_points: int = 24
    arc_chi2: float = 9.21


@dataclass(frozen=True)
class AttachSettings:
    """After clustering (``attach``, the pipeline's ``robust`` steps): each body's own noise,
    fragments of one body joined, points attached by motion, outliers set aside.

    Attributes
    ----------
    body_noise_quantile : float
        Quantile over frames of the per-frame variance of a body's pose fits taken as its
        noise: image tracks have heavier tails than Gaussian, so the median would call the
        body's worse frames outliers, and the maximum would take one bad frame for its noise.
    min_attach_frames : int
        Fewest frames a point must share with a body's poses to be tested against its motion:
        a track seen in fewer barely moved while seen and fits several bodies alike.
    attach_noise_factor : float
        A point joins a body when its RMS residual under the body's motion is within this many
        times the body's noise per axis (a three-sigma bound) ...
    attach_decisive : float
        ... and the next body's mean squared residual is at least this many times larger (a
        ratio of variances): a point two bodies explain about as well is left out.
    merge_min_rotation_rad : float
        Rotation (peak to peak of the rotation vector, any axis), radians, that one of two
        clusters must make relative to the camera while both were seen ...
    merge_min_translation_m : float
        ... or translation of its centroid, metres, for a rigid verdict between them to count
        as evidence that they are one body: two links that did not move while seen together
        are rigid to each other too. Both well beyond the noise of a pose and well below a
        joint's excitation.
    merge_max_displacement_m : float
        Two clusters whose relative displacement at the child's points (RMS over its points)
        stays below this, metres, in ``merge_quantile`` of the frames both were seen, are one
        body whatever the rank tests say: a tracker's drift of a millimetre or so over a
        recording looks jointed to a test on white noise, while a joint moves its points by
        centimetres.
    merge_min_frames : int
        Fewest frames both clusters were seen in for that drift test to be made.
    merge_quantile : float
        Quantile over frames of that displacement: a few poses of a small fragment are off.
    merge_rounds : int
        Rounds of joining fragments (each with the poses and pairs found again); one round
        joins every pair found compatible, the next ones what the joined poses reveal.
    min_pose_frames : int
        A cluster with a pose in fewer frames is dissolved: its points were never seen enough
        at once to fix its motion (its points may still attach by motion).
    fragment_rms_m : float
        A new group whose points follow an older or larger body's motion to within this RMS
        residual (metres, median over its points) is a fragment of it (tracks drifting by a
        millimetre or two on a face that turns away); a body of its own is centimetres off
        every other body's motion ...
    fragment_own_factor : float
        ... unless that body explains it this many times worse than its own noise and a
        single DoF joins the two: a small link turning little about an axis near its points
        stays within ``fragment_rms_m`` of its parent's motion yet follows its own to its
        noise, which a fragment, drifting with its body, does not.
    outlier_factor : float
        An observation is set aside when its residual under its body's motion is beyond this
        many times the larger of the body's noise (in 3D) and the point's own typical
        residual; a member whose typical residual is beyond it is set aside from its body.
        Five sigma: noise alone goes that far in no recording of any length.
    leave_out_rounds : int
        At most this many members per body are judged against the body fitted without them,
        one at a time (the worst first): a member drags the poses it is judged by and inflates
        the noise its bound is made of, so a bad one can pass the plain test.
    leave_out_gate : float
        A member is judged without itself only when its typical residual is this many times
        its peers' median: a member that does not stand out is not what inflated the noise.
    peel_rounds : int
        Rounds of clustering the points no body took on their own; each round may find the
        bodies whose tracks were all too short for the one before.
    """

    body_noise_quantile: float = 0.75
    min_attach_frames: int = 5
    attach_noise_factor: float = 3.0
    attach_decisive: float = 10.0
    merge_min_rotation_rad: float = math.radians(5.0)
    merge_min_translation_m: float = 0.02
    merge_max_displacement_m: float = 0.003
    merge_min_frames: int = 10
    merge_quantile: float = 0.8
    merge_rounds: int = 3
    min_pose_frames: int = 5
    fragment_rms_m: float = 0.005
    fragment_own_factor: float = 3.0
    outlier_factor: float = 5.0
    leave_out_rounds: int = 3
    leave_out_gate: float = 3.0
    peel_rounds: int = 3


@dataclass(frozen=True)
class StructureSettings:
    """The choice of parents by the whole model's fit (the pipeline's ``decide_parents``).

    Attributes
    ----------
    parent_rms_ratio : float
        A tree whose refined RMS keypoint residual is this many times the best tree's or more
        is rejected and its relations no other tree uses are ruled out. A wrong parent leaves
        residuals several times larger than the right one (a joint's motion cannot be
        reproduced); trees within 20% of each other are equally plausible, and the pairwise
        tests' choice stands.
    max_trees : int
        The spanning trees of the single-DoF relations are each fitted whole when the
        relations form cycles and there are at most this many; with more, none is (each costs
        a full refinement).
    max_rms_factor : float
        Identification says it cannot decide where a body's pose fits leave its points this many
        times their 3D noise RMS, and this many times the best-fitting body's, or more in the
        median frame: a body leaves about one, one mixing links' points tens.
    max_rejected_fraction : float
        ... or where its robust pose fits (``poses``) set aside this fraction of its points or
        more in the median frame: they fit the largest group of points that move as one, and
        leave the rest out, so that a body mixing two links' points leaves small residuals on
        the fit's inliers. The wrong observations that reach the pose fits are a few percent
        of a frame's, spread over frames; a mixed body's minority is there in every frame.
    """

    parent_rms_ratio: float = 1.2
    max_trees: int = 8
    max_rms_factor: float = 5.0
    max_rejected_fraction: float = 0.25


@dataclass(frozen=True)
class ValueSettings:
    """Joint values and the maximum-likelihood refinement (``values``).

    Attributes
    ----------
    max_nfev : int
        Residual evaluations allowed to the refinement's solver (scipy's ``least_squares``);
        from the closed-form start it converges in a handful to a few dozen.
    max_refine_points : int
        Best-seen points per body carried in the refinement; the rest follow in closed form.
        A body's motion is pinned by its points' noise over the root of their number: past a
        few dozen, more points add little precision and much to the problem's size.
    gap_grid_steps : int
        Grid points over a full turn for each missing revolute joint when a frame without a
        closed-form value is started from its own points: 72, every 5 degrees, half of
        ``ambiguous_rad``, so that each of two answers that far apart has a grid point near it.
    ambiguous_rad : float
        In such a frame, values this far (radians, in any joint) from the grid's best ...
    ambiguous_chi2 : float
        ... that explain the frame's points within this many sigma^2 of the best's cost leave
        the frame's values undecided, and they are not reported. Nine sigma^2 is a three-sigma
        difference; 10 degrees is well beyond the refinement's precision wherever a frame does
        decide its values.
    robust_gate : float
        After the refinement, an observation this many times the bodies' median residual (3D)
        off the fitted motion is set aside and the refinement runs again without it: 7.7 sigma
        for Gaussian noise, never reached by clean data, while a wrong observation left in
        pulls every joint value its body carries.
    robust_rounds : int
        Times at most the refinement is run again so: a stray track pulls its body's first fit
        towards itself, and the second fit, without it, shows what the first hid.
    """

    max_nfev: int = 50
    max_refine_points: int = 32
    gap_grid_steps: int = 72
    ambiguous_rad: float = math.radians(10.0)
    ambiguous_chi2: float = 9.0
    robust_gate: float = 5.0
    robust_rounds: int = 2


@dataclass(frozen=True)
class TrackletSettings:
    """Long recordings, made of many short tracklets (``tracklets``, see ``identify.tracklets``).

    Attributes
    ----------
    long_frames : int
        Recordings of more frames go through windows; up to it, every pair of points is tested
        over the whole recording (the paper's rule). Over a long recording image tracks live a
        small part of it each, most pairs never share a frame, and the whole-recording test
        drops them; its cost also grows as N^2 T.
    window_frames : int
        Frames of one window: long enough for every joint of an excited mechanism to move well
        beyond the noise (the 100 frames of a short recording suffice), short enough for many
        tracklets to live through most of it.
    step_frames : int
        Frames between the starts of consecutive windows: half a window, so that every frame
        is in two windows and a tracklet of half a window's life lies wholly in one.
    min_frames : int
        Frames a tracklet must be seen in within a window to be clustered there (the
        clustering's own ``min_core_frames``: fewer barely move).
    window_points : int
        Tracklets tested per window, the best-seen first: the test costs n^2 W in a window,
        and a few hundred points find the bodies' motions; every other tracklet then joins the
        body whose motion explains it (``attach``'s rule, see ``identify.tracklets``).
    min_link_points : int
        Tracklets two clusters of overlapping windows must share to be chained into one body:
        more than one, so that a single tracklet put on the wrong body in one window (one near a
        joint's axis, on both bodies at once) joins nothing.
    pose_points : int
        Tracklets per body and frame carried into the poses, joints and values, the longest
        first: a pose's noise falls as one over the square root of its points, so past a few
        dozen more points change little, while all of N tracklets over T frames cost N T.
    min_chain_windows : int
        Windows whose clusters a chain must hold to be a body. Windows overlap by half, so a
        body seen through an overlap on tracklets that live across it is found in both and
        chained; a cluster that a single window alone finds is a chance group as often, a few
        points near a joint's axis whose two bodies barely moved apart in that window.
    vet_rounds : int
        Times the working set is judged by its motion and its poses fitted again
        (``identify.tracklets.vetted``): each round's poses, freed of the tracklets that bent
        them, tell the next ones apart better; it stops where a round moves none.
    vet_false_alarm : float
        Chance that noise alone puts a tracklet of the working set beyond the bound that sets
        it aside there (it is judged again with the rest, by ``attach``'s looser rule).
    """

    long_frames: int = 450
    window_frames: int = 150
    step_frames: int = 75
    min_frames: int = 10
    window_points: int = 400
    min_link_points: int = 3
    pose_points: int = 64
    min_chain_windows: int = 2
    vet_rounds: int = 6
    vet_false_alarm: float = 1e-3


@dataclass(frozen=True)
class IdentifySettings:
    """Knobs of identification, stage by stage; the defaults are scene-independent.

    Attributes
    ----------
    robust : bool
        For image tracks (``attach``): each pair tested against its two points' own noise; each
        body's noise measured from its own fits; fragments of one body joined; observations no
        body's motion explains set aside and the whole found again; the points left out attached
        to the body whose motion explains them, and bodies sought among those still left.
        On keypoints that are equally noisy and all seen long (the paper's setting) it changes
        little.
    refine : bool
        Run the maximum-likelihood refinement of the joints and their values (``values``);
        without it the closed-form values are reported.
    rigidity, noise, outliers, clustering, poses, joints, evidence, attach, structure, values, tracklets
        The settings of each stage (:class:`RigiditySettings`, :class:`NoiseSettings`, ...).
    """

    robust: bool = True
    refine: bool = True
    rigidity: RigiditySettings = field(default_factory=RigiditySettings)
    noise: NoiseSettings = field(default_factory=NoiseSettings)
    outliers: OutlierSettings = field(default_factory=OutlierSettings)
    clustering: ClusteringSettings = field(default_factory=ClusteringSettings)
    poses: PoseSettings = field(default_factory=PoseSettings)
    joints: JointSettings = field(default_factory=JointSettings)
    evidence: EvidenceSettings = field(default_factory=EvidenceSettings)
    attach: AttachSettings = field(default_factory=AttachSettings)
    structure: StructureSettings = field(default_factory=StructureSettings)
    values: ValueSettings = field(default_factory=ValueSettings)
    tracklets: TrackletSettings = field(default_factory=TrackletSettings)


DEFAULT_SETTINGS = IdentifySettings()
