"""Track quality against the simulator's ground truth (evaluation only, never used by a stage).

For each track and frame: the body under it (per-pixel body ids of the recording), and its
position in that body's own frame (ground-truth body poses). Reported: purity (tracks that stay
on one body their whole life), drift (how far a track's point moves on its body between its
first and last observation), track lengths, tracks per moving body per frame, and the share of
keypoints coming back from occlusion that were re-identified (kept their index).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from obik_vision.sim.groundtruth import GroundTruth
from obik_vision.tracks import Tracks


@dataclass(frozen=True)
class TrackScore:
    """Figures of a tracking run.

    Attributes
    ----------
    n_tracks : int
    purity : float, fraction of tracks (seen in 2+ frames) whose body never changes
    median_drift_m : float, median over tracks of |x_body(last) - x_body(first)|
    moving_drift_m : float, the same over the tracks on moving bodies only
    median_length : float, frames
    covered_fraction : (B,) float, per body (ground-truth index): fraction of frames with >= 8 tracks
    moving_bodies : (M,) int, ground-truth indices of the moving bodies with keypoints
    reid_fraction : float, re-identified / (re-identified + returned under a new index); NaN if none returned
    tracks_per_frame : float, mean visible tracks per frame
    """

    n_tracks: int
    purity: float
    median_drift_m: float
    moving_drift_m: float
    median_length: float
    covered_fraction: np.ndarray
    moving_bodies: np.ndarray
    reid_fraction: float
    tracks_per_frame: float


def track_bodies(tracks: Tracks, segmentation: np.ndarray) -> np.ndarray:
    """(N, T) int body index under every visible track, -1 where not visible or no body.

    Parameters
    ----------
    segmentation : (T, H, W) int, body index per pixel, -1 for none
    """
    n, t = tracks.visible.shape
    out = np.full((n, t), -1, np.int64)
    h, w = segmentation.shape[1:]
    for k in range(t):
        i = np.flatnonzero(tracks.visible[:, k])
        u = np.clip(np.rint(tracks.pixels[i, k, 0]).astype(int), 0, w - 1)
        v = np.clip(np.rint(tracks.pixels[i, k, 1]).astype(int), 0, h - 1)
        out[i, k] = segmentation[k, v, u]
    return out


def evaluate_tracks(
    tracks: Tracks,
    segmentation: np.ndarray,
    gt: GroundTruth,
    min_tracks: int = 8,
) -> TrackScore:
    """Score ``tracks`` against ground truth (``segmentation`` (T, H, W): body index per pixel)."""
    body = track_bodies(tracks, segmentation)
    n, t = body.shape
    seen2 = tracks.visible.sum(axis=1) >= 2
    # the world and the bodies welded to it (no joint on the way) stand still
    ground = {0} | {b for b in range(1, len(gt.body_names)) if np.ptp(gt.T_cam_from_body[:, b], axis=0).max() < 1e-9}
    pure, drift, drift_moving = [], [], []
    inv = np.linalg.inv(gt.T_cam_from_body)  # (T, B, 4, 4)
    for i in np.flatnonzero(seen2):
        ks = np.flatnonzero(tracks.visible[i])
        bs = body[i, ks]
        pure.append(bool((bs == bs[0]).all() and bs[0] >= 0))
        if pure[-1]:
            b = bs[0]
            p = tracks.positions[i, ks]
            x = np.einsum("kij,kj->ki", inv[ks, b, :3, :3], p) + inv[ks, b, :3, 3]
            drift.append(float(np.linalg.norm(x[-1] - x[0])))
            if b not in ground:
                drift_moving.append(drift[-1])
    lengths = tracks.visible.sum(axis=1)
    moving = np.array(sorted({int(b) for b in np.unique(gt.keypoint_body)} - ground))
    counts = np.stack([(body == b).sum(axis=0) for b in range(len(gt.body_names))])  # (B, T)
    covered = (counts >= min_tracks).mean(axis=1)
    return TrackScore(
        n_tracks=n,
        purity=float(np.mean(pure)) if pure else float("nan"),
        median_drift_m=float(np.median(drift)) if drift else float("nan"),
        moving_drift_m=float(np.median(drift_moving)) if drift_moving else float("nan"),
        median_length=float(np.median(lengths)) if n else 0.0,
        covered_fraction=covered,
        moving_bodies=moving,
        reid_fraction=_reid_fraction(tracks, body, inv),
        tracks_per_frame=float(tracks.visible.sum(axis=0).mean()),
    )


def _reid_fraction(tracks, body, inv, tol_m: float = 0.004) -> float:
    """Share of keypoints coming back after a gap that kept their index.

    A track that reappears after a gap, on the body it was on, is a success; a new track born on
    a body within ``tol_m`` (in that body's frame) of where an earlier track was last seen and
    then lost is a keypoint that came back under a new index.
    """
    n, t = body.shape
    ok = 0
    for i in range(n):
        ks = np.flatnonzero(tracks.visible[i])
        if len(ks) > 1 and (np.diff(ks) > 1).any():
            ok += int((np.diff(ks) > 1).sum())
    # last sighting of each track in its body frame
    first = np.where(tracks.visible.any(axis=1), tracks.visible.argmax(axis=1), -1)
    last = np.where(tracks.visible.any(axis=1), t - 1 - tracks.visible[:, ::-1].argmax(axis=1), -1)

    def body_xyz(i, k):
        b = body[i, k]
        if b < 0:
            return None, None
        p = tracks.positions[i, k]
        return b, inv[k, b, :3, :3] @ p + inv[k, b, :3, 3]

    ends = [(last[i], *body_xyz(i, last[i])) for i in range(n) if last[i] >= 0]
    missed = 0
    for i in range(n):
        k = first[i]
        if k <= 0:
            continue
        b, x = body_xyz(i, k)
        if b is None:
            continue
        for k_end, b_end, x_end in ends:
            if b_end == b and k_end < k - 1 and x_end is not None and np.linalg.norm(x_end - x) < tol_m:
                missed += 1
                break
    total = ok + missed
    return float(ok / total) if total else float("nan")


def majority_body(body: np.ndarray) -> np.ndarray:
    """(N,) the body each track sits on most of its visible life, -1 for none; ``body`` (N, T)."""
    out = np.full(len(body), -1, np.int64)
    for i, row in enumerate(body):
        row = row[row >= 0]
        if len(row):
            out[i] = np.bincount(row).argmax()
    return out
