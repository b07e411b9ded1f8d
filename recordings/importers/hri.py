"""The human-robot (HRI) schema of ``buetepage_hri/train.npz``.

Keys: ``human (N, 9)`` m, ``robot (N, 7)`` rad (chain order), ``lengths (B,)``,
``action (B,)``, optional ``active (N,)``, ``human_columns``, ``robot_columns``,
``rate_hz``, and (our extension) an optional ``split (B,)``.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ..atomic import atomic_path
from ..dataset import InteractionDataset
from ..errors import DataError
from ..frames import DEFAULT_MAX_GAP
from ..recording import HUMAN_CHANNELS, ROBOT_CHANNELS, Recording
from ._common import (NpzReader, active_from, column_names, cut_trials, lengths_from,
                      per_trial_strings, rate_from, stream_array)

KEYS = ("human", "robot", "lengths", "action")


def load_hri(path: str | Path, *, max_gap: int = DEFAULT_MAX_GAP) -> InteractionDataset:
    """Read an HRI file into recordings with streams ``human`` and ``robot``."""
    path = Path(path)
    rd = NpzReader(path)
    src = str(path)
    human = stream_array(rd, "human", len(HUMAN_CHANNELS))
    robot = stream_array(rd, "robot", len(ROBOT_CHANNELS))
    if human.shape[0] != robot.shape[0]:
        raise DataError(f"inconsistent lengths: human has {human.shape[0]} frames, robot {robot.shape[0]}",
                        source=src, field="robot")
    lengths = lengths_from(rd, human.shape[0])
    actions = per_trial_strings(rd, "action", len(lengths))
    splits = per_trial_strings(rd, "split", len(lengths)) if "split" in rd else [None] * len(lengths)
    splits = [s or None for s in splits]
    hcols = column_names(rd, "human_columns", HUMAN_CHANNELS, 9, "human")
    rcols = column_names(rd, "robot_columns", ROBOT_CHANNELS, 7, "robot")
    rate = rate_from(rd)
    active = active_from(rd, human.shape[0])
    trials = cut_trials({"human": human, "robot": robot}, lengths, source=src, max_gap=max_gap)
    bounds = np.concatenate([[0], np.cumsum(lengths)])
    recs = [Recording(streams=t, channels={"human": hcols, "robot": rcols},
                      units={"human": "m", "robot": "rad"}, rate_hz=rate, action=actions[k],
                      active=active[bounds[k]:bounds[k + 1]], source=src, trial=k, split=splits[k],
                      meta={"interpolated_frames": filled})
            for k, (t, filled) in enumerate(trials)]
    rd.close()
    return InteractionDataset(recs, name=src)


def save_hri(dataset: InteractionDataset, path: str | Path) -> Path:
    """Write recordings with ``human`` and ``robot`` streams in the HRI schema (atomically)."""
    recs = list(dataset)
    if not recs:
        raise DataError("nothing to write: the dataset is empty", source=str(path))
    for r in recs:
        for s in ("human", "robot"):
            if s not in r.streams:
                raise DataError(f"HRI files need a '{s}' stream", source=r.source, field=s, trial=r.trial)
    rate = dataset.rate_hz
    with atomic_path(path, suffix=".npz") as tmp:
        np.savez_compressed(
            tmp,
            human=np.concatenate([r["human"] for r in recs]),
            robot=np.concatenate([r["robot"] for r in recs]),
            lengths=np.array([r.n_frames for r in recs], np.int64),
            action=np.array([r.action for r in recs]),
            active=np.concatenate([r.active for r in recs]),
            split=np.array([r.split or "" for r in recs]),
            human_columns=np.array(recs[0].channels["human"]),
            robot_columns=np.array(recs[0].channels["robot"]),
            rate_hz=np.float64(rate),
        )
    return Path(path)
