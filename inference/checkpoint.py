"""Run directories and stage checkpoints.

``RUN/config.toml`` (the resolved variant), ``RUN/stage{1..4}.pt`` (state dict,
normalisation statistics, channel names, package versions, fit summary; loadable with
``torch.load(weights_only=True)``), ``RUN/log.jsonl`` (losses per step). Every write is
atomic (temporary file, then rename).
"""
from __future__ import annotations

import json
import platform
from importlib import metadata
from pathlib import Path
from typing import Any

import torch

from recordings.atomic import atomic_path, write_text


def package_versions() -> dict[str, str]:
    out = {"python": platform.python_version()}
    for pkg in ("torch", "pyro-ppl", "numpy", "scipy", "imitating-by-generating"):
        try:
            out[pkg] = metadata.version(pkg)
        except metadata.PackageNotFoundError:
            out[pkg] = "unknown"
    return out


def stage_path(run: Path, stage: int) -> Path:
    return Path(run) / f"stage{stage}.pt"


def save_stage(run: Path, stage: int, payload: dict[str, Any]) -> Path:
    """Atomically write ``RUN/stage{stage}.pt``."""
    path = stage_path(run, stage)
    with atomic_path(path) as tmp:
        torch.save({**payload, "stage": stage, "versions": package_versions()}, tmp)
    return path


def load_stage(run: Path, stage: int) -> dict[str, Any]:
    path = stage_path(run, stage)
    if not path.exists():
        raise FileNotFoundError(f"{path}: no checkpoint for stage {stage}")
    return torch.load(path, weights_only=True, map_location="cpu")


class JsonlLog:
    """Append-only ``log.jsonl``; each record is one line written with one ``write`` call."""

    def __init__(self, path: Path):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._fh = open(self.path, "a", buffering=1)

    def __call__(self, record: dict) -> None:
        self._fh.write(json.dumps(record) + "\n")

    def close(self) -> None:
        self._fh.close()


def write_config(run: Path, text: str) -> Path:
    return write_text(Path(run) / "config.toml", text)
