"""A run directory is self-contained, and a damaged one is named in the error."""
from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from inference.checkpoint import RunError, load_stage, read_manifest, stage_path
from inference.run import train_run
from inference.trained import load_run
from inference.variant import load_variant
from recordings import save_hhi, save_hri
from recordings.synthetic import synth_human_human, synth_human_robot

ROOT = Path(__file__).resolve().parents[2]


def test_manifest_and_stored_trials(smoke_run):
    m = read_manifest(smoke_run)
    assert m["schema"] == "ibg.run/1"
    assert m["channel_counts"] == {"human": 9, "robot": 7} and len(m["channels"]["robot"]) == 7
    assert len(m["joint_ranges_rad"]) == 7 and all(r > 0 for r in m["joint_ranges_rad"])
    assert len(m["home_pose_rad"]) == 7 and m["representation"]["arm_scale_frames"] == 20
    run = load_run(smoke_run)
    trials = run.training_trials()
    assert len(trials) == m["trials"]["hri_train"] + m["trials"]["hri_val"] > 0
    assert len(m["training_digests"]["hri_robot"]) == len(trials)


def test_a_moved_run_without_its_training_files_evaluates(tmp_path):
    """Train from files, move the run, delete the files: evaluation needs nothing outside the run."""
    data = tmp_path / "data"
    hhi = save_hhi(synth_human_human(seed=0, scale=0.1), data / "hhi.npz")
    hri = save_hri(synth_human_robot(seed=0, scale=0.1), data / "hri.npz")
    test = save_hri(synth_human_robot(seed=9, scale=0.1), tmp_path / "test.npz")
    cfg = tmp_path / "tiny.toml"
    cfg.write_text(f'base = "{ROOT / "configs" / "smoke.toml"}"\n[train]\nsteps = 4\neval_every = 2\n'
                   "[train.stage2]\nsteps = 4\neval_every = 2\n[train.stage4]\nsteps = 4\neval_every = 2\n")
    train_run(load_variant(cfg), tmp_path / "run", hhi=str(hhi), hri=str(hri), progress=False)
    shutil.move(tmp_path / "run", tmp_path / "elsewhere")
    shutil.rmtree(data)
    from evaluation.evaluate import evaluate
    from evaluation.protocol import ProtocolSpec

    ev = evaluate([tmp_path / "elsewhere"], str(test), tmp_path / "report", spec=ProtocolSpec(every=40),
                  figures=False, progress=False)
    assert {"hme", "raw_hr", "raw_r", "gaussian", "promp"} <= set(ev.metrics["methods"])
    # and a test file equal to the (deleted) training file is still refused: the digests are in the run
    hri2 = save_hri(synth_human_robot(seed=0, scale=0.1), tmp_path / "same.npz")
    from recordings.errors import DataError
    with pytest.raises(DataError, match="also training trials"):
        evaluate([tmp_path / "elsewhere"], str(hri2), tmp_path / "r2", figures=False, progress=False,
                 fit_missing=False)


@pytest.fixture
def copy(smoke_run, tmp_path):
    d = tmp_path / "run"
    shutil.copytree(smoke_run, d)
    return d


def test_truncated_checkpoint_names_the_file(copy):
    p = stage_path(copy, 2)
    p.write_bytes(p.read_bytes()[:1000])
    with pytest.raises(RunError, match=r"stage2\.pt.*truncated or corrupted"):
        load_run(copy)


def test_incompatible_checkpoint_names_the_file(copy):
    import torch

    p = stage_path(copy, 3)
    payload = load_stage(copy, 3)
    payload["format"] = 1
    torch.save(payload, p)
    with pytest.raises(RunError, match=r"stage3\.pt.*format 1"):
        load_run(copy)
    torch.save({"state_dict": {}}, p)
    with pytest.raises(RunError, match=r"stage3\.pt.*format None"):
        load_run(copy)


def test_config_that_does_not_fit_the_checkpoints(copy):
    cfg = (copy / "config.toml").read_text().replace("hidden = 16", "hidden = 17")
    (copy / "config.toml").write_text(cfg)
    with pytest.raises(RunError, match=r"stage1\.pt.*does not fit"):
        load_run(copy)


def test_missing_manifest_and_not_a_run(copy, tmp_path):
    (copy / "run.json").unlink()
    with pytest.raises(RunError, match="run.json"):
        load_run(copy)
    with pytest.raises(RunError, match="not a run directory"):
        load_run(tmp_path / "nothing")
    (copy / "run.json").write_text("{")
    with pytest.raises(RunError, match="not valid JSON"):
        load_run(copy)


def test_cli_names_a_damaged_run(copy, capsys, tmp_path):
    from ibg.cli import main

    p = stage_path(copy, 4)
    p.write_bytes(b"garbage")
    assert main(["evaluate", str(copy), "--hri", "synthetic", "--out", str(tmp_path / "r"), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "stage4.pt" in err and "Traceback" not in err


def test_a_robot_with_other_joints_trains_and_predicts(tmp_path):
    """Channel counts come from the data, not from constants: a 6-joint robot works end to end."""
    import dataclasses

    from ibg import fit, load
    from recordings import InteractionDataset

    recs = []
    for r in synth_human_robot(seed=2, scale=0.1):
        streams = dict(r.streams, robot=r.streams["robot"][:, :6])
        channels = dict(r.channels, robot=r.channels["robot"][:6])
        recs.append(dataclasses.replace(r, streams=streams, channels=channels))
    cfg = tmp_path / "tiny.toml"
    cfg.write_text(f'base = "{ROOT / "configs" / "smoke.toml"}"\n[train]\nsteps = 3\neval_every = 3\n'
                   "[train.stage2]\nsteps = 3\neval_every = 3\n[train.stage4]\nsteps = 3\neval_every = 3\n")
    model = fit(cfg, hhi="synthetic", hri=InteractionDataset(recs, name="six joints"), out=tmp_path / "run",
                progress=False)
    assert read_manifest(tmp_path / "run")["channel_counts"] == {"human": 9, "robot": 6}
    H, R = recs[0].streams["human"], recs[0].streams["robot"]
    assert load(tmp_path / "run").predict(H, R, anchor=30, horizon=12).shape == (12, 6)
    assert model.predict(H, R, anchor=30, horizon=12, samples=3).shape == (3, 12, 6)
