"""Run directories and stage checkpoints.

A run directory is self-contained: everything evaluation, the checks and the closed loop
need is inside it, so it can be moved to another machine without its training files.

* ``RUN/config.toml`` -- the resolved variant;
* ``RUN/stage{1..4}.pt`` -- state dict, normalisation statistics, channel names, package
  versions, fit summary, checkpoint format (``torch.load(weights_only=True)``);
* ``RUN/run.json`` -- the manifest (schema ``ibg.run/1``): channel names and counts, the
  human representation, the robot's joint ranges, home pose and gestures over the
  training trials, and SHA-256 digests of every training trial (test trials equal to one
  are refused);
* ``RUN/hri_train.npz``, ``RUN/hri_val.npz`` -- the human-robot training and validation
  trials in the run's representation (what Raw HR / Raw R and the baselines are fitted on);
* ``RUN/log.jsonl`` -- losses per step (``stage``, ``step``, ``loss``, ``val_loss`` where
  validated; ``"phase": "finetune_hri"`` on the steps that fine-tune stages 1-2 on the HRI
  humans; ``kept_val_loss``, ``kept_steps`` where ``train.keep_top`` averaged the best states).

Every write is atomic (temporary file, then rename). Reading a truncated, corrupted or
incompatible file raises :class:`RunError` naming the file and what is wrong.
"""
from __future__ import annotations

import hashlib
import json
import platform
import tomllib
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np
import torch

from recordings.atomic import atomic_path, write_text
from recordings.errors import DataError

#: Version of the checkpoint payload; older or newer ones are refused with a clear error.
CHECKPOINT_FORMAT = 2
MANIFEST_SCHEMA = "ibg.run/1"
PAYLOAD_KEYS = ("state_dict", "normalisers", "channels", "human_streams", "variant", "stage")


class RunError(DataError):
    """A run directory or one of its files is missing, unreadable or incompatible."""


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
        torch.save({**payload, "stage": stage, "format": CHECKPOINT_FORMAT, "versions": package_versions()}, tmp)
    return path


def load_stage(run: Path, stage: int) -> dict[str, Any]:
    """The payload of ``RUN/stage{stage}.pt``, checked: readable, our format, complete."""
    path = stage_path(run, stage)
    if not path.exists():
        raise FileNotFoundError(f"{path}: no checkpoint for stage {stage}")
    try:
        payload = torch.load(path, weights_only=True, map_location="cpu")
    except Exception as exc:   # truncated zip, bad magic, pickle refused by weights_only, ...
        raise RunError(f"not a readable checkpoint (truncated or corrupted?): {type(exc).__name__}: "
                       f"{str(exc).splitlines()[0] if str(exc) else ''}", source=str(path)) from None
    if not isinstance(payload, dict):
        raise RunError(f"not a checkpoint of this project (a {type(payload).__name__})", source=str(path))
    fmt = payload.get("format")
    if fmt != CHECKPOINT_FORMAT:
        raise RunError(f"checkpoint format {fmt!r}, this version reads format {CHECKPOINT_FORMAT} "
                       f"(written by {payload.get('versions', {}).get('imitating-by-generating', 'an unknown version')}); "
                       "retrain the run with this version", source=str(path))
    missing = [k for k in PAYLOAD_KEYS if k not in payload]
    if missing:
        raise RunError(f"checkpoint lacks {missing}", source=str(path))
    if payload["stage"] != stage:
        raise RunError(f"holds stage {payload['stage']}, expected stage {stage}", source=str(path))
    return payload


def load_into(run: Path, stage: int, module: torch.nn.Module) -> dict[str, Any]:
    """Load ``RUN/stage{stage}.pt`` into ``module``; a shape or key mismatch names the file."""
    payload = load_stage(run, stage)
    try:
        module.load_state_dict(payload["state_dict"])
    except RuntimeError as exc:
        raise RunError(f"does not fit the model its config.toml describes: {str(exc).splitlines()[0]} "
                       "(config and checkpoints from different runs?)", source=str(stage_path(run, stage))) from None
    return payload


def read_config(run: Path):
    """The variant of ``RUN/config.toml``."""
    from .variant import VariantError, variant_from_dict

    path = Path(run) / "config.toml"
    if not path.exists():
        raise RunError("not a run directory (no config.toml); make one with `ibg train`", source=str(run))
    try:
        return variant_from_dict(tomllib.loads(path.read_text()))
    except (tomllib.TOMLDecodeError, VariantError) as exc:
        raise RunError(f"invalid run configuration: {exc}", source=str(path)) from None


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


# ------------------------------------------------------------------ manifest
def trial_digest(rec, stream: str) -> str:
    """SHA-256 of a trial's whole ``stream`` (float32 bytes): equal digests, equal trials."""
    return hashlib.sha256(np.ascontiguousarray(rec.streams[stream], np.float32).tobytes()).hexdigest()


def write_manifest(run: Path, manifest: dict) -> Path:
    return write_text(Path(run) / "run.json", json.dumps({"schema": MANIFEST_SCHEMA, **manifest}, indent=1))


def read_manifest(run: Path) -> dict:
    path = Path(run) / "run.json"
    if not path.exists():
        raise RunError("no run.json (a run made by an older version, or an unfinished one); retrain it",
                       source=str(run))
    try:
        m = json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise RunError(f"not valid JSON ({exc})", source=str(path)) from None
    if m.get("schema") != MANIFEST_SCHEMA:
        raise RunError(f"schema {m.get('schema')!r}, expected {MANIFEST_SCHEMA!r}", source=str(path))
    return m
