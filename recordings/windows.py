"""Padded sequences and sliding windows ``x_{t:t+w}`` with lengths and masks.

Shapes (B trials, T_max the longest trial, w the window, D channels):

* :func:`pad_sequences` -> ``x (B, T_max, D)``, ``mask (B, T_max)``.
* :func:`make_windows` -> :class:`Windows` with ``x (B, T_max, w, D)``; window ``t`` of
  trial ``b`` holds frames ``t .. t+w-1``, zero-padded past the trial's end.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from .errors import DataError
from .recording import Recording


def pad_sequences(recordings: Sequence[Recording], stream: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Stack one stream of several recordings, zero-padded to the longest.

    Returns ``x (B, T_max, D)`` float32, ``mask (B, T_max)`` bool (True on real frames)
    and ``lengths (B,)`` int64.
    """
    if not recordings:
        raise DataError("no recordings to pad", field="recordings")
    lengths = np.array([r.n_frames for r in recordings], dtype=np.int64)
    D = recordings[0][stream].shape[1]
    x = np.zeros((len(recordings), int(lengths.max()), D), np.float32)
    for b, r in enumerate(recordings):
        if r[stream].shape[1] != D:
            raise DataError(f"{r[stream].shape[1]} channels, expected {D}", source=r.source,
                            field=stream, trial=r.trial)
        x[b, : lengths[b]] = r[stream]
    mask = np.arange(x.shape[1])[None, :] < lengths[:, None]
    return x, mask, lengths


@dataclass(frozen=True)
class Windows:
    """Sliding windows of one stream over several trials.

    Attributes
    ----------
    x:
        ``(B, T_max, w, D)`` float32: ``x[b, t, k] = frame t + k`` of trial ``b`` (0 past its end).
    frame_mask:
        ``(B, T_max, w)`` bool: True where frame ``t + k`` lies inside trial ``b``.
    step_mask:
        ``(B, T_max)`` bool: True where the whole window lies inside the trial
        (``t <= length_b - w``); the windows a model is fitted on.
    lengths:
        ``(B,)`` int64 frames per trial.
    """

    x: np.ndarray
    frame_mask: np.ndarray
    step_mask: np.ndarray
    lengths: np.ndarray

    @property
    def window(self) -> int:
        return self.x.shape[2]

    def complete(self) -> np.ndarray:
        """All complete windows, ``(N, w, D)`` with ``N = sum(max(0, length_b - w + 1))``."""
        return self.x[self.step_mask]


def make_windows(recordings: Sequence[Recording], stream: str, window: int) -> Windows:
    """Windows ``x_{t:t+w}`` of ``stream`` for every start frame ``t`` of every trial."""
    if not isinstance(window, (int, np.integer)) or window < 1:
        raise DataError(f"window must be a positive integer, got {window!r}", field="window")
    seq, mask, lengths = pad_sequences(recordings, stream)
    B, T, D = seq.shape
    padded = np.concatenate([seq, np.zeros((B, window - 1, D), np.float32)], axis=1)
    pmask = np.concatenate([mask, np.zeros((B, window - 1), bool)], axis=1)
    # sliding_window_view puts the window axis last: (B, T, D, w) -> (B, T, w, D)
    x = np.lib.stride_tricks.sliding_window_view(padded, window, axis=1)[:, :T].transpose(0, 1, 3, 2)
    fmask = np.lib.stride_tricks.sliding_window_view(pmask, window, axis=1)[:, :T]
    step_mask = np.arange(T)[None, :] <= (lengths[:, None] - window)
    return Windows(x=np.ascontiguousarray(x), frame_mask=np.ascontiguousarray(fmask),
                   step_mask=step_mask, lengths=lengths)
