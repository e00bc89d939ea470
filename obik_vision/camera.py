"""Pinhole camera model in OpenCV's convention, and the frame type every source yields.

Camera frame: x right, y down, z forward (OpenCV). Pixel centres sit at integer coordinates:
pixel (u, v) = (column, row) covers [u - 0.5, u + 0.5] x [v - 0.5, v + 0.5].
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np
import numpy.typing as npt

from obik_vision.checks import check_array
from obik_vision.errors import InputError


@dataclass(frozen=True)
class CameraIntrinsics:
    """Pinhole intrinsics of an undistorted image.

    Attributes
    ----------
    width, height : int
        Image size in pixels.
    fx, fy : float
        Focal lengths in pixels.
    cx, cy : float
        Principal point in pixels, with pixel centres at integer coordinates (OpenCV).
    """

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float

    def __post_init__(self) -> None:
        if self.width <= 0 or self.height <= 0:
            raise InputError(f"camera intrinsics: image size {self.width}x{self.height} is not positive")
        if not (np.isfinite([self.fx, self.fy, self.cx, self.cy]).all() and self.fx > 0 and self.fy > 0):
            raise InputError(
                f"camera intrinsics: focal lengths must be positive and finite, got fx={self.fx}, fy={self.fy}"
            )

    @property
    def K(self) -> np.ndarray:  # noqa: N802 - the standard name of the matrix
        """(3, 3) float64 camera matrix, pixels."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def image_size(self) -> tuple[int, int]:
        """(height, width) in pixels, numpy's order."""
        return (self.height, self.width)

    @classmethod
    def from_K(cls, K: npt.ArrayLike, width: int, height: int) -> CameraIntrinsics:  # noqa: N803
        """Build from a (3, 3) camera matrix; skew must be zero."""
        K = check_array("camera matrix K", K, (3, 3), float)
        if abs(K[0, 1]) > 1e-9 or not np.allclose(K[2], [0, 0, 1]):
            raise InputError(f"camera matrix K: expected [[fx,0,cx],[0,fy,cy],[0,0,1]], got {K.tolist()}")
        return cls(int(width), int(height), float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2]))

    def scaled(self, width: int, height: int) -> CameraIntrinsics:
        """The same camera at another resolution (pixel-centre convention kept)."""
        sx, sy = width / self.width, height / self.height
        return CameraIntrinsics(
            width, height, self.fx * sx, self.fy * sy, (self.cx + 0.5) * sx - 0.5, (self.cy + 0.5) * sy - 0.5
        )

    def project(self, points_cam: npt.ArrayLike) -> np.ndarray:
        """Project camera-frame points to pixels.

        Parameters
        ----------
        points_cam : (..., 3) float, metres, camera frame

        Returns
        -------
        (..., 2) float64 pixels (u, v); NaN for points at or behind the camera (z <= 0) or NaN.
        """
        p = np.asarray(points_cam, dtype=np.float64)
        if p.shape[-1:] != (3,):
            raise InputError(f"project: expected (..., 3) points, got shape {p.shape}")
        z = p[..., 2]
        with np.errstate(invalid="ignore", divide="ignore"):
            u = self.fx * p[..., 0] / z + self.cx
            v = self.fy * p[..., 1] / z + self.cy
        uv = np.stack([u, v], axis=-1)
        uv[~((z > 0) & np.isfinite(p).all(axis=-1))] = np.nan
        return uv

    def backproject(self, pixels: npt.ArrayLike, depth_m: npt.ArrayLike) -> np.ndarray:
        """Lift pixels with their depth to camera-frame points.

        Parameters
        ----------
        pixels : (..., 2) float, pixels (u, v)
        depth_m : (...) float, metres along the optical axis (z); NaN or 0 for no reading

        Returns
        -------
        (..., 3) float64 points in the camera frame, metres; NaN where there is no reading.
        """
        uv = np.asarray(pixels, dtype=np.float64)
        z = np.asarray(depth_m, dtype=np.float64)
        if uv.shape[-1:] != (2,) or uv.shape[:-1] != z.shape:
            raise InputError(f"backproject: pixels {uv.shape} and depth {z.shape} do not match")
        z = np.where(z > 0, z, np.nan)
        x = (uv[..., 0] - self.cx) / self.fx * z
        y = (uv[..., 1] - self.cy) / self.fy * z
        return np.stack([x, y, z], axis=-1)

    def backproject_image(self, depth_m: npt.ArrayLike) -> np.ndarray:
        """(H, W, 3) float64 camera-frame points of every pixel of a depth image, NaN where no reading."""
        depth = check_array("depth image", depth_m, (self.height, self.width))
        v, u = np.mgrid[0 : self.height, 0 : self.width]
        return self.backproject(np.stack([u, v], axis=-1), depth)


@dataclass(frozen=True)
class RGBDFrame:
    """One colour + depth frame from any camera, registered to the colour image.

    Attributes
    ----------
    index : int
        Frame number in its recording, from 0.
    time_s : float
        Capture time, seconds from the start of the recording.
    rgb : (H, W, 3) uint8
        Colour image, RGB order.
    depth_m : (H, W) float32
        Depth along the optical axis, metres; NaN where there is no reading.
    intrinsics : CameraIntrinsics
        Of the colour image (depth is registered to it).
    """

    index: int
    time_s: float
    rgb: np.ndarray
    depth_m: np.ndarray
    intrinsics: CameraIntrinsics

    def __post_init__(self) -> None:
        h, w = self.intrinsics.image_size
        check_array(f"frame {self.index}: rgb", self.rgb, (h, w, 3))
        check_array(f"frame {self.index}: depth_m", self.depth_m, (h, w))
        if self.rgb.dtype != np.uint8:
            raise InputError(f"frame {self.index}: rgb must be uint8, got {self.rgb.dtype}")
        if self.depth_m.dtype != np.float32:
            raise InputError(f"frame {self.index}: depth_m must be float32, got {self.depth_m.dtype}")


@runtime_checkable
class FrameSource(Protocol):
    """The one seam for cameras: anything that yields :class:`RGBDFrame` in time order.

    Implementations: the MuJoCo simulated camera, a recorded ``frames/`` folder, real drivers.
    Nothing downstream of a source knows which one it has.
    """

    @property
    def intrinsics(self) -> CameraIntrinsics:
        """Intrinsics of the colour image, fixed for the whole stream."""
        ...

    def __iter__(self) -> Iterator[RGBDFrame]:
        """Frames in capture order."""
        ...


class IndexedSource:
    """Base of the sources that read frame ``k`` of a stored recording on demand.

    Subclasses set ``folder``, ``frame_count`` and ``_intrinsics`` and implement ``_read(k)``;
    this gives the ``intrinsics`` property, ``len()``, a range-checked ``read(k)`` and iteration.
    """

    folder: object
    frame_count: int
    _intrinsics: CameraIntrinsics

    @property
    def intrinsics(self) -> CameraIntrinsics:
        """The colour camera's intrinsics (depth is registered to it)."""
        return self._intrinsics

    def __len__(self) -> int:
        return self.frame_count

    def read(self, k: int) -> RGBDFrame:
        """Frame ``k`` (0-based)."""
        if not 0 <= k < self.frame_count:
            raise InputError(f"{self.folder}: frame {k} out of range (0..{self.frame_count - 1})")
        return self._read(k)

    def _read(self, k: int) -> RGBDFrame:
        raise NotImplementedError

    def __iter__(self) -> Iterator[RGBDFrame]:
        for k in range(self.frame_count):
            yield self.read(k)
