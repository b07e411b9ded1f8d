"""The MuJoCo scene: the YuMi (from ``robot/assets/yumi.xml``) on a table, and a human partner.

The partner's right arm is drawn as mocap bodies (shoulder and elbow spheres, upper-arm
and forearm capsules, a hand sphere) with a torso and head for context. Human points
arrive in the recording's frame (the person's body frame: x forward, y left, z up, relative
to the shoulder at the trial's first frame) and are placed facing the robot by a
:class:`HumanPlacement`: a half turn about z and the shoulder's position in the robot's
base frame.

The placement (:class:`robot.placement.HumanPlacement`) is fitted on the real recordings.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import mujoco
import numpy as np

from robot.model import BASE_HEIGHT, MODEL_PATH
from robot.placement import HumanPlacement

#: Fixed cameras (world frame, m): both look at the space between robot and person.
CAMERAS = {"side": (0.45, -1.9, 1.0), "robot_left": (0.1, 1.7, 1.2), "overview": (1.0, 1.5, 1.5)}


def _look_at(pos: np.ndarray, target: np.ndarray) -> list:
    """MJCF ``xyaxes`` of a camera at ``pos`` looking at ``target`` with z up."""
    fwd = target - pos
    fwd /= np.linalg.norm(fwd)
    x = np.cross(fwd, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    y = np.cross(x, fwd)
    return [*x.tolist(), *y.tolist()]


@dataclass
class Scene:
    model: mujoco.MjModel
    data: mujoco.MjData
    qpos_adr: np.ndarray            # (7,) right-arm qpos addresses, chain order
    qvel_adr: np.ndarray
    act_ids: np.ndarray             # (7,) right-arm actuators
    mocap: dict = field(default_factory=dict)   # name -> mocap index
    tool_site: int = -1
    has_human: bool = False


def _add_human(spec: mujoco.MjSpec, placement: HumanPlacement):
    skin, shirt = [0.87, 0.70, 0.58, 1.0], [0.2, 0.35, 0.65, 1.0]
    wb = spec.worldbody
    for name, gtype, size, rgba in (
            ("h_shoulder", mujoco.mjtGeom.mjGEOM_SPHERE, [0.045, 0, 0], shirt),
            ("h_elbow", mujoco.mjtGeom.mjGEOM_SPHERE, [0.04, 0, 0], shirt),
            ("h_hand", mujoco.mjtGeom.mjGEOM_SPHERE, [0.045, 0, 0], skin),
            ("h_upper_arm", mujoco.mjtGeom.mjGEOM_CAPSULE, [0.04, 0.1, 0], shirt),
            ("h_forearm", mujoco.mjtGeom.mjGEOM_CAPSULE, [0.035, 0.1, 0], skin)):
        b = wb.add_body(name=name, mocap=True, pos=[0, 0, -5])
        b.add_geom(name=name + "_geom", type=gtype, size=size, rgba=rgba, contype=0, conaffinity=0)
    # torso and head, fixed: the shoulder sits at the torso's right top corner
    R = placement.rotation()
    s = np.asarray(placement.shoulder_m) + np.array([0, 0, BASE_HEIGHT])
    torso_c = s + R @ np.array([0.02, 0.16, -0.26])
    torso = wb.add_body(name="h_torso", pos=torso_c.tolist(), quat=[np.cos(placement.yaw_rad / 2), 0, 0,
                                                                      np.sin(placement.yaw_rad / 2)])
    torso.add_geom(type=mujoco.mjtGeom.mjGEOM_BOX, size=[0.1, 0.16, 0.27], rgba=shirt, contype=0, conaffinity=0)
    torso.add_geom(type=mujoco.mjtGeom.mjGEOM_CAPSULE, pos=[0, 0, 0.31], size=[0.04, 0.03, 0], rgba=skin,
                   contype=0, conaffinity=0)
    torso.add_geom(type=mujoco.mjtGeom.mjGEOM_SPHERE, pos=[0, 0, 0.44], size=[0.095, 0, 0], rgba=skin,
                   contype=0, conaffinity=0)


def build_scene(*, human: bool = True, placement: HumanPlacement | None = None) -> Scene:
    """Compile the robot, a table, lights, a camera and (optionally) the human partner."""
    spec = mujoco.MjSpec.from_file(str(MODEL_PATH))
    wb = spec.worldbody
    wb.add_light(pos=[0.8, -1.0, 2.5], dir=[-0.3, 0.4, -1.0], diffuse=[0.7, 0.7, 0.7])
    wb.add_light(pos=[-0.5, 1.0, 2.5], dir=[0.2, -0.4, -1.0], diffuse=[0.4, 0.4, 0.4])
    wb.add_geom(name="floor", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[3, 3, 0.05], pos=[0, 0, -0.9],
                rgba=[0.55, 0.55, 0.5, 1], contype=0, conaffinity=0)
    wb.add_geom(name="table", type=mujoco.mjtGeom.mjGEOM_BOX, size=[0.35, 0.45, 0.45], pos=[0.05, 0, -0.45],
                rgba=[0.45, 0.33, 0.22, 1], contype=0, conaffinity=0)
    look = np.array([0.4, -0.1, 0.45])
    for name, pos in CAMERAS.items():
        wb.add_camera(name=name, pos=list(pos), xyaxes=_look_at(np.asarray(pos, float), look))
    placement = placement or HumanPlacement()
    if human:
        _add_human(spec, placement)
    model = spec.compile()
    data = mujoco.MjData(model)
    from robot.model import RIGHT_ARM_JOINTS
    jids = [model.joint(j).id for j in RIGHT_ARM_JOINTS]
    acts = [model.actuator("act_r_" + j.rsplit("_", 1)[1]).id for j in RIGHT_ARM_JOINTS]
    mocap = {}
    if human:
        for name in ("h_shoulder", "h_elbow", "h_hand", "h_upper_arm", "h_forearm"):
            mocap[name] = int(model.body_mocapid[model.body(name).id])
    return Scene(model=model, data=data, qpos_adr=np.array([model.jnt_qposadr[j] for j in jids]),
                 qvel_adr=np.array([model.jnt_dofadr[j] for j in jids]), act_ids=np.array(acts), mocap=mocap,
                 tool_site=model.site("r_tool").id, has_human=human)


def _segment_quat(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Quaternion (w, x, y, z) turning the z axis onto ``b - a``."""
    d = b - a
    n = np.linalg.norm(d)
    if n < 1e-9:
        return np.array([1.0, 0, 0, 0])
    z = d / n
    q = np.zeros(4)
    mujoco.mju_quatZ2Vec(q, z)
    return q


def set_human(scene: Scene, points: np.ndarray, *, half_lengths: dict | None = None):
    """Place the mocap arm at ``(3, 3)`` shoulder/elbow/wrist points (robot base frame)."""
    if not scene.has_human:
        return
    off = np.array([0.0, 0.0, BASE_HEIGHT])
    S, E, W = (np.asarray(p, float) + off for p in points)
    d = scene.data
    d.mocap_pos[scene.mocap["h_shoulder"]] = S
    d.mocap_pos[scene.mocap["h_elbow"]] = E
    d.mocap_pos[scene.mocap["h_hand"]] = W
    for name, a, b in (("h_upper_arm", S, E), ("h_forearm", E, W)):
        d.mocap_pos[scene.mocap[name]] = 0.5 * (a + b)
        d.mocap_quat[scene.mocap[name]] = _segment_quat(a, b)
    if half_lengths:
        for name, hl in half_lengths.items():
            g = scene.model.geom(name + "_geom").id
            scene.model.geom_size[g, 1] = max(float(hl), 1e-3)


def human_half_lengths(points: np.ndarray) -> dict:
    """Mean half segment lengths of ``(T, 3, 3)`` points, for the capsules."""
    ua = np.linalg.norm(points[:, 1] - points[:, 0], axis=1).mean() / 2
    fa = np.linalg.norm(points[:, 2] - points[:, 1], axis=1).mean() / 2
    return {"h_upper_arm": ua, "h_forearm": fa}
