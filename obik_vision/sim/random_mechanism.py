"""Random MJCF mechanisms, for benchmarks that do not tune on ``data/``'s scenes alone.

``generate(seed)`` draws a mechanism and writes it as MJCF text with the facts a benchmark
scores against. What it varies, each drawn from the seed:

- 1-4 joints, revolute (hinge) and prismatic (slide) mixed, in a chain or a tree (some link
  carries two);
- links 3-60 cm long, 2 to 15 times longer than wide (8 mm to 10 cm);
- textures from four families: the painted textures of ``data/textures``, a checker, a plain
  colour with sparse specks, a plain colour with no texture at all;
- one or two lights, with or without hard shadows, and the headlight's ambient level;
- gravity or none; torque motors or position servos on every joint, sized from the links'
  inertia and weight so that an excitation can move them;
- the camera placed at random (azimuth, elevation 15-70 degrees, fovy 35-70 degrees) looking at
  the mechanism, which at its home pose spans 10-70% of the image (its projected bounding box's
  larger side over the image's; less where its motion would otherwise leave the image);
- 640x480 or 1280x720, and what a real camera adds: sensor noise, motion blur, auto-exposure
  steps (the MJCF's ``obik_camera_effects``) and, for the recording, the D435 depth model with
  its holes at depth edges (``calib/d435.json``).

The mechanism stands on a pedestal over the table, high enough that no link dips below the
table anywhere in its joints' ranges. Textures and the depth model are found through
:mod:`obik_vision.resources`, by absolute paths in the MJCF.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco
import numpy as np

from obik_vision.resources import CALIB_DIR, TEXTURES_DIR
from obik_vision.sim.simulator import CAMERA_EFFECTS_TEXT, CameraEffects, intrinsics_from_fovy

TEXTURE_DIR = TEXTURES_DIR
D435_MODEL = CALIB_DIR / "d435.json"
LINK_TEXTURES = ("link_red", "link_green", "link_blue", "link_yellow", "link_purple", "link_cyan")
TEXTURE_FAMILIES = ("painted", "checker", "speckled", "plain")
RESOLUTIONS = ((640, 480), (1280, 720))
LENGTH_RANGE_M = (0.03, 0.60)
WIDTH_RANGE_M = (0.008, 0.10)
ASPECT_RANGE = (2.0, 15.0)  # a link's length over its width
FILL_RANGE = (0.10, 0.70)
DENSITY = 2700.0  # aluminium, as data/'s scenes
# The bandwidth the actuators are sized for: a joint swings over half its range at this
# frequency with a third of the actuator's strength (the excitation's harmonics lie below).
SIZING_HZ = 1.5
# A position servo's natural frequency: stiff enough that a link flung by its parent's turn
# (a slide on a slewing arm) stays near its target, as a real servo's does.
SERVO_HZ = 8.0


@dataclass(frozen=True)
class Link:
    """One moving body of a random mechanism and the joint that carries it.

    Attributes
    ----------
    name : str, the body's (and its box geom's) name; its joint is ``j_<name>``
    parent : int, index of the parent link, -1 for the pedestal (the ground)
    joint_type : str, ``"revolute"`` or ``"prismatic"``
    joint_range : (lo, hi) rad or m, or None (an unlimited revolute joint)
    length_m, width_m, thickness_m : float, the box's sides
    texture : str, the texture family (one of TEXTURE_FAMILIES)
    """

    name: str
    parent: int
    joint_type: str
    joint_range: tuple[float, float] | None
    length_m: float
    width_m: float
    thickness_m: float
    texture: str

    @property
    def joint_name(self) -> str:
        return f"j_{self.name}"


@dataclass(frozen=True)
class RandomMechanism:
    """A generated mechanism: its MJCF and the facts drawn for it.

    Attributes
    ----------
    seed : int
    xml : str, the MJCF text (absolute texture paths: it loads from anywhere)
    links : tuple of Link, in model order
    width, height : int, the image size to record it at
    fill : float, the share of the image the mechanism at its home pose spans (its bounding
        box's larger side over the image's)
    link_widths_px : (L,) float64, each link's thinner side in pixels at the home pose
    shadows : bool, a light casts hard shadows
    gravity : bool
    actuator : str, ``"motor"`` or ``"position"``
    effects : CameraEffects, of the colour camera
    depth_noise : bool, record with the D435 depth model (:data:`D435_MODEL`)
    """

    seed: int
    xml: str
    links: tuple[Link, ...]
    width: int
    height: int
    fill: float
    link_widths_px: np.ndarray
    shadows: bool
    gravity: bool
    actuator: str
    effects: CameraEffects
    depth_noise: bool

    @property
    def joint_names(self) -> tuple[str, ...]:
        return tuple(link.joint_name for link in self.links)

    @property
    def joint_types(self) -> tuple[str, ...]:
        return tuple(link.joint_type for link in self.links)

    @property
    def kind(self) -> str:
        """``"chain"`` when every link has at most one child (the pedestal too), else ``"tree"``."""
        parents = [link.parent for link in self.links]
        return "chain" if len(set(parents)) == len(parents) else "tree"

    @property
    def min_link_px(self) -> float:
        return float(self.link_widths_px.min())


def generate(seed: int) -> RandomMechanism:
    """Draw the random mechanism of ``seed`` (the same seed, the same mechanism)."""
    rng = np.random.default_rng([0x0B1C, int(seed)])
    links = _draw_links(rng)
    frames = _draw_frames(rng, links)
    look = _draw_look(rng, links)
    gravity = bool(rng.random() < 0.5)
    actuator = "position" if rng.random() < 0.4 else "motor"
    width, height = RESOLUTIONS[int(rng.integers(len(RESOLUTIONS)))]
    effects = _draw_effects(rng)
    depth_noise = bool(rng.random() < 0.5)
    materials = _materials_xml(look, links)
    poses = _configurations(rng, links, 64)

    def mjcf(bodies: str, camera: str = "", actuators: str = "") -> str:
        return _mjcf(bodies, materials, look, gravity, camera, effects, actuators)

    # first the geometry alone: the pedestal's height; then the masses: the actuators and the
    # damping; then the view
    model = _compile(mjcf(_bodies_xml(links, frames, 0.0, None)))
    pedestal = _pedestal_height(model, links, poses)
    model = _compile(mjcf(_bodies_xml(links, frames, pedestal, None)))
    dynamics = _size_dynamics(model, links, poses)
    bodies = _bodies_xml(links, frames, pedestal, dynamics)
    actuators = _actuators_xml(links, dynamics, actuator)
    model = _compile(mjcf(bodies, actuators=actuators))
    camera, fill, widths_px = _place_camera(rng, model, links, poses, float(rng.uniform(*FILL_RANGE)), width, height)
    xml = mjcf(bodies, camera, actuators)
    _compile(xml)  # the final text loads
    return RandomMechanism(
        int(seed), xml, links, width, height, fill, widths_px, look["shadows"], gravity, actuator, effects, depth_noise
    )


# -- drawing the mechanism -------------------------------------------------------------------


def _draw_links(rng: np.random.Generator) -> tuple[Link, ...]:
    n = int(rng.integers(1, 5))
    tree = n >= 2 and rng.random() < 0.4
    links = []
    for i in range(n):
        if i == 0:
            parent = -1
        elif tree and i == n - 1 and len({link.parent for link in links}) == len(links):
            # make it a tree: the last link branches off a body that already has a child
            parent = int(rng.choice([-1] + list(range(i - 1))))
        else:
            parent = i - 1
        length = float(np.exp(rng.uniform(np.log(LENGTH_RANGE_M[0]), np.log(LENGTH_RANGE_M[1]))))
        # thin (15 times longer than wide) to thick (twice): the link's shape, at any size
        aspect = float(np.exp(rng.uniform(np.log(ASPECT_RANGE[0]), np.log(ASPECT_RANGE[1]))))
        width = float(np.clip(length / aspect, WIDTH_RANGE_M[0], min(WIDTH_RANGE_M[1], 0.8 * length)))
        thickness = float(np.clip(width * rng.uniform(0.5, 1.5), WIDTH_RANGE_M[0], 0.8 * length))
        kind = "prismatic" if rng.random() < 0.35 else "revolute"
        if kind == "prismatic":
            travel = max(0.02, rng.uniform(0.25, 0.5) * max(length, 0.08))
            rng_ = (-travel * rng.uniform(0.6, 1.0), travel * rng.uniform(0.6, 1.0))
        elif rng.random() < 0.8:
            rng_ = (-rng.uniform(0.6, 2.6), rng.uniform(0.6, 2.6))
        else:
            rng_ = None
        family = TEXTURE_FAMILIES[int(rng.integers(len(TEXTURE_FAMILIES)))]
        links.append(Link(f"link{i + 1}", parent, kind, rng_, length, width, thickness, family))
    return tuple(links)


@dataclass(frozen=True)
class _Frame:
    """Where a link's body sits on its parent (parent's frame) and its joint's axis (own frame)."""

    pos: np.ndarray
    quat: np.ndarray
    axis: np.ndarray


# The link's box extends along its body's +x; a hinge turns it about y or z (so that it sweeps),
# a slide moves it along x (telescoping) or across (a carriage).
_AXES = {"x": np.array([1.0, 0.0, 0.0]), "y": np.array([0.0, 1.0, 0.0]), "z": np.array([0.0, 0.0, 1.0])}


def _draw_frames(rng: np.random.Generator, links: tuple[Link, ...]) -> tuple[_Frame, ...]:
    frames = []
    for link in links:
        if link.parent < 0:
            pos = np.zeros(3)  # on top of the pedestal (placed by _bodies_xml)
            parent_thick = 0.0
        else:
            p = links[link.parent]
            along = 1.0 if rng.random() < 0.6 else rng.uniform(0.3, 1.0)
            pos = np.array([along * p.length_m, 0.0, 0.0])
            parent_thick = 0.5 * (p.thickness_m + link.thickness_m) + 0.002
        # side by side with the parent (as a real link on a pin): offset across the parent
        side = rng.choice([-1.0, 1.0])
        pos = pos + np.array([0.0, 0.0, side * parent_thick])
        # the child's orientation: a random turn about the parent's x, then up or down the z
        roll = rng.uniform(-np.pi, np.pi) if link.parent >= 0 else 0.0
        pitch = rng.uniform(-0.5 * np.pi, 0.5 * np.pi) if link.parent < 0 else rng.choice([0.0, 0.5 * np.pi])
        yaw = rng.uniform(-np.pi, np.pi) if link.parent < 0 else rng.uniform(-0.6, 0.6)
        quat = _quat_from_euler(roll, pitch, yaw)
        if link.joint_type == "revolute":
            axis = _AXES[str(rng.choice(["y", "z"]))]
        else:
            axis = _AXES[str(rng.choice(["x", "y", "z"], p=[0.5, 0.25, 0.25]))]
        frames.append(_Frame(pos, quat, axis))
    return tuple(frames)


def _quat_from_euler(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """(4,) w x y z of R = Rz(yaw) Ry(pitch) Rx(roll)."""
    out = np.empty(4)
    q = [np.empty(4) for _ in range(3)]
    for qi, ax, ang in zip(q, ([1.0, 0, 0], [0, 1.0, 0], [0, 0, 1.0]), (roll, pitch, yaw)):
        mujoco.mju_axisAngle2Quat(qi, np.array(ax), float(ang))
    tmp = np.empty(4)
    mujoco.mju_mulQuat(tmp, q[1], q[0])
    mujoco.mju_mulQuat(out, q[2], tmp)
    return out


def _draw_look(rng: np.random.Generator, links: tuple[Link, ...]) -> dict:
    """Materials, lights and the ambient level."""
    colours = rng.uniform(0.15, 0.95, size=(len(links) + 2, 3))
    return {
        "colours": colours,
        "painted": [LINK_TEXTURES[int(rng.integers(len(LINK_TEXTURES)))] for _ in links],
        "repeat": rng.uniform(1.0, 4.0, size=len(links) + 2),
        # a checker's square, over the link's width: a pattern at the link's own scale
        "square": rng.uniform(0.25, 1.0, size=len(links) + 2),
        "table": str(rng.choice(["painted", "checker", "plain"])),
        "base": str(rng.choice(["painted", "plain"])),
        "shadows": bool(rng.random() < 0.5),
        "second_light": bool(rng.random() < 0.4),
        "light_dir": np.array([rng.uniform(-0.6, 0.6), rng.uniform(-0.6, 0.6), -1.0]),
        "diffuse": float(rng.uniform(0.4, 0.8)),
        "ambient": float(rng.uniform(0.2, 0.45)),
    }


def _draw_effects(rng: np.random.Generator) -> CameraEffects:
    return CameraEffects(
        noise_std=round(float(rng.uniform(0.0, 4.0)), 2),
        exposure_s=round(float(rng.choice([0.0, rng.uniform(0.002, 0.012)])), 4),
        blur_samples=4,
        auto_exposure_ev=round(float(rng.choice([0.0, rng.uniform(-0.8, 0.8)])), 2),
    )


# -- MJCF text -------------------------------------------------------------------------------


def _f(v) -> str:
    return " ".join(f"{float(x):.6g}" for x in np.atleast_1d(v))


def _materials_xml(look: dict, links: tuple[Link, ...]) -> str:
    lines = []
    for name in ("table", "base", *LINK_TEXTURES):
        lines.append(f'<texture name="tex_{name}" type="2d" file="{TEXTURE_DIR / (name + ".png")}"/>')
    for i, link in enumerate(links):
        lines.append(_material(f"mat_{link.name}", link.texture, look, i, look["painted"][i], link.width_m))
    lines.append(_material("mat_table", look["table"], look, len(links), "table"))
    lines.append(_material("mat_base", look["base"], look, len(links) + 1, "base"))
    return "\n    ".join(lines)


def _material(name: str, family: str, look: dict, i: int, painted: str, width_m: float | None = None) -> str:
    rgb = look["colours"][i]
    rep = f'texrepeat="{look["repeat"][i]:.3g} {look["repeat"][i]:.3g}" texuniform="true"'
    if family == "checker" and width_m is not None:
        # texuniform repeats per metre; a tile holds 2 x 2 squares
        per_m = 1.0 / (2.0 * look["square"][i] * width_m)
        rep = f'texrepeat="{per_m:.3g} {per_m:.3g}" texuniform="true"'
    if family == "painted":
        return f'<material name="{name}" texture="tex_{painted}" {rep}/>'
    if family == "checker":
        dark = 0.45 * rgb
        return (
            f'<texture name="tex_{name}" type="2d" builtin="checker" rgb1="{_f(rgb)}" rgb2="{_f(dark)}" '
            f'width="64" height="64"/>\n    <material name="{name}" texture="tex_{name}" {rep}/>'
        )
    if family == "speckled":  # a plain colour with sparse specks: little texture
        return (
            f'<texture name="tex_{name}" type="2d" builtin="flat" rgb1="{_f(rgb)}" mark="random" '
            f'random="0.01" markrgb="{_f(1 - rgb)}" width="128" height="128"/>\n'
            f'    <material name="{name}" texture="tex_{name}" {rep}/>'
        )
    return f'<material name="{name}" rgba="{_f(rgb)} 1"/>'


def _bodies_xml(links, frames, pedestal_m: float, dynamics: dict | None) -> str:
    """The pedestal and the links, nested; ``dynamics`` gives each joint's damping (None: 1)."""
    children: dict[int, list[int]] = {}
    for i, link in enumerate(links):
        children.setdefault(link.parent, []).append(i)
    side = max(0.04, 0.6 * max(link.width_m for link in links))

    def body(i: int, depth: int) -> str:
        link, fr = links[i], frames[i]
        pad = "  " * depth
        pos = fr.pos if link.parent >= 0 else np.array([0.0, 0.0, pedestal_m + 0.5 * link.thickness_m + 0.002])
        damping = 1.0 if dynamics is None else dynamics["damping"][i]
        rng = link.joint_range
        limit = f'range="{rng[0]:.6g} {rng[1]:.6g}"' if rng is not None else 'limited="false"'
        kind = "hinge" if link.joint_type == "revolute" else "slide"
        half = np.array([link.length_m, link.width_m, link.thickness_m]) / 2
        inner = "".join(body(c, depth + 1) for c in children.get(i, []))
        return (
            f'\n{pad}<body name="{link.name}" pos="{_f(pos)}" quat="{_f(fr.quat)}">'
            f'\n{pad}  <joint name="{link.joint_name}" type="{kind}" axis="{_f(fr.axis)}" {limit} '
            f'damping="{damping:.6g}"/>'
            f'\n{pad}  <geom name="{link.name}" type="box" size="{_f(half)}" pos="{_f([half[0], 0, 0])}" '
            f'material="mat_{link.name}"/>'
            f"{inner}\n{pad}</body>"
        )

    base = (
        f'<geom name="pedestal" type="box" size="{side:.6g} {side:.6g} {max(pedestal_m, 0.01) / 2:.6g}" '
        f'pos="0 0 {max(pedestal_m, 0.01) / 2:.6g}" material="mat_base"/>'
    )
    return base + "".join(body(c, 2) for c in children.get(-1, []))


def _actuators_xml(links, dynamics: dict, kind: str) -> str:
    lines = []
    for i, link in enumerate(links):
        force = dynamics["force"][i]
        if kind == "position":
            rng = link.joint_range or (-4 * math.pi, 4 * math.pi)
            lines.append(
                f'<position name="a_{link.name}" joint="{link.joint_name}" kp="{dynamics["kp"][i]:.6g}" '
                f'kv="{dynamics["kv"][i]:.6g}" ctrlrange="{rng[0]:.6g} {rng[1]:.6g}" '
                f'forcerange="{-force:.6g} {force:.6g}"/>'
            )
        else:
            lines.append(
                f'<motor name="a_{link.name}" joint="{link.joint_name}" ctrlrange="{-force:.6g} {force:.6g}"/>'
            )
    return "\n    ".join(lines)


def _mjcf(
    bodies: str, materials: str, look: dict, gravity: bool, camera: str, effects: CameraEffects, actuators: str
) -> str:
    g = "0 0 -9.81" if gravity else "0 0 0"
    shadow = "true" if look["shadows"] else "false"
    d = look["light_dir"] / np.linalg.norm(look["light_dir"])
    second = (
        f'<light pos="-1 1 3" dir="0.3 -0.3 -1" diffuse="{0.5 * look["diffuse"]:.3g} '
        f'{0.5 * look["diffuse"]:.3g} {0.5 * look["diffuse"]:.3g}" castshadow="false"/>'
        if look["second_light"]
        else ""
    )
    a, dif = look["ambient"], look["diffuse"]
    return f"""<!-- a random mechanism of obik_vision.sim.random_mechanism -->
<mujoco model="random">
  <compiler angle="radian"/>
  <option gravity="{g}" timestep="0.002" integrator="implicitfast"/>
  <visual>
    <global offwidth="1280" offheight="960"/>
    <quality shadowsize="4096"/>
    <map znear="0.01" zfar="50"/>
    <headlight ambient="{a:.3g} {a:.3g} {a:.3g}" diffuse="0.3 0.3 0.3"/>
  </visual>
  <custom>
    <text name="obik_excitation" data="multisine"/>
    <text name="{CAMERA_EFFECTS_TEXT}" data="{effects.as_text()}"/>
  </custom>
  <asset>
    {materials}
  </asset>
  <default>
    <geom contype="0" conaffinity="0" density="{DENSITY:g}"/>
    <joint armature="0.0001"/>
  </default>
  <worldbody>
    <light directional="true" pos="0 0 4" dir="{_f(d)}" diffuse="{dif:.3g} {dif:.3g} {dif:.3g}" castshadow="{shadow}"/>
    {second}
    <geom name="table" type="plane" size="4 4 0.01" material="mat_table"/>
    {camera}
    {bodies}
  </worldbody>
  <actuator>
    {actuators}
  </actuator>
</mujoco>
"""


def _compile(xml: str) -> mujoco.MjModel:
    return mujoco.MjModel.from_xml_string(xml)


# -- sizing and framing from the compiled model ----------------------------------------------


def _configurations(rng: np.random.Generator, links: tuple[Link, ...], n: int) -> np.ndarray:
    """(n, L) joint values spread over the joints' ranges (a full turn where unlimited); row 0
    is the home pose (all zero)."""
    lo = np.array([link.joint_range[0] if link.joint_range else -np.pi for link in links])
    hi = np.array([link.joint_range[1] if link.joint_range else np.pi for link in links])
    q = rng.uniform(lo, hi, size=(n, len(links)))
    q[0] = 0.0
    return q


def _link_geoms(model: mujoco.MjModel, links: tuple[Link, ...]) -> list[int]:
    return [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, link.name) for link in links]


def _corners_world(model: mujoco.MjModel, data: mujoco.MjData, geoms: list[int]) -> np.ndarray:
    """(8 G, 3) corners of the box geoms ``geoms`` in the world, metres (data's current pose)."""
    signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], float)
    out = [(signs * model.geom_size[g]) @ data.geom_xmat[g].reshape(3, 3).T + data.geom_xpos[g] for g in geoms]
    return np.concatenate(out)


def _posed(model: mujoco.MjModel, links: tuple[Link, ...], poses: np.ndarray):
    """Yield an MjData at each of ``poses`` (n, L), kinematics computed."""
    data = mujoco.MjData(model)
    jadr = [model.jnt_qposadr[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, k.joint_name)] for k in links]
    for q in poses:
        data.qpos[:] = 0.0
        data.qpos[jadr] = q
        data.qvel[:] = 0.0
        mujoco.mj_forward(model, data)
        yield data


def _pedestal_height(model: mujoco.MjModel, links: tuple[Link, ...], poses: np.ndarray) -> float:
    """Metres of pedestal under the first joint so that no link dips below the table (z = 0)
    anywhere in ``poses``, 2 cm to spare."""
    geoms = _link_geoms(model, links)
    low = min(float(_corners_world(model, d, geoms)[:, 2].min()) for d in _posed(model, links, poses))
    return max(0.02, 0.02 - low)


def _size_dynamics(model: mujoco.MjModel, links: tuple[Link, ...], poses: np.ndarray) -> dict:
    """Per joint: damping, actuator strength (N m or N) and position-servo gains, from its largest
    inertia and holding force (gravity) over ``poses``.

    Strength: three times the force that swings the joint over half its range (1.5 rad when
    unlimited) at SIZING_HZ against its inertia and damping, or the servo's pull over its whole
    range if more, plus twice its largest holding force, so an excitation has room and gravity
    never wins.
    """
    dofs = [model.jnt_dofadr[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, k.joint_name)] for k in links]
    inertia = np.zeros(len(links))
    hold = np.zeros(len(links))
    full = np.zeros((model.nv, model.nv))
    for d in _posed(model, links, poses):
        mujoco.mj_fullM(model, d, full)
        inertia = np.maximum(inertia, np.diag(full)[dofs])
        hold = np.maximum(hold, np.abs(d.qfrc_bias[dofs]))  # qvel = 0: gravity alone
    omega = 2 * np.pi * SIZING_HZ
    amp = np.array([0.5 * (k.joint_range[1] - k.joint_range[0]) if k.joint_range else 1.5 for k in links])
    damping = 3.0 * inertia  # a time constant of a third of a second
    kp = inertia * (2 * np.pi * SERVO_HZ) ** 2 + 4.0 * hold / np.maximum(amp, 1e-6)
    kv = 1.4 * np.sqrt(kp * inertia)
    # at least what a servo pulls over its whole range: a light slide on a turning arm is
    # loaded by the arm's motion far more than by its own swing
    force = np.maximum(3.0 * amp * (inertia * omega**2 + damping * omega), 2.0 * kp * amp) + 2.0 * hold
    return {"damping": damping, "force": force, "kp": kp, "kv": kv}


def _place_camera(
    rng: np.random.Generator,
    model: mujoco.MjModel,
    links: tuple[Link, ...],
    poses: np.ndarray,
    fill: float,
    width: int,
    height: int,
) -> tuple[str, float, np.ndarray]:
    """The ``<camera>`` element that sees the links at their home pose span ``fill`` of the
    image (the larger side of their bounding box over the image's), their motion over ``poses``
    centred and inside the image (farther where it would leave it); the home span reached, and
    each link's thinner side in pixels at the home pose."""
    geoms = _link_geoms(model, links)
    points = np.concatenate([_corners_world(model, d, geoms) for d in _posed(model, links, poses)])
    home = next(_posed(model, links, poses[:1]))
    at_home = _corners_world(model, home, geoms)
    centres = np.array([home.geom_xpos[g] for g in geoms])
    fovy = float(rng.uniform(35.0, 70.0))
    intr = intrinsics_from_fovy(fovy, width, height)
    azimuth, elevation = rng.uniform(-np.pi, np.pi), np.radians(rng.uniform(15.0, 70.0))
    back = np.array([np.cos(elevation) * np.cos(azimuth), np.cos(elevation) * np.sin(azimuth), np.sin(elevation)])
    x = np.cross([0.0, 0.0, 1.0], back)
    x /= np.linalg.norm(x)
    y = np.cross(back, x)
    R_world_from_cv = np.stack([x, -y, -back], axis=1)  # OpenCV axes: x right, y down, z forward
    target = 0.5 * (points.min(axis=0) + points.max(axis=0))
    span = float(np.ptp(points, axis=0).max())
    distance = span / (2 * fill * np.tan(np.radians(fovy) / 2)) + span

    def spans(pts: np.ndarray, pos: np.ndarray):
        uv = intr.project((pts - pos) @ R_world_from_cv)
        lo, hi = uv.min(axis=0), uv.max(axis=0)
        return max((hi[0] - lo[0]) / width, (hi[1] - lo[1]) / height), lo, hi

    for _ in range(12):  # the image size goes as 1/distance: a few fixed-point steps, recentring
        pos = target + distance * back
        cam = (points - pos) @ R_world_from_cv
        if cam[:, 2].min() < 0.05 * distance:
            distance *= 1.5
            continue
        swept, lo, hi = spans(points, pos)
        shift = 0.5 * (lo + hi) - np.array([intr.cx, intr.cy])
        target = target + R_world_from_cv[:, :2] @ (shift * np.median(cam[:, 2]) / intr.fx)
        distance *= max(spans(at_home, pos)[0] / fill, swept / 0.96)
    # the last step may have come too near: nothing of the motion at or behind the camera
    while (((points - (target + distance * back)) @ R_world_from_cv)[:, 2] < 0.05 * distance).any():
        distance *= 1.5
    pos = target + distance * back
    depth = (centres - pos) @ R_world_from_cv[:, 2]
    widths = np.array([min(k.width_m, k.thickness_m) for k in links]) * intr.fx / depth
    element = f'<camera name="obik_camera" pos="{_f(pos)}" xyaxes="{_f(x)} {_f(y)}" fovy="{fovy:.4g}"/>'
    return element, spans(at_home, pos)[0], widths
