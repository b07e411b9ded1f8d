"""The closed loop as a Gymnasium environment: a recorded person greets the simulated YuMi.

:class:`HumanRobotEnv` replays one recorded human partner per episode at the trial's rate
(40 Hz) in the MuJoCo scene; the agent commands the robot's right arm. Only what a
robot has goes into the observation: the person as the skeleton tracker delivers it and
the simulator's own joint readings. Every command passes the safety filter
(:class:`robot.SafetyFilter`) before it reaches the simulated controller.

* **observation** (``Dict``): ``human (Dh,)`` the tracker's frame as recorded (the
  person's body frame, m; NaN where the sensor dropped it, see :mod:`simulation.sensor`),
  ``robot (7,)`` the measured joints (rad, chain order);
* **action** (``Box``, 7): the next joint command (rad), clipped by the safety filter;
* **reward**: ``-mean_j |q_{t+1} - q^rec_{t+1}| / range_j`` -- how far the executed pose is
  from what the demonstrator did (a benchmark's yardstick; the learned methods never see it);
* **terminated** at the trial's last frame; **truncated** never;
* **info**: ``t``, ``safety`` (this step's interventions by kind), ``tool_wrist_m`` (tool
  point to the person's wrist), ``contact`` (within :data:`CONTACT_M`), ``action`` (the
  gesture, for floors told it and for reports), ``sent`` (the safe command).

Start conditions (``reset(options={"start": ...})``): ``recorded`` -- the trial's first
recorded robot pose; ``home`` -- one pose for every gesture (the run's home pose: the
mean first pose of the training shakes and fist bumps), so the gesture must be read from
the person. ``reset(options={"trial": k})`` picks the trial (default: one drawn with the
environment's seeded generator).

**Actuation delay** (``actuation_delay = D`` steps, default 0): the command sent at step ``t``
reaches the simulated controller (through the safety filter) at step ``t + D``, as a real
arm's commands take effect only after its transport and controller delay (one step here is
25 ms; the simulated arm itself tracks its set-points without lag). For the first ``D`` steps
of an episode the controller holds the start pose; the readings always show where the arm
is, so a policy that reads them sees its commands come back ``D`` steps late. ``info["sent"]`` is the safe command
executed this step (sent ``D`` steps before).
"""
from __future__ import annotations

from collections import deque

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from robot.safety import SafetyLimits

from .scene import HumanPlacement, build_scene, human_half_lengths, set_human
from .sim import YumiSim

STARTS = ("recorded", "home")
CONTACT_M = 0.10
CONTACT_GESTURES = ("hand_shake", "rocket", "parachute")


class HumanRobotEnv(gym.Env):
    """One episode = one recorded trial (see the module doc).

    Args:
        trials: recordings with ``human`` (as recorded) and ``robot`` streams, at ``rate_hz``.
        home_pose: ``(7,)`` the ``home`` start (required for ``start="home"``).
        ranges: ``(7,)`` joint ranges for the reward (default: the trials' own).
        sensor: ``trial index -> (T, Dh)`` human stream the tracker delivers (faults
            injected), default the recorded one; the scene always shows the recorded person.
        render_mode: ``None`` or ``"rgb_array"``.
        actuation_delay: steps between sending a command and its reaching the controller (module doc).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 20}

    def __init__(self, trials, *, home_pose=None, ranges=None, start: str = "recorded",
                 placement: HumanPlacement | None = None, limits: SafetyLimits | None = None, sensor=None,
                 render_mode: str | None = None, camera: str = "side", actuation_delay: int = 0):
        self.trials = list(trials)
        if isinstance(actuation_delay, bool) or not isinstance(actuation_delay, (int, np.integer)) or actuation_delay < 0:
            raise ValueError(f"actuation_delay must be a whole number of steps >= 0, got {actuation_delay!r}")
        self.actuation_delay = int(actuation_delay)
        if not self.trials:
            raise ValueError("HumanRobotEnv needs at least one trial")
        if start not in STARTS:
            raise ValueError(f"start must be one of {STARTS}, got {start!r}")
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self.start, self.render_mode, self.camera = start, render_mode, camera
        self.home = None if home_pose is None else np.asarray(home_pose, float)
        self.rate_hz = float(self.trials[0].rate_hz)
        self.placement = placement or HumanPlacement()
        self.scene = build_scene(human=True, placement=self.placement)
        self.sim = YumiSim(self.scene, rate_hz=self.rate_hz, limits=limits)
        lim = self.sim.safety.limits
        Dh = self.trials[0].streams["human"].shape[1]
        self.observation_space = spaces.Dict({
            "human": spaces.Box(-np.inf, np.inf, (Dh,), np.float64),
            "robot": spaces.Box(lim.lower, lim.upper, (7,), np.float64)})
        self.action_space = spaces.Box(lim.lower, lim.upper, (7,), np.float64)
        self.ranges = np.asarray(ranges, float) if ranges is not None else np.ptp(
            np.concatenate([r.streams["robot"] for r in self.trials]), 0)
        self.sensor = sensor
        self._renderer = None

    # ------------------------------------------------------------- episode
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        options = options or {}
        k = int(options["trial"]) if "trial" in options else int(self.np_random.integers(len(self.trials)))
        if not 0 <= k < len(self.trials):
            raise ValueError(f"trial must be in 0..{len(self.trials) - 1}, got {k}")
        start = options.get("start", self.start)
        if start not in STARTS:
            raise ValueError(f"start must be one of {STARTS}, got {start!r}")
        self.k, self.rec = k, self.trials[k]
        self.human = self.rec.streams["human"].astype(float)
        self.recorded = self.rec.streams["robot"].astype(float)
        self.observed_human = self.human if self.sensor is None else np.asarray(self.sensor(k), float)
        self.points = self.placement.to_base(self.human)
        if "q0" in options:
            q0 = np.asarray(options["q0"], float)
        elif start == "home":
            if self.home is None:
                raise ValueError("start 'home' needs the home pose (HumanRobotEnv(home_pose=...))")
            q0 = self.home
        else:
            q0 = self.recorded[0]
        self.q0 = self.sim.reset(q0)
        self._pipe = deque([self.q0.copy()] * self.actuation_delay)     # commands on their way to the controller
        set_human(self.scene, self.points[0], half_lengths=human_half_lengths(self.points))
        self.t = 0
        return self._obs(), self._info(self.q0, {})

    @property
    def n_frames(self) -> int:
        return len(self.human)

    def _obs(self) -> dict:
        return {"human": self.observed_human[self.t].copy(), "robot": self.sim.joints()}

    def _info(self, sent, safety) -> dict:
        tool = self.sim.tool_position()
        d = float(np.linalg.norm(tool - self.points[self.t, 2]))
        return {"t": self.t, "action": self.rec.action, "trial": str(self.rec.trial), "safety": safety,
                "tool_wrist_m": d, "contact": bool(d < CONTACT_M), "sent": np.asarray(sent, float),
                "tool": tool}

    def step(self, action):
        if self.t >= self.n_frames - 1:
            raise RuntimeError("the episode has ended: call reset()")
        before = {k: sum(v) for k, v in self.sim.safety.report.counts.items()}
        action = np.asarray(action, float)
        if self.actuation_delay:
            self._pipe.append(action)
            action = self._pipe.popleft()
        sent = self.sim.step(action, self.points[self.t + 1])
        after = self.sim.safety.report.counts
        safety = {k: int(sum(after[k]) - before[k]) for k in after}
        self.t += 1
        q = self.sim.joints()
        reward = -float((np.abs(q - self.recorded[self.t]) / self.ranges).mean())
        terminated = self.t >= self.n_frames - 1
        return self._obs(), reward, terminated, False, self._info(sent, safety)

    # ------------------------------------------------------------- render
    def render(self):
        if self.render_mode != "rgb_array":
            return None
        import mujoco

        if self._renderer is None:
            self._renderer = mujoco.Renderer(self.scene.model, 360, 480)
        self._renderer.update_scene(self.scene.data, camera=self.camera)
        return self._renderer.render()

    def snapshot(self):
        """The simulator state to render later: ``(qpos, mocap_pos, mocap_quat)``."""
        d = self.scene.data
        return d.qpos.copy(), d.mocap_pos.copy(), d.mocap_quat.copy()

    def close(self):
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
