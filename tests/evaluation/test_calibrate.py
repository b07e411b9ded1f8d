"""``ibg calibrate``: fitted on the run's validation trials, applied by the run's predictor,
reported beside the model's own predictive."""
from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from evaluation.ppc import calibration
from evaluation.protocol import ProtocolSpec, run_protocols
from ibg.cli import main
from inference.run import load_run_trials
from inference.trained import load_run


def test_calibrate_writes_applies_and_reports_raw(tmp_path, smoke_run, capsys):
    run = tmp_path / "run"
    shutil.copytree(smoke_run, run)
    assert load_run(run).calibration is None
    # the smoke run is too small to hold validation trials: the error says what to do
    assert not len(load_run_trials(run, "val"))
    assert main(["calibrate", str(run), "--quiet"]) == 2
    assert "--hri" in capsys.readouterr().err
    # the residual model's options with the scale method: refused by name, nothing written
    for opt in ("--heteroscedastic", "--step-quantiles"):
        assert main(["calibrate", str(run), "--hri", "synthetic", "--method", "scale", opt, "--quiet"]) == 2
        assert opt in capsys.readouterr().err and not (run / "calibration.json").exists()
    # trials the run never saw, named explicitly (synthetic: another seed than training)
    assert main(["calibrate", str(run), "--hri", "synthetic", "--samples", "6", "--every", "20",
                 "--method", "scale", "--quiet"]) == 0
    stored = json.loads((run / "calibration.json").read_text())
    assert stored["schema"] == "ibg.calibration/1" and stored["trials"] and len(stored["scale"]) == 40
    tr = load_run(run)
    assert tr.calibration is not None
    p = tr.predictor()
    rec = next(iter(load_run_trials(run, "train")))
    p.reset(seed=3)
    for t in range(15):
        p.observe(rec.streams["human"][t], rec.streams["robot"][t])
    out = p.predict(40, samples=5)
    raw, cal = out["robot_samples_raw"], out["robot_samples"]
    assert np.allclose(raw.mean(0), cal.mean(0))
    expect = raw.mean(0) + tr.calibration.scale * (raw - raw.mean(0))
    assert np.allclose(cal, expect)
    res = run_protocols([p], [rec], ProtocolSpec(every=20, samples=5), protocols=("anchors",))
    c = res["anchors"][p.name]
    assert c.calibrated
    e = calibration(res["anchors"])[p.name]
    assert e["calibrated"] and set(e["raw"]) >= {"coverage_90", "crps_mean", "energy_score_mean", "roughness_ratio"}
    own = tr.predictor(calibration=None)
    own.reset(seed=3)
    for t in range(15):
        own.observe(rec.streams["human"][t], rec.streams["robot"][t])
    assert np.allclose(own.predict(40, samples=5)["robot_samples"], raw)


def test_a_broken_calibration_file_is_named_and_can_be_refitted(tmp_path, smoke_run, capsys):
    run = tmp_path / "run"
    shutil.copytree(smoke_run, run)
    (run / "calibration.json").write_text('{"schema": "ibg.calibration/1", "method": "old"}')
    from inference.checkpoint import RunError
    with pytest.raises(RunError, match=r"calibration\.json.*'method'"):
        load_run(run).predictor()
    assert main(["calibrate", str(run), "--hri", "synthetic", "--samples", "4", "--every", "40", "--quiet"]) == 0
    assert load_run(run).calibration.method == "residual"      # the default


def test_the_closed_loop_gets_its_own_calibration(tmp_path, smoke_run):
    """``ibg calibrate --loop`` fits on closed-loop probes (RUN/calibration_loop.json); the
    closed loop then applies it (and reports the model's own under ``raw``), open loop keeps its own."""
    from inference.calibration import LOOP_FILE
    from recordings import InteractionDataset, save_hri
    from recordings.synthetic import synth_human_robot
    from simulation.closed_loop import closed_loop

    run = tmp_path / "run"
    shutil.copytree(smoke_run, run)
    assert main(["calibrate", str(run), "--hri", "synthetic", "--samples", "4", "--every", "20", "--loop",
                 "--quiet"]) == 0
    stored = json.loads((run / LOOP_FILE).read_text())
    assert stored["setting"] == "closed_loop" and stored["method"] == "residual"
    assert "spread_power" not in stored        # the loop's calibration is homoscedastic by default (HETEROSCEDASTIC_LOOP)
    assert "step_quantiles" not in stored
    assert not (run / "calibration.json").exists()
    tr = load_run(run)
    assert tr.loop_calibration is not None and tr.calibration is None
    test = save_hri(InteractionDataset(list(synth_human_robot(seed=31, scale=0.1))[:1]), tmp_path / "test.npz")
    res = closed_loop([run], str(test), tmp_path / "cl", methods=("hme",), fit_missing=False, progress=False,
                      videos=False, figures=False, predictive_samples=4, predictive_every=20)
    e = res["predictive"]["hme"]["recorded"]
    assert e["calibrated"] and e["raw"]["samples"] == 4
    assert res["options"]["calibration"] == {"hme": "closed_loop"}
