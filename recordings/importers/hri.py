"""The human-robot (HRI) schema of ``buetepage_hri/train.npz``.

Keys: ``human (N, 9)`` m, ``robot (N, 7)`` rad (chain order), ``lengths (B,)``,
``action (B,)``, optional ``active (N,)``, ``human_columns``, ``robot_columns``,
``rate_hz``, and (our extension) an optional ``split (B,)``.
"""
from __future__ import annotations

from pathlib import Path

from ..dataset import InteractionDataset
from ..frames import DEFAULT_MAX_GAP
from ..recording import HUMAN_CHANNELS, ROBOT_CHANNELS
from ._common import StreamKey, load_back_to_back, save_back_to_back

KEYS = ("human", "robot", "lengths", "action")
STREAMS = (StreamKey("human", "human", 9, "human_columns", HUMAN_CHANNELS, "m"),
           StreamKey("robot", "robot", 7, "robot_columns", ROBOT_CHANNELS, "rad"))


def load_hri(path: str | Path, *, max_gap: int = DEFAULT_MAX_GAP) -> InteractionDataset:
    """Read an HRI file into recordings with streams ``human`` and ``robot``."""
    return load_back_to_back(Path(path), STREAMS, max_gap=max_gap)


def save_hri(dataset: InteractionDataset, path: str | Path) -> Path:
    """Write recordings with ``human`` and ``robot`` streams in the HRI schema (atomically)."""
    return save_back_to_back(dataset, Path(path), STREAMS, "HRI")
