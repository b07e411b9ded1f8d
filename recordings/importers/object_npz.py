"""The object-array ``.npz`` layout of public preprocessing code.

Keys ``train_data`` / ``test_data`` (object arrays of per-trial ``(T, D)`` arrays) and
``train_labels`` / ``test_labels`` (one label per trial, or per frame). Reading object
arrays needs pickle, and loading a pickle runs code: the importer refuses unless the
caller opts in with ``allow_pickle=True`` (CLI: ``--allow-pickle``).

The columns are interpreted from ``D``: 9 = one human (shoulder, elbow, wrist xyz),
16 = human + YuMi joints (7), 18 = two humans. Integer labels index
:data:`~recordings.recording.ACTIONS` unless ``actions`` is given.
"""
from __future__ import annotations

from pathlib import Path
from typing import Sequence

import numpy as np

from ..dataset import InteractionDataset
from ..errors import DataError
from ..frames import DEFAULT_MAX_GAP, fill_streams
from ..recording import ACTIONS, HUMAN_CHANNELS, ROBOT_CHANNELS, Recording
from ._common import NpzReader

LAYOUTS = {
    9: (("human", HUMAN_CHANNELS, "m"),),
    16: (("human", HUMAN_CHANNELS, "m"), ("robot", ROBOT_CHANNELS, "rad")),
    18: (("human", HUMAN_CHANNELS, "m"), ("partner", HUMAN_CHANNELS, "m")),
}
KEYS = ("train_data",)


def _label(lab, actions: Sequence[str], src: str, field: str, trial: int) -> str:
    lab = np.asarray(lab)
    if lab.ndim > 0:  # per-frame labels
        flat = lab.reshape(-1)
        if flat.size == 0:
            raise DataError("empty label", source=src, field=field, trial=trial)
        if not np.all(flat == flat[0]):
            raise DataError("per-frame labels change within the trial", source=src, field=field, trial=trial)
        lab = flat[0]
    lab = lab.item() if hasattr(lab, "item") else lab
    if isinstance(lab, (int, np.integer)) or (isinstance(lab, float) and float(lab).is_integer()):
        i = int(lab)
        if not 0 <= i < len(actions):
            raise DataError(f"label {i} outside 0..{len(actions) - 1} ({', '.join(actions)})",
                            source=src, field=field, trial=trial)
        return actions[i]
    return str(lab)


def load_object_npz(path: str | Path, *, allow_pickle: bool = False, rate_hz: float = 40.0,
                    actions: Sequence[str] = ACTIONS, max_gap: int = DEFAULT_MAX_GAP) -> InteractionDataset:
    """Read the object-array layout (needs ``allow_pickle=True``)."""
    path = Path(path)
    src = str(path)
    if not allow_pickle:
        raise DataError("this object-array .npz layout needs pickle to read, and loading a pickle runs "
                        "code from the file: pass allow_pickle=True (CLI: --allow-pickle) only for files "
                        "you trust", source=src, field="train_data")
    rd = NpzReader(path, allow_pickle=True)
    recs = []
    for part in ("train", "test"):
        key = f"{part}_data"
        if key not in rd:
            continue
        data = rd[key]
        labels = rd[f"{part}_labels"]
        if len(labels) != len(data):
            raise DataError(f"{len(labels)} labels for {len(data)} trials", source=src, field=f"{part}_labels")
        for k, trial in enumerate(data):
            trial = np.asarray(trial)
            if trial.dtype.kind not in "fiu" or trial.ndim != 2:
                raise DataError("each trial must be a numeric (T, D) array", source=src, field=key, trial=k)
            if trial.shape[0] == 0:
                raise DataError("empty trial (0 frames)", source=src, field=key, trial=k)
            layout = LAYOUTS.get(trial.shape[1])
            if layout is None:
                raise DataError(f"wrong number of columns: {trial.shape[1]}; supported widths "
                                f"{sorted(LAYOUTS)} (human / human+robot / two humans)",
                                source=src, field=key, trial=k)
            trial = trial.astype(np.float32)
            segments, channels, units, col = {}, {}, {}, 0
            for name, chans, unit in layout:
                segments[name] = trial[:, col:col + len(chans)]
                channels[name], units[name] = chans, unit
                col += len(chans)
            streams, filled = fill_streams(segments, max_gap=max_gap, source=src, trial=k, field=key)
            recs.append(Recording(streams=streams, channels=channels, units=units, rate_hz=rate_hz,
                                  action=_label(labels[k], actions, src, f"{part}_labels", k),
                                  active=np.ones(trial.shape[0], bool), source=src, trial=f"{part}#{k}",
                                  split=part, meta={"interpolated_frames": filled}))
    rd.close()
    if not recs:
        raise DataError("no train_data or test_data arrays", source=src)
    return InteractionDataset(recs, name=src)
