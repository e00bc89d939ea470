"""The MuJoCo stand-in for a camera and a mechanism: scenes, excitation, the simulated camera."""
