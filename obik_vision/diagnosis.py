"""Why a body could not be identified, said in words from the tracks alone (no ground truth).

:func:`diagnose` reads an identification and its tracks and names what limits it, each in one
line for the CLI, model.json and the report:

- moving tracks left out of every body: "a region moving with N tracks only"; and those of
  them that live where a moving body has no pose, most likely its own tracked anew: "body B has
  no pose in N frames; ... likely its own";
- a moving body with few tracks a frame (a pose needs three points, an estimate many more);
- a body narrow in the image: "body B is Z px wide in the image" (tracks cannot be spaced on it);
- a joint that barely moved: "joint J moved X degrees: excite it more".

Four findings make the model incomplete
(:attr:`~obik_vision.identify.types.Structure.incomplete`), and a user then must not take it
as the whole mechanism:

- a joint that barely moved (its type decided on motion within a few times the noise);
- a moving body no joint explains;
- moving tracks in no body, beyond those a body's gap claims, that follow no body's motion:
  "N moving tracks ... follow no body's motion: a moving part is missing from the model";
- depth that moved where no body's motion carries it (the tracks' coarse depth images,
  :mod:`obik_vision.tracking.depth_cells`): a part with no corners to track, which leaves no
  track at all to be left out.

The moving region's note alone is not one of them: image tracks of data/'s five mechanisms,
identified right, all leave 18-62 moving tracks out of every body, most of them a body's own
tracks in frames where it has no pose (on paper-2r, 20 of the first link's, checked against
the simulator's body ids). The other findings weaken a body's estimate, not the structure.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import cv2
import numpy as np

from obik_vision.identify.attach import body_noise, motion_residuals
from obik_vision.identify.settings import DEFAULT_SETTINGS
from obik_vision.identify.types import Identification
from obik_vision.tracks import Tracks

# A track "moves" when its image position spans more than this over its life.
MOVING_PX = 3.0
# Fewest tracks a frame on a body for its pose to be estimated well (three make a pose).
MIN_TRACKS_PER_FRAME = 6.0
# A body narrower than this in the image holds too few well-spaced corners (the 12 px).
MIN_WIDTH_PX = 12.0
# Fewest tracks seen at once for a group to be taken as a body's (a pose needs three points).
MIN_GROUP = 4
# A track no body's motion explains to within this many times the body's noise is on none of
# them; this many such tracks (two bodies' worth) are a moving part the model lacks. Image
# tracks of data/'s five mechanisms and of a random one, identified right, leave 0-3 such
# tracks; four random mechanisms missing a link, 9-48 (the notes on issue #15).
UNEXPLAINED_FACTOR = 10.0
MISSING_TRACKS = 2 * DEFAULT_SETTINGS.clustering.min_body_points
# Depth cells are compared this many frames apart: over one frame a link moves relative to its
# parent by millimetres, within a cell's tolerance, and a missing link is carried by its parent's
# motion as well as by its own.
DEPTH_LAG_FRAMES = 10
# A cell's depth matches a body's motion within this, plus this many times the noise of a
# difference of two of the camera's depths.
DEPTH_TOL_M = 0.02
DEPTH_NOISE_SIGMAS = 5.0
# ... and this many times the uncertainty of the two poses' rotation, times the distance to the
# body's points seen
DEPTH_POSE_SIGMAS = 3.0
# A part is missing where a blob of this many cells moved unexplained, in at least this many of
# the frames judged and this share of them. Random mechanisms that lack a link the tracker left
# bare: 18 of 34, 40 of 88 and 28 of 90 frames; data/'s five mechanisms and a random one,
# identified from pixels: 0 (the notes on issue #15).
DEPTH_BLOB_CELLS = 4
DEPTH_MIN_FRAMES = 5
DEPTH_MIN_SHARE = 0.1
# Least motion of a joint for its axis and values to stand out of the noise.
MIN_TURN_RAD = np.radians(10.0)
MIN_TRAVEL_M = 0.01


@dataclass(frozen=True)
class Diagnosis:
    """What limits an identification: every finding in words (``notes``), and those of them
    that make the model incomplete (``incomplete``, a subset; see the module)."""

    notes: tuple[str, ...]
    incomplete: tuple[str, ...]


def diagnose(ident: Identification, tracks: Tracks) -> Diagnosis:
    """The findings of the module docstring; none when nothing stands out."""
    labels = ident.clustering.labels
    st = ident.structure
    notes, incomplete = [], []

    def finding(text: str, against_structure: bool = False) -> None:
        notes.append(text)
        if against_structure:
            incomplete.append(text)

    moving_px = _pixel_span(tracks) > MOVING_PX
    left_out = (labels < 0) & moving_px
    if left_out.sum() >= 3:
        per_frame = tracks.visible[left_out].sum(axis=0)
        finding(
            f"a region moving with {int(left_out.sum())} tracks only ({per_frame.mean():.1f} a frame, too few or "
            "too short-lived to form a body): a moving part may be missing; film it closer or longer"
        )
        # each body's noise in the model identification's tests used (its points' noise at their
        # depth, where it grows with depth), one sigma where it made none
        noise = body_noise(ident.poses, ident.sigma_m if ident.noise is None else ident.noise, DEFAULT_SETTINGS)
        spans, rest = _unposed_spans(ident, tracks, left_out, noise)
        for text in spans:
            finding(text)
        unexplained = _unexplained(ident, tracks, rest, noise)
        if len(unexplained) >= MISSING_TRACKS:
            finding(
                f"{len(unexplained)} moving tracks, each seen in {DEFAULT_SETTINGS.attach.min_attach_frames} frames "
                f"or more, follow no body's motion (none within {UNEXPLAINED_FACTOR:g} times its noise): a moving "
                "part is missing from the model; film it closer, slower or longer",
                True,
            )
    depth = _unexplained_depth(ident, tracks)
    if depth is not None:
        finding(depth, True)
    for b in range(ident.clustering.n_bodies):
        if b in st.static_bodies:
            continue
        mine = labels == b
        per_frame = tracks.visible[mine].sum(axis=0)
        seen = per_frame[per_frame > 0]
        if len(seen) and np.median(seen) < MIN_TRACKS_PER_FRAME:
            finding(f"body {b + 1} moves with {int(mine.sum())} tracks only ({np.median(seen):.0f} a frame)")
        width = _width_px(tracks, mine)
        if np.isfinite(width) and width < MIN_WIDTH_PX:
            finding(f"body {b + 1} is {width:.0f} px wide in the image: film it closer or with a narrower lens")
    for j, joint in enumerate(st.joints):
        values = ident.trajectory.values[:, j]
        if not np.isfinite(values).any():
            continue
        moved = float(np.nanmax(values) - np.nanmin(values))
        if joint.type == "revolute" and moved < MIN_TURN_RAD:
            finding(f"joint {j + 1} (revolute) moved {np.degrees(moved):.1f} degrees: excite it more", True)
        elif joint.type == "prismatic" and moved < MIN_TRAVEL_M:
            finding(f"joint {j + 1} (prismatic) moved {1000 * moved:.1f} mm: excite it more", True)
    for b in st.unidentified:
        finding(f"body {b + 1} moves but no 1-DoF joint to another body explains its motion", True)
    return Diagnosis(tuple(notes), tuple(incomplete))


def _unexplained_depth(ident: Identification, tracks: Tracks) -> str | None:
    """The finding that depth moved where no body's motion carries it, or None (and where the
    tracks hold no depth cells).

    For frames k - ``DEPTH_LAG_FRAMES`` and k where every moving body has a pose: a cell whose
    depth changed is explained when some moving body's motion between the two frames takes its
    point of the first frame onto the depth seen in the second, or its point of the second back
    onto the first's (the background a link uncovers, and the link that covers it, are each the
    link's point in one of the two frames). The largest unexplained blob of each frame counts.
    """
    cells, c = tracks.depth_cells, tracks.depth_cell_px
    if cells is None or len(cells) <= DEPTH_LAG_FRAMES:
        return None
    st, poses, labels = ident.structure, ident.poses, ident.clustering.labels
    moving = [b for b in range(ident.clustering.n_bodies) if b not in st.static_bodies]
    noise = float(tracks.meta.get("tracker", {}).get("depth_noise_per_m", 0.0))
    K = tracks.intrinsics
    gh, gw = cells.shape[1:]
    v, u = np.mgrid[0:gh, 0:gw]
    middle = (np.stack([u, v], axis=-1) + 0.5) * c  # each cell's centre, pixels

    def lands(z_from: np.ndarray, M: np.ndarray, z_to: np.ndarray, tol: np.ndarray, turn: float, at) -> np.ndarray:
        X = K.backproject(middle, z_from)
        Y = X @ M[:3, :3].T + M[:3, 3]
        # a pose's rotation is uncertain by ``turn`` (rad): a point this far from the body's points
        # lands that much times as far off (a link seen by a few points at one end)
        tol = tol + turn * np.linalg.norm(X - at, axis=-1)
        g = np.floor(K.project(Y) / c)  # (NaN where no point or behind the camera: not inside)
        gu, gv = g[..., 0], g[..., 1]
        with np.errstate(invalid="ignore"):
            inside = (gu >= 0) & (gu < gw) & (gv >= 0) & (gv < gh)
        seen = np.full((gh, gw), np.nan)
        seen[inside] = z_to[gv[inside].astype(int), gu[inside].astype(int)]
        # it lands on the depth seen there, or where nothing is known (out of view, an edge cell:
        # no evidence either way). Not behind what is seen: that let a link missing from the
        # model pass as hidden (3 random mechanisms missing one: 28-40 frames of 34-90 flagged
        # without that allowance, 0-5 with it)
        with np.errstate(invalid="ignore"):
            return (np.abs(seen - Y[..., 2]) <= tol) | ~np.isfinite(seen)

    judged, hits = 0, []
    for k in range(DEPTH_LAG_FRAMES, len(cells)):
        j = k - DEPTH_LAG_FRAMES
        if not all(poses.valid[j, b] and poses.valid[k, b] for b in moving):
            continue
        judged += 1
        a, z = cells[j].astype(np.float64), cells[k].astype(np.float64)
        tol = DEPTH_TOL_M + DEPTH_NOISE_SIGMAS * np.sqrt(2.0) * noise * np.square(np.nan_to_num(z))
        with np.errstate(invalid="ignore"):
            changed = np.abs(z - a) > tol
        if not changed.any():
            continue
        explained = np.zeros_like(changed)
        for b in moving:
            M = poses.T_cam_from_ref[k, b] @ np.linalg.inv(poses.T_cam_from_ref[j, b])
            turn = DEPTH_POSE_SIGMAS * float(np.hypot(poses.rot_std_rad[j, b], poses.rot_std_rad[k, b]))
            mine = labels == b
            at_j, at_k = (np.nanmean(tracks.positions[mine & tracks.visible[:, f], f], axis=0) for f in (j, k))
            explained |= lands(a, M, z, tol, turn, at_j) | lands(z, np.linalg.inv(M), a, tol, turn, at_k)
        n, _, stats, centres = cv2.connectedComponentsWithStats((changed & ~explained).astype(np.uint8), connectivity=8)
        if n > 1:
            i = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
            if stats[i, cv2.CC_STAT_AREA] >= DEPTH_BLOB_CELLS:
                hits.append((k, int(stats[i, cv2.CC_STAT_AREA]), (centres[i] + 0.5) * c))
    if len(hits) < max(DEPTH_MIN_FRAMES, DEPTH_MIN_SHARE * judged):
        return None
    k, size, (pu, pv) = max(hits, key=lambda h: h[1])
    return (
        f"the depth image moves where no body's motion carries it, in {len(hits)} of the {judged} frames judged "
        f"(at most {size} cells of {c} px, about pixel ({pu:.0f}, {pv:.0f}) in frame {k}): a moving part is missing "
        "from the model, likely too plain or too small to track; give it texture or film it closer"
    )


def _unposed_spans(
    ident: Identification, tracks: Tracks, left_out: np.ndarray, noise: np.ndarray
) -> tuple[list[str], np.ndarray]:
    """For each moving body, the moving tracks in no body that live where it has no pose: most
    of their frames there, ``MIN_GROUP`` of them seen at once. A link whose tracks all ended
    (it turned its face away, blurred) and which was tracked anew is two groups of tracks that
    never meet; no rigidity test joins them, and the later group is left out while the body
    has no pose. Each left-out track is counted for one body; ``noise`` (B,) is each body's
    (``attach.body_noise``). Returns the notes and the left-out tracks no body claimed (N,) bool."""
    st, valid = ident.structure, ident.poses.valid
    free = left_out.copy()
    out = []
    for b in range(ident.clustering.n_bodies):
        joint = next((j for j in st.joints if j.child == b + 1), None)
        if b in st.static_bodies or valid[:, b].all() or joint is None:
            continue
        gap = ~valid[:, b]
        seen = tracks.visible[free]
        mine = np.flatnonzero(free)[(seen & gap).sum(axis=1) > 0.5 * seen.sum(axis=1)]
        mine = mine[_follows_joint(ident, tracks, mine, joint, noise[b])]
        at_once = tracks.visible[mine].sum(axis=0)
        if len(mine) == 0 or at_once.max() < MIN_GROUP:
            continue
        free[mine] = False
        frames = np.flatnonzero(gap & (at_once > 0))
        out.append(
            f"body {b + 1} has no pose in {int(gap.sum())} frames; in {len(frames)} of them (frames {frames[0]}-"
            f"{frames[-1]}) {len(mine)} moving tracks in no body are seen, up to {int(at_once.max())} at once: "
            "likely its own, tracks of it that never meet its others, which no rigidity test can join "
            "(identification does not yet join one body's tracks across such a gap)"
        )
    return out, free


def _follows_joint(ident: Identification, tracks: Tracks, idx: np.ndarray, joint, noise_m: float) -> np.ndarray:
    """(len(idx),) bool: which tracks move as points of the joint's child would, seen from its
    parent: about a revolute axis a point keeps its distance to the axis and its place along
    it; along a prismatic one, its offset across it. Each within ``UNEXPLAINED_FACTOR`` times
    the child's noise (RMS over the frames the parent has a pose), over
    ``attach.min_attach_frames`` frames or more. A body's own tracks do; a missing part's move
    about its own joint, not this one."""
    out = np.zeros(len(idx), bool)
    if joint.parent == 0:
        T = np.broadcast_to(np.eye(4), (tracks.n_frames, 4, 4))
        posed = np.ones(tracks.n_frames, bool)
    else:
        T, posed = ident.poses.T_cam_from_ref[:, joint.parent - 1], ident.poses.valid[:, joint.parent - 1]
    axis = np.asarray(joint.axis, float)
    for i, k in enumerate(idx):
        frames = np.flatnonzero(tracks.visible[k] & posed)
        if len(frames) < DEFAULT_SETTINGS.attach.min_attach_frames:
            continue
        Tk = T[frames]
        p = tracks.positions[k, frames]
        y = np.einsum("tji,tj->ti", Tk[:, :3, :3], p - Tk[:, :3, 3])  # in the parent's reference frame
        if joint.type == "revolute":
            r = y - np.asarray(joint.pivot, float)
            along = r @ axis
            across = np.linalg.norm(r - along[:, None] * axis, axis=1)
            spread = np.sqrt(np.var(along) + np.var(across))
        else:
            across = y - (y @ axis)[:, None] * axis
            spread = np.sqrt(np.var(across, axis=0).sum())
        out[i] = spread <= UNEXPLAINED_FACTOR * noise_m
    return out


def _unexplained(ident: Identification, tracks: Tracks, candidates: np.ndarray, noise: np.ndarray) -> np.ndarray:
    """Indices of the ``candidates`` (N,) bool seen in ``attach.min_attach_frames`` frames or more
    that no body's motion explains: their RMS residual under each body's poses (each at its best
    place on that body, ``attach.motion_residuals``) beyond ``UNEXPLAINED_FACTOR`` times that
    body's noise ``noise`` (B,), or no frames shared with its poses."""
    s = DEFAULT_SETTINGS
    idx = np.flatnonzero(candidates & (tracks.visible.sum(axis=1) >= s.attach.min_attach_frames))
    if len(idx) == 0 or ident.clustering.n_bodies == 0:
        return idx
    rms = np.sqrt(motion_residuals(tracks.positions, tracks.visible, idx, ident.poses, s))
    return idx[(rms > UNEXPLAINED_FACTOR * noise[None]).all(axis=1)]


def _pixel_span(tracks: Tracks) -> np.ndarray:
    """(N,) largest extent of each track's image positions over its visible frames, px."""
    px = np.where(tracks.visible[..., None], tracks.pixels, np.nan)
    with warnings.catch_warnings():  # a track never seen has no extent: all-NaN rows are expected
        warnings.simplefilter("ignore", RuntimeWarning)
        span = np.nanmax(px, axis=1) - np.nanmin(px, axis=1)
    return np.nan_to_num(span, nan=0.0).max(axis=1)


def _width_px(tracks: Tracks, mine: np.ndarray) -> float:
    """A body's width in the image: the median over frames of its tracks' spread across their
    main direction (sqrt(12) times the smaller principal axis's sigma: a uniform strip's width)."""
    widths = []
    for k in range(tracks.n_frames):
        sel = mine & tracks.visible[:, k]
        if sel.sum() < 4:
            continue
        p = tracks.pixels[sel, k].astype(float)
        cov = np.cov((p - p.mean(axis=0)).T)
        widths.append(np.sqrt(12 * max(np.linalg.eigvalsh(cov)[0], 0.0)))
    return float(np.median(widths)) if widths else float("nan")
