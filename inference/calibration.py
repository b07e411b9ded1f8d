"""Post-hoc calibration of a run's posterior-predictive spread, stated as such.

A model's predictive samples ``x_1..x_S`` of one future (``(H, J)`` rad each) are
recalibrated around their own mean ``m`` with one scale per horizon step and joint:

    x_i'  =  m + s[k, j] (x_i - m)

which keeps the mean (so NRMSD does not move), keeps a sample's shape over the horizon
(a smooth sample stays smooth up to the slowly varying ``s``), and widens or narrows the
spread where the model is over- or under-confident. ``s`` is fitted by moment matching on
futures the fit never saw -- the run's *validation* trials (``RUN/hri_val.npz``, held out
from every stage's parameter updates, used for early stopping only): for a calibrated
ensemble of ``S`` draws the error of the ensemble mean has the variance of one draw times
``1 + 1/S``, so

    s[k, j]^2 = mean_n (y - m)^2 / ((1 + 1/S) mean_n v),   v the ensemble's variance (ddof 1)

optionally smoothed over steps (a centred moving average of ``smooth`` steps; default 1, none:
the cross-fitted study on validation trials found flatter per-step coverage without) and clipped to
``[0.05, 50]``. Steps beyond the fitted horizon reuse its last scale.

A second kind, ``method = "residual"`` (:class:`ResidualCalibration`), replaces the
spread altogether by a Gaussian error model around the samples' mean, correlated over the
horizon, fitted on the same validation futures: smooth samples by construction.

Stored as ``RUN/calibration.json`` (schema ``ibg.calibration/1``); the run's predictor
applies it to ``robot_samples`` and returns the model's own as ``robot_samples_raw``.
"""
from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

SCHEMA = "ibg.calibration/1"
FILE = "calibration.json"
#: the calibration of the closed loop's predictive (``ibg calibrate RUN --loop``): fitted on
#: closed-loop episodes, where the robot is where it drove itself
LOOP_FILE = "calibration_loop.json"


@dataclass
class SpreadCalibration:
    """Per-step, per-joint scales ``(H, J)`` of the samples' deviation from their mean."""

    scale: np.ndarray
    info: dict = field(default_factory=dict)

    def __post_init__(self):
        self.scale = np.asarray(self.scale, float)
        if self.scale.ndim != 2 or not np.all(np.isfinite(self.scale)) or np.any(self.scale <= 0):
            raise ValueError(f"calibration scale must be a finite positive (H, J) array, got shape {self.scale.shape}")

    def scales_for(self, horizon: int) -> np.ndarray:
        """``(horizon, J)``: the fitted scales, the last one repeated beyond the fitted horizon."""
        H = len(self.scale)
        idx = np.minimum(np.arange(horizon), H - 1)
        return self.scale[idx]

    method = "scale"

    def apply(self, samples: np.ndarray, rng=None) -> np.ndarray:
        """``samples (S, ..., H, J)`` -> the same shape, recalibrated around the sample mean."""
        samples = np.asarray(samples, float)
        if samples.shape[0] < 2:
            return samples
        if samples.shape[-1] != self.scale.shape[1]:
            raise ValueError(f"calibration is for {self.scale.shape[1]} joints, samples have {samples.shape[-1]}")
        m = samples.mean(0, keepdims=True)
        return m + self.scales_for(samples.shape[-2]) * (samples - m)

    # -------------------------------------------------------------- files
    def to_dict(self) -> dict:
        return {"schema": SCHEMA, "method": self.method,
                "description": "spread scale per step and joint around the samples' mean (moment matching)",
                "scale": self.scale.tolist(), **self.info}

    @classmethod
    def from_dict(cls, d: dict, *, source: str = "<dict>") -> "SpreadCalibration":
        return _from_dict(cls, "scale", d, source)

    def save(self, run: str | Path, *, loop: bool = False) -> Path:
        from recordings.atomic import write_text
        path = Path(run) / (LOOP_FILE if loop else FILE)
        write_text(path, json.dumps(self.to_dict(), indent=1))
        return path


@dataclass
class ResidualCalibration:
    """An empirical, smooth error model around the model's predictive mean.

    ``chol (J, H, H)``: per joint, the lower Cholesky factor of the second-moment matrix
    over the horizon steps of the ensemble mean's error on validation futures. Applied,
    the S samples of one future are replaced by ``m + L_j eps`` (``m`` their mean,
    ``eps ~ N(0, I)`` per sample and joint): Gaussian marginals with the validation
    errors' variance at every step, and their correlation over the horizon, so a sample
    is as smooth as the errors are. With ``info["df"]`` (fitted by :func:`fit_residual`
    with ``tails=True``) each path is scaled by ``amplitude / sqrt(chi2_df / df)``: a
    multivariate t whose central 50 % and 90 % intervals both match the validation errors
    (heavier-tailed than a Gaussian). The model then contributes its mean, not its spread:
    a post-hoc predictive, stated as such (``method = "residual"``)."""

    chol: np.ndarray
    info: dict = field(default_factory=dict)
    method = "residual"

    def __post_init__(self):
        self.chol = np.asarray(self.chol, float)
        c = self.chol
        if c.ndim != 3 or c.shape[1] != c.shape[2] or not np.all(np.isfinite(c)):
            raise ValueError(f"calibration chol must be a finite (J, H, H) array, got shape {c.shape}")

    def apply(self, samples: np.ndarray, rng=None) -> np.ndarray:
        samples = np.asarray(samples, float)
        if samples.shape[0] < 2:
            return samples
        J, Hf, _ = self.chol.shape
        H = samples.shape[-2]
        if samples.shape[-1] != J:
            raise ValueError(f"calibration is for {J} joints, samples have {samples.shape[-1]}")
        if H > Hf:
            raise ValueError(f"calibration was fitted for a {Hf}-step horizon, asked for {H}")
        rng = rng if rng is not None else np.random.default_rng(0)
        m = samples.mean(0)
        eps = rng.standard_normal(samples.shape)
        df, amp = self.info.get("df"), float(self.info.get("amplitude", 1.0))
        if df is not None:      # one chi-square draw per path and joint: a multivariate t, each path smooth
            w = rng.chisquare(float(df), size=samples.shape[:-2] + (1, J)) / float(df)
            eps = eps / np.sqrt(w)
        L = self.chol[:, :H, :H]                       # a leading block of a Cholesky factor is the block's
        return m[None] + amp * np.einsum("jhk,...kj->...hj", L, eps)

    def to_dict(self) -> dict:
        return {"schema": SCHEMA, "method": self.method,
                "description": "Gaussian error model around the samples' mean, per joint, correlated over the "
                               "horizon (second moments of the validation errors)",
                "chol": self.chol.tolist(), **self.info}

    @classmethod
    def from_dict(cls, d: dict, *, source: str = "<dict>") -> "ResidualCalibration":
        return _from_dict(cls, "chol", d, source)

    save = SpreadCalibration.save


CALIBRATIONS = {"scale": SpreadCalibration, "residual": ResidualCalibration}


def _from_dict(cls, key: str, d: dict, source: str):
    from .checkpoint import RunError
    if not isinstance(d, dict) or d.get("schema") != SCHEMA:
        raise RunError(f"not a calibration file of schema {SCHEMA}", source=source, field="schema")
    if key not in d:
        raise RunError("missing", source=source, field=key)
    info = {k: v for k, v in d.items() if k not in ("schema", "method", "description", key)}
    try:
        return cls(np.asarray(d[key], float), info)
    except (ValueError, TypeError) as e:
        raise RunError(str(e), source=source, field=key) from None


def calibration_from_dict(d: dict, *, source: str = "<dict>"):
    """A calibration of the kind its ``method`` field names."""
    from .checkpoint import RunError
    method = d.get("method", "scale") if isinstance(d, dict) else None
    if method not in CALIBRATIONS:
        raise RunError(f"unknown calibration method {method!r}; known: {sorted(CALIBRATIONS)}", source=source,
                       field="method")
    return CALIBRATIONS[method].from_dict(d, source=source)


def load_calibration(run: str | Path, *, loop: bool = False):
    """``RUN/calibration.json`` (``loop``: ``RUN/calibration_loop.json``) or None where the run holds none."""
    path = Path(run) / (LOOP_FILE if loop else FILE)
    if not path.exists():
        return None
    from .checkpoint import RunError
    try:
        d = json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise RunError(f"not valid JSON ({e}); run `ibg calibrate` again or delete it", source=str(path)) from None
    return calibration_from_dict(d, source=str(path))


def _smooth(x: np.ndarray, k: int) -> np.ndarray:
    """Centred moving average over axis 0 (window ``k``, shrinking at the ends)."""
    if k <= 1:
        return x
    out = np.empty_like(x)
    h = k // 2
    for i in range(len(x)):
        out[i] = x[max(0, i - h):i + h + 1].mean(0)
    return out


def _checked(samples, truth, mask):
    """``samples (S, N, H, J)``, ``truth (N, H, J)`` as float arrays and ``mask (N, H)`` (all True by default)."""
    samples, truth = np.asarray(samples, float), np.asarray(truth, float)
    if samples.ndim != 4 or samples.shape[1:] != truth.shape:
        raise ValueError(f"samples must be (S, N, H, J) and truth (N, H, J); got {samples.shape}, {truth.shape}")
    return samples, truth, np.ones(truth.shape[:2], bool) if mask is None else np.asarray(mask, bool)


def fit_spread(samples: np.ndarray, truth: np.ndarray, mask: np.ndarray | None = None, *,
               smooth: int = 1, info: dict | None = None) -> SpreadCalibration:
    """Moment-matched scales from ``samples (S, N, H, J)`` and ``truth (N, H, J)`` (``mask (N, H)``)."""
    samples, truth, mask = _checked(samples, truth, mask)
    S = samples.shape[0]
    if S < 2:
        raise ValueError(f"calibrating a spread needs at least 2 samples per future, got {S}")
    w = mask[..., None].astype(float)
    if w.sum() == 0:
        raise ValueError("no observed futures to calibrate on")
    m = samples.mean(0)
    err2 = ((truth - m) ** 2 * w).sum(0) / np.maximum(w.sum(0), 1)            # (H, J)
    var = (samples.var(0, ddof=1) * w).sum(0) / np.maximum(w.sum(0), 1)
    s2 = err2 / np.maximum((1 + 1 / S) * var, 1e-12)
    scale = np.clip(np.sqrt(_smooth(s2, smooth)), 0.05, 50.0)
    return SpreadCalibration(scale, {"samples": S, "futures": int(mask.any(1).sum()), "smooth_steps": smooth,
                                     **(info or {})})


DFS = (2.5, 3.0, 4.0, 5.0, 7.0, 10.0, 20.0, 50.0)


def fit_tails(r: np.ndarray, sd: np.ndarray) -> tuple[float | None, float]:
    """``(df, amplitude)`` of a scaled t over the standardised errors ``r / sd`` (pooled):
    ``df`` (None: Gaussian) from the ratio of their 90 % and 50 % central quantiles, the
    amplitude so that the 90 % one matches. ``r (n, H, J)``, ``sd (H, J)``."""
    from scipy import stats

    u = np.abs(r / np.maximum(sd, 1e-12)[None]).ravel()
    q50, q90 = np.quantile(u, [0.5, 0.9])
    ratio = q90 / max(q50, 1e-12)
    cands = [(None, stats.norm)] + [(df, stats.t(df)) for df in DFS]
    df, d = min(cands, key=lambda c: abs(c[1].ppf(0.95) / c[1].ppf(0.75) - ratio))
    return df, float(q90 / d.ppf(0.95))


def fit_residual(samples: np.ndarray, truth: np.ndarray, mask: np.ndarray | None = None, *,
                 info: dict | None = None, tails: bool = True) -> ResidualCalibration:
    """The error model of :class:`ResidualCalibration` from ``samples (S, N, H, J)`` and
    ``truth (N, H, J)``; only futures observed over the whole horizon are used. ``tails``:
    also fit a t's degrees of freedom and amplitude (:func:`fit_tails`), so that the 50 %
    and the 90 % intervals both match; ``False``: Gaussian, second moments only."""
    samples, truth, mask = _checked(samples, truth, mask)
    full = mask.all(1)
    N, H, J = truth.shape
    if full.sum() < 2:
        raise ValueError("the residual calibration needs at least 2 futures observed over the whole horizon")
    r = truth[full] - samples[:, full].mean(0)                                 # (n, H, J)
    second = np.einsum("nhj,nkj->jhk", r, r) / len(r)                         # (J, H, H)
    jitter = 1e-9 * np.trace(second, axis1=1, axis2=2)[:, None, None] / H + 1e-12
    chol = np.linalg.cholesky(second + jitter * np.eye(H))
    extra = {}
    if tails:
        sd = np.sqrt(np.maximum(np.einsum("jhh->hj", second), 0.0))           # (H, J)
        df, amp = fit_tails(r, sd)
        extra = {"df": df, "amplitude": amp}
    return ResidualCalibration(chol, {"samples": int(samples.shape[0]), "futures": int(full.sum()), **extra,
                                      **(info or {})})
