"""Kinematic helpers for synthetic human arms: min-jerk blends and two-link IK.

All positions are ``(T, 3)`` arrays in metres in one person's body frame
(x forward, y left, z up).
"""
from __future__ import annotations

import numpy as np


def minjerk(t: np.ndarray, t_start: float, t_end: float) -> np.ndarray:
    """Min-jerk progress ``s(t)`` in [0, 1]: 0 before ``t_start``, 1 after ``t_end``."""
    u = np.clip((t - t_start) / max(t_end - t_start, 1e-6), 0.0, 1.0)
    return u ** 3 * (10 - 15 * u + 6 * u ** 2)


def envelope(t: np.ndarray, t_start: float, t_end: float, ramp: float) -> np.ndarray:
    """Smooth 0 -> 1 -> 0 window over [t_start, t_end] with min-jerk ramps of ``ramp`` s."""
    ramp = min(ramp, 0.5 * (t_end - t_start))
    return minjerk(t, t_start, t_start + ramp) * (1.0 - minjerk(t, t_end - ramp, t_end))


def unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def two_link_ik(shoulder: np.ndarray, wrist: np.ndarray, pole: np.ndarray, l1: float, l2: float,
                max_reach: float = 0.97) -> tuple[np.ndarray, np.ndarray]:
    """Elbow positions of a two-link arm reaching ``wrist`` from ``shoulder``.

    The elbow lies on the circle of solutions on the side of the ``pole`` direction
    (``(T, 3)``, e.g. "down and out"). Targets beyond ``max_reach * (l1 + l2)`` are
    pulled back along the shoulder-wrist line. Returns ``(elbow, reachable wrist)``.
    """
    d_vec = wrist - shoulder
    d = np.linalg.norm(d_vec, axis=1, keepdims=True)
    d_max = max_reach * (l1 + l2)
    d_min = abs(l1 - l2) + 0.02
    d_c = np.clip(d, d_min, d_max)
    n = d_vec / np.maximum(d, 1e-9)
    wrist = shoulder + n * d_c
    a = (l1 ** 2 - l2 ** 2 + d_c ** 2) / (2 * d_c)
    r = np.sqrt(np.maximum(l1 ** 2 - a ** 2, 0.0))
    p = pole - np.sum(pole * n, axis=1, keepdims=True) * n
    p = unit(p + 1e-9)
    elbow = shoulder + n * a + r * p
    return elbow, wrist
