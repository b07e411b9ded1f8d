"""Human representation transforms that make HHI and HRI recordings comparable.

The data sets differ in origin (NuiSI: a torso point; the YuMi file: the shoulder at
the first frame) and in segment lengths (upper arm ~0.29 m vs ~0.18 m). Before dynamics
learned on human-human data can be applied to the human of a human-robot trial, both
are put into the same representation:

* :func:`shoulder_frame` -- positions relative to the right shoulder at the trial's
  first frame (the YuMi file's convention);
* :func:`scale_arm` -- positions scaled so that the arm length (upper arm + forearm)
  equals a reference length. The scale is causal: at frame ``t`` it is computed from the
  frames up to ``t`` (at most the first ``frames`` of them, after which it is fixed), so
  the same transform can run online, frame by frame (:class:`OnlineHumanFrame`), and
  no frame is ever scaled by what comes after it;
* :func:`canonical_arm` (optional) -- every frame's arm rebuilt from its segments'
  directions with fixed segment lengths (:data:`CANONICAL_SEGMENTS_M`): the two sets'
  proportions (upper arm : forearm 1.08 in NuiSI, 0.77 in the YuMi file) and a tracker's
  bone-length jitter leave the representation; only where the arm points stays.
"""
from __future__ import annotations

import math
import statistics

import numpy as np

from .errors import DataError
from .recording import Recording

#: Reference arm length (upper arm + forearm, m) that :func:`scale_arm` normalises to.
REFERENCE_ARM_M = 0.55
HUMAN_STREAMS = ("human", "partner")
#: Upper-arm and forearm lengths (m) of :func:`canonical_arm`'s arm: half the reference arm each.
CANONICAL_SEGMENTS_M = (REFERENCE_ARM_M / 2, REFERENCE_ARM_M / 2)


def _check(rec: Recording, stream: str) -> np.ndarray:
    x = rec[stream]
    if x.shape[1] != 9:
        raise DataError(f"expected 9 channels (shoulder, elbow, wrist xyz), got {x.shape[1]}",
                        source=rec.source, field=stream, trial=rec.trial)
    return x


def shoulder_frame(rec: Recording, streams=HUMAN_STREAMS) -> Recording:
    """Every human stream relative to its shoulder position at frame 0."""
    out = dict(rec.streams)
    for s in streams:
        if s in rec.streams:
            x = _check(rec, s)
            out[s] = x - np.tile(x[0, 0:3], 3)
    return rec.with_streams(out)


def arm_length(x: np.ndarray) -> float:
    """Median upper-arm + forearm length (m) of a ``(T, 9)`` arm stream."""
    upper = np.linalg.norm(x[:, 3:6] - x[:, 0:3], axis=1)
    fore = np.linalg.norm(x[:, 6:9] - x[:, 3:6], axis=1)
    return float(np.median(upper + fore))


#: Frames over which the causal arm scale is estimated (0.5 s at 40 Hz); fixed afterwards.
SCALE_FRAMES = 20


def arm_lengths(x: np.ndarray) -> np.ndarray:
    """``(T,)`` upper-arm + forearm length (m) of every frame of a ``(T, 9)`` arm stream."""
    return np.linalg.norm(x[:, 3:6] - x[:, 0:3], axis=1) + np.linalg.norm(x[:, 6:9] - x[:, 3:6], axis=1)


def causal_arm_scale(x: np.ndarray, frames: int = SCALE_FRAMES, reference_m: float = REFERENCE_ARM_M) -> np.ndarray:
    """``(T,)`` scale factors: ``reference_m`` over the median arm length of frames
    ``0 .. min(t, frames - 1)`` (NaN frames skipped; 1 until a finite frame is seen)."""
    lengths = arm_lengths(np.asarray(x, float))
    out = np.ones(len(lengths))
    seen: list[float] = []
    for t, length in enumerate(lengths):
        if len(seen) < frames and np.isfinite(length):
            seen.append(float(length))
        if seen:
            out[t] = reference_m / max(float(np.median(seen)), 1e-3)
    return out


def scale_arm(rec: Recording, streams=HUMAN_STREAMS, reference_m: float = REFERENCE_ARM_M,
              frames: int = SCALE_FRAMES) -> Recording:
    """Every human stream scaled about the origin to an arm length of ``reference_m``,
    estimated causally over the first ``frames`` frames (:func:`causal_arm_scale`)."""
    out = dict(rec.streams)
    for s in streams:
        if s in rec.streams:
            x = _check(rec, s)
            length = float(np.median(arm_lengths(x[:frames])))
            if not length > 1e-3:
                raise DataError(f"degenerate arm (median length {length:.4f} m over the first {frames} frames)",
                                source=rec.source, field=s, trial=rec.trial)
            out[s] = (x * causal_arm_scale(x, frames, reference_m)[:, None]).astype(x.dtype)
    return rec.with_streams(out)


def _unit(v: np.ndarray, stream: str, rec: Recording | None) -> np.ndarray:
    """Rows of ``v (T, 3)`` scaled to unit length (NaN rows stay NaN); a zero-length segment is an error."""
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    bad = np.isfinite(n[..., 0]) & ~(n[..., 0] > 1e-6)
    if bad.any():
        where = "" if rec is None else f" (frame {int(np.flatnonzero(bad)[0])})"
        raise DataError(f"an arm segment of zero length{where}: its direction is undefined",
                        source=None if rec is None else rec.source, field=stream,
                        trial=None if rec is None else rec.trial)
    return v / n


def canonical_segments(x: np.ndarray, segments_m=CANONICAL_SEGMENTS_M, *, stream: str = "human",
                       rec: Recording | None = None) -> np.ndarray:
    """``(T, 9) -> (T, 9)``: the shoulder kept, the elbow at ``segments_m[0]`` along the
    shoulder-elbow direction, the wrist ``segments_m[1]`` further along the elbow-wrist direction."""
    x = np.asarray(x)
    sh = x[:, 0:3].astype(float)
    up = _unit(x[:, 3:6] - x[:, 0:3], stream, rec)
    fo = _unit(x[:, 6:9] - x[:, 3:6], stream, rec)
    el = sh + segments_m[0] * up
    return np.concatenate([sh, el, el + segments_m[1] * fo], 1).astype(x.dtype)


def canonical_arm(rec: Recording, streams=HUMAN_STREAMS, segments_m=CANONICAL_SEGMENTS_M) -> Recording:
    """Every human stream's arm rebuilt, frame by frame, with the segment lengths ``segments_m``
    (upper arm, forearm; m) along its recorded segment directions (:func:`canonical_segments`):
    the same pose for arms of any proportions. Per frame, so causal."""
    out = dict(rec.streams)
    for s in streams:
        if s in rec.streams:
            out[s] = canonical_segments(_check(rec, s), segments_m, stream=s, rec=rec)
    return rec.with_streams(out)


def turn_about_origin(rec: Recording, stream: str, *, yaw: float = 0.0, pitch: float = 0.0) -> Recording:
    """Stream ``stream`` (``(T, 9)``: shoulder, elbow, wrist) turned about the origin (in the
    shoulder frame: the shoulder at frame 0) by ``pitch`` radians about the lateral axis
    (y; positive lowers a point in front), then ``yaw`` about the vertical (z; positive
    turns x towards y). Body-frame axes: x forward, y left, z up."""
    from scipy.spatial.transform import Rotation

    x = _check(rec, stream)
    R = Rotation.from_euler("ZY", [yaw, pitch]).as_matrix()      # intrinsic: Rz(yaw) @ Ry(pitch)
    pts = x.reshape(len(x), 3, 3) @ R.T
    return rec.with_streams({**rec.streams, stream: pts.reshape(len(x), 9).astype(x.dtype)})


def reproportion_arm(rec: Recording, stream: str, *, upper: float = 1.0, fore: float = 1.0) -> Recording:
    """Stream ``stream`` (``(T, 9)``) with its upper arm scaled by ``upper`` and its forearm by
    ``fore``, every frame: the elbow moves along the shoulder-elbow line, the wrist keeps its
    direction from the elbow (the shoulder stays)."""
    x = _check(rec, stream)
    sh, el, wr = x[:, 0:3], x[:, 3:6], x[:, 6:9]
    el2 = sh + upper * (el - sh)
    wr2 = el2 + fore * (wr - el)
    return rec.with_streams({**rec.streams, stream: np.concatenate([sh, el2, wr2], 1).astype(x.dtype)})


def _slerp(a: np.ndarray, b: np.ndarray, f: float) -> np.ndarray:
    """``(T, 3)`` unit vectors a fraction ``f`` of the way from unit ``a`` to unit ``b`` along
    the great circle (row by row). Where the two coincide, ``b``; where they are opposite (no
    unique great circle), the half turn about an axis perpendicular to ``a`` (the coordinate
    axis least aligned with ``a``, crossed with it): still a unit vector at the angle ``f * pi``."""
    cos = np.clip(np.sum(a * b, axis=1, keepdims=True), -1.0, 1.0)
    theta = np.arccos(cos)
    sin = np.sin(theta)
    ok = sin > 1e-6
    safe = np.where(ok, sin, 1.0)
    arc = (np.sin((1 - f) * theta) * a + np.sin(f * theta) * b) / safe
    axis = np.eye(3)[np.argmin(np.abs(a), axis=1)]
    perp = np.cross(a, axis)
    perp = perp / np.maximum(np.linalg.norm(perp, axis=1, keepdims=True), 1e-12)
    half_turn = np.cos(f * np.pi) * a + np.sin(f * np.pi) * perp
    return np.where(ok, arc, np.where(cos > 0, b, half_turn))


def reduced_reach(rec: Recording, stream: str, *, fraction: float) -> Recording:
    """Stream ``stream`` (``(T, 9)``) moving only ``fraction`` of the way its arm moves: every
    frame's upper-arm and forearm directions turned from the first frame's directions a
    fraction ``fraction`` of the angle towards their recorded ones (``1``: as recorded, ``0``:
    the first pose's arm held against the recorded shoulder), each segment keeping its
    recorded length, the shoulder its recorded path. A person who reaches less far, the
    same arm: the motion's amplitude at the same timing. The first frame is the rest pose."""
    if not 0.0 <= fraction <= 1.0:
        raise ValueError(f"reduced_reach: fraction must be in [0, 1], got {fraction}")
    x = _check(rec, stream)
    if fraction == 1.0:
        return rec
    xf = np.asarray(x, float)
    sh, el, wr = xf[:, 0:3], xf[:, 3:6], xf[:, 6:9]
    upper, fore = el - sh, wr - el
    lu = np.linalg.norm(upper, axis=1, keepdims=True)
    lf = np.linalg.norm(fore, axis=1, keepdims=True)
    u, f = upper / np.maximum(lu, 1e-9), fore / np.maximum(lf, 1e-9)
    el2 = sh + lu * _slerp(np.broadcast_to(u[:1], u.shape), u, fraction)
    wr2 = el2 + lf * _slerp(np.broadcast_to(f[:1], f.shape), f, fraction)
    return rec.with_streams({**rec.streams, stream: np.concatenate([sh, el2, wr2], 1).astype(x.dtype)})


def held_still(rec: Recording, *, lead: int = 0, tail: int = 0) -> Recording:
    """``rec`` framed by standing still: every stream's first frame repeated ``lead`` times
    before the recording and its last frame ``tail`` times after it (``T -> lead + T + tail``
    frames); the ``active`` mask is extended with its own first and last values."""
    if lead < 0 or tail < 0:
        raise ValueError(f"held_still: lead and tail must be >= 0 frames, got lead={lead}, tail={tail}")
    if lead == tail == 0:
        return rec
    pad = ((lead, tail), (0, 0))
    streams = {k: np.pad(v, pad, mode="edge") for k, v in rec.streams.items()}
    return rec.with_streams(streams, active=np.pad(rec.active, (lead, tail), mode="edge"))


class OnlineHumanFrame:
    """The human representation applied frame by frame, causally (the online loop).

    ``shoulder``: positions relative to the shoulder at the first finite frame; ``scale``:
    the causal arm scale of :func:`causal_arm_scale`; ``canonical``: the arm rebuilt with the
    segments of :func:`canonical_arm`. ``frame (9,)`` as recorded -> ``(9,)`` in the model's
    representation (NaN in, NaN out). Fed a whole trial frame by frame it gives exactly what
    :func:`shoulder_frame`, :func:`scale_arm` (then :func:`canonical_arm`) give.
    """

    def __init__(self, *, shoulder: bool = True, scale: bool = True, frames: int = SCALE_FRAMES,
                 reference_m: float = REFERENCE_ARM_M, canonical: bool = False):
        self.shoulder, self.scale, self.frames, self.reference_m = shoulder, scale, frames, reference_m
        self.canonical = canonical
        self.reset()

    def reset(self) -> None:
        self.origin: np.ndarray | None = None
        self.lengths: list[float] = []
        self.factor = 1.0

    def __call__(self, frame) -> np.ndarray:
        x = np.asarray(frame, float).reshape(9)
        if not math.isfinite(x.sum()) and not np.isfinite(x).all():     # a finite sum: every value finite (one call)
            return np.full(9, np.nan)
        if self.shoulder and self.origin is None:
            self.origin = np.tile(x[0:3], 3)
        if self.scale and len(self.lengths) < self.frames:     # (plain floats: a few microseconds a frame)
            p = x.tolist()
            self.lengths.append(math.dist(p[0:3], p[3:6]) + math.dist(p[3:6], p[6:9]))
            self.factor = self.reference_m / max(statistics.median(self.lengths), 1e-3)
        if self.shoulder:       # one or two array operations per frame once the scale is settled (the 40 Hz loop)
            x = x - self.origin
            if self.scale:
                x *= self.factor
        elif self.scale:
            x = x * self.factor
        if self.canonical:
            p = x.tolist()
            lu, lf = math.dist(p[0:3], p[3:6]), math.dist(p[3:6], p[6:9])
            if not (lu > 1e-6 and lf > 1e-6):
                return np.full(9, np.nan)       # a degenerate frame: no direction to keep (imputed like a dropout)
            a, b = CANONICAL_SEGMENTS_M
            el = x[0:3] + (a / lu) * (x[3:6] - x[0:3])
            x = np.concatenate([x[0:3], el, el + (b / lf) * (x[6:9] - x[3:6])])
        return x
