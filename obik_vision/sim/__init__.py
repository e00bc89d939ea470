"""The MuJoCo stand-in for a camera and a mechanism: scenes, excitation, the simulated camera."""

import os

# Headless rendering by default. MuJoCo picks its GL back end when it is first imported, so this
# must run before any module of this package imports mujoco; set MUJOCO_GL to override.
os.environ.setdefault("MUJOCO_GL", "egl")
