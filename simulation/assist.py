"""A reach assist for the closed loop: near the person's hand, pull the tool onto it.

A learned policy tracks the demonstrator's joints to a few hundredths of their range, but a
few hundredths of rad at the shoulder are centimetres at the tool: on the held-out trials
the paper's method passes 0.14-0.16 m from the person's hand where the recorded robot
touched it. :class:`ReachAssist` corrects the policy's command in task space when, and only
when, the commanded tool point is already near the person's wrist:

    d = wrist - tool(q_cmd),   w = clip((R - |d|) / (R - r0), 0, 1)
    q_cmd' = q_cmd + J^+ (g w (1 - a / |d|)+ d)     (damped least squares, J the tool's (3, 7) Jacobian)

with ``R`` the capture radius (``radius_m``: no correction beyond it), ``r0`` the distance
at which the pull is full (``full_m``), ``g`` the gain: a smooth ramp, so that entering the
radius does not jerk the arm; ``a`` (``target_m``, default 0: onto the wrist) the distance from
the wrist the pull aims at -- it stops there, so a tool already that close is left alone.
Left unlimited the pull holds on: the model observes the
corrected joints and continues from them, and the tool follows the retreating hand. A
budget (``budget_steps``) ends it: the assist acts on at most that many steps of an episode
(one touch per greeting), then the method's own motion takes the arm away. The joint change per step is capped
(``max_step_rad``); the policy clips the result to the position limits and the safety
filter stays the guarantee.

What it knows: the person's wrist in the robot's base frame, i.e. the tracker's frame put
there by the tracker-to-robot calibration (:class:`robot.placement.HumanPlacement`, the
same placement the scene uses), as a real robot knows its camera's extrinsics; the
position is relative to the shoulder of the first frame received (causal). It is not told
the gesture and never sees the recorded robot. It is an engineering layer on top of any
trained method (declared in ``[loop]``: ``reach_radius_m``, ``reach_gain``, ``reach_max_step_rad``,
``reach_budget_s``, ``reach_target_m``, ``reach_gate``), not part of
the paper's method, and the benchmark's tables say so when it is on.

Ungated, it cannot tell an offered hand from a waving one (measured: it reached into the
waving hand from home). With a ``gate`` -- an online gesture recogniser reading the person
alone, :class:`evaluation.baselines.recognise.GestureRecogniser` (``[loop] reach_gate =
"recognised"``) -- it acts only on steps at which the gesture recognised so far is one that
greets by touching (``contact_gestures``: the shake and the fist bumps); the recogniser is
told nothing either, and it is fitted on the run's own training people.
"""
from __future__ import annotations

import numpy as np

from robot import HumanPlacement, Yumi


class ReachAssist:
    """Task-space pull of the commanded tool point onto the person's wrist (see the module doc).

    Args:
        radius_m: capture radius ``R`` (m); no correction beyond it.
        gain: fraction ``g`` of the offset corrected per step (0 < g <= 1).
        full_m: distance ``r0`` (m) within which the pull is at full gain (< ``radius_m``).
        max_step_rad: cap on the per-step joint correction (rad, max over joints).
        placement: tracker -> robot base (default: :class:`robot.placement.HumanPlacement`).
        damping: damped-least-squares regulariser (m^2).
        budget_steps: the assist acts on at most this many steps of an episode (None: no limit): one
            touch per greeting, after which the method's own motion takes the arm away again.
        gate: an online gesture recogniser (``reset()``, ``observe(frame)``, ``estimate() -> (gesture,
            phase)``; None: no gate) fed the person's frames in the method's representation; the pull acts
            only while its gesture is in ``contact_gestures``.
        contact_gestures: the gestures that greet by touching (with a gate; default the benchmark's).
        target_m: the distance ``a`` (m) from the wrist that the pull aims at (0: onto it; < ``full_m``).
    """

    def __init__(self, *, radius_m: float, gain: float = 0.2, full_m: float = 0.10, max_step_rad: float = 0.02,
                 placement=None, damping: float = 1e-3, budget_steps: int | None = None, gate=None,
                 contact_gestures=None, target_m: float = 0.0):
        if not radius_m > 0:
            raise ValueError(f"radius_m must be > 0, got {radius_m}")
        if not 0 < gain <= 1:
            raise ValueError(f"gain must be in (0, 1], got {gain}")
        if not 0 <= full_m < radius_m:
            raise ValueError(f"full_m must be in [0, radius_m={radius_m}), got {full_m}")
        if not max_step_rad > 0:
            raise ValueError(f"max_step_rad must be > 0, got {max_step_rad}")
        if target_m < 0 or (target_m > 0 and target_m >= full_m):
            raise ValueError(f"target_m must be 0 or in (0, full_m={full_m}), got {target_m}")
        self.target = float(target_m)
        self.radius, self.gain = float(radius_m), float(gain)
        self.full, self.max_step = float(full_m), float(max_step_rad)
        self.placement = placement or HumanPlacement()
        self.damping = float(damping)
        if budget_steps is not None and budget_steps < 1:
            raise ValueError(f"budget_steps must be >= 1 (or None), got {budget_steps}")
        self.budget = budget_steps
        self.gate = gate
        if gate is not None:
            from .env import CONTACT_GESTURES

            self.contact_gestures = tuple(CONTACT_GESTURES if contact_gestures is None else contact_gestures)
            known = set(getattr(gate, "actions", ()) or ())
            if known and not known & set(self.contact_gestures):
                raise ValueError(f"the reach gate's recogniser knows none of the contact gestures "
                                 f"{self.contact_gestures} (it knows {sorted(known)})")
        else:
            self.contact_gestures = ()
        self.yumi = Yumi(frame="tool")
        self.reset()

    def reset(self) -> None:
        self._first = None          # the first received frame (tracker frame): its shoulder is the origin
        self.steps = 0              # steps the command was corrected
        self.gated = 0              # steps within reach on which the gate held the pull back
        if self.gate is not None:
            self.gate.reset()

    def observe(self, frame) -> None:
        """The gate reads the person's frame of this step in the method's representation (``None``:
        missing); without a gate, nothing to do. Called once per step, before :meth:`__call__`."""
        if self.gate is not None:
            self.gate.observe(frame)

    def settings(self) -> dict:
        """What the assist was set to, as ``closed_loop.json`` and ``interact.json`` report it."""
        return {"radius_m": self.radius, "gain": self.gain, "max_step_rad": self.max_step,
                "budget_steps": self.budget, "target_m": self.target,
                "gate": "recognised" if self.gate is not None else "none"}

    def open(self) -> bool:
        """Whether the gate lets the pull act now (always, without a gate)."""
        return self.gate is None or self.gate.estimate()[0] in self.contact_gestures

    def wrist(self, human) -> np.ndarray | None:
        """``(3,)`` the person's wrist in the robot's base frame, or None (frame missing)."""
        h = None if human is None else np.asarray(human, float)
        if h is None or h.shape[-1] < 9 or not np.all(np.isfinite(h[:9])):
            return None
        if self._first is None:
            self._first = h[:9].copy()
        return self.placement.to_base(np.stack([self._first, h[:9]]))[1, 2]     # as the scene places the person

    def weight(self, dist: float) -> float:
        """The ramp ``w``: 1 within ``full_m``, 0 beyond ``radius_m``, linear between."""
        return float(np.clip((self.radius - dist) / (self.radius - self.full), 0.0, 1.0))

    def __call__(self, human, command) -> np.ndarray:
        """``command (7,)`` rad -> the corrected command (unchanged when out of reach)."""
        wrist = self.wrist(human)
        q = np.asarray(command, float)
        if wrist is None or (self.budget is not None and self.steps >= self.budget):
            return q
        tool = self.yumi.tool_position(q)
        d = wrist - tool
        dist = float(np.linalg.norm(d))
        w = self.weight(dist)
        if w == 0.0 or dist <= self.target:
            return q
        if not self.open():
            self.gated += 1
            return q
        dx = self.gain * w * (1.0 - self.target / dist) * d
        J = self.yumi.jacobian(q)[:3]
        dq = J.T @ np.linalg.solve(J @ J.T + self.damping * np.eye(3), dx)
        big = np.abs(dq).max()
        if big > self.max_step:
            dq *= self.max_step / big
        self.steps += 1
        return q + dq
