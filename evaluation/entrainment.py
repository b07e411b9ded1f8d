"""Entrainment: does the robot's predicted motion oscillate with the human's?

Paper's last figure: for a test trial, the human's ``d`` stream and the robot's predicted
``z^r`` stream (filtered along the true trial), each reduced to two factors by factor
analysis (scikit-learn), plotted side by side. Beyond the paper, a number: the peak
normalised cross-correlation (and its lag) between the human hand's oscillation (the
wrist coordinate of largest variance) and the predicted robot joint's oscillation (the
one-step prediction of the joint of largest variance), both high-passed by subtracting a
one-second moving average, over the active frames.
"""
from __future__ import annotations

import numpy as np
from sklearn.decomposition import FactorAnalysis

from .metrics import normalised_xcorr


def factors(x: np.ndarray, n: int = 2, seed: int = 0) -> np.ndarray:
    """``(T, D) -> (T, n)`` factor-analysis scores."""
    return FactorAnalysis(n_components=n, random_state=seed).fit_transform(x)


def _highpass(x: np.ndarray, width: int) -> np.ndarray:
    k = np.ones(width) / width
    pad = np.pad(x, (width // 2, width - width // 2 - 1), mode="edge")
    return x - np.convolve(pad, k, mode="valid")


def oscillation_coupling(human: np.ndarray, robot_pred: np.ndarray, active: np.ndarray, rate_hz: float,
                         *, max_lag_s: float = 1.0) -> dict:
    """``{"peak", "lag_s", "wrist_channel", "robot_joint"}`` for one trial."""
    n = int(active.sum()) or len(human)
    wrist = human[:n, 6:9]
    c = int(np.argmax(wrist.var(0)))
    j = int(np.argmax(robot_pred[:n].var(0)))
    width = max(3, int(round(rate_hz)))
    a, b = _highpass(wrist[:, c], width), _highpass(robot_pred[:n, j], width)
    peak, lag = normalised_xcorr(a, b, int(round(max_lag_s * rate_hz)))
    return {"peak": peak, "lag_s": lag / rate_hz, "wrist_channel": c, "robot_joint": j}


def filtered_streams(run, rec) -> dict:
    """Along a whole trial (true frames): the human's ``d`` means ``(T, d)``, the robot's
    ``z^r`` prior means ``(T, Z)`` and the one-step robot prediction ``(T, Dr)`` (first
    frame of each predicted window). An ensemble run (``members = K``): its member 0, whose
    latent streams these are (the members' latent spaces are not one space to average)."""
    p = run.single().predictor(backend="numpy")
    p.reset()
    chain = p.chain
    H, R = rec.streams["human"].astype(float), rec.streams["robot"].astype(float)
    d, zr, r1 = [], [], []
    for t in range(len(R)):
        d.append(chain.dynamics.emit(p.state.human)[0][0])
        zr.append(chain.embodiment.emit(p.state.robot)[0][0])
        r1.append(p.next_window()[0])
        p.observe(H[t], R[t])
    return {"d": np.asarray(d), "z_robot": np.asarray(zr), "robot_one_step": np.asarray(r1)}


def entrainment(run, trials) -> dict:
    """Per trial and per gesture (mean) coupling, plus the factor scores of each trial."""
    per_trial, scores = [], {}
    for rec in trials:
        fs = filtered_streams(run, rec)
        c = oscillation_coupling(rec.streams["human"], fs["robot_one_step"], rec.active, rec.rate_hz)
        per_trial.append({"trial": str(rec.trial), "action": rec.action, **c})
        n = int(rec.active.sum()) or len(rec.active)
        scores[str(rec.trial)] = {"action": rec.action, "human_d": factors(fs["d"][:n]),
                                  "robot_z": factors(fs["z_robot"][:n])}
    by = {}
    for r in per_trial:
        by.setdefault(r["action"], []).append(r)
    summary = {a: {"peak_mean": float(np.mean([r["peak"] for r in rs])),
                   "abs_peak_mean": float(np.mean([abs(r["peak"]) for r in rs])),
                   "lag_s_mean": float(np.mean([r["lag_s"] for r in rs])), "trials": len(rs)}
               for a, rs in by.items()}
    return {"per_gesture": summary, "per_trial": per_trial, "_scores": scores}
