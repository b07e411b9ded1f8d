"""The human-human (HHI) schema of ``nuisi/hhi.npz``.

Keys: ``agent1``, ``agent2`` ``(N, 9)`` m, ``lengths (B,)``, ``action (B,)``,
``split (B,)`` (published train/test; optional), ``columns (9,)``, ``rate_hz``, and
(our extension) an optional ``active (N,)``. ``agent1`` becomes the stream ``human``
and ``agent2`` the stream ``partner``.
"""
from __future__ import annotations

from pathlib import Path

from ..dataset import InteractionDataset
from ..frames import DEFAULT_MAX_GAP
from ..recording import HUMAN_CHANNELS
from ._common import StreamKey, load_back_to_back, save_back_to_back

KEYS = ("agent1", "agent2", "lengths", "action")
STREAMS = (StreamKey("agent1", "human", 9, "columns", HUMAN_CHANNELS, "m"),
           StreamKey("agent2", "partner", 9, "columns", HUMAN_CHANNELS, "m"))


def load_hhi(path: str | Path, *, max_gap: int = DEFAULT_MAX_GAP) -> InteractionDataset:
    """Read an HHI file into recordings with streams ``human`` (agent1) and ``partner`` (agent2)."""
    return load_back_to_back(Path(path), STREAMS, max_gap=max_gap,
                             meta={"streams_from": {"human": "agent1", "partner": "agent2"}})


def save_hhi(dataset: InteractionDataset, path: str | Path) -> Path:
    """Write recordings with ``human`` and ``partner`` streams in the HHI schema (atomically)."""
    return save_back_to_back(dataset, Path(path), STREAMS, "HHI")
