"""The keypoint tracker: a class that keeps state across frames, for recordings and live streams.

Per frame: pyramidal KLT from the previous frame with a forward-backward check and a
photometric check; depth sampled robustly at every surviving track (a track whose depth is
rejected, or jumps, ends); where the image holds too few tracks, new FAST corners at a minimum
spacing with ORB descriptors; and a new
corner that matches a lost track (ORB Hamming distance, unambiguous, within a 3D gate of where
the track was last seen) takes that track's index back, as in the paper's data model.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable
from dataclasses import asdict, dataclass, field, replace
from operator import attrgetter

import cv2
import numpy as np

from obik_vision.camera import CameraIntrinsics, FrameSource, RGBDFrame
from obik_vision.features import OrbAtPixels, hamming_rows, ratio_match
from obik_vision.tracking.backproject import DepthSampling, sample_depth
from obik_vision.tracking.depth_cells import cell_px, depth_cells
from obik_vision.tracking.refine import AffineTemplates, RefineSettings
from obik_vision.tracks import DESCRIPTOR_BYTES, Tracks

# around the tracks, for KLT within a region: its 11 px window fits at pyramid levels 0 to 3 (48
# px at 1/8); the coarsest sees OpenCV's reflected border there, the constant-rate prediction the start
KLT_MARGIN_PX = 48
_KLT_CRITERIA = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 30, 0.01)
_RESPONSE = attrgetter("response")  # a keypoint's score (in C: a fifth faster than a generator)


@dataclass(frozen=True)
class TrackerSettings:
    """The tracker's knobs (written into ``tracks.npz``'s meta).

    Attributes
    ----------
    max_tracks : int
        Most live tracks.
    min_distance_px : int
        Least spacing between tracks (new corners keep it from live ones).
    fast_threshold : int
        FAST corner threshold (grey levels).
    redetect_fraction : float
        Detect new corners when live tracks fall below this fraction of ``max_tracks`` ...
    detect_every : int
        ... at most every this many frames (at once when fewer than half are left).
    win_px, levels : int
        KLT window and pyramid levels.
    fb_max_px : float
        Largest forward-backward error.
    photometric_max : float
        Largest mean absolute grey difference between a track's patches in two frames.
    reid_max_hamming : int
        Largest ORB distance (bits of 256) for re-identifying a lost track.
    reid_ratio : float
        Best over second-best distance must be below this.
    reid_gate_m : float
        A lost track comes back only within this 3D distance of where it was last seen.
    reid_max_age : int
        Frames a lost track stays eligible.
    depth_jump_m, depth_jump_factor : float
        A track ends when its depth changes between frames by more than ``depth_jump_m`` plus
        this factor times its image motion (in metres at its depth), both from standing still
        and from its last frame's depth change: an occlusion, not motion.
    view_every : int
        Every this many frames, take each live track's ORB descriptor again (0: never) and keep
        it as one more view of the track when it differs from the last by ``view_min_bits``: a
        turning link's corner looks different later, and the run-time observer finds keypoints
        by any of their views.
    view_min_bits : int
    moving_spacing_px : int
        Least spacing between tracks where the image has moved lately (0, the default: no such
        budget; 4 turns it on): the mechanism's links, however small in the image, get tracks
        as dense as this, while the static background keeps ``min_distance_px``. Off by
        default: on data/'s mechanisms it gives the moving links more, shorter tracks, and a
        model identified from them observes paper-2r at 1.85 / 1.43 times the bound against
        1.29 / 1.29 without (bench_observe), while on small or plain links it gives 3-14 tracks
        a frame against 0.2-2.5, not yet long-lived enough to identify them (bench_general).
    moving_fast_threshold : int
        FAST threshold where the image has moved lately: a plain or faintly textured link's
        few corners are weak.
    sparse_tracks : int
        A moving area is sparse with fewer live tracks than this within 2 cells of the usual
        spacing (a 5 x 5 block of ``min_distance_px`` cells).
    bare_tracks : int
        Where fewer live tracks than this are about a moving area's corner (a plain link's),
        it may be born on a depth edge or crease, and its depth is then the nearer surface's
        (``DepthSampling.near_surface``): the only corners such a link has. Elsewhere edges
        are left alone: a textured surface has better corners, and an edge's include those
        where a link's edge crosses the background's, which slide.
    static_share : float
        New corners on the still background stop once its live tracks are this share of
        ``max_tracks``: the rest of the budget is the moving parts'.
    motion_grey : float
        A pixel has moved when its grey level (smoothed over 5 x 5) changed by this much since
        the last frame, well above the sensor noise ...
    motion_memory : int
        ... within this many frames (a link at rest between moves stays "moving").
    motion_reach_px : int
        How far about a moving pixel the region reaches (a link's interior changes little
        while it moves; its edges do).
    relief_fraction, relief_reach_px : float, int
        With the budget on, a bare moving area's corners are also sought, and followed, in the
        relief image (:meth:`KeypointTracker.relief`): the pixels that stand in front of the
        mean disparity within ``relief_reach_px`` of them by this fraction (3 cm at 1 m; 0: no
        relief image). A plain link's silhouette corners are corners there, as in the grey
        image, but without what lies behind: in grey, a KLT window over a plain link's corner
        is mostly the background's texture, which stands still, and the track stays behind
        (or fails forward-backward) as the link moves; in the relief image the background is
        flat and the link's silhouette is the only structure in the window.
    depth_noise_per_m : float
        The depth camera's RMS error coefficient c, in ``sigma_z = c z^2`` (1/m; 0 for an ideal
        camera): from a camera model (``calib/d435.json``) or measured by
        ``obik-calibrate-noise``. Every depth tolerance (the window's plane, the template's
        plane, the depth jump) is then at least ``depth_noise_sigmas`` times the noise at that
        depth, and the depth is taken from the window's fitted plane, which averages the noise,
        instead of the four nearest pixels.
    depth_noise_sigmas : float
    depth : DepthSampling
    refine : RefineSettings
        Each track's position aligned, each frame, to the patch where it was born (affine warp):
        no drift accumulates (``obik_vision.tracking.refine``).
    """

    max_tracks: int = 300
    min_distance_px: int = 8
    fast_threshold: int = 20
    redetect_fraction: float = 0.9
    detect_every: int = 3
    win_px: int = 11
    levels: int = 4
    fb_max_px: float = 1.0
    photometric_max: float = 20.0
    reid_max_hamming: int = 40
    reid_ratio: float = 0.75
    reid_gate_m: float = 0.12
    reid_max_age: int = 300
    depth_jump_m: float = 0.015
    depth_jump_factor: float = 2.0
    view_every: int = 5
    view_min_bits: int = 24
    moving_spacing_px: int = 0
    moving_fast_threshold: int = 10
    sparse_tracks: int = 6
    bare_tracks: int = 1
    static_share: float = 0.75
    motion_grey: float = 10.0
    motion_memory: int = 30
    motion_reach_px: int = 12
    relief_fraction: float = 0.03
    relief_reach_px: int = 7
    depth_noise_per_m: float = 0.0
    depth_noise_sigmas: float = 4.0
    depth: DepthSampling = field(default_factory=DepthSampling)
    refine: RefineSettings = field(default_factory=RefineSettings)

    def as_dict(self) -> dict:
        return asdict(self)

    def for_depth_noise(self) -> tuple[DepthSampling, RefineSettings]:
        """The depth sampling and template settings with their tolerances widened to the camera's
        depth noise (``depth_noise_per_m``); unchanged for an ideal camera.

        All three tolerances grow with depth squared, as the noise does, so each is compared
        with its coefficient: the window's plane takes the largest deviation of about 36 samples
        (``edge_tol_m`` is peak to peak), the template's plane single pixels.
        """
        c, k = self.depth_noise_per_m, self.depth_noise_sigmas
        if c <= 0:
            return self.depth, self.refine
        depth = replace(self.depth, edge_tol_m=max(self.depth.edge_tol_m, 2 * k * c), fit_depth=True)
        refine = replace(self.refine, plane_tol_m=max(self.refine.plane_tol_m, k * c))
        return depth, refine


@dataclass(frozen=True)
class TrackedFrame:
    """The live tracks after one frame.

    Attributes
    ----------
    index : int
    time_s : float
    ids : (K,) int64, track indices
    pixels : (K, 2) float32, (u, v)
    points_cam : (K, 3) float64, metres; NaN rows where the depth was rejected
    born : (K,) bool, started this frame
    reidentified : (K,) bool, came back this frame after being lost
    lost : (L,) int64, tracks lost this frame
    """

    index: int
    time_s: float
    ids: np.ndarray
    pixels: np.ndarray
    points_cam: np.ndarray
    born: np.ndarray
    reidentified: np.ndarray
    lost: np.ndarray


class KeypointTracker:
    """Tracks keypoints through a stream of RGB-D frames.

    Parameters
    ----------
    intrinsics : CameraIntrinsics
    settings : TrackerSettings
    """

    def __init__(self, intrinsics: CameraIntrinsics, settings: TrackerSettings | None = None) -> None:
        self.intrinsics = intrinsics
        self.settings = settings or TrackerSettings()
        s = self.settings
        self._win = (s.win_px, s.win_px)
        self._orb = OrbAtPixels()
        self._fast = cv2.FastFeatureDetector_create(threshold=self.settings.fast_threshold, nonmaxSuppression=True)
        low = min(s.fast_threshold, s.moving_fast_threshold)
        self._fast_low = cv2.FastFeatureDetector_create(threshold=low, nonmaxSuppression=True)
        # frames since each pixel last moved (saturating at 255), and the last smoothed grey image
        self._still_for: np.ndarray | None = None
        self._moving: np.ndarray | None = None  # this frame's moving_mask, from _still_for
        self._smooth_prev: np.ndarray | None = None
        self._seen_motion = False
        self._motion_reach = cv2.getStructuringElement(cv2.MORPH_RECT, (2 * s.motion_reach_px + 1,) * 2)
        self._depth_settings, refine = s.for_depth_noise()
        self._depth_plane = replace(self._depth_settings, near_surface=False)
        self._templates = AffineTemplates(refine) if refine.enabled else None
        self._prev: np.ndarray | None = None
        self.ids = np.zeros(0, np.int64)
        self.pixels = np.zeros((0, 2), np.float32)
        # by track id: first descriptor, last 3D point (NaN: never seen), last view
        self._desc = np.zeros((0, DESCRIPTOR_BYTES), np.uint8)
        self._last_point = np.zeros((0, 3))
        self._last_view = np.zeros((0, DESCRIPTOR_BYTES), np.uint8)
        self._rate_z = np.zeros(0)  # each track's last change of depth, m a frame (NaN: none yet)
        self._edge = np.zeros(0, bool)  # born on a depth edge or crease (its depth: the nearer surface's)
        self._relief = np.zeros(0, bool)  # followed in the relief image, not the grey one
        self._relief_img: np.ndarray | None = None  # this frame's (with the budget on)
        self._relief_prev: np.ndarray | None = None
        self._fast_relief = cv2.FastFeatureDetector_create(threshold=s.fast_threshold, nonmaxSuppression=True)
        self._moved_at = np.zeros(0, np.int64)  # the last frame each track moved in the image
        self.views: list[tuple[int, np.ndarray]] = []  # (track id, descriptor) along the tracks' lives
        self._lost: dict[int, int] = {}  # id -> frame lost
        self._pts = np.zeros((0, 3))  # last 3D point of each live track (NaN: none)
        self._depth_prev: np.ndarray | None = None  # last depth image (within its region), NaN as 0
        self._depth_spare: np.ndarray | None = None
        self._depth_rect: tuple[int, int, int, int] | None = None  # the region _depth_prev holds
        self._region: tuple[int, int, int, int] | None = None  # the last step's (:meth:`step`)
        self._changed: np.ndarray | None = None  # pixels near a depth change since the last frame
        r = s.refine.radius_px + 3  # a template's reach, and a pixel's rounding
        self._reach = cv2.getStructuringElement(cv2.MORPH_RECT, (2 * r + 1, 2 * r + 1))
        self._pts_prev = np.zeros((0, 3))
        self._uv_prev = np.zeros((0, 2), np.float32)
        self._pred = np.zeros((0, 2), np.float32)  # where the live tracks will be next frame
        self._next_id = 0
        self._frame = -1
        self._last_detect = -(10**9)
        self._opencv_s = 0.0

    @property
    def descriptors(self) -> np.ndarray:
        """(N, 32) uint8: each track's ORB descriptor where it was born, by track id."""
        return self._desc[: self._next_id]

    @property
    def gray(self) -> np.ndarray | None:
        """(H, W) uint8, the last frame's grey image (None before the first)."""
        return self._prev

    @property
    def region(self) -> tuple[int, int, int, int] | None:
        """(x0, y0, x1, y1), pixels: where the last step looked for new corners and depth changes
        (None: the whole image)."""
        return self._region

    def _reserve(self, n: int) -> None:
        """Room for ``n`` track ids in the per-id arrays (doubling)."""
        cap = len(self._desc)
        if n <= cap:
            return
        new = max(n, 2 * cap, 256)
        per_id = (
            ("_desc", 0),
            ("_last_point", np.nan),
            ("_last_view", 0),
            ("_rate_z", np.nan),
            ("_edge", False),
            ("_relief", False),
            ("_moved_at", -(10**9)),
        )
        for name, fill in per_id:
            a = getattr(self, name)
            b = np.full((new,) + a.shape[1:], fill, a.dtype)
            b[:cap] = a
            setattr(self, name, b)

    def _mark_lost(self, ids: np.ndarray) -> None:
        self._lost.update(dict.fromkeys(ids.tolist(), self._frame))

    @property
    def opencv_s(self) -> float:
        """Time spent inside OpenCV calls so far (the speed benchmark's floor)."""
        return self._opencv_s + self._orb.opencv_s + (self._templates.opencv_s if self._templates is not None else 0.0)

    # -- steps ---------------------------------------------------------------------------------
    def step(
        self,
        frame: RGBDFrame,
        *,
        region: tuple[int, int, int, int] | None = None,
        seeds: np.ndarray | None = None,
        seed_radius_px: int = 8,
    ) -> TrackedFrame:
        """Advance to ``frame``; returns the live tracks.

        Parameters
        ----------
        frame : RGBDFrame
        region : (x0, y0, x1, y1) int, pixels, optional
            Where new corners are detected and depth changes looked for (default: the whole
            image); KLT then runs on the images cut to the tracks. A caller that follows only
            part of the scene (the run-time front end, the moving bodies) gives it each frame.
        seeds : (S, 2) float, pixels (u, v), optional
            New corners only within ``seed_radius_px`` (a square) of one of these (default:
            anywhere in the region); the tracker then detects at its usual pace however few
            tracks are live (only the few corners near the seeds are wanted).
        seed_radius_px : int
        """
        s = self.settings
        self._frame = frame.index
        self._region = region
        t0 = time.perf_counter()
        gray = cv2.cvtColor(frame.rgb, cv2.COLOR_RGB2GRAY)
        self._opencv_s += time.perf_counter() - t0
        # (OpenCV 5's Python binding takes images here, not prebuilt pyramids)
        self._changed = self.depth_change_mask(frame.depth_m)
        if region is None and s.moving_spacing_px > 0:
            self._note_motion(gray)
            if s.relief_fraction > 0:
                self._relief_prev, self._relief_img = self._relief_img, self.relief(frame.depth_m)
        lost = self._track(gray, frame.depth_m)
        self._prev = gray
        # a track that stands still over depth that did not change has last frame's point
        same = self._standing(self.pixels, self._uv_prev) & np.isfinite(self._pts_prev).all(axis=1)
        points = np.empty((len(self.ids), 3))
        points[same] = self._pts_prev[same]
        other = np.flatnonzero(~same)
        points[other] = self._points(frame.depth_m, self.pixels[other], self._edge[self.ids[other]])
        jumped = self._depth_jumps(points)  # (its points are finite)
        # a track whose depth fails sits on a depth edge or a hole: near a silhouette it is about
        # to slide onto the body behind; end it (it may come back through re-identification)
        bad = ~np.isfinite(points).all(axis=1)
        gone = jumped | bad
        if gone.any():
            ended = np.concatenate([self.ids[jumped], self.ids[bad]])
            self._mark_lost(ended)
            lost = np.concatenate([lost, ended])
            keep = ~gone
            self.ids, self.pixels, points = self.ids[keep], self.pixels[keep], points[keep]
            self._uv_prev, self._pts_prev = self._uv_prev[keep], self._pts_prev[keep]
        budget = region is None and s.moving_spacing_px > 0
        if budget:
            moved = (np.abs(self.pixels - self._uv_prev) > 0.25).any(axis=1)
            self._moved_at[self.ids[moved]] = self._frame
        due = self._frame - self._last_detect >= s.detect_every
        if budget and due and self._seen_motion:
            keep = self._within_share()
            if not keep.all():  # (retired, not lost: they do not come back)
                self.ids, self.pixels, points = self.ids[keep], self.pixels[keep], points[keep]
                self._uv_prev, self._pts_prev = self._uv_prev[keep], self._pts_prev[keep]
        born = np.zeros(len(self.ids), bool)
        reid = np.zeros(len(self.ids), bool)
        # (near seeds the count says nothing: only the few corners there are wanted)
        urgent = len(self.ids) < 0.5 * s.max_tracks and seeds is None
        if len(self.ids) < s.redetect_fraction * s.max_tracks and (due or urgent):
            self._last_detect = self._frame
            new_px, new_pts, new_desc, new_edge, new_relief = self._detect(gray, frame.depth_m, seeds, seed_radius_px)
            if len(new_px):
                new_ids, came_back = self._assign(new_pts, new_desc)
                self._edge[new_ids] = new_edge
                self._relief[new_ids] = new_relief
                moving = self.moving_mask()
                if moving is not None:  # born where the image moves: on a moving part, until still
                    h, w = moving.shape
                    q = np.minimum(np.rint(new_px).astype(np.intp), (w - 1, h - 1))
                    self._moved_at[new_ids[moving[q[:, 1], q[:, 0]]]] = self._frame
                self.ids = np.concatenate([self.ids, new_ids])
                self.pixels = np.concatenate([self.pixels, new_px.astype(np.float32)])
                points = np.concatenate([points, new_pts])
                born = np.concatenate([born, ~came_back])
                reid = np.concatenate([reid, came_back])
                if self._templates is not None:
                    # a track that comes back starts from the patch where it is found again; a
                    # bare area's corner runs as plain KLT: its patch is mostly an edge, whose
                    # affine warp the alignment cannot pin down (it squeezes it and ends it)
                    t = ~new_edge
                    self._templates.add(new_ids[t], gray, frame.depth_m, new_px[t])
        seen = np.isfinite(points).all(axis=1)
        # each carried-on track's change of depth this frame, for the next frame's jump test (the
        # carried-on tracks come first, aligned with last frame's points; new and found again: none)
        n = len(self._pts_prev)
        self._rate_z[self.ids[:n]] = points[:n, 2] - self._pts_prev[:, 2]
        self._rate_z[self.ids[n:]] = np.nan
        self._last_point[self.ids[seen]] = points[seen]
        if s.view_every > 0 and self._frame % s.view_every == 0:
            self._take_views(gray, seen & ~born & ~reid)
        self._pts = points.copy()  # aligned with self.ids, for the next frame's jump test
        # the next frame's first guesses, taken now: after the next frame's depth images have
        # been through OpenCV, numpy's code and data are out of the caches and the same few
        # operations take three times as long (some 40 us)
        self._pred = self._templates.predict(self.ids, self.pixels) if self._templates is not None else self.pixels
        return TrackedFrame(frame.index, frame.time_s, self.ids.copy(), self.pixels.copy(), points, born, reid, lost)

    def _klt(self, a: np.ndarray, b: np.ndarray, pts: np.ndarray, guess: np.ndarray):
        """Pyramidal KLT of ``pts`` (K, 1, 2) from image ``a`` to ``b``, starting at ``guess``,
        which OpenCV overwrites with its answer: (positions, status, error)."""
        return cv2.calcOpticalFlowPyrLK(
            a,
            b,
            pts,
            guess,
            winSize=self._win,
            maxLevel=self.settings.levels,
            criteria=_KLT_CRITERIA,
            flags=cv2.OPTFLOW_USE_INITIAL_FLOW,
        )

    def _track(self, gray: np.ndarray, depth_m: np.ndarray) -> np.ndarray:
        """KLT of the live tracks from the previous frame; returns the ids lost."""
        s = self.settings
        if self._prev is None or len(self.ids) == 0:
            self._uv_prev, self._pts_prev = self.pixels.copy(), np.full((len(self.ids), 3), np.nan)
            return np.zeros(0, np.int64)
        p0 = self.pixels.reshape(-1, 1, 2)
        pred = self._pred.reshape(-1, 1, 2).copy()
        # within a region, KLT on the images cut to the tracks (with room for the pyramid's
        # windows): its pyramids, most of KLT's cost with few tracks, are then theirs
        prev, cur, off = self._prev, gray, None
        if self._region is not None:
            h, w = gray.shape
            both = np.concatenate([p0.reshape(-1, 2), pred.reshape(-1, 2)])
            x0, y0 = np.clip(np.floor(both.min(axis=0)).astype(int) - KLT_MARGIN_PX, 0, (w, h))
            x1, y1 = np.clip(np.ceil(both.max(axis=0)).astype(int) + KLT_MARGIN_PX + 1, 0, (w, h))
            prev, cur = self._prev[y0:y1, x0:x1], gray[y0:y1, x0:x1]
            off = np.array([x0, y0], np.float32)
            p0, pred = p0 - off, pred - off
        t0 = time.perf_counter()
        # OpenCV writes its answer into the guess (``pred``, a copy). KLT's answer is kept where
        # it failed too: it is nearer the truth than the prediction (starting the template's
        # alignment and the relief image's KLT from the prediction there instead made the
        # gantry's tool carry 8 tracks in 77% of the frames, not 90%)
        p1, st, err = self._klt(prev, cur, p0, pred)
        # The forward-backward check, for the tracks without a template only: a template's
        # alignment judges its track more strictly (against the first sighting); the backward
        # pass, with its own pyramids, was as costly as the forward one.
        p0b, st_b = p0.copy(), np.ones_like(st)
        bare = np.flatnonzero(~self._templates.has(self.ids)) if self._templates is not None else slice(None)
        if self._templates is None or len(bare):
            p0b[bare], st_b[bare], _ = self._klt(cur, prev, p1[bare], p0[bare].copy())
        relief = np.flatnonzero(self._relief[self.ids])
        if len(relief) and self._relief_prev is not None and off is None:
            # the relief image's tracks, followed there (see ``relief_fraction``)
            r1, st[relief], err[relief] = self._klt(self._relief_prev, self._relief_img, p0[relief], p1[relief])
            p0b[relief], st_b[relief], _ = self._klt(self._relief_img, self._relief_prev, r1, p0[relief])
            p1[relief] = r1
        self._opencv_s += time.perf_counter() - t0
        dfb = (p0b - p0).reshape(-1, 2)
        if off is not None:
            p1 = p1 + off
        fb = np.sqrt((dfb * dfb).sum(axis=1))
        h, w = self.intrinsics.image_size
        q = p1.reshape(-1, 2)
        keep = (st.ravel() == 1) & (st_b.ravel() == 1) & (fb < s.fb_max_px) & (err.ravel() < s.photometric_max)
        if self._templates is not None:
            # a track with a template is judged by its alignment (a stricter photometric check
            # than KLT's, against the first sighting), from KLT's answer
            q, keep = self._templates.align(
                self.ids, gray, q, self.pixels, keep, depth_m, self._standing(q, self.pixels)
            )
        inside = (q[:, 0] >= 0) & (q[:, 1] >= 0) & (q[:, 0] <= w - 1) & (q[:, 1] <= h - 1)
        keep &= inside
        lost = self.ids[~keep]
        self._mark_lost(lost)
        self._uv_prev, self._pts_prev = self.pixels[keep], self._pts[keep]
        self.ids, self.pixels = self.ids[keep], q[keep].astype(np.float32)
        return lost

    def retire(self, ids: np.ndarray) -> None:
        """End the live tracks ``ids`` now (not lost: no re-identification for them).

        A caller decides from a step's tracks which of them feed nothing (the run-time front end:
        those that carry no keypoint it needs), so they end between steps, not at the next one:
        the tracker never holds, nor reports, a track its caller has ended.
        """
        keep = ~np.isin(self.ids, ids)
        if keep.all():
            return
        self.ids, self.pixels, self._pts, self._pred = (
            self.ids[keep],
            self.pixels[keep],
            self._pts[keep],
            self._pred[keep],
        )

    def _clip_region(self, shape: tuple[int, int], margin: int = 0) -> tuple[int, int, int, int]:
        """:attr:`region` widened by ``margin`` and clipped to an image of ``shape`` (H, W)."""
        h, w = shape
        if self._region is None:
            return 0, 0, w, h
        x0, y0, x1, y1 = (int(v) for v in self._region)
        x0, y0, x1, y1 = x0 - margin, y0 - margin, x1 + margin, y1 + margin
        x0, y0 = min(max(x0, 0), w), min(max(y0, 0), h)
        return x0, y0, max(min(x1, w), x0), max(min(y1, h), y0)

    def depth_change_mask(self, depth_m: np.ndarray) -> np.ndarray | None:
        """(H, W) uint8, non-zero within a template's reach of a depth that changed since the
        last frame (None on the first frame). The static background's tracks skip their depth
        and occlusion checks where nothing changed: the same pixel over the same depth is the
        same point. Within :attr:`region` only: outside it, and where the last frame's region
        did not reach, everything counts as changed."""
        x0, y0, x1, y1 = rect = self._clip_region(depth_m.shape)
        shape = (y1 - y0, x1 - x0)
        d = self._depth_spare  # last frame but one's buffer (no new allocation each frame)
        if d is None or d.shape != shape:
            d = np.empty(shape, np.float32)
        np.copyto(d, depth_m[y0:y1, x0:x1], casting="unsafe")
        t0 = time.perf_counter()
        cv2.patchNaNs(d, 0.0)
        prev, prev_rect = self._depth_prev, self._depth_rect
        self._depth_prev, self._depth_rect, self._depth_spare = d, rect, prev
        if prev is None or d.size == 0:
            self._opencv_s += time.perf_counter() - t0
            return None
        full = rect == (0, 0, depth_m.shape[1], depth_m.shape[0])
        # beyond a region's edge every pixel counts as changed, so the dilation brings that in
        border = {} if full else {"borderType": cv2.BORDER_CONSTANT, "borderValue": 255}
        if prev_rect == rect:  # (always so for the whole image)
            changed = cv2.dilate(cv2.compare(cv2.absdiff(d, prev), 1e-6, cv2.CMP_GT), self._reach, **border)
        else:
            changed = np.full(shape, 255, np.uint8)
            px0, py0, px1, py1 = prev_rect
            ix0, iy0, ix1, iy1 = max(x0, px0), max(y0, py0), min(x1, px1), min(y1, py1)
            if ix1 > ix0 and iy1 > iy0:
                cur = d[iy0 - y0 : iy1 - y0, ix0 - x0 : ix1 - x0]
                old = prev[iy0 - py0 : iy1 - py0, ix0 - px0 : ix1 - px0]
                changed[iy0 - y0 : iy1 - y0, ix0 - x0 : ix1 - x0] = cv2.compare(cv2.absdiff(cur, old), 1e-6, cv2.CMP_GT)
            changed = cv2.dilate(changed, self._reach, **border)
        if not full:  # outside the region: changed
            out = np.full(depth_m.shape, 255, np.uint8)
            out[y0:y1, x0:x1] = changed
            changed = out
        self._opencv_s += time.perf_counter() - t0
        return changed

    def relief(self, depth_m: np.ndarray) -> np.ndarray:
        """(H, W) uint8, the pixels that stand in front of their surroundings (255; 0 elsewhere,
        and where depth is missing), smoothed over 3 x 3 for KLT's sub-pixel gradients.

        A pixel stands in front when its disparity (1 / depth) exceeds the mean disparity
        within ``relief_reach_px`` of it by ``relief_fraction``: a plane's disparity is affine
        in the pixel coordinates, so a background plane, a floor seen at a slant too, is never in
        front, while a link is, up to ``relief_reach_px`` inside its silhouette (all of it when
        thin). A stereo camera's holes lie beside edges, on the far side: they count as not
        seen, not as behind.
        """
        s = self.settings
        t0 = time.perf_counter()
        z = depth_m.astype(np.float32, copy=False)
        seen = (z > 0).astype(np.float32)  # (False where NaN)
        disp = np.divide(1.0, z, out=np.zeros_like(z), where=seen > 0)
        k = (2 * s.relief_reach_px + 1,) * 2
        mean = cv2.boxFilter(disp, -1, k) / np.maximum(cv2.boxFilter(seen, -1, k), 1e-6)
        front = (disp > mean * (1.0 + s.relief_fraction)).astype(np.uint8) * 255
        out = cv2.GaussianBlur(front, (3, 3), 0)
        self._opencv_s += time.perf_counter() - t0
        return out

    def _note_motion(self, gray: np.ndarray) -> None:
        """Update how long each pixel has been still: its smoothed grey level against the last
        frame's, the changes widened by ``motion_reach_px``."""
        s = self.settings
        t0 = time.perf_counter()
        smooth = cv2.GaussianBlur(gray, (5, 5), 0)
        prev, self._smooth_prev = self._smooth_prev, smooth
        if prev is None or prev.shape != smooth.shape:
            self._still_for = np.full(gray.shape, 255, np.uint8)  # nothing seen moving yet
        else:
            moved = cv2.dilate(cv2.compare(cv2.absdiff(smooth, prev), s.motion_grey, cv2.CMP_GT), self._motion_reach)
            cv2.add(self._still_for, 1, dst=self._still_for)  # (saturates at 255)
            self._still_for[moved > 0] = 0
            self._seen_motion = self._seen_motion or cv2.countNonZero(moved) > 0
        self._moving = self._still_for <= s.motion_memory
        self._opencv_s += time.perf_counter() - t0

    def _still_tracks(self) -> np.ndarray:
        """(K,) bool, the live tracks that have not moved within ``motion_memory`` frames."""
        return self._frame - self._moved_at[self.ids] > self.settings.motion_memory

    def _within_share(self) -> np.ndarray:
        """(K,) bool, the live tracks to keep: the still ones beyond ``static_share`` of the
        budget go, when the moving parts lack room (the budget is full), those farthest from
        where the image moved first (they say least about the mechanism's ground)."""
        s = self.settings
        still = np.flatnonzero(self._still_tracks())
        beyond_share = len(still) - int(s.static_share * s.max_tracks)
        excess = min(beyond_share, len(self.ids) - int(s.redetect_fraction * s.max_tracks))
        keep = np.ones(len(self.ids), bool)
        if excess <= 0:
            return keep
        away = cv2.distanceTransform(np.where(self.moving_mask(), 0, 255).astype(np.uint8), cv2.DIST_L2, 3)
        h, w = away.shape
        q = np.minimum(np.rint(self.pixels[still]).astype(np.intp), (w - 1, h - 1))
        keep[still[np.argsort(-away[q[:, 1], q[:, 0]], kind="stable")[: excess + 1]]] = False
        return keep

    def moving_mask(self) -> np.ndarray | None:
        """(H, W) bool, pixels that moved within the last ``motion_memory`` frames (None: no
        motion budget, or within a region)."""
        return None if self._region is not None else self._moving

    def _standing(self, pixels: np.ndarray, previous: np.ndarray) -> np.ndarray:
        """(K,) bool: tracks that did not move since the last frame, over unchanged depth."""
        if self._changed is None or len(pixels) == 0:
            return np.zeros(len(pixels), bool)
        h, w = self._changed.shape
        uv = np.minimum(np.maximum(np.rint(pixels).astype(np.intp), 0), np.array((w - 1, h - 1), np.intp))
        still = (np.abs(pixels - previous) < 0.02).all(axis=1)
        return still & (self._changed.reshape(-1)[uv[:, 1] * w + uv[:, 0]] == 0)

    def _depth_jumps(self, points: np.ndarray) -> np.ndarray:
        """(K,) bool: tracks whose depth jumped more than their image motion allows.

        When a moving link passes over a background corner, KLT can stay put while the depth
        under it leaps to the link's: the image moved by a pixel or two, the point by 10 cm. A
        point on a surface moves in depth by about as much as across the image, so allow
        ``depth_jump_m`` plus ``depth_jump_factor`` times the image motion at that depth, plus
        ``depth_noise_sigmas`` times the noise of a difference of two noisy depths. A link that
        swings towards the camera moves its points in depth far more than across the image,
        and steadily: a change within that allowance of the track's last frame's change is
        motion too (an occlusion or a slide onto the body behind is a step, not a steady rate).
        """
        s = self.settings
        z = points[:, 2]
        d = self.pixels - self._uv_prev
        moved_m = np.sqrt((d * d).sum(axis=1)) * z / self.intrinsics.fx
        noise_m = s.depth_noise_sigmas * np.sqrt(2.0) * s.depth_noise_per_m * np.square(z)
        allow = s.depth_jump_m + s.depth_jump_factor * moved_m + noise_m
        dz = z - self._pts_prev[:, 2]
        with np.errstate(invalid="ignore"):
            jump = (np.abs(dz) > allow) & ~(np.abs(dz - self._rate_z[self.ids]) <= allow)
        return jump & np.isfinite(z) & np.isfinite(self._pts_prev[:, 2])

    def _points(self, depth_m: np.ndarray, pixels: np.ndarray, edge: np.ndarray | bool = False) -> np.ndarray:
        """(K, 3) camera-frame points of ``pixels``; ``edge`` (K,) bool or one for all: the
        tracks that may sit on a depth edge or crease (born there: :meth:`_budget`)."""
        z = sample_depth(depth_m, pixels, self._depth_plane)
        redo = np.flatnonzero(np.isnan(z) & edge) if self._depth_settings.near_surface else ()
        if len(redo):
            z[redo] = sample_depth(depth_m, pixels[redo], self._depth_settings)
        return self.intrinsics.backproject(pixels.astype(np.float64), z)

    def _detect(self, gray: np.ndarray, depth_m: np.ndarray, seeds: np.ndarray | None, seed_radius_px: int):
        """New corners away from live tracks, with valid depth and an ORB descriptor (within
        ``seed_radius_px`` of one of ``seeds`` (S, 2) pixels, when given: :meth:`step`).

        FAST corners, strongest first, at most one per free cell of a grid of the minimum
        spacing (cells next to a live track are taken): a spread-out set in about a millisecond,
        where Shi-Tomasi over the whole image costs several.

        Returns pixels (K, 2), points (K, 3), descriptors (K, 32) and (K,) bool each: born in a
        bare moving area (:meth:`_budget`), and found in the relief image (``relief_fraction``).
        """
        s = self.settings
        none = np.zeros(0, bool)
        empty = np.zeros((0, 2)), np.zeros((0, 3)), np.zeros((0, DESCRIPTOR_BYTES), np.uint8), none, none
        need = s.max_tracks - len(self.ids)
        x0, y0, x1, y1 = self._clip_region(gray.shape)
        near_seed = None
        if seeds is not None:  # the seeds' squares, in the box around them
            seeds = np.rint(np.asarray(seeds, float).reshape(-1, 2)).astype(np.intp)
            seeds = seeds[(seeds >= (x0, y0)).all(axis=1) & (seeds < (x1, y1)).all(axis=1)]
            if len(seeds) == 0:
                return empty
            r = int(seed_radius_px)
            x0, y0 = np.maximum(seeds.min(axis=0) - r, (x0, y0))
            x1, y1 = np.minimum(seeds.max(axis=0) + r + 1, (x1, y1))
            near_seed = np.zeros((y1 - y0, x1 - x0), bool)
            span = np.arange(-r, r + 1)
            rows = np.clip(seeds[:, 1:2] - y0 + span, 0, y1 - y0 - 1)
            cols = np.clip(seeds[:, 0:1] - x0 + span, 0, x1 - x0 - 1)
            near_seed[rows[:, :, None], cols[:, None, :]] = True
        moving = self.moving_mask()
        fast = self._fast if moving is None else self._fast_low
        t0 = time.perf_counter()
        kps = fast.detect(gray[y0:y1, x0:x1], None) if x1 > x0 and y1 > y0 else ()
        n_grey = len(kps)
        if moving is not None and self._relief_img is not None:  # (the whole image: no region)
            kps = (*kps, *self._fast_relief.detect(self._relief_img, None))
        px = cv2.KeyPoint_convert(kps) if kps else None
        self._opencv_s += time.perf_counter() - t0
        if not kps:
            return empty
        resp = np.fromiter(map(_RESPONSE, kps), np.float64, len(kps))
        relief = np.arange(len(kps)) >= n_grey
        if near_seed is not None:
            q = px.astype(np.intp)
            near = near_seed[q[:, 1], q[:, 0]]
            px, resp, relief = px[near], resp[near], relief[near]
            if len(px) == 0:
                return empty
        px = px.astype(np.float64)
        if x0 or y0:
            px += (x0, y0)
        tight = np.zeros(len(px), bool)  # corners of bare moving areas (see _budget)
        if moving is None:
            pick = self._spread(px, resp, self.pixels, s.min_distance_px, need, gray.shape)
        else:
            pick, tight = self._budget(px, resp, moving, need, gray.shape, relief)
        got, desc = self._orb.compute(gray, px[pick], crop=self._region is not None)
        if len(got) == 0:
            return empty
        px, tight, relief = px[pick[got]], tight[pick[got]], relief[pick[got]]
        pts = self._points(depth_m, px, tight)  # (edges and creases only where bare)
        ok = np.isfinite(pts).all(axis=1)
        return px[ok], pts[ok], desc[ok], tight[ok], relief[ok]

    def _budget(
        self,
        px: np.ndarray,
        resp: np.ndarray,
        moving: np.ndarray,
        need: int,
        shape: tuple[int, int],
        relief: np.ndarray | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Which corners ``px`` (K, 2) to take, given the pixels that moved lately: indices, and
        (K,) bool, the corners of bare moving areas (fewer live tracks than ``bare_tracks``
        about them: a plain link's), which may be born on its depth edges and creases.
        ``relief`` (K,) bool marks the corners of the relief image: they are taken in bare
        moving areas only (elsewhere the grey image's serve).

        Where the image moved and few tracks are live (fewer than ``sparse_tracks`` within
        about ``3 * min_distance_px``: a small, far or plain link), corners are taken first,
        from weaker ones (``moving_fast_threshold``) at ``moving_spacing_px``; elsewhere on the
        moving parts at the usual strength and spacing; on the still background last, up to
        ``static_share`` of the budget (before anything has moved, the background takes what it
        finds).
        """
        s = self.settings
        h, w = shape
        q = np.minimum(np.rint(px).astype(np.intp), (w - 1, h - 1))
        on = moving[q[:, 1], q[:, 0]]
        live = np.minimum(np.rint(self.pixels).astype(np.intp), (w - 1, h - 1))
        live_on = ~self._still_tracks()
        # live tracks that moved lately (not the background's beside a link: they stand still),
        # counted in cells of the usual spacing, summed over 5 x 5
        cell = max(1, s.min_distance_px)
        grid = np.zeros((h // cell + 1, w // cell + 1), np.float32)
        np.add.at(grid, (live[live_on, 1] // cell, live[live_on, 0] // cell), 1.0)
        near = cv2.boxFilter(grid, -1, (5, 5), normalize=False, borderType=cv2.BORDER_CONSTANT)
        about = near[q[:, 1] // cell, q[:, 0] // cell]
        sparse = on & (about < s.sparse_tracks)
        strong = resp >= s.fast_threshold
        grey = np.ones(len(px), bool) if relief is None else ~relief
        first = np.flatnonzero(sparse & (resp >= s.moving_fast_threshold) & (grey | (about < s.bare_tracks)))
        # (at most a quarter of the budget at once: where a link moves faster than its tracks can
        # follow, they end within a frame or two, and births as fast as deaths only churn)
        room_t = min(need, max(1, s.max_tracks // 4))
        pick_t = first[self._spread(px[first], resp[first], self.pixels, s.moving_spacing_px, room_t, shape)]
        taken = np.concatenate([self.pixels, px[pick_t].astype(np.float32)])
        rest = np.flatnonzero(on & ~sparse & strong & grey)
        pick_m = rest[self._spread(px[rest], resp[rest], taken, s.min_distance_px, need - len(pick_t), shape)]
        room = need - len(pick_t) - len(pick_m)
        if self._seen_motion:
            room = min(room, int(s.static_share * s.max_tracks) - int((~live_on).sum()))
        still = np.flatnonzero(~on & strong & grey)
        pick_s = np.zeros(0, np.intp)
        if room > 0 and len(still):
            taken = np.concatenate([taken, px[pick_m].astype(np.float32)])
            pick_s = still[self._spread(px[still], resp[still], taken, s.min_distance_px, room, shape)]
        bare = np.zeros(len(px), bool)
        bare[pick_t] = near[q[pick_t, 1] // cell, q[pick_t, 0] // cell] < s.bare_tracks
        return np.concatenate([pick_t, pick_m, pick_s]), bare

    @staticmethod
    def _spread(
        px: np.ndarray, resp: np.ndarray, live: np.ndarray, spacing: int, need: int, shape: tuple[int, int]
    ) -> np.ndarray:
        """Indices of up to ``need`` corners ``px`` (K, 2), strongest first by ``resp``, at most one
        per free cell of a grid of ``spacing`` px (the cells of the ``live`` (L, 2) pixels and
        their eight neighbours are taken)."""
        cell = max(1, int(spacing))
        h, w = shape
        gw = w // cell + 2
        taken = np.zeros((h // cell + 2) * gw, bool)
        if len(live):  # the cells of the live tracks and their eight neighbours
            c = (live // cell).astype(int)
            near = np.arange(-1, 2)
            rows = np.maximum(c[:, 1:2] + near, 0) * gw
            cols = np.maximum(c[:, 0:1] + near, 0)
            taken[(rows[:, :, None] + cols[:, None, :]).ravel()] = True
        order = np.argsort(-resp)
        cells = (px[order, 1] // cell).astype(int) * gw + (px[order, 0] // cell).astype(int)
        free = ~taken[cells]
        order, cells = order[free], cells[free]
        _, first = np.unique(cells, return_index=True)  # strongest corner of each free cell
        pick = order[np.sort(first)][: 2 * need]
        return pick[np.argsort(-resp[pick])][:need] if len(pick) > need else pick

    def _assign(self, pts: np.ndarray, desc: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Ids for new corners: a lost track's, if it matches unambiguously, else a fresh one."""
        s = self.settings
        self._forget_old()
        ids = np.full(len(pts), -1, np.int64)
        lost = np.sort(np.fromiter(self._lost, np.int64, len(self._lost)))
        if len(lost):
            gap = pts[:, None, :] - self._last_point[lost][None]
            near = np.sqrt((gap * gap).sum(axis=2)) < s.reid_gate_m
            d = np.zeros(near.shape, np.int32)  # descriptors compared within the gate only
            i, j = np.nonzero(near)
            d[i, j] = hamming_rows(desc[i], self._desc[lost[j]])
            # one-to-one: a lost track claimed by two corners goes to neither
            rows, cols = ratio_match(d, s.reid_max_hamming, s.reid_ratio, allowed=near)
            ids[rows] = lost[cols]
            for i in lost[cols].tolist():
                del self._lost[i]
        came_back = ids >= 0
        fresh = np.flatnonzero(~came_back)
        new = np.arange(self._next_id, self._next_id + len(fresh))
        self._reserve(self._next_id + len(fresh))
        ids[fresh] = new
        self._desc[new] = desc[fresh]
        self._last_view[new] = desc[fresh]
        self._next_id += len(fresh)
        return ids, came_back

    def _take_views(self, gray: np.ndarray, which: np.ndarray) -> None:
        rows = np.flatnonzero(which)
        if len(rows) == 0:
            return
        got, desc = self._orb.compute(gray, self.pixels[rows], crop=self._region is not None)
        if len(got) == 0:
            return
        ids = self.ids[rows[got]]
        changed = hamming_rows(self._last_view[ids], desc) >= self.settings.view_min_bits
        ids, desc = ids[changed], desc[changed]
        self.views.extend(zip(ids.tolist(), desc))
        self._last_view[ids] = desc

    def _forget_old(self) -> None:
        """Lost tracks no longer eligible for re-identification (lost more than ``reid_max_age``
        frames before the last frame) are forgotten."""
        old = [i for i, f in self._lost.items() if self._frame - 1 - f > self.settings.reid_max_age]
        for i in old:
            del self._lost[i]


def track_source(
    source: FrameSource | Iterable[RGBDFrame],
    intrinsics: CameraIntrinsics,
    settings: TrackerSettings | None = None,
    on_frame: Callable[[RGBDFrame, TrackedFrame], None] | None = None,
) -> Tracks:
    """Track every frame of ``source`` and gather the tracks (N tracks x T frames)."""
    tracker = KeypointTracker(intrinsics, settings)
    frames: list[TrackedFrame] = []
    times = []
    cell = cell_px(intrinsics.image_size[1])
    cells = []  # each frame's coarse depth (see obik_vision.tracking.depth_cells)
    for frame in source:
        tf = tracker.step(frame)
        frames.append(tf)
        times.append(frame.time_s)
        cells.append(depth_cells(frame.depth_m, cell, tracker.settings.depth_noise_per_m))
        if on_frame is not None:
            on_frame(frame, tf)
    n, t = tracker._next_id, len(frames)
    positions = np.full((n, t, 3), np.nan)
    pixels = np.full((n, t, 2), np.nan, np.float32)
    for k, tf in enumerate(frames):
        positions[tf.ids, k] = tf.points_cam
        pixels[tf.ids, k] = tf.pixels
    visible = np.isfinite(positions).all(axis=2)
    positions[~visible] = np.nan
    pixels[~visible] = np.nan
    desc = tracker.descriptors.copy()
    meta = {"source": "klt", "tracker": tracker.settings.as_dict()}
    views = np.stack([d for _, d in tracker.views]) if tracker.views else np.zeros((0, DESCRIPTOR_BYTES), np.uint8)
    view_track = np.array([i for i, _ in tracker.views], np.int64)
    grid = np.stack(cells) if cells else None
    return Tracks(
        positions, visible, pixels, np.asarray(times, float), desc, intrinsics, meta, views, view_track, grid, cell
    )
