"""Real-camera sources: RealSense .bag and live, TUM RGB-D, Open3D recorder folders, open_source.

Real recordings are read from ../shared/realdata (never copied into the project); tests that need
them skip, saying why, where that folder is absent.
"""

from __future__ import annotations

import json
import logging
import pathlib
import subprocess
import sys
import textwrap

import cv2
import numpy as np
import open3d as o3d
import pytest

from obik_vision.camera import CameraIntrinsics, FrameSource, RGBDFrame
from obik_vision.errors import InputError
from obik_vision.io.frames import FramesFolder, FramesWriter
from obik_vision.sources import (
    Open3DRecorderFolder,
    RSBagSource,
    TUMSource,
    detect_kind,
    open_source,
    rosbag,
)
from obik_vision.sources.align import DepthToColour, StreamCamera
from obik_vision.sources.common import associate, depth_to_metres, find_gaps, register_depth
from obik_vision.sources.tum import TUM_CAMERAS, TUM_DEFAULT_CAMERA

from .helpers import TOL
from .rosbag_synth import synthetic_bag

REALDATA = pathlib.Path(__file__).resolve().parents[1].parent / "shared" / "realdata"
BAG = REALDATA / "realsense-d435" / "single_depth_color_640x480.bag"
TUM_COLOUR = REALDATA / "tum-frame" / "TUM_color.png"
TUM_DEPTH = REALDATA / "tum-frame" / "TUM_depth.png"
REPO = pathlib.Path(__file__).resolve().parents[1]


def _need(path: pathlib.Path) -> pathlib.Path:
    if not path.is_file():
        pytest.skip(f"real recording {path} absent (../shared/realdata is not beside the project)")
    return path


# ---------------------------------------------------------------------------------------------
# RealSense .bag: the real D435 recording


@pytest.fixture(scope="module")
def bag_read():
    """(RSBagSource, its frames) of the real D435 bag, read once."""
    source = RSBagSource(_need(BAG))
    return source, list(source)


@pytest.fixture(scope="module")
def open3d_bag_frame():
    """Open3D's own reading of the real bag: (metadata, RGBDImage of the first frame)."""
    reader = o3d.t.io.RSBagReader()
    assert reader.open(str(_need(BAG)))
    metadata, rgbd = reader.metadata, reader.next_frame()
    reader.close()
    return metadata, rgbd


def test_real_bag_yields_an_aligned_metric_frame_with_colour_intrinsics(bag_read):
    source, frames = bag_read
    assert isinstance(source, FrameSource)
    assert source.frame_count == 1 and len(frames) == 1 and source.dropped_frames == ()
    K = source.intrinsics
    assert (K.width, K.height) == (640, 480)
    np.testing.assert_allclose([K.fx, K.fy, K.cx, K.cy], [613.20, 613.42, 319.94, 239.18], atol=0.01)
    assert source.depth_units_per_m == pytest.approx(1000.0, rel=1e-6)
    frame = frames[0]
    assert frame.index == 0 and frame.time_s == 0.0 and frame.intrinsics == K
    assert frame.rgb.shape == (480, 640, 3) and frame.rgb.dtype == np.uint8
    assert frame.depth_m.shape == (480, 640) and frame.depth_m.dtype == np.float32
    valid = np.isfinite(frame.depth_m)
    assert 0.95 < valid.mean() < 1.0 and (frame.depth_m[valid] > 0).all()
    # The raw depth stream's median is 1.47 m; aligned to the narrower colour view it is 1.54 m.
    assert 1.4 < float(np.median(frame.depth_m[valid])) < 1.6


def test_real_bag_alignment_is_librealsenses_bit_for_bit(bag_read, open3d_bag_frame):
    """Open3D (librealsense's pipeline) played this bag's one colour frame with its second depth
    frame; aligning that depth frame here gives librealsense's aligned depth exactly."""
    source, frames = bag_read
    _, rgbd = open3d_bag_frame
    np.testing.assert_array_equal(frames[0].rgb, rgbd.color.as_tensor().numpy())  # RGB8 stream, kept as is
    with rosbag.Bag(_need(BAG)) as bag:
        second = rosbag.image(bag.message(source.depth_topic, 1), "depth frame 1").pixels
    assert source.align.boxes  # D435 depth is the coarser image: a depth pixel covers a box of colour pixels
    np.testing.assert_array_equal(source.align(second), rgbd.depth.as_tensor().numpy()[..., 0])


def test_real_bag_colour_is_paired_with_the_depth_frame_recorded_nearest(bag_read):
    source, frames = bag_read
    with rosbag.Bag(_need(BAG)) as bag:
        depth_ns = bag.index.message_times_ns[source.depth_topic]
        colour_ns = bag.index.message_times_ns[source.colour_topic]
        nearest = int(np.argmin(np.abs(depth_ns - colour_ns[0])))
        raw = rosbag.image(bag.message(source.depth_topic, nearest), "nearest depth frame").pixels
    # 54 ms before the colour frame; the other, which librealsense pairs (see RSBagSource), is 114 ms after it
    assert nearest == 0
    aligned = source.align(raw)
    np.testing.assert_array_equal(np.isnan(frames[0].depth_m), aligned == 0)
    np.testing.assert_allclose(frames[0].depth_m[aligned > 0], aligned[aligned > 0] / 1000.0, rtol=TOL["float32_rel"])


def test_bag_backprojection_matches_open3ds_point_cloud(bag_read, open3d_bag_frame):
    source, _ = bag_read
    metadata, rgbd = open3d_bag_frame
    K = source.intrinsics
    pinhole = o3d.camera.PinholeCameraIntrinsic(K.width, K.height, K.fx, K.fy, K.cx, K.cy)
    cloud = o3d.geometry.PointCloud.create_from_depth_image(
        rgbd.depth.to_legacy(),
        pinhole,
        np.eye(4),
        depth_scale=metadata.depth_scale,
        depth_trunc=1e6,  # no truncation
        stride=1,
        project_valid_depth_only=False,  # one point per pixel, in row-major order
    )
    theirs = np.asarray(cloud.points).reshape(K.height, K.width, 3)
    rng = np.random.default_rng(0)
    v, u = rng.integers(0, K.height, 2000), rng.integers(0, K.width, 2000)
    depth_m = depth_to_metres(rgbd.depth.as_tensor().numpy()[..., 0], source.depth_units_per_m)
    ours = K.backproject(np.stack([u, v], axis=-1), depth_m[v, u])
    np.testing.assert_array_equal(np.isnan(ours), np.isnan(theirs[v, u]))
    both = np.isfinite(ours).all(axis=1)
    assert both.mean() > 0.9
    assert np.abs(ours[both] - theirs[v, u][both]).max() < 1e-3


def _librealsense_framesets(path: pathlib.Path) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """pyrealsense2's playback of a bag, every frame (not real time): per colour+depth frameset,
    (colour, raw depth, depth aligned to colour by its rs2::align)."""
    rs = pytest.importorskip("pyrealsense2", reason="pyrealsense2 (the [realsense] extra) is not installed")
    pipe, config = rs.pipeline(), rs.config()
    rs.config.enable_device_from_file(config, str(path), repeat_playback=False)
    profile = pipe.start(config)
    profile.get_device().as_playback().set_real_time(False)
    align, out = rs.align(rs.stream.color), []
    try:
        while True:
            ok, frames = pipe.try_wait_for_frames(1000)  # playback's end: no frame for 1 s
            if not ok:
                return out
            colour, depth = frames.get_color_frame(), frames.get_depth_frame()
            if colour and depth:
                aligned = align.process(frames).get_depth_frame()
                out.append(tuple(np.asanyarray(f.get_data()).copy() for f in (colour, depth, aligned)))
    finally:
        pipe.stop()


def test_real_bag_alignment_is_pyrealsense2s_bit_for_bit_with_its_rounding(bag_read):
    """pyrealsense2 2.59 rounds a projected corner by truncation (librealsense's generic path),
    Open3D's librealsense to nearest (its SSE path): each is matched exactly in its own mode."""
    source, frames = bag_read
    [(colour, raw, theirs)] = _librealsense_framesets(_need(BAG))
    with rosbag.Bag(_need(BAG)) as bag:
        second = rosbag.image(bag.message(source.depth_topic, 1), "depth frame 1").pixels
    np.testing.assert_array_equal(raw, second)  # it pairs the colour frame with depth message 1, as Open3D does
    np.testing.assert_array_equal(colour, frames[0].rgb)
    a = source.align
    truncating = DepthToColour(a.depth, a.colour, a.depth_to_colour, source.depth_units_per_m, rounding="truncate")
    np.testing.assert_array_equal(truncating(raw), theirs)
    # the two roundings move box edges by one pixel: a third of this frame's pixels differ
    assert 0.2 < (a(raw) != theirs).mean() < 0.5


@pytest.mark.parametrize("depth_offset_s", [0.005, -0.005])
def test_librealsense_pairs_streams_in_step_as_we_do(tmp_path, depth_offset_s):
    """At 30 fps with depth 5 ms after or before colour, every colour+depth pair librealsense's
    pipeline gives is ours (it may drop the first colour frame where depth came first)."""
    times = [k / 30 for k in range(8)]
    bag = synthetic_bag(tmp_path / "step.bag", _need(BAG), times, depth_offset_s=depth_offset_s)
    source = RSBagSource(bag)
    assert source._pairs == [(k, k) for k in range(8)]
    # frame k is colour (k, 2k, 3k) and depth 1000 + k: the values name the messages paired
    theirs = [(int(c[0, 0, 0]), int(d[0, 0]) - 1000) for c, d, _ in _librealsense_framesets(bag)]
    assert len(theirs) >= 7 and theirs == source._pairs[-len(theirs) :]


# ---------------------------------------------------------------------------------------------
# RealSense .bag: synthetic recordings (real bag's message types, frames made here)


def test_bag_times_are_the_recorded_ones_and_gaps_are_reported(tmp_path, caplog):
    times = [0.0, 1 / 30, 2 / 30, 4 / 30, 5 / 30, 9 / 30]  # frames 3 and 6-8 never recorded
    bag = synthetic_bag(tmp_path / "gaps.bag", _need(BAG), times)
    with caplog.at_level(logging.INFO, logger="obik_vision.sources"):
        source = RSBagSource(bag)
    frames = list(source)
    assert [f.index for f in frames] == list(range(6))
    np.testing.assert_allclose([f.time_s for f in frames], times, atol=TOL["timestamp_s"])
    assert [(g.before, g.missing) for g in source.dropped_frames] == [(3, 1), (5, 3)]
    assert "dropped before frame 3" in caplog.text and "dropped before frame 5" in caplog.text
    for k, f in enumerate(frames):
        np.testing.assert_array_equal(f.rgb[0, 0], [k, 2 * k, 3 * k])
        np.testing.assert_allclose(f.depth_m, (1000 + k) / 1000.0, rtol=TOL["float32_rel"])
    again = list(source)  # a second pass replays the file from the start
    assert [f.time_s for f in again] == [f.time_s for f in frames]
    np.testing.assert_array_equal(again[-1].rgb, frames[-1].rgb)


def _camera(width: int = 64, height: int = 48, f: float = 100.0) -> StreamCamera:
    K = np.array([[f, 0, width / 2 - 0.5], [0, f, height / 2 - 0.5], [0, 0, 1.0]])
    return StreamCamera(width, height, K, "Brown Conrady", np.zeros(5))


def test_alignment_of_identical_cameras_is_the_identity():
    align = DepthToColour(_camera(), _camera(), np.eye(4), 1000.0)
    raw = np.random.default_rng(0).integers(0, 5000, (48, 64)).astype(np.uint16)
    assert not align.boxes
    np.testing.assert_array_equal(align(raw), raw)


def test_alignment_moves_depth_by_the_baseline_parallax_and_the_nearest_surface_wins():
    """Colour camera 5 cm to the right of depth (f = 100 px): a point at z moves 5 px / z (m) left."""
    to_colour = np.eye(4)
    to_colour[0, 3] = -0.05
    align = DepthToColour(_camera(), _camera(), to_colour, 1000.0)
    raw = np.full((48, 64), 1000, np.uint16)  # a wall at 1 m: 5 px
    raw[:, 20:30] = 500  # a post at 0.5 m in front of it: 10 px
    raw[0, :] = 0  # no reading on the top row
    out = align(raw)
    assert (out[0] == 0).all()
    np.testing.assert_array_equal(out[1:, 10:20], 500)  # the post hides the wall's columns 15-24
    np.testing.assert_array_equal(out[1:, :10], 1000)
    np.testing.assert_array_equal(out[1:, 20:25], 0)  # the wall behind the post, which depth never saw
    np.testing.assert_array_equal(out[1:, 25:59], 1000)
    np.testing.assert_array_equal(out[1:, 59:], 0)  # beyond what depth sees at the right edge


def test_a_coarser_depth_image_covers_every_colour_pixel_of_its_footprint():
    """Depth at half the colour's resolution: each depth pixel fills a 2x2 box, no holes."""
    align = DepthToColour(_camera(32, 24, 50.0), _camera(64, 48, 100.0), np.eye(4), 1000.0)
    raw = np.full((24, 32), 1500, np.uint16)
    assert align.boxes
    np.testing.assert_array_equal(align(raw), 1500)


def test_a_depth_pixel_across_the_colour_cameras_plane_fills_no_box():
    """A colour camera looking sideways, its image plane through one depth pixel: that pixel's
    corners project to opposite infinities. librealsense fills the box between them (the whole
    image); nothing is written here."""
    to_colour = np.array([[0, 0, 1, 0], [0, -1, 0, 0], [1, 0, 0, -0.005], [0, 0, 0, 1.0]])
    align = DepthToColour(_camera(32, 24, 50.0), _camera(64, 48, 100.0), to_colour, 1000.0)
    raw = np.zeros((24, 32), np.uint16)
    raw[10, 16] = 1000  # its corners 5 mm behind and 15 mm in front of the colour camera
    assert align.boxes and (align(raw) == 0).all()


@pytest.mark.parametrize("compression", ["lz4", "bz2"])
def test_compressed_bags_read_as_the_uncompressed_one(tmp_path, compression):
    times = [0.0, 1 / 30, 2 / 30]
    plain = list(RSBagSource(synthetic_bag(tmp_path / "plain.bag", _need(BAG), times)))
    packed = list(RSBagSource(synthetic_bag(tmp_path / "packed.bag", _need(BAG), times, compression=compression)))
    assert len(packed) == len(plain) == 3
    for a, b in zip(plain, packed, strict=True):
        np.testing.assert_array_equal(a.rgb, b.rgb)
        np.testing.assert_array_equal(a.depth_m, b.depth_m)


def test_colour_without_depth_near_it_is_left_out_and_said(tmp_path, caplog):
    """Depth recorded for frames 0 and 2 only: those depth frames are paired with their own colour frames."""
    bag = synthetic_bag(tmp_path / "holes.bag", _need(BAG), [0.0, 1 / 30, 2 / 30], depth_missing=(1,))
    with caplog.at_level(logging.WARNING, logger="obik_vision.sources"):
        source = RSBagSource(bag)
    frames = list(source)
    assert source.unpaired_colour == 1 and len(frames) == source.frame_count == 2
    np.testing.assert_allclose([f.time_s for f in frames], [0.0, 2 / 30], atol=TOL["timestamp_s"])
    assert [int(f.rgb[0, 0, 0]) for f in frames] == [0, 2]  # each colour frame with its own depth
    np.testing.assert_allclose([float(f.depth_m[0, 0]) for f in frames], [1.000, 1.002], rtol=TOL["float32_rel"])
    assert "1 of 3 colour frames have no depth frame within one frame period" in caplog.text


def test_bag_without_a_colour_stream_is_refused(tmp_path):
    bag = synthetic_bag(tmp_path / "depth_only.bag", _need(BAG), [0.0, 1 / 30], colour=False)
    with pytest.raises(InputError, match=r"depth_only\.bag: .*no colour stream \(it has: Depth_0\)"):
        RSBagSource(bag)


# ---------------------------------------------------------------------------------------------
# Bad input that involves Open3D or librealsense: in a subprocess, so a hang fails instead of blocking


def _run_isolated(code: str, timeout_s: float = 60.0) -> str:
    """Run ``code`` in a fresh interpreter and return its stdout; it must print the InputError.
    A reader that hangs instead of refusing fails at ``timeout_s`` (subprocess.TimeoutExpired)."""
    script = "from obik_vision.errors import InputError\ntry:\n" + textwrap.indent(textwrap.dedent(code), "    ")
    script += "\nexcept InputError as exc:\n    print('InputError:', exc)\n"
    done = subprocess.run(
        [sys.executable, "-c", script], cwd=REPO, capture_output=True, text=True, timeout=timeout_s, check=False
    )
    assert done.returncode == 0, done.stderr
    return done.stdout


def test_truncated_bag_is_refused_without_hanging(tmp_path):
    truncated = tmp_path / "truncated.bag"
    truncated.write_bytes(_need(BAG).read_bytes()[:10_240])
    out = _run_isolated(f"from obik_vision.sources import RSBagSource\nRSBagSource({str(truncated)!r})")
    assert f"InputError: {truncated}: " in out and "truncated" in out and "10240 bytes" in out


def test_bag_with_corrupt_frame_data_is_refused_without_hanging(tmp_path):
    data = bytearray(_need(BAG).read_bytes())
    data[450_000:450_016] = np.random.default_rng(2).bytes(16)  # inside a compressed chunk; the index is intact
    corrupt = tmp_path / "corrupt.bag"
    corrupt.write_bytes(bytes(data))
    out = _run_isolated(f"from obik_vision.sources import RSBagSource\nRSBagSource({str(corrupt)!r})")
    assert f"InputError: {corrupt}: " in out and "corrupt" in out


def test_random_bytes_named_bag_are_refused_without_hanging(tmp_path):
    junk = tmp_path / "junk.bag"
    junk.write_bytes(np.random.default_rng(0).bytes(20_000))
    out = _run_isolated(f"from obik_vision.sources import open_source\nopen_source({str(junk)!r})")
    assert f"InputError: {junk}: " in out and "not a ROS bag" in out


def test_live_realsense_without_a_device_fails_without_hanging():
    out = _run_isolated("from obik_vision.sources import RealSenseSource\nRealSenseSource()")
    if "InputError" not in out:
        pytest.skip(f"a RealSense camera is connected here ({out.strip()!r})")
    assert "InputError: no RealSense device connected" in out


# ---------------------------------------------------------------------------------------------
# TUM RGB-D


def _tum_folder(root: pathlib.Path, name: str, colour_times, depth_times) -> pathlib.Path:
    """A TUM-layout folder holding the real TUM frame under made-up timestamps."""
    folder = root / name
    (folder / "rgb").mkdir(parents=True)
    (folder / "depth").mkdir()
    rgb_lines, depth_lines = ["# color images", "# timestamp filename"], ["# depth maps"]
    for t in colour_times:
        (folder / "rgb" / f"{t:.6f}.png").write_bytes(_need(TUM_COLOUR).read_bytes())
        rgb_lines.append(f"{t:.6f} rgb/{t:.6f}.png")
    for t in depth_times:
        (folder / "depth" / f"{t:.6f}.png").write_bytes(_need(TUM_DEPTH).read_bytes())
        depth_lines.append(f"{t:.6f} depth/{t:.6f}.png")
    (folder / "rgb.txt").write_text("\n".join(rgb_lines) + "\n")
    (folder / "depth.txt").write_text("\n".join(depth_lines) + "\n")
    return folder


def test_tum_frame_reads_at_5000_units_per_metre(tmp_path):
    folder = _tum_folder(tmp_path, "rgbd_dataset_freiburg1_xyz", [1305031102.175304], [1305031102.160407])
    source = TUMSource(folder)
    assert isinstance(source, FrameSource) and source.frame_count == 1
    assert source.intrinsics == TUM_CAMERAS["freiburg1"]
    frame = next(iter(source))
    raw = cv2.imread(str(TUM_DEPTH), cv2.IMREAD_UNCHANGED)
    assert raw.dtype == np.uint16
    np.testing.assert_array_equal(np.isnan(frame.depth_m), raw == 0)
    np.testing.assert_allclose(frame.depth_m[raw > 0], raw[raw > 0] / 5000.0, rtol=TOL["float32_rel"])
    assert 0.5 < float(np.nanmedian(frame.depth_m)) < 5.0
    bgr = cv2.imread(str(TUM_COLOUR), cv2.IMREAD_COLOR)
    np.testing.assert_array_equal(frame.rgb, bgr[..., ::-1])
    assert frame.time_s == 0.0


def test_tum_pairs_within_20_ms_closest_first_each_depth_once(tmp_path, caplog):
    colour = [10.000, 10.033, 10.066, 10.100, 10.200]
    depth = [10.010, 10.030, 10.095, 10.250]  # 10.066 has no depth within 20 ms once 10.095 goes to 10.100
    with caplog.at_level(logging.WARNING, logger="obik_vision.sources"):
        source = TUMSource(_tum_folder(tmp_path, "my_sequence", colour, depth))
    assert source.intrinsics == TUM_DEFAULT_CAMERA and "generic default camera" in caplog.text
    assert [p.name for p in source.colour_files] == ["10.000000.png", "10.033000.png", "10.100000.png"]
    assert [p.name for p in source.depth_files] == ["10.010000.png", "10.030000.png", "10.095000.png"]
    np.testing.assert_allclose(source.times, [0.0, 0.033, 0.100])
    assert [(g.before, g.missing) for g in source.dropped_frames] == [(2, 1)]


def test_associate_matches_the_benchmarks_greedy_rule():
    pairs = associate(np.array([0.000, 0.012, 0.05]), np.array([0.010, 0.011, 0.5]), 0.02)
    assert pairs == [(0, 0), (1, 1)]  # 0.012-0.011 is closest, then 0.000-0.010; 0.05 and 0.5 unmatched
    assert associate(np.array([0.0]), np.array([0.02]), 0.02) == []  # strictly within the tolerance


def test_tum_with_intrinsics_file(tmp_path):
    folder = _tum_folder(tmp_path, "seq", [1.0], [1.0])
    path = tmp_path / "cam.json"
    o3d.io.write_pinhole_camera_intrinsic(str(path), o3d.camera.PinholeCameraIntrinsic(640, 480, 500, 501, 320, 240))
    assert TUMSource(folder, intrinsics=path).intrinsics == CameraIntrinsics(640, 480, 500, 501, 320, 240)


def test_tum_list_naming_a_missing_file_is_refused(tmp_path):
    folder = _tum_folder(tmp_path, "seq", [1.0], [1.0])
    (folder / "rgb.txt").write_text("1.000000 rgb/1.000000.png\n1.033 rgb/missing.png\n")
    (folder / "depth.txt").write_text("1.000000 depth/1.000000.png\n1.034 depth/1.000000.png\n")
    with pytest.raises(InputError, match=r"seq: rgb.txt/depth.txt name files that do not exist: rgb/missing\.png"):
        TUMSource(folder)


def test_tum_without_pairs_or_folder_is_refused(tmp_path):
    folder = _tum_folder(tmp_path, "seq", [1.0], [2.0])
    with pytest.raises(InputError, match=r"seq: no colour and depth images within 0.02 s"):
        TUMSource(folder)
    with pytest.raises(InputError, match="no such folder"):
        TUMSource(tmp_path / "nowhere")
    (folder / "rgb.txt").write_text("1.0\n")
    with pytest.raises(InputError, match=r"rgb.txt: line 1: expected 'timestamp filename'"):
        TUMSource(folder)


# ---------------------------------------------------------------------------------------------
# Open3D recorder folders


def _o3d_folder(root: pathlib.Path, n: int = 2, extra: dict | None = None, name="camera_intrinsic.json"):
    """Open3D recorder layout from the TUM frame: color/NNNNNN.jpg, depth/NNNNNN.png (raw TUM units)."""
    folder = root / "o3d"
    (folder / "color").mkdir(parents=True)
    (folder / "depth").mkdir()
    bgr, raw = cv2.imread(str(_need(TUM_COLOUR))), cv2.imread(str(_need(TUM_DEPTH)), cv2.IMREAD_UNCHANGED)
    for k in range(n):
        cv2.imwrite(str(folder / "color" / f"{k:06d}.jpg"), bgr)
        cv2.imwrite(str(folder / "depth" / f"{k:06d}.png"), raw)
    pinhole = o3d.camera.PinholeCameraIntrinsic(640, 480, 525.0, 525.0, 319.5, 239.5)
    o3d.io.write_pinhole_camera_intrinsic(str(folder / name), pinhole)  # Open3D's own layout
    if extra:
        doc = json.loads((folder / name).read_text())
        (folder / name).write_text(json.dumps({**doc, **extra}))
    return folder, bgr, raw


def test_open3d_recorder_folder(tmp_path, caplog):
    folder, bgr, raw = _o3d_folder(tmp_path, n=3)
    with caplog.at_level(logging.INFO, logger="obik_vision.sources"):
        source = Open3DRecorderFolder(folder)
    assert "no timestamps" in caplog.text and not source.real_timestamps
    assert isinstance(source, FrameSource) and source.frame_count == 3
    assert source.intrinsics == CameraIntrinsics(640, 480, 525.0, 525.0, 319.5, 239.5)
    frames = list(source)
    np.testing.assert_allclose([f.time_s for f in frames], [0, 1 / 30, 2 / 30])
    np.testing.assert_allclose(
        frames[0].depth_m[raw > 0], raw[raw > 0] / 1000.0, rtol=TOL["float32_rel"]
    )  # default 1000/m
    assert np.isnan(frames[0].depth_m[raw == 0]).all()
    jpeg = cv2.imread(str(folder / "color" / "000000.jpg"))
    np.testing.assert_array_equal(frames[0].rgb, jpeg[..., ::-1])


def test_open3d_save_frames_layout_uses_its_depth_scale_and_fps(tmp_path):
    folder, _, raw = _o3d_folder(tmp_path, n=2, extra={"depth_scale": 5000.0, "fps": 15.0}, name="intrinsic.json")
    source = Open3DRecorderFolder(folder)
    assert source.depth_units_per_m == 5000.0
    np.testing.assert_allclose(source.times, [0, 1 / 15])
    np.testing.assert_allclose(source.read(1).depth_m[raw > 0], raw[raw > 0] / 5000.0, rtol=TOL["float32_rel"])


def test_open3d_recorder_folder_faults(tmp_path):
    folder, _, _ = _o3d_folder(tmp_path, n=2)
    (folder / "depth" / "000001.png").unlink()
    with pytest.raises(InputError, match="do not pair up: no partner for 000001"):
        Open3DRecorderFolder(folder)
    (folder / "camera_intrinsic.json").unlink()
    with pytest.raises(InputError, match="no camera_intrinsic.json or intrinsic.json"):
        Open3DRecorderFolder(folder)


def test_depth_of_another_size_is_resampled_only_when_aligned():
    raw = np.arange(12, dtype=np.uint16).reshape(3, 4)
    up = register_depth(raw, (6, 8), aligned=True, what="x")
    assert up.shape == (6, 8) and up.dtype == np.uint16
    np.testing.assert_array_equal(up[::2, ::2], raw)
    with pytest.raises(InputError, match="x: depth is 4x3 but colour is 8x6, and nothing registers"):
        register_depth(raw, (6, 8), aligned=False, what="x")


def test_gaps_longer_than_one_and_a_half_periods():
    gaps = find_gaps([0.0, 0.033, 0.088, 0.1, 0.2], 1 / 30)  # 55 ms is a gap (> 1.5 x 33 ms), 12 ms is not
    assert [(g.before, g.missing) for g in gaps] == [(2, 1), (4, 2)]
    assert find_gaps([0.0], 1 / 30) == ()


# ---------------------------------------------------------------------------------------------
# open_source


def _frames_folder(root: pathlib.Path) -> pathlib.Path:
    folder = root / "frames"
    K = CameraIntrinsics(8, 6, 10.0, 10.0, 3.5, 2.5)
    writer = FramesWriter(folder, K, 30.0, {"kind": "test"})
    writer.write(RGBDFrame(0, 0.0, np.zeros((6, 8, 3), np.uint8), np.ones((6, 8), np.float32), K))
    writer.finish()
    return folder


def test_open_source_detects_every_kind(tmp_path):
    bag = synthetic_bag(tmp_path / "rec.bag", _need(BAG), [0.0, 1 / 30])
    cases = {
        bag: RSBagSource,
        _tum_folder(tmp_path, "tum", [1.0], [1.0]): TUMSource,
        _o3d_folder(tmp_path)[0]: Open3DRecorderFolder,
        _frames_folder(tmp_path): FramesFolder,
    }
    for spec, cls in cases.items():
        source = open_source(str(spec))
        assert type(source) is cls, spec
        assert isinstance(source, FrameSource)
        assert type(open_source(str(spec), kind=detect_kind(str(spec)))) is cls
    assert detect_kind("realsense") == "realsense" and detect_kind("realsense:728612070259") == "realsense"
    renamed = tmp_path / "recording.dat"  # a bag by its contents, whatever its name
    renamed.write_bytes(bag.read_bytes())
    assert detect_kind(str(renamed)) == "bag"


def test_open_source_refuses_what_it_does_not_know(tmp_path):
    unknown = tmp_path / "photos"
    unknown.mkdir()
    (unknown / "a.png").write_bytes(b"")
    with pytest.raises(InputError) as info:
        open_source(str(unknown))
    message = str(info.value)
    assert str(unknown) in message
    for looked_for in ("a .bag file", "rgb.txt and depth.txt", "camera_intrinsic.json", "meta.json", "realsense"):
        assert looked_for in message
    with pytest.raises(InputError, match="no such file or folder"):
        open_source(str(tmp_path / "missing"))
    with pytest.raises(InputError, match="unknown source kind 'kinect'"):
        open_source(str(unknown), kind="kinect")
    with pytest.raises(InputError, match="rgb.txt: not found"):
        open_source(str(unknown), kind="tum")
