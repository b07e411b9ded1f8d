"""Staged SVI on synthetic data: losses fall, frozen stages stay bit-identical, resume, divergence."""
import json
import math
import tomllib
from pathlib import Path

import pytest
import torch

from inference import TrainingDiverged, load_variant
from inference.checkpoint import load_stage
from inference.run import train_run

CONFIGS = Path(__file__).resolve().parents[2] / "configs"


def smoke(**train):
    v = load_variant(CONFIGS / "smoke.toml")
    if train:
        import dataclasses
        v = dataclasses.replace(v, train=dataclasses.replace(v.train, **train),
                                stages={k: dataclasses.replace(s, **train) for k, s in v.stages.items()})
    return v


SNAPSHOTS: dict = {}


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("run")
    v = smoke(steps=60, eval_every=20)
    import inference.staged as staged
    original = staged.fit_stage

    def spy(stage, module, *a, **k):  # snapshot every earlier (frozen) stage before this one trains
        models = spy.models
        SNAPSHOTS[stage] = {s: {n: p.detach().clone() for n, p in models.module(s).named_parameters()}
                            for s in range(1, stage)}
        return original(stage, module, *a, **k)

    original_build = staged.build_models

    def build(*a, **k):
        spy.models = original_build(*a, **k)
        return spy.models

    staged.fit_stage, staged.build_models = spy, build
    try:
        results = train_run(v, out, progress=False)
    finally:
        staged.fit_stage, staged.build_models = original, original_build
    return out, results


@pytest.fixture(scope="module")
def snapshots(run_dir):
    return {k: v for k, v in SNAPSHOTS.items() if v}


def _losses(run, stage, phase=None):
    """Stage ``stage``'s logged losses: its fit on the pairs / the robot (``phase`` None), or its
    fine-tuning on the HRI humans (``"finetune_hri"``)."""
    rows = [json.loads(l) for l in (run / "log.jsonl").read_text().splitlines()]
    return [r["loss"] for r in rows if r["stage"] == stage and r.get("phase") == phase]


@pytest.mark.parametrize("stage", [1, 2, 3, 4])
def test_each_stage_loss_falls(run_dir, stage):
    """Every stage's loss falls over its 60 steps; stages 1-2 are then fine-tuned on the HRI
    humans for smoke.toml's 10 steps each (paper.toml's schedule), stages 3-4 are not."""
    run, results = run_dir
    losses = _losses(run, stage)
    assert len(losses) == 60
    first, last = sum(losses[:5]) / 5, sum(losses[-5:]) / 5
    assert last < first, (stage, first, last)
    tuned = _losses(run, stage, "finetune_hri")
    assert len(tuned) == (10 if stage in (1, 2) else 0)
    assert all(math.isfinite(x) for x in tuned)


def test_run_directory_contents(run_dir):
    run, results = run_dir
    cfg = tomllib.loads((run / "config.toml").read_text())
    assert cfg["name"] == "smoke" and cfg["data"]["hhi"] == "synthetic"
    for stage in (1, 2, 3, 4):
        payload = load_stage(run, stage)  # weights_only=True
        assert payload["stage"] == stage and "torch" in payload["versions"]
        assert payload["normalisers"]["human"]["channels"]["human"][0] == "right_shoulder_x"
        assert payload["channels"]["robot"][0] == "yumi_r_joint_1"


def test_frozen_stages_are_bit_identical(run_dir, snapshots):
    """Each earlier stage, snapshotted in memory before a later stage trained, is unchanged after it."""
    run, _ = run_dir
    from inference.staged import load_models
    _, models, _ = load_models(run)
    assert set(snapshots) == {2, 3, 4}
    for later, before in snapshots.items():
        for stage, params in before.items():
            after = dict(models.module(stage).named_parameters())
            for name, value in params.items():
                assert torch.equal(value, after[name]), (later, stage, name)
    # and the snapshot is of trained parameters, not of a fresh initialisation
    from inference.staged import build_models
    fresh = build_models(load_variant(CONFIGS / "smoke.toml"), 9, 7)
    assert not torch.equal(dict(fresh.human.named_parameters())["decoder.0.weight"],
                           snapshots[2][1]["decoder.0.weight"])


def test_resume_equals_uninterrupted(tmp_path, run_dir):
    full_run, _ = run_dir
    v = smoke(steps=60, eval_every=20)
    part = tmp_path / "part"
    train_run(v, part, stages=[1, 2], progress=False)
    assert not (part / "stage3.pt").exists()
    train_run(v, part, resume=True, progress=False)
    for stage in (1, 2, 3, 4):
        a, b = load_stage(full_run, stage)["state_dict"], load_stage(part, stage)["state_dict"]
        for name in a:
            assert torch.equal(a[name], b[name]), (stage, name)


def test_resume_refuses_a_different_variant(tmp_path):
    v = smoke(steps=3, eval_every=3)
    train_run(v, tmp_path, stages=[1], progress=False)
    import dataclasses
    other = dataclasses.replace(v, seed=1)
    with pytest.raises(ValueError, match="--resume with a different variant"):
        train_run(other, tmp_path, resume=True, progress=False)


def test_later_stage_needs_earlier_checkpoint(tmp_path):
    with pytest.raises(FileNotFoundError, match=r"stage 1 .*needed by a later stage"):
        train_run(smoke(steps=2), tmp_path, stages=[2], progress=False)


def test_exploding_loss_stops_and_keeps_last_good(tmp_path):
    v = smoke(steps=3, eval_every=3, max_loss=1e-3)
    with pytest.raises(TrainingDiverged, match=r"stage 1: loss .* at step 1 .*above max_loss"):
        train_run(v, tmp_path, progress=False)
    assert not (tmp_path / "stage1.pt").exists()


def test_cli_train_and_errors(tmp_path, capsys):
    from ibg.cli import main
    cfg = tmp_path / "tiny.toml"
    cfg.write_text(f'base = "{CONFIGS / "smoke.toml"}"\n[train]\nsteps = 3\neval_every = 3\n'
                   "[train.stage2]\nsteps = 3\neval_every = 3\n")
    assert main(["train", "--config", str(cfg), "--out", str(tmp_path / "r"), "--stages", "1,2", "--quiet"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert set(out["stages"]) == {"1", "2"} and (tmp_path / "r" / "stage2.pt").exists()
    bad = tmp_path / "bad.toml"
    bad.write_text('[model]\ncell = "rnn"\n')
    assert main(["train", "--config", str(bad), "--out", str(tmp_path / "b")]) == 2
    assert "field 'model.cell'" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["train", "--config", str(cfg), "--out", str(tmp_path / "c"), "--stages", "5"])


@pytest.mark.parametrize("objective,home", [("free_running", 0.0), ("both", 0.5)])
def test_stage4_objectives_train(tmp_path, run_dir, objective, home):
    """Stage 4 on its own rollouts (free running), alone or beside the paper's KL, from recorded
    and home starts: the loss falls, and stages 1-3 are the run's, untouched."""
    import dataclasses
    import shutil

    from inference.run import derive_stage4_variant

    run, _ = run_dir
    out = derive_stage4_variant(run, "dynamics", tmp_path / objective, progress=False,
                                changes={"stage4_objective": objective, "rollout_home_fraction": home,
                                         "window_origin": "previous_frame"})
    losses = _losses(out, 4)
    assert len(losses) == 60 and sum(losses[-5:]) < sum(losses[:5])
    for stage in (1, 2, 3):
        a, b = load_stage(run, stage)["state_dict"], load_stage(out, stage)["state_dict"]
        assert all(torch.equal(a[k], b[k]) for k in a)


def test_stage4_tool_term_trains_and_counts(tmp_path, run_dir):
    """``model.stage4_tool_scale_m``: the free-running rollouts are also scored by their tool points
    (the YuMi's forward kinematics); the loss falls and is not the loss without the term. A robot
    stream that is not the YuMi's right arm is refused, naming the field."""
    from types import SimpleNamespace

    from inference.run import derive_stage4_variant
    from inference.staged import _tool_map
    from inference.variant import VariantError

    run, _ = run_dir
    changes = {"stage4_objective": "both", "rollout_home_fraction": 0.5}
    plain = derive_stage4_variant(run, "dynamics", tmp_path / "plain", progress=False, changes=changes)
    tool = derive_stage4_variant(run, "dynamics", tmp_path / "tool", progress=False,
                                 changes={**changes, "stage4_tool_scale_m": 0.02})
    a, b = _losses(plain, 4), _losses(tool, 4)
    assert sum(b[-5:]) < sum(b[:5])
    assert b[0] > a[0] + 1.0          # the same first step (same seed and data) plus the tool factor's cost
    norm = SimpleNamespace(channels={"robot": ("a", "b")}, mean={"robot": None}, std={"robot": None})
    with pytest.raises(VariantError, match="stage4_tool_scale_m"):
        _tool_map(SimpleNamespace(robot_norm=norm))


def test_stage4_free_running_weight_scales_the_rollouts_term(tmp_path, run_dir):
    """``model.stage4_free_running_weight``: the free-running likelihood tempered against the
    teacher-forced KL. The same first step (seed and data) costs more with weight 2 than with 1 by
    the free-running term once more; another objective than "both" is refused, naming the field."""
    from inference.run import derive_stage4_variant
    from inference.variant import VariantError

    run, _ = run_dir
    changes = {"stage4_objective": "both", "rollout_home_fraction": 0.0}
    one = derive_stage4_variant(run, "dynamics", tmp_path / "w1", progress=False, changes=changes)
    two = derive_stage4_variant(run, "dynamics", tmp_path / "w2", progress=False,
                                changes={**changes, "stage4_free_running_weight": 2.0})
    fr = derive_stage4_variant(run, "dynamics", tmp_path / "fr", progress=False,
                               changes={**changes, "stage4_objective": "free_running"})
    a, b, c = _losses(one, 4), _losses(two, 4), _losses(fr, 4)
    assert sum(b[-5:]) < sum(b[:5])
    # the first step (the same seed, data and draws): the rollouts' term once more, its value the free-running fit's
    assert b[0] - a[0] == pytest.approx(c[0], rel=1e-3)
    with pytest.raises(VariantError, match="stage4_free_running_weight"):
        derive_stage4_variant(run, "dynamics", tmp_path / "bad", progress=False,
                              changes={"stage4_objective": "free_running", "stage4_free_running_weight": 2.0})
    assert not (tmp_path / "bad").exists()          # refused before anything is copied or fitted
    from inference.variant import variant_from_dict
    with pytest.raises(VariantError, match=r"field 'model\.stage4_free_running_weight'.*\"both\""):
        variant_from_dict({"model": {"stage4_free_running_weight": 0.5}})     # teacher_forced by default


def test_stage4_val_objective_free_running_scores_the_rollouts_alone(tmp_path, run_dir):
    """``[train.stage4] val_objective = "free_running"``: with the ``both`` objective, the validation
    loss that early stopping reads is the free-running term alone -- on the same parameters, exactly
    the validation loss of the ``free_running`` objective (same rollouts from both starts) and below
    the whole objective's by the teacher-forced KL -- while training is unchanged: the steps before
    the first validation cost the same."""
    import dataclasses

    import pyro
    from pyro.infer import TraceMeanField_ELBO

    from inference import checkpoint as ckpt
    from inference.run import load_run_data
    from inference.shared_stages import copy_stages_1_3
    from inference.staged import build_models, data_channels, stage_problem

    run, _ = run_dir
    base = smoke(steps=40, eval_every=20)    # the synthetic data at 0.2: four validation trials
    base = dataclasses.replace(base, data=dataclasses.replace(base.data, synthetic_scale=0.2))
    both = dataclasses.replace(base, model=dataclasses.replace(base.model, stage4_objective="both",
                                                               rollout_home_fraction=0.5))
    fr_val = dataclasses.replace(both, stages={**both.stages, 4: dataclasses.replace(both.stage_train(4),
                                                                                     val_objective="free_running")})
    fr_obj = dataclasses.replace(both, model=dataclasses.replace(both.model, stage4_objective="free_running"))
    data, _ = load_run_data(both)
    models = build_models(both, *data_channels(data))
    for stage in (1, 2, 3, 4):
        ckpt.load_into(run, stage, models.module(stage))

    def val_loss(v):
        problem = stage_problem(4, v, data, models)
        args, kwargs = problem.val_args()
        pyro.set_rng_seed(0)
        with torch.no_grad():
            return TraceMeanField_ELBO().loss(problem.model, problem.guide, *args, **kwargs) / problem.val_units

    whole, rollouts, fr = val_loss(both), val_loss(fr_val), val_loss(fr_obj)
    assert rollouts == pytest.approx(fr, rel=1e-6)
    assert whole > rollouts + 1e-3            # the teacher-forced KL (>= 0) is left out
    # fitted: the same training steps up to the first validation, then other validation numbers
    logs = {}
    for name, v in (("whole", both), ("rollouts", fr_val)):
        copy_stages_1_3(run, tmp_path / name, members=1)
        train_run(v, tmp_path / name, resume=True, progress=False)
        rows = [json.loads(l) for l in (tmp_path / name / "log.jsonl").read_text().splitlines()]
        logs[name] = [r for r in rows if r["stage"] == 4]
    assert [r["loss"] for r in logs["whole"][:20]] == [r["loss"] for r in logs["rollouts"][:20]]
    va, vb = logs["whole"][19]["val_loss"], logs["rollouts"][19]["val_loss"]
    assert math.isfinite(vb) and vb < va


@pytest.mark.parametrize("source,role", [("both", "hhi_hri"), ("hhi_then_hri", "hme")])
def test_dynamics_fitted_on_both_sources(tmp_path, source, role):
    """dynamics_data = "both": stages 1-2 see the pairs and the HRI humans; "hhi_then_hri":
    stage 1 (embedding_finetune_steps) and stage 2 (dynamics_finetune_steps) are fine-tuned on
    the HRI humans after the pairs. The run trains, loads and predicts the human."""
    import dataclasses

    import numpy as np

    from inference.data import load_source, prepare
    from inference.run import train_run
    from inference.trained import load_run
    from inference.variant import load_variant

    from pathlib import Path

    v = load_variant(Path(__file__).resolve().parents[2] / "configs" / "smoke.toml")
    v = dataclasses.replace(v, data=dataclasses.replace(v.data, dynamics_data=source, hri_dynamics_weight=0.5,
                                                                 dynamics_finetune_steps=7,
                                                                 embedding_finetune_steps=5))
    data = prepare(v, load_source("synthetic", "hhi", seed=0, scale=0.1), load_source("synthetic", "hri", seed=0, scale=0.1))
    assert data.dynamics_hri_train is not None and len(data.dynamics_hri_train) == len(data.hri_train)
    train_run(v, tmp_path / "run", hhi="synthetic", hri="synthetic", progress=False)
    run = load_run(tmp_path / "run")
    assert run.variant.data.dynamics_data == source and run.role == role
    import json
    lines = [json.loads(l) for l in (tmp_path / "run" / "log.jsonl").read_text().splitlines()]
    stage1, stage2 = ([e for e in lines if e.get("stage") == k and "loss" in e] for k in (1, 2))
    ft = source == "hhi_then_hri"
    assert len(stage1) == v.stage_train(1).steps + (5 if ft else 0)     # "both" does not fine-tune
    assert len(stage2) == v.stage_train(2).steps + (7 if ft else 0)
    assert [sum(e.get("phase") == "finetune_hri" for e in s) for s in (stage1, stage2)] == ([5, 7] if ft else [0, 0])
    p = run.predictor()
    rec = next(iter(run.training_trials()))
    p.observe_many(rec.streams["human"][:20], rec.streams["robot"][:20])
    out = p.predict(10)
    assert out["human"].shape == (10, 9) and np.all(np.isfinite(out["robot"]))


def test_device_auto_fits_where_torch_can_and_checkpoints_from_the_cpu(tmp_path, run_dir):
    """``train.device``: "auto" is CUDA where torch sees a GPU, else the CPU (this machine:
    the same parameters as "cpu"); "cuda" without one is a clear error; checkpoints are CPU tensors."""
    from inference.staged import resolve_device, to_device
    from inference.variant import VariantError

    expected = "cuda" if torch.cuda.is_available() else "cpu"
    assert resolve_device("auto").type == expected
    if not torch.cuda.is_available():
        with pytest.raises(VariantError, match="train.device"):
            resolve_device("cuda")
    nested = to_device({"a": torch.zeros(2), "b": (torch.ones(1), 3)}, torch.device("cpu"))
    assert nested["b"][1] == 3 and nested["a"].device.type == "cpu"
    full_run, _ = run_dir                       # fitted with the default, "auto"
    v = smoke(steps=60, eval_every=20, device="cpu")
    train_run(v, tmp_path / "cpu", progress=False)
    for stage in (1, 2, 3, 4):
        a, b = load_stage(full_run, stage)["state_dict"], load_stage(tmp_path / "cpu", stage)["state_dict"]
        assert all(t.device.type == "cpu" for t in a.values())
        if expected == "cpu":
            for name in a:
                assert torch.equal(a[name], b[name]), (stage, name)


def test_lr_final_decays_the_learning_rate_to_its_fraction_at_the_last_step():
    import dataclasses

    import pyro
    import pyro.distributions as dist
    from pyro.infer import SVI, Trace_ELBO

    from inference.svi import make_optimizer
    from inference.variant import TrainSpec

    spec = dataclasses.replace(TrainSpec(), lr=0.01, steps=20, lr_final=0.1)
    pyro.clear_param_store()

    def model():           # a parameter of the model itself, fitted by maximum likelihood
        pyro.sample("x", dist.Normal(pyro.param("w", torch.tensor(0.5)), 1.0), obs=torch.tensor(2.0))

    def guide():
        pass

    opt = make_optimizer(spec)
    svi = SVI(model, guide, opt, Trace_ELBO())
    for _ in range(spec.steps):
        svi.step()
    (o,) = opt.optim_objs.values()
    assert abs(o.param_groups[0]["lr"] - 0.001) < 1e-9
    with pytest.raises(ValueError, match="lr_final"):
        make_optimizer(dataclasses.replace(spec, optimizer="adam"))


def test_human_window_origin_reaches_stages_1_and_2_and_leaves_the_robots_windows():
    """``model.human_window_origin = "previous_frame"`` with absolute robot windows: stage 1
    is fitted on the humans' displacement windows, stage 3 on the robot's absolute ones."""
    import dataclasses
    from pathlib import Path

    from inference.data import load_source, prepare, window_tensor
    from inference.staged import build_models, data_channels, stage_problem
    from inference.variant import load_variant

    v = load_variant(Path(__file__).resolve().parents[2] / "configs" / "smoke.toml")
    v = dataclasses.replace(v, model=dataclasses.replace(v.model, human_window_origin="previous_frame"))
    data = prepare(v, load_source("synthetic", "hhi", seed=0, scale=0.1), load_source("synthetic", "hri", seed=0, scale=0.1))
    models = build_models(v, *data_channels(data))
    x1 = stage_problem(1, v, data, models).train_args(0)[0][0]
    x3 = stage_problem(3, v, data, models).train_args(0)[0][0]
    rel = window_tensor(data.human_fit, data.human_streams, data.human_norm, v.window, "previous_frame")
    torch.testing.assert_close(x1, rel)
    torch.testing.assert_close(x3, window_tensor(data.hri_fit, ("robot",), data.robot_norm, v.window, "absolute"))
    assert not torch.allclose(x1, window_tensor(data.human_fit, data.human_streams, data.human_norm, v.window))
