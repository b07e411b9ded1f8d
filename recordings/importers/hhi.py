"""The human-human (HHI) schema of ``nuisi/hhi.npz``.

Keys: ``agent1``, ``agent2`` ``(N, 9)`` m, ``lengths (B,)``, ``action (B,)``,
``split (B,)`` (published train/test; optional), ``columns (9,)``, ``rate_hz``, and
(our extension) an optional ``active (N,)``. ``agent1`` becomes the stream ``human``
and ``agent2`` the stream ``partner``.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ..atomic import atomic_path
from ..dataset import InteractionDataset
from ..errors import DataError
from ..frames import DEFAULT_MAX_GAP
from ..recording import HUMAN_CHANNELS, Recording
from ._common import (NpzReader, active_from, column_names, cut_trials, lengths_from,
                      per_trial_strings, rate_from, stream_array)

KEYS = ("agent1", "agent2", "lengths", "action")


def load_hhi(path: str | Path, *, max_gap: int = DEFAULT_MAX_GAP) -> InteractionDataset:
    """Read an HHI file into recordings with streams ``human`` (agent1) and ``partner`` (agent2)."""
    path = Path(path)
    rd = NpzReader(path)
    src = str(path)
    a1 = stream_array(rd, "agent1", len(HUMAN_CHANNELS))
    a2 = stream_array(rd, "agent2", len(HUMAN_CHANNELS))
    if a1.shape[0] != a2.shape[0]:
        raise DataError(f"inconsistent lengths: agent1 has {a1.shape[0]} frames, agent2 {a2.shape[0]}",
                        source=src, field="agent2")
    lengths = lengths_from(rd, a1.shape[0])
    actions = per_trial_strings(rd, "action", len(lengths))
    splits = per_trial_strings(rd, "split", len(lengths)) if "split" in rd else [None] * len(lengths)
    splits = [s or None for s in splits]
    cols = column_names(rd, "columns", HUMAN_CHANNELS, 9, "agent1")
    rate = rate_from(rd)
    active = active_from(rd, a1.shape[0])
    trials = cut_trials({"human": a1, "partner": a2}, lengths, source=src, max_gap=max_gap)
    bounds = np.concatenate([[0], np.cumsum(lengths)])
    recs = [Recording(streams=t, channels={"human": cols, "partner": cols},
                      units={"human": "m", "partner": "m"}, rate_hz=rate, action=actions[k],
                      active=active[bounds[k]:bounds[k + 1]], source=src, trial=k, split=splits[k],
                      meta={"streams_from": {"human": "agent1", "partner": "agent2"},
                            "interpolated_frames": filled})
            for k, (t, filled) in enumerate(trials)]
    rd.close()
    return InteractionDataset(recs, name=src)


def save_hhi(dataset: InteractionDataset, path: str | Path) -> Path:
    """Write recordings with ``human`` and ``partner`` streams in the HHI schema (atomically)."""
    recs = list(dataset)
    if not recs:
        raise DataError("nothing to write: the dataset is empty", source=str(path))
    for r in recs:
        for s in ("human", "partner"):
            if s not in r.streams:
                raise DataError(f"HHI files need a '{s}' stream", source=r.source, field=s, trial=r.trial)
    rate = dataset.rate_hz
    with atomic_path(path, suffix=".npz") as tmp:
        np.savez_compressed(
            tmp,
            agent1=np.concatenate([r["human"] for r in recs]),
            agent2=np.concatenate([r["partner"] for r in recs]),
            lengths=np.array([r.n_frames for r in recs], np.int64),
            action=np.array([r.action for r in recs]),
            split=np.array([r.split or "" for r in recs]),
            active=np.concatenate([r.active for r in recs]),
            columns=np.array(recs[0].channels["human"]),
            rate_hz=np.float64(rate),
        )
    return Path(path)
