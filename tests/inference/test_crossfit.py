"""A run fitted on all its trials is calibrated on a fold: stage 4 refitted without some trials,
its errors on them (inference.crossfit, evaluation.calibrate)."""
from __future__ import annotations

import dataclasses
import json
import shutil

import pytest
import torch

from evaluation.calibrate import calibrate_run
from inference import checkpoint as ckpt
from inference.crossfit import calibration_fold, fold_dir, needs_fold
from inference.run import load_run_trials, train_run
from inference.trained import load_run
from inference.variant import load_variant

from ..conftest import ROOT


@pytest.fixture(scope="module")
def all_trials_run(tmp_path_factory):
    """configs/smoke.toml on a little more synthetic data (9 HRI trials), fitted on all of them."""
    v = load_variant(ROOT / "configs" / "smoke.toml")
    v = dataclasses.replace(v, data=dataclasses.replace(v.data, val_fraction=0.0, synthetic_scale=0.25))
    run = tmp_path_factory.mktemp("allfit") / "run"
    train_run(v, run, hhi="synthetic", hri="synthetic", progress=False)
    return run


def _digests(ds):
    return {ckpt.trial_digest(r, "robot") for r in ds}


def test_the_fold_holds_out_a_stratified_part_and_refits_stage_4_only(tmp_path, all_trials_run):
    run = tmp_path / "run"
    shutil.copytree(all_trials_run, run)
    assert needs_fold(run) and not len(load_run_trials(run, "val"))
    fold = calibration_fold(run)
    assert fold == fold_dir(run) and not needs_fold(fold)
    everything = load_run_trials(run, "train")
    kept, held = load_run_trials(fold, "train"), load_run_trials(fold, "val")
    assert _digests(kept) | _digests(held) == _digests(everything)
    assert not _digests(kept) & _digests(held) and len(held) >= 1
    # stratified: at most one trial of a gesture per ~5 held out, and every gesture still trained on
    assert {r.action for r in kept} == {r.action for r in everything}
    for s in (1, 2, 3):          # frozen, bit-identical
        assert (fold / f"stage{s}.pt").read_bytes() == (run / f"stage{s}.pt").read_bytes()
    a, b = ckpt.load_stage(run, 4)["state_dict"], ckpt.load_stage(fold, 4)["state_dict"]
    assert any(not torch.equal(a[k], b[k]) for k in a)    # stage 4 refitted on fewer trials
    info = json.loads((fold / "fold.json").read_text())
    recs = list(everything)
    assert {ckpt.trial_digest(recs[i], "robot") for i in info["held_out"]} == _digests(held)
    assert load_run(fold).variant.members == 1
    # a complete fold of the same variant is reused, not refitted
    stamp = (fold / "stage4.pt").stat().st_mtime_ns
    assert calibration_fold(run) == fold and (fold / "stage4.pt").stat().st_mtime_ns == stamp


def test_calibrate_cross_fits_a_run_without_validation_trials(tmp_path, all_trials_run):
    run = tmp_path / "run"
    shutil.copytree(all_trials_run, run)
    cal = calibrate_run(run, samples=6, every=20, progress=False)
    stored = json.loads((run / "calibration.json").read_text())
    assert stored["fitted_on"].startswith("cross-fitted")
    held = {str(r.trial) for r in load_run_trials(fold_dir(run), "val")}
    assert set(stored["trials"]) == held and len(held) >= 1    # the fold's held-out trials
    assert load_run(run).calibration is not None and cal is not None


def test_a_run_with_validation_trials_is_calibrated_on_them(tmp_path, all_trials_run):
    run = tmp_path / "run"
    shutil.copytree(all_trials_run, run)
    # the same run as if it had held two trials out for validation: no fold is made
    trials = load_run_trials(run, "train")
    from inference.run import stored_keys
    from recordings import InteractionDataset
    from recordings.importers._common import save_back_to_back

    recs = list(trials)
    save_back_to_back(InteractionDataset(recs[2:], name="t"), run / "hri_train.npz", stored_keys(run), "run")
    save_back_to_back(InteractionDataset(recs[:2], name="v"), run / "hri_val.npz", stored_keys(run), "run")
    m = ckpt.read_manifest(run)
    m["trials"] = {**m["trials"], "hri_train": len(recs) - 2, "hri_val": 2}
    m.pop("schema")
    ckpt.write_manifest(run, m)
    assert not needs_fold(run)
    calibrate_run(run, samples=6, every=20, progress=False)
    stored = json.loads((run / "calibration.json").read_text())
    assert stored["fitted_on"].startswith("validation trials") and not fold_dir(run).exists()
    assert sorted(stored["trials"]) == sorted(str(r.trial) for r in recs[:2])


def test_k_folds_hold_every_trial_out_once_and_calibrate_on_all(tmp_path, all_trials_run):
    from inference.crossfit import calibration_folds, fold_parts

    parts = fold_parts(["a"] * 4 + ["b"] * 3 + ["c"] * 1, 3, seed=0)
    assert sorted(i for p in parts for i in p) == list(range(7))       # c's single trial is never held out
    assert all(len({i // 4 if i < 4 else 1 for i in p}) <= 2 for p in parts) and max(map(len, parts)) <= 3
    with pytest.raises(ValueError, match="folds"):
        fold_parts(["a", "a"], 1, seed=0)
    run = tmp_path / "run"
    shutil.copytree(all_trials_run, run)
    cal = calibrate_run(run, samples=6, every=20, progress=False, folds=2)
    dirs = calibration_folds(run, folds=2)
    held = [load_run_trials(d, "val") for d in dirs]
    everything = load_run_trials(run, "train")
    gestures = [r.action for r in everything]
    singles = {a for a in gestures if gestures.count(a) == 1}
    assert set().union(*map(_digests, held)) == _digests([r for r in everything if r.action not in singles])
    assert not _digests(held[0]) & _digests(held[1])
    stored = json.loads((run / "calibration.json").read_text())
    assert stored["fitted_on"].startswith("cross-fitted") and len(stored["folds"]) == 2
    assert len(stored["trials"]) == sum(map(len, held)) and cal is not None


def test_a_bad_fold_count_is_refused_by_name_and_nothing_is_written(tmp_path, all_trials_run, capsys):
    from ibg.cli import main

    run = tmp_path / "run"
    shutil.copytree(all_trials_run, run)
    assert main(["calibrate", str(run), "--folds", "0", "--quiet"]) == 2
    assert "folds" in capsys.readouterr().err
    assert not (run / "calibration.json").exists() and not fold_dir(run).exists()
    # more folds than a gesture's trials leave some fold with nothing to hold out: said, with the fold named
    from inference.crossfit import calibration_fold_k

    with pytest.raises(ckpt.RunError, match="holds no trial out"):
        calibration_fold_k(run, 11, 12)
    assert not (run / "calibration_folds" / "12" / "11").exists()
