"""Human representation transforms that make HHI and HRI recordings comparable.

The data sets differ in origin (NuiSI: a torso point; the YuMi file: the shoulder at
the first frame) and in segment lengths (upper arm ~0.29 m vs ~0.18 m). Before dynamics
learned on human-human data can be applied to the human of a human-robot trial, both
are put into the same representation:

* :func:`shoulder_frame` -- positions relative to the right shoulder at the trial's
  first frame (the YuMi file's convention);
* :func:`scale_arm` -- positions scaled so that the trial's median arm length
  (upper arm + forearm) equals a reference length.
"""
from __future__ import annotations

import numpy as np

from .errors import DataError
from .recording import Recording

#: Reference arm length (upper arm + forearm, m) that :func:`scale_arm` normalises to.
REFERENCE_ARM_M = 0.55
HUMAN_STREAMS = ("human", "partner")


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


def scale_arm(rec: Recording, streams=HUMAN_STREAMS, reference_m: float = REFERENCE_ARM_M) -> Recording:
    """Every human stream scaled about the origin to a median arm length of ``reference_m``."""
    out = dict(rec.streams)
    for s in streams:
        if s in rec.streams:
            x = _check(rec, s)
            length = arm_length(x)
            if not length > 1e-3:
                raise DataError(f"degenerate arm (median length {length:.4f} m)", source=rec.source,
                                field=s, trial=rec.trial)
            out[s] = x * (reference_m / length)
    return rec.with_streams(out)
