"""The post-hoc spread calibration: it repairs a known miscalibration, keeps the mean and the
shape of a sample, and its file round-trips or fails with a clear error."""
from __future__ import annotations

import json

import numpy as np
import pytest

from evaluation import metrics as M
from evaluation.ppc import finite_sample_coverage
from inference.calibration import SpreadCalibration, fit_spread, load_calibration
from inference.checkpoint import RunError


def _world(rng, N, S, spread, H=8, J=3):
    """Truth ~ N(mu, sigma_k^2) with a step-dependent sigma; samples with ``spread`` x sigma."""
    sigma = np.linspace(0.1, 1.0, H)[:, None] * np.ones(J)
    mu = rng.normal(size=(N, 1, J))
    truth = mu + rng.normal(size=(N, H, J)) * sigma
    samples = mu[None] + rng.normal(size=(S, N, H, J)) * sigma * spread
    return samples, truth


@pytest.mark.parametrize("spread", [0.4, 2.5])
def test_fit_spread_repairs_an_over_or_under_confident_ensemble(spread):
    rng = np.random.default_rng(0)
    S = 40
    samples, truth = _world(rng, 3000, S, spread)
    cal = fit_spread(samples, truth, smooth=1)
    # the ensemble mean's own noise (spread^2 / S) is part of the error the scale matches
    expect_scale = np.sqrt((1 + spread ** 2 / S) / ((1 + 1 / S) * spread ** 2))
    assert np.allclose(cal.scale, expect_scale, rtol=0.08)
    test_s, test_y = _world(np.random.default_rng(1), 2000, S, spread)
    raw = M.central_interval_coverage(test_s, test_y, 0.9)["overall"]
    fixed = M.central_interval_coverage(cal.apply(test_s), test_y, 0.9)["overall"]
    expect = finite_sample_coverage(0.9, S)
    assert abs(raw - expect) > 0.1
    assert abs(fixed - expect) < 0.02


def test_apply_keeps_the_mean_and_a_smooth_sample_smooth():
    t = np.linspace(0, 1, 40)
    rng = np.random.default_rng(2)
    samples = np.sin(3 * t)[None, None, :, None] + rng.normal(size=(10, 4, 1, 2)) * t[None, None, :, None]
    cal = SpreadCalibration(np.full((40, 2), 3.0))
    out = cal.apply(samples)
    assert np.allclose(out.mean(0), samples.mean(0))
    assert np.allclose(out - out.mean(0), 3.0 * (samples - samples.mean(0)))
    d2 = lambda x: np.abs(np.diff(x, 2, axis=-2)).mean()
    assert d2(out) < 1e-2
    assert cal.scales_for(45).shape == (45, 2) and np.all(cal.scales_for(45)[40:] == 3.0)


def test_the_file_round_trips_and_bad_files_are_named(tmp_path):
    cal = SpreadCalibration(np.full((5, 7), 1.5), {"trials": ["a"]})
    cal.save(tmp_path)
    back = load_calibration(tmp_path)
    assert np.array_equal(back.scale, cal.scale) and back.info["trials"] == ["a"]
    assert load_calibration(tmp_path / "nowhere") is None
    (tmp_path / "calibration.json").write_text("{not json")
    with pytest.raises(RunError, match="calibration.json.*not valid JSON"):
        load_calibration(tmp_path)
    (tmp_path / "calibration.json").write_text(json.dumps({"schema": "ibg.calibration/1", "scale": [[1.0, -1.0]]}))
    with pytest.raises(RunError, match="field 'scale'"):
        load_calibration(tmp_path)
    with pytest.raises(ValueError, match="at least 2 samples"):
        fit_spread(np.zeros((1, 2, 3, 1)), np.zeros((2, 3, 1)))


def test_the_residual_error_model_is_calibrated_and_smooth():
    """Errors that are smooth over the horizon (a random slope): the fitted error model's
    samples cover at the nominal rate at every step and are as smooth as the errors."""
    from inference.calibration import ResidualCalibration, calibration_from_dict, fit_residual

    rng = np.random.default_rng(3)
    H, J, S = 20, 2, 40

    def world(n):
        t = np.arange(1, H + 1)[None, :, None] / H
        mu = rng.normal(size=(n, 1, J))
        truth = mu + rng.normal(size=(n, 1, J)) * t            # smooth errors around mu
        samples = mu[None] + 1e-4 * rng.normal(size=(S, n, H, J))   # the model: right mean, ~no spread
        return samples, truth

    cal = fit_residual(*world(3000))
    s, y = world(2000)
    out = cal.apply(s, rng=np.random.default_rng(4))
    cov = M.central_interval_coverage(out, y, 0.9)
    assert abs(cov["overall"] - finite_sample_coverage(0.9, S)) < 0.02
    assert min(cov["per_step"]) > 0.82
    d2 = np.abs(np.diff(out - s.mean(0), 2, axis=-2)).mean()
    assert d2 < 1e-3                                             # the errors are linear in t: no curvature
    back = calibration_from_dict(json.loads(json.dumps(cal.to_dict())))
    assert isinstance(back, ResidualCalibration) and np.allclose(back.chol, cal.chol)
    with pytest.raises(ValueError, match="20-step horizon"):
        cal.apply(np.zeros((2, 1, 25, J)))


def _t_errors_world(rng, n, *, df, H=20, J=2, S=60):
    """``(samples (S, n, H, J), truth (n, H, J))``: the samples sit (to 1e-4) on each future's mean, the truth
    is off it by one t draw (``df`` degrees of freedom) per future and joint, growing linearly over the horizon."""
    t = np.arange(1, H + 1)[None, :, None] / H
    mu = rng.normal(size=(n, 1, J))
    truth = mu + rng.standard_t(df, size=(n, 1, J)) * t
    return mu[None] + 1e-4 * rng.normal(size=(S, n, H, J)), truth


def test_heavy_tailed_errors_get_a_t_error_model():
    """Errors whose size varies from future to future (a t with 3 degrees of freedom): the
    Gaussian error model covers too much with its 50 % interval; the fitted t matches 50 % and 90 %."""
    from inference.calibration import calibration_from_dict, fit_residual

    rng = np.random.default_rng(5)
    S = 60
    world = lambda n: _t_errors_world(rng, n, df=3, S=S)

    fit_s, fit_y = world(3000)
    gauss, heavy = fit_residual(fit_s, fit_y, tails=False), fit_residual(fit_s, fit_y)
    assert heavy.info["df"] is not None and heavy.info["df"] <= 5 and "df" not in gauss.info
    s, y = world(2000)
    ref50, ref90 = finite_sample_coverage(0.5, S), finite_sample_coverage(0.9, S)
    g = {lv: M.central_interval_coverage(gauss.apply(s, rng=np.random.default_rng(1)), y, lv)["overall"]
         for lv in (0.5, 0.9)}
    h = {lv: M.central_interval_coverage(heavy.apply(s, rng=np.random.default_rng(1)), y, lv)["overall"]
         for lv in (0.5, 0.9)}
    assert g[0.5] > ref50 + 0.08                       # the Gaussian is too wide in the middle
    assert abs(h[0.5] - ref50) < 0.04 and abs(h[0.9] - ref90) < 0.03
    back = calibration_from_dict(json.loads(json.dumps(heavy.to_dict())))
    assert back.info["df"] == heavy.info["df"] and back.info["amplitude"] == heavy.info["amplitude"]


def test_tails_heavier_than_any_former_grid_point_are_fitted():
    """Errors from a t with 1.8 degrees of freedom (heavier than the 2.5 at which the former grid of
    candidates stopped): the fitted df is near 1.8, and on fresh futures of the same world both
    the 50 % and the 90 % interval cover nominally; a t clamped at 2.5 with its amplitude matched at
    90 % covers too much at 50 %."""
    from scipy import stats

    from inference.calibration import DF_MIN, _t_ratio, fit_residual, fit_tails

    assert _t_ratio(DF_MIN) > _t_ratio(2.5) > _t_ratio(None)
    rng = np.random.default_rng(11)
    S = 60
    world = lambda n: _t_errors_world(rng, n, df=1.8, S=S)

    fit_s, fit_y = world(4000)
    cal = fit_residual(fit_s, fit_y)
    assert 1.5 <= cal.info["df"] <= 2.2
    s, y = world(2000)
    ref50, ref90 = finite_sample_coverage(0.5, S), finite_sample_coverage(0.9, S)
    cov = {lv: M.central_interval_coverage(cal.apply(s, rng=np.random.default_rng(2)), y, lv)["overall"]
           for lv in (0.5, 0.9)}
    assert abs(cov[0.5] - ref50) < 0.04 and abs(cov[0.9] - ref90) < 0.03
    # the former grid's heaviest t, amplitude matched at 90 %: too wide in the middle
    r = fit_y - fit_s.mean(0)
    sd = np.sqrt((r ** 2).mean(0))
    u = np.abs(r / sd).ravel()
    amp25 = np.quantile(u, 0.9) / stats.t(2.5).ppf(0.95)
    clamped = type(cal)(cal.chol, {**cal.info, "df": 2.5, "amplitude": amp25})
    wide50 = M.central_interval_coverage(clamped.apply(s, rng=np.random.default_rng(2)), y, 0.5)["overall"]
    assert wide50 > cov[0.5] + 0.03
    # the ends clamp: errors no heavier than a Gaussian's give the Gaussian, a Cauchy's the floor
    g = rng.normal(size=(5000, 1, 1))
    assert fit_tails(g, np.ones((1, 1)))[0] is None or fit_tails(g, np.ones((1, 1)))[0] > 50
    assert fit_tails(rng.standard_cauchy(size=(5000, 1, 1)), np.ones((1, 1)))[0] == DF_MIN


def test_a_heteroscedastic_error_model_follows_the_models_own_spread():
    """Futures whose error size varies and whose samples' spread knows it (the spread proportional to
    the error's scale, but 5x too small): the homoscedastic error model gives every future the same
    width; the heteroscedastic one fits a power of the model's spread near 1, covers nominally at 50 %
    and 90 % on fresh futures, has a lower CRPS, and ignores a spread that carries no information."""
    from inference.calibration import calibration_from_dict, fit_residual
    from evaluation.scores import crps

    rng = np.random.default_rng(21)
    H, J, S = 20, 2, 40

    def world(n, informative=True):
        t = np.arange(1, H + 1)[None, :, None] / H
        mu = rng.normal(size=(n, 1, J))
        size = np.exp(rng.normal(0.0, 0.6, size=(n, 1, J)))                  # each future's error scale
        truth = mu + size * t * rng.normal(size=(n, 1, J))
        told = size if informative else np.exp(rng.normal(0.0, 0.6, size=(n, 1, J)))
        samples = mu[None] + 0.2 * told[None] * t * rng.normal(size=(S, n, H, J))
        return samples, truth

    fit_s, fit_y = world(1500)
    homo, het = fit_residual(fit_s, fit_y), fit_residual(fit_s, fit_y, heteroscedastic=True)
    assert 0.75 <= het.info["spread_power"] <= 1.25 and "spread_power" not in homo.info
    s, y = world(1000)
    ref50, ref90 = finite_sample_coverage(0.5, S), finite_sample_coverage(0.9, S)
    a, b = het.apply(s, rng=np.random.default_rng(3)), homo.apply(s, rng=np.random.default_rng(3))
    for lv, ref in ((0.5, ref50), (0.9, ref90)):
        assert abs(M.central_interval_coverage(a, y, lv)["overall"] - ref) < 0.03
    assert crps(a, y)["mean"] < 0.95 * crps(b, y)["mean"]
    back = calibration_from_dict(json.loads(json.dumps(het.to_dict())))
    assert np.allclose(back.apply(s, rng=np.random.default_rng(3)), a)
    # a spread that says nothing about the error: no power is chosen
    n_s, n_y = world(1500, informative=False)
    assert fit_residual(n_s, n_y, heteroscedastic=True).info["spread_power"] <= 0.25


def test_step_quantiles_match_every_step_where_the_error_shape_changes_over_the_horizon():
    """Errors heavy-tailed (a t with 3 degrees of freedom) at the first steps and Gaussian from step 8 on:
    one t for the whole horizon covers too much at 50 % early and too little late; mapped step by step
    onto the errors' own quantiles, every step covers nominally at 50 % and 90 % on fresh futures, and a
    sampled path keeps its order (the map is monotone)."""
    from inference.calibration import calibration_from_dict, fit_residual

    rng = np.random.default_rng(8)
    H, J, S = 20, 2, 60

    def world(n):
        t = np.arange(1, H + 1)[None, :, None] / H
        mu = rng.normal(size=(n, 1, J))
        w = np.clip(1 - np.arange(H) / 8, 0, 1)[None, :, None]
        e = w * rng.standard_t(3, size=(n, H, J)) + (1 - w) * rng.normal(size=(n, H, J))
        return mu[None] + 1e-4 * rng.normal(size=(S, n, H, J)), mu + (0.3 * t + 0.05) * e

    fit_s, fit_y = world(2000)
    one, steps = fit_residual(fit_s, fit_y), fit_residual(fit_s, fit_y, step_quantiles=True)
    s, y = world(1500)
    ref50, ref90 = finite_sample_coverage(0.5, S), finite_sample_coverage(0.9, S)
    a = steps.apply(s, rng=np.random.default_rng(4))
    b = one.apply(s, rng=np.random.default_rng(4))
    for lv, ref in ((0.5, ref50), (0.9, ref90)):
        per_step = np.asarray(M.central_interval_coverage(a, y, lv)["per_step"])
        assert np.all(np.abs(per_step - ref) < 0.04), (lv, per_step)
    before = np.asarray(M.central_interval_coverage(b, y, 0.5)["per_step"])
    assert before[0] > ref50 + 0.05 and before[-1] < ref50 - 0.02
    # the same draws, mapped: the order of the paths at every step and joint is kept
    assert np.array_equal(np.argsort(a[:, 0], axis=0), np.argsort(b[:, 0], axis=0))
    back = calibration_from_dict(json.loads(json.dumps(steps.to_dict())))
    assert np.allclose(back.apply(s, rng=np.random.default_rng(4)), a)


def test_an_unknown_calibration_method_is_named(tmp_path):
    (tmp_path / "calibration.json").write_text(json.dumps({"schema": "ibg.calibration/1", "method": "magic"}))
    with pytest.raises(RunError, match="unknown calibration method 'magic'"):
        load_calibration(tmp_path)
