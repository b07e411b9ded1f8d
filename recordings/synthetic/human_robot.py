"""Synthetic human-robot recordings by kinematic retargeting (interim generator).

The robot follower is obtained by retargeting the synthetic partner's right arm onto the
YuMi's seven joints: the upper arm's azimuth and elevation, the elbow flexion and the
forearm's twist about the upper arm are mapped affinely into the joint ranges seen in
the real kinesthetic demonstrations (centred on their typical pose). This gives robot
motion that is smooth, within limits and coupled to the human the way a follower's
motion is (same gesture, same phase, a reaction lag) -- enough for the pipeline to run
end to end on synthetic human-robot data. The IK-based simulated kinesthetic teaching on
the YuMi model replaces it when the robot model lands.

Output: recordings with streams ``human`` (shoulder-relative, like the YuMi file) and
``robot`` (rad, chain order), at the paper's human-robot statistics by default.
"""
from __future__ import annotations

from typing import Mapping

import numpy as np

from ..dataset import InteractionDataset
from ..recording import ACTIONS, HUMAN_CHANNELS, ROBOT_CHANNELS, Recording
from .human_human import SynthConfig, synth_trial

#: The paper's human-robot statistics: trials and duration range (s) per gesture.
PAPER_HRI_STATS: Mapping[str, tuple[int, float, float]] = {
    "hand_shake": (10, 10.4, 14.5),
    "hand_wave": (10, 12.7, 17.4),
    "parachute": (11, 11.0, 14.3),
    "rocket": (10, 11.1, 13.8),
}
# typical pose (rad, chain order) and half-ranges of the real demonstrations' joints
_CENTRE = np.array([1.2, -1.0, -0.8, 0.1, -1.4, 0.4, 1.3])
_GAIN = np.array([0.8, 0.7, 1.5, 0.9, 3.2, 0.6, 0.6])
ROBOT_LIMITS = (np.array([-2.84, -2.4, -2.84, -2.0, -4.9, -1.43, -3.89]),
                np.array([2.84, 0.65, 2.84, 1.29, 4.9, 2.3, 3.89]))


def retarget_arm(arm: np.ndarray) -> np.ndarray:
    """``(T, 9)`` shoulder/elbow/wrist of a follower's arm -> ``(T, 7)`` YuMi joints (rad)."""
    S, E, W = arm[:, 0:3], arm[:, 3:6], arm[:, 6:9]
    u = (E - S) / np.linalg.norm(E - S, axis=1, keepdims=True)
    f = (W - E) / np.linalg.norm(W - E, axis=1, keepdims=True)
    azimuth = np.arctan2(u[:, 1], u[:, 0] + 1e-9)
    elevation = np.arcsin(np.clip(u[:, 2], -1, 1))
    flex = np.arccos(np.clip(np.sum(u * f, axis=1), -1, 1))
    ref = np.cross(u, np.array([0.0, 0.0, 1.0]))
    ref /= np.linalg.norm(ref, axis=1, keepdims=True) + 1e-9
    f_perp = f - np.sum(f * u, axis=1, keepdims=True) * u
    twist = np.arctan2(np.sum(np.cross(ref, f_perp) * u, axis=1), np.sum(ref * f_perp, axis=1))
    feats = np.stack([azimuth, elevation, twist / np.pi, flex - 1.2, twist / np.pi, elevation + flex - 1.0,
                      azimuth + 0.5 * elevation], axis=1)
    q = _CENTRE + _GAIN * np.tanh(feats)
    return np.clip(q, ROBOT_LIMITS[0] + 0.05, ROBOT_LIMITS[1] - 0.05).astype(np.float32)


def synth_human_robot(*, seed: int = 0, scale: float = 1.0, lag_s: tuple[float, float] = (0.15, 0.4),
                      stats: Mapping[str, tuple[int, float, float]] = PAPER_HRI_STATS) -> InteractionDataset:
    """A seeded synthetic human-robot dataset (human + retargeted robot follower)."""
    if scale <= 0:
        raise ValueError(f"scale must be positive, got {scale}")
    cfg = SynthConfig(stats=dict(stats), lag_s=lag_s)
    rng = np.random.default_rng(seed + 7919)
    recs, k = [], 0
    for action in ACTIONS:
        n, lo, hi = stats[action]
        for _ in range(max(1, int(round(n * scale)))):
            pair = synth_trial(action, float(rng.uniform(lo, hi)), rng, cfg, trial=k)
            human = pair["human"] - np.tile(pair["human"][0, 0:3], 3)
            lag = int(round(rng.uniform(*lag_s) * cfg.rate_hz))
            partner = np.concatenate([np.repeat(pair["partner"][:1], lag, 0), pair["partner"][:-lag or None]])
            robot = retarget_arm(partner)
            recs.append(Recording(streams={"human": human, "robot": robot},
                                  channels={"human": HUMAN_CHANNELS, "robot": ROBOT_CHANNELS},
                                  units={"human": "m", "robot": "rad"}, rate_hz=cfg.rate_hz, action=action,
                                  active=pair.active, source="synthetic:hri", trial=k,
                                  meta={**pair.meta, "robot_lag_s": lag / cfg.rate_hz}))
            k += 1
    return InteractionDataset(recs, name=f"synthetic:hri(seed={seed})")
