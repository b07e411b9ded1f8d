"""Helpers shared by the importers: safe npz access and cutting back-to-back trials."""
from __future__ import annotations

from pathlib import Path
from typing import Mapping

import numpy as np

from ..errors import DataError
from ..frames import fill_gaps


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
    out = []
    for k in range(len(lengths)):
        trial, filled = {}, 0
        for name, arr in streams.items():
            seg = arr[bounds[k]:bounds[k + 1]]
            trial[name], n = fill_gaps(seg, max_gap=max_gap, source=source, field=name, trial=k)
            filled = max(filled, n)
        out.append((trial, filled))
    return out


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
