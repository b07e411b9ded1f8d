"""End to end: ``ibg train`` + ``ibg evaluate`` on synthetic data; the metrics.json schema."""
from __future__ import annotations

import json
from pathlib import Path

import pytest

from ibg.cli import main

ROOT = Path(__file__).resolve().parents[2]
METHODS = ("hme", "raw_hr", "raw_r", "gaussian", "promp", "hold", "const_vel")


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("eval")
    assert main(["train", "--config", str(ROOT / "configs" / "smoke.toml"), "--hhi", "synthetic", "--hri",
                 "synthetic", "--out", str(tmp / "run"), "--quiet"]) == 0
    assert main(["evaluate", str(tmp / "run"), "--hri", "synthetic", "--hhi", "synthetic", "--out",
                 str(tmp / "report"), "--every", "40", "--samples", "8", "--quiet"]) == 0
    return tmp


def test_metrics_schema(report):
    m = json.loads((report / "report" / "metrics.json").read_text())
    assert m["schema"] == "ibg.metrics/1"
    for name in METHODS:
        e = m["methods"][name]
        assert isinstance(e["nrmsd_mean"], float) and e["nrmsd_mean"] > 0
        assert len(e["nrmsd_per_joint"]) == 7 and len(e["nrmsd_per_step"]) == 40
        assert isinstance(e["nrmsd_paper_formula_mean"], float)
        assert e["paper_blocks"]["nrmsd_mean"] > 0 and len(e["paper_blocks"]["nrmsd_per_step"]) == 30
    assert len(m["methods"]["hme"]["mspe_per_step"]) == 40
    assert len(m["methods"]["hme"]["mspe_hhi_per_step"]) == 40
    for name in ("hme", "raw_hr", "raw_r", "gaussian", "promp"):
        assert 0 <= m["methods"][name]["coverage_50"] <= m["methods"][name]["coverage_90"] <= 1
    assert set(m["entrainment"]["per_gesture"]) == {"hand_wave", "hand_shake", "rocket", "parachute"}
    c = m["hhi_vs_hri"]
    for test in ("hri_test", "hhi_test"):
        own, floor = c["hhi_dynamics"][test], c["hold_last_frame"][test]
        assert set(own["per_gesture"]) == set(floor["per_gesture"]) == {"hand_wave", "hand_shake", "rocket", "parachute"}
        assert own["embedding_mse"] > 0 and "embedding_mse" not in floor
        assert min(floor["per_gesture"].values()) <= floor["mspe_mean"] <= max(floor["per_gesture"].values())
    assert m["test_trials"]["count"] == len(m["test_trials"]["trials"]) > 0
    assert {"hri_test", "training_hri", "joint_ranges_rad"} <= set(m["data"])
    assert set(m["runs"]) >= {"hme", "raw_hr", "raw_r"} and set(m["runs_fitted_here"]) == {"raw_hr", "raw_r"}


def test_table_and_figures(report):
    table = (report / "report" / "table.md").read_text()
    for label in ("Human Motion Embedding", "Raw Data HR", "Raw Data R", "Gaussian model", "Interaction ProMP"):
        assert label in table
    for fig in ("mspe_horizon.png", "nrmsd_horizon_joints.png", "trajectories.png", "gaussian_samples.png",
                "factors.png"):
        assert (report / "report" / fig).stat().st_size > 1000


def test_numbers_agree_with_an_independent_computation(report):
    """The hold floor's NRMSD recomputed from the test trials themselves."""
    import numpy as np

    from inference.data import prepare_humans
    from inference.trained import load_run
    from evaluation.evaluate import load_test_trials
    from evaluation.protocol import ProtocolSpec, anchors_for

    m = json.loads((report / "report" / "metrics.json").read_text())
    run = load_run(report / "run")
    tests, _ = load_test_trials("synthetic", run.variant)
    spec = ProtocolSpec(every=40)
    err2, mask = [], []
    for rec in tests:
        R = rec.streams["robot"].astype(float)
        for a in anchors_for(len(R), int(rec.active.sum()), spec):
            err2.append((R[a:a + 40] - R[a - 1]) ** 2)
    err2 = np.stack(err2)
    ranges = np.asarray(m["data"]["joint_ranges_rad"])
    expect = float((np.sqrt(err2.mean((0, 1))) / ranges).mean())
    assert abs(m["methods"]["hold"]["nrmsd_mean"] - expect) < 1e-6
    # the human floor (hold the last frame) recomputed the same way, m^2 per joint point
    d2 = []
    for rec in tests:
        X = rec.streams["human"].astype(float)
        for a in anchors_for(len(X), int(rec.active.sum()), spec):
            d2.append(((X[a:a + 40] - X[a - 1]) ** 2).reshape(40, 3, 3).sum(-1).mean())
    assert abs(m["hhi_vs_hri"]["hold_last_frame"]["hri_test"]["mspe_mean"] - float(np.mean(d2))) < 1e-9
    assert m["methods"]["gaussian"]["told_gesture"] and not m["methods"]["hme"]["told_gesture"]
    assert not m["methods"]["promp"]["told_gesture"]
    assert "told the gesture" in (report / "report" / "table.md").read_text()


def test_training_trials_are_refused_as_test_data(tmp_path, capsys):
    from recordings import save_hri
    from recordings.synthetic import synth_human_robot

    path = save_hri(synth_human_robot(seed=0, scale=0.1), tmp_path / "train.npz")
    cfg = tmp_path / "tiny.toml"
    cfg.write_text(f'base = "{ROOT / "configs" / "smoke.toml"}"\n[train]\nsteps = 2\neval_every = 2\n'
                   "[train.stage2]\nsteps = 2\neval_every = 2\n[train.stage4]\nsteps = 2\neval_every = 2\n")
    assert main(["train", "--config", str(cfg), "--hhi", "synthetic", "--hri", str(path), "--out",
                 str(tmp_path / "run"), "--quiet"]) == 0
    assert main(["evaluate", str(tmp_path / "run"), "--hri", str(path), "--out", str(tmp_path / "r"),
                 "--no-fit", "--quiet"]) == 2
    assert "also training trials" in capsys.readouterr().err


def test_a_run_without_human_dynamics_evaluates_as_the_main_run(report):
    """Raw R evaluated on its own (as a sweep over stage-4 inputs does): no human MSPE to
    report, every robot number still there."""
    from evaluation.evaluate import ProtocolSpec, evaluate

    raw_r = report / "report" / "fitted" / "raw_r"
    ev = evaluate([raw_r], "synthetic", report / "raw_r_eval", hhi="synthetic", spec=ProtocolSpec(every=80),
                  fit_missing=False, figures=False, progress=False)
    m = ev.metrics
    assert m["hhi_vs_hri"]["hhi_dynamics"]["hri_test"] == {}
    assert "mspe_per_step" not in m["methods"]["raw_r"]
    assert m["methods"]["raw_r"]["nrmsd_mean"] > 0


def test_embedding_error_matches_a_direct_computation_and_grows_off_the_training_data(smoke_run):
    """``embedding_error``: stage 1's reconstruction error (m^2 per joint point) of every
    complete window, measured from the run's human window origin, computed here by hand from
    one trial; a person moving three times as far as the training people is represented worse."""
    import numpy as np
    import torch

    from evaluation.evaluate import embedding_error
    from inference.trained import load_run

    run = load_run(smoke_run)
    rec = next(iter(run.training_trials()))
    out = embedding_error(run, [rec])
    x, w, norm = rec.streams["human"].astype(float), run.variant.window, run.norms["human"]
    xn = (x - norm.mean["human"]) / norm.std["human"]
    wins = np.stack([xn[t:t + w] for t in range(len(x) - w + 1)])
    if run.variant.human_origin == "previous_frame":       # paper.toml's: displacements from the frame before
        wins = wins - np.stack([xn[max(t - 1, 0)] for t in range(len(x) - w + 1)])[:, None]
    else:
        assert run.variant.human_origin == "absolute"
    wins = wins.astype(np.float32)
    with torch.no_grad():
        m = run.models.human
        rec_w = m.decode(m.encode(torch.as_tensor(wins))[0]).numpy()
    d2 = (((rec_w - wins) * norm.std["human"]) ** 2).reshape(len(wins), w, 3, 3).sum(-1)
    assert out["windows"] == len(wins)
    assert out["mse_mean"] == pytest.approx(float(d2.mean()), rel=1e-4)
    moved = rec.with_streams({**rec.streams, "human": (x[:1] + 3 * (x - x[:1])).astype(np.float32)})
    assert embedding_error(run, [moved])["mse_mean"] > 2 * out["mse_mean"]


def test_average_runs_evaluates_the_runs_as_one_method(report, tmp_path):
    """``average_runs``: one run given twice is evaluated as one method with that run's numbers,
    and the report says it is an ensemble."""
    from evaluation.evaluate import ProtocolSpec, evaluate
    from recordings.errors import DataError

    run = report / "run"
    kw = dict(hhi=None, spec=ProtocolSpec(every=80, samples=4), fit_missing=False, figures=False, progress=False)
    one = evaluate([run], "synthetic", tmp_path / "one", **kw).metrics
    two = evaluate([run, run], "synthetic", tmp_path / "two", average_runs=True, **kw).metrics
    assert two["ensemble"]["hme"] == 2 and two["ensemble"]["runs"] == [str(run)] * 2
    assert two["methods"]["hme"]["nrmsd_mean"] == pytest.approx(one["methods"]["hme"]["nrmsd_mean"], abs=1e-9)
    assert "ensemble" not in one
    with pytest.raises(DataError, match="at least 2 runs"):
        evaluate([run], "synthetic", tmp_path / "bad", average_runs=True, **kw)


def test_comparison_runs_are_keyed_by_their_dynamics_source():
    """The run under study reports as ``hhi_dynamics`` whatever its stages 1-2 were fitted on;
    the runs given beside it enter ``hhi_vs_hri`` under their own source's key, the first of
    each source, and runs without human dynamics (Raw HR / Raw R) or of its own source not at all."""
    from types import SimpleNamespace

    from evaluation.evaluate import comparison_runs, main_dynamics_key

    def run(role, source):
        return SimpleNamespace(role=role, variant=SimpleNamespace(data=SimpleNamespace(dynamics_data=source)))

    main = run("hme", "hhi_then_hri")                     # configs/paper.toml
    pairs, pairs2, hri = run("hme", "hhi"), run("hme", "hhi"), run("hri_only", "hri")
    both, raw_r, twin = run("hhi_hri", "both"), run("raw_r", "hhi_then_hri"), run("hme", "hhi_then_hri")
    got = comparison_runs([main, raw_r, pairs, hri, pairs2, both, twin], main)
    assert main_dynamics_key(main) == "hhi_dynamics"
    assert got == {"pairs_only_dynamics": pairs, "hri_dynamics": hri, "both_dynamics": both}
    assert main_dynamics_key(hri) == "hri_dynamics"
    assert comparison_runs([hri, main, pairs], hri) == {"finetuned_dynamics": main, "pairs_only_dynamics": pairs}
    assert main_dynamics_key(raw_r) == "hhi_dynamics" and comparison_runs([raw_r], raw_r) == {}


def test_a_fine_tuned_paper_run_plays_the_papers_method():
    """configs/paper.toml fine-tunes its dynamics on the HRI humans: its runs play ``hme``, as a
    pairs-only run (configs/hhi_still.toml) does; HRI-only and both-at-once runs keep their roles."""
    from inference.trained import DYNAMICS_KEYS, role_of
    from inference.variant import load_variant

    roles = {name: role_of(load_variant(ROOT / "configs" / f"{name}.toml"))
             for name in ("paper", "hhi_still", "hhi_finetuned", "hri_only", "hhi_hri_dynamics", "raw_hr", "raw_r")}
    assert roles == {"paper": "hme", "hhi_still": "hme", "hhi_finetuned": "hme", "hri_only": "hri_only",
                     "hhi_hri_dynamics": "hhi_hri", "raw_hr": "raw_hr", "raw_r": "raw_r"}
    assert load_variant(ROOT / "configs" / "paper.toml").data.dynamics_data == "hhi_then_hri"
    assert set(DYNAMICS_KEYS) == {"hhi", "hri", "both", "hhi_then_hri"}


def test_comparison_runs_fit_only_the_roles_asked_for(monkeypatch, tmp_path):
    """``ibg closed-loop --methods hme,raw_r`` fits Raw R alone, not Raw HR as well; given runs are not refitted."""
    import evaluation.evaluate as ev

    calls = []

    def derive(path, inp, out, **kw):
        calls.append((inp, Path(out).name))
        return out

    monkeypatch.setattr(ev, "derive_stage4_variant", derive)
    monkeypatch.setattr(ev, "load_run", lambda p: f"run at {p}")

    class Main:
        path = tmp_path / "main"

    by_role = {}
    got = ev.fit_comparison_runs(Main(), by_role, tmp_path, progress=False, roles=("raw_r",))
    assert calls == [("none", "raw_r")] and set(got) == {"raw_r"} and set(by_role) == {"raw_r"}
    calls.clear()
    got = ev.fit_comparison_runs(Main(), by_role, tmp_path, progress=False)      # default: both; raw_r is given
    assert calls == [("human_raw", "raw_hr")] and set(got) == {"raw_hr"}
