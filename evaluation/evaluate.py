"""``evaluate``: every method on the same held-out trials, under both open-loop protocols.

Runs: the first run given whose stage-4 input is ``dynamics`` (and whose dynamics were
fitted on human-human data, with or without fine-tuning on the HRI humans) is the paper's
method, ``hme`` (without one, the first run is
the method under study, named by its role: sweeps evaluate every variant this way). Other
runs are recognised by their variant: stage-4 input ``human_raw`` -> ``raw_hr``, ``none``
-> ``raw_r``; dynamics fitted on the human-robot data's human (``dynamics_data = "hri"``)
-> ``hri_only``, on both sources -> ``hhi_hri``; runs whose dynamics come from another source
than the main run's enter the HHI-versus-HRI comparison (``hhi_vs_hri``) under their
source's key (:data:`inference.trained.DYNAMICS_KEYS`). ``raw_hr`` and ``raw_r`` runs not given
are fitted here from the main run's *stored* training trials, sharing its frozen stages
1-3 (``REPORT/fitted/<name>/``), with the same stage-4 objective. The Gaussian model, the
ProMP and the floors are fitted on the same stored training trials (training and
validation: they select nothing). A run directory is self-contained: its training files
may be gone.

Test trials: every trial of ``--hri`` whose published split is not ``train`` (all of them
for the YuMi file), refused if any equals a training trial of the run (the run's stored
digests); ``synthetic`` draws fresh synthetic trials (another seed). ``--hhi``: the
human-human test trials (published ``test`` split where the file has one) for the human
MSPE.

:func:`evaluate` returns an :class:`Evaluation` (the metrics and every prediction), which
:mod:`evaluation.ppc` and :mod:`evaluation.report` consume without predicting again.
"""
from __future__ import annotations

import dataclasses
import json
import time
from dataclasses import dataclass
from pathlib import Path
from types import SimpleNamespace

import numpy as np

from inference.checkpoint import trial_digest
from inference.data import load_source, prepare_humans
from inference.run import derive_stage4_variant
from inference.trained import DYNAMICS_KEYS, TrainedRun, load_run
from recordings import InteractionDataset
from recordings.atomic import write_text
from recordings.errors import DataError

from . import metrics as M
from .baselines import ConstantVelocity, DTWGaussian, HoldLastPose, InteractionProMP
from .entrainment import entrainment
from .protocol import ProtocolSpec, anchors_for, predict_at_anchors, run_protocols

PAPER_NRMSD = {"hme": 0.16, "gaussian": 0.22, "raw_hr": 0.18, "raw_r": 0.20}
SCHEMA = "ibg.metrics/1"
MODEL_ROLES = ("hme", "raw_hr", "raw_r")


def load_test_trials(spec: str, v, *, run: TrainedRun | None = None, seed_offset: int = 10007, kind: str = "hri"):
    """The held-out trials of ``spec`` in the model's representation, and as loaded.

    Refused (naming ``--hri``) if any equals a training trial of ``run``.
    """
    if spec == "synthetic":
        ds = load_source("synthetic", kind, seed=v.seed + seed_offset, scale=max(v.data.synthetic_scale, 0.2))
    else:
        ds = load_source(spec, kind, seed=v.seed)
    has_split = any(r.split is not None for r in ds)
    keep = [r for r in ds if (r.split == "test" if has_split else True)]
    if not keep:
        raise DataError("no test trials (every trial is in the published train split)", source=spec)
    ds = InteractionDataset(keep, name=ds.name)
    if run is not None and kind == "hri":
        seen = set(run.manifest["training_digests"]["hri_robot"])
        overlap = [str(r.trial) for r in ds if "robot" in r.streams and trial_digest(r, "robot") in seen]
        if overlap:
            raise DataError(f"test trials {overlap} are also training trials of the run {run.path}; "
                            "evaluate on held-out trials (`ibg reproduce` holds a test split out for you)",
                            source=spec, field="--hri")
    return prepare_humans(ds, v), ds


def metrics_of(c, ranges) -> dict:
    """NRMSD (overall, per joint, step, trial) and the human MSPE of one method's predictions."""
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


class HumanOnly:
    """Stages 1-2 of a run on one human stream (the robot input held at its mean): the
    human's predicted future under the run's dynamics."""

    def __init__(self, run: TrainedRun, stream: str):
        self.p, self.stream = run.predictor(backend="numpy"), stream
        self.robot = np.asarray(run.norms["robot"].mean["robot"], float)
        self.name, self.samples = f"{run.role}:{stream}", False

    def reset(self, *, action=None, seed=0):
        self.p.reset(seed=seed)

    def observe(self, human, robot):
        self.p.observe(human, self.robot)

    def predict(self, horizon, *, samples=0):
        return {"robot": self.p.predict(horizon)["human"]}


def human_mspe(run: TrainedRun, trials, spec: ProtocolSpec, streams: tuple[str, ...] = ("human",)) -> dict:
    """Stages 1-2 alone on the given human streams of test trials (``("human", "partner")``
    for human-human trials): MSPE per step, ``{}`` when no trial is long enough or the run
    has no human dynamics (Raw HR, Raw R)."""
    if not run.chain("numpy").predicts_human:
        return {}
    preds, truths, gestures = [], [], []
    for rec in trials:
        for stream in streams:
            x = rec.streams[stream].astype(float)
            anchors = anchors_for(len(x), int(rec.active.sum()), spec)
            if not anchors:
                continue
            view = SimpleNamespace(streams={"human": x, "robot": np.zeros((len(x), 1))}, action=rec.action)
            preds.append(predict_at_anchors(HumanOnly(run, stream), view, anchors, spec.horizon)["robot"])
            truths.append(np.stack([x[a:a + spec.horizon] for a in anchors]))
            gestures += [rec.action] * len(anchors)
    if not preds:
        return {}
    return _mspe_entry(np.concatenate(preds), np.concatenate(truths), gestures)


def _mspe_entry(pred: np.ndarray, truth: np.ndarray, gestures: list) -> dict:
    """``mspe_mean``, ``mspe_per_step`` and ``per_gesture {gesture: mspe_mean}`` of ``(N, H, Dh)`` predictions."""
    ms = M.mspe(pred, truth)
    g = np.asarray(gestures, dtype=object)
    per = {str(a): M.mspe(pred[g == a], truth[g == a])["mean"] for a in dict.fromkeys(gestures)}
    return {"mspe_mean": ms["mean"], "mspe_per_step": ms["per_step"], "per_gesture": per, "predictions": int(len(pred))}


def hold_mspe(trials, spec: ProtocolSpec, streams: tuple[str, ...] = ("human",)) -> dict:
    """The floor of :func:`human_mspe`: the last observed frame held over the horizon, at the
    same anchors; the same entry (m^2)."""
    preds, truths, gestures = [], [], []
    for rec in trials:
        for stream in streams:
            x = rec.streams[stream].astype(float)
            for a in anchors_for(len(x), int(rec.active.sum()), spec):
                truths.append(x[a:a + spec.horizon])
                preds.append(np.repeat(x[a - 1][None], spec.horizon, 0))
                gestures.append(rec.action)
    return _mspe_entry(np.stack(preds), np.stack(truths), gestures) if preds else {}


def embedding_error(run: TrainedRun, trials, streams: tuple[str, ...] = ("human",)) -> dict:
    """Stage 1 alone: every complete window of the given human streams of ``trials`` encoded
    (q(z | x)'s mean) and decoded (p(x | z)'s mean); the squared Euclidean error of each
    joint point (m^2, the units of :func:`human_mspe`), averaged over points, frames and
    windows. ``{}`` when the trials have no complete window. How well the human embedding
    represents a data set bounds how well any dynamics on top of it can predict that set."""
    import torch

    from inference.data import window_tensor

    v, norm = run.variant, run.norms["human"]
    recs = [r.with_streams({"human": r.streams[s]}) for r in trials for s in streams]
    x = window_tensor(InteractionDataset(recs, name="embedding_error"), ("human",), norm, v.window, v.human_origin)
    if len(x) == 0 or x.shape[-1] != len(norm.std["human"]):
        return {}
    with torch.no_grad():
        err = (run.models.human.decode(run.models.human.encode(x)[0]) - x).numpy()
    d2 = (err * np.asarray(norm.std["human"], float)) ** 2
    return {"mse_mean": float(d2.reshape(*d2.shape[:2], -1, 3).sum(-1).mean()), "windows": int(len(x))}


@dataclass
class Setup:
    """The runs, methods and data every evaluation of a paper run shares."""

    main: TrainedRun
    by_role: dict
    methods: list
    train_trials: InteractionDataset
    ranges: np.ndarray
    tests: InteractionDataset
    fitted: dict
    members: list = dataclasses.field(default_factory=list)   #: average_runs: the runs acting as the main method
    loaded: list = dataclasses.field(default_factory=list)    #: every run given, in order (the main run among them)


def fit_comparison_runs(main: TrainedRun, by_role: dict, out: Path, *, progress: bool = True,
                        roles=("raw_hr", "raw_r"), calibrate: bool = True) -> dict:
    """Raw HR and Raw R (those of ``roles``) not given: fitted from ``main``'s stored trials (its
    stage 1-3, its stage-4 objective); returns ``{role: path}`` of the runs fitted here.

    ``calibrate``: where ``main`` holds a post-hoc calibration (``ibg calibrate``), each run fitted
    here is calibrated with the same options on its own validation trials (the same trials as
    ``main``'s), so that their predictives are compared on equal terms."""
    from .calibrate import ensure_calibrated, settings_of

    say = print if progress else (lambda *a, **k: None)
    fitted = {}
    like = main.path if calibrate and settings_of(main.path) is not None else None
    for role, inp in (("raw_hr", "human_raw"), ("raw_r", "none")):
        if role in roles and role not in by_role:
            say(f"fitting {role} (stage 4 with input {inp!r}) on the run's stored training trials ...")
            path = derive_stage4_variant(main.path, inp, out / "fitted" / role, name=role, progress=progress,
                                         workers="auto")          # an ensemble's members a core each
            if like is not None and ensure_calibrated(path, like=like, progress=progress):
                say(f"calibrated {role} as {main.path} is (RUN/calibration.json)")
            by_role[role] = load_run(path)
            fitted[role] = str(path)
    return fitted


def baselines(train) -> list:
    """The open-loop baselines, fitted: the paper's Gaussian (told the gesture), the ProMP
    (inferring it), and the floors."""
    return [b.fit(train) for b in (DTWGaussian(), InteractionProMP(), HoldLastPose(), ConstantVelocity())]


def load_runs(runs: list[str | Path]) -> tuple[list, TrainedRun, dict]:
    """The run directories loaded (in order), the main run (the first playing the paper's
    method, ``hme``, else the first) and ``{role: the first run of that role}``."""
    loaded = [load_run(r) for r in runs]
    if not loaded:
        raise DataError("no run given", field="RUN")
    main = next((r for r in loaded if r.role == "hme"), loaded[0])
    by_role: dict = {}
    for r in loaded:
        by_role.setdefault(r.role, r)
    return loaded, main, by_role


def setup(runs: list[str | Path], hri: str, out: Path, *, fit_missing: bool = True, progress: bool = True,
          average_runs: bool = False) -> Setup:
    """Load the runs, fit the missing stage-4 variants and the baselines, load the test trials.

    ``average_runs``: the runs of the main run's role act as one method under its name, the
    mean of their predictions with the mixture predictive (:class:`~inference.ensemble.EnsemblePredictor`);
    the human MSPE and the comparison runs stay the main run's."""
    say = print if progress else (lambda *a, **k: None)
    loaded, main, by_role = load_runs(runs)
    fitted = fit_comparison_runs(main, by_role, out, progress=progress) if fit_missing else {}
    members = averaged_members(loaded, main, hri) if average_runs else main.member_runs   # an ensemble run: its fits
    tests, _ = load_test_trials(hri, main.variant, run=main)
    train_trials = main.training_trials()
    ranges = main.joint_ranges

    def predictor(run):
        if run is not main or len(members) == 1:
            return run.predictor()
        from inference.ensemble import ensemble_of_runs

        ens = ensemble_of_runs(members, predictor=lambda r: r.predictor())
        if not average_runs and ens.predictive == "centred":     # the run's own ensemble: its own calibration too
            ens.calibration = main.ensemble_calibration
        return ens

    methods = [predictor(by_role[role]) for role in MODEL_ROLES if role in by_role]
    if main.role not in MODEL_ROLES:
        methods.insert(0, predictor(main))
    say(f"fitting baselines on {len(train_trials)} stored training trials ...")
    methods += baselines(train_trials)
    return Setup(main, by_role, methods, train_trials, ranges, tests, fitted, members if len(members) > 1 else [],
                 loaded)


def averaged_members(loaded: list, main: TrainedRun, hri: str) -> list:
    """``--average-runs``: the runs of ``main``'s role whose stages 1-2 were fitted on the same
    source (``data.dynamics_data``; ``main`` first), at least two; the test trials of ``hri``
    are refused if any is a training trial of any of them."""
    same = [r for r in loaded if r.role == main.role and r.variant.data.dynamics_data == main.variant.data.dynamics_data]
    members = [m for r in same for m in r.member_runs]   # ensemble runs: their fits
    if len(members) < 2:
        raise DataError(f"--average-runs needs at least 2 runs of the {main.role} role with dynamics fitted on "
                        f"{main.variant.data.dynamics_data!r}, got {len(members)}", field="--average-runs")
    for r in members[1:]:
        load_test_trials(hri, r.variant, run=r)
    return members


def main_dynamics_key(main: TrainedRun) -> str:
    """The ``hhi_vs_hri`` key of the run under study: ``hri_dynamics`` for a
    ``configs/hri_only.toml`` run, ``both_dynamics`` for dynamics fitted on both sources at
    once, else ``hhi_dynamics`` (the paper's method, whatever its dynamics were fine-tuned on;
    ``hhi_vs_hri.source`` says)."""
    return {"hri_only": "hri_dynamics", "hhi_hri": "both_dynamics"}.get(main.role, "hhi_dynamics")


def comparison_runs(loaded: list, main: TrainedRun) -> dict:
    """``{hhi_vs_hri key: run}`` of the runs given beside ``main`` whose human dynamics come
    from another source than ``main``'s (the first of each source; Raw HR / Raw R runs have
    no human dynamics and are left out)."""
    src = main.variant.data.dynamics_data
    out: dict = {}
    for r in loaded:
        s = r.variant.data.dynamics_data
        if r is main or s == src or r.role in ("raw_hr", "raw_r"):
            continue
        out.setdefault(DYNAMICS_KEYS[s], r)
    return out


def ensemble_entry(st: Setup) -> dict:
    """``{role: K, "runs": [...], "note"}`` of a setup whose main method averages K runs."""
    from inference.ensemble import EnsemblePredictor

    ens = next((m for m in st.methods if isinstance(m, EnsemblePredictor) and m.name == st.main.role), None)
    predictive = getattr(ens, "predictive", "mixture")
    calibration = ("the ensemble's own (RUN/calibration_ensemble.json)" if getattr(ens, "calibration", None) is not None
                   else "each member's own, where it holds one")
    return {st.main.role: len(st.members), "runs": [str(r.path) for r in st.members], "predictive": predictive,
            "calibration": calibration,
            "note": f"{st.main.role} is the mean of these runs' predictions, its predictive "
                    + ("their draws centred on that mean" if predictive == "centred" else "their mixture")
                    + " (inference.ensemble)"}


@dataclass
class Evaluation:
    """What :func:`evaluate` computed: the metrics (``metrics.json``) and every prediction."""

    metrics: dict
    collected: dict            # {protocol: {method: Collected}}
    setup: Setup
    spec: ProtocolSpec
    scores: dict               # entrainment factor scores per trial


def evaluate_setup(st: Setup, spec: ProtocolSpec, *, hri: str, hhi: str | None = None,
                   progress: bool = True) -> Evaluation:
    """Run both protocols for every method; compute every number of ``metrics.json``."""
    t0 = time.perf_counter()
    say = print if progress else (lambda *a, **k: None)
    main, by_role, methods, tests, ranges = st.main, st.by_role, st.methods, st.tests, st.ranges
    v = main.variant
    say(f"evaluating {len(methods)} methods on {len(tests)} test trials ...")
    res = run_protocols(methods, list(tests), spec,
                        progress=(lambda k, r: say(f"  trial {k + 1}/{len(tests)}: {r.trial} ({r.action})"))
                        if progress else None)
    result = {"schema": SCHEMA, "methods": {}, "paper": {"nrmsd_mean": PAPER_NRMSD,
                                                        "note": "Buetepage et al. 2020, robot test data"}}
    for m in methods:
        entry = metrics_of(res["anchors"][m.name], ranges)
        entry["paper_blocks"] = metrics_of(res["paper_blocks"][m.name], ranges)
        entry["told_gesture"] = bool(m.told_gesture)
        cov = res["anchors"][m.name].coverage()
        if cov:
            entry.update({k: v_["overall"] for k, v_ in cov.items()})
            entry["coverage"] = cov
        sc = res["anchors"][m.name].scores()
        if sc:
            entry.update(sc)
        if res["anchors"][m.name].calibrated:
            entry["calibrated"] = True
            raw_cov = res["anchors"][m.name].coverage(raw=True)
            entry["raw"] = {**{k: v_["overall"] for k, v_ in raw_cov.items()}, "coverage": raw_cov,
                            **res["anchors"][m.name].scores(raw=True)}
        result["methods"][m.name] = entry
    pair = ("human", "partner")
    hh = list(load_test_trials(hhi, v, kind="hhi")[0]) if hhi else None
    # the run under study is reported as hhi_dynamics (the key kept from before its dynamics were fine-tuned),
    # runs of other sources beside it under their source's key
    main_key = main_dynamics_key(main)
    comparison = {"hhi_dynamics": None, "hri_dynamics": None, "source": v.data.dynamics_data}

    def transfer_entry(run) -> dict:
        e = {"hri_test": human_mspe(run, tests, spec)}
        if hh:
            e["hhi_test"] = human_mspe(run, hh, spec, pair)
        for test, trials, streams in (("hri_test", tests, ("human",)), ("hhi_test", hh, pair)):
            if e.get(test):                  # a run with human dynamics (not Raw HR / Raw R)
                e[test]["embedding_mse"] = embedding_error(run, trials, streams).get("mse_mean")
        return e

    comparison[main_key] = transfer_entry(main)
    if hh:
        result["methods"][main.role]["mspe_hhi_per_step"] = comparison[main_key]["hhi_test"].get("mspe_per_step")
    for key, run in comparison_runs(st.loaded or [main], main).items():   # e.g. configs/hri_only.toml runs given
        comparison[key] = transfer_entry(run)
        comparison[key]["source"] = run.variant.data.dynamics_data
    comparison["hold_last_frame"] = {"hri_test": hold_mspe(tests, spec), **({"hhi_test": hold_mspe(hh, spec, pair)}
                                                                           if hh else {})}
    if comparison["hri_dynamics"] is None:
        comparison["note"] = "pass a run of configs/hri_only.toml to compare with dynamics fitted on HRI humans"
    result["hhi_vs_hri"] = comparison
    ent = entrainment(main, tests)
    scores = ent.pop("_scores")
    result["entrainment"] = ent
    result["test_trials"] = {"source": hri, "trials": [str(r.trial) for r in tests],
                             "actions": [r.action for r in tests], "count": len(tests)}
    result["data"] = {"hri_test": hri, "hhi_test": hhi, "training_hri": v.data.hri, "training_hhi": v.data.hhi,
                      "training_trials": len(st.train_trials), "joint_ranges_rad": ranges.tolist(),
                      "human_units": "m (shoulder frame, arm scaled causally to the variant's reference)"
                      if v.data.scale_arm else "m"}
    result["runs"] = {role: str(r.path) for role, r in by_role.items()}
    result["runs_fitted_here"] = st.fitted
    result["protocols"] = {"anchors": {"every": spec.every, "horizon": spec.horizon, "start": spec.start,
                                       "samples": spec.samples},
                           "paper_blocks": {"observe": spec.observe, "predict": spec.predict}}
    result["seconds"] = round(time.perf_counter() - t0, 1)
    return Evaluation(result, res, st, spec, scores)


def evaluate(runs: list[str | Path], hri: str, out: str | Path, *, hhi: str | None = None,
             spec: ProtocolSpec = ProtocolSpec(), fit_missing: bool = True, figures: bool = True,
             progress: bool = True, average_runs: bool = False) -> Evaluation:
    """Evaluate and write ``out/metrics.json``, ``out/table.md`` and the figures."""
    from .report import write_figures, write_table

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    st = setup(runs, hri, out, fit_missing=fit_missing, progress=progress, average_runs=average_runs)
    ev = evaluate_setup(st, spec, hri=hri, hhi=hhi, progress=progress)
    if st.members:
        ev.metrics["ensemble"] = ensemble_entry(st)
    write_text(out / "table.md", write_table(ev.metrics))
    if figures:
        ev.metrics["figures"] = write_figures(out, ev)
    write_text(out / "metrics.json", json.dumps(ev.metrics, indent=1))
    return ev
