"""``ibg reproduce``'s order of work: hold out, train, calibrate each run, evaluate (the fits and the
evaluation themselves are tested in their own modules; here they are recorded, not run)."""
from __future__ import annotations

import json
from types import SimpleNamespace

import evaluation.reproduce as rp
from recordings import InteractionDataset, save_hri
from recordings.synthetic import synth_human_robot


def _wire(monkeypatch, calls):
    monkeypatch.setattr(rp, "train_run", lambda v, run, **kw: calls.append(("train", v.name, run.name)))
    monkeypatch.setattr(rp, "ensure_calibrated",
                        lambda run, **kw: calls.append(("calibrate", run.name)) or True)

    def evaluate(runs, test, out, **kw):
        calls.append(("evaluate", [r.name for r in runs]))
        return SimpleNamespace(metrics={"methods": {}})

    monkeypatch.setattr(rp, "evaluate", evaluate)


def test_reproduce_calibrates_each_run_before_the_evaluation(tmp_path, monkeypatch):
    hri = save_hri(InteractionDataset(list(synth_human_robot(seed=5, scale=0.25))), tmp_path / "hri.npz")
    hhi = tmp_path / "hhi.npz"
    hhi.write_bytes(b"")          # only its existence is checked before the (recorded) training
    calls = []
    _wire(monkeypatch, calls)
    res = rp.reproduce(tmp_path / "out", hri=hri, hhi=hhi, progress=False)
    assert calls == [("train", "paper", "paper"), ("calibrate", "paper"), ("train", "hri_only", "hri_only"),
                     ("calibrate", "hri_only"), ("evaluate", ["paper", "hri_only"])]
    assert res["reproduce"]["calibrated"] is True
    assert {"calibrate_paper_s", "calibrate_hri_only_s"} <= set(res["reproduce"]["timings"])
    assert json.loads((tmp_path / "out" / "report" / "metrics.json").read_text())["reproduce"]["calibrated"]
    calls.clear()
    res = rp.reproduce(tmp_path / "out2", hri=hri, hhi=hhi, calibrate=False, progress=False)
    assert [c[0] for c in calls] == ["train", "train", "evaluate"] and res["reproduce"]["calibrated"] is False
