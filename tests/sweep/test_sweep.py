"""Sweeps on a local Ray: two tiny variants, restart skips finished pairs, failures reported."""
from __future__ import annotations

import json
from pathlib import Path

import pytest

from sweep import load_sweep, run_sweep
from sweep.aggregate import _paired
from inference.variant import VariantError

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def ray_local():
    ray = pytest.importorskip("ray")
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield ray
    ray.shutdown()


def test_sweep_runs_and_restarts(ray_local, tmp_path):
    spec = load_sweep(ROOT / "configs" / "sweeps" / "smoke.toml")
    assert [v.name for v in spec.variants] == ["smoke", "smoke[jsd_weight=0.0]"]
    res = run_sweep(spec, tmp_path, progress=False)
    assert res["tasks"] == {"total": 2, "run": 2, "skipped_complete": 0, "failed": 0}
    data = json.loads((tmp_path / "sweep.json").read_text())
    assert set(data["variants"]) == {"smoke", "smoke[jsd_weight=0.0]"}
    for e in data["variants"].values():
        assert e["nrmsd_mean"]["mean"] > 0 and e["nrmsd_mean"]["n"] == 1
        assert e["calibrated"]          # [evaluation] calibrate: true by default
    task = json.loads((tmp_path / "runs" / "smoke" / "seed0" / "task.json").read_text())
    assert task["calibrated"] and task["methods"]["hme"]["calibrated"]
    assert not task["methods"]["promp"]["calibrated"]
    assert (tmp_path / "runs" / "smoke" / "seed0" / "run" / "calibration.json").exists()
    metrics = json.loads((tmp_path / "runs" / "smoke" / "seed0" / "eval" / "metrics.json").read_text())
    assert metrics["methods"]["hme"]["calibrated"] and "coverage_90" in metrics["methods"]["hme"]["raw"]
    assert "*calibrated*" in (tmp_path / "table.md").read_text()
    assert set(data["baselines"]) == {"gaussian", "promp", "hold", "const_vel"}
    assert data["reference"] == "smoke" and data["paired_tests"]
    cl = data["closed_loop"]
    assert set(cl["nrmsd_mean"]) == {"smoke", "smoke[jsd_weight=0.0]", "promp", "gaussian", "hold_first",
                                     "gesture_mean", "gesture_recognised", "nearest_demo"}
    assert cl["nrmsd_mean"]["smoke"]["home"]["mean"] > 0
    assert cl["nrmsd_mean"]["hold_first"]["recorded"]["n"] == 1     # one seed; one trial: no paired test possible
    assert "Closed loop" in (tmp_path / "table.md").read_text()
    assert (tmp_path / "sweep.png").stat().st_size > 1000 and (tmp_path / "table.md").exists()
    mtime = (tmp_path / "runs" / "smoke" / "seed0" / "task.json").stat().st_mtime
    again = run_sweep(spec, tmp_path, progress=False)            # nothing left to do, nothing lost
    assert again["tasks"]["skipped_complete"] == 2 and again["tasks"]["run"] == 0
    assert (tmp_path / "runs" / "smoke" / "seed0" / "task.json").stat().st_mtime == mtime
    assert again["variants"] == data["variants"]


def test_tasks_that_share_stages_1_3_fit_them_once(ray_local, tmp_path):
    """Raw R beside the paper's method (configs/smoke.toml): the Raw R task starts when the paper's
    is done, copies its stages 1-3 and fits stage 4 alone; a restart with the source complete shares too."""
    smoke = ROOT / "configs" / "smoke.toml"
    raw_r = tmp_path / "raw_r.toml"
    raw_r.write_text(f'base = "{smoke}"\nname = "raw_r"\n[model]\nstage4_input = "none"\n')
    sweep = tmp_path / "s.toml"
    body = (f'seeds = [0]\nvariants = ["{smoke}", "{raw_r}"]\n[data]\nhhi = "synthetic"\nhri = "synthetic"\n'
            'hri_test = "synthetic"\n[evaluation]\nevery = 40\nsamples = 4\ncalibrate = false\n')
    sweep.write_text(body)
    res = run_sweep(load_sweep(sweep), tmp_path / "out", progress=False)
    assert res["tasks"]["failed"] == 0
    src, dst = (tmp_path / "out" / "runs" / n / "seed0" for n in ("smoke", "raw_r"))
    assert res["shared_stages"] == [{"task": "raw_r seed 0", "stages_1_3_from": str(src / "run")}]
    assert json.loads((dst / "task.json").read_text())["stages_1_3_from"] == str(src / "run")
    assert json.loads((src / "task.json").read_text())["stages_1_3_from"] is None
    for s in (1, 2, 3):
        assert (dst / "run" / f"stage{s}.pt").read_bytes() == (src / "run" / f"stage{s}.pt").read_bytes()
    from inference import checkpoint as ckpt     # copied, not refitted: stage 1's payload names the source variant
    assert 'name = "smoke"' in ckpt.load_stage(dst / "run", 1)["variant"]
    assert 'name = "raw_r"' in ckpt.load_stage(dst / "run", 4)["variant"]
    assert (dst / "run" / "stage4.pt").read_bytes() != (src / "run" / "stage4.pt").read_bytes()
    assert set(res["variants"]) == {"smoke", "raw_r"}
    (dst / "task.json").unlink()             # restarted: the source complete from before, the sharer not
    again = run_sweep(load_sweep(sweep), tmp_path / "out", progress=False)
    assert again["tasks"]["run"] == 1 and again["shared_stages"] == res["shared_stages"]
    sweep.write_text("share_stages = false\n" + body)
    assert load_sweep(sweep).share_stages is False
    sweep.write_text('share_stages = "yes"\n' + body)
    with pytest.raises(VariantError, match="share_stages"):
        load_sweep(sweep)


def test_failed_task_is_reported(ray_local, tmp_path):
    sweep = tmp_path / "bad.toml"
    sweep.write_text(f'name = "bad"\nseeds = [0]\nvariants = ["{ROOT / "configs" / "smoke.toml"}"]\n'
                     f'[data]\nhhi = "missing.npz"\nhri = "synthetic"\n')
    res = run_sweep(load_sweep(sweep), tmp_path / "out", progress=False)
    assert res["tasks"]["failed"] == 1 and res["failed"][0]["attempts"] == 2
    assert "missing.npz" in res["failed"][0]["error"]
    assert not (tmp_path / "out" / "runs" / "smoke" / "seed0" / "task.json").exists()


def test_sweep_file_errors_name_the_field(tmp_path):
    f = tmp_path / "s.toml"
    f.write_text('seeds = [0]\nvariants = []\n')
    with pytest.raises(VariantError, match="no variants"):
        load_sweep(f)
    f.write_text('seeds = "zero"\nvariants = ["x.toml"]\n')
    with pytest.raises(VariantError, match="seeds"):
        load_sweep(f)
    f.write_text(f'seeds = [0]\nvariants = ["{ROOT / "configs" / "smoke.toml"}"]\n[resources]\ncores = 2\n')
    with pytest.raises(VariantError, match="cores"):
        load_sweep(f)
    f.write_text(f'seeds = [0]\nvariants = ["{ROOT / "configs" / "smoke.toml"}"]\n[evaluation]\ncalibrate = "yes"\n')
    with pytest.raises(VariantError, match="calibrate"):
        load_sweep(f)


def test_paired_test_detects_a_consistent_win():
    ref = [{"seed": s, "methods": {"a": {"k": {f"t{i}": 0.05 + 0.001 * i for i in range(8)}}}} for s in range(3)]
    other = [{"seed": s, "methods": {"b": {"k": {f"t{i}": 0.08 + 0.001 * i for i in range(8)}}}} for s in range(3)]
    t = _paired(ref, "a", other, "b", "k")
    assert t["pairs"] == 8 and t["seeds"] == [3] and t["beats_beyond_noise"] and t["mean_difference"] < 0
    t = _paired(other, "b", ref, "a", "k")
    assert not t["beats_beyond_noise"]


def test_seeds_on_the_same_trials_are_not_independent_samples():
    """A win on 2 of 3 trials, repeated by 3 seeds, is not a result: the pairs are the trials."""
    from evaluation.stats import paired_over_trials

    ref = {"t0": [0.01] * 3, "t1": [0.01] * 3, "t2": [0.09] * 3}
    other = {"t0": [0.05] * 3, "t1": [0.05] * 3, "t2": [0.06] * 3}
    t = paired_over_trials(ref, other)
    assert t["pairs"] == 3 and not t["beats_beyond_noise"]
    # counted as 9 independent (seed, trial) pairs, the same data would have looked significant
    from scipy import stats
    a = [v for k in ref for v in ref[k]]
    b = [v for k in other for v in other[k]]
    assert stats.wilcoxon(a, b, alternative="less").pvalue < 0.05


def test_selection_on_a_validation_split_never_reads_the_test_split(tmp_path):
    """select_on = "validation": the tasks train on part of the training part and are scored on
    the rest of it; the held-out test trials are in neither."""
    from sweep.runner import prepare_data
    from recordings import load, save_hri
    from recordings.synthetic import synth_human_robot

    hri = save_hri(synth_human_robot(seed=0, scale=0.5), tmp_path / "hri.npz")
    f = tmp_path / "s.toml"
    f.write_text(f'seeds = [0]\nvariants = ["{ROOT / "configs" / "smoke.toml"}"]\n[data]\nhri = "{hri}"\n'
                 'hri_test = "holdout"\nselect_on = "validation"\ndev_fraction = 0.34\ndev_seed = 7\n')
    data = prepare_data(load_sweep(f), tmp_path / "out")
    digest = lambda p: {r.streams["robot"].tobytes() for r in load(p)}
    test, train, val = digest(data["test_split_not_used"]), digest(data["hri_train"]), digest(data["hri_test"])
    assert test and train and val and not (test & train) and not (test & val) and not (train & val)
    assert len(test) + len(train) + len(val) == len(load(hri))


def test_closed_loop_ensemble_of_a_variants_seeds(smoke_run, tmp_path):
    """``[evaluation] closed_loop_ensemble``: a variant's seeds drive the robot as one method
    (here one run stored as two seeds: the ensemble is that run); written to OUT/ensembles/."""
    import shutil

    from recordings import InteractionDataset, save_hri
    from recordings.synthetic import synth_human_robot
    from simulation.closed_loop import closed_loop
    from sweep.runner import closed_loop_ensembles, task_dir

    test = save_hri(InteractionDataset(list(synth_human_robot(seed=31, scale=0.1))[:2]), tmp_path / "test.npz")
    for seed in (0, 1):
        shutil.copytree(smoke_run, task_dir(tmp_path, "smoke", seed) / "run")
    done = [{"variant": "smoke", "seed": s, "role": "hme"} for s in (1, 0)] + [{"variant": "other", "seed": 0,
                                                                                  "role": "hme"}]
    res = closed_loop_ensembles(tmp_path, done, str(test), None, lambda *a: None)
    assert set(res) == {"smoke"} and res["smoke"]["seeds"] == [0, 1] and res["smoke"]["policy"] == "hme"
    data = json.loads((tmp_path / "ensembles" / "smoke" / "closed_loop.json").read_text())
    assert data["ensemble"]["hme"] == 2
    single = closed_loop([smoke_run], str(test), tmp_path / "single", methods=("hme",), videos=False, figures=False,
                         fit_missing=False, progress=False, predictive_samples=0)
    for start in ("recorded", "home"):
        assert res["smoke"][start]["nrmsd_mean"] == pytest.approx(single["methods"]["hme"][start]["nrmsd_mean"],
                                                                  abs=1e-9)
