"""The loop survives its sensor: screening the human stream, and faults to test it with.

A skeleton tracker drops frames, repeats them, jumps, and stops. :class:`HumanGuard`
screens every human frame before any method sees it:

* a non-finite frame (NaN, inf) or a missing one (``None``: the stream ended) is
  ``missing``;
* a frame equal to the previous one (delivered twice) is a ``duplicate``: it carries no
  new information about the person, so it is treated as missing;
* a frame whose points jump further from the last accepted frame than a person can move
  (``max_speed_m_s`` per frame elapsed, 5 m/s by default: 0.125 m per 25 ms; the real YuMi partners move at most 0.058 m per frame) is an
  ``outlier``; after ``reacquire`` rejected frames in a row the guard accepts the stream
  again (the person really is there), so a real fast motion cannot lock it out.

Screened frames come back as ``None``: the methods then hold their human state (the
trained models stop advancing the human's recurrent state; the robot keeps being driven
by the last ``d``) and the robot keeps moving within its limits. :attr:`HumanGuard.counts`
is what ``interact.json`` reports as imputed.

:class:`SensorFaults` injects the faults of the issue into a recorded stream (one NaN
frame, a burst of missing frames, a frame delivered twice, an outlier jump, the stream
ending early), to test the loop with.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from pgm.kernels import njit

KINDS = ("missing", "duplicate", "outlier")
_NO_FRAME = np.empty(0)


@njit(cache=True, nogil=True, error_model="numpy")
def _largest_jump2(x, last):
    """The largest squared jump of a point (xyz triples) of ``x (Dh,)`` from ``last (Dh,)``
    (``last`` empty: 0), or -1 where a value of ``x`` is not finite. One compiled call: this runs
    in every 40 Hz step, where the seven array operations it replaces cost ~12 us."""
    for i in range(x.shape[0]):
        if not np.isfinite(x[i]):
            return -1.0
    best = 0.0
    if last.shape[0] == 0:
        return best
    for p in range(x.shape[0] // 3):
        s = 0.0
        for k in range(3):
            d = x[3 * p + k] - last[3 * p + k]
            s += d * d
        if s > best:
            best = s
    return best


class HumanGuard:
    """Screen human frames ``(Dh,)`` (xyz triples, m) one at a time; see the module doc."""

    def __init__(self, *, rate_hz: float = 40.0, max_speed_m_s: float = 5.0, reacquire: int = 8):
        if not rate_hz > 0 or not max_speed_m_s > 0:
            raise ValueError("HumanGuard: rate_hz and max_speed_m_s must be positive")
        self.step_m = max_speed_m_s / rate_hz
        self.reacquire = int(reacquire)
        self.reset()

    def reset(self) -> None:
        self.last: np.ndarray | None = None
        self.gap = 0               # frames since the last accepted one
        self.rejected_run = 0
        self.counts = {k: 0 for k in KINDS}
        self.frames = 0

    def __call__(self, frame) -> np.ndarray | None:
        self.frames += 1
        self.gap += 1
        x = None if frame is None else np.asarray(frame, float)
        jump2 = -1.0 if x is None else _largest_jump2(x.ravel(), _NO_FRAME if self.last is None else self.last.ravel())
        if jump2 < 0.0:
            self.counts["missing"] += 1
            return None
        if self.last is not None:
            if jump2 == 0.0:
                self.counts["duplicate"] += 1
                return None
            limit = self.step_m * self.gap
            if jump2 > limit * limit and self.rejected_run < self.reacquire:
                self.counts["outlier"] += 1
                self.rejected_run += 1
                return None
        self.last, self.gap, self.rejected_run = x, 0, 0
        return x

    @property
    def imputed(self) -> int:
        return int(sum(self.counts.values()))

    def report(self) -> dict:
        return {"frames": self.frames, "imputed": self.imputed, **self.counts}


@dataclass
class SensorFaults:
    """Faults injected into a ``(T, Dh)`` human stream (frame indices; ``None``: not injected).

    ``nan_frame``: one NaN frame; ``burst``: ``(start, length)`` missing frames;
    ``duplicate_frame``: frame ``k`` repeats frame ``k - 1``; ``outlier``: ``(frame, metres)``
    a jump of every point along +x; ``end_at``: the stream ends (NaN from there on).
    """

    nan_frame: int | None = None
    burst: tuple[int, int] | None = None
    duplicate_frame: int | None = None
    outlier: tuple[int, float] | None = None
    end_at: int | None = None
    injected: dict = field(default_factory=dict)

    @classmethod
    def all_of_them(cls, T: int) -> "SensorFaults":
        """Every fault of the issue in one stream of ``T`` frames."""
        return cls(nan_frame=T // 10, burst=(T // 4, 10), duplicate_frame=T // 3, outlier=(T // 2, 0.5),
                   end_at=int(0.8 * T))

    def apply(self, human: np.ndarray) -> np.ndarray:
        x = np.array(human, float, copy=True)
        T = len(x)
        self.injected = {}
        if self.nan_frame is not None and self.nan_frame < T:
            x[self.nan_frame] = np.nan
            self.injected["nan_frame"] = 1
        if self.burst is not None:
            s, n = self.burst
            x[s:s + n] = np.nan
            self.injected["burst"] = int(max(0, min(n, T - s)))
        if self.duplicate_frame is not None and 0 < self.duplicate_frame < T:
            x[self.duplicate_frame] = x[self.duplicate_frame - 1]
            self.injected["duplicate"] = 1
        if self.outlier is not None and self.outlier[0] < T:
            k, m = self.outlier
            x[k, 0::3] += m
            self.injected["outlier"] = 1
        if self.end_at is not None and self.end_at < T:
            x[self.end_at:] = np.nan
            self.injected["ended_early"] = int(T - self.end_at)
        return x
