"""obik-vision: a camera-only joint observer for articulated mechanisms (OBIK)."""

import os

# Headless rendering by default. MuJoCo picks its GL back end when it is first imported, so this
# runs before any module of the package can import mujoco; set MUJOCO_GL to override.
os.environ.setdefault("MUJOCO_GL", "egl")

__version__ = "0.1.0"
