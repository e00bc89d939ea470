"""The simulated camera's depth noise model and the noise calibration that measures it."""

import json
from dataclasses import replace

import numpy as np
import pytest

from obik_vision.errors import InputError
from obik_vision.io.model import read_depth_noise
from obik_vision.resources import CALIB_DIR
from obik_vision.sim.depth_noise import DepthNoiseModel

from .helpers import chain_world, one_error_line, run_cli

D435 = CALIB_DIR / "d435.json"


def test_depth_noise_grows_with_the_square_of_distance():
    model = DepthNoiseModel(correlation_px=0.0, depth_unit_m=0.0, edge_hole_px=0, dark_hole_prob=0.0)
    rng = np.random.default_rng(0)
    rgb = np.full((200, 200, 3), 128, np.uint8)
    for z in (0.8, 1.5, 3.0):
        depth = np.full((200, 200), z, np.float32)
        noisy = model.apply(depth, rgb, rng)
        assert np.nanstd(noisy - depth) == pytest.approx(model.sigma_z(z), rel=0.05)


def test_quantisation_holes_and_correlation():
    model = DepthNoiseModel()
    rng = np.random.default_rng(1)
    depth = np.full((120, 160), 1.5, np.float32)
    depth[:, 80:] = 2.5  # a depth edge
    rgb = np.full((120, 160, 3), 128, np.uint8)
    rgb[:20, :20] = 5  # a dark patch
    noisy = model.apply(depth, rgb, rng)
    ok = np.isfinite(noisy)
    np.testing.assert_allclose(noisy[ok] / 0.001, np.round(noisy[ok] / 0.001), atol=1e-3)  # 1 mm steps
    assert not ok[:, 79:81].any()  # holes on the edge
    assert 0.3 < (~ok[:20, :20]).mean() < 0.7  # about half the dark patch
    assert ok[50:70, 30:50].all()
    # the field is smooth: neighbours correlate
    e = (noisy - depth)[30:90, 10:70]
    assert np.corrcoef(e[:, :-1].ravel(), e[:, 1:].ravel())[0, 1] > 0.5


@pytest.mark.slow
def test_calibration_recovers_the_model(tmp_path):
    out = tmp_path / "still"
    proc = run_cli(
        "obik-record",
        "--scene",
        "paper-2r",
        "--excitation",
        "still",
        "--frames",
        "30",
        "--width",
        "320",
        "--height",
        "240",
        "--depth-noise",
        D435,
        "--out",
        str(out),
        "-q",
    )
    assert proc.returncode == 0, proc.stderr
    proc = run_cli("obik-calibrate-noise", str(out), "--out", str(tmp_path / "cal.json"), "-q")
    assert proc.returncode == 0, proc.stderr
    cal = json.loads((tmp_path / "cal.json").read_text())
    model = read_depth_noise(D435)
    assert cal["schema"] == "obik.noise/1"
    assert cal["depth_coefficient_per_m"] == pytest.approx(model.coefficient_per_m, rel=0.2)
    assert cal["sigma_m"] > 0


@pytest.mark.slow
def test_calibration_of_a_moving_scene_is_refused(tmp_path, small_recording):
    folder, _ = small_recording
    proc = run_cli("obik-calibrate-noise", str(folder), "--out", str(tmp_path / "cal.json"))
    line = one_error_line(proc, "obik-calibrate-noise")
    assert "static" in line or "tracks are seen" in line
    assert not (tmp_path / "cal.json").exists()


def test_bad_noise_model_files(tmp_path):
    (tmp_path / "a.json").write_text(json.dumps({"schema": "obik.depthnoise/1", "subpixell": 0.1}))
    with pytest.raises(InputError, match="unknown entries subpixell"):
        read_depth_noise(tmp_path / "a.json")
    (tmp_path / "b.json").write_text(json.dumps({"schema": "obik.noise/1"}))
    with pytest.raises(InputError, match="expected 'obik.depthnoise/1'"):
        read_depth_noise(tmp_path / "b.json")


def _static_cloud(rng, n=200, frames=40, a=0.001, c=0.001):
    """Static points at depths 1-2.5 m whose noise per axis is sqrt(a^2 + (c z^2)^2)."""
    ref = np.stack([rng.uniform(-0.5, 0.5, n), rng.uniform(-0.4, 0.4, n), rng.uniform(1.0, 2.5, n)], axis=1)
    sigma = np.sqrt(a**2 + (c * ref[:, 2] ** 2) ** 2)
    pos = ref[:, None] + rng.standard_normal((n, frames, 3)) * sigma[:, None, None]
    return pos, np.ones((n, frames), bool)


def test_the_noise_is_fitted_against_depth():
    from obik_vision.identify.noise import depth_noise

    pos, vis = _static_cloud(np.random.default_rng(0))
    fit = depth_noise(pos, vis)
    assert fit.floor_m == pytest.approx(0.001, rel=0.2)
    assert fit.coefficient_per_m == pytest.approx(0.001, rel=0.1)
    assert float(fit.sigma_m(2.5)) == pytest.approx(np.hypot(0.001, 0.001 * 2.5**2), rel=0.1)
    # the same noise at every depth: no growth to report
    flat, vis = _static_cloud(np.random.default_rng(1), c=0.0)
    fit = depth_noise(flat, vis)
    assert fit is None or float(fit.sigma_m(2.5)) < 1.3 * float(fit.sigma_m(1.0))


def _jittered_world(jitter_m: float, seed: int = 0):
    """A chain whose static base's points share one random offset a frame."""
    w = chain_world(rng_seed=2 + seed, sigma_m=0.0003, missing=0.0, points=12)
    rng = np.random.default_rng(5 + seed)
    shift = rng.standard_normal((1, w.tracks.n_frames, 3)) * jitter_m * (w.body == 0)[:, None, None]
    return replace(w.tracks, positions=w.tracks.positions + shift)


def test_the_static_bodys_pose_jitter_is_measured_and_reported():
    from obik_vision.identify.pipeline import identify

    def ratio(ident):
        (note,) = [n for n in ident.notes if "pose jitters" in n]
        return float(note.split(" times what")[0].rsplit(" ", 1)[1])

    # each point's own noise alone: the ground's pose scatters as its points predict
    assert ratio(identify(_jittered_world(0.0), 0.0003)) < 1.5
    # 0.15 mm shared by the base's points a frame, 1.7 times what 12 points of 0.3 mm give their
    # centroid: a pose jitter the rigid distances cannot see
    assert ratio(identify(_jittered_world(0.00015), 0.0003)) > 1.5


def test_with_no_noise_given_the_grounds_shared_jitter_is_not_taken_for_its_points_noise():
    from obik_vision.identify.pipeline import identify

    still, shaken = identify(_jittered_world(0.0)), identify(_jittered_world(0.001))
    # 1 mm a frame shared by the base's 12 points of 0.3 mm each: their temporal scatter is
    # 1.04 mm, their own noise 0.3 mm, and the offset they share is removed before it is read
    assert still.sigma_m == pytest.approx(0.0003, rel=0.15)
    assert shaken.sigma_m == pytest.approx(still.sigma_m, rel=1e-6)
    assert shaken.structure.static_bodies == (0,) and [j.type for j in shaken.structure.joints] == ["revolute"] * 2
    assert any("added to its relations' noise" in n for n in shaken.notes)


def test_the_offset_static_points_share_a_frame_is_removed_where_some_are_not_seen():
    from obik_vision.identify.noise import estimate_noise

    rng = np.random.default_rng(2)
    pos, vis = _static_cloud(rng, c=0.0)  # 1 mm a coordinate at every depth
    vis = rng.random(vis.shape) < 0.7
    pos = np.where(vis[..., None], pos, np.nan)
    shaken = pos + rng.standard_normal((1, pos.shape[1], 3)) * 0.003
    sigma, n = estimate_noise(pos, vis)
    assert n == len(pos) and sigma == pytest.approx(0.001, rel=0.1)
    assert estimate_noise(shaken, vis)[0] == pytest.approx(sigma, rel=0.05)
