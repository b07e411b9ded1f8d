"""inference.svi.fit_stage: Polyak averaging of the parameters (``train.ema_decay``) and which
parameters it keeps (``train.keep``)."""
from __future__ import annotations

import pyro
import pyro.distributions as dist
import pytest
import torch
from torch import nn

from inference.svi import fit_stage
from inference.variant import TrainSpec


class Regression(nn.Module):
    """y ~ N(x w + b, 0.5): a point estimate of (w, b), the guide empty. x: (N, 3), y: (N,)."""

    def __init__(self):
        super().__init__()
        torch.manual_seed(0)
        self.lin = nn.Linear(3, 1)

    def model(self, x, y):
        pyro.module("reg", self)
        with pyro.plate("n", x.shape[0]):
            pyro.sample("y", dist.Normal(self.lin(x).squeeze(-1), 0.5), obs=y)

    def guide(self, x, y):
        pass


def _data():
    g = torch.Generator().manual_seed(1)
    x = torch.randn(64, 3, generator=g)
    y = x @ torch.tensor([1.0, -2.0, 0.5]) + 0.3 + 0.5 * torch.randn(64, generator=g)
    return x, y


def _fit(ema_decay, validate, *, val=None, keep="best", eval_every=10, keep_top=1):
    """The fitted module, its parameters after every step, the fit's result and its ``(val_loss, step)``
    evaluations (on ``val``, ``(x, y)``, default the training data)."""
    x, y = _data()
    xv, yv = val if val is not None else (x, y)
    m = Regression()
    raw, vals = [], []
    spec = TrainSpec(optimizer="adam", lr=0.05, steps=30, eval_every=eval_every, patience=0, ema_decay=ema_decay,
                     keep=keep, keep_top=keep_top)

    def log(rec):
        if "loss" in rec:                 # a step's record (not keep_top's closing one)
            raw.append({k: v.detach().clone() for k, v in m.state_dict().items()})
        if "val_loss" in rec:
            vals.append((rec["val_loss"], rec["step"]))
    res = fit_stage(9, m, m.model, m.guide, train_args=lambda step: ((x, y), {}),
                    val_args=(lambda: ((xv, yv), {})) if validate else None, train_units=64, val_units=64,
                    spec=spec, seed=0, log=log, progress=False)
    return m, raw, res, vals


def test_ema_is_the_moving_average_of_the_raw_parameters():
    decay = 0.8
    plain, raw, *_ = _fit(0.0, validate=False)
    averaged, raw_ema, *_ = _fit(decay, validate=False)
    for a, b in zip(raw, raw_ema):                      # the optimiser's path is the same
        for k in a:
            torch.testing.assert_close(a[k], b[k])
    expected = {k: v.clone() for k, v in raw[0].items()}   # the first update copies
    for snap in raw[1:]:
        for k in expected:
            expected[k] = decay * expected[k] + (1 - decay) * snap[k]
    for k, v in averaged.state_dict().items():
        torch.testing.assert_close(v, expected[k])
        assert not torch.allclose(v, plain.state_dict()[k])   # and it is not the raw end point


def test_validation_sees_the_average_but_the_optimiser_goes_on_from_the_raw_parameters():
    _, raw_plain, *_ = _fit(0.0, validate=True)
    _, raw_ema, *_ = _fit(0.9, validate=True)
    assert len(raw_plain) == len(raw_ema) == 30
    for a, b in zip(raw_plain, raw_ema):
        for k in a:
            torch.testing.assert_close(a[k], b[k])


def test_ema_decay_is_bounded():
    from inference.variant import VariantError, variant_from_dict
    with pytest.raises(VariantError, match="ema_decay"):
        variant_from_dict({"train": {"ema_decay": 1.0}})


def test_keep_last_returns_the_last_steps_parameters_and_best_those_of_the_lowest_validation_loss():
    """Validated on data whose optimum lies a little way along the path to the training optimum,
    the validation loss falls, then rises: ``keep = "best"`` returns the parameters of its lowest
    evaluation, ``keep = "last"`` those of step 30; the optimiser's path is the same either way."""
    g = torch.Generator().manual_seed(2)
    xv = torch.randn(64, 3, generator=g)
    yv = xv @ torch.tensor([0.2, -0.3, 0.1])        # between the initial weights and the training ones
    m_best, s_best, r_best, v_best = _fit(0.0, True, val=(xv, yv), keep="best", eval_every=5)
    m_last, s_last, r_last, _ = _fit(0.0, True, val=(xv, yv), keep="last", eval_every=5)
    best, last = m_best.state_dict(), m_last.state_dict()
    for a, b in zip(s_best, s_last):
        for k in a:
            torch.testing.assert_close(a[k], b[k])
    lowest, at = min(v_best)
    assert at < 30 and r_best.best_val == r_last.best_val == lowest     # the loss rose again after `at`
    for k in best:
        torch.testing.assert_close(best[k], s_best[at - 1][k])
        torch.testing.assert_close(last[k], s_last[-1][k])
        assert not torch.allclose(best[k], last[k])
    from inference.variant import VariantError, variant_from_dict
    with pytest.raises(VariantError, match="keep"):
        variant_from_dict({"train": {"stage4": {"keep": "final"}}})


def test_keep_top_keeps_the_mean_of_the_best_validated_states_and_reports_its_own_validation_loss():
    """``keep_top = 3``: the kept parameters are the element-wise mean of the states of the three
    lowest validation losses (the optimiser's path unchanged), and ``best_val`` is the loss of that
    mean, evaluated once more -- not the lowest of the three."""
    g = torch.Generator().manual_seed(2)
    xv = torch.randn(64, 3, generator=g)
    yv = xv @ torch.tensor([0.2, -0.3, 0.1])
    m, raw, res, vals = _fit(0.0, True, val=(xv, yv), keep="best", eval_every=5, keep_top=3)
    _, raw_best, *_ = _fit(0.0, True, val=(xv, yv), keep="best", eval_every=5)
    for a, b in zip(raw, raw_best):                     # the optimiser's path is the same
        for k in a:
            torch.testing.assert_close(a[k], b[k])
    best3 = sorted(vals)[:3]
    kept = [r for r in res.history if "kept_val_loss" in r]
    assert len(kept) == 1 and kept[0]["kept_steps"] == sorted(s for _, s in best3)
    for k, v in m.state_dict().items():
        torch.testing.assert_close(v, torch.stack([raw[s - 1][k] for _, s in best3]).mean(0))
    # the mean's own validation loss, recomputed: the model is linear-Gaussian, so a closed form (per unit)
    with torch.no_grad():
        nll = -dist.Normal(m.lin(xv).squeeze(-1), 0.5).log_prob(yv).sum().item() / 64
    assert res.best_val == pytest.approx(nll, rel=1e-5) and kept[0]["kept_val_loss"] == res.best_val
    assert res.best_val != best3[0][0]
    from inference.variant import VariantError, variant_from_dict
    with pytest.raises(VariantError, match="keep_top"):
        variant_from_dict({"train": {"stage4": {"keep": "last", "keep_top": 3}}})
    with pytest.raises(VariantError, match="keep_top"):
        variant_from_dict({"train": {"keep_top": 0}})
