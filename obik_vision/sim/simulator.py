"""The simulated mechanism and camera: MuJoCo renders colour, depth and body ids.

MuJoCo cameras look down their -z with y up; obik-vision's camera frame is OpenCV's (x right,
y down, z forward). The conversion happens once, in :meth:`Simulator.T_world_from_cam`.

MuJoCo's render is an ideal image; :class:`CameraEffects` adds what a real colour camera does
to it (sensor noise, motion blur over the exposure, auto-exposure steps). A model asks for them
in ``<custom><text name="obik_camera_effects" data="noise_std=2 exposure_s=0.008 ..."/>``; the
depth camera's own model is :class:`~obik_vision.sim.depth_noise.DepthNoiseModel`.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass, fields

import mujoco
import numpy as np

from obik_vision.camera import CameraIntrinsics, RGBDFrame
from obik_vision.errors import InputError, SceneError
from obik_vision.sim.scene import Scene

# OpenCV camera axes expressed in MuJoCo camera axes: flip y and z.
R_MJCAM_FROM_CVCAM = np.diag([1.0, -1.0, -1.0])


def intrinsics_from_fovy(fovy_deg: float, width: int, height: int) -> CameraIntrinsics:
    """Intrinsics of a MuJoCo camera: square pixels, vertical field of view ``fovy_deg``.

    OpenGL's window coordinates put pixel centres at half-integers; in OpenCV's convention
    (integer centres) the principal point of a centred projection is ((W-1)/2, (H-1)/2).
    """
    f = float(0.5 * height / np.tan(np.radians(fovy_deg) / 2.0))
    return CameraIntrinsics(width, height, f, f, (width - 1) / 2.0, (height - 1) / 2.0)


@dataclass(frozen=True)
class TruthSample:
    """Simulator ground truth at one frame (read by evaluation code only, never by a stage).

    Attributes
    ----------
    joint_values : (J,) float64
        qpos of every joint, radians or metres.
    T_cam_from_body : (B, 4, 4) float64
        Pose of every body in the (OpenCV) camera frame, metres.
    keypoints_cam : (N, 3) float64
        Keypoint positions in the camera frame, metres.
    keypoints_visible : (N,) bool
        In the image and not hidden behind any surface, decided from the depth buffer.
    joint_axes_cam : (J, 3) float64
        Unit axis of every joint (rotation axis or sliding direction) in the camera frame.
    joint_anchors_cam : (J, 3) float64
        A point on every joint's axis in the camera frame, metres.
    """

    joint_values: np.ndarray
    T_cam_from_body: np.ndarray
    keypoints_cam: np.ndarray
    keypoints_visible: np.ndarray
    joint_axes_cam: np.ndarray
    joint_anchors_cam: np.ndarray


class Simulator:
    """A MuJoCo mechanism filmed by its stationary camera, stepped at the camera rate.

    Parameters
    ----------
    scene : Scene
    width, height : int
        Image size in pixels.
    fps : float
        Camera rate; the physics timestep is set to a whole fraction of a frame.
    visibility_tol_m : float
        A keypoint is visible when the rendered depth at its pixel is no nearer than its own
        depth minus this tolerance.
    """

    def __init__(
        self, scene: Scene, width: int = 640, height: int = 480, fps: float = 30.0, visibility_tol_m: float = 0.005
    ) -> None:
        if width < 16 or height < 16:
            raise InputError(f"image size {width}x{height} is too small (at least 16x16)")
        if not fps > 0:
            raise InputError(f"camera rate must be positive, got {fps}")
        self.scene = scene
        self.model = scene.model
        self.fps = float(fps)
        base_dt = float(self.model.opt.timestep)
        self.substeps = max(1, int(round(1.0 / (self.fps * base_dt))))
        self.model.opt.timestep = 1.0 / (self.fps * self.substeps)
        self.model.vis.global_.offwidth = max(int(self.model.vis.global_.offwidth), width)
        self.model.vis.global_.offheight = max(int(self.model.vis.global_.offheight), height)
        self.data = mujoco.MjData(self.model)
        self.intrinsics = intrinsics_from_fovy(float(self.model.cam_fovy[scene.camera_id]), width, height)
        self.visibility_tol_m = visibility_tol_m
        try:
            self._renderer = mujoco.Renderer(self.model, height, width)
        except mujoco.FatalError as exc:  # the OpenGL driver's largest image, or out of memory
            raise InputError(f"the simulated camera cannot render {width}x{height} images: {exc}") from exc
        self._far_m = float(self.model.vis.map.zfar * self.model.stat.extent)
        self.reset()

    # -- state ---------------------------------------------------------------------------------
    def reset(self, joint_values: np.ndarray | None = None) -> None:
        """Start from rest at the scene's home pose, or at ``joint_values`` (J,) rad/m."""
        mujoco.mj_resetData(self.model, self.data)
        self.data.qpos[:] = self.scene.home_qpos
        if joint_values is not None:
            q = np.asarray(joint_values, float)
            if q.shape != (len(self.scene.joints),):
                raise InputError(f"expected {len(self.scene.joints)} joint values, got {q.shape}")
            for joint, value in zip(self.scene.joints, q):
                self.data.qpos[joint.qpos_adr] = value
        mujoco.mj_forward(self.model, self.data)

    @property
    def time_s(self) -> float:
        return float(self.data.time)

    def step_frame(self, inputs: np.ndarray, exposure_s: float = 0.0, samples: int = 0) -> list[np.ndarray]:
        """Hold actuator ``inputs`` (A,) for one camera frame (zero-order hold), clipped to ctrlrange.

        With ``exposure_s`` > 0, also render ``samples`` colour images (H, W, 3) uint8 spread
        evenly over the last ``exposure_s`` of the frame, the last one ``exposure_s / samples``
        before its end (the frame's own render is the exposure's last sample): the light a
        camera integrates while the mechanism moves. Returns them (empty without exposure).
        """
        u = np.asarray(inputs, float)
        if u.shape != (self.model.nu,):
            raise InputError(f"expected {self.model.nu} actuator inputs, got shape {u.shape}")
        limited = self.model.actuator_ctrllimited.astype(bool)
        lo, hi = self.model.actuator_ctrlrange.T
        self.data.ctrl[:] = np.where(limited, np.clip(u, lo, hi), u)
        images = []
        done = 0
        for at in self._exposure_substeps(exposure_s, samples):
            mujoco.mj_step(self.model, self.data, nstep=at - done)
            mujoco.mj_forward(self.model, self.data)
            self._renderer.update_scene(self.data, camera=self.scene.camera_id)
            images.append(self._renderer.render().copy())
            done = at
        mujoco.mj_step(self.model, self.data, nstep=self.substeps - done)
        # mj_step leaves body poses (and so renders and keypoints) at the start of its last
        # substep while qpos has moved on: recompute them so that images, keypoints and joint
        # values all describe the same instant (otherwise they differ by one physics step).
        mujoco.mj_forward(self.model, self.data)
        return images

    def _exposure_substeps(self, exposure_s: float, samples: int) -> list[int]:
        """Substep counts (ascending, each in 1..substeps-1) after which an exposure sample is
        rendered: ``samples`` instants evenly spread over the frame's last ``exposure_s``."""
        if exposure_s <= 0 or samples <= 0:
            return []
        dt = float(self.model.opt.timestep)
        exposure = min(exposure_s, self.substeps * dt)
        at = {self.substeps - int(round(exposure * i / samples / dt)) for i in range(1, samples + 1)}
        return sorted(a for a in at if 0 < a < self.substeps)

    def joint_values(self) -> np.ndarray:
        """(J,) float64 current joint positions, radians or metres."""
        return np.array([self.data.qpos[j.qpos_adr] for j in self.scene.joints])

    # -- camera --------------------------------------------------------------------------------
    def T_world_from_cam(self) -> np.ndarray:  # noqa: N802
        """(4, 4) pose of the OpenCV camera frame in the world, metres."""
        cid = self.scene.camera_id
        T = np.eye(4)
        T[:3, :3] = self.data.cam_xmat[cid].reshape(3, 3) @ R_MJCAM_FROM_CVCAM
        T[:3, 3] = self.data.cam_xpos[cid]
        return T

    def render(self, segmentation: bool = False) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
        """Render the current state.

        Returns
        -------
        rgb : (H, W, 3) uint8
        depth_m : (H, W) float32, metres along the optical axis; NaN where nothing was hit
        body_ids : (H, W) int32 body index per pixel, -1 where no body; ``None`` unless asked
        """
        r, cid = self._renderer, self.scene.camera_id
        r.update_scene(self.data, camera=cid)
        rgb = r.render().copy()
        depth = self.render_depth()
        body_ids = None
        if segmentation:
            r.enable_segmentation_rendering()
            r.update_scene(self.data, camera=cid)
            seg = r.render()
            r.disable_segmentation_rendering()
            is_geom = seg[..., 1] == int(mujoco.mjtObj.mjOBJ_GEOM)
            body_ids = np.where(is_geom, self.model.geom_bodyid[np.clip(seg[..., 0], 0, None)], -1).astype(np.int32)
        return rgb, depth, body_ids

    def render_depth(self) -> np.ndarray:
        """(H, W) float32 depth only, metres along the optical axis; NaN where nothing was hit."""
        r = self._renderer
        r.enable_depth_rendering()
        r.update_scene(self.data, camera=self.scene.camera_id)
        depth = r.render().astype(np.float32, copy=True)
        r.disable_depth_rendering()
        depth[~(depth < 0.999 * self._far_m)] = np.nan
        return depth

    def truth(self, depth_m: np.ndarray) -> TruthSample:
        """Ground truth of the current state; ``depth_m`` is this state's rendered depth."""
        T_cam_from_world = np.linalg.inv(self.T_world_from_cam())
        nb = self.model.nbody
        T_world_from_body = np.tile(np.eye(4), (nb, 1, 1))
        T_world_from_body[:, :3, :3] = self.data.xmat.reshape(nb, 3, 3)
        T_world_from_body[:, :3, 3] = self.data.xpos
        T_cam_from_body = T_cam_from_world @ T_world_from_body
        sc = self.scene
        R = T_cam_from_body[sc.keypoint_body, :3, :3]
        kp_cam = np.einsum("nij,nj->ni", R, sc.keypoint_local) + T_cam_from_body[sc.keypoint_body, :3, 3]
        visible = self.visible(kp_cam, depth_m)
        jids = [mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_JOINT, j.name) for j in sc.joints]
        axes = self.data.xaxis[jids] @ T_cam_from_world[:3, :3].T
        anchors = self.data.xanchor[jids] @ T_cam_from_world[:3, :3].T + T_cam_from_world[:3, 3]
        return TruthSample(self.joint_values(), T_cam_from_body, kp_cam, visible, axes, anchors)

    def visible(self, points_cam: np.ndarray, depth_m: np.ndarray) -> np.ndarray:
        """(n,) bool: which of ``points_cam`` (n, 3) the camera sees in this state's rendered
        ``depth_m`` (inside the image, nothing nearer at their pixel)."""
        uv = self.intrinsics.project(points_cam)
        h, w = self.intrinsics.image_size
        with np.errstate(invalid="ignore"):
            inside = (uv[:, 0] > -0.5) & (uv[:, 0] < w - 0.5) & (uv[:, 1] > -0.5) & (uv[:, 1] < h - 0.5)
        visible = np.zeros(len(points_cam), bool)
        idx = np.flatnonzero(inside)
        col = np.clip(np.rint(uv[idx, 0]).astype(int), 0, w - 1)
        row = np.clip(np.rint(uv[idx, 1]).astype(int), 0, h - 1)
        seen = depth_m[row, col]
        # Nothing nearer than the point itself at its pixel (NaN: background beyond the far plane).
        visible[idx] = ~(seen < points_cam[idx, 2] - self.visibility_tol_m)
        return visible

    def close(self) -> None:
        self._renderer.close()


Policy = Callable[[int, float], np.ndarray]
"""An excitation policy: (frame index, time in s) -> actuator inputs (A,)."""

CAMERA_EFFECTS_TEXT = "obik_camera_effects"


@dataclass(frozen=True)
class CameraEffects:
    """What a real colour camera adds to MuJoCo's ideal render.

    Attributes
    ----------
    noise_std : float
        Sensor noise, grey levels RMS at mid-grey: read noise (a third of it) plus shot noise
        growing with the square root of the brightness, drawn per pixel and channel.
    exposure_s : float
        Exposure time: the image is the mean of ``blur_samples`` renders spread over the last
        ``exposure_s`` before the frame's instant (motion blur; 0 for none). The ground truth is
        at the frame's instant, the exposure's end, as a camera stamps a frame when read out.
    blur_samples : int
    auto_exposure_ev : float
        Auto exposure: the camera starts this many stops (EV) off the ideal brightness and
        steps its gain by ``auto_exposure_step_ev`` each frame whose mean brightness is more
        than ``auto_exposure_deadband_ev`` off its target (the first frame's ideal mean): the
        sudden global brightness changes of a real camera settling (0: a fixed exposure).
    auto_exposure_step_ev, auto_exposure_deadband_ev : float
    """

    noise_std: float = 0.0
    exposure_s: float = 0.0
    blur_samples: int = 4
    auto_exposure_ev: float = 0.0
    auto_exposure_step_ev: float = 0.25
    auto_exposure_deadband_ev: float = 0.15

    @property
    def none(self) -> bool:
        return self.noise_std == 0 and self.exposure_s == 0 and self.auto_exposure_ev == 0

    def as_text(self) -> str:
        """The ``obik_camera_effects`` text of an MJCF: ``name=value`` pairs."""
        return " ".join(f"{f.name}={getattr(self, f.name):g}" for f in fields(self))

    @classmethod
    def from_text(cls, text: str, where: str) -> CameraEffects:
        """Parse :meth:`as_text`'s format; ``where`` names the file in errors."""
        types = {f.name: f.type for f in fields(cls)}
        values = {}
        for item in text.split():
            key, _, value = item.partition("=")
            if key not in types:
                raise SceneError(f"{where}: unknown camera effect {key!r} (known: {', '.join(types)})")
            try:
                values[key] = int(value) if types[key] == "int" else float(value)
            except ValueError:
                raise SceneError(f"{where}: camera effect {key}={value!r} is not a number") from None
            if values[key] < 0 and key != "auto_exposure_ev":  # (a camera may start dark: below 0 EV)
                raise SceneError(f"{where}: camera effect {key}={value} must not be negative")
        return cls(**values)

    @classmethod
    def of_scene(cls, scene: Scene) -> CameraEffects:
        """The effects the scene's MJCF asks for, else none."""
        m = scene.model
        tid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_TEXT, CAMERA_EFFECTS_TEXT)
        if tid < 0:
            return cls()
        adr, size = m.text_adr[tid], m.text_size[tid]
        return cls.from_text(bytes(m.text_data[adr : adr + size - 1]).decode(), str(scene.path))


class _Exposure:
    """The state of a camera's exposure across frames: auto-exposure's gain and target."""

    def __init__(self, effects: CameraEffects, rng: np.random.Generator) -> None:
        self.effects = effects
        self.rng = rng
        self.gain_ev = effects.auto_exposure_ev
        self.target: float | None = None

    def develop(self, ideal: np.ndarray, blur: list[np.ndarray]) -> np.ndarray:
        """(H, W, 3) uint8: the frame the camera delivers for the ideal render ``ideal`` and the
        exposure samples before it ``blur``."""
        e = self.effects
        img = ideal.astype(np.float32)
        if blur:
            img = (img + np.sum(np.stack(blur).astype(np.float32), axis=0)) / (1 + len(blur))
        if e.auto_exposure_ev:
            mean = float(img.mean())
            self.target = mean if self.target is None else self.target
            img = img * np.float32(2.0**self.gain_ev)
            # the camera meters this frame and steps its gain for the next one
            off_ev = np.log2(max(float(img.mean()), 1e-3) / max(self.target, 1e-3))
            if abs(off_ev) > e.auto_exposure_deadband_ev:
                self.gain_ev -= np.sign(off_ev) * min(e.auto_exposure_step_ev, abs(off_ev))
        if e.noise_std:
            sigma = e.noise_std * np.sqrt(1 / 9 + (8 / 9) * np.clip(img, 0, 255) / 128.0)
            img = img + sigma * self.rng.standard_normal(img.shape, dtype=np.float32)
        return np.clip(np.rint(img), 0, 255).astype(np.uint8)


@dataclass(frozen=True)
class SimSample:
    """What the simulator produced at one frame: the camera frame, its truth, and the command."""

    frame: RGBDFrame
    truth: TruthSample
    body_ids: np.ndarray | None
    command: np.ndarray


class SimulatedSource:
    """A :class:`~obik_vision.camera.FrameSource` of a simulated mechanism under a policy.

    Iterating yields the camera's :class:`RGBDFrame` only; :meth:`samples` also yields the
    simulator's ground truth and the command applied after each frame, for the recorder.
    """

    def __init__(
        self,
        sim: Simulator,
        policy: Policy,
        n_frames: int,
        segmentation: bool = False,
        depth_noise=None,
        noise_rng: np.random.Generator | None = None,
        effects: CameraEffects | None = None,
    ) -> None:
        if n_frames < 1:
            raise InputError(f"number of frames must be at least 1, got {n_frames}")
        self.sim = sim
        self.policy = policy
        self.frame_count = int(n_frames)
        self.segmentation = segmentation
        self.depth_noise = depth_noise  # a DepthNoiseModel: the camera's depth as a real one's
        self.noise_rng = noise_rng or np.random.default_rng(0)
        # the colour camera's effects: given, else the ones the scene's MJCF asks for
        self.effects = effects if effects is not None else CameraEffects.of_scene(sim.scene)

    @property
    def intrinsics(self) -> CameraIntrinsics:
        return self.sim.intrinsics

    def samples(self) -> Iterator[SimSample]:
        """Frame k is rendered at t = k / fps, then command k is held until frame k + 1."""
        self.sim.reset()
        e = self.effects
        exposure = None if e.none else _Exposure(e, np.random.default_rng(self.noise_rng.integers(2**63)))
        blur: list[np.ndarray] = []
        for k in range(self.frame_count):
            t = k / self.sim.fps
            rgb, depth, body_ids = self.sim.render(self.segmentation)
            seen = depth if self.depth_noise is None else self.depth_noise.apply(depth, rgb, self.noise_rng)
            if exposure is not None:
                rgb = exposure.develop(rgb, blur)
            frame = RGBDFrame(k, t, rgb, seen, self.sim.intrinsics)
            truth = self.sim.truth(depth)  # visibility from the ideal depth buffer
            command = np.asarray(self.policy(k, t), float)
            yield SimSample(frame, truth, body_ids, command)
            blur = self.sim.step_frame(command, e.exposure_s, e.blur_samples - 1)

    def __iter__(self) -> Iterator[RGBDFrame]:
        for sample in self.samples():
            yield sample.frame
