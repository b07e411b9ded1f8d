"""Synthetic human-robot recordings: a synthetic human and the YuMi follower taught for them.

The human is one partner of a synthetic human-human trial (:mod:`.human_human`), expressed
relative to its shoulder at the first frame like ``buetepage_hri``; the robot's right arm
comes from simulated kinesthetic teaching (:mod:`.teaching`): IK on the project's YuMi
model toward a gesture-specific target relative to the human's wrist, with a reaction
lag, smoothing and the safety filter's limits. The result has the same streams, channels
and units as ``buetepage_hri/train.npz`` (``human`` m, ``robot`` rad in chain order), at
the paper's human-robot statistics by default.
"""
from __future__ import annotations

from typing import Mapping

import numpy as np

from ..dataset import InteractionDataset
from ..recording import ACTIONS, HUMAN_CHANNELS, Recording
from .human_human import SynthConfig, synth_trial
from .teaching import teach_dataset

#: The paper's human-robot statistics: trials and duration range (s) per gesture.
PAPER_HRI_STATS: Mapping[str, tuple[int, float, float]] = {
    "hand_shake": (10, 10.4, 14.5),
    "hand_wave": (10, 12.7, 17.4),
    "parachute": (11, 11.0, 14.3),
    "rocket": (10, 11.1, 13.8),
}


def synth_human_robot(*, seed: int = 0, scale: float = 1.0, lag_s: tuple[float, float] = (0.15, 0.4),
                      stats: Mapping[str, tuple[int, float, float]] = PAPER_HRI_STATS) -> InteractionDataset:
    """A seeded synthetic human-robot dataset (synthetic human + taught YuMi follower)."""
    if scale <= 0:
        raise ValueError(f"scale must be positive, got {scale}")
    missing = [a for a in ACTIONS if a not in stats]
    if missing:
        raise ValueError(f"stats lacks gestures {missing}")
    cfg = SynthConfig(stats=dict(stats))
    rng = np.random.default_rng(seed + 7919)
    humans, k = [], 0
    for action in ACTIONS:
        n, lo, hi = stats[action]
        for _ in range(max(1, int(round(n * scale)))):
            pair = synth_trial(action, float(rng.uniform(lo, hi)), rng, cfg, trial=k)
            human = pair.streams["human"] - np.tile(pair.streams["human"][0, 0:3], 3)
            humans.append(Recording(streams={"human": human}, channels={"human": HUMAN_CHANNELS},
                                    units={"human": "m"}, rate_hz=cfg.rate_hz, action=action, active=pair.active,
                                    source="synthetic:hri", trial=k, meta=dict(pair.meta)))
            k += 1
    taught = teach_dataset(InteractionDataset(humans), seed=seed, lag_s=lag_s)
    return InteractionDataset(list(taught), name=f"synthetic:hri(seed={seed})")
