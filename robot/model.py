"""The YuMi model file and the facts it declares.

``MODEL_PATH`` is the one MJCF file both engines load (MuJoCo directly, Pinocchio through
``buildModelFromMJCF``). :func:`facts` reads the right arm's joint ranges, the soft limits,
the maximum speeds and the home pose from that file, so no number is written twice.
All arrays are ``(7,)`` in chain order (ABB axes 1, 2, 7, 3, 4, 5, 6).
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np

MODEL_PATH = Path(__file__).resolve().parent / "assets" / "yumi.xml"
#: Right-arm joints in chain order; the same order as the recordings' robot columns.
RIGHT_ARM_JOINTS = tuple(f"yumi_r_joint_{a}" for a in (1, 2, 7, 3, 4, 5, 6))
LEFT_ARM_JOINTS = tuple(f"yumi_l_joint_{a}" for a in (1, 2, 7, 3, 4, 5, 6))
ABB_AXES = (1, 2, 7, 3, 4, 5, 6)
TOOL_SITE = "r_tool"        # the flange origin, logged by the controller as R-CART1..3
TCP_SITE = "r_tcp"          # gripper tool-centre point, 0.13 m along the gripper's z
BASE_BODY = "yumi_body"     # the controller's base frame
BASE_HEIGHT = 0.1           # world -> base, metres along z


@dataclass(frozen=True)
class YumiFacts:
    """Right-arm limits and poses, ``(7,)`` arrays in chain order (rad, rad/s)."""

    lower: np.ndarray
    upper: np.ndarray
    soft_lower: np.ndarray
    soft_upper: np.ndarray
    max_speed: np.ndarray
    home: np.ndarray


@lru_cache(maxsize=1)
def facts() -> YumiFacts:
    """Read the limits from :data:`MODEL_PATH` (joint ranges and its ``<custom>`` numerics)."""
    import mujoco

    m = mujoco.MjModel.from_xml_path(str(MODEL_PATH))
    rng = np.array([m.jnt_range[m.joint(j).id] for j in RIGHT_ARM_JOINTS])

    def numeric(name: str) -> np.ndarray:
        nid = m.numeric(name).id
        adr, size = m.numeric_adr[nid], m.numeric_size[nid]
        return np.array(m.numeric_data[adr:adr + size], dtype=float)

    out = YumiFacts(lower=rng[:, 0].copy(), upper=rng[:, 1].copy(), soft_lower=numeric("soft_lower"),
                    soft_upper=numeric("soft_upper"), max_speed=numeric("max_speed"), home=numeric("home"))
    for f in ("lower", "upper", "soft_lower", "soft_upper", "max_speed", "home"):
        getattr(out, f).setflags(write=False)
    return out


TURN = 2.0 * np.pi


def full_turn_joints(f: YumiFacts | None = None) -> np.ndarray:
    """``(7,)`` bool: the joints whose range spans more than one full turn (ABB axes 4 and 6,
    +-290 and +-229 deg). Such a joint reaches the same link pose at two angles a turn apart
    (``q`` and ``q +- 2 pi``): two *windings* of one configuration, which a distance between
    joint vectors should not tell apart."""
    f = f or facts()
    return (f.upper - f.lower) > TURN


def turn_difference(a: np.ndarray, b: np.ndarray, turns: np.ndarray | None = None) -> np.ndarray:
    """``a - b`` (``(..., 7)`` rad) with the differences of the ``turns`` joints (default
    :func:`full_turn_joints`) taken modulo a full turn, into ``[-pi, pi)``: the difference of the
    two configurations, whichever winding each is in."""
    d = np.asarray(a, float) - np.asarray(b, float)
    turns = full_turn_joints() if turns is None else np.asarray(turns, bool)
    d[..., turns] = (d[..., turns] + np.pi) % TURN - np.pi
    return d


def winding_offset(q0: np.ndarray, home: np.ndarray, turns: np.ndarray | None = None) -> np.ndarray:
    """``(7,)`` rad, whole turns: what to add to a trajectory that starts at ``q0`` so that its
    joints that turn more than once (:func:`full_turn_joints`) start in the winding nearest
    ``home`` (``q0 + offset`` within half a turn of ``home`` on those joints; 0 on the others).
    Added to every frame, it changes no link pose and keeps the trajectory continuous."""
    turns = full_turn_joints() if turns is None else np.asarray(turns, bool)
    k = np.round((np.asarray(home, float) - np.asarray(q0, float)) / TURN)
    return np.where(turns, k * TURN, 0.0)
