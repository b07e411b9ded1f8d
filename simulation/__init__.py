"""MuJoCo simulation of the YuMi beside a human partner: scene, stepping, rendering, playback.

Every command goes through :class:`robot.safety.SafetyFilter` inside :class:`YumiSim`.
"""
import os

os.environ.setdefault("MUJOCO_GL", "egl")  # head-less default; must precede the first mujoco import

from .interact import interact
from .playback import play
from robot.placement import HumanPlacement, fit_placement

from .scene import Scene, build_scene, set_human
from .sim import YumiSim

__all__ = ["HumanPlacement", "Scene", "YumiSim", "build_scene", "fit_placement", "interact", "play", "set_human"]
