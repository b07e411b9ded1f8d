"""Helpers shared by the importers: safe npz access, cutting back-to-back trials, and the
schema-driven reader/writer of the back-to-back ``.npz`` layouts (HRI, HHI)."""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Mapping

import numpy as np

from ..atomic import atomic_path
from ..dataset import InteractionDataset
from ..errors import DataError
from ..frames import fill_streams
from ..recording import Recording


class NpzReader:
    """Read keys of an ``.npz`` without pickle, with errors that name file and key."""

    def __init__(self, path: Path, allow_pickle: bool = False):
        self.path = path
        try:
            self._npz = np.load(path, allow_pickle=allow_pickle)
        except FileNotFoundError:
            raise DataError("no such file", source=str(path)) from None
        except Exception as exc:  # zipfile/bad magic/etc.
            raise DataError(f"not a readable .npz archive ({exc})", source=str(path)) from None
        if not hasattr(self._npz, "files"):
            raise DataError("a .npy array, not an .npz archive of named arrays", source=str(path))
        self.files = set(self._npz.files)

    def __contains__(self, key: str) -> bool:
        return key in self.files

    def get(self, key: str, default=None):
        return self[key] if key in self.files else default

    def __getitem__(self, key: str) -> np.ndarray:
        if key not in self.files:
            raise DataError(f"missing key; the file has {sorted(self.files)}", source=str(self.path), field=key)
        try:
            return self._npz[key]
        except ValueError as exc:
            if "allow_pickle" in str(exc):
                raise DataError("holds Python objects (pickle); loading a pickle runs code, so it is "
                                "refused unless you opt in with allow_pickle=True (CLI: --allow-pickle)",
                                source=str(self.path), field=key) from None
            raise DataError(str(exc), source=str(self.path), field=key) from None

    def close(self):
        self._npz.close()


def lengths_from(reader: NpzReader, n_frames: int) -> np.ndarray:
    """Validated per-trial ``lengths`` summing to ``n_frames``."""
    lengths = np.asarray(reader["lengths"])
    src = str(reader.path)
    if lengths.ndim != 1 or lengths.size == 0 or lengths.dtype.kind not in "iu":
        raise DataError(f"expected a non-empty 1-D integer array, got {lengths.dtype} {lengths.shape}",
                        source=src, field="lengths")
    if np.any(lengths <= 0):
        k = int(np.flatnonzero(lengths <= 0)[0])
        raise DataError(f"empty trial (length {int(lengths[k])})", source=src, field="lengths", trial=k)
    if int(lengths.sum()) != n_frames:
        raise DataError(f"lengths sum to {int(lengths.sum())} but the streams have {n_frames} frames",
                        source=src, field="lengths")
    return lengths.astype(np.int64)


def per_trial_strings(reader: NpzReader, key: str, n_trials: int) -> list[str]:
    arr = np.asarray(reader[key])
    if arr.shape != (n_trials,):
        raise DataError(f"expected one entry per trial ({n_trials}), got shape {arr.shape}",
                        source=str(reader.path), field=key)
    return [str(a) for a in arr]


def column_names(reader: NpzReader, key: str, default: tuple[str, ...], width: int, stream: str) -> tuple[str, ...]:
    names = tuple(str(c) for c in reader.get(key, np.asarray(default)))
    if len(names) != width:
        raise DataError(f"{len(names)} column names for {width} columns of '{stream}'",
                        source=str(reader.path), field=key)
    return names


def stream_array(reader: NpzReader, key: str, width: int | None) -> np.ndarray:
    arr = np.asarray(reader[key])
    if arr.ndim != 2 or arr.dtype.kind not in "fiu":
        raise DataError(f"expected a numeric (frames, channels) array, got {arr.dtype} {arr.shape}",
                        source=str(reader.path), field=key)
    if width is not None and arr.shape[1] != width:
        raise DataError(f"wrong number of columns: {arr.shape[1]}, expected {width}",
                        source=str(reader.path), field=key)
    return arr.astype(np.float32)


def cut_trials(streams: Mapping[str, np.ndarray], lengths: np.ndarray, *, source: str,
               max_gap: int) -> list[tuple[dict[str, np.ndarray], int]]:
    """Cut back-to-back stream arrays into trials and repair short NaN gaps.

    Returns one ``(streams, number of interpolated frames)`` pair per trial.
    """
    bounds = np.concatenate([[0], np.cumsum(lengths)])
    return [fill_streams({name: arr[bounds[k]:bounds[k + 1]] for name, arr in streams.items()},
                         max_gap=max_gap, source=source, trial=k)
            for k in range(len(lengths))]


def active_from(reader: NpzReader, n_frames: int) -> np.ndarray:
    active = reader.get("active")
    if active is None:
        return np.ones(n_frames, bool)
    active = np.asarray(active)
    if active.shape != (n_frames,):
        raise DataError(f"expected shape ({n_frames},), got {active.shape}", source=str(reader.path),
                        field="active")
    return active.astype(bool)


def rate_from(reader: NpzReader) -> float:
    rate = reader["rate_hz"]
    try:
        rate = float(rate)
    except (TypeError, ValueError):
        raise DataError(f"expected a number, got {rate!r}", source=str(reader.path), field="rate_hz") from None
    if not rate > 0:
        raise DataError(f"rate must be positive, got {rate}", source=str(reader.path), field="rate_hz")
    return rate


# --------------------------------------------------------------- schemas


@dataclass(frozen=True)
class StreamKey:
    """One stream of a back-to-back ``.npz`` schema."""

    key: str                 #: array key in the file, shape (N, width)
    stream: str              #: stream name in the Recording
    width: int
    columns_key: str         #: key of the channel names (optional in the file)
    default_columns: tuple[str, ...]
    unit: str


def load_back_to_back(path: Path, streams: tuple[StreamKey, ...], *, max_gap: int,
                      meta: dict | None = None) -> InteractionDataset:
    """Read a schema of streams stored back to back with ``lengths``/``action`` (+ optional
    ``active``, ``split``, channel names, ``rate_hz``) into recordings."""
    path = Path(path)
    rd = NpzReader(path)
    src = str(path)
    arrays = {sk.stream: stream_array(rd, sk.key, sk.width) for sk in streams}
    n = {sk.key: arrays[sk.stream].shape[0] for sk in streams}
    if len(set(n.values())) != 1:
        first, *rest = streams
        other = next(sk for sk in rest if n[sk.key] != n[first.key])
        raise DataError(f"inconsistent lengths: {first.key} has {n[first.key]} frames, {other.key} {n[other.key]}",
                        source=src, field=other.key)
    n_frames = n[streams[0].key]
    lengths = lengths_from(rd, n_frames)
    actions = per_trial_strings(rd, "action", len(lengths))
    splits = per_trial_strings(rd, "split", len(lengths)) if "split" in rd else [None] * len(lengths)
    splits = [s or None for s in splits]
    channels = {sk.stream: column_names(rd, sk.columns_key, sk.default_columns, sk.width, sk.key) for sk in streams}
    units = {sk.stream: sk.unit for sk in streams}
    rate = rate_from(rd)
    active = active_from(rd, n_frames)
    trials = cut_trials(arrays, lengths, source=src, max_gap=max_gap)
    bounds = np.concatenate([[0], np.cumsum(lengths)])
    recs = [Recording(streams=t, channels=channels, units=units, rate_hz=rate, action=actions[k],
                      active=active[bounds[k]:bounds[k + 1]], source=src, trial=k, split=splits[k],
                      meta={**(meta or {}), "interpolated_frames": filled})
            for k, (t, filled) in enumerate(trials)]
    rd.close()
    return InteractionDataset(recs, name=src)


def save_back_to_back(dataset: InteractionDataset, path: Path, streams: tuple[StreamKey, ...],
                      schema: str) -> Path:
    """Atomically write recordings in a back-to-back schema (the inverse of :func:`load_back_to_back`)."""
    recs = list(dataset)
    if not recs:
        raise DataError("nothing to write: the dataset is empty", source=str(path))
    for r in recs:
        for sk in streams:
            if sk.stream not in r.streams:
                raise DataError(f"{schema} files need a '{sk.stream}' stream", source=r.source, field=sk.stream,
                                trial=r.trial)
    rate = dataset.rate_hz
    arrays = {sk.key: np.concatenate([r[sk.stream] for r in recs]) for sk in streams}
    arrays.update({sk.columns_key: np.array(recs[0].channels[sk.stream]) for sk in streams})
    with atomic_path(path, suffix=".npz") as tmp:
        np.savez_compressed(
            tmp, **arrays,
            lengths=np.array([r.n_frames for r in recs], np.int64),
            action=np.array([r.action for r in recs]),
            active=np.concatenate([r.active for r in recs]),
            split=np.array([r.split or "" for r in recs]),
            rate_hz=np.float64(rate),
        )
    return Path(path)
