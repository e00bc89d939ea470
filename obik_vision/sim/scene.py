"""Mechanisms as MJCF: the scenes shipped in ``obik_vision/data/scenes/``, or any MJCF with actuators.

A :class:`Scene` is a compiled MuJoCo model plus what obik-vision needs to know about it: the
stationary camera, the 1-DoF joints, the actuators, and the keypoints. Keypoints are the sites
named ``kp_*`` where the model has any (the paper's hand-placed vertex keypoints); otherwise
the eight corners of every box geom (the vertices of the bodies, as in the paper).
"""

from __future__ import annotations

import pathlib
from dataclasses import dataclass

import mujoco
import numpy as np

from obik_vision.errors import SceneError
from obik_vision.resources import SCENES_DIR

DATA_DIR = SCENES_DIR  # the shipped scenes (obik_vision.resources, found from any folder)
CAMERA_NAME = "obik_camera"
KEYPOINT_SITE_PREFIX = "kp_"
JOINT_TYPES = {mujoco.mjtJoint.mjJNT_HINGE: "revolute", mujoco.mjtJoint.mjJNT_SLIDE: "prismatic"}


def scene_names() -> list[str]:
    """Names of the shipped mechanisms (the ``--scene`` choices)."""
    return sorted(p.stem for p in DATA_DIR.glob("*.xml") if not p.stem.startswith("common"))


@dataclass(frozen=True)
class Joint:
    """A 1-DoF joint of the mechanism (simulator-side description, for ground truth).

    Attributes
    ----------
    name : str
    type : str
        ``"revolute"`` (radians) or ``"prismatic"`` (metres).
    qpos_adr, dof_adr : int
        Addresses in ``MjData.qpos`` / ``qvel``.
    range : tuple of float or None
        Joint limits (rad or m), ``None`` when unlimited.
    """

    name: str
    type: str
    qpos_adr: int
    dof_adr: int
    range: tuple[float, float] | None


@dataclass(frozen=True)
class Scene:
    """A loaded mechanism.

    Attributes
    ----------
    name : str
        Scene name (file stem).
    path : pathlib.Path
        The MJCF it came from.
    model : mujoco.MjModel
        The compiled model (its camera added if the file had none).
    camera_id : int
        The stationary camera that films the mechanism.
    joints : tuple of Joint
        Every joint in model order; all are 1-DoF (hinge or slide).
    actuator_names : tuple of str
    body_names : tuple of str
        Every body, ``world`` (index 0) included.
    keypoint_names : tuple of str
    keypoint_body : (N,) int
        Body index of each keypoint.
    keypoint_local : (N, 3) float64
        Keypoint position in its body's frame, metres.
    """

    name: str
    path: pathlib.Path
    model: mujoco.MjModel
    camera_id: int
    joints: tuple[Joint, ...]
    actuator_names: tuple[str, ...]
    body_names: tuple[str, ...]
    keypoint_names: tuple[str, ...]
    keypoint_body: np.ndarray
    keypoint_local: np.ndarray

    @property
    def camera_name(self) -> str:
        return mujoco.mj_id2name(self.model, mujoco.mjtObj.mjOBJ_CAMERA, self.camera_id) or f"camera{self.camera_id}"

    @property
    def default_excitation(self) -> str:
        """The excitation the scene asks for (``<custom><text name="obik_excitation" .../>``), else multisine."""
        tid = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_TEXT, "obik_excitation")
        if tid < 0:
            return "multisine"
        adr, size = self.model.text_adr[tid], self.model.text_size[tid]
        return bytes(self.model.text_data[adr : adr + size - 1]).decode()

    @property
    def home_qpos(self) -> np.ndarray:
        """(nq,) float64 start pose: the keyframe ``home`` if the model has one, else ``qpos0``."""
        key = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_KEY, "home")
        return (self.model.key_qpos[key] if key >= 0 else self.model.qpos0).copy()


def resolve_scene_path(scene: str | None = None, model_file: str | pathlib.Path | None = None) -> pathlib.Path:
    """The MJCF of ``--scene NAME`` or ``--model FILE.xml`` (exactly one of them)."""
    if (scene is None) == (model_file is None):
        raise SceneError("give exactly one of a scene name (--scene) or an MJCF file (--model)")
    if model_file is not None:
        path = pathlib.Path(model_file)
        if not path.is_file():
            raise SceneError(f"{path}: no such MJCF file")
        return path
    path = DATA_DIR / f"{scene}.xml"
    if scene not in scene_names():
        raise SceneError(f"unknown scene {scene!r}: choose one of {', '.join(scene_names())} or give --model FILE.xml")
    return path


def load_scene(
    scene: str | None = None, model_file: str | pathlib.Path | None = None, camera: str | None = None
) -> Scene:
    """Load and check a mechanism.

    Parameters
    ----------
    scene : str, optional
        A name from :func:`scene_names`.
    model_file : path, optional
        Any MJCF with actuators and hinge or slide joints.
    camera : str, optional
        Camera name; default ``obik_camera`` if present, else the model's first camera, else a
        camera placed automatically to see the whole model from the front and above.

    Raises
    ------
    SceneError
        Unknown scene, an MJCF that fails to load, no actuators, an unsupported joint or camera.
    """
    path = resolve_scene_path(scene, model_file)
    return _scene_from_spec(_read_spec(path), path, path.stem, camera)


def _read_spec(path: pathlib.Path) -> mujoco.MjSpec:
    try:
        return mujoco.MjSpec.from_file(str(path))
    except Exception as exc:  # MuJoCo raises ValueError with its parser's message
        raise SceneError(f"{path}: MuJoCo could not load it: {str(exc).strip().splitlines()[0]}") from exc


def _scene_from_spec(spec: mujoco.MjSpec, path: pathlib.Path, name: str, camera: str | None) -> Scene:
    try:
        model = spec.compile()
    except Exception as exc:
        raise SceneError(f"{path}: MuJoCo could not load it: {str(exc).strip().splitlines()[0]}") from exc
    if model.ncam == 0:
        _add_overview_camera(spec, model)
        model = spec.compile()
    cam_id = _pick_camera(model, path, camera)
    joints = _joints(model, path)
    if model.nu == 0:
        raise SceneError(f"{path}: the model has no actuators; obik-vision excites a mechanism through them")
    names = tuple(mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, b) or f"body{b}" for b in range(model.nbody))
    acts = tuple(mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_ACTUATOR, a) or f"actuator{a}" for a in range(model.nu))
    kp_names, kp_body, kp_local = _keypoints(model)
    if len(kp_names) == 0:
        raise SceneError(f"{path}: no keypoints: add sites named {KEYPOINT_SITE_PREFIX}* or box geoms to the bodies")
    return Scene(name, path, model, cam_id, joints, acts, names, kp_names, kp_body, kp_local)


# What a joint motor is made of (MjSpec's actuator attributes); the rest stay at their defaults.
_ACTUATOR_FIELDS = (
    "name",
    "target",
    "trntype",
    "gear",
    "ctrllimited",
    "ctrlrange",
    "forcelimited",
    "forcerange",
    "dyntype",
    "gaintype",
    "biastype",
    "dynprm",
    "gainprm",
    "biasprm",
)


def permuted_actuators(scene: Scene, order: list[int], gear_sign: list[float]) -> Scene:
    """A copy of ``scene`` whose actuator k is the original actuator ``order[k]``, its gear times
    ``gear_sign[k]`` (+1 or -1): the same mechanism wired differently, named ``<scene>-permuted``.

    Built from the scene's own MJCF (so it stays in step with it), for checking that nothing
    assumes actuator k drives joint k in the positive sense.
    """
    spec = _read_spec(scene.path)
    acts = list(spec.actuators)
    if sorted(order) != list(range(len(acts))) or len(gear_sign) != len(acts):
        raise SceneError(f"{scene.path}: {len(acts)} actuators, got order {order} and signs {gear_sign}")
    if any(a.trntype != mujoco.mjtTrn.mjTRN_JOINT for a in acts):
        raise SceneError(f"{scene.path}: only joint actuators can be permuted")
    old = [
        {
            f: np.copy(getattr(a, f)) if isinstance(getattr(a, f), np.ndarray) else getattr(a, f)
            for f in _ACTUATOR_FIELDS
        }
        for a in acts
    ]
    for i, a in enumerate(acts):  # names are unique at every step: clear them first
        a.name = f"_obik_tmp_{i}"
    for a, k, s in zip(acts, order, gear_sign):
        for f, v in old[k].items():
            setattr(a, f, v)
        a.gear = np.asarray(old[k]["gear"], float) * float(s)
    return _scene_from_spec(spec, scene.path, f"{scene.name}-permuted", None)


def _add_overview_camera(spec: mujoco.MjSpec, model: mujoco.MjModel) -> None:
    """Add a fixed camera that looks at the model's centre from the front (-y) and above."""
    centre = np.asarray(model.stat.center, float)
    distance = 2.5 * float(model.stat.extent)
    direction = np.array([0.0, -np.cos(np.radians(40)), np.sin(np.radians(40))])
    pos = centre + distance * direction
    z = direction  # MuJoCo cameras look down their -z
    x = np.array([1.0, 0.0, 0.0])
    y = np.cross(z, x)
    spec.worldbody.add_camera(name=CAMERA_NAME, pos=pos, xyaxes=np.concatenate([x, y]), fovy=45.0)


def _pick_camera(model: mujoco.MjModel, path: pathlib.Path, camera: str | None) -> int:
    if camera is not None:
        cam_id = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, camera)
        if cam_id < 0:
            raise SceneError(f"{path}: no camera named {camera!r}")
    else:
        cam_id = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, CAMERA_NAME)
        cam_id = cam_id if cam_id >= 0 else 0
    name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_CAMERA, cam_id) or f"camera {cam_id}"
    if model.cam_bodyid[cam_id] != 0 or model.cam_mode[cam_id] != mujoco.mjtCamLight.mjCAMLIGHT_FIXED:
        raise SceneError(f"{path}: camera {name!r} is not fixed in the world; obik-vision needs a stationary camera")
    if np.any(model.cam_sensorsize[cam_id] > 0) or int(model.cam_projection[cam_id]) != 0:
        raise SceneError(f"{path}: camera {name!r} must be a perspective camera defined by fovy (no sensorsize)")
    return cam_id


def _joints(model: mujoco.MjModel, path: pathlib.Path) -> tuple[Joint, ...]:
    joints = []
    for j in range(model.njnt):
        name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_JOINT, j) or f"joint{j}"
        kind = JOINT_TYPES.get(mujoco.mjtJoint(model.jnt_type[j]))
        if kind is None:
            raise SceneError(
                f"{path}: joint {name!r} is a free or ball joint; only hinge and slide joints are supported"
            )
        rng = tuple(float(v) for v in model.jnt_range[j]) if model.jnt_limited[j] else None
        joints.append(Joint(name, kind, int(model.jnt_qposadr[j]), int(model.jnt_dofadr[j]), rng))
    return tuple(joints)


def _box_corners(half: np.ndarray) -> np.ndarray:
    """(8, 3) corners of a box of half-sizes ``half``, in the box's frame."""
    signs = np.array([[sx, sy, sz] for sz in (-1, 1) for sy in (-1, 1) for sx in (-1, 1)], float)
    return signs * half


def _keypoints(model: mujoco.MjModel) -> tuple[tuple[str, ...], np.ndarray, np.ndarray]:
    names, bodies, local = [], [], []
    for s in range(model.nsite):
        name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_SITE, s) or ""
        if name.startswith(KEYPOINT_SITE_PREFIX):
            names.append(name)
            bodies.append(int(model.site_bodyid[s]))
            local.append(model.site_pos[s].copy())
    if not names:
        for g in range(model.ngeom):
            if model.geom_type[g] != mujoco.mjtGeom.mjGEOM_BOX:
                continue
            gname = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, g) or f"geom{g}"
            rot = np.empty(9)
            mujoco.mju_quat2Mat(rot, model.geom_quat[g])
            corners = _box_corners(model.geom_size[g]) @ rot.reshape(3, 3).T + model.geom_pos[g]
            for c, corner in enumerate(corners):
                names.append(f"{gname}_{c}")
                bodies.append(int(model.geom_bodyid[g]))
                local.append(corner)
    return tuple(names), np.asarray(bodies, np.int64), np.asarray(local, np.float64).reshape(-1, 3)
