"""Scene composition with dm_control's PyMJCF: table, board, two Kinova Jaco arms, knife, tongs,
the held vegetable, a pool of slice bodies and the cameras. Builds and compiles; never steps.

World frame: z up, the board's top at ``BOARD_TOP_Z``. The vegetable lies along +x with its held
end inside the tongs of the holding arm (on the -x side) and its free end, where the cutting arm's
knife works, at ``FREE_END_X`` for every uncut vegetable (the holding arm places it there; its
pose is solved per episode), so cuts and slices always happen in the same part of the image. The
side camera looks from the front (-y), three-quarters from the cutting side, framed per vegetable
kind (``SIDE_CAMERA_FRAMING``).

Geometry that changes during an episode (the held piece shrinking, slices appearing) is made of
primitives sized at run time (``physics.py``, ``slices.py``): meshes cannot be resized in MuJoCo.

Collision groups (``contype``/``conaffinity`` bits): 1 = static scene (board, table, held piece,
tongs), 2 = slices, 4 = knife blade, 8 = slices at rest (``resting.py`` freezes a settled slice:
it then touches only moving slices). Slices touch the scene and each other; the blade touches only
the held piece (its touch sensor finds the end) -- it passes through fallen slices, which a real
knife would push aside. The arms do not collide: they move on planned paths away from everything.

MuJoCo's sleeping is on: trees at rest (parked pool bodies, frozen slices) drop out of the
pipeline until something touches them. Sleeping skips static bodies after ``mj_resetData``, so
everything moved at run time is either in a moving tree or a mocap body: the held piece is a mocap
body (moved through ``data.mocap_pos``), and the side camera, a static element posed per episode,
is set before ``mj_resetData``.
"""

from __future__ import annotations

import functools
import warnings
from dataclasses import dataclass

import mujoco
import numpy as np

with warnings.catch_warnings():
    # dm_control imports glfw, which warns when there is no display; we never use glfw.
    warnings.simplefilter("ignore")
    from dm_control import mjcf
    from dm_control.entities.manipulators import kinova

TIMESTEP_S = 0.005
BOARD_TOP_Z = 0.02
BOARD_HALF_SIZE = (0.24, 0.13, 0.01)
BOARD_CENTER_X = 0.02
FREE_END_X = 0.02
NUM_HELD_SEGMENTS = 40
NUM_SLICE_POOL = 24  # = the episode's step limit; parked pool bodies sleep (MuJoCo), so they cost ~nothing
SLICE_SKIN_SEGMENTS = 3
# Collision bits of a slice's collider: moving (it touches the scene, moving and resting slices)
# and resting (frozen by resting.py: it touches only moving slices; the board and its resting
# neighbours carried only its weight, which a frozen slice no longer has).
SLICE_CONTYPE, SLICE_CONAFFINITY = 2, 3 | 8
RESTING_SLICE_CONTYPE, RESTING_SLICE_CONAFFINITY = 8, 0
CUT_FACE_THICKNESS_M = 0.001  # flesh-coloured disc that shows a cut face

CUTTING_ARM_BASE = (0.30, 0.36, 0.0)
HOLDING_ARM_BASE = (-0.30, 0.36, 0.0)

# Knife, in the wrist-site frame (+z points out of the wrist, down when the knife hangs).
KNIFE_EDGE_OFFSET_M = 0.16  # wrist site to the middle of the cutting edge
BLADE_HALF_SIZE = (0.0008, 0.055, 0.03)  # (thickness, edge length, height) / 2
# Tongs, in the wrist-site frame.
TONGS_GRIP_OFFSET_M = 0.15  # wrist site to the middle of the jaws
JAW_HALF_SIZE = (0.015, 0.002, 0.035)

GROUP_SCENE = 0
GROUP_ARM_MESH = 1
GROUP_ARM_PRIMITIVE = 2
GROUP_SITES = 4
GROUP_HIDDEN = 5

SKIN_SLAB_QUAT = (np.sqrt(0.5), 0.0, np.sqrt(0.5), 0.0)  # cylinder axis (local z) -> world x
PARK_Z = -1.0  # slice bodies wait below the table, spread out so they never touch


SIDE_CAMERA_POS = (0.14, -0.36, 0.24)


@dataclass(frozen=True)
class CameraFraming:
    """Where the side camera looks (``target``) and how wide (vertical ``fovy`` in degrees)."""

    target: tuple[float, float, float]
    fovy: float


# The side camera stays at SIDE_CAMERA_POS and frames the workpiece like a camera operator
# zooming on it: per vegetable kind, the view is the smallest square that holds the held piece
# and the fallen slices of 99 % of the default dataset's images (measured from its label maps with
# a wide 40-degree view; the tongs end of the longest cucumbers may leave the frame). A fixed
# wide view left a tomato ~50 px across at 128 px, and a thin tomato slice's skin band ~2 px.
SIDE_CAMERA_FRAMING: dict[str, CameraFraming] = {
    "cucumber": CameraFraming(target=(-0.0607, -0.0395, 0.04), fovy=27.2),
    "tomato": CameraFraming(target=(-0.0082, -0.037, 0.04), fovy=18.4),
}


def side_camera_pose(vegetable: str) -> tuple[np.ndarray, np.ndarray, float]:
    """Position, orientation quaternion (w, x, y, z) and fovy of the side camera for ``vegetable``."""
    framing = SIDE_CAMERA_FRAMING[vegetable]
    x_axis, y_axis = np.reshape(_look_at(SIDE_CAMERA_POS, framing.target), (2, 3))
    rot = np.column_stack([x_axis, y_axis, np.cross(x_axis, y_axis)])  # camera looks along its -z
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, rot.ravel())
    return np.array(SIDE_CAMERA_POS), quat, framing.fovy


def _look_at(pos: tuple[float, float, float], target: tuple[float, float, float]) -> list[float]:
    """MJCF ``xyaxes`` of a camera at ``pos`` looking at ``target`` with the world's z up."""
    forward = np.asarray(target, dtype=float) - np.asarray(pos, dtype=float)
    forward /= np.linalg.norm(forward)
    right = np.cross(forward, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, forward)
    return [*right, *up]


def slice_park_position(index: int) -> tuple[float, float, float]:
    """Where pool body ``index`` waits while unused."""
    return (-0.8 + 0.05 * index, 0.0, PARK_Z)


@dataclass(frozen=True)
class SceneNames:
    """Names of the elements ``physics.py`` looks up (after PyMJCF's ``model/`` prefixes)."""

    cutting_joints: tuple[str, ...]
    holding_joints: tuple[str, ...]
    cutting_actuators: tuple[str, ...]
    holding_actuators: tuple[str, ...]
    knife_mount_body: str = "cutting_arm/knife/blade_mount"
    blade_geom: str = "cutting_arm/knife/blade"
    tool_site: str = "cutting_arm/knife/tool"
    edge_site: str = "cutting_arm/knife/edge"
    touch_sensor: str = "cutting_arm/knife/blade_touch"
    tongs_body: str = "holding_arm/tongs/tongs"
    tongs_grip_site: str = "holding_arm/tongs/grip"
    jaw_geoms: tuple[str, str] = ("holding_arm/tongs/jaw_left", "holding_arm/tongs/jaw_right")
    held_body: str = "held_piece"
    board_surface_geom: str = "board_surface"
    held_cut_face_geom: str = "held_cut_face"
    side_camera: str = "side"
    cutting_camera: str = "cutting_arm/knife/wrist_camera"
    holding_camera: str = "holding_arm/tongs/wrist_camera"


def held_segment_name(i: int) -> str:
    return f"held_skin_{i}"


def slice_body_name(i: int) -> str:
    return f"slice_{i}"


def slice_geom_names(i: int) -> tuple[str, ...]:
    """Skin segments, the two cut faces (toward the held end, toward the free end), the collider."""
    skins = tuple(f"slice_{i}_skin_{k}" for k in range(SLICE_SKIN_SEGMENTS))
    return skins + (f"slice_{i}_face_inner", f"slice_{i}_face_outer", f"slice_{i}_collider")


def _build_knife() -> mjcf.RootElement:
    knife = mjcf.RootElement(model="knife")
    # The controller's belief of where the edge is: fixed to the wrist, never moved by mount errors.
    knife.worldbody.add("site", name="tool", pos=[0, 0, KNIFE_EDGE_OFFSET_M], size=[0.004], group=GROUP_SITES)
    knife.worldbody.add(
        # Looks down past the blade toward -x (the vegetable); axes in this hanging frame.
        "camera",
        name="wrist_camera",
        pos=[0.06, 0.0, 0.02],
        xyaxes=[0, -1, 0, -0.894, 0, -0.447],
        fovy=70,
    )
    mount = knife.worldbody.add("body", name="blade_mount", gravcomp=1)
    blade_center_z = KNIFE_EDGE_OFFSET_M - BLADE_HALF_SIZE[2]
    mount.add(
        "geom",
        name="holder",
        type="box",
        size=[0.012, 0.015, 0.045],
        pos=[0, 0.045, 0.055],
        rgba=[0.15, 0.15, 0.18, 1],
        contype=0,
        conaffinity=0,
        mass=0.2,
        group=GROUP_SCENE,
    )
    mount.add(
        "geom",
        name="handle",
        type="box",
        size=[0.008, 0.012, 0.01],
        pos=[0, 0.045, blade_center_z - 0.02],
        rgba=[0.25, 0.15, 0.08, 1],
        contype=0,
        conaffinity=0,
        mass=0.05,
        group=GROUP_SCENE,
    )
    mount.add(
        "geom",
        name="blade",
        type="box",
        size=list(BLADE_HALF_SIZE),
        pos=[0, 0, blade_center_z],
        rgba=[0.78, 0.8, 0.84, 1],
        contype=4,
        conaffinity=0,
        mass=0.1,
        group=GROUP_SCENE,
        solref=[0.004, 1],
        solimp=[0.95, 0.99, 0.001],
    )
    touch = mount.add(
        "site",
        name="blade_touch",
        type="box",
        size=[BLADE_HALF_SIZE[0] + 0.002, BLADE_HALF_SIZE[1] + 0.002, BLADE_HALF_SIZE[2] + 0.002],
        pos=[0, 0, blade_center_z],
        group=GROUP_SITES,
        rgba=[1, 0, 0, 0.2],
    )
    mount.add("site", name="edge", pos=[0, 0, KNIFE_EDGE_OFFSET_M], size=[0.003], group=GROUP_SITES)
    knife.sensor.add("touch", name="blade_touch", site=touch)
    return knife


def _build_tongs() -> mjcf.RootElement:
    tongs = mjcf.RootElement(model="tongs")
    body = tongs.worldbody.add("body", name="tongs", gravcomp=1)
    body.add("site", name="grip", pos=[0, 0, TONGS_GRIP_OFFSET_M], size=[0.004], group=GROUP_SITES)
    body.add(
        # Looks down past the jaws toward +x (the cutting zone).
        "camera",
        name="wrist_camera",
        pos=[-0.06, 0.0, 0.02],
        xyaxes=[0, 1, 0, 0.857, 0, -0.514],
        fovy=70,
    )
    metal = [0.55, 0.56, 0.6, 1]
    body.add(
        "geom",
        name="bridge",
        type="box",
        size=[0.012, 0.04, 0.008],
        pos=[0, 0, 0.06],
        rgba=metal,
        contype=0,
        conaffinity=0,
        mass=0.05,
        group=GROUP_SCENE,
    )
    for side, name in ((1.0, "jaw_left"), (-1.0, "jaw_right")):
        # y position and x size are set per episode to the vegetable's width (physics.py).
        body.add(
            "geom",
            name=name,
            type="box",
            size=list(JAW_HALF_SIZE),
            pos=[0, side * 0.03, TONGS_GRIP_OFFSET_M],
            rgba=metal,
            contype=1,
            conaffinity=2,
            mass=0.02,
            group=GROUP_SCENE,
        )
        body.add(
            "geom",
            name=f"{name}_arm",
            type="capsule",
            fromto=[0, side * 0.03, 0.06, 0, side * 0.03, 0.12],
            size=[0.003],
            rgba=metal,
            contype=0,
            conaffinity=0,
            mass=0.01,
            group=GROUP_SCENE,
        )
    return tongs


@functools.lru_cache(maxsize=1)
def _arm_mesh_boxes() -> dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """For each Jaco mesh geom: (pos, quat, half-size) of its bounding box in its body frame."""
    arm = kinova.JacoArm()
    model = mujoco.MjModel.from_xml_string(arm.mjcf_model.to_xml_string(), arm.mjcf_model.get_assets())
    boxes = {}
    for g in range(model.ngeom):
        if model.geom_type[g] != mujoco.mjtGeom.mjGEOM_MESH:
            continue
        name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, g)
        rot = np.zeros(9)
        mujoco.mju_quat2Mat(rot, model.geom_quat[g])
        center = model.geom_pos[g] + rot.reshape(3, 3) @ model.geom_aabb[g, :3]
        boxes[name] = (center, model.geom_quat[g].copy(), model.geom_aabb[g, 3:].copy())
    return boxes


def _add_primitive_arm_visuals(arm: kinova.JacoArm) -> None:
    """Adds capsule/box stand-ins for each mesh, in the same poses, visual only.

    Software GL spends most of a small frame on the Jaco meshes; these primitives give the same
    silhouette for a fraction of the cost (``arm_visual="primitive"``).
    """
    boxes = _arm_mesh_boxes()
    for geom in arm.mjcf_model.find_all("geom"):
        if geom.mesh is None:
            continue
        center, quat, half = boxes[geom.name]
        axis = int(np.argmax(half))
        common = dict(
            pos=center,
            contype=0,
            conaffinity=0,
            mass=0,
            group=GROUP_ARM_PRIMITIVE,
            rgba=[0.12, 0.12, 0.13, 1],
            name=f"{geom.name}_primitive",
        )
        others = [half[i] for i in range(3) if i != axis]
        if half[axis] > 1.5 * max(others):
            # Capsule along the box's longest axis: rotate local z onto that axis.
            rot: np.ndarray = np.zeros(9)  # flat for mju_quat2Mat, then (3, 3)
            mujoco.mju_quat2Mat(rot, quat)
            rot = rot.reshape(3, 3)
            direction = rot[:, axis] * (half[axis] - float(np.mean(others)))
            geom.parent.add(
                "geom",
                type="capsule",
                size=[float(np.mean(others))],
                fromto=np.concatenate([center - direction, center + direction]),
                **{k: v for k, v in common.items() if k != "pos"},
            )
        else:
            geom.parent.add("geom", type="box", size=half, quat=quat, **common)


def _prepare_arm(name: str) -> kinova.JacoArm:
    arm = kinova.JacoArm(name=name)
    _add_primitive_arm_visuals(arm)
    for geom in arm.mjcf_model.find_all("geom"):
        geom.contype = 0
        geom.conaffinity = 0
        if geom.mesh is not None:
            geom.group = GROUP_ARM_MESH
        elif geom.group is None:
            geom.group = GROUP_ARM_PRIMITIVE if geom.name.endswith("_primitive") else GROUP_ARM_MESH
    for body in arm.mjcf_model.find_all("body"):
        body.gravcomp = 1  # the real Jaco's firmware compensates gravity; our servo does not have to
    return arm


def build_mjcf() -> tuple[mjcf.RootElement, SceneNames]:
    """Composes the slicing scene as a PyMJCF model.

    Returns:
        The root element and the names of the elements the physics layer needs.
    """
    root = mjcf.RootElement(model="slice_vegetable")
    root.compiler.angle = "radian"
    root.option.timestep = TIMESTEP_S
    root.option.integrator = "implicitfast"
    root.option.cone = "elliptic"
    root.option.flag.multiccd = "enable"  # several contacts between touching slices, not one
    # The arena holds contacts and constraints: a board of 24 moving slices used 0.3 MB (measured),
    # MuJoCo's default is 23 MB, which an MjData copy (EnvSnapshot) has to allocate.
    root.size.memory = "4M"
    # Software GL (llvmpipe) cost, measured at 64 px: shadows ~50 ms, 4x multisampling ~15 ms and
    # MuJoCo's default 28x16 cylinder/sphere tessellation ~4 ms per frame; this keeps a frame ~2 ms.
    # Two stacks instead of four: the same pixels (at most 1 grey level in a few pixels, measured on
    # a board of 18 slices at 64 px) for 1.1 ms less a frame there; one stack drops cylinder caps.
    root.visual.quality.shadowsize = 0
    root.visual.quality.offsamples = 0
    root.visual.quality.numslices = 20
    root.visual.quality.numstacks = 2
    root.visual.map.znear = 0.01
    getattr(root.visual, "global").offwidth = 512
    getattr(root.visual, "global").offheight = 512
    root.visual.headlight.ambient = [0.35, 0.35, 0.35]
    root.visual.headlight.diffuse = [0.45, 0.45, 0.45]

    root.asset.add("texture", name="wood", type="2d", builtin="flat", rgb1=[0.72, 0.55, 0.36], width=8, height=8)
    root.asset.add("material", name="board", texture="wood", rgba=[0.85, 0.66, 0.45, 1])
    root.asset.add("material", name="table", rgba=[0.82, 0.82, 0.8, 1])

    wb = root.worldbody
    wb.add(
        "light",
        name="top",
        pos=[0, -0.2, 1.2],
        dir=[0, 0.15, -1],
        directional=True,
        castshadow=False,
        diffuse=[0.55, 0.55, 0.55],
    )
    # A key light from the cutting side: cut faces (normal +x) stand vertical and the top light
    # grazes them, which left a standing slice's faces as dark as its skin.
    wb.add(
        "light",
        name="cutting_side",
        pos=[0.6, -0.3, 0.4],
        dir=[-0.8, 0.35, -0.45],
        directional=True,
        castshadow=False,
        diffuse=[0.45, 0.45, 0.45],
    )
    wb.add(
        "geom",
        name="table",
        type="box",
        size=[0.7, 0.55, 0.02],
        pos=[0, 0.15, -0.02],
        material="table",
        contype=0,
        conaffinity=0,
        group=GROUP_SCENE,
    )
    wb.add(
        "geom",
        name="board",
        type="box",
        size=list(BOARD_HALF_SIZE),
        pos=[BOARD_CENTER_X, 0, BOARD_TOP_Z - BOARD_HALF_SIZE[2]],
        material="board",
        contype=0,
        conaffinity=0,
        group=GROUP_SCENE,
    )
    # The board's top as a collision plane: MuJoCo's plane-cylinder contact is analytic and gives
    # several points, so slices rest flat instead of rocking on one general-convex contact.
    wb.add(
        "geom",
        name="board_surface",
        type="plane",
        size=[BOARD_HALF_SIZE[0], BOARD_HALF_SIZE[1], 0.01],
        pos=[BOARD_CENTER_X, 0, BOARD_TOP_Z],
        contype=1,
        conaffinity=2,
        friction=[0.8, 0.01, 0.001],
        group=GROUP_HIDDEN,
        rgba=[0, 0, 0, 0],
    )
    # Compiled with the cucumber framing; physics.set_vegetable switches it per episode.
    default_view = SIDE_CAMERA_FRAMING["cucumber"]
    wb.add(
        "camera",
        name="side",
        pos=SIDE_CAMERA_POS,
        xyaxes=_look_at(SIDE_CAMERA_POS, default_view.target),
        fovy=default_view.fovy,
    )

    # A mocap body: the tongs move it (pull-back) and sleeping would freeze a static body's pose.
    held = wb.add("body", name="held_piece", mocap=True, pos=[FREE_END_X - 0.2, 0, BOARD_TOP_Z + 0.02])
    for i in range(NUM_HELD_SEGMENTS):
        held.add(
            "geom",
            name=held_segment_name(i),
            type="cylinder",
            size=[0.01, 0.002],
            quat=SKIN_SLAB_QUAT,
            contype=1,
            conaffinity=6,
            group=GROUP_SCENE,
            rgba=[0.2, 0.4, 0.1, 1],
        )
    held.add(
        "geom",
        name="held_cut_face",
        type="cylinder",
        size=[0.01, CUT_FACE_THICKNESS_M / 2],
        quat=SKIN_SLAB_QUAT,
        contype=1,
        conaffinity=6,
        group=GROUP_SCENE,
        rgba=[0.8, 0.9, 0.6, 0],
    )

    for i in range(NUM_SLICE_POOL):
        body = wb.add("body", name=slice_body_name(i), pos=slice_park_position(i), gravcomp=1)
        body.add("freejoint", name=f"slice_{i}_free")  # damping is set per slice (physics.spawn_slice)
        *visual, collider = slice_geom_names(i)
        for gname in visual:
            body.add(
                "geom",
                name=gname,
                type="cylinder",
                size=[0.01, 0.001],
                quat=SKIN_SLAB_QUAT,
                contype=0,
                conaffinity=0,
                mass=0.001,
                group=GROUP_SCENE,
                rgba=[0.2, 0.4, 0.1, 1],
            )
        # One collision cylinder per slice, bounding its visual stack: every extra geom on the
        # board or against a neighbour multiplies the contacts, and the constraint solver's cost.
        body.add(
            "geom",
            name=collider,
            type="cylinder",
            size=[0.01, 0.001],
            quat=SKIN_SLAB_QUAT,
            contype=SLICE_CONTYPE,
            conaffinity=SLICE_CONAFFINITY,
            condim=3,
            friction=[0.6, 0.005, 0.0001],
            mass=0.001,
            group=GROUP_HIDDEN,
        )

    cutting_arm = _prepare_arm("cutting_arm")
    cutting_arm.wrist_site.attach(_build_knife())
    root.worldbody.add("site", name="cutting_arm_base", pos=CUTTING_ARM_BASE, group=GROUP_SITES).attach(
        cutting_arm.mjcf_model
    )
    holding_arm = _prepare_arm("holding_arm")
    holding_arm.wrist_site.attach(_build_tongs())
    root.worldbody.add("site", name="holding_arm_base", pos=HOLDING_ARM_BASE, group=GROUP_SITES).attach(
        holding_arm.mjcf_model
    )
    names = SceneNames(
        cutting_joints=tuple(f"cutting_arm/{j.name}" for j in cutting_arm.joints),
        holding_joints=tuple(f"holding_arm/{j.name}" for j in holding_arm.joints),
        cutting_actuators=tuple(f"cutting_arm/{a.name}" for a in cutting_arm.actuators),
        holding_actuators=tuple(f"holding_arm/{a.name}" for a in holding_arm.actuators),
    )
    return root, names


def compile_scene() -> tuple[mujoco.MjModel, SceneNames]:
    """Builds the PyMJCF scene and compiles it to an ``MjModel``."""
    root, names = build_mjcf()
    model = mujoco.MjModel.from_xml_string(root.to_xml_string(), root.get_assets())
    # dm_control's Jaco files switch MuJoCo's native convex collider off (libccd instead), and
    # PyMJCF refuses a conflicting value at merge time. libccd's box-cylinder distances are off by
    # millimetres, which the knife's contact search cannot afford: switch the native one back on.
    model.opt.disableflags &= ~int(mujoco.mjtDisableBit.mjDSBL_NATIVECCD)
    # Sleeping (see the module docstring). Set before any MjData is made: MuJoCo computes static
    # elements only when the flag is on at initialisation.
    model.opt.enableflags |= int(mujoco.mjtEnableBit.mjENBL_SLEEP)
    return model, names
