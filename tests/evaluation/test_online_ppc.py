"""The lean online predictor, the closed loop and the posterior predictive checks."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from evaluation.generation import Generator
from evaluation.online import LeanPredictor
from evaluation.ppc import inference_data, write_ppc
from evaluation.protocol import ModelMethod, ProtocolSpec, run_protocols
from evaluation.simulation.interact import interact
from inference.data import prepare_humans
from inference.run import train_run
from inference.staged import load_models
from inference.variant import load_variant
from recordings import InteractionDataset
from recordings.synthetic import synth_human_robot
from robot import SafetyLimits

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module", params=["absolute", "previous_frame"])
def run(request, tmp_path_factory):
    path = tmp_path_factory.mktemp("run")
    cfg = path / "variant.toml"
    cfg.write_text(f'base = "{ROOT / "configs" / "smoke.toml"}"\n[model]\nwindow_origin = "{request.param}"\n')
    train_run(load_variant(cfg), path / "run", hhi="synthetic", hri="synthetic", progress=False)
    v, m, n = load_models(path / "run")
    recs = prepare_humans(synth_human_robot(seed=21, scale=0.1), v)
    return path / "run", v, m, n, recs


def test_lean_predictor_matches_the_generator(run):
    _, v, m, n, recs = run
    rec = recs[0]
    H, R = rec.streams["human"], rec.streams["robot"]
    fs = Generator(m, v, n).filtered_streams(H, R)
    lp = LeanPredictor(m, v, n)
    for t in range(80):
        lp.update(H[t], R[t])
        np.testing.assert_allclose(lp.predict()[0], fs["robot_one_step"][t + 1], atol=1e-4)
    S = lp.predict(25)
    assert S.shape == (25, v.window, 7) and S.std(0).mean() > 0


def test_closed_loop_runs_within_limits(run, tmp_path):
    path, v, m, n, recs = run
    rec = recs[1]
    raw = InteractionDataset([rec])[0]
    interact(LeanPredictor(m, v, n), rec.streams["human"], raw.streams["human"], action=rec.action,
                   robot_recorded=rec.streams["robot"], ranges=np.ptp(rec.streams["robot"], 0) + 1e-3,
                   out_dir=tmp_path, render="png", fps=4)
    data = json.loads((tmp_path / "interact.json").read_text())
    assert data["steps"] == len(rec.streams["robot"]) - 1 and data["commands_within_limits"]
    for k in ("p50", "p99", "max"):
        assert data["latency_ms"][k] > 0
    assert data["latency_ms"]["p50"] <= data["latency_ms"]["p99"] <= data["latency_ms"]["max"]
    assert isinstance(data["safety_interventions"], int) and data["min_tool_wrist_distance_m"] > 0
    assert data["nrmsd_mean"] is not None and len(list((tmp_path / "frames").glob("*.png"))) > 5
    lim = SafetyLimits.default()
    sent = np.load(tmp_path / "trajectory.npz")["sent"]
    assert np.all(sent >= lim.lower) and np.all(sent <= lim.upper)
    assert np.all(np.abs(np.diff(sent, axis=0)) * 40 <= lim.max_speed + 1e-6)


def test_sampled_commands_and_bad_index(run):
    _, v, m, n, recs = run
    rec = recs[2]
    res = interact(LeanPredictor(m, v, n), rec.streams["human"][:40], rec.streams["human"][:40], action=rec.action,
                   n_samples=5, sample_index=4)
    assert res["samples"] == 5 and res["commands_within_limits"]
    with pytest.raises(ValueError, match="sample_index"):
        interact(LeanPredictor(m, v, n), rec.streams["human"][:5], rec.streams["human"][:5], action=rec.action,
                 n_samples=2, sample_index=2)


def test_arviz_data_dims_coords_and_calibration(run, tmp_path):
    _, v, m, n, recs = run
    trials = list(recs)[:3]
    method = ModelMethod("hme", Generator(m, v, n))
    res = run_protocols([method], trials, ProtocolSpec(every=20, samples=6), protocols=("anchors",))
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
    import arviz as az

    back = az.from_netcdf(tmp_path / "ppc_hme.nc")
    assert back.posterior_predictive["robot"].shape == pp.shape
    for f in out["figures"]:
        assert (tmp_path / f).stat().st_size > 1000
