"""Resampling a recording to a target frame rate (scipy cubic splines).

NuiSI is tracked at 30 Hz; the models run at 40 Hz. Streams are interpolated with a
cubic spline through the original frames (``scipy.interpolate.make_interp_spline``);
when down-sampling, the signal is first low-pass filtered (``scipy.signal``, zero phase)
below the new Nyquist frequency to avoid aliasing. The ``active`` mask is carried over
by nearest frame.
"""
from __future__ import annotations

import numpy as np
from scipy import interpolate, signal

from .recording import Recording


def resample_array(x: np.ndarray, rate_in: float, rate_out: float) -> np.ndarray:
    """Resample ``x`` (T, D) from ``rate_in`` to ``rate_out`` Hz.

    The output covers the same time span: frames at ``k / rate_out`` for
    ``0 <= k / rate_out <= (T - 1) / rate_in``. Returns ``(T', D)`` float32.
    """
    x = np.asarray(x, dtype=np.float64)
    T = x.shape[0]
    if rate_in <= 0 or rate_out <= 0:
        raise ValueError(f"rates must be positive, got {rate_in} -> {rate_out}")
    if np.isclose(rate_in, rate_out):
        return x.astype(np.float32)
    t_in = np.arange(T) / rate_in
    n_out = int(np.floor((T - 1) / rate_in * rate_out + 1e-9)) + 1
    t_out = np.arange(n_out) / rate_out
    if T < 4:
        out = np.stack([np.interp(t_out, t_in, x[:, d]) for d in range(x.shape[1])], axis=1)
        return out.astype(np.float32)
    if rate_out < rate_in and T > 15:
        b, a = signal.butter(4, 0.9 * rate_out / rate_in)
        x = signal.filtfilt(b, a, x, axis=0, padtype="odd", padlen=min(3 * max(len(a), len(b)), T - 1))
    spline = interpolate.make_interp_spline(t_in, x, k=3, axis=0)
    return spline(t_out).astype(np.float32)


def resample_recording(rec: Recording, rate_hz: float) -> Recording:
    """A copy of ``rec`` at ``rate_hz`` (every stream and the active mask)."""
    if np.isclose(rec.rate_hz, rate_hz):
        return rec
    streams = {k: resample_array(v, rec.rate_hz, rate_hz) for k, v in rec.streams.items()}
    n_out = next(iter(streams.values())).shape[0]
    idx = np.clip(np.rint(np.arange(n_out) / rate_hz * rec.rate_hz).astype(int), 0, rec.n_frames - 1)
    return rec.with_streams(streams, active=rec.active[idx], rate_hz=rate_hz)
