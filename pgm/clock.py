"""The interaction clock: how long the interaction has run, as extra inputs of stage 4.

``model.stage4_clock_s = c > 0`` (ours, not the paper's; issue 13) gives the robot cell, beside
``u_t`` (``d_t``, the raw human pose or nothing), the time since the trial's first frame as
``K = model.stage4_clock_features`` decaying features (3 by default, :data:`CLOCK_FRACTIONS`; each
further one twice as slow as the one before)::

    clock_k(t) = exp(-t / tau_k),   tau_k = c * f_k,   f = (0.5, 1, 2[, 4, 8, ...])

(``t`` and ``tau`` in frames: ``tau_k = c * f_k * rate_hz``). They are 1 at the first frame and
fall to ~0 some ``4 c`` seconds in, so that the chain can tell *when* in an interaction it is
(the recorded robot starts its answer 1.3-2.5 s into a trial, often before the person moves),
which a recurrent state started from rest has to count for itself otherwise. The clock is
causal: an online loop knows how many frames it has run since the interaction began. It counts
the frames a chain consumes as they happen (:meth:`pgm.chain.Chain.consume` with ``tick``), not
the priming frames (``[loop] prime_frames``, ``model.rollout_prime_frames``), which stand for
the time before the interaction began and read the clock at 0.

Shapes: ``frames (..., 1)`` frame counts -> ``(..., K)`` features, ``K = len(taus)``.
"""
from __future__ import annotations

#: the clock's time constants as fractions of ``model.stage4_clock_s``
CLOCK_FRACTIONS = (0.5, 1.0, 2.0)


def clock_fractions(features: int = len(CLOCK_FRACTIONS)) -> tuple[float, ...]:
    """``f_k = 0.5 * 2 ** k`` for ``k < features``: :data:`CLOCK_FRACTIONS` for 3."""
    if int(features) < 1:
        raise ValueError(f"model.stage4_clock_features must be >= 1, got {features}")
    return tuple(0.5 * 2.0 ** k for k in range(int(features)))


def clock_taus(clock_s: float, rate_hz: float, features: int = len(CLOCK_FRACTIONS)) -> tuple[float, ...]:
    """The time constants in frames (``()``: no clock) of ``model.stage4_clock_s`` at ``rate_hz``,
    ``features`` of them (``model.stage4_clock_features``)."""
    if clock_s < 0:
        raise ValueError(f"model.stage4_clock_s must be >= 0 seconds, got {clock_s}")
    if rate_hz <= 0:
        raise ValueError(f"rate_hz must be > 0, got {rate_hz}")
    return tuple(float(clock_s * f * rate_hz) for f in clock_fractions(features)) if clock_s else ()


def clock_features(frames, taus: tuple[float, ...], ops):
    """``frames (..., 1)`` (array of the stages' library) -> ``(..., len(taus))`` features."""
    return ops.cat([ops.exp(frames * (-1.0 / tau)) for tau in taus])


def tick(clock, advance: bool = True):
    """The clock ``(B, 1)`` after one more consumed frame (``advance = False``: a priming frame,
    not counted); ``None`` (a chain without a clock) stays ``None``."""
    return clock if clock is None or not advance else clock + 1.0
