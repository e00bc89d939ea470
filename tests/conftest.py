"""Fixtures: a tiny simulated recording, made once per test session."""

from __future__ import annotations

import numpy as np
import pytest

from obik_vision.io.recorder import record_simulation
from obik_vision.sim.excitation import make_policy
from obik_vision.sim.scene import load_scene
from obik_vision.sim.simulator import SimulatedSource, Simulator

from .helpers import SMALL


def record_small(folder, scene_name="paper-2r", n_frames=24, seed=0, segmentation=False):
    """Record ``n_frames`` of a scene at 160x120 into ``folder``; returns its RecordingResult."""
    scene = load_scene(scene_name)
    sim = Simulator(scene, **SMALL)
    policy = make_policy(scene.default_excitation, sim, n_frames, np.random.default_rng(seed))
    source = SimulatedSource(sim, policy, n_frames, segmentation=segmentation)
    try:
        return record_simulation(source, folder, {"kind": "mujoco", "scene": scene_name})
    finally:
        sim.close()


@pytest.fixture(scope="session")
def small_recording(tmp_path_factory):
    """(folder, RecordingResult) of 24 frames of paper-2r at 160x120, with segmentation."""
    folder = tmp_path_factory.mktemp("rec") / "frames"
    return folder, record_small(folder, segmentation=True)
