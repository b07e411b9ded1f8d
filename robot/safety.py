"""The one safety filter every joint command passes through.

Per 40 Hz step and joint (chain order), in this order:

1. a non-finite command (NaN, inf) is replaced by the last safe command (hold);
2. the command is clamped to the position limits;
3. the step toward it is limited in velocity and acceleration, braking early enough
   (``v <= sqrt(2 a |e|)``) to stop at the target instead of overshooting;
4. the output is clamped to the position limits again (it never leaves them).

Every change to a command is recorded as an intervention of kind ``nonfinite``,
``position``, ``velocity`` or ``acceleration``.

Default limits (:meth:`SafetyLimits.default`): the soft limits of the facts sheet, except
ABB axis 4's lower bound, which is the hard limit (-290 deg): the real hand-wave
demonstrations rest there (the controller itself stops the joint), and a margin would
fight them. Speeds: the datasheet maxima. Acceleration (ABB publishes none): a declared
bound that lets a joint reach its top speed from rest within one 40 Hz period
(``max_speed / 0.025 s``: 125.7 rad/s^2 for axes 1, 2, 7, 3 and 279.3 for 4, 5, 6).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .model import ABB_AXES, facts

KINDS = ("nonfinite", "position", "velocity", "acceleration")
_TOL = 1e-9


@dataclass(frozen=True)
class SafetyLimits:
    """``(7,)`` arrays: position bounds (rad), speed (rad/s), acceleration (rad/s^2)."""

    lower: np.ndarray
    upper: np.ndarray
    max_speed: np.ndarray
    max_accel: np.ndarray

    @classmethod
    def default(cls) -> "SafetyLimits":
        f = facts()
        lower = f.soft_lower.copy()
        lower[ABB_AXES.index(4)] = f.lower[ABB_AXES.index(4)]
        return cls(lower=lower, upper=f.soft_upper.copy(), max_speed=f.max_speed.copy(),
                   max_accel=f.max_speed / 0.025)

    def __post_init__(self):
        for name in ("lower", "upper", "max_speed", "max_accel"):
            a = np.asarray(getattr(self, name), dtype=float)
            if a.shape != (7,) or not np.all(np.isfinite(a)):
                raise ValueError(f"SafetyLimits.{name} must be 7 finite numbers, got {a!r}")
            object.__setattr__(self, name, a)
        if np.any(self.lower >= self.upper):
            raise ValueError("SafetyLimits: every lower bound must be below its upper bound")
        if np.any(self.max_speed <= 0) or np.any(self.max_accel <= 0):
            raise ValueError("SafetyLimits: max_speed and max_accel must be positive")


@dataclass
class SafetyReport:
    """Interventions so far: counts per kind and joint, and the first ``max_events`` events."""

    steps: int = 0
    counts: dict = field(default_factory=lambda: {k: [0] * 7 for k in KINDS})
    events: list = field(default_factory=list)
    max_events: int = 1000

    @property
    def total(self) -> int:
        return int(sum(sum(v) for v in self.counts.values()))

    def to_dict(self) -> dict:
        return {"steps": self.steps, "total": self.total, "counts": {k: list(v) for k, v in self.counts.items()},
                "events": self.events[: self.max_events], "events_truncated": self.total > len(self.events)}


class SafetyFilter:
    """Stateful filter; call :meth:`reset` with the robot's state, then :meth:`__call__` per step.

    Args:
        limits: the bounds (default :meth:`SafetyLimits.default`).
        dt: control period in seconds (default 1/40).
    """

    def __init__(self, limits: SafetyLimits | None = None, *, dt: float = 0.025):
        if not (dt > 0 and np.isfinite(dt)):
            raise ValueError(f"dt must be a positive number of seconds, got {dt!r}")
        self.limits = limits or SafetyLimits.default()
        self.dt = float(dt)
        self.report = SafetyReport()
        self._q: np.ndarray | None = None
        self._v = np.zeros(7)

    def reset(self, q0, v0=None) -> np.ndarray:
        """Start from the robot's current joints ``(7,)``; returns the (clamped) start."""
        q0 = np.asarray(q0, dtype=float)
        if q0.shape != (7,) or not np.all(np.isfinite(q0)):
            raise ValueError(f"reset needs the robot's 7 finite joint angles, got {q0!r}")
        self._q = np.clip(q0, self.limits.lower, self.limits.upper)
        self._v = np.zeros(7) if v0 is None else np.clip(np.asarray(v0, float), -self.limits.max_speed,
                                                          self.limits.max_speed)
        self.report = SafetyReport()
        return self._q.copy()

    def _log(self, step: int, kinds: np.ndarray, kind: str, cmd: np.ndarray, out: np.ndarray):
        for j in np.flatnonzero(kinds):
            self.report.counts[kind][j] += 1
            if len(self.report.events) < self.report.max_events:
                c = cmd[j]
                self.report.events.append({"step": step, "joint": int(j), "kind": kind,
                                           "command": float(c) if np.isfinite(c) else str(c),
                                           "output": float(out[j])})

    def __call__(self, command) -> np.ndarray:
        """One ``(7,)`` command -> the ``(7,)`` command that is safe to send."""
        if self._q is None:
            raise RuntimeError("SafetyFilter.reset(q0) must be called with the robot's state first")
        lim, dt = self.limits, self.dt
        cmd = np.asarray(command, dtype=float).reshape(-1)
        if cmd.shape != (7,):
            raise ValueError(f"a command has 7 joint angles (chain order), got shape {cmd.shape}")
        step = self.report.steps
        bad = ~np.isfinite(cmd)
        target = np.where(bad, self._q, cmd)
        clamped = np.clip(target, lim.lower, lim.upper)
        pos_hit = (np.abs(clamped - target) > _TOL) & ~bad
        e = clamped - self._q
        v_des = np.sign(e) * np.minimum(np.abs(e) / dt, np.sqrt(2.0 * lim.max_accel * np.abs(e)))
        v_acc = np.clip(v_des, self._v - lim.max_accel * dt, self._v + lim.max_accel * dt)
        acc_hit = np.abs(v_acc - v_des) > _TOL
        v = np.clip(v_acc, -lim.max_speed, lim.max_speed)
        vel_hit = np.abs(v - v_acc) > _TOL
        # braking, e/dt and the clamps can only shrink the step, never exceed the bounds
        q = np.clip(self._q + v * dt, lim.lower, lim.upper)
        self._v = (q - self._q) / dt
        self._q = q
        follow = np.abs(q - target) > _TOL  # only count limits that actually changed the output
        self._log(step, bad, "nonfinite", cmd, q)
        self._log(step, pos_hit, "position", cmd, q)
        self._log(step, vel_hit & ~pos_hit & ~bad & follow, "velocity", cmd, q)
        self._log(step, acc_hit & ~vel_hit & ~pos_hit & ~bad & follow, "acceleration", cmd, q)
        self.report.steps += 1
        return q.copy()

    def filter(self, commands, q0=None) -> np.ndarray:
        """Filter a whole ``(T, 7)`` stream (reset at ``q0``, default its first finite row)."""
        C = np.asarray(commands, dtype=float)
        if C.ndim != 2 or C.shape[1] != 7:
            raise ValueError(f"commands must have shape (T, 7), got {C.shape}")
        if q0 is None:
            finite = np.flatnonzero(np.all(np.isfinite(C), axis=1))
            q0 = C[finite[0]] if len(finite) else facts().home
        self.reset(q0)
        return np.stack([self(c) for c in C]) if len(C) else np.zeros((0, 7))
