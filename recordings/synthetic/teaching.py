"""Simulated kinesthetic teaching: the YuMi follower an expert would guide for a given human.

Given the human partner's right arm (synthetic or recorded, ``(T, 9)`` shoulder/elbow/
wrist in the person's frame), the robot's right-arm joints are produced as an expert
guiding the arm would:

1. **Placement**: the person faces the robot; their stand-off is chosen so that their most
   extended wrist reaches about 0.35 m in front of the robot's body (the real recordings'
   placement, :class:`robot.placement.HumanPlacement`, has the same geometry).
2. **Engagement** ``w(t)`` in [0, 1]: how far the wrist has left its rest position, smoothly
   saturated; the robot rests while the person rests.
3. **Target** of the tool point (robot base frame), blended from the rest point by ``w``:
   *hand shake, rocket, parachute*: meet the human's hand (a few centimetres short of the
   wrist, on the robot's side) and follow it, the gripper pointing against the human's
   forearm; *hand wave*: a mirrored wave, the robot's right hand copies the human's wrist
   displacement about their shoulder (forward, up, scaled to the robot's reach) in its own
   frame, with the sideways swing mirrored about its centre, as a facing partner would.
4. **Reaction lag** (0.15-0.4 s) and **smoothness**: the target is delayed and passed
   through a critically damped second-order filter (a human's guiding hand), then
   damped-least-squares IK (:meth:`robot.kinematics.Yumi.ik`, warm-started, posture pulled
   toward the gesture's demonstrated rest pose; ABB axis 6, which moves neither the flange
   point nor its pointing, turns by up to 0.7 rad with the engagement, the real range),
   then the safety filter (limits, speeds).

Rest poses per gesture follow the real demonstrations (chain order, rad); in the waves the
demonstrator had turned ABB axis 4 a full turn (-5.0 rad instead of +1.3, the same hand
orientation), and so does this generator.
"""
from __future__ import annotations

from typing import Mapping

import numpy as np

from ..dataset import InteractionDataset
from ..recording import ACTIONS, HUMAN_CHANNELS, ROBOT_CHANNELS, Recording

#: Rest pose per gesture (rad, chain order), the real demonstrations' typical start.
REST_POSES: Mapping[str, tuple] = {
    "hand_wave": (0.91, -1.35, -2.2, 0.07, -4.99, 0.16, 1.67),
    "hand_shake": (0.91, -1.44, -2.17, 0.07, 1.34, 0.15, 1.52),
    "rocket": (0.91, -1.48, -2.19, 0.05, 1.37, 0.2, 1.25),
    "parachute": (0.9, -1.55, -2.2, 0.06, 1.39, 0.25, 1.32),
}
MEET_OFFSET_M = np.array([-0.05, 0.0, 0.0])     # stop short of the wrist, on the robot's side
WAVE_CENTRE_M = np.array([0.05, -0.25, 0.42])   # base frame: the mirrored wave's 'shoulder'
FLANGE_TURN_RAD = 0.7                           # axis 6, the real demonstrations' range
REACH_M = 0.54                                  # keep targets inside the arm's reach
_SHOULDER_M = np.array([0.05, -0.17, 0.46])     # approximate centre of the arm's workspace


def _smooth(x: np.ndarray, rate_hz: float, tau_s: float) -> np.ndarray:
    """Critically damped second-order low-pass of ``(T, 3)`` targets (causal)."""
    w = 1.0 / tau_s
    dt = 1.0 / rate_hz
    y, v = x[0].copy(), np.zeros(x.shape[1])
    out = np.empty_like(x)
    for t in range(len(x)):
        a = w * w * (x[t] - y) - 2.0 * w * v
        v = v + a * dt
        y = y + v * dt
        out[t] = y
    return out


def engagement(human: np.ndarray) -> np.ndarray:
    """``(T,)`` in [0, 1]: the wrist's distance from its rest position, smoothly saturated."""
    W = human[:, 6:9]
    d = np.linalg.norm(W - W[:5].mean(0), axis=1)
    scale = max(np.percentile(d, 85), 1e-3)
    u = np.clip(d / scale, 0.0, 1.0)
    return u * u * (3 - 2 * u)


def teach(human, action: str, *, rate_hz: float = 40.0, lag_s: float = 0.25, tau_s: float = 0.12,
          yumi=None, limits=None) -> tuple[np.ndarray, dict]:
    """The robot follower for one human trial: ``(T, 9)`` -> ``(T, 7)`` joints and facts.

    Returns the joint trajectory (float32, rad, chain order) and ``{"stand_off_m",
    "ik_max_error_m", "safety_interventions", "lag_s"}``.
    """
    from robot import HumanPlacement, SafetyFilter, Yumi

    if action not in ACTIONS:
        raise ValueError(f"unknown action {action!r}; allowed: {', '.join(ACTIONS)}")
    H = np.asarray(human, dtype=float)
    if H.ndim != 2 or H.shape[1] != 9 or len(H) < 2:
        raise ValueError(f"human must be (T, 9) shoulder/elbow/wrist xyz with T >= 2, got {H.shape}")
    yumi = yumi or Yumi()
    rel = H - np.tile(H[0, 0:3], 3)
    reach_fwd = float(np.percentile(rel[:, 6], 95))
    placement = HumanPlacement(shoulder_m=(0.35 + max(reach_fwd, 0.1), -0.05, 0.59))
    pts = placement.to_base(rel)                       # (T, 3, 3) base frame
    lag = int(round(lag_s * rate_hz))
    delay = lambda a: np.concatenate([np.repeat(a[:1], lag, 0), a[:len(a) - lag]]) if lag else a
    w = delay(engagement(rel))[:, None]
    rest_q = np.asarray(REST_POSES[action], dtype=float)
    rest_p = yumi.tool_position(rest_q)
    if action == "hand_wave":
        d = rel[:, 6:9] - rel[:, 0:3]                  # wrist about the shoulder, person frame
        arm = np.median(np.linalg.norm(rel[:, 3:6] - rel[:, 0:3], axis=1)
                        + np.linalg.norm(rel[:, 6:9] - rel[:, 3:6], axis=1))
        k = 0.45 / max(arm, 0.1)
        engaged = w[:, 0] > 0.5
        side = np.median(d[engaged, 1]) if engaged.any() else np.median(d[:, 1])
        # the robot's own right hand, in its own frame; the sideways swing mirrored about its centre
        goal = WAVE_CENTRE_M + np.stack([d[:, 0], side + 0.6 * (side - d[:, 1]), d[:, 2]], 1) * k
        point = None                                                # position only: a free wrist
    else:
        goal = pts[:, 2] + MEET_OFFSET_M
        point = -(pts[:, 2] - pts[:, 1])                            # against the human's forearm
    goal = delay(goal)
    if point is not None:
        rest_dir = yumi.pose(rest_q).rotation[:, 2]
        point = delay(point) / np.maximum(np.linalg.norm(point, axis=1, keepdims=True), 1e-9)
        point = _smooth(rest_dir + w * (point - rest_dir), rate_hz, tau_s)
    target = rest_p + w * (goal - rest_p)
    off = target - _SHOULDER_M
    n = np.linalg.norm(off, axis=1, keepdims=True)
    target = np.where(n > REACH_M, _SHOULDER_M + off / n * REACH_M, target)
    target = _smooth(target, rate_hz, tau_s)
    turn = _smooth(np.repeat(w, 3, 1), rate_hz, 0.4)[:, 0]
    q, Q, worst = rest_q.copy(), np.empty((len(H), 7)), 0.0
    for t in range(len(H)):
        res = yumi.ik(target[t], q, direction=None if point is None else point[t], direction_weight=0.1, tol=2e-4, max_iter=40,
                      posture_weight=0.05 * (1.0 - w[t, 0]) + 0.01, raise_on_failure=False)
        q = res.q
        Q[t] = q
        Q[t, 6] = rest_q[6] - FLANGE_TURN_RAD * turn[t]   # the expert turns the flange as they engage
        worst = max(worst, res.error_m)
    safety = SafetyFilter(limits, dt=1.0 / rate_hz)
    Q = safety.filter(Q, q0=rest_q)
    return Q.astype(np.float32), {"stand_off_m": placement.shoulder_m[0], "ik_max_error_m": worst,
                                  "safety_interventions": safety.report.total, "lag_s": lag / rate_hz}


def teach_dataset(humans: InteractionDataset, *, seed: int = 0, lag_s: tuple[float, float] = (0.15, 0.4),
                  stream: str = "human", progress: bool = False) -> InteractionDataset:
    """Add a taught ``robot`` stream to every trial of ``humans`` (its ``stream`` arm)."""
    from robot import Yumi

    rng = np.random.default_rng(seed + 104729)
    yumi = Yumi()
    recs = []
    for rec in humans:
        if stream not in rec.streams:
            raise ValueError(f"trial {rec.trial} has no {stream!r} stream (streams: {sorted(rec.streams)})")
        human = rec.streams[stream].astype(float)
        human = human - np.tile(human[0, 0:3], 3)
        robot, facts = teach(human, rec.action, rate_hz=rec.rate_hz, lag_s=float(rng.uniform(*lag_s)), yumi=yumi)
        recs.append(Recording(streams={"human": human.astype(np.float32), "robot": robot},
                              channels={"human": HUMAN_CHANNELS, "robot": ROBOT_CHANNELS},
                              units={"human": "m", "robot": "rad"}, rate_hz=rec.rate_hz, action=rec.action,
                              active=rec.active, source=f"taught:{rec.source}", trial=rec.trial,
                              split=rec.split, meta={**rec.meta, "teaching": facts}))
    return InteractionDataset(recs, name=f"taught({humans.name})")
