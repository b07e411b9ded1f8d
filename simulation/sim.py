"""Stepping the simulated YuMi with 40 Hz joint commands (through the safety filter).

Each command period is split into physics substeps (the model's 2.5 ms timestep: ten per
25 ms); the position actuators' set-points move linearly from the previous command to the
new one across them, as a real controller interpolates, with the commanded velocity fed
forward (the set-point leads by ``kv / kp`` times it), so the arm tracks without lag.
"""
from __future__ import annotations

import numpy as np
import mujoco

from robot.model import BASE_HEIGHT, facts
from robot.safety import SafetyFilter, SafetyLimits

from .scene import Scene, build_scene, set_human


class YumiSim:
    """The simulated right arm; the left arm holds its home pose.

    Args:
        scene: a compiled :class:`Scene` (default: robot and human partner).
        rate_hz: command rate.
        limits: safety limits (default :meth:`SafetyLimits.default`).
    """

    def __init__(self, scene: Scene | None = None, *, rate_hz: float = 40.0, limits: SafetyLimits | None = None):
        if not rate_hz > 0:
            raise ValueError(f"rate_hz must be positive, got {rate_hz!r}")
        self.scene = scene or build_scene()
        self.rate_hz = float(rate_hz)
        m = self.scene.model
        self.substeps = max(1, int(round(1.0 / (self.rate_hz * m.opt.timestep))))
        self.safety = SafetyFilter(limits, dt=1.0 / self.rate_hz)
        self._last_cmd = np.zeros(7)
        ids = self.scene.act_ids
        # velocity feed-forward: kp (u - q) - kv qdot = kp (q_cmd - q) + kv (v_cmd - qdot) with this lead
        self._lead = -m.actuator_biasprm[ids, 2] / m.actuator_gainprm[ids, 0]

    @property
    def model(self):
        return self.scene.model

    @property
    def data(self):
        return self.scene.data

    def reset(self, q0=None) -> np.ndarray:
        """Put the arm at ``q0`` (default home) at rest; the left arm at its home pose."""
        m, d = self.model, self.data
        mujoco.mj_resetData(m, d)
        home = facts().home
        q0 = home if q0 is None else np.asarray(q0, float)
        q0 = self.safety.reset(q0)
        for i in range(m.nu):
            name = m.actuator(i).name
            if name.startswith("act_l_"):
                joint = m.actuator_trnid[i, 0]
                k = ("1", "2", "7", "3", "4", "5", "6").index(name.rsplit("_", 1)[1])
                d.qpos[m.jnt_qposadr[joint]] = home[k]
                d.ctrl[i] = home[k]
        d.qpos[self.scene.qpos_adr] = q0
        d.ctrl[self.scene.act_ids] = q0
        self._last_cmd = q0.copy()
        mujoco.mj_forward(m, d)
        return q0

    def joints(self) -> np.ndarray:
        return self.data.qpos[self.scene.qpos_adr].copy()

    def tool_position(self) -> np.ndarray:
        """Flange point in the robot's base frame (m)."""
        return self.data.site_xpos[self.scene.tool_site] - np.array([0.0, 0.0, BASE_HEIGHT])

    def step(self, command, human_points=None) -> np.ndarray:
        """Filter ``command`` (7,), track it for one period; returns the safe command sent."""
        safe = self.safety(command)
        if human_points is not None:
            set_human(self.scene, human_points)
        m, d, ids = self.model, self.data, self.scene.act_ids
        start = self._last_cmd
        lead = self._lead * (safe - start) * self.rate_hz
        for k in range(1, self.substeps + 1):
            d.ctrl[ids] = start + (safe - start) * (k / self.substeps) + lead
            mujoco.mj_step(m, d)
        self._last_cmd = safe
        return safe
