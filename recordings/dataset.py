"""A list of recordings, with trial-level splitting, resampling, normalisation and windows."""
from __future__ import annotations

from collections import Counter
from typing import Iterable, Iterator, Mapping, NamedTuple, Sequence, overload

import numpy as np

from .errors import DataError
from .normalise import Normaliser
from .recording import ACTIONS, Recording
from .resample import resample_recording
from .windows import Windows, make_windows, pad_sequences


class Split(NamedTuple):
    """Trial-level split of a dataset (``val`` may be empty)."""

    train: "InteractionDataset"
    val: "InteractionDataset"
    test: "InteractionDataset"


class InteractionDataset(Sequence[Recording]):
    """An ordered collection of :class:`Recording` trials.

    Parameters
    ----------
    recordings:
        The trials.
    name:
        A label for messages and provenance (e.g. the file it was read from).
    """

    def __init__(self, recordings: Iterable[Recording], *, name: str = "<memory>"):
        self._recs = list(recordings)
        self.name = name
        for r in self._recs:
            if not isinstance(r, Recording):
                raise TypeError(f"InteractionDataset holds Recording objects, got {type(r).__name__}")

    # ------------------------------------------------------------- sequence
    def __len__(self) -> int:
        return len(self._recs)

    @overload
    def __getitem__(self, i: int) -> Recording: ...
    @overload
    def __getitem__(self, i: slice) -> "InteractionDataset": ...

    def __getitem__(self, i):
        if isinstance(i, slice):
            return InteractionDataset(self._recs[i], name=self.name)
        return self._recs[i]

    def __iter__(self) -> Iterator[Recording]:
        return iter(self._recs)

    def __repr__(self) -> str:
        return f"InteractionDataset({self.name!r}, {len(self)} trials, actions={dict(self.actions)})"

    # ---------------------------------------------------------- properties
    @property
    def actions(self) -> Counter:
        """Gesture name -> number of trials."""
        return Counter(r.action for r in self._recs)

    @property
    def n_frames(self) -> int:
        return sum(r.n_frames for r in self._recs)

    @property
    def rate_hz(self) -> float:
        """The common frame rate; raises if trials differ (resample first)."""
        rates = {r.rate_hz for r in self._recs}
        if len(rates) != 1:
            raise DataError(f"trials have different rates {sorted(rates)}; resample first",
                            source=self.name, field="rate_hz")
        return rates.pop()

    @property
    def streams(self) -> tuple[str, ...]:
        """Streams present in every trial (in the first trial's order)."""
        if not self._recs:
            return ()
        common = set.intersection(*(set(r.streams) for r in self._recs))
        return tuple(k for k in self._recs[0].streams if k in common)

    # ----------------------------------------------------------- selection
    def filter(self, *, action: str | Sequence[str] | None = None,
               split: str | None = None) -> "InteractionDataset":
        """Trials of the given action(s) and/or published split."""
        if isinstance(action, str):
            action = [action]
        if action is not None:
            unknown = set(action) - set(ACTIONS)
            if unknown:
                raise DataError(f"unknown action(s) {sorted(unknown)}; allowed: {', '.join(ACTIONS)}",
                                field="action")
        keep = [r for r in self._recs
                if (action is None or r.action in action) and (split is None or r.split == split)]
        return InteractionDataset(keep, name=self.name)

    def published_split(self) -> dict[str, "InteractionDataset"]:
        """Split by each trial's published ``split`` label (e.g. NuiSI's train/test)."""
        labels = sorted({r.split for r in self._recs if r.split is not None})
        if not labels:
            raise DataError("no trial carries a published split label", source=self.name, field="split")
        return {lab: self.filter(split=lab) for lab in labels}

    def split(self, *, test: float = 0.2, val: float = 0.0, seed: int = 0) -> Split:
        """Seeded trial-level split, stratified by action.

        Each gesture's trials are shuffled with ``numpy.random.default_rng(seed)`` and
        ``round(test * n)`` go to test, ``round(val * n)`` to validation (at least one
        each where the fraction is positive and the gesture has enough trials, and at
        least one trial always stays in train). Windows are cut afterwards, so no window
        of a test trial can leak into training.
        """
        for nm, frac in (("test", test), ("val", val)):
            if not 0.0 <= frac < 1.0:
                raise DataError(f"fraction must lie in [0, 1), got {frac}", field=nm)
        if test + val >= 1.0:
            raise DataError(f"test + val = {test + val} leaves no training trials", field="test")
        rng = np.random.default_rng(seed)
        parts: dict[str, list[int]] = {"train": [], "val": [], "test": []}
        by_action: dict[str, list[int]] = {}
        for i, r in enumerate(self._recs):
            by_action.setdefault(r.action, []).append(i)
        for action in sorted(by_action):
            idx = np.array(by_action[action])
            rng.shuffle(idx)
            n = idx.size
            n_test = max(1, round(test * n)) if test > 0 and n >= 2 else 0
            n_val = max(1, round(val * n)) if val > 0 and n - n_test >= 2 else 0
            while n_test + n_val >= n and (n_test or n_val):
                if n_val >= n_test and n_val:
                    n_val -= 1
                else:
                    n_test -= 1
            parts["test"] += idx[:n_test].tolist()
            parts["val"] += idx[n_test:n_test + n_val].tolist()
            parts["train"] += idx[n_test + n_val:].tolist()
        make = lambda ids: InteractionDataset([self._recs[i] for i in sorted(ids)], name=self.name)
        return Split(make(parts["train"]), make(parts["val"]), make(parts["test"]))

    # -------------------------------------------------------- transforms
    def resample(self, rate_hz: float) -> "InteractionDataset":
        """Every trial resampled to ``rate_hz`` (see :mod:`recordings.resample`)."""
        return InteractionDataset([resample_recording(r, rate_hz) for r in self._recs], name=self.name)

    def fit_normaliser(self, streams: Iterable[str] | None = None, **kwargs) -> Normaliser:
        """A :class:`Normaliser` fitted on these trials (call it on the training split only)."""
        return Normaliser.fit(self._recs, streams, **kwargs)

    def normalised(self, normaliser: Normaliser) -> "InteractionDataset":
        return InteractionDataset([normaliser.apply(r) for r in self._recs], name=self.name)

    def map(self, fn) -> "InteractionDataset":
        """Apply ``fn: Recording -> Recording`` to every trial."""
        return InteractionDataset([fn(r) for r in self._recs], name=self.name)

    # ------------------------------------------------------------ tensors
    def sequences(self, stream: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``x (B, T_max, D)``, ``mask (B, T_max)``, ``lengths (B,)`` of one stream."""
        return pad_sequences(self._recs, stream)

    def windows(self, stream: str, window: int) -> Windows:
        """Sliding windows of one stream (see :class:`recordings.windows.Windows`)."""
        return make_windows(self._recs, stream, window)

    @staticmethod
    def concat(datasets: Iterable["InteractionDataset"], name: str | None = None) -> "InteractionDataset":
        ds = list(datasets)
        return InteractionDataset([r for d in ds for r in d],
                                  name=name or "+".join(d.name for d in ds))

    def summary(self) -> Mapping[str, object]:
        """Machine-readable summary (see :func:`recordings.info.summarise`)."""
        from .info import summarise
        return summarise(self)


def channel_ranges(trials, stream: str = "robot") -> np.ndarray:
    """``(D,)`` max - min of each channel of ``stream`` over the given trials."""
    X = np.concatenate([r.streams[stream] for r in trials]).astype(float)
    rng = X.max(0) - X.min(0)
    if np.any(rng <= 0):
        raise ValueError(f"a {stream} channel is constant over the training trials; its range is 0")
    return rng
