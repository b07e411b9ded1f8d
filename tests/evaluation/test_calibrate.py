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
    from evaluation.calibrate import is_calibrated, settings_of
    from inference.checkpoint import RunError
    with pytest.raises(RunError, match=r"calibration\.json.*'method'"):
        load_run(run).predictor()
    assert not is_calibrated(run)       # so reproduce and sweeps refit it instead of skipping it
    (run / "calibration.json").write_text('{"schema": ')
    with pytest.raises(RunError, match=r"calibration\.json.*not valid JSON"):
        settings_of(run)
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


def _perturb_stage4(run):
    """Refit stand-in: one weight of ``RUN/stage4.pt`` moved (the file stays a valid checkpoint)."""
    import torch

    path = run / "stage4.pt"
    payload = torch.load(path, weights_only=True, map_location="cpu")

    def bump(x) -> bool:
        if isinstance(x, dict):
            return any(bump(v) for v in x.values())
        if isinstance(x, torch.Tensor) and x.is_floating_point() and x.numel():
            x.view(-1)[0] += 0.01
            return True
        return False

    assert bump(payload)
    torch.save(payload, path)


def test_a_calibration_names_its_stage_4_and_is_refused_once_stage_4_changes(tmp_path, smoke_run):
    import hashlib

    from evaluation.calibrate import ensure_calibrated, is_calibrated, settings_of
    from inference.calibration import DIGEST_FIELD, is_current
    from inference.checkpoint import RunError

    run = tmp_path / "run"
    shutil.copytree(smoke_run, run)
    assert settings_of(run) is None and not is_calibrated(run)
    assert main(["calibrate", str(run), "--hri", "synthetic", "--samples", "4", "--every", "40", "--method", "scale",
                 "--smooth", "3", "--quiet"]) == 0
    stored = json.loads((run / "calibration.json").read_text())
    assert stored[DIGEST_FIELD] == hashlib.sha256((run / "stage4.pt").read_bytes()).hexdigest()
    assert is_current(run) and is_calibrated(run)
    assert DIGEST_FIELD not in load_run(run).calibration.info       # a file field, not part of the model
    # the options read back are the ones given
    assert settings_of(run) == {"method": "scale", "samples": 4, "every": 40, "seed": 0, "hri": "synthetic",
                                "pool_members": False, "folds": 1, "ensemble": False, "smooth": 3}
    # another run calibrated as this one is: the same options, its own stage 4 named
    other = tmp_path / "other"
    shutil.copytree(smoke_run, other)
    assert ensure_calibrated(other, like=run, progress=False) is True
    assert settings_of(other) == settings_of(run)
    assert ensure_calibrated(other, like=run, progress=False) is False      # current: nothing refitted
    # stage 4 refitted after the calibration: the old error model describes another model and is refused
    _perturb_stage4(run)
    assert not is_current(run) and not is_calibrated(run)
    with pytest.raises(RunError, match=DIGEST_FIELD):
        load_run(run).predictor()
    assert ensure_calibrated(run, like=other, progress=False) is True
    assert is_current(run) and load_run(run).calibration is not None
    # a file written before the field existed is taken as it is
    stored = json.loads((run / "calibration.json").read_text())
    del stored[DIGEST_FIELD]
    (run / "calibration.json").write_text(json.dumps(stored))
    _perturb_stage4(run)
    assert is_current(run) and load_run(run).calibration is not None
    third = tmp_path / "third"
    shutil.copytree(smoke_run, third)
    with pytest.raises(ValueError, match="holds no calibration"):      # nothing to copy the options of
        ensure_calibrated(third, like=smoke_run, progress=False)


def test_runs_fitted_for_the_comparison_are_calibrated_as_the_main_run(tmp_path, smoke_run):
    """evaluate's Raw R (fitted from the main run) holds the main run's kind of calibration; the closed
    loop, which reads the loop's calibration, asks for none."""
    from evaluation.calibrate import settings_of
    from evaluation.evaluate import fit_comparison_runs

    run = tmp_path / "run"
    shutil.copytree(smoke_run, run)
    assert main(["calibrate", str(run), "--hri", "synthetic", "--samples", "4", "--every", "40", "--method", "scale",
                 "--quiet"]) == 0
    got = fit_comparison_runs(load_run(run), {}, tmp_path / "a", progress=False, roles=("raw_r",))
    assert settings_of(got["raw_r"]) == settings_of(run)
    got = fit_comparison_runs(load_run(run), {}, tmp_path / "b", progress=False, roles=("raw_r",), calibrate=False)
    assert settings_of(got["raw_r"]) is None
