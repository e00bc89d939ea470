"""Shared test helpers: tolerances from one table, tiny scenes built the same way everywhere."""

from __future__ import annotations

import pathlib
import subprocess
import sys
import textwrap

import numpy as np

from obik_vision.io.model import parse_model

# Tolerances, from the issues' acceptance criteria or from the physics of the quantity.
TOL = {
    "projection_px": 0.5,  # a projected 3D point vs. where MuJoCo renders it
    "plane_depth_m": 1e-3,  # back-projected depth of a rendered plane vs. the plane
    "depth_png_m": 0.5 / 5000.0 + 1e-7,  # 16-bit depth at 5000 units/m: half a step
    "noise_sigma_rel": 0.05,  # sample sigma of added noise vs. asked, with ~10^4 samples
    "rounding": 1e-12,  # one float64 quantity computed in another order (metres, radians)
    "iterative": 1e-9,  # a converged fit or a chain of products against its reference
    "float32_rel": 1e-6,  # a value stored as float32 against the float64 it came from
    "timestamp_s": 1e-6,  # time stamps read back from a file (microseconds)
    "settled_deg": 1.0,  # a servo run has settled: within 1 degree of its goal (the paper's Fig. 7)
    "image_joint_deg": 0.5,  # a joint value read from images (a goal image, a followed frame) vs. the truth
}

SMALL = {"width": 160, "height": 120}

# A tiny MJCF of a user's own: no obik camera, no keypoint sites, one box on a hinge.
USER_MJCF = textwrap.dedent(
    """
    <mujoco model="user-arm">
      <option gravity="0 0 0"/>
      <worldbody>
        <light pos="0 0 3"/>
        <geom type="plane" size="1 1 0.01" rgba="0.6 0.6 0.5 1"/>
        <body name="arm" pos="0 0 0.1">
          <joint name="hinge" type="hinge" axis="0 0 1" damping="0.2"/>
          <geom type="box" size="0.2 0.03 0.03" pos="0.15 0 0" rgba="0.8 0.2 0.2 1"/>
        </body>
      </worldbody>
      <actuator><motor joint="hinge" ctrllimited="true" ctrlrange="-5 5"/></actuator>
    </mujoco>
    """
)


def write(path: pathlib.Path, text: str) -> pathlib.Path:
    path.write_text(text)
    return path


# every console script and the module that implements it
CLI_MODULES = {
    "obik-record": "obik_vision.cli.record",
    "obik-gt-tracks": "obik_vision.cli.gt_tracks",
    "obik-identify": "obik_vision.cli.identify",
    "obik-track": "obik_vision.cli.track",
    "obik-calibrate-noise": "obik_vision.cli.calibrate_noise",
    "obik-servo": "obik_vision.cli.servo",
    "obik-observe": "obik_vision.cli.observe",
    "obik-run": "obik_vision.cli.run",
}


def run_cli(*args: str, cwd: pathlib.Path | None = None) -> subprocess.CompletedProcess:
    """Run a console script of the package as a user would (in a subprocess)."""
    module = CLI_MODULES[args[0]]
    return subprocess.run(
        [sys.executable, "-m", module, *args[1:]], capture_output=True, text=True, cwd=cwd, timeout=600
    )


def one_error_line(proc: subprocess.CompletedProcess, prog: str) -> str:
    """The stderr of a failed command: exactly one line, ``PROG: error: ...``; returns it."""
    assert proc.returncode == 1, (proc.returncode, proc.stderr)
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1, proc.stderr
    assert lines[0].startswith(f"{prog}: error: "), lines[0]
    return lines[0]


def chain_world(rng_seed=0, sigma_m=0.0005, missing=0.1, n_frames=60, points=10, types=("revolute", "revolute")):
    """A seeded synthetic chain (base + one body per joint) with known answers."""
    import numpy as np

    from obik_vision.sim.synthetic import SyntheticJoint, synthetic_world

    joints, x = [], 0.0
    for k, t in enumerate(types):
        axis = np.array([0.0, 1.0, 0.0]) if t == "revolute" else np.array([1.0, 0.0, 0.0])
        joints.append(SyntheticJoint(k, t, axis, np.array([x, 0.0, 1.5])))
        x += 0.3
    return synthetic_world(
        tuple(joints), points, n_frames, np.random.default_rng(rng_seed), sigma_m=sigma_m, missing=missing
    )


def mechanism_doc(
    n_keypoints: int,
    bodies: list[dict],
    joints: list[dict],
    sigma_m: float,
    static_bodies: tuple[int, ...] = (),
    camera: dict | None = None,
) -> dict:
    """A model.json document of a hand-built mechanism (the fields identification also writes
    given plain defaults), for :func:`obik_vision.io.model.parse_model`."""
    cam = camera or {"width": 640, "height": 480, "K": [[600.0, 0.0, 319.5], [0.0, 600.0, 239.5], [0.0, 0.0, 1.0]]}
    return {
        "schema": "obik.model/1",
        "n_keypoints": n_keypoints,
        "bodies": [{"static": b in static_bodies, **body} for b, body in enumerate(bodies)],
        "joints": joints,
        "noise": {"sigma_m": sigma_m, "source": "given"},
        "camera": cam,
        "reference_frame": 0,
        "structure": {"kind": "chain", "static_bodies": list(static_bodies)},
    }


def one_frame_model(sim, q_ref):
    """:func:`one_frame_doc`'s mechanism."""
    return parse_model(one_frame_doc(sim, q_ref))


def one_frame_doc(sim, q_ref):
    """A model.json document of paper-2r from one rendered frame at ``q_ref``: the tracker's corners as
    keypoints (bodies from the segmentation, one descriptor each) and the simulator's joints."""
    from obik_vision.camera import RGBDFrame
    from obik_vision.tracking.tracker import KeypointTracker, TrackerSettings

    sim.reset(q_ref)
    rgb, depth, seg = sim.render(segmentation=True)
    truth = sim.truth(depth)
    tracker = KeypointTracker(sim.intrinsics, TrackerSettings(max_tracks=1500, min_distance_px=4))
    tf = tracker.step(RGBDFrame(0, 0.0, rgb, depth, sim.intrinsics))
    u, v = np.rint(tf.pixels).astype(int).T
    names = sim.scene.body_names
    groups = [(0, names.index("base")), (names.index("link1"),), (names.index("link2"),)]
    bodies = []
    for g in groups:
        idx = np.flatnonzero(np.isin(seg[v, u], g))
        bodies.append(
            {
                "keypoints": idx.tolist(),
                "reference_positions_m": tf.points_cam[idx].tolist(),
                "descriptors": [bytes(tracker.descriptors[int(tf.ids[i])]).hex() for i in idx],
            }
        )
    joints = [
        {
            "name": f"j{j}",
            "parent": parent,
            "child": child,
            "type": "revolute",
            "axis": truth.joint_axes_cam[j].tolist(),
            "pivot_m": truth.joint_anchors_cam[j].tolist(),
        }
        for j, (parent, child) in enumerate(((0, 2), (2, 3)))
    ]
    intr = sim.intrinsics
    cam = {"width": intr.width, "height": intr.height, "K": intr.K.tolist()}
    return mechanism_doc(len(tf.ids), bodies, joints, 1e-4, static_bodies=(0,), camera=cam)
