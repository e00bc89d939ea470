"""Identification from pose trajectories (markers, motion capture) instead of keypoint tracks.

Each part's poses become the eight corners of a cube on the part (``CUBE_HALF_M`` from its
origin), and the common frame, the ground, eight fixed corners at its origin: keypoint tracks
that the stages take as they are. Such points are exactly rigid, so neither their distances nor
their pose fits show the noise: a pose's jitter is seen only against a model of the motion. So
the joint types are decided by evidence (``identify.evidence``: rigid, prismatic and revolute
fitted to each relation and compared by BIC), and the noise is what the best fits leave: the
smallest RMS residual of a part's motion under its best model (reported; the stages run on
exact points).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
from scipy.spatial.transform import Rotation

from obik_vision.camera import CameraIntrinsics
from obik_vision.errors import InputError
from obik_vision.identify.evidence import relation_evidence
from obik_vision.identify.pipeline import identify
from obik_vision.identify.settings import DEFAULT_SETTINGS, IdentifySettings
from obik_vision.identify.types import Identification
from obik_vision.tracks import DESCRIPTOR_BYTES, Tracks

# Half the side of the cube of points put on each part, metres: a size of the parts the
# formats' users track (a marker, a handle), which sets the lever arm a rotation error acts on.
CUBE_HALF_M = 0.03
_CUBE = CUBE_HALF_M * np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], float)


def _common_times(times: list[np.ndarray]) -> tuple[np.ndarray, list[np.ndarray]]:
    """The frames (time stamps) of all parts together and each pose's frame: stamps closer than
    half the shortest median period of any part are one frame."""
    periods = [np.median(np.diff(t)) for t in times if len(t) > 1]
    tol = 0.5 * min(periods) if periods else 0.0
    allt = np.sort(np.concatenate(times))
    starts = np.concatenate([[True], np.diff(allt) > tol])
    frame_of = np.cumsum(starts) - 1
    frames = np.array([allt[frame_of == f].mean() for f in range(frame_of[-1] + 1)])
    index = [np.clip(np.searchsorted(frames, t - tol), 0, len(frames) - 1) for t in times]
    return frames, index


def tracks_from_poses(trajectories: list[tuple[np.ndarray, np.ndarray, np.ndarray]]) -> Tracks:
    """Keypoint tracks of pose trajectories: for each part (times (T,), positions (T, 3),
    quaternions (T, 4) x y z w) the corners of a cube on it, after eight fixed ones of the ground.

    Raises InputError where two poses of one part fall into one frame."""
    frames, index = _common_times([t for t, _, _ in trajectories])
    n_t = len(frames)
    n_pts = 8 * (len(trajectories) + 1)
    P = np.full((n_pts, n_t, 3), np.nan)
    P[:8] = _CUBE[:, None]
    for p, ((_, t, q), idx) in enumerate(zip(trajectories, index)):
        if len(np.unique(idx)) != len(idx):
            raise InputError(f"part {p}: two poses fall into one frame (time stamps closer than the other parts')")
        R = Rotation.from_quat(q).as_matrix()
        P[8 * (p + 1) : 8 * (p + 2), idx] = np.einsum("tij,nj->nti", R, _CUBE) + t[None]
    V = np.isfinite(P).all(axis=2)
    intr = CameraIntrinsics(640, 480, 500.0, 500.0, 319.5, 239.5)  # nominal: poses have no image
    meta = {"source": "poses", "parts": len(trajectories)}
    pixels = np.full((n_pts, n_t, 2), np.nan, np.float32)
    return Tracks(P, V, pixels, frames, np.zeros((n_pts, DESCRIPTOR_BYTES), np.uint8), intr, meta)


def _pose_jitter(tracks: Tracks, n_parts: int, settings: IdentifySettings) -> float:
    """The smallest RMS residual per coordinate, over the parts, of a part's points under its
    best model relative to the ground (``identify.evidence``)."""
    out = []
    for p in range(n_parts):
        pts = tracks.positions[8 * (p + 1) : 8 * (p + 2)]
        seen = np.flatnonzero(tracks.visible[8 * (p + 1)])
        if len(seen) < settings.joints.min_pair_frames:
            continue
        ref = pts[:, seen[0]]
        c = ref.mean(axis=0)
        R = np.stack([_kabsch_rotation(ref - c, pts[:, k] - pts[:, k].mean(axis=0)) for k in seen])
        u = pts[:, seen].mean(axis=0) - c
        ev = relation_evidence(R, u, c, ref, settings)
        out.append(min(ev.rms_m.values()))
    if not out:
        raise InputError(f"no part has {settings.joints.min_pair_frames} poses or more")
    return float(min(out))


def _kabsch_rotation(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The rotation taking the centred points a onto b (n, 3)."""
    u, _, vt = np.linalg.svd(b.T @ a)
    d = np.sign(np.linalg.det(u @ vt))
    return u @ np.diag([1.0, 1.0, d]) @ vt


def identify_poses(
    trajectories: list[tuple[np.ndarray, np.ndarray, np.ndarray]],
    sigma_m: float | None = None,
    settings: IdentifySettings = DEFAULT_SETTINGS,
) -> tuple[Identification, Tracks]:
    """Identify the joints between parts given as pose trajectories and the common frame (the
    ground); returns the identification and the tracks it was made from (for the model's files).

    ``sigma_m``: the poses' noise as a point's per axis, metres; by default the jitter the
    best-fitting models leave (see the module)."""
    tracks = tracks_from_poses(trajectories)
    # the types by evidence; and no bound on the model's residual in units of the points' noise,
    # which is none here (the poses' jitter is the residual)
    settings = replace(
        settings,
        joints=replace(settings.joints, by_evidence=True),
        structure=replace(settings.structure, max_rms_factor=np.inf),
    )
    if sigma_m is None:
        sigma = _pose_jitter(tracks, len(trajectories), settings)
        source = "estimated from the poses' jitter about their best-fitting joint models"
    else:
        sigma, source = float(sigma_m), "given"
    # The stages run on the points' own noise, none: a part's points are exactly rigid, so the
    # clustering cannot join a part to the ground whatever the poses' jitter, and the types are
    # decided by evidence, which needs no noise. The jitter is what the model reports.
    exact = settings.rigidity.sigma_floor_m
    ident = identify(tracks, exact, settings, sigma_source="the poses' points are exact")
    return replace(ident, sigma_m=sigma, sigma_source=source, sigma_data_m=sigma), tracks
