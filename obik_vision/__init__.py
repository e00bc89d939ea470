"""obik-vision: a camera-only joint observer for articulated mechanisms (OBIK)."""

__version__ = "0.1.0"
