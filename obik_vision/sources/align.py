"""Depth registered to the colour camera, as librealsense's ``rs2::align`` (to colour) does it.

A RealSense recording stores each stream as the camera took it: depth from the stereo module's
viewpoint, colour from the RGB camera's, with each stream's intrinsics and the transform between
them. Every depth pixel is lifted to 3D, moved into the colour camera and projected; it covers
the colour pixels between the projections of its top-left and bottom-right corners (one pixel
when the depth image is the finer of the two), and where several depth pixels land on one colour
pixel the nearest wins. This follows librealsense's own arithmetic (float32, its distortion
handling), in either of its two roundings of a projected corner, which move a box edge by one
pixel where they differ (a third of the pixels of the real D435 frame):

- ``rounding="even"`` (the default): its SSE path, ``(p + 0.5)`` rounded to nearest, ties to
  even, as the librealsense inside Open3D (0.20) aligns, live (:class:`RealSenseSource`) and in
  its bag reader;
- ``rounding="truncate"``: its generic path, ``static_cast<int>(p + 0.5f)``, as the pyrealsense2
  2.59 wheels align.

The test suite checks each, on the real D435 recording, against the library that uses it: every
pixel the same, bit for bit (Open3D's ``RSBagReader`` and pyrealsense2's ``rs2::align`` given the
same depth frame; tests/test_sources.py).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
from numba import njit

# librealsense's distortion model names, as its recorder writes them into camera_info.
_INVERSE_BROWN_CONRADY = "Inverse Brown Conrady"
_MODIFIED_BROWN_CONRADY = "Modified Brown Conrady"
MAX_BOX_PX = 32  # widest box of colour pixels one depth pixel fills (a 6x coarser depth image: 10)
Rounding = Literal["even", "truncate"]


@dataclass(frozen=True)
class StreamCamera:
    """A stream's intrinsics as librealsense keeps them.

    Attributes
    ----------
    width, height : int
    K : (3, 3) float64
        The camera matrix (fx, fy, ppx, ppy; pixel centres at integers).
    model : str
        librealsense's distortion model name (``Brown Conrady``, ``Inverse Brown Conrady``, ...).
    coeffs : (5,) float64
        k1, k2, p1, p2, k3.
    """

    width: int
    height: int
    K: np.ndarray
    model: str
    coeffs: np.ndarray

    def fov_deg(self) -> tuple[float, float]:
        """Horizontal and vertical field of view, degrees (librealsense's ``rs2_fov``)."""
        fx, fy, cx, cy = self.K[0, 0], self.K[1, 1], self.K[0, 2], self.K[1, 2]
        h = np.arctan2(cx + 0.5, fx) + np.arctan2(self.width - (cx + 0.5), fx)
        v = np.arctan2(cy + 0.5, fy) + np.arctan2(self.height - (cy + 0.5), fy)
        return float(np.degrees(h)), float(np.degrees(v))


def _modified_brown_conrady(x: np.ndarray, y: np.ndarray, c: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Distort normalised coordinates as ``rs2_project_point_to_pixel`` does for the modified
    Brown-Conrady model (tangential terms on the radially distorted point). librealsense's SSE
    align path has p2 where p1 belongs in the y term; this is the documented model."""
    r2 = x * x + y * y
    f = 1 + c[0] * r2 + c[1] * r2 * r2 + c[4] * r2 * r2 * r2
    xf, yf = x * f, y * f
    return xf + 2 * c[2] * xf * yf + c[3] * (r2 + 2 * xf * xf), yf + 2 * c[3] * xf * yf + c[2] * (r2 + 2 * yf * yf)


def _corner_rays(depth: StreamCamera, offset: float) -> tuple[np.ndarray, np.ndarray]:
    """Normalised (x, y) of every depth pixel's corner at ``offset`` (-0.5 top-left, +0.5 bottom-right)."""
    f32 = np.float32
    u = np.arange(depth.width, dtype=f32) + f32(offset)
    v = np.arange(depth.height, dtype=f32) + f32(offset)
    x = (u - f32(depth.K[0, 2])) / f32(depth.K[0, 0])
    y = (v - f32(depth.K[1, 2])) / f32(depth.K[1, 1])
    x, y = np.broadcast_to(x, (depth.height, depth.width)), np.broadcast_to(y[:, None], (depth.height, depth.width))
    if depth.model == _INVERSE_BROWN_CONRADY:  # the only depth model librealsense undoes here
        # inverse Brown-Conrady: the polynomial maps distorted to undistorted coordinates
        c = depth.coeffs.astype(f32)
        r2 = x * x + y * y
        f = 1 + c[0] * r2 + c[1] * r2 * r2 + c[4] * r2 * r2 * r2
        x, y = x * f + 2 * c[2] * x * y + c[3] * (r2 + 2 * x * x), y * f + 2 * c[3] * x * y + c[2] * (r2 + 2 * y * y)
    return np.ascontiguousarray(x).ravel(), np.ascontiguousarray(y).ravel()


def _colour_pixels(
    x: np.ndarray, y: np.ndarray, z: np.ndarray, colour: StreamCamera, depth_to_colour: np.ndarray, rounding: Rounding
) -> tuple[np.ndarray, np.ndarray]:
    """Integer colour pixel of each (x z, y z, z) point, rounded as librealsense's path of that
    ``rounding`` does."""
    f32 = np.float32
    R, t = depth_to_colour[:3, :3].astype(f32), depth_to_colour[:3, 3].astype(f32)
    px, py = z * x, z * y
    qx = R[0, 0] * px + (R[0, 1] * py + (R[0, 2] * z + t[0]))
    qy = R[1, 0] * px + (R[1, 1] * py + (R[1, 2] * z + t[1]))
    qz = R[2, 0] * px + (R[2, 1] * py + (R[2, 2] * z + t[2]))
    with np.errstate(divide="ignore", invalid="ignore"):
        qx, qy = qx / qz, qy / qz
    if colour.model == _MODIFIED_BROWN_CONRADY:  # the only colour model librealsense applies
        qx, qy = _modified_brown_conrady(qx, qy, colour.coeffs.astype(f32))
    u = qx * f32(colour.K[0, 0]) + f32(colour.K[0, 2])
    v = qy * f32(colour.K[1, 1]) + f32(colour.K[1, 2])
    # (p + 0.5) rounded to nearest, ties to even (_mm_cvtps_epi32), or truncated toward zero
    # (static_cast<int>); then clipped to one pixel beyond the image (a margin the caller drops),
    # which keeps every box's part inside the image; a point behind the camera or at infinity
    # goes to the margin.
    to_int = np.rint if rounding == "even" else np.trunc
    u, v = to_int(u + f32(0.5)), to_int(v + f32(0.5))
    bad = ~(np.isfinite(u) & np.isfinite(v))
    u[bad], v[bad] = -1, -1
    np.clip(u, -1, colour.width, out=u)
    np.clip(v, -1, colour.height, out=v)
    return u.astype(np.int32), v.astype(np.int32)


class DepthToColour:
    """Aligns depth images of one stream to one colour stream; the per-pixel rays are computed once.

    Parameters
    ----------
    depth, colour : StreamCamera
    depth_to_colour : (4, 4) float
        Rigid transform taking points in the depth camera's frame into the colour camera's.
    units_per_m : float
        Raw depth units per metre.
    rounding : {"even", "truncate"}
        How a projected corner becomes a pixel: as librealsense's SSE path (Open3D's build) or
        its generic path (pyrealsense2's wheels) does (see the module's description).
    """

    def __init__(
        self,
        depth: StreamCamera,
        colour: StreamCamera,
        depth_to_colour: np.ndarray,
        units_per_m: float,
        rounding: Rounding = "even",
    ):
        if rounding not in ("even", "truncate"):
            raise ValueError(f"rounding {rounding!r}: choose 'even' or 'truncate'")
        self.rounding: Rounding = rounding
        self.depth, self.colour = depth, colour
        self.depth_to_colour = np.asarray(depth_to_colour, dtype=np.float64)
        self.scale = np.float32(1.0 / units_per_m)
        self._top_left = _corner_rays(depth, -0.5)
        # A depth pixel covers a box of colour pixels when depth is the coarser image
        # (fewer pixels per degree), else only the pixel its top-left corner falls in.
        depth_ppa = np.array([depth.width, depth.height]) / np.array(depth.fov_deg())
        colour_ppa = np.array([colour.width, colour.height]) / np.array(colour.fov_deg())
        special = (depth.width, depth.height, colour.width, colour.height) in (
            (640, 240, 320, 180),
            (640, 480, 640, 360),
        )
        self.boxes = bool((depth_ppa < colour_ppa).any() or special)
        self._bottom_right = _corner_rays(depth, 0.5) if self.boxes else None

    def __call__(self, raw: np.ndarray) -> np.ndarray:
        """(depth.height, depth.width) uint16 raw depth -> (colour.height, colour.width) uint16, 0 = none."""
        if raw.shape != (self.depth.height, self.depth.width):
            raise ValueError(f"depth image {raw.shape}, expected {(self.depth.height, self.depth.width)}")
        # every pixel projected, those without a reading (0) skipped when filling: cheaper than
        # gathering the others first (a D435 frame has a reading almost everywhere)
        values = raw.ravel()
        z = values.astype(np.float32) * self.scale
        u0, v0 = _colour_pixels(*self._top_left, z, self.colour, self.depth_to_colour, self.rounding)
        if self._bottom_right is not None:
            u1, v1 = _colour_pixels(*self._bottom_right, z, self.colour, self.depth_to_colour, self.rounding)
        else:
            u1, v1 = u0, v0
        return _fill_boxes(u0, v0, u1, v1, values, self.colour.width, self.colour.height)


@njit(cache=True)
def _fill_boxes(
    u0: np.ndarray, v0: np.ndarray, u1: np.ndarray, v1: np.ndarray, values: np.ndarray, W: int, H: int
) -> np.ndarray:
    """(H, W) uint16: each depth value but 0 written over its box of colour pixels (corners
    ``u0, v0`` to ``u1, v1``, clipped to one pixel beyond the image), the nearest where boxes
    overlap, 0 where none lands. One compiled pass (cached beside the module): numpy's ``minimum.at`` over each box
    offset took most of a frame's time."""
    none = np.uint16(0xFFFF)  # above any depth: a pixel no box reached (0 is "no reading" in raw)
    out = np.full((H + 2, W + 2), none, np.uint16)  # the image with a one-pixel margin
    for i in range(values.shape[0]):
        # a box whose corners cross covers nothing; one wider than MAX_BOX_PX comes from a point
        # near the colour camera's plane, whose projection means nothing (librealsense smears it)
        if u1[i] < u0[i] or v1[i] < v0[i] or u1[i] - u0[i] > MAX_BOX_PX or v1[i] - v0[i] > MAX_BOX_PX:
            continue
        d = values[i]
        if d == 0:
            continue  # no reading
        for v in range(v0[i] + 1, v1[i] + 2):
            for u in range(u0[i] + 1, u1[i] + 2):
                if d < out[v, u]:
                    out[v, u] = d  # the nearest depth wins
    inner = out[1:-1, 1:-1].copy()
    for v in range(H):
        for u in range(W):
            if inner[v, u] == none:
                inner[v, u] = 0
    return inner
