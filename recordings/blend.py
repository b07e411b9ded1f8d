"""A trial between two trials of one gesture: aligned in time, then averaged (training-time augmentation).

Two demonstrations of one gesture differ in when and how far each partner moves. Aligning them by
dynamic time warping on every stream together (the person and the robot) pairs the frames that
play the same part of the interaction; a weighted average of the paired frames *and of their
times* is an interaction that lies between the two, in its timing (who moves first, how long the
reach takes) as well as in its poses. The stage-4 fit then sees trials of the demonstrator's
kind that it was not given (:func:`inference.data.hri_blends`, ``data.hri_blend_copies``).
"""
from __future__ import annotations

import numpy as np
from dtaidistance import dtw, dtw_ndim

from .recording import Recording


def aligned_blend(a: Recording, b: Recording, weight: float, *, scales: dict[str, np.ndarray] | None = None,
                  window: int | None = None) -> Recording:
    """``(1 - weight) a + weight b`` along their DTW alignment.

    ``a``, ``b``: trials of one gesture with the same streams and rate; every stream of shape
    ``(T_a, D)`` / ``(T_b, D)``. The alignment runs on all streams together, each channel divided by
    ``scales[stream] (D,)`` (default: 1); ``window``: the most frames it may warp (default: none).
    Along the warping path ``(i_k, j_k)`` the blend has frame ``(1 - w) a[i_k] + w b[j_k]`` at time
    ``(1 - w) i_k + w j_k``, resampled to whole frames (``round((1 - w)(T_a - 1) + w (T_b - 1)) + 1``
    of them); ``active`` is the blend of the two masks rounded. ``weight`` 0 gives ``a``'s frames.
    Returns a :class:`Recording` with ``a``'s metadata (its trial id unchanged: the caller names it).
    """
    if not 0.0 <= weight <= 1.0:
        raise ValueError(f"aligned_blend: weight must be in [0, 1], got {weight}")
    if a.action != b.action:
        raise ValueError(f"aligned_blend: trials {a.trial!r} ({a.action}) and {b.trial!r} ({b.action}) are not "
                         "of one gesture")
    if set(a.streams) != set(b.streams) or a.rate_hz != b.rate_hz:
        raise ValueError(f"aligned_blend: trials {a.trial!r} and {b.trial!r} differ in streams or rate")
    names = sorted(a.streams)
    scales = scales or {}

    def features(r):
        cols = [np.asarray(r.streams[s], float) / np.asarray(scales.get(s, 1.0), float) for s in names]
        return np.ascontiguousarray(np.concatenate(cols, axis=1), dtype=np.double)

    fa, fb = features(a), features(b)
    if not (np.isfinite(fa).all() and np.isfinite(fb).all()):
        raise ValueError(f"aligned_blend: trial {a.trial!r} or {b.trial!r} holds non-finite frames")
    kw = {} if window is None else {"window": int(window)}
    _, acc = dtw_ndim.warping_paths(fa, fb, use_c=True, **kw)      # the C matrix (warping_path's loop is Python)
    path = np.asarray(dtw.best_path(acc))
    i, j = path[:, 0], path[:, 1]
    w = float(weight)
    # strictly increasing for 0 < w < 1; at w = 0 or 1 the path repeats a frame of the weighted trial: keep one each
    t, keep = np.unique((1.0 - w) * i + w * j, return_index=True)
    i, j = i[keep], j[keep]
    frames = int(round((1.0 - w) * (len(fa) - 1) + w * (len(fb) - 1))) + 1
    grid = np.arange(frames, dtype=float)

    def resampled(x):
        x = np.asarray(x, float)
        return np.stack([np.interp(grid, t, x[:, c]) for c in range(x.shape[1])], axis=1)

    streams = {s: resampled((1.0 - w) * np.asarray(a.streams[s], float)[i] + w * np.asarray(b.streams[s], float)[j])
               .astype(np.asarray(a.streams[s]).dtype) for s in names}
    act = (1.0 - w) * np.asarray(a.active, float)[i] + w * np.asarray(b.active, float)[j]
    active = np.interp(grid, t, act) >= 0.5
    return a.with_streams(streams, active=active)
