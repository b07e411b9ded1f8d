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
applies it to ``robot_samples`` and returns the model's own as ``robot_samples_raw``. The file
names the stage 4 it was fitted for (``stage4_sha256``, the SHA-256 of ``RUN/stage4.pt``): a
calibration whose stage 4 has since been refitted describes another model's errors and is
refused when loaded (:func:`load_calibration`; :func:`is_current` tells without raising).

An ensemble run whose predictive is centred on the members' mean (``members_predictive =
"centred"``) can hold one more, ``RUN/calibration_ensemble.json`` (:data:`ENSEMBLE_FILE`): a
residual error model fitted on the errors of the *ensemble's* mean, which errs less than any
member's, on trials that no member's stage 4 saw (a fold ensemble, :mod:`inference.crossfit`).
The run's :class:`~inference.ensemble.EnsemblePredictor` then applies it to the members' raw
draws centred on their mean, in place of the members' own calibrations (which still shape each
member's sampled paths). It names every member's stage 4 (a list of digests) and is refused,
as a member's is, once any of them is refitted (:func:`load_ensemble_calibration`).
"""
from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

SCHEMA = "ibg.calibration/1"
FILE = "calibration.json"
#: the calibration of the closed loop's predictive (``ibg calibrate RUN --loop``): fitted on
#: closed-loop episodes, where the robot is where it drove itself
LOOP_FILE = "calibration_loop.json"
#: the field naming the stage 4 a calibration was fitted for
DIGEST_FIELD = "stage4_sha256"
#: an ensemble run's calibration of its centred predictive, on the ensemble mean's own errors (module doc)
ENSEMBLE_FILE = "calibration_ensemble.json"


def stage4_digest(run: str | Path) -> str | None:
    """SHA-256 (hex) of ``RUN/stage4.pt``, or None where the fit has no stage 4 yet."""
    path = Path(run) / "stage4.pt"
    return hashlib.sha256(path.read_bytes()).hexdigest() if path.exists() else None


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
        """Write ``RUN/calibration.json`` (``loop``: ``calibration_loop.json``) whole, naming ``RUN``'s
        present stage 4 (:data:`DIGEST_FIELD`)."""
        from recordings.atomic import write_text
        path = calibration_path(run, loop=loop)
        d = self.to_dict()
        d[DIGEST_FIELD] = stage4_digest(run)
        write_text(path, json.dumps(d, indent=1))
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
    a post-hoc predictive, stated as such (``method = "residual"``) -- unless ``info["spread_power"]
    = a > 0`` (fitted by :func:`fit_residual` with ``heteroscedastic=True``): then each future's
    error model is scaled, per joint, by ``(its own samples' sd / spread_ref) ** a`` (the geometric
    mean over the steps of the ratio to the validation futures' median sd at that step): the model's
    spread says *where* it is less sure, the validation errors say how much that is worth."""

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
        dev = np.einsum("jhk,...kj->...hj", L, eps)
        if self.info.get("step_quantiles"):           # each step's deviations onto its validation quantiles
            dev = _map_steps(dev, self.chol, self.info["step_quantiles"])
        else:
            dev = amp * dev
        if self.info.get("spread_power"):              # wider where the model itself is less sure
            dev = dev * self.spread_factor(samples)[None, ..., None, :]
        return m[None] + dev

    def spread_factor(self, samples: np.ndarray) -> np.ndarray:
        """``samples (S, ..., H, J)`` (the model's own) -> ``(..., J)``: how much wider than usual the
        model's own spread is for this future, ``(geometric mean over steps of sd / spread_ref) **
        spread_power``, clipped to ``[0.1, 10]`` (1 everywhere without ``spread_power``)."""
        return _spread_factor(samples, self.info.get("spread_ref"), float(self.info.get("spread_power") or 0.0))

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
    info = {k: v for k, v in d.items() if k not in ("schema", "method", "description", key, DIGEST_FIELD)}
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


def members_digests(run: str | Path) -> list:
    """The SHA-256 of every member's ``stage4.pt`` of an ensemble run (member 0 the run itself)."""
    from .checkpoint import read_config
    from .shared_stages import fit_dirs
    return [stage4_digest(d) for d in fit_dirs(run, read_config(Path(run)).members)]


def save_ensemble_calibration(cal, run: str | Path) -> Path:
    """Write ``cal`` as ``RUN/calibration_ensemble.json`` whole, naming every member's present stage 4."""
    from recordings.atomic import write_text
    d = cal.to_dict()
    d[DIGEST_FIELD] = members_digests(run)
    path = Path(run) / ENSEMBLE_FILE
    write_text(path, json.dumps(d, indent=1))
    return path


def load_ensemble_calibration(run: str | Path):
    """``RUN/calibration_ensemble.json`` or None where the run holds none; refused (naming the file) where it is not
    JSON, of an unknown kind, or fitted for members' stage 4s other than the run's present ones."""
    from .checkpoint import RunError
    path = Path(run) / ENSEMBLE_FILE
    if not path.exists():
        return None
    try:
        d = json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise RunError(f"not valid JSON ({e}); run `ibg calibrate` again or delete it", source=str(path)) from None
    if isinstance(d, dict) and d.get(DIGEST_FIELD) != members_digests(run):
        raise RunError("fitted for other members' stage 4 than the run's (a member was refitted after `ibg calibrate`); "
                       "run `ibg calibrate` again or delete the file", source=str(path), field=DIGEST_FIELD)
    return calibration_from_dict(d, source=str(path))


def ensemble_is_current(run: str | Path) -> bool:
    """True where ``run`` holds an ensemble calibration that loads (:func:`load_ensemble_calibration`)."""
    from .checkpoint import RunError
    try:
        return load_ensemble_calibration(run) is not None
    except RunError:
        return False


def calibration_path(run: str | Path, *, loop: bool = False) -> Path:
    """``RUN/calibration.json`` (``loop``: ``RUN/calibration_loop.json``), whether or not it exists."""
    return Path(run) / (LOOP_FILE if loop else FILE)


def read_calibration_file(run: str | Path, *, loop: bool = False) -> dict | None:
    """The fields of ``RUN/calibration.json`` (``loop``: ``RUN/calibration_loop.json``) as stored, or None
    where the run holds none; a file that is not JSON is refused, naming it."""
    path = calibration_path(run, loop=loop)
    if not path.exists():
        return None
    from .checkpoint import RunError
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise RunError(f"not valid JSON ({e}); run `ibg calibrate` again or delete it", source=str(path)) from None


def load_calibration(run: str | Path, *, loop: bool = False):
    """``RUN/calibration.json`` (``loop``: ``RUN/calibration_loop.json``) or None where the run holds none."""
    d = read_calibration_file(run, loop=loop)
    if d is None:
        return None
    from .checkpoint import RunError
    path = calibration_path(run, loop=loop)
    if _stale(d, run):
        raise RunError(f"fitted for another stage 4 than the run's (RUN/stage4.pt was refitted after `ibg calibrate"
                       f"{' --loop' * loop}`); run `ibg calibrate{' --loop' * loop}` again or delete the file",
                       source=str(path), field=DIGEST_FIELD)
    return calibration_from_dict(d, source=str(path))


def _stale(d, run) -> bool:
    """True where the calibration ``d`` names a stage 4 other than ``run``'s (files written before
    :data:`DIGEST_FIELD` existed name none and are taken as they are)."""
    want = d.get(DIGEST_FIELD) if isinstance(d, dict) else None
    return want is not None and want != stage4_digest(run)


def is_current(run: str | Path, *, loop: bool = False) -> bool:
    """True where ``run`` (one fit's directory) holds a calibration that loads (:func:`load_calibration`:
    readable, of a known kind, fitted for its present stage 4)."""
    from .checkpoint import RunError
    try:
        return load_calibration(run, loop=loop) is not None
    except RunError:
        return False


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


#: the heaviest tails :func:`fit_tails` fits: a t with fewer degrees of freedom has no finite mean,
#: and with it neither the CRPS nor the energy score of its samples would be defined
DF_MIN = 1.5
#: beyond this many degrees of freedom the t is taken for the Gaussian it then nearly is
DF_MAX = 200.0


def _t_ratio(df: float | None) -> float:
    """The ratio of the 90 % to the 50 % central half-width of a t with ``df`` degrees of freedom
    (``None``: of the Gaussian, 2.44); it falls from 4.25 at 1.5 to the Gaussian's as ``df`` grows."""
    from scipy import stats

    d = stats.norm if df is None else stats.t(df)
    return float(d.ppf(0.95) / d.ppf(0.75))


def fit_tails(r: np.ndarray, sd: np.ndarray) -> tuple[float | None, float]:
    """``(df, amplitude)`` of a scaled t over the standardised errors ``r / sd`` (pooled):
    ``df`` (None: Gaussian) solves "the t's ratio of its 90 % to its 50 % central half-width
    is the errors' ratio of their 90 % to their 50 % absolute quantile", continuously in
    ``[DF_MIN, DF_MAX]`` (clamped at the ends: a ratio below the t's at ``DF_MAX`` is
    Gaussian); the amplitude then makes the 90 % one match. ``r (n, H, J)``, ``sd (H, J)``.

    (Until 2026-12-24 ``df`` was the nearest of a grid that stopped at 2.5 degrees of
    freedom, where half the members of the held-out runs sat; solving for it changed their coverage by
    less than 0.01: docs/evaluation.md "Tails as heavy as the errors'".)"""
    from scipy import optimize, stats

    u = np.abs(r / np.maximum(sd, 1e-12)[None]).ravel()
    q50, q90 = np.quantile(u, [0.5, 0.9])
    ratio = q90 / max(q50, 1e-12)
    if ratio <= _t_ratio(DF_MAX):
        df = None
    elif ratio >= _t_ratio(DF_MIN):
        df = DF_MIN
    else:       # the ratio falls monotonically in df: one root in log df
        ld = optimize.brentq(lambda x: _t_ratio(float(np.exp(x))) - ratio, np.log(DF_MIN), np.log(DF_MAX),
                             xtol=1e-6)
        df = float(np.exp(ld))
    d = stats.norm if df is None else stats.t(df)
    return df, float(q90 / d.ppf(0.95))


def _sample_sd(samples: np.ndarray) -> np.ndarray:
    """``(S, ..., H, J)`` -> ``(..., H, J)``: the samples' standard deviation (ddof 1)."""
    return np.sqrt(np.maximum(samples.var(0, ddof=1), 0.0))


def _spread_factor(samples, ref, power: float) -> np.ndarray:
    """See :meth:`ResidualCalibration.spread_factor`; ``ref (Hf, J)`` or None."""
    shape = samples.shape[1:-2] + samples.shape[-1:]
    if not power or ref is None or samples.shape[0] < 2:
        return np.ones(shape)
    ref = np.asarray(ref, float)
    H = min(samples.shape[-2], len(ref))
    sd = _sample_sd(samples)[..., :H, :]
    rel = np.exp(np.mean(np.log(np.maximum(sd, 1e-12) / np.maximum(ref[:H], 1e-12)), axis=-2))
    return np.clip(rel ** power, 0.1, 10.0)


#: the probabilities at which :func:`fit_residual` (``step_quantiles``) matches each step's absolute
#: standardised deviation to the validation errors'
STEP_PROBS = (0.05, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.85, 0.9, 0.95, 0.98)
#: ... with the errors' quantiles averaged over this many neighbouring steps (1: none; each step's own: a
#: step whose sd is inflated by a few large errors would otherwise borrow its neighbours' shape)
STEP_SMOOTH = 1


def _fit_step_quantiles(rk: np.ndarray, sd: np.ndarray, df: float | None) -> dict:
    """Per horizon step, the quantiles of ``|rk| / sd`` (pooled over futures and joints, averaged over
    :data:`STEP_SMOOTH` neighbouring steps) at :data:`STEP_PROBS`, beside those of ``|t_df|`` (the
    error model's standardised deviation; None: Gaussian): the knots of a monotone map from one to the other."""
    from scipy import stats

    d = stats.norm if df is None else stats.t(df)
    probs = np.asarray(STEP_PROBS)
    model = d.ppf((1 + probs) / 2)
    u = np.abs(rk) / np.maximum(sd, 1e-12)[None]                                # (n, H, J)
    errs = np.quantile(np.moveaxis(u, 1, 0).reshape(u.shape[1], -1), probs, axis=1).T   # (H, P)
    errs = np.maximum.accumulate(_smooth(errs, STEP_SMOOTH), axis=1)              # monotone in p
    return {"p": probs.tolist(), "model": model.tolist(), "errors": errs.tolist()}


def _map_steps(dev: np.ndarray, chol: np.ndarray, q: dict) -> np.ndarray:
    """``dev (S, ..., H, J)``: deviations of the error model before its amplitude (``L eps / sqrt(w)``) ->
    the same, each value's ``|dev| / sd`` moved from the model's quantile to the validation errors' at that
    step (piecewise linear between the knots, through the origin below the first, with the last slope above
    the last: monotone, so a path keeps its order and its smoothness), times ``sd``."""
    sd = np.sqrt(np.einsum("jhk,jhk->hj", chol, chol))                           # (Hf, J)
    x = np.asarray(q["model"], float)
    y = np.asarray(q["errors"], float)
    H = dev.shape[-2]
    out = np.empty_like(dev)
    for h in range(H):
        yh = y[min(h, len(y) - 1)]
        a = np.abs(dev[..., h, :]) / np.maximum(sd[h], 1e-12)
        slope = (yh[-1] - yh[-2]) / max(x[-1] - x[-2], 1e-12)
        v = np.where(a <= x[0], a * yh[0] / max(x[0], 1e-12),
                     np.where(a >= x[-1], yh[-1] + (a - x[-1]) * slope, np.interp(a, x, yh)))
        out[..., h, :] = np.sign(dev[..., h, :]) * v * sd[h]
    return out


#: the exponents of the model's spread that :func:`fit_residual` chooses from (heteroscedastic)
SPREAD_POWERS = (0.0, 0.25, 0.5, 0.75, 1.0, 1.25, 1.5)


def _t_loglik(r: np.ndarray, scale: np.ndarray, df: float | None) -> float:
    """Sum of the log densities of ``r`` under a centred t (``df``; None: Gaussian) of ``scale``."""
    from scipy import stats

    d = stats.norm if df is None else stats.t(df)
    return float(np.sum(d.logpdf(r / scale) - np.log(scale)))


def fit_residual(samples: np.ndarray, truth: np.ndarray, mask: np.ndarray | None = None, *,
                 info: dict | None = None, tails: bool = True,
                 heteroscedastic: bool = False, step_quantiles: bool = False) -> ResidualCalibration:
    """The error model of :class:`ResidualCalibration` from ``samples (S, N, H, J)`` and
    ``truth (N, H, J)``; only futures observed over the whole horizon are used. ``tails``:
    also fit a t's degrees of freedom and amplitude (:func:`fit_tails`), so that the 50 %
    and the 90 % intervals both match; ``False``: Gaussian, second moments only.
    ``heteroscedastic``: each future's error model scaled by a power of the model's own spread
    (:class:`ResidualCalibration`). ``step_quantiles``: then, step by step, the deviations' sizes
    mapped monotonically onto the validation errors' quantiles at that step (:data:`STEP_PROBS`),
    so that every central interval matches at every step, not only the 50 % and 90 % pooled."""
    samples, truth, mask = _checked(samples, truth, mask)
    full = mask.all(1)
    N, H, J = truth.shape
    if full.sum() < 2:
        raise ValueError("the residual calibration needs at least 2 futures observed over the whole horizon")
    r = truth[full] - samples[:, full].mean(0)                                 # (n, H, J)

    def model(k):       # the error model of the errors divided by each future's factor k (n, J)
        rk = r / k[:, None, :]
        second = np.einsum("nhj,nkj->jhk", rk, rk) / len(rk)                  # (J, H, H)
        sd = np.sqrt(np.maximum(np.einsum("jhh->hj", second), 0.0))            # (H, J)
        df, amp = fit_tails(rk, sd) if tails else (None, 1.0)
        return second, sd, df, amp

    def loglik(k):      # the errors' likelihood under the error model of factor k
        _, sd, df, amp = model(k)
        return _t_loglik(r, np.maximum(amp * sd[None] * k[:, None, :], 1e-12), df)

    extra, k = {}, np.ones((len(r), J))
    if heteroscedastic:
        ref = np.median(_sample_sd(samples[:, full]), axis=0)                  # (H, J)
        fits = [(a, _spread_factor(samples[:, full], ref, a)) for a in SPREAD_POWERS]
        scored = [(loglik(kk), a, kk) for a, kk in fits]
        _, a, k = max(scored, key=lambda x: x[0])
        extra = {"spread_power": a, "spread_ref": ref.tolist(),
                 "spread_power_loglik": {str(b): round(ll, 1) for ll, b, _ in scored}}
    second, sd, df, amp = model(k)
    jitter = 1e-9 * np.trace(second, axis1=1, axis2=2)[:, None, None] / H + 1e-12
    chol = np.linalg.cholesky(second + jitter * np.eye(H))
    if tails:
        extra.update({"df": df, "amplitude": amp})
    if step_quantiles:
        extra["step_quantiles"] = _fit_step_quantiles(r / k[:, None, :], sd, df)
    return ResidualCalibration(chol, {"samples": int(samples.shape[0]), "futures": int(full.sum()), **extra,
                                      **(info or {})})
