"""An ensemble run (``members = K``): K complete fits in one run directory, acting as one method."""
from __future__ import annotations

import dataclasses
import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from inference.checkpoint import RunError, read_config, read_manifest
from inference.ensemble import EnsemblePredictor
from inference.run import derive_stage4_variant, member_dir, train_run
from inference.trained import load_run
from inference.variant import Variant, load_variant
from recordings import InteractionDataset, save_hri
from recordings.synthetic import synth_human_robot

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def ensemble_run(tmp_path_factory):
    """configs/smoke.toml with ``members = 2`` and a few steps per stage (synthetic data)."""
    d = tmp_path_factory.mktemp("members")
    cfg = d / "two.toml"
    cfg.write_text(f'base = "{ROOT / "configs" / "smoke.toml"}"\nmembers = 2\n[train]\nsteps = 6\neval_every = 3\n'
                   "[train.stage2]\nsteps = 6\neval_every = 3\n[train.stage4]\nsteps = 6\neval_every = 3\n")
    run = d / "run"
    train_run(load_variant(cfg), run, hhi="synthetic", hri="synthetic", progress=False)
    return run


def test_members_are_fitted_with_their_own_seeds_on_the_same_data(ensemble_run):
    v, m1 = read_config(ensemble_run), read_config(member_dir(ensemble_run, 1))
    assert v.members == 2 and m1.members == 1 and m1.seed == v.seed + 1000     # runs of seeds 0, 1, ... share no fit
    assert m1.data == v.data and m1.model == v.model
    a, b = read_manifest(ensemble_run), read_manifest(member_dir(ensemble_run, 1))
    assert a["training_digests"] == b["training_digests"]     # the same trials, split by each seed
    run = load_run(ensemble_run)
    assert run.is_ensemble and [r.variant.seed for r in run.member_runs] == [v.seed, v.seed + 1000]
    assert all(not r.is_ensemble for r in run.member_runs) and run.single().variant.members == 1


def test_a_centred_predictive_moves_each_members_draws_onto_the_ensembles_mean(ensemble_run):
    """``predictive = "centred"``: the same draws as the mixture's, each member's moved by the
    ensemble's mean minus its own; the mean itself unchanged. A run's ``members_predictive``
    chooses it; an unknown name is refused."""
    run = load_run(ensemble_run)
    rec = next(iter(run.training_trials()))
    h, r = rec.streams["human"][:25], rec.streams["robot"][:25]
    outs = {}
    for mode in ("mixture", "centred"):
        ens = EnsemblePredictor([m.predictor() for m in run.member_runs], predictive=mode)
        ens.reset(seed=3)
        ens.observe_many(h, r)
        outs[mode] = ens.predict(15, samples=6)
    singles = [m.predictor() for m in run.member_runs]
    for p in singles:
        p.reset(seed=1)
        p.observe_many(h, r)
    means = [p.predict(15)["robot"] for p in singles]
    mix, cen = outs["mixture"], outs["centred"]
    np.testing.assert_allclose(cen["robot"], mix["robot"], atol=1e-12)
    assert cen["robot_samples"].shape == mix["robot_samples"].shape == (6, 15, 7)
    for i, sl in enumerate((slice(0, 3), slice(3, 6))):           # three draws per member, in member order
        np.testing.assert_allclose(cen["robot_samples"][sl], mix["robot_samples"][sl] - means[i] + mix["robot"],
                                   atol=1e-9)
    assert not np.allclose(cen["robot_samples"], mix["robot_samples"])
    default = {f.name: f.default for f in dataclasses.fields(Variant)}["members_predictive"]
    assert default == "mixture"                                              # the field's default
    paper = load_variant(ROOT / "configs" / "paper.toml").members_predictive
    assert paper == "centred" and read_config(ensemble_run).members_predictive == paper   # paper.toml's, inherited
    with pytest.raises(ValueError, match="predictive"):
        EnsemblePredictor([m.predictor() for m in run.member_runs], predictive="median")


def _count_pools(monkeypatch) -> list:
    """Record every call of inference.run's worker pool (that the parallel path was taken)."""
    import inference.run as run_mod

    pools, real = [], run_mod.run_in_workers
    monkeypatch.setattr(run_mod, "run_in_workers", lambda fn, calls, n, **k: pools.append((len(calls), n))
                        or real(fn, calls, n, **k))
    return pools


def test_members_fitted_by_parallel_workers_are_the_same_fits(ensemble_run, tmp_path, monkeypatch):
    """``workers = 2``: the members are fitted in two processes at once, into the same places,
    with the same seeds and data: the same parameters as the fits one after another (up to the
    rounding of multi-threaded sums); a bad ``workers`` is refused by name."""
    import torch

    from inference.checkpoint import load_stage
    from inference.workers import resolve_workers
    from inference.variant import VariantError

    v = read_config(ensemble_run)
    par = tmp_path / "par"
    pools = _count_pools(monkeypatch)
    res = train_run(v, par, workers=2, progress=False)
    assert pools == [(2, 2)]                                            # both members, two workers
    assert sorted(res) == [1, 2, 3, 4] and res[4].steps == 6          # member 0's results, as sequentially
    assert read_config(member_dir(par, 1)) == read_config(member_dir(ensemble_run, 1))
    for d_seq, d_par in ((ensemble_run, par), (member_dir(ensemble_run, 1), member_dir(par, 1))):
        for stage in (1, 2, 3, 4):
            a, b = load_stage(d_seq, stage)["state_dict"], load_stage(d_par, stage)["state_dict"]
            assert a.keys() == b.keys()
            for k in a:
                assert torch.allclose(a[k], b[k], atol=1e-4), (d_par, stage, k)
    assert resolve_workers(8, 2) == 2 and resolve_workers("auto", 1) == 1
    for bad in (0, "two", None):
        with pytest.raises(VariantError, match="workers"):
            resolve_workers(bad, 2)


def test_the_run_predicts_the_mean_of_its_members(ensemble_run):
    run = load_run(ensemble_run)
    ens = run.predictor()
    assert isinstance(ens, EnsemblePredictor) and ens.stacked is not None and ens.name == "hme"
    singles = [m.predictor() for m in run.member_runs]
    rec = next(iter(run.training_trials()))
    h, r = rec.streams["human"][:25], rec.streams["robot"][:25]
    for p in [ens, *singles]:
        p.reset(seed=1)
        p.observe_many(h, r)
    outs = [p.predict(15) for p in singles]
    assert not np.allclose(outs[0]["robot"], outs[1]["robot"])        # two different fits
    np.testing.assert_allclose(ens.predict(15)["robot"], np.mean([o["robot"] for o in outs], 0), atol=1e-9)
    np.testing.assert_allclose(run.predict(h, r, anchor=25, horizon=15, represented=True, backend="numpy"),
                               np.mean([o["robot"] for o in outs], 0), atol=1e-9)
    with pytest.raises(ValueError, match="own calibrations"):
        run.predictor(calibration=object())


def test_a_missing_or_foreign_member_is_named(ensemble_run, tmp_path):
    broken = tmp_path / "run"
    shutil.copytree(ensemble_run, broken)
    shutil.rmtree(member_dir(broken, 1))
    with pytest.raises(RunError, match="member 1 of this ensemble run"):
        load_run(broken)
    shutil.copytree(ensemble_run, tmp_path / "run2")
    cfg = member_dir(tmp_path / "run2", 1) / "config.toml"
    assert "seed = 1000" in cfg.read_text()
    cfg.write_text(cfg.read_text().replace("seed = 1000", "seed = 5"))
    with pytest.raises(RunError, match="not fitted with the run's variant"):
        _ = load_run(tmp_path / "run2").member_runs


def test_raw_variants_are_derived_member_by_member(ensemble_run, tmp_path, monkeypatch):
    out = derive_stage4_variant(ensemble_run, "none", tmp_path / "raw_r", name="raw_r", progress=False)
    raw = load_run(out)
    assert raw.is_ensemble and raw.role == "raw_r" and len(raw.member_runs) == 2
    run = load_run(ensemble_run)
    for a, b in zip(run.member_runs, raw.member_runs):       # each member on its own stages 1-3
        pa = dict(a.models.module(2).named_parameters())
        for n, p in b.models.module(2).named_parameters():
            assert (p == pa[n]).all()
    # two workers at once: the same members' stage-4 fits
    import torch

    from inference.checkpoint import load_stage

    pools = _count_pools(monkeypatch)
    par = derive_stage4_variant(ensemble_run, "none", tmp_path / "raw_r_par", name="raw_r", progress=False,
                                workers=2)
    assert pools == [(2, 2)]
    for d_seq, d_par in ((out, par), (member_dir(out, 1), member_dir(par, 1))):
        assert read_config(d_seq) == read_config(d_par)
        a, b = load_stage(d_seq, 4)["state_dict"], load_stage(d_par, 4)["state_dict"]
        assert all(torch.allclose(a[k], b[k], atol=1e-4) for k in a)


def test_closed_loop_and_calibration_act_through_the_members(ensemble_run, tmp_path):
    from evaluation.calibrate import calibrate_run
    from simulation.closed_loop import closed_loop

    run = tmp_path / "run"
    shutil.copytree(ensemble_run, run)
    cal = save_hri(InteractionDataset(list(synth_human_robot(seed=41, scale=0.1))[:2]), tmp_path / "cal.npz")
    calibrate_run(run, hri=str(cal), samples=4, every=20, progress=False)      # smoke data hold no validation trials
    assert (run / "calibration.json").exists() and (member_dir(run, 1) / "calibration.json").exists()
    stored = json.loads((run / "calibration.json").read_text())
    assert "spread_power" in stored and "spread_ref" in stored          # heteroscedastic by default (open loop)
    assert "step_quantiles" in stored                                   # and mapped step by step
    test = save_hri(InteractionDataset(list(synth_human_robot(seed=31, scale=0.1))[:1]), tmp_path / "test.npz")
    res = closed_loop([run], str(test), tmp_path / "cl", methods=("hme",), fit_missing=False, progress=False,
                      videos=False, figures=False, predictive_samples=0, starts=("home",))
    assert res["ensemble"]["hme"] == 2 and res["runs"]["hme"] == [str(run), str(member_dir(run, 1))]
    assert "mean of 2 runs" in (tmp_path / "cl" / "table.md").read_text()


def test_the_latent_diagnostics_read_member_0(ensemble_run):
    """``ibg evaluate``'s entrainment analysis reads one fit's latent streams (member 0's)."""
    from evaluation.entrainment import filtered_streams

    run = load_run(ensemble_run)
    rec = next(iter(run.training_trials()))
    a, b = filtered_streams(run, rec), filtered_streams(run.single(), rec)
    assert a["d"].shape == (len(rec.streams["robot"]), run.variant.model.d_dim)
    np.testing.assert_allclose(a["d"], b["d"])


def test_the_workers_stop_when_ibg_train_is_killed(tmp_path):
    """SIGTERM to a training process with member workers (a scheduler's kill): the workers
    exit within seconds instead of fitting on as orphans."""
    import os
    import signal
    import subprocess
    import sys
    import time

    cfg = tmp_path / "long.toml"
    cfg.write_text(f'base = "{ROOT / "configs" / "smoke.toml"}"\nmembers = 2\n[train]\nsteps = 100000\n')
    code = ("from inference.run import train_run; from inference.variant import load_variant; "
            f"train_run(load_variant({str(cfg)!r}), {str(tmp_path / 'run')!r}, hhi='synthetic', hri='synthetic', "
            "progress=False, workers=2)")
    proc = subprocess.Popen([sys.executable, "-c", code], cwd=ROOT, stderr=subprocess.DEVNULL)

    def workers():
        out = []
        for d in Path("/proc").iterdir():
            try:
                if d.name.isdigit() and int((d / "stat").read_text().rsplit(")", 1)[1].split()[1]) == proc.pid \
                        and b"spawn_main" in (d / "cmdline").read_bytes():
                    out.append(int(d.name))
            except (OSError, ValueError, IndexError):
                pass
        return out

    def alive(pid):
        try:
            return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
        except OSError:
            return False

    if not Path("/proc/self/stat").exists():
        proc.kill()
        pytest.skip("needs /proc to find the worker processes")
    kids = []
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and len(kids) < 2 and proc.poll() is None:
            kids = workers()
            time.sleep(0.3)
        assert len(kids) == 2, "the two member workers did not start"
        os.kill(proc.pid, signal.SIGTERM)
        proc.wait(30)
        deadline = time.monotonic() + 20
        while any(alive(k) for k in kids) and time.monotonic() < deadline:
            time.sleep(0.2)
        assert not any(alive(k) for k in kids), "member workers outlived the killed training process"
    finally:
        if proc.poll() is None:
            proc.kill()
        for k in set(kids) | set(workers()):
            if alive(k):
                os.kill(k, signal.SIGKILL)


def test_a_pooled_calibration_is_one_error_model_from_every_members_futures(ensemble_run, tmp_path):
    """``pool_members``: the futures each member predicts on its calibration trials, one member's after the other's,
    fitted once (what :func:`inference.calibration.fit_residual` gives on them by hand) and stored in every member;
    unpooled, each member keeps its own."""
    from evaluation import calibrate as C
    from inference.calibration import fit_residual, load_calibration

    run = tmp_path / "run"
    shutil.copytree(ensemble_run, run)
    cal = save_hri(InteractionDataset(list(synth_human_robot(seed=41, scale=0.1))[:2]), tmp_path / "cal.npz")
    kw = dict(hri=str(cal), samples=4, every=20, progress=False)
    C.calibrate_run(run, pool_members=True, **kw)
    from inference.calibration import DIGEST_FIELD, stage4_digest
    pooled = [json.loads((d / "calibration.json").read_text()) for d in (run, member_dir(run, 1))]
    # one error model in both, each file naming its own member's stage 4
    assert [c.pop(DIGEST_FIELD) for c in pooled] == [stage4_digest(run), stage4_digest(member_dir(run, 1))]
    assert pooled[0] == pooled[1]
    assert [m["run"] for m in pooled[0]["pooled_members"]] == [str(run), str(member_dir(run, 1))]
    tr = load_run(run)
    parts = [C._collect(m, hri=str(cal), samples=4, every=20, seed=0, progress=False, collect=None, say=print)[0]
             for m in tr.member_runs]
    n = [p[1].shape[0] for p in parts]
    assert [m["futures"] for m in pooled[0]["pooled_members"]] == n
    by_hand = fit_residual(np.concatenate([p[0] for p in parts], axis=1), np.concatenate([p[1] for p in parts]),
                           np.concatenate([p[2] for p in parts]), heteroscedastic=C.HETEROSCEDASTIC,
                           step_quantiles=C.STEP_QUANTILES)
    np.testing.assert_allclose(load_calibration(run).chol, by_hand.chol, rtol=1e-6, atol=1e-9)
    C.calibrate_run(run, pool_members=False, **kw)          # each member its own again: the two differ
    own = [load_calibration(d).chol for d in (run, member_dir(run, 1))]
    assert not np.allclose(own[0], own[1])


@pytest.fixture(scope="module")
def larger_ensemble_run(tmp_path_factory):
    """:func:`ensemble_run` on a little more synthetic data (9 HRI trials, as tests/inference/test_crossfit.py's)."""
    d = tmp_path_factory.mktemp("members9")
    cfg = d / "two.toml"
    cfg.write_text(f'base = "{ROOT / "configs" / "smoke.toml"}"\nmembers = 2\n[data]\nsynthetic_scale = 0.25\n'
                   "[train]\nsteps = 6\neval_every = 3\n[train.stage2]\nsteps = 6\neval_every = 3\n"
                   "[train.stage4]\nsteps = 6\neval_every = 3\n")
    run = d / "run"
    train_run(load_variant(cfg), run, hhi="synthetic", hri="synthetic", progress=False)
    return run


def test_the_ensemble_is_calibrated_on_its_own_means_errors_on_trials_no_member_fitted(larger_ensemble_run, ensemble_run,
                                                                                       tmp_path, monkeypatch, capsys):
    """``ensemble`` (the default for a centred ensemble): a fold ensemble -- every member's stages 1-3, its stage 4
    refitted without the same held-out trials -- predicts those trials, and the error model of its mean is stored as
    RUN/calibration_ensemble.json naming every member's stage 4; the run's predictor applies it to the centred raw
    draws (the mean unchanged), refuses it once a member is refitted, and ``ensemble=False`` fits none."""
    import torch

    from evaluation import calibrate as C
    from inference import checkpoint as ckpt
    from inference.calibration import DIGEST_FIELD, ENSEMBLE_FILE, fit_residual, stage4_digest
    from inference.crossfit import ENSEMBLE_FOLD_DIR, ensemble_fold_trials
    from inference.ensemble import ensemble_of_runs
    from inference.run import load_run_trials
    from evaluation.protocol import ProtocolSpec, run_protocols

    run = tmp_path / "run"
    shutil.copytree(larger_ensemble_run, run)
    C.calibrate_run(run, samples=4, every=20, progress=False)
    assert C.is_calibrated(run)
    stored = json.loads((run / ENSEMBLE_FILE).read_text())
    assert stored[DIGEST_FIELD] == [stage4_digest(run), stage4_digest(member_dir(run, 1))]
    kept, held, pos = ensemble_fold_trials(run)
    given = list(load_run_trials(run, "train")) + list(load_run_trials(run, "val"))
    assert len(kept) + len(held) == len(given) and held and {r.action for r in kept} == {r.action for r in given}
    folds = [run / ENSEMBLE_FOLD_DIR / str(i) for i in range(2)]
    for src, fold in zip((run, member_dir(run, 1)), folds):
        for s in (1, 2, 3):           # each member's own stages 1-3, bit for bit
            assert (fold / f"stage{s}.pt").read_bytes() == (src / f"stage{s}.pt").read_bytes()
        a, b = ckpt.load_stage(src, 4)["state_dict"], ckpt.load_stage(fold, 4)["state_dict"]
        assert any(not torch.equal(a[k], b[k]) for k in a)           # stage 4 refitted without the held-out trials
        held_digests = {ckpt.trial_digest(r, "robot") for r in load_run_trials(fold, "val")}
        assert held_digests == {ckpt.trial_digest(r, "robot") for r in held}
        assert not held_digests & {ckpt.trial_digest(r, "robot") for r in load_run_trials(fold, "train")}
        assert json.loads((fold / "fold.json").read_text())["held_out_of_run"] == pos
    # the stored model is fit_residual on the fold ensemble's futures on the held-out trials
    fold_ens = ensemble_of_runs([load_run(f) for f in folds], predictor=lambda r: r.predictor(calibration=None))
    c = run_protocols([fold_ens], held, ProtocolSpec(every=20, horizon=read_config(run).horizon, samples=4, seed=0),
                      protocols=("anchors",))["anchors"][fold_ens.name]
    by_hand = fit_residual(c.cat("robot_samples"), c.cat("robot_true"), c.cat("robot_mask"),
                           heteroscedastic=C.HETEROSCEDASTIC, step_quantiles=C.STEP_QUANTILES)
    np.testing.assert_allclose(np.asarray(stored["chol"]), by_hand.chol, rtol=1e-6, atol=1e-9)
    # applied by the run's predictor to the centred raw draws
    tr = load_run(run)
    rec = next(iter(tr.training_trials()))
    h, r = rec.streams["human"][:25], rec.streams["robot"][:25]
    ens = tr.predictor()
    assert ens.calibration is not None and tr.predictor(calibration=None).calibration is None
    ens.reset(seed=3)
    ens.observe_many(h, r)
    out = ens.predict(15, samples=6)
    plain = EnsemblePredictor([m.predictor() for m in tr.member_runs], predictive="centred")
    plain.reset(seed=3)
    plain.observe_many(h, r)
    before = plain.predict(15, samples=6)
    np.testing.assert_allclose(out["robot"], before["robot"], atol=1e-12)
    np.testing.assert_allclose(out["robot_samples_raw"], before["robot_samples_raw"], atol=1e-12)
    assert not np.allclose(out["robot_samples"], before["robot_samples"])
    want = tr.ensemble_calibration.apply(out["robot_samples_raw"], rng=np.random.default_rng(3 + 104729))
    np.testing.assert_allclose(out["robot_samples"], want, atol=1e-12)       # its own noise, seeded by reset
    # a complete fold is reused; a refitted member makes the file stale, and it is refused by name
    stamp = (folds[1] / "stage4.pt").stat().st_mtime_ns
    C.calibrate_ensemble(tr, samples=4, every=20, progress=False)
    assert (folds[1] / "stage4.pt").stat().st_mtime_ns == stamp
    path = member_dir(run, 1) / "stage4.pt"
    payload = torch.load(path, weights_only=True, map_location="cpu")
    k0 = next(k for k, x in payload["state_dict"].items() if x.is_floating_point() and x.numel())
    payload["state_dict"][k0] = payload["state_dict"][k0] + 0.01
    torch.save(payload, path)
    with pytest.raises(RunError, match=DIGEST_FIELD):
        load_run(run).predictor()
    assert not C.is_calibrated(run)
    # not asked for: no file, and the members' calibrated draws as before
    other = tmp_path / "other"
    shutil.copytree(larger_ensemble_run, other)
    C.calibrate_run(other, samples=4, every=20, progress=False, ensemble=False)
    assert not (other / ENSEMBLE_FILE).exists() and load_run(other).predictor().calibration is None
    assert C.is_calibrated(other)
    with pytest.raises(ValueError, match="residual"):
        C.calibrate_ensemble(load_run(other), method="scale", progress=False)
    # too few trials to hold some out of every member (4, one per gesture): skipped by default, refused when asked
    few = tmp_path / "few"
    shutil.copytree(ensemble_run, few)
    cal = save_hri(InteractionDataset(list(synth_human_robot(seed=41, scale=0.1))[:2]), tmp_path / "cal.npz")
    C.calibrate_run(few, samples=4, every=20, progress=False, hri=str(cal), ensemble=False)
    assert not ensemble_fold_trials(few)[1]
    with pytest.raises(RunError, match="too few"):
        C.calibrate_ensemble(load_run(few), samples=4, every=20, progress=False)
    # by default such a run keeps its members' calibrations, and says so
    monkeypatch.setattr(C, "ensemble_fold_trials", lambda run: (kept, [], []))
    C.calibrate_run(other, samples=4, every=20)
    assert "too few to hold some out of every member" in capsys.readouterr().out
    assert not (other / ENSEMBLE_FILE).exists() and C.is_calibrated(other)
