"""The safety filter: bounds hold for any command stream; interventions are reported."""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from recordings import load
from robot import SafetyFilter, SafetyLimits, facts

LIM = SafetyLimits.default()
values = st.one_of(st.floats(allow_nan=True, allow_infinity=True, width=64),
                   st.floats(-10, 10), st.sampled_from([1e12, -1e12, 0.0]))


def _check_bounds(out: np.ndarray, q0: np.ndarray, dt: float):
    assert np.all(np.isfinite(out))
    assert np.all(out >= LIM.lower - 1e-12) and np.all(out <= LIM.upper + 1e-12)
    steps = np.diff(np.vstack([q0, out]), axis=0) / dt
    assert np.all(np.abs(steps) <= LIM.max_speed * (1 + 1e-9) + 1e-9)


@settings(max_examples=150, deadline=None)
@given(arrays(np.float64, st.tuples(st.integers(1, 40), st.just(7)), elements=values))
def test_output_never_leaves_limits_or_speed_bound(commands):
    f = SafetyFilter()
    q0 = f.reset(facts().home)
    out = np.stack([f(c) for c in commands])
    _check_bounds(out, q0, f.dt)


def test_adversarial_streams():
    rng = np.random.default_rng(0)
    f = SafetyFilter()
    T = 400
    C = np.tile(facts().home, (T, 1))
    C[50:60] += 3.0                                    # jumps
    C[100] = np.nan                                    # a NaN row
    C[150:155, 2] = np.inf
    C[200:260] = rng.uniform(-1e6, 1e6, size=(60, 7))  # huge values
    C[300::2] += 2.0                                   # chattering
    q0 = f.reset(C[0])
    out = np.stack([f(c) for c in C])
    _check_bounds(out, q0, f.dt)
    counts = f.report.counts
    assert sum(counts["nonfinite"]) == 7 + 5           # every non-finite joint command was held
    assert sum(counts["position"]) > 0 and sum(counts["velocity"]) > 0
    assert f.report.total == sum(sum(v) for v in counts.values())
    ev = f.report.to_dict()["events"]
    assert any(e["kind"] == "nonfinite" and e["step"] == 100 for e in ev)


def test_nan_holds_the_last_safe_command():
    f = SafetyFilter()
    q = f.reset(facts().home)
    out = f(np.full(7, np.nan))
    np.testing.assert_allclose(out, q)
    assert f.report.counts["nonfinite"] == [1] * 7


def test_feasible_streams_pass_unchanged():
    f = SafetyFilter()
    t = np.arange(200) / 40.0
    C = facts().home + 0.3 * np.sin(2 * np.pi * 0.3 * t)[:, None] * np.ones(7) * np.array([1, 0.5, 1, 1, 1, 1, 1])
    C = np.clip(C, LIM.lower + 0.05, LIM.upper - 0.05)
    out = f.filter(C)
    np.testing.assert_allclose(out, C, atol=1e-9)
    assert f.report.total == 0


def test_axis4_limit_does_not_fight_the_waves():
    assert LIM.lower[4] == pytest.approx(facts().lower[4])      # -290 deg, the hard limit
    f = SafetyFilter()
    f.reset(facts().home)
    f.reset(np.array([0.9, -1.2, -0.3, -0.1, -5.06, 0.16, 1.74]))
    assert f(np.array([0.9, -1.2, -0.3, -0.1, -5.06, 0.16, 1.74]))[4] == pytest.approx(-5.06)
    assert f.report.total == 0


def test_bad_arguments_are_named():
    with pytest.raises(ValueError, match="dt"):
        SafetyFilter(dt=0)
    with pytest.raises(RuntimeError, match="reset"):
        SafetyFilter()(np.zeros(7))
    f = SafetyFilter()
    f.reset(facts().home)
    with pytest.raises(ValueError, match="7 joint"):
        f(np.zeros(6))
    with pytest.raises(ValueError, match="max_speed"):
        SafetyLimits(LIM.lower, LIM.upper, -LIM.max_speed, LIM.max_accel)


@pytest.mark.realdata
def test_interventions_on_every_real_training_trial(hri_path, capsys):
    ds = load(hri_path)
    rows = []
    for rec in ds:
        f = SafetyFilter(dt=1.0 / rec.rate_hz)
        out = f.filter(rec.streams["robot"])
        c = {k: sum(v) for k, v in f.report.counts.items()}
        rows.append((rec.trial, rec.action, c, float(np.abs(out - rec.streams["robot"]).max())))
        assert c["position"] == 0 and c["nonfinite"] == 0     # no demonstration leaves the limits
    with capsys.disabled():
        print("\nsafety-filter interventions on the real training trials (trial, gesture, counts, max change rad):")
        for r in rows:
            print(f"  {r[0]:>3} {r[1]:<10} {r[2]} {r[3]:.3f}")
    assert max(r[3] for r in rows) < 0.15
