"""The simulated YuMi beside a human partner, and the closed loop in which it answers them.

* :mod:`.scene`, :mod:`.sim`, :mod:`.render`, :mod:`.playback` -- the MuJoCo scene, stepping
  through the safety filter (every command goes through :class:`robot.safety.SafetyFilter`
  inside :class:`YumiSim`), off-screen video, playing a trajectory (``ibg play``);
* :mod:`.env` -- the closed loop as a Gymnasium environment (:class:`HumanRobotEnv`);
* :mod:`.policies` -- any method of the one interface as a policy (``reset``/``select_action``);
* :mod:`.sensor` -- screening the human stream, and faults to test it with;
* :mod:`.benchmark`, :mod:`.closed_loop` -- ``ibg closed-loop``; :mod:`.interact` -- ``ibg interact``.

Data flows one way: this package reads trained runs (:mod:`inference`) and the methods
(:mod:`evaluation`); nothing upstream imports it.
"""
import os

os.environ.setdefault("MUJOCO_GL", "egl")  # head-less default; must precede the first mujoco import

from .playback import play
from robot.placement import HumanPlacement, fit_placement

from .scene import Scene, build_scene, set_human
from .sim import YumiSim

__all__ = ["HumanPlacement", "Scene", "YumiSim", "build_scene", "fit_placement", "play", "set_human"]
