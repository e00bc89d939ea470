"""Writing a simulated source to disk: frames, commands and ground truth, all or nothing."""

from __future__ import annotations

import pathlib
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np

from obik_vision.io.common import staged_dir
from obik_vision.io.frames import DEFAULT_DEPTH_SCALE, FramesWriter, write_commands
from obik_vision.io.groundtruth import write_groundtruth
from obik_vision.sim.groundtruth import GroundTruth
from obik_vision.sim.simulator import SimSample, SimulatedSource


@dataclass(frozen=True)
class RecordingResult:
    """What a recording run produced.

    Attributes
    ----------
    groundtruth : GroundTruth
    commands : (T, A) float64, the input held on each actuator from frame k to k + 1
    depth_beyond_range : int, depth readings too far for 16 bits, stored as 0 (no reading)
    """

    groundtruth: GroundTruth
    commands: np.ndarray
    depth_beyond_range: int


def record_simulation(
    source: SimulatedSource,
    out: pathlib.Path | str,
    info: dict[str, Any],
    overwrite: bool = False,
    depth_scale: float = DEFAULT_DEPTH_SCALE,
    on_sample: Callable[[SimSample], None] | None = None,
    wrap: Callable[[Iterator[SimSample]], Iterable[SimSample]] = lambda it: it,
) -> RecordingResult:
    """Run ``source`` and write its recording to ``out`` (which appears only when complete).

    Parameters
    ----------
    source : SimulatedSource
    out : path of the ``frames/`` folder
    info : the ``source`` entry of ``meta.json``
    overwrite : replace an existing recording
    depth_scale : depth PNG units per metre
    on_sample : called with every sample (viewer logging)
    wrap : wraps the sample iterator (a progress bar)
    """
    sim = source.sim
    scene = sim.scene
    truths, commands = [], []
    with staged_dir(out, overwrite) as stage:
        writer = FramesWriter(stage, sim.intrinsics, sim.fps, info, depth_scale)
        for s in wrap(source.samples()):
            writer.write(s.frame, s.body_ids)
            truths.append(s.truth)
            commands.append(s.command)
            if on_sample is not None:
                on_sample(s)
        gt = GroundTruth.from_samples(truths, writer.times, scene, sim.T_world_from_cam())
        inputs = np.array(commands, float).reshape(len(commands), sim.model.nu)
        write_commands(stage, scene.actuator_names, gt.times, inputs)
        write_groundtruth(stage / "groundtruth.npz", gt)
        writer.finish()  # meta.json last
    return RecordingResult(gt, inputs, writer.depth_beyond_range)
