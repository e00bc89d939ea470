"""The run-time observer: a new frame's keypoints to a joint vector, with the identified model."""
