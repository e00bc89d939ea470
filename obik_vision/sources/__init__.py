"""Frame sources for real cameras and public recordings, all behind :class:`~obik_vision.camera.FrameSource`.

- :class:`RSBagSource`: a RealSense ``.bag`` recording (read directly, depth aligned as librealsense does).
- :class:`RealSenseSource`: a live RealSense camera (through Open3D).
- :class:`TUMSource`: a TUM RGB-D benchmark sequence.
- :class:`Open3DRecorderFolder`: a folder written by Open3D's RealSense recorder.
- :func:`open_source`: any of these, or an obik ``frames/`` folder, detected from what is there.

Every source yields :class:`~obik_vision.camera.RGBDFrame` with depth in metres registered to the
colour image (NaN where there is no reading), RGB colour, and times in seconds from the first
frame; ``dropped_frames`` lists the gaps longer than 1.5 frame periods.
"""

from obik_vision.sources.common import FrameGap
from obik_vision.sources.o3d_recorder import Open3DRecorderFolder
from obik_vision.sources.open import SOURCE_KINDS, detect_kind, open_source
from obik_vision.sources.realsense import RealSenseSource, RSBagSource, connected_devices
from obik_vision.sources.tum import TUMSource

__all__ = [
    "SOURCE_KINDS",
    "FrameGap",
    "Open3DRecorderFolder",
    "RSBagSource",
    "RealSenseSource",
    "TUMSource",
    "connected_devices",
    "detect_kind",
    "open_source",
]
