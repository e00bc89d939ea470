"""Keypoint tracking in RGB-D images: detection, KLT, re-identification, depth back-projection."""
