"""Online gesture recognition from the person alone: open-end DTW against the training people.

The baselines that are not told the gesture (the interaction ProMP, the DTW Gaussian in
closed loop, the ``gesture_recognised`` playback) must read it from the person observed so
far. :class:`GestureRecogniser` compares the person's whole history since the trial's
onset with every training trial's person by *open-end* dynamic time warping (the history
against the best-matching *prefix* of the demonstration, as in phase estimation for
human-robot collaboration, Maeda et al. 2017) and names the gesture of the nearest
demonstration:

    D[i, j] = c(i, j) + min(D[i-1, j-1], D[i-1, j], D[i, j-1]),   c(i, j) = |x_i - y_j|
    score(demo) = min_j D[n-1, j],          gesture = the gesture of argmin_demo score

with ``x`` the person's frames (every ``stride``-th), ``y`` the demonstration's at the same
rate, both divided per channel by the training people's standard deviation. ``j*`` (the
minimiser) over the demonstration's length is the person's phase. The rows are added one
observed frame at a time (``O(sum of demo lengths)`` per frame, compiled), so a recognition
costs nothing beyond its arithmetic however long the trial.

It replaces the interaction ProMP's earlier recogniser -- the marginal likelihood of its
last 20 frames under each gesture's ProMP -- which named one gesture whatever the person did
(on validation split 100: ``rocket`` for every one of the 8 trials at every second; the
broadest prior wins where 10 frames of a standing person cannot discriminate).
"""
from __future__ import annotations

import numpy as np

from pgm.kernels import njit     # the project's compiled-kernel switch (numba, or plain Python without it)


@njit(cache=True, nogil=True)
def _add_row(x, demos, starts, prev, row, first):
    """One open-end DTW row per demonstration: ``x (D,)`` the new frame, ``demos (N, D)`` the
    demonstrations' frames one after the other (demo ``k`` is ``starts[k]:starts[k + 1]``),
    ``prev (N,)`` the previous rows, into ``row (N,)``."""
    for k in range(len(starts) - 1):
        a, b = starts[k], starts[k + 1]
        left = np.inf
        for j in range(a, b):
            c = 0.0
            for d in range(x.shape[0]):
                e = x[d] - demos[j, d]
                c += e * e
            c = np.sqrt(c)
            if first:
                best = 0.0 if j == a else left
            else:
                best = prev[j]
                if j > a:
                    if prev[j - 1] < best:
                        best = prev[j - 1]
                    if left < best:
                        best = left
            left = c + best
            row[j] = left


class GestureRecogniser:
    """Nearest-demonstration gesture recognition by open-end DTW (see the module).

    Args:
        stride: use every ``stride``-th frame of the person and of the demonstrations (4: 10 Hz
            at the recordings' 40 Hz).
        stream: the recordings' stream that holds the person (``"human"``).
    """

    def __init__(self, *, stride: int = 4, stream: str = "human"):
        if int(stride) < 1:
            raise ValueError(f"stride must be >= 1, got {stride}")
        self.stride, self.stream = int(stride), stream
        self.actions: list[str] = []

    def fit(self, train) -> "GestureRecogniser":
        """``train``: recordings with ``.action`` and ``.streams[stream] (T, D)``."""
        seqs, actions, frames, trials = [], [], [], []
        for i, r in enumerate(train):
            x = np.asarray(r.streams[self.stream], float)
            keep = np.flatnonzero(np.all(np.isfinite(x), 1))
            if len(keep):
                seqs.append(x[keep])
                actions.append(r.action)
                frames.append(keep[::self.stride])
                trials.append(i)
        if not seqs:
            raise ValueError("the gesture recogniser needs at least one training trial with an observed person")
        allx = np.concatenate(seqs)
        self.scale = np.where(allx.std(0) > 1e-9, allx.std(0), 1.0)
        sub = [s[::self.stride] / self.scale for s in seqs]
        self.demos = np.ascontiguousarray(np.concatenate(sub))
        self.starts = np.concatenate([[0], np.cumsum([len(s) for s in sub])]).astype(np.int64)
        self.demo_actions = actions
        #: per demonstration: the index of its training trial (in ``train``'s order) and, per strided
        #: frame, the frame of that trial it is (:meth:`nearest`)
        self.demo_trials = trials
        self.demo_frames = frames
        self.actions = sorted(set(actions))
        self.reset()
        return self

    def reset(self) -> None:
        """A new trial."""
        self._row = np.zeros(len(self.demos))
        self._rows = 0           # rows added (observed frames used)
        self._frames = 0         # frames seen, observed or not
        self._last = -1          # the frame of the last row added

    def observe(self, human) -> None:
        """One frame of the person ``(D,)`` in the fitted stream's representation (``None`` or
        NaN: missing, skipped)."""
        take = self._frames % self.stride == 0
        self._frames += 1
        if not take or human is None:
            return
        x = np.asarray(human, float)
        if x.shape != self.scale.shape or not np.all(np.isfinite(x)):
            return
        new = np.empty_like(self._row)
        _add_row(x / self.scale, self.demos, self.starts, self._row, new, self._rows == 0)
        self._row = new
        self._rows += 1
        self._last = self._frames - 1

    def advance(self, n: int) -> None:
        """``n`` frames pass unobserved."""
        self._frames += int(n)

    def _demo_costs(self) -> np.ndarray:
        """``(K,)``: each demonstration's open-end DTW cost, the smallest entry of its row."""
        return np.minimum.reduceat(self._row, self.starts[:-1])

    def scores(self) -> dict:
        """``{gesture: the nearest demonstration's open-end DTW cost}`` (all 0 before any frame)."""
        if self._rows == 0:
            return {a: 0.0 for a in self.actions}
        out = {a: np.inf for a in self.actions}
        for a, v in zip(self.demo_actions, self._demo_costs()):
            out[a] = min(out[a], float(v))
        return out

    def estimate(self) -> tuple[str, float]:
        """``(gesture, phase)``: the nearest demonstration's gesture and the person's phase in it
        (the end of the best-matching prefix over the demonstration's length, 0..1). Before any
        frame: the first gesture (alphabetically), phase 0."""
        if self._rows == 0:
            return self.actions[0], 0.0
        k = int(np.argmin(self._demo_costs()))          # the first of equal costs, as before
        a, b = self.starts[k], self.starts[k + 1]
        j = int(np.argmin(self._row[a:b]))
        return self.demo_actions[k], (j + 1) / (b - a)

    def nearest(self, k: int) -> list[tuple[int, int]]:
        """The ``k`` nearest demonstrations (cheapest open-end DTW costs, ties in training order) as
        ``(trial, frame)``: the index of the demonstration's training trial and the frame of it that
        the person has reached *now* -- the end of the best-matching prefix, plus the frames that
        passed since the last frame the recogniser used (the person's current frame is matched to
        that demonstration frame). Empty before any frame of the person."""
        if int(k) < 1:
            raise ValueError(f"k must be >= 1, got {k}")
        if self._rows == 0:
            return []
        order = np.argsort(self._demo_costs(), kind="stable")[:int(k)]
        since = self._frames - 1 - self._last
        out = []
        for d in order:
            a, b = self.starts[d], self.starts[d + 1]
            j = int(np.argmin(self._row[a:b]))
            out.append((self.demo_trials[d], int(self.demo_frames[d][j]) + since))
        return out
