"""Tracking: robust depth, back-projection, re-identification through occlusion, the command."""

import json
import shutil
from dataclasses import replace

import cv2
import numpy as np
import pytest

from obik_vision.camera import CameraIntrinsics, RGBDFrame
from obik_vision.io.tracks import read_tracks
from obik_vision.sim.scene import load_scene
from obik_vision.sim.simulator import Simulator
from obik_vision.tracking.backproject import backproject_pixels, sample_depth
from obik_vision.tracking.tracker import KeypointTracker, TrackerSettings, track_source

from .helpers import TOL, one_error_line, run_cli
from .test_sim import _marker_scene

INTR = CameraIntrinsics(320, 240, 300.0, 300.0, 159.5, 119.5)


def _texture(rng, h=240, w=320):
    img = np.full((h, w, 3), 128, np.uint8)
    for _ in range(400):
        x, y = rng.integers(0, w), rng.integers(0, h)
        s = rng.integers(4, 14)
        cv2.rectangle(
            img, (int(x), int(y)), (int(x + s), int(y + s)), tuple(int(c) for c in rng.integers(0, 256, 3)), -1
        )
    return img


def test_backprojection_of_a_rendered_plane(tmp_path):
    sim = Simulator(_marker_scene(tmp_path), 160, 120)
    _, depth, _ = sim.render()
    rng = np.random.default_rng(0)
    px = rng.uniform([10, 10], [150, 110], (200, 2))
    pts = backproject_pixels(sim.intrinsics, depth, px)
    ok = np.isfinite(pts).all(axis=1)
    T = sim.T_world_from_cam()
    world = pts[ok] @ T[:3, :3].T + T[:3, 3]
    floor = world[:, 2] < 0.005
    assert ok.mean() > 0.8 and floor.mean() > 0.8
    assert np.abs(world[floor, 2]).max() < TOL["plane_depth_m"]
    sim.close()


def test_a_point_on_a_depth_edge_takes_the_nearer_surface_on_its_side():
    """At a depth edge the point is the nearer surface's where it lies on that side (a link's
    silhouette corner), and none where it lies on the far side (a background corner beside the
    link); with holes along the edge, as a stereo camera leaves them, the same."""
    from obik_vision.tracking.backproject import DepthSampling

    depth = np.full((60, 80), 1.5, np.float32)
    depth[:, :40] = 1.0  # a link in front of the background
    px = np.array([[39.0, 30.0], [39.4, 30.0], [40.0, 30.0], [41.5, 30.0], [20.0, 30.0], [60.3, 30.2]])
    np.testing.assert_allclose(sample_depth(depth, px), [1.0, 1.0, np.nan, np.nan, 1.0, 1.5])
    plane_only = sample_depth(depth, px, DepthSampling(near_surface=False))
    np.testing.assert_allclose(plane_only, [np.nan, np.nan, np.nan, np.nan, 1.0, 1.5])
    holes = depth.copy()
    holes[:, 39:41] = np.nan  # a pixel lost each side of the edge
    np.testing.assert_allclose(sample_depth(holes, px[[1, 3]]), [1.0, 1.5])
    square = np.full((60, 80), 1.5, np.float32)
    square[20:40, 20:40] = 1.0  # a plain link's corners: its own, and the background's diagonal
    corners = np.array([[20.0, 20.0], [19.0, 19.0], [39.0, 39.0], [40.0, 40.0]])
    np.testing.assert_allclose(sample_depth(square, corners), [1.0, np.nan, 1.0, np.nan])
    few = holes.copy()
    few[:, :39] = np.nan  # the nearer side too small a share of the window
    few[28:32, 36:39] = 1.0
    assert np.isnan(sample_depth(few, np.array([[38.0, 30.0]]))[0])
    holes[28:33, 18:23] = np.nan
    assert np.isnan(sample_depth(holes, np.array([[20.0, 30.0]]))[0])


def test_a_crease_is_one_surface_and_a_step_within_it_is_not():
    """Where three faces of a box meet the window is continuous but not a plane: the depth is
    the pixel's own. A step of a few centimetres in a window is an edge, not a crease."""
    v, u = np.mgrid[0:60, 0:80]
    roof = (1.0 + 0.01 * np.abs(u - 40) + 0.004 * np.abs(v - 30)).astype(np.float32)
    np.testing.assert_allclose(sample_depth(roof, np.array([[40.0, 30.0], [40.5, 30.0]])), [1.0, 1.005], atol=1e-6)
    step = roof.copy()
    step[:31, 41:] += 0.03  # two surfaces, neither one a plane near the pixel
    assert np.isnan(sample_depth(step, np.array([[40.5, 30.5]]))[0])


def _sample_depth_reference(depth, pixels, r, edge_tol_m, min_tol_m, min_valid_fraction, fit_depth):
    """sample_depth's rule written out plainly, one window at a time (least squares by lstsq)."""
    out = np.full(len(pixels), np.nan)
    h, w = depth.shape
    offs = np.arange(-r, r + 2)
    du, dv = np.meshgrid(offs, offs)
    for i, (u, v) in enumerate(pixels):
        if not (r <= u <= w - 2 - r and r <= v <= h - 2 - r):
            continue
        u0, v0 = int(np.floor(u)), int(np.floor(v))
        win = depth[v0 + dv, u0 + du].astype(float)
        ok = (win > 0) & np.isfinite(win)
        if ok.mean() < min_valid_fraction:
            continue
        X = np.stack([np.ones(ok.sum()), du[ok], dv[ok]], axis=1)
        c = np.linalg.lstsq(X, win[ok], rcond=None)[0]
        if np.abs(win[ok] - X @ c).max() > max(edge_tol_m * c[0] ** 2, min_tol_m) / 2:
            continue
        fu, fv = u - u0, v - v0
        if fit_depth:
            out[i] = c[0] + c[1] * fu + c[2] * fv
        elif ok[r : r + 2, r : r + 2].all():
            cell = win[r : r + 2, r : r + 2]
            out[i] = (1 - fv) * ((1 - fu) * cell[0, 0] + fu * cell[0, 1]) + fv * (
                (1 - fu) * cell[1, 0] + fu * cell[1, 1]
            )
    return out


def test_depth_sampling_follows_its_rule_on_slopes_edges_holes_and_noise():
    """The compiled depth sampling against the rule written out plainly: sloped planes, a step
    (a link over the background), holes, noise, pixels beyond the border; both ways of taking
    the depth."""
    from obik_vision.tracking.backproject import DepthSampling

    rng = np.random.default_rng(5)
    v, u = np.mgrid[0:60, 0:80]
    depth = (1.2 + 0.004 * u - 0.003 * v).astype(np.float32)
    depth[:, 50:] += 0.3  # a step
    depth[rng.random(depth.shape) < 0.08] = np.nan  # holes
    depth[10:14, 10:14] = 0.0  # no reading
    noisy = depth + rng.normal(0, 0.0035, depth.shape).astype(np.float32)  # spreads about the tolerance
    px = rng.uniform(-3, [83, 63], (3000, 2))
    for d in (depth, noisy):
        # (the plane test alone: the nearer surface at an edge has its own test above)
        plane_only = (
            DepthSampling(near_surface=False),
            DepthSampling(fit_depth=True, edge_tol_m=0.01, near_surface=False),
        )
        for s in plane_only:
            z = sample_depth(d, px, s)
            ref = _sample_depth_reference(
                d, px, s.radius_px, s.edge_tol_m, s.min_tol_m, s.min_valid_fraction, s.fit_depth
            )
            assert (np.isfinite(z) == np.isfinite(ref)).all()
            assert 0.2 < np.isfinite(z).mean() < 0.9  # the cases are all there
            np.testing.assert_allclose(z[np.isfinite(z)], ref[np.isfinite(ref)], atol=TOL["iterative"])


def test_a_track_through_an_occlusion_keeps_its_index():
    rng = np.random.default_rng(0)
    background = _texture(rng)
    depth = np.full((240, 320), 1.0, np.float32)
    tracker = KeypointTracker(INTR, TrackerSettings(max_tracks=200))
    region = (90, 60, 230, 180)  # x0, y0, x1, y1 of the occluder
    before = None
    for k in range(15):
        img, d = background.copy(), depth.copy()
        if 5 <= k < 10:  # a grey card in front of the region, 20 cm nearer
            img[region[1] : region[3], region[0] : region[2]] = 90
            d[region[1] : region[3], region[0] : region[2]] = 0.8
        tf = tracker.step(RGBDFrame(k, k / 30.0, img, d, INTR))
        inside = (
            (tf.pixels[:, 0] > region[0] + 8)
            & (tf.pixels[:, 0] < region[2] - 8)
            & (tf.pixels[:, 1] > region[1] + 8)
            & (tf.pixels[:, 1] < region[3] - 8)
        )
        if k == 4:
            before = dict(zip(tf.ids[inside].tolist(), tf.pixels[inside]))
        if k == 7:
            assert not (set(tf.ids.tolist()) & set(before)), "occluded tracks must be lost"
    after = dict(zip(tf.ids.tolist(), tf.pixels))
    back = [i for i in before if i in after and np.linalg.norm(after[i] - before[i]) < 1.0]
    assert len(before) >= 10
    assert len(back) >= 0.7 * len(before), (len(back), len(before))


def _turning_card(n_frames: int, deg_per_frame: float, refine: bool):
    """A textured card turning about the image centre by ``deg_per_frame``; returns, for the
    tracks alive through every frame, their final pixel error against where their first pixel
    went (px)."""
    from obik_vision.tracking.refine import RefineSettings

    rng = np.random.default_rng(3)
    card = cv2.GaussianBlur(_texture(rng), (3, 3), 0.8)
    depth = np.full((240, 320), 1.0, np.float32)
    tracker = KeypointTracker(INTR, TrackerSettings(max_tracks=150, refine=RefineSettings(enabled=refine)))
    c = (159.5, 119.5)
    first = {}
    for k in range(n_frames):
        M = cv2.getRotationMatrix2D(c, k * deg_per_frame, 1.0)
        img = cv2.warpAffine(card, M, (320, 240), flags=cv2.INTER_CUBIC, borderMode=cv2.BORDER_REFLECT)
        tf = tracker.step(RGBDFrame(k, k / 30.0, img, depth, INTR))
        if k == 0:
            first = dict(zip(tf.ids.tolist(), tf.pixels.astype(float)))
    M = cv2.getRotationMatrix2D(c, (n_frames - 1) * deg_per_frame, 1.0)
    err = []
    for i, px in zip(tf.ids.tolist(), tf.pixels):
        if i in first and np.hypot(*(first[i] - c)) < 90:  # well inside the card
            err.append(np.linalg.norm(px - (M[:, :2] @ first[i] + M[:, 2])))
    return np.array(err)


def test_alignment_to_the_first_patch_does_not_drift_on_a_turning_surface():
    """KLT's translation model drifts on a patch that turns 6 degrees a frame; each track's
    affine alignment to the patch where it was born does not."""
    aligned = _turning_card(30, 6.0, refine=True)
    klt = _turning_card(30, 6.0, refine=False)
    assert len(aligned) >= 20, len(aligned)
    # (measured: 0.06 px aligned, 6.7 px KLT alone; the images' own resampling is worth ~0.05 px)
    assert np.median(aligned) < 0.1, np.median(aligned)
    assert np.median(aligned) < 0.05 * np.median(klt), (np.median(aligned), np.median(klt))


def test_a_surface_creeping_under_the_standing_threshold_is_followed():
    """A card turning 0.01 degree a frame moves its points by under 0.02 px a frame, where a
    track counts as standing and skips its alignment; its motion adds up, and the track is
    aligned again once it has crept that far."""
    err = _turning_card(100, 0.01, refine=True)
    assert len(err) >= 20, len(err)
    # (measured: 0.07 px; held where they were, the tracks ended 0.65 px behind)
    assert np.median(err) < 0.15, np.median(err)


def test_a_track_ends_when_something_passes_in_front_before_it_covers_the_point():
    rng = np.random.default_rng(1)
    background = _texture(rng)
    depth = np.full((240, 320), 1.0, np.float32)
    tracker = KeypointTracker(INTR, TrackerSettings(max_tracks=200))
    tf = tracker.step(RGBDFrame(0, 0.0, background, depth, INTR))
    target = int(np.argmin(np.abs(tf.pixels[:, 0] - 160) + np.abs(tf.pixels[:, 1] - 120)))
    tid, (u, _v) = int(tf.ids[target]), tf.pixels[target]
    # a card 10 cm nearer slides in from the left; its edge stops 4 px short of the point
    img, d = background.copy(), depth.copy()
    x1 = int(u) - 4
    img[:, :x1] = 60
    d[:, :x1] = 0.9
    tf = tracker.step(RGBDFrame(1, 1 / 30.0, img, d, INTR))
    assert tid not in tf.ids.tolist()
    # the same frame without the card keeps it
    tracker = KeypointTracker(INTR, TrackerSettings(max_tracks=200))
    tracker.step(RGBDFrame(0, 0.0, background, depth, INTR))
    assert tid in tracker.step(RGBDFrame(1, 1 / 30.0, background, depth, INTR)).ids.tolist()


def test_a_track_on_a_surface_approaching_fast_keeps_its_index_and_a_step_in_depth_ends_it():
    """A card coming straight at the camera, faster and faster up to 4 cm a frame: near the
    image centre its points barely move across the image, so only the steady rate tells this
    motion from an occlusion. A step of 14 cm after that (the track slid onto something behind)
    still ends the track. (A track's first step is judged as from standing still: it has no
    rate yet.)"""
    rng = np.random.default_rng(2)
    card = cv2.GaussianBlur(_texture(rng), (3, 3), 0.8)
    tracker = KeypointTracker(INTR, TrackerSettings(max_tracks=200))
    c = (159.5, 119.5)
    central = None
    steps = np.minimum(0.005 + 0.01 * np.arange(10), 0.04)  # m a frame, frame to frame
    for k in range(11):
        z = 1.6 - steps[:k].sum()
        M = cv2.getRotationMatrix2D(c, 0.0, 1.6 / z)
        img = cv2.warpAffine(card, M, (320, 240), flags=cv2.INTER_CUBIC, borderMode=cv2.BORDER_REFLECT)
        depth = np.full((240, 320), z, np.float32)
        if k == 10:  # the same image, but the depth steps back by 10 cm after the steady approach
            depth += 0.14
        tf = tracker.step(RGBDFrame(k, k / 30.0, img, depth, INTR))
        if k == 0:
            near = np.hypot(tf.pixels[:, 0] - c[0], tf.pixels[:, 1] - c[1]) < 40
            central = set(tf.ids[near].tolist())
            assert len(central) >= 8, len(central)
        elif k < 10:
            kept = central & set(tf.ids.tolist())
            assert len(kept) >= 0.8 * len(central), (k, len(kept), len(central))
    # (the same image comes back within the re-identification gate: lost, then found again)
    assert len(central & set(tf.lost.tolist())) >= 0.8 * len(central), "a step in depth must end the tracks"


def _noisy_static_plane(settings: TrackerSettings, n_frames: int = 20, z: float = 1.5):
    """A textured plane at ``z`` seen through the D435 depth noise model; returns the fraction of
    frames in which the first frame's tracks have a point, the RMS error of their depths (m) and
    the model's sigma_z there."""
    from obik_vision.sim.depth_noise import DepthNoiseModel

    rng = np.random.default_rng(2)
    img = _texture(rng)
    ideal = np.full((240, 320), z, np.float32)
    noise = DepthNoiseModel()
    tracker = KeypointTracker(INTR, settings)
    first, errors, seen = None, [], 0
    for k in range(n_frames):
        tf = tracker.step(RGBDFrame(k, k / 30.0, img, noise.apply(ideal, img, rng), INTR))
        if first is None:
            first = tf.ids.copy()
        z_first = tf.points_cam[np.isin(tf.ids, first), 2]
        seen += np.isfinite(z_first).sum()
        errors.append(z_first - z)
    err = np.concatenate(errors)
    return seen / (len(first) * n_frames), float(np.sqrt(np.nanmean(err**2))), noise.sigma_z(z)


def test_depth_tolerances_follow_the_cameras_depth_noise():
    """With a D435's depth noise (5.6 mm at 1.5 m) an ideal camera's tolerances reject the depth of
    a still plane's tracks in a fifth of the frames; told the noise, the tracker keeps them, and
    its depth (the window's fitted plane) is less noisy than a pixel's. (Measured: 80% against
    96% of frames; depth RMS 0.77 sigma_z.)"""
    from obik_vision.sim.depth_noise import DepthNoiseModel

    ideal_seen, _, _ = _noisy_static_plane(TrackerSettings(max_tracks=150))
    c = DepthNoiseModel().coefficient_per_m
    seen, rms, sigma = _noisy_static_plane(TrackerSettings(max_tracks=150, depth_noise_per_m=c))
    assert ideal_seen < 0.9, ideal_seen
    assert seen > 0.95, seen
    assert rms < 0.85 * sigma, (rms, sigma)


@pytest.mark.slow
def test_track_command_end_to_end(tmp_path, small_recording):
    folder, _ = small_recording
    out = tmp_path / "tracks.npz"
    proc = run_cli("obik-track", str(folder), "--out", str(out), "--rrd", str(tmp_path / "t.rrd"), "-q")
    assert proc.returncode == 0, proc.stderr
    tracks = read_tracks(out)
    assert tracks.n_frames == 24 and tracks.n_points > 20
    assert tracks.meta["source"] == "klt" and tracks.meta["tracker"]["max_tracks"] == 300
    assert np.isnan(tracks.positions[~tracks.visible]).all()
    assert (tmp_path / "t.rrd").is_file()


@pytest.mark.slow
def test_track_command_bad_inputs(tmp_path, small_recording):
    folder, _ = small_recording
    (tmp_path / "empty").mkdir()
    proc = run_cli("obik-track", str(tmp_path / "empty"), "--out", str(tmp_path / "a.npz"))
    assert "empty" in one_error_line(proc, "obik-track")
    bad = tmp_path / "bad"
    shutil.copytree(folder, bad)
    (bad / "depth" / "000003.png").unlink()
    proc = run_cli("obik-track", str(bad), "--out", str(tmp_path / "a.npz"))
    assert "depth: 23 images, but meta.json says 24 frames" in one_error_line(proc, "obik-track")
    shutil.rmtree(bad)
    shutil.copytree(folder, bad)
    cv2.imwrite(str(bad / "depth" / "000003.png"), np.zeros((60, 80), np.uint16))
    proc = run_cli("obik-track", str(bad), "--out", str(tmp_path / "a.npz"))
    assert "depth/000003.png: expected a 160x120" in one_error_line(proc, "obik-track")
    (bad / "intrinsic.json").write_text(json.dumps({"width": "x"}))
    proc = run_cli("obik-track", str(bad), "--out", str(tmp_path / "a.npz"))
    assert "intrinsic.json: not in Open3D's intrinsic layout" in one_error_line(proc, "obik-track")
    cal = tmp_path / "cal.json"
    cal.write_text(json.dumps({"schema": "obik.noise/1", "sigma_m": 0.001}))
    proc = run_cli("obik-track", str(folder), "--out", str(tmp_path / "a.npz"), "--depth-noise", str(cal))
    assert "cal.json: needs a non-negative number depth_coefficient_per_m" in one_error_line(proc, "obik-track")
    assert not (tmp_path / "a.npz").exists()


def test_blank_images_give_zero_tracks_and_a_warning(tmp_path, small_recording):
    folder, _ = small_recording
    blank = tmp_path / "blank"
    shutil.copytree(folder, blank)
    for p in (blank / "color").glob("*.png"):
        cv2.imwrite(str(p), np.full((120, 160, 3), 100, np.uint8))
    out = tmp_path / "tracks.npz"
    proc = run_cli("obik-track", str(blank), "--out", str(out))
    assert proc.returncode == 0, proc.stderr
    assert "no trackable corners" in proc.stderr
    assert read_tracks(out).n_points == 0


@pytest.mark.slow
def test_record_and_track_a_real_bag(tmp_path):

    from .test_sources import BAG

    if not BAG.is_file():
        pytest.skip(f"real recording not found: {BAG} (../shared/realdata is absent)")
    proc = run_cli("obik-track", str(BAG), "--out", str(tmp_path / "bag.npz"), "-q")
    assert proc.returncode == 0, proc.stderr
    tracks = read_tracks(tmp_path / "bag.npz")
    assert tracks.n_frames == 1 and tracks.n_points > 10
    assert tracks.intrinsics.fx == pytest.approx(613.2, abs=0.5)
    proc = run_cli("obik-record", "--source", str(BAG), "--out", str(tmp_path / "frames"), "-q")
    assert proc.returncode == 0, proc.stderr
    meta = json.loads((tmp_path / "frames" / "meta.json").read_text())
    assert meta["frame_count"] == 1 and meta["source"]["kind"] == "camera"


def test_record_from_a_live_camera_without_one(tmp_path):
    proc = run_cli("obik-record", "--source", "realsense", "--frames", "5", "--out", str(tmp_path / "live"))
    assert not (tmp_path / "live").exists()
    assert "no RealSense device connected" in one_error_line(proc, "obik-record")


def test_a_tracker_told_where_to_look_detects_only_there_and_ends_what_it_is_told():
    """The run-time front end's controls: retired tracks end for good (no re-identification),
    new corners come only within the seeds' squares, and depth changes are looked for in the
    region only (outside it every pixel counts as changed: no track there stands still)."""
    rng = np.random.default_rng(4)
    img = np.full((240, 320, 3), 128, np.uint8)
    for _ in range(1500):  # dense small squares: corners everywhere
        x, y, s = rng.integers(0, 320), rng.integers(0, 240), rng.integers(3, 9)
        color = tuple(int(c) for c in rng.integers(0, 256, 3))
        cv2.rectangle(img, (int(x), int(y)), (int(x + s), int(y + s)), color, -1)
    depth = np.full((240, 320), 1.0, np.float32)
    frame = lambda k: RGBDFrame(k, k / 30.0, img, depth, INTR)  # noqa: E731
    tr = KeypointTracker(INTR, TrackerSettings(max_tracks=400, detect_every=1))
    first = tr.step(frame(0))
    retired = first.ids[::2]
    tr.retire(retired)
    assert not np.isin(tr.ids, retired).any()
    kept = tr.ids.copy()
    # free some room near two seeds, then look only there
    seeds = np.array([[80.0, 60.0], [240.0, 180.0]])
    near = (np.abs(tr.pixels[:, None, :] - seeds[None]).max(axis=2) <= 30).any(axis=1)
    tr.retire(tr.ids[near])
    out = tr.step(frame(1), region=(40, 20, 300, 220), seeds=seeds, seed_radius_px=16)
    assert tr.region == (40, 20, 300, 220)
    new = out.born | out.reidentified
    assert new.sum() >= 2
    assert not out.reidentified.any() and not np.isin(out.ids[new], retired).any()
    gap = np.abs(out.pixels[new, None, :] - seeds[None]).max(axis=2).min(axis=1)
    assert (gap <= 16.5).all(), gap
    assert np.isin(kept[~near], out.ids).mean() > 0.95  # the others carried on
    changed = tr.depth_change_mask(depth)  # (a third frame, the same depth)
    assert (changed[:10] == 255).all() and (changed[:, :30] == 255).all()
    assert (changed[60:180, 80:260] == 0).all()


def test_the_ratio_test_matches_one_to_one_among_the_allowed_pairs():
    """Lowe's ratio test as the tracker's re-identification and the front end use it: nearest
    within the bound and clearly nearer than the next, a column two rows want goes to neither,
    and pairs not allowed are not looked at (not even as the next nearest)."""
    from obik_vision.features import ratio_match

    d = np.array(
        [
            [10, 40, 90],  # clear: column 0
            [30, 35, 90],  # 30 not below 0.75 * 35: none
            [90, 12, 13],  # 12 against 13: none, unless column 2 is not allowed
            [90, 90, 5],  # clear: column 2 ...
            [90, 90, 6],  # ... which this row wants too: neither gets it
            [60, 90, 90],  # beyond the bound
        ]
    )
    rows, cols = ratio_match(d, 40, 0.75)
    assert rows.tolist() == [0] and cols.tolist() == [0]
    allowed = np.ones(d.shape, bool)
    allowed[2, 2] = allowed[4, 2] = False
    rows, cols = ratio_match(d, 40, 0.75, allowed)
    assert rows.tolist() == [0, 2, 3] and cols.tolist() == [0, 1, 2]
    rows, cols = ratio_match(d[:, :1], 40, 0.75, np.array([False]))  # nothing allowed
    assert len(rows) == len(cols) == 0
    rows, _ = ratio_match(np.zeros((0, 3)), 40, 0.75)
    assert rows.shape == (0,)


@pytest.mark.slow
def test_paper_2r_from_pixels_at_640x480_is_the_right_chain():
    """The paper's mechanism from its own images, as bench_observe and obik-run paper-2r-image take
    it (640x480, the paper's 100 frames, tracked, identified with the noise estimated): three
    bodies, two revolute joints in a chain. At 160x120 the links show too few corners for this,
    so the small tests could not see two regressions here (a wrong-observation gate that set
    aside the elbow's tracks; a 'cannot decide' level below the pose jitter of image tracks)."""
    from obik_vision.identify.pipeline import identify
    from obik_vision.sim.excitation import make_policy
    from obik_vision.sim.simulator import SimulatedSource

    sim = Simulator(load_scene("paper-2r"), 640, 480)
    policy = make_policy("paper", sim, 100, np.random.default_rng(0))
    tracks = track_source(SimulatedSource(sim, policy, 100), sim.intrinsics)
    sim.close()
    ident = identify(tracks)
    assert ident.clustering.n_bodies == 3
    assert ident.structure.kind == "chain"
    assert [j.type for j in ident.structure.joints] == ["revolute", "revolute"]


def _thin_bar_over_a_busy_background(settings: TrackerSettings, n_frames: int = 30):
    """A 12 px wide textured bar sliding over a textured background that fills the budget;
    returns the tracks on the bar per frame (mean over the last 10)."""
    rng = np.random.default_rng(7)
    background = _texture(rng)
    bar = _texture(rng, 12, 90)
    tracker = KeypointTracker(INTR, settings)
    on_bar = []
    for k in range(n_frames):
        img = background.copy()
        depth = np.full((240, 320), 1.5, np.float32)
        x0, y0 = 100 + 2 * k, 110
        img[y0 : y0 + 12, x0 : x0 + 90] = bar
        depth[y0 : y0 + 12, x0 : x0 + 90] = 1.0
        tf = tracker.step(RGBDFrame(k, k / 30.0, img, depth, INTR))
        u, v = tf.pixels[:, 0], tf.pixels[:, 1]
        on_bar.append(int(((u >= x0) & (u < x0 + 90) & (v >= y0) & (v < y0 + 12)).sum()))
    return float(np.mean(on_bar[-10:]))


def test_the_track_budget_goes_where_the_image_moves():
    """With the background able to take every track (100 at the usual spacing), a thin moving
    bar gets room (the still background's tracks beyond 3/4 of the budget retire, those farthest
    from the motion first) and tracks at the moving parts' spacing until they are
    ``sparse_tracks`` within a few cells: more than twice what it gets without the motion
    budget (7.8 against 3.0 when written; at the usual spacing one row of tracks fits across
    the bar, and the budget is the background's)."""
    budget = TrackerSettings(max_tracks=100, moving_spacing_px=4)
    plain = replace(budget, moving_spacing_px=0)
    with_budget, without = _thin_bar_over_a_busy_background(budget), _thin_bar_over_a_busy_background(plain)
    assert with_budget >= budget.sparse_tracks and with_budget >= 2 * without, (with_budget, without)


def test_a_plain_link_is_tracked_by_its_corners():
    """A plain square moving over a plain background has no feature but its corners, each on a
    depth edge: the tracker follows them there, with the square's depth (without the nearer
    surface's depth it has none), and none of the tracks is the background's."""
    from obik_vision.tracking.backproject import DepthSampling

    def run(settings):
        tracker = KeypointTracker(INTR, settings)
        good = bad = 0
        for k in range(20):
            img = np.full((240, 320, 3), 60, np.uint8)
            depth = np.full((240, 320), 1.5, np.float32)
            box = cv2.boxPoints(((120.0 + 2 * k, 110.0), (50.0, 30.0), 20.0 + k))  # turning as it slides
            cv2.fillConvexPoly(img, np.rint(box * 16).astype(np.int32), (200, 180, 40), cv2.LINE_AA, 4)
            cv2.fillConvexPoly(depth, np.rint(box).astype(np.int32), 1.0)
            tf = tracker.step(RGBDFrame(k, k / 30.0, img, depth, INTR))
            if k >= 10:
                on = np.isclose(tf.points_cam[:, 2], 1.0, atol=0.01)
                good, bad = good + int(on.sum()), bad + int((~on).sum())
        return good / 10, bad

    grey = TrackerSettings(moving_spacing_px=4, relief_fraction=0.0)  # (corners in the grey image only)
    corners, wrong = run(grey)
    assert corners >= 3 and wrong == 0, (corners, wrong)
    assert run(replace(grey, depth=DepthSampling(near_surface=False)))[0] == 0
    corners, wrong = run(TrackerSettings(moving_spacing_px=4))  # and in the relief image
    assert corners >= 3 and wrong == 0, (corners, wrong)
    assert run(TrackerSettings())[0] == 0  # (the motion budget is off by default)


def _plain_bar_over_a_busy_background(settings: TrackerSettings, n_frames: int = 30):
    """A plain 14 px wide bar sliding (4 px a frame) and turning (2 degrees a frame) over a
    textured background; returns (tracks on the bar per frame, their median age in frames),
    over the last 10 frames."""
    rng = np.random.default_rng(3)
    background = _texture(rng)
    tracker = KeypointTracker(INTR, settings)
    on_bar, born, ages = [], {}, []
    for k in range(n_frames):
        img = background.copy()
        depth = np.full((240, 320), 1.5, np.float32)
        box = cv2.boxPoints(((100.0 + 4 * k, 120.0), (90.0, 14.0), 10.0 + 2 * k))
        cv2.fillConvexPoly(img, np.rint(box * 16).astype(np.int32), (200, 180, 40), cv2.LINE_AA, 4)
        cv2.fillConvexPoly(depth, np.rint(box).astype(np.int32), 1.0)
        tf = tracker.step(RGBDFrame(k, k / 30.0, img, depth, INTR))
        on = np.isclose(tf.points_cam[:, 2], 1.0, atol=0.01)
        for i in tf.ids[on]:
            born.setdefault(int(i), k)
        if k >= n_frames - 10:
            on_bar.append(int(on.sum()))
            ages += [k - born[int(i)] for i in tf.ids[on]]
    return float(np.mean(on_bar)), float(np.median(ages)) if ages else 0.0


def test_a_plain_link_over_texture_is_followed_in_the_relief_image():
    """A plain bar's only corners are its silhouette's, and in grey the KLT window there is
    mostly the still background's texture: the tracks stay behind and end within a few frames.
    In the relief image (what stands in front of its surroundings) the background is flat: the
    bar's corners are followed (when written: 4.1 tracks a frame, median age 6 frames, against
    2.6 tracks and 1 frame without it; none at all without the motion budget)."""
    budget = TrackerSettings(moving_spacing_px=4)
    n, age = _plain_bar_over_a_busy_background(budget)
    n0, age0 = _plain_bar_over_a_busy_background(replace(budget, relief_fraction=0.0))
    assert n >= 3 and age >= 5 and age >= 3 * age0, (n, age, n0, age0)


def test_the_relief_image_shows_what_stands_in_front_and_not_a_slanted_floor():
    """A floor seen at a slant (depth growing down the image, 1 to 3 m) is not in front of
    itself anywhere; a 10 px bar 20 cm above it is, all of it; a hole in the depth is not."""
    tracker = KeypointTracker(INTR, TrackerSettings(moving_spacing_px=4))
    v = np.arange(240, dtype=np.float32)[:, None]
    floor = 1.0 / (1.0 - 0.6 * v / 239)  # a plane: its disparity is affine in v
    depth = np.repeat(floor, 320, axis=1).astype(np.float32)
    depth[100:110, 50:250] -= 0.2
    depth[200:205, 10:20] = np.nan
    r = tracker.relief(depth)
    assert (r[101:109, 60:240] == 255).all()  # (the 3 x 3 smoothing takes the rows at its edges)
    others = np.ones_like(r, bool)
    others[98:112, 48:252] = False
    assert (r[others] == 0).all(), int(r[others].max())
