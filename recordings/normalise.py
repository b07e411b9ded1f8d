"""Per-channel normalisation, fitted on the training split only and stored with the model."""
from __future__ import annotations

from dataclasses import dataclass
from typing import Iterable, Mapping

import numpy as np

from .errors import DataError
from .recording import Recording


@dataclass(frozen=True)
class Normaliser:
    """Per-stream, per-channel affine normalisation ``(x - mean) / std``.

    Attributes
    ----------
    mean, std:
        Stream name -> ``(D,)`` float32 arrays.
    channels:
        Stream name -> channel names the statistics were computed for (checked on use).
    """

    mean: Mapping[str, np.ndarray]
    std: Mapping[str, np.ndarray]
    channels: Mapping[str, tuple[str, ...]]

    @classmethod
    def fit(cls, recordings: Iterable[Recording], streams: Iterable[str] | None = None, *,
            active_only: bool = False, min_std: float = 1e-3,
            share: Mapping[str, str] | None = None) -> "Normaliser":
        """Fit mean and standard deviation per channel over all frames of ``recordings``.

        ``share`` maps a stream to another whose statistics it uses (e.g.
        ``{"partner": "human"}``: one normalisation for both humans, as one motion
        embedding serves both). Shared streams are pooled when fitting.
        ``min_std`` floors the std of near-constant channels.
        """
        recs = list(recordings)
        if not recs:
            raise DataError("cannot fit a normalisation on zero recordings", field="recordings")
        share = dict(share or {})
        names = list(streams) if streams is not None else list(recs[0].streams)
        pools: dict[str, list[np.ndarray]] = {}
        channels: dict[str, tuple[str, ...]] = {}
        for name in names:
            key = share.get(name, name)
            for r in recs:
                x = r[name]
                if active_only:
                    x = x[r.active]
                pools.setdefault(key, []).append(x)
                ch = channels.setdefault(name, r.channels[name])
                if r.channels[name] != ch:
                    raise DataError(f"channel names differ between trials: {ch} vs {r.channels[name]}",
                                    source=r.source, field=name, trial=r.trial)
        stats = {}
        for key, xs in pools.items():
            cat = np.concatenate(xs, axis=0).astype(np.float64)
            stats[key] = (cat.mean(0).astype(np.float32),
                          np.maximum(cat.std(0), min_std).astype(np.float32))
        mean = {n: stats[share.get(n, n)][0] for n in names}
        std = {n: stats[share.get(n, n)][1] for n in names}
        return cls(mean=mean, std=std, channels=channels)

    def _check(self, stream: str, x: np.ndarray) -> None:
        if stream not in self.mean:
            raise KeyError(f"no normalisation fitted for stream {stream!r}; have {sorted(self.mean)}")
        if x.shape[-1] != self.mean[stream].shape[0]:
            raise DataError(f"{x.shape[-1]} channels, normalisation has {self.mean[stream].shape[0]}",
                            field=stream)

    def transform(self, stream: str, x: np.ndarray) -> np.ndarray:
        """Normalise ``x`` (..., D) of ``stream``."""
        self._check(stream, x)
        return ((x - self.mean[stream]) / self.std[stream]).astype(np.float32)

    def inverse(self, stream: str, x: np.ndarray) -> np.ndarray:
        """Undo :meth:`transform` on ``x`` (..., D)."""
        self._check(stream, x)
        return (x * self.std[stream] + self.mean[stream]).astype(np.float32)

    def apply(self, rec: Recording) -> Recording:
        """A copy of ``rec`` whose fitted streams are normalised (others untouched)."""
        for name in self.mean:
            if name in rec.streams and rec.channels[name] != self.channels[name]:
                raise DataError(f"channels {rec.channels[name]} differ from the normalisation's "
                                f"{self.channels[name]}", source=rec.source, field=name, trial=rec.trial)
        streams = {k: (self.transform(k, v) if k in self.mean else v) for k, v in rec.streams.items()}
        return rec.with_streams(streams)

    # --------------------------------------------------------- persistence
    def state_dict(self) -> dict:
        """Plain dict of lists/strings (safe for ``torch.save`` + ``weights_only=True``)."""
        return {"mean": {k: v.tolist() for k, v in self.mean.items()},
                "std": {k: v.tolist() for k, v in self.std.items()},
                "channels": {k: list(v) for k, v in self.channels.items()}}

    @classmethod
    def from_state_dict(cls, state: Mapping) -> "Normaliser":
        try:
            return cls(mean={k: np.asarray(v, np.float32) for k, v in state["mean"].items()},
                       std={k: np.asarray(v, np.float32) for k, v in state["std"].items()},
                       channels={k: tuple(v) for k, v in state["channels"].items()})
        except (KeyError, AttributeError, TypeError) as exc:
            raise DataError(f"malformed normalisation state: {exc}", field="normaliser") from exc
