"""Runs that share stages 1-3 (inference.shared_stages): which variants do, and that a run whose
stages 1-3 are copied from another fits exactly the stage 4 that a full fit of it reaches."""
from __future__ import annotations

import dataclasses

import pytest
import torch

from inference import checkpoint as ckpt
from inference.run import train_run
from inference.shared_stages import copy_stages_1_3, fit_dirs, group_by_stages, share_stages_1_3, stages_1_3_key
from inference.variant import load_variant, variant_from_dict

from ..conftest import ROOT


def _paper():
    return load_variant(ROOT / "configs" / "paper.toml")


def _with(v, section, **changes):
    return dataclasses.replace(v, **{section: dataclasses.replace(getattr(v, section), **changes)})


def test_raw_hr_and_raw_r_share_the_papers_stages_and_hri_only_does_not():
    paper = _paper()
    raw_hr, raw_r = (load_variant(ROOT / "configs" / f) for f in ("raw_hr.toml", "raw_r.toml"))
    hri_only = load_variant(ROOT / "configs" / "hri_only.toml")
    assert share_stages_1_3(paper, raw_hr) and share_stages_1_3(paper, raw_r)
    assert not share_stages_1_3(paper, hri_only)                 # stages 1-2 on other data
    assert group_by_stages([paper, hri_only, raw_hr, raw_r]) == [[0, 2, 3], [1]]


@pytest.mark.parametrize("section, change, shared", [
    ("model", {"stage4_objective": "teacher_forced"}, True),
    ("model", {"rollout_feedback_noise": 0.0, "stage4_clock_s": 0.0, "anchor_frames": 0.0}, True),
    ("loop", {"prime_frames": 5}, True),
    ("model", {"z_dim": 4}, False),                 # every stage's latent
    ("model", {"human_window_origin": "absolute"}, False),   # stages 1-2's windows
    ("data", {"hri_augment_copies": 0}, False),     # stage 3 sees the augmented copies too
    ("data", {"val_fraction": 0.0}, False),
    ("train", {"lr": 2e-3}, False),                 # [train] is every stage's default
])
def test_only_what_stages_1_3_never_read_may_differ(section, change, shared):
    paper = _paper()
    assert share_stages_1_3(paper, _with(paper, section, **change)) is shared


def test_the_seed_the_members_and_the_stage_tables_count():
    paper = _paper()
    assert not share_stages_1_3(paper, dataclasses.replace(paper, seed=1))
    assert not share_stages_1_3(paper, dataclasses.replace(paper, members=3))
    raw = paper.to_dict()
    raw["train"] = {**raw["train"], "stage4": {**raw["train"].get("stage4", {}), "steps": 10}}
    assert share_stages_1_3(paper, variant_from_dict(raw))       # [train.stage4]: stage 4's alone
    raw = paper.to_dict()
    raw["train"] = {**raw["train"], "stage2": {**raw["train"].get("stage2", {}), "steps": 10}}
    assert not share_stages_1_3(paper, variant_from_dict(raw))
    assert stages_1_3_key(dataclasses.replace(paper, name="other")) == stages_1_3_key(paper)


def test_stage_4_fitted_on_copied_stages_is_the_full_fits(tmp_path):
    """Raw R of configs/smoke.toml, two members: fitted whole, and fitted on the stages 1-3 of a
    run of the paper's method (same seed) with stage 4 alone -- bit-identical parameters."""
    base = dataclasses.replace(load_variant(ROOT / "configs" / "smoke.toml"), members=2)
    raw_r = dataclasses.replace(_with(base, "model", stage4_input="none"), name="raw_r")
    train_run(base, tmp_path / "paper", hhi="synthetic", hri="synthetic", progress=False)
    train_run(raw_r, tmp_path / "whole", hhi="synthetic", hri="synthetic", progress=False)
    written = copy_stages_1_3(tmp_path / "paper", tmp_path / "shared", members=2)
    assert len(written) == 6 and not list((tmp_path / "shared").rglob(".*.part"))
    train_run(raw_r, tmp_path / "shared", hhi="synthetic", hri="synthetic", resume=True, progress=False)
    for d in fit_dirs(tmp_path / "shared", 2):    # copied, not refitted: the payload names the source's variant
        assert 'stage4_input = "dynamics"' in ckpt.load_stage(d, 1)["variant"]
        assert 'stage4_input = "none"' in ckpt.load_stage(d, 4)["variant"]
    for whole, shared in zip(fit_dirs(tmp_path / "whole", 2), fit_dirs(tmp_path / "shared", 2)):
        for s in (1, 2, 3, 4):
            a, b = ckpt.load_stage(whole, s)["state_dict"], ckpt.load_stage(shared, s)["state_dict"]
            assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a), (shared, s)
    # stage 4 was fitted, not copied: its input differs from the paper's
    p4 = ckpt.load_stage(tmp_path / "paper", 4)["state_dict"]
    s4 = ckpt.load_stage(tmp_path / "shared", 4)["state_dict"]
    assert any(p4[k].shape != s4[k].shape or not torch.equal(p4[k], s4[k]) for k in p4)


def test_a_run_without_its_stages_is_refused_by_name(tmp_path):
    (tmp_path / "src").mkdir()
    with pytest.raises(FileNotFoundError, match=r"stage1\.pt"):
        copy_stages_1_3(tmp_path / "src", tmp_path / "dst", members=1)
    assert not (tmp_path / "dst").exists()
