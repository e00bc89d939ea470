"""The pinhole model: projection, back-projection, conventions, checks."""

import numpy as np
import pytest

from obik_vision.camera import CameraIntrinsics, RGBDFrame
from obik_vision.errors import InputError, ShapeError

from .helpers import TOL

INTR = CameraIntrinsics(640, 480, 600.0, 610.0, 319.5, 239.5)


def test_project_backproject_round_trip():
    rng = np.random.default_rng(0)
    pts = rng.uniform([-0.5, -0.4, 0.5], [0.5, 0.4, 3.0], (100, 3))
    uv = INTR.project(pts)
    assert uv.shape == (100, 2)
    back = INTR.backproject(uv, pts[:, 2])
    np.testing.assert_allclose(back, pts, atol=TOL["rounding"])


def test_principal_point_is_the_optical_axis():
    np.testing.assert_allclose(INTR.project([0.0, 0.0, 2.0]), [319.5, 239.5])
    # x right, y down: a point right of and below the axis lands right of and below the centre
    u, v = INTR.project([0.1, 0.1, 1.0])
    assert u > 319.5 and v > 239.5


def test_points_behind_the_camera_and_missing_depth_are_nan():
    uv = INTR.project([[0.0, 0.0, -1.0], [0.0, 0.0, 0.0], [np.nan, 0, 1]])
    assert np.isnan(uv).all()
    p = INTR.backproject([[10.0, 20.0], [30.0, 40.0]], [0.0, np.nan])
    assert np.isnan(p).all()


def test_backproject_image_shape():
    depth = np.full((480, 640), 2.0, np.float32)
    pts = INTR.backproject_image(depth)
    assert pts.shape == (480, 640, 3)
    np.testing.assert_allclose(pts[240, 320], [(320 - 319.5) / 600 * 2, (240 - 239.5) / 610 * 2, 2.0])
    with pytest.raises(ShapeError, match=r"expected shape \(480, 640\)"):
        INTR.backproject_image(np.ones((10, 10)))


def test_scaled_keeps_the_pixel_centre_convention():
    half = INTR.scaled(320, 240)
    p = np.array([0.2, -0.1, 1.5])
    np.testing.assert_allclose((half.project(p) + 0.5) * 2 - 0.5, INTR.project(p), atol=TOL["iterative"])


def test_from_K_and_bad_intrinsics():
    assert CameraIntrinsics.from_K(INTR.K, 640, 480) == INTR
    with pytest.raises(InputError, match="focal lengths must be positive"):
        CameraIntrinsics(640, 480, -1.0, 600.0, 320, 240)
    with pytest.raises(InputError, match=r"expected \[\[fx,0,cx\]"):
        CameraIntrinsics.from_K([[600, 1, 320], [0, 600, 240], [0, 0, 1]], 640, 480)


def test_frame_checks_shapes_and_types():
    rgb = np.zeros((480, 640, 3), np.uint8)
    depth = np.zeros((480, 640), np.float32)
    RGBDFrame(0, 0.0, rgb, depth, INTR)
    with pytest.raises(ShapeError, match="depth_m"):
        RGBDFrame(0, 0.0, rgb, np.zeros((240, 320), np.float32), INTR)
    with pytest.raises(InputError, match="float32"):
        RGBDFrame(0, 0.0, rgb, depth.astype(np.float64), INTR)
