"""Posterior predictive checks: ArviZ data, calibration, the finite-sample reference."""
from __future__ import annotations

import json

import numpy as np
import pytest

from evaluation.ppc import finite_sample_coverage, inference_data, pit_check, pit_values, write_ppc
from evaluation.protocol import ProtocolSpec, run_protocols
from evaluation import metrics as M
from inference.trained import load_run
from recordings.synthetic import synth_human_robot


@pytest.fixture(scope="module")
def collected(smoke_run):
    run = load_run(smoke_run)
    trials = [r for r in synth_human_robot(seed=21, scale=0.1)][:3]
    from inference.data import prepare_humans
    from recordings import InteractionDataset
    trials = list(prepare_humans(InteractionDataset(trials), run.variant))
    res = run_protocols([run.predictor()], trials, ProtocolSpec(every=20, samples=6), protocols=("anchors",))
    return res, trials


def test_arviz_data_dims_coords_and_calibration(collected, tmp_path):
    res, trials = collected
    assert set(res) == {"anchors"}          # only the protocol asked for runs
    c = res["anchors"]["hme"]
    idata = inference_data(c, trials, horizon=40)
    pp = idata.posterior_predictive["robot"]
    assert pp.dims == ("chain", "draw", "trial", "anchor", "step", "joint")
    assert pp.sizes["draw"] == 6 and pp.sizes["step"] == 40 and pp.sizes["joint"] == 7
    assert list(idata.posterior_predictive["robot"].coords["joint"].values)[0] == "yumi_r_joint_1"
    assert idata.observed_data["robot"].dims == ("trial", "anchor", "step", "joint")
    assert "chain" not in idata.observed_data["robot"].dims
    assert idata.posterior_predictive["human"].dims[-1] == "coord"
    assert set(idata.constant_data.data_vars) == {"trial_length", "anchor_frame", "mask"}
    assert int(idata.constant_data["mask"].sum()) == len(c.index) * 40
    out = write_ppc(tmp_path, res["anchors"], trials, horizon=40)
    cal = json.loads((tmp_path / "calibration.json").read_text())
    e = cal["methods"]["hme"]
    assert 0 <= e["coverage_50"] <= e["coverage_90"] <= 1 and len(e["per_step_90"]) == 40
    assert e["expected_if_calibrated_90"] == pytest.approx(0.9 * 5 / 7)
    assert e["crps_mean"] > 0 and len(e["crps_per_step"]) == 40 and e["energy_score_mean"] > 0
    assert e["roughness_ratio"] > 0 and "raw" not in e
    assert 0 <= e["pit_ecdf_max_deviation"] <= 1 and isinstance(e["pit_ecdf_in_band_95"], bool)
    assert 0 < e["pit_ecdf_band_95"] < 0.5
    import arviz as az

    back = az.from_netcdf(tmp_path / "ppc_hme.nc")
    assert back.posterior_predictive["robot"].shape == pp.shape
    for f in out["figures"]:
        assert (tmp_path / f).stat().st_size > 1000


@pytest.mark.parametrize("S", [30, 100])
def test_finite_sample_coverage_is_what_a_perfect_model_gets(S):
    """Samples and truth from one distribution: the empirical interval covers level (S-1)/(S+1)."""
    rng = np.random.default_rng(0)
    samples = rng.standard_normal((S, 4000, 1, 1))
    truth = rng.standard_normal((4000, 1, 1))
    cov = M.central_interval_coverage(samples, truth, 0.9)["overall"]
    assert abs(cov - finite_sample_coverage(0.9, S)) < 0.02


def test_randomised_pit_of_a_calibrated_predictive_stays_in_the_band_and_the_plain_fraction_does_not():
    rng = np.random.default_rng(3)
    S, N = 20, 3000
    samples, truth = rng.standard_normal((S, N, 1, 2)), rng.standard_normal((N, 1, 2))
    chk = pit_check(pit_values(samples, truth))
    assert chk["pit_ecdf_in_band_95"] and chk["pit_ecdf_max_deviation"] < chk["pit_ecdf_band_95"]
    # k / S is off the uniform CDF by up to 1 / (S + 1): more than the band is wide for 6000 values
    assert not pit_check((samples <= truth[None]).mean(0).reshape(-1))["pit_ecdf_in_band_95"]


@pytest.mark.parametrize("spread, inside", [(1.0, True), (1.6, False), (0.6, False)])
def test_pit_check_flags_an_over_or_under_dispersed_predictive(spread, inside):
    rng = np.random.default_rng(4)
    samples, truth = spread * rng.standard_normal((50, 2000, 1, 1)), rng.standard_normal((2000, 1, 1))
    assert pit_check(pit_values(samples, truth))["pit_ecdf_in_band_95"] is inside
