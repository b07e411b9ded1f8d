"""One trial of one gesture: the :class:`Recording`.

A recording holds one array per *agent* (``human``, ``partner``, ``robot``; shape
``(T, D)``) sharing one time axis, plus optional auxiliary streams of the same length
(e.g. the robot's joint velocities ``robot_velocity`` or its tool point ``robot_tool``),
channel names and units for every stream, the frame rate, the gesture (``action``), a
per-frame ``active`` mask (False on the idle tail after the motion ended) and where it
came from.
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Mapping

import numpy as np

from .errors import DataError

#: The four greeting gestures of the paper, in the order of the published HRI data.
ACTIONS: tuple[str, ...] = ("hand_wave", "hand_shake", "rocket", "parachute")

#: Right-arm channel names shared by every human stream (metres, body frame).
HUMAN_CHANNELS: tuple[str, ...] = tuple(
    f"right_{joint}_{axis}" for joint in ("shoulder", "elbow", "wrist") for axis in "xyz"
)

#: YuMi right-arm joints in kinematic-chain order (ABB axes 1, 2, 7, 3, 4, 5, 6).
ROBOT_CHANNELS: tuple[str, ...] = tuple(f"yumi_r_joint_{a}" for a in (1, 2, 7, 3, 4, 5, 6))

#: Streams that are agents (the others are auxiliary).
AGENT_NAMES: tuple[str, ...] = ("human", "partner", "robot")


@dataclass(frozen=True)
class Recording:
    """One trial of one gesture.

    Attributes
    ----------
    streams:
        Stream name -> array of shape ``(T, D_stream)`` (float32). Agents are the
        streams named in :data:`AGENT_NAMES`; the rest are auxiliary.
    channels:
        Stream name -> channel names (length ``D_stream``).
    units:
        Stream name -> unit of every channel of that stream (``"m"``, ``"rad"``, ...).
    rate_hz:
        Frame rate in Hz.
    action:
        Gesture name, one of :data:`ACTIONS`.
    active:
        ``(T,)`` bool, False on frames after the motion ended.
    source:
        Where the trial came from (file and index), for messages and provenance.
    trial:
        Identifier of the trial within its source.
    split:
        The published split of the trial (``"train"``/``"test"``) or None.
    """

    streams: Mapping[str, np.ndarray]
    channels: Mapping[str, tuple[str, ...]]
    units: Mapping[str, str]
    rate_hz: float
    action: str
    active: np.ndarray
    source: str = "<memory>"
    trial: int | str = 0
    split: str | None = None
    meta: Mapping[str, object] = field(default_factory=dict)

    def __post_init__(self):
        where = dict(source=self.source, trial=self.trial)
        if not self.streams:
            raise DataError("a recording needs at least one stream", field="streams", **where)
        if self.action not in ACTIONS:
            raise DataError(f"unknown action {self.action!r}; allowed: {', '.join(ACTIONS)}",
                            field="action", **where)
        if not (np.isfinite(self.rate_hz) and self.rate_hz > 0):
            raise DataError(f"rate must be a positive number, got {self.rate_hz!r}",
                            field="rate_hz", **where)
        streams, lengths = {}, set()
        for name, arr in self.streams.items():
            arr = np.asarray(arr, dtype=np.float32)
            if arr.ndim != 2:
                raise DataError(f"expected a (T, D) array, got shape {arr.shape}", field=name, **where)
            if arr.shape[0] == 0:
                raise DataError("empty trial (0 frames)", field=name, **where)
            chans = self.channels.get(name)
            if chans is None or len(chans) != arr.shape[1]:
                raise DataError(f"{arr.shape[1]} columns but channel names "
                                f"{None if chans is None else list(chans)}", field=name, **where)
            if name not in self.units:
                raise DataError("no unit given", field=name, **where)
            if not np.all(np.isfinite(arr)):
                bad = np.flatnonzero(~np.all(np.isfinite(arr), axis=1))
                raise DataError(f"{bad.size} non-finite frames (first at frame {bad[0]}); "
                                "repair gaps with recordings.gaps.fill_gaps before building a Recording",
                                field=name, **where)
            arr.setflags(write=False)
            streams[name] = arr
            lengths.add(arr.shape[0])
        if len(lengths) != 1:
            raise DataError(f"streams have inconsistent lengths {sorted(lengths)}: "
                            + ", ".join(f"{k}={v.shape[0]}" for k, v in streams.items()),
                            field="streams", **where)
        (T,) = lengths
        active = np.asarray(self.active, dtype=bool)
        if active.shape != (T,):
            raise DataError(f"active mask has shape {active.shape}, expected ({T},)",
                            field="active", **where)
        active.setflags(write=False)
        object.__setattr__(self, "streams", streams)
        object.__setattr__(self, "channels", {k: tuple(v) for k, v in self.channels.items()})
        object.__setattr__(self, "units", dict(self.units))
        object.__setattr__(self, "active", active)
        object.__setattr__(self, "rate_hz", float(self.rate_hz))

    # ------------------------------------------------------------------ views
    def __len__(self) -> int:
        return next(iter(self.streams.values())).shape[0]

    @property
    def n_frames(self) -> int:
        """Number of frames ``T``."""
        return len(self)

    @property
    def duration_s(self) -> float:
        """Duration ``T / rate_hz`` in seconds."""
        return len(self) / self.rate_hz

    @property
    def agents(self) -> dict[str, np.ndarray]:
        """The agent streams (``human``, ``partner``, ``robot`` where present)."""
        return {k: v for k, v in self.streams.items() if k in AGENT_NAMES}

    def __getitem__(self, stream: str) -> np.ndarray:
        try:
            return self.streams[stream]
        except KeyError:
            raise KeyError(f"recording {self.source}#{self.trial} has no stream {stream!r}; "
                           f"it has {sorted(self.streams)}") from None

    def with_streams(self, streams: Mapping[str, np.ndarray], *, active: np.ndarray | None = None,
                     rate_hz: float | None = None, **changes) -> "Recording":
        """A copy with the stream arrays (and optionally mask, rate, other fields) replaced."""
        return replace(self, streams=dict(streams),
                       active=self.active if active is None else active,
                       rate_hz=self.rate_hz if rate_hz is None else rate_hz, **changes)

    def __repr__(self) -> str:
        shapes = ", ".join(f"{k}{tuple(v.shape)}" for k, v in self.streams.items())
        return (f"Recording({self.action}, {self.n_frames} frames @ {self.rate_hz:g} Hz, "
                f"{shapes}, source={self.source}#{self.trial})")
