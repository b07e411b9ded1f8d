"""Frame hygiene: missing frames (NaN gaps) and timestamps.

Real skeleton trackers drop frames. :func:`fill_gaps` linearly interpolates runs of
missing values up to ``max_gap`` frames (with a :class:`DataWarning`) and refuses
longer runs, naming the trial and the frame range.
"""
from __future__ import annotations

import warnings

import numpy as np

from .errors import DataError, DataWarning

#: Default longest gap (frames) that is interpolated rather than refused.
DEFAULT_MAX_GAP = 10


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """[start, stop) index pairs of the True runs of a 1-D bool array."""
    padded = np.concatenate([[False], mask, [False]])
    edges = np.flatnonzero(np.diff(padded.astype(np.int8)))
    return list(zip(edges[::2].tolist(), edges[1::2].tolist()))


def missing_frames(arr: np.ndarray) -> np.ndarray:
    """``(T,)`` bool: frames where any channel of ``arr`` (T, D) is NaN or infinite."""
    return ~np.all(np.isfinite(arr), axis=1)


def fill_gaps(arr: np.ndarray, *, max_gap: int = DEFAULT_MAX_GAP, source: str | None = None,
              field: str | None = None, trial: int | str | None = None) -> tuple[np.ndarray, int]:
    """Interpolate short runs of missing frames in ``arr`` (T, D).

    A frame is missing where any of its channels is NaN/inf; the whole frame is then
    interpolated linearly between the nearest good frames (held constant at the trial's
    ends). Returns ``(filled copy, number of frames filled)``.

    Raises
    ------
    DataError
        If a run longer than ``max_gap`` frames is missing, or every frame is missing.
    """
    arr = np.array(arr, dtype=np.float32, copy=True)
    if max_gap < 0:
        raise ValueError(f"max_gap must be >= 0, got {max_gap}")
    bad = missing_frames(arr)
    if not bad.any():
        return arr, 0
    if bad.all():
        raise DataError("every frame is missing", source=source, field=field, trial=trial)
    runs = _runs(bad)
    too_long = [(a, b) for a, b in runs if b - a > max_gap]
    if too_long:
        a, b = too_long[0]
        raise DataError(f"{b - a} consecutive missing frames (frames {a}..{b - 1}) exceed the "
                        f"interpolation limit of {max_gap}; "
                        f"{len(too_long)} such gap(s) in total", source=source, field=field, trial=trial)
    t = np.arange(arr.shape[0])
    good = ~bad
    for d in range(arr.shape[1]):
        arr[bad, d] = np.interp(t[bad], t[good], arr[good, d])
    warnings.warn(f"file {source}, field '{field}', trial {trial}: interpolated {int(bad.sum())} "
                  f"missing frames in {len(runs)} gap(s) (longest {max(b - a for a, b in runs)})",
                  DataWarning, stacklevel=2)
    return arr, int(bad.sum())


def fill_streams(segments: dict[str, np.ndarray], *, max_gap: int, source: str | None, trial: int | str,
                 field: str | None = None) -> tuple[dict[str, np.ndarray], int]:
    """:func:`fill_gaps` on every stream of one trial.

    ``field`` names the file field in messages (default: each stream's own name).
    Returns ``(repaired streams, largest number of frames filled in any stream)``.
    """
    out, filled = {}, 0
    for name, arr in segments.items():
        out[name], n = fill_gaps(arr, max_gap=max_gap, source=source, field=field or name, trial=trial)
        filled = max(filled, n)
    return out, filled


def check_timestamps(time_s: np.ndarray, *, source: str | None = None,
                     field: str = "TIME", rtol: float = 0.5) -> float:
    """Check that timestamps increase strictly and evenly; return the median rate in Hz.

    Raises
    ------
    DataError
        On non-increasing timestamps (naming the first offending row) or on steps
        deviating from the median step by more than ``rtol`` (relative).
    """
    time_s = np.asarray(time_s, dtype=np.float64)
    if time_s.ndim != 1 or time_s.size < 2:
        raise DataError(f"need at least two timestamps, got shape {time_s.shape}", source=source, field=field)
    if not np.all(np.isfinite(time_s)):
        row = int(np.flatnonzero(~np.isfinite(time_s))[0])
        raise DataError(f"non-finite timestamp at row {row}", source=source, field=field)
    dt = np.diff(time_s)
    if np.any(dt <= 0):
        row = int(np.flatnonzero(dt <= 0)[0]) + 1
        raise DataError(f"timestamps are not strictly increasing at row {row} "
                        f"({time_s[row - 1]:.6g} s -> {time_s[row]:.6g} s)", source=source, field=field)
    step = float(np.median(dt))
    off = np.abs(dt - step) > rtol * step
    if np.any(off):
        row = int(np.flatnonzero(off)[0]) + 1
        raise DataError(f"uneven timestamp step at row {row}: {dt[row - 1]:.6g} s against a median "
                        f"step of {step:.6g} s (dropped rows?)", source=source, field=field)
    return 1.0 / step
