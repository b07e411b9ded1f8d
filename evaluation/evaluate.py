"""``evaluate``: every method on the same held-out trials, under both protocols.

Runs: the first run given whose stage-4 input is ``dynamics`` (and whose dynamics were
fitted on human-human data) is the paper's method, ``hme`` (without one, the first run is
the method under study, named by its role: sweeps evaluate every variant this way). Other runs are recognised by
their variant: stage-4 input ``human_raw`` -> ``raw_hr``, ``none`` -> ``raw_r``; dynamics
fitted on the human-robot data's human (``dynamics_data = "hri"``) -> ``hri_only`` (the
HHI-versus-HRI comparison). ``raw_hr`` and ``raw_r`` runs not given are fitted here, on
the training data recorded in the paper run's config, sharing its frozen stages 1-3
(``REPORT/fitted/<name>/``). The Gaussian model, the ProMP and the floors are fitted on
the same training trials (training and validation trials: they select nothing).

Test trials: every trial of ``--hri`` whose published split is not ``train`` (all of them
for the YuMi file), refused if any equals a training trial of the run; ``synthetic``
draws fresh synthetic trials (another seed). ``--hhi``: the human-human test trials
(published ``test`` split where the file has one) for the human MSPE.
"""
from __future__ import annotations

import hashlib
import json
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from inference.data import load_source, prepare_humans
from inference.run import derive_stage4_variant, load_run_data
from inference.staged import load_models
from recordings import InteractionDataset
from recordings.atomic import write_text
from recordings.errors import DataError

from . import metrics as M
from .baselines import ConstantVelocity, DTWGaussian, HoldLastPose, InteractionProMP
from .entrainment import entrainment
from .generation import Generator, human_human_predictions
from .protocol import BaselineMethod, ModelMethod, ProtocolSpec, anchors_for, run_protocols

PAPER_NRMSD = {"hme": 0.16, "gaussian": 0.22, "raw_hr": 0.18, "raw_r": 0.20}
SCHEMA = "ibg.metrics/1"


@dataclass
class LoadedRun:
    path: Path
    role: str
    variant: object
    models: object
    norms: dict

    @property
    def generator(self) -> Generator:
        return Generator(self.models, self.variant, self.norms)


def _role(v) -> str:
    if v.data.dynamics_data == "hri":
        return "hri_only"
    return {"dynamics": "hme", "human_raw": "raw_hr", "none": "raw_r"}[v.model.stage4_input]


def load_run(path: str | Path) -> LoadedRun:
    path = Path(path)
    if not (path / "config.toml").exists():
        raise DataError("not a run directory (no config.toml); make one with `ibg train`", source=str(path))
    v, models, norms = load_models(path)
    return LoadedRun(path, _role(v), v, models, norms)


def _fingerprint(rec) -> str:
    """A digest of a trial's whole robot stream: equal digests, equal trials."""
    return hashlib.sha256(np.ascontiguousarray(rec.streams["robot"], np.float32).tobytes()).hexdigest()


def load_test_trials(spec: str, v, *, train_raw=None, seed_offset: int = 10007, kind: str = "hri"):
    """The held-out trials of ``spec`` in the model's representation (see the module doc)."""
    if spec == "synthetic":
        ds = load_source("synthetic", kind, seed=v.seed + seed_offset, scale=max(v.data.synthetic_scale, 0.2))
    else:
        ds = load_source(spec, kind, seed=v.seed)
    has_split = any(r.split is not None for r in ds)
    keep = [r for r in ds if (r.split == "test" if has_split else True)]
    if not keep:
        raise DataError("no test trials (every trial is in the published train split)", source=spec)
    ds = InteractionDataset(keep, name=ds.name)
    if train_raw is not None and kind == "hri":
        seen = {_fingerprint(r) for r in train_raw if "robot" in r.streams}
        overlap = [str(r.trial) for r in ds if "robot" in r.streams and _fingerprint(r) in seen]
        if overlap:
            raise DataError(f"test trials {overlap} are also training trials of the run (its config's data.hri); "
                            "evaluate on held-out trials (`ibg reproduce` holds a test split out for you)",
                            source=spec, field="--hri")
    return prepare_humans(ds, v), ds


def _metrics_of(c, ranges) -> dict:
    err2 = c.cat("robot_err2")
    if err2 is None:
        return {}
    mask = c.cat("robot_mask")
    n = M.nrmsd(err2, ranges, mask)
    out = {"nrmsd_mean": n["mean"], "nrmsd_per_joint": n["per_joint"], "nrmsd_per_step": n["per_step"],
           "nrmsd_paper_formula_mean": n["paper_formula_mean"], "predictions": int(err2.shape[0])}
    trials = [t for t, _ in c.index]
    per_trial = {}
    for t in dict.fromkeys(trials):
        rows = np.array([tr == t for tr in trials])
        per_trial[t] = M.nrmsd(err2[rows], ranges, mask[rows])["mean"]
    out["nrmsd_per_trial"] = per_trial
    if c.human_pred:
        ms = M.mspe(c.cat("human_pred"), c.cat("human_true"), c.cat("human_mask"))
        out["mspe_per_step"] = ms["per_step"]
        out["mspe_mean"] = ms["mean"]
    return out


def human_mspe(run: LoadedRun, trials, spec: ProtocolSpec, streams: tuple[str, ...] = ("human",)) -> dict:
    """Stages 1-2 alone on the given human streams of test trials (``("human", "partner")``
    for human-human trials): MSPE per step, ``{}`` when no trial is long enough."""
    preds, truths = [], []
    for rec in trials:
        for stream in streams:
            x = rec.streams[stream].astype(float)
            anchors = anchors_for(len(x), int(rec.active.sum()), spec)
            if not anchors:
                continue
            preds.append(human_human_predictions(run.models, run.variant, run.norms["human"], x, anchors,
                                                 spec.horizon))
            truths.append(np.stack([x[a:a + spec.horizon] for a in anchors]))
    if not preds:
        return {}
    ms = M.mspe(np.concatenate(preds), np.concatenate(truths))
    return {"mspe_mean": ms["mean"], "mspe_per_step": ms["per_step"], "predictions": int(sum(len(p) for p in preds))}


@dataclass
class Setup:
    """The runs, methods and data every evaluation of a paper run shares."""

    main: LoadedRun
    by_role: dict
    methods: list
    train_trials: InteractionDataset
    ranges: np.ndarray
    tests: InteractionDataset
    fitted: dict


def setup(runs: list[str | Path], hri: str, out: Path, *, fit_missing: bool = True, progress: bool = True) -> Setup:
    """Load the runs, fit the missing stage-4 variants and the baselines, load the test trials."""
    say = print if progress else (lambda *a, **k: None)
    loaded = [load_run(r) for r in runs]
    if not loaded:
        raise DataError("no run given", field="RUN")
    # the paper's method if given; otherwise the first run is the method under study (sweeps)
    main = next((r for r in loaded if r.role == "hme"), loaded[0])
    v = main.variant
    by_role = {}
    for r in loaded:
        by_role.setdefault(r.role, r)
    data, hri_raw = load_run_data(v)
    train_trials = InteractionDataset(list(data.hri_train) + list(data.hri_val), name="training trials")
    fitted = {}
    for role, inp in (("raw_hr", "human_raw"), ("raw_r", "none")):
        if role not in by_role and fit_missing:
            say(f"fitting {role} (stage 4 with input {inp!r}) on the run's training data ...")
            path = derive_stage4_variant(main.path, inp, out / "fitted" / role, name=role, progress=progress,
                                         data=data)
            by_role[role] = load_run(path)
            fitted[role] = str(path)
    tests, _ = load_test_trials(hri, v, train_raw=hri_raw)
    ranges = M.joint_ranges(train_trials)
    methods = [ModelMethod(role, by_role[role].generator) for role in ("hme", "raw_hr", "raw_r") if role in by_role]
    if main.role not in ("hme", "raw_hr", "raw_r"):
        methods.insert(0, ModelMethod(main.role, main.generator))
    say(f"fitting baselines on {len(train_trials)} training trials ...")
    for b in (DTWGaussian(), InteractionProMP(), HoldLastPose(), ConstantVelocity()):
        methods.append(BaselineMethod(b.fit(train_trials)))
    return Setup(main, by_role, methods, train_trials, ranges, tests, fitted)


def evaluate(runs: list[str | Path], hri: str, out: str | Path, *, hhi: str | None = None,
             spec: ProtocolSpec = ProtocolSpec(), fit_missing: bool = True, figures: bool = True,
             progress: bool = True) -> dict:
    """Evaluate and write ``out/metrics.json``, ``out/table.md`` and the figures; returns the metrics."""
    t0 = time.perf_counter()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    say = print if progress else (lambda *a, **k: None)
    st = setup(runs, hri, out, fit_missing=fit_missing, progress=progress)
    main, by_role, methods, train_trials, ranges, tests, fitted = (st.main, st.by_role, st.methods, st.train_trials,
                                                                    st.ranges, st.tests, st.fitted)
    v = main.variant
    say(f"evaluating {len(methods)} methods on {len(tests)} test trials ...")
    res = run_protocols(methods, list(tests), spec,
                        progress=(lambda k, r: say(f"  trial {k + 1}/{len(tests)}: {r.trial} ({r.action})"))
                        if progress else None)
    result = {"schema": SCHEMA, "methods": {}, "paper": {"nrmsd_mean": PAPER_NRMSD,
                                                        "note": "Buetepage et al. 2020, robot test data"}}
    for m in methods:
        entry = _metrics_of(res["anchors"][m.name], ranges)
        entry["paper_blocks"] = _metrics_of(res["paper_blocks"][m.name], ranges)
        cov = res["anchors"][m.name].coverage()
        if cov:
            entry.update({k: v_["overall"] for k, v_ in cov.items()})
            entry["coverage"] = cov
        result["methods"][m.name] = entry
    # humans: HHI test trials and the human of the HRI test trials, stages 1-2
    pair = ("human", "partner")
    hh = list(load_test_trials(hhi, v, kind="hhi")[0]) if hhi else None
    comparison = {"hhi_dynamics": {"hri_test": human_mspe(main, tests, spec)}}
    if hh:
        comparison["hhi_dynamics"]["hhi_test"] = human_mspe(main, hh, spec, pair)
        result["methods"][main.role]["mspe_hhi_per_step"] = comparison["hhi_dynamics"]["hhi_test"].get("mspe_per_step")
    if "hri_only" in by_role:
        other = by_role["hri_only"]
        comparison["hri_dynamics"] = {"hri_test": human_mspe(other, tests, spec)}
        if hh:
            comparison["hri_dynamics"]["hhi_test"] = human_mspe(other, hh, spec, pair)
    else:
        comparison["hri_dynamics"] = None
        comparison["note"] = "pass a run of configs/hri_only.toml to compare with dynamics fitted on HRI humans"
    result["hhi_vs_hri"] = comparison
    ent = entrainment(main.generator, tests)
    scores = ent.pop("_scores")
    result["entrainment"] = ent
    result["test_trials"] = {"source": hri, "trials": [str(r.trial) for r in tests],
                             "actions": [r.action for r in tests], "count": len(tests)}
    result["data"] = {"hri_test": hri, "hhi_test": hhi, "training_hri": v.data.hri, "training_hhi": v.data.hhi,
                      "training_trials": len(train_trials), "joint_ranges_rad": ranges.tolist(),
                      "human_units": "m (shoulder frame, arm scaled to the variant's reference)" if v.data.scale_arm
                      else "m"}
    result["runs"] = {role: str(r.path) for role, r in by_role.items()}
    result["runs_fitted_here"] = fitted
    result["protocols"] = {"anchors": {"every": spec.every, "horizon": spec.horizon, "start": spec.start,
                                       "samples": spec.samples},
                           "paper_blocks": {"observe": spec.observe, "predict": spec.predict}}
    result["seconds"] = round(time.perf_counter() - t0, 1)
    from .report import write_figures, write_table

    write_text(out / "table.md", write_table(result))
    if figures:
        result["figures"] = write_figures(out, result, res, tests, scores, by_role, methods, spec)
    write_text(out / "metrics.json", json.dumps(result, indent=1))
    return result
