"""Identification (paper sections 4.1-4.3): from 3D keypoint tracks to a mechanism model."""
