"""``ibg calibrate RUN``: fit a run's post-hoc spread calibration on its validation trials.

The run's own predictor (no calibration) predicts the robot at anchors of the validation
trials stored in the run (``RUN/hri_val.npz``: training trials held out from every
parameter update), with ``samples`` posterior-predictive draws per anchor; by default
(``method="residual"``) a smooth Gaussian error model around the samples' mean, correlated
over the horizon, is fitted to the errors of that mean (:func:`inference.calibration.fit_residual`;
chosen on validation: as well covered as ``scale`` and as smooth as real motion); with
``method="scale"`` per-step, per-joint spread scales are moment-matched to them
(:func:`inference.calibration.fit_spread`). With ``heteroscedastic`` the residual error model is
scaled, future by future and joint by joint, by a power of the model's own spread (fitted with it by
likelihood on the same validation futures; 0 where the spread says nothing). Written to
``RUN/calibration.json``.
From then on :meth:`inference.trained.TrainedRun.predictor` applies it, so ``ibg
evaluate``, ``ibg ppc`` and ``ibg interact`` report the calibrated predictive (and, in
``metrics.json`` / ``calibration.json``, the model's own under ``raw``). The test
trials are never read.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from inference.calibration import CALIBRATIONS, fit_residual, fit_spread
from inference.checkpoint import RunError
from inference.crossfit import (FOLD_FRACTION, calibration_fold, calibration_fold_k, calibration_folds,
                                ensemble_fold_trials, needs_fold)
from inference.trained import load_run

from .protocol import ProtocolSpec, run_protocols

#: the default of ``calibrate_run(heteroscedastic=None)`` and ``ibg calibrate``: the residual error model
#: scaled, future by future, by a fitted power of the model's own spread (docs/evaluation.md
#: "Wider where the model is unsure": chosen on validation splits open loop) ...
HETEROSCEDASTIC = True
#: ... and for the closed loop's calibration (``collect``, ``ibg calibrate --loop``), where it was not
#: better on the same splits (the loop's errors are where the robot drove itself, which the model's
#: spread does not know)
HETEROSCEDASTIC_LOOP = False
#: ... and ``step_quantiles``: each horizon step's deviations mapped onto the validation errors' quantiles
#: at that step (inference.calibration.fit_residual; docs/evaluation.md "Every step its own quantiles": chosen
#: on validation splits open loop) ...
STEP_QUANTILES = True
#: ... and for the closed loop's calibration, where it was not measured
STEP_QUANTILES_LOOP = False
#: ... and ``pool_members``: an ensemble's members share one error model fitted on all their validation futures
#: (each member's on its own validation trials, four times the futures of one); measured on validation splits and
#: not adopted: no effect on coverage or CRPS (docs/evaluation.md "The members' calibration futures pooled") ...
POOL_MEMBERS = False
#: ... and for the closed loop's calibration, where it was not measured
POOL_MEMBERS_LOOP = False
#: ... and ``ensemble``: an ensemble run whose predictive is centred on the members' mean is also calibrated on the
#: errors of that mean (RUN/calibration_ensemble.json), on trials held out of every member's stage 4 (a fold
#: ensemble, inference.crossfit.ensemble_fold; or the ``hri`` trials): chosen on validation splits open loop
#: (docs/evaluation.md "Calibrated on the ensemble's own errors") ...
ENSEMBLE = True
#: ... and for the closed loop's calibration, where it was not measured
ENSEMBLE_LOOP = False


def calibrate_run(run: str | Path, *, hri: str | None = None, method: str = "residual", samples: int = 50,
                  every: int = 5, smooth: int = 1, seed: int = 0, progress: bool = True, collect=None,
                  heteroscedastic: bool | None = None, step_quantiles: bool | None = None,
                  pool_members: bool | None = None, folds: int = 1, ensemble: bool | None = None):
    """Fit and store ``RUN/calibration.json``; returns the calibration.

    ``hri``: trials to calibrate on instead of the stored validation trials (a path or
    ``"synthetic"``; refused where they are training trials of the run). Never the trials
    the calibrated predictive is then judged on. ``collect``: calibrate the closed loop's
    predictive instead (``RUN/calibration_loop.json``) on what ``collect(run, trials, spec,
    report)`` gathers -- :func:`simulation.predictive.loop_probes`, handed in by ``ibg
    calibrate --loop``, since evaluation does not import the simulator: the run drives the
    simulated robot over the trials from both starts (its ``[loop]`` execution, mean
    commands) and its futures are drawn from the loop's own state every ``every`` frames,
    scored against the recorded robot. The
    stored validation trials are kept in the run's human representation, which the loop's
    online representation leaves as it is (shoulder frame and arm scale are already applied);
    ``hri`` trials enter the loop as recorded. An ensemble run (``members = K``): every member
    is calibrated on its own validation trials (member 0's calibration is returned); with
    ``pool_members`` (default :data:`POOL_MEMBERS`, :data:`POOL_MEMBERS_LOOP` with ``collect``) one error
    model is fitted on every member's futures together (each member's errors on its own validation
    trials: K times the futures for one shared model) and stored in every member. A fit that holds no validation
    trials (``data.val_fraction = 0``) and no ``hri`` is cross-fitted (:mod:`inference.crossfit`): one fold
    holding out 20 % of its trials (``folds = 1``) or ``folds`` folds that hold every trial out once.
    ``ensemble`` (default :data:`ENSEMBLE`, :data:`ENSEMBLE_LOOP` with ``collect``; only for an ensemble run whose
    ``members_predictive`` is ``"centred"``): after the members, the ensemble's centred predictive is calibrated on
    its own mean's errors (:func:`calibrate_ensemble`)."""
    if samples < 2:
        raise ValueError(f"samples must be >= 2 to calibrate a spread, got {samples}")
    if method not in CALIBRATIONS:
        raise ValueError(f"method must be one of {sorted(CALIBRATIONS)}, got {method!r}")
    if method == "scale" and (heteroscedastic or step_quantiles):
        raise ValueError("--heteroscedastic and --step-quantiles shape the residual error model; --method scale has "
                         "none (use --method residual, or leave them unset)")
    say = print if progress else (lambda *a, **k: None)
    loop = collect is not None
    if heteroscedastic is None:
        heteroscedastic = HETEROSCEDASTIC_LOOP if loop else HETEROSCEDASTIC
    if step_quantiles is None:
        step_quantiles = STEP_QUANTILES_LOOP if loop else STEP_QUANTILES
    tr = load_run(run)
    if pool_members is None:
        pool_members = POOL_MEMBERS_LOOP if loop else POOL_MEMBERS
    if int(folds) < 1:
        raise ValueError(f"folds must be >= 1, got {folds}")
    gather = dict(hri=hri, samples=samples, every=every, seed=seed, progress=progress, collect=collect, say=say,
                  folds=int(folds))
    fit = dict(method=method, smooth=smooth, loop=loop, say=say, heteroscedastic=heteroscedastic,
               step_quantiles=step_quantiles)
    members = tr.member_runs if tr.is_ensemble else [tr]
    if hri is None:             # members fitted on all their trials: cross-fitted (inference.crossfit), folds at once
        _folds([m for m in members if needs_fold(m.path)], folds=folds, progress=progress, say=say)

    def futures(i, m):          # member m's futures on its own validation trials
        if len(members) > 1:
            say(f"member {i + 1} of {len(members)}: {m.path}")
        return _collect(m, **gather)

    asked = ensemble
    if ensemble is None:
        ensemble = (ENSEMBLE_LOOP if loop else ENSEMBLE) and method == "residual"
    if ensemble and loop:
        raise ValueError("the ensemble's own calibration (--ensemble) is fitted open loop only; with --loop use "
                         "--no-ensemble")
    if not (pool_members and len(members) > 1):      # each its own error model; member 0's is returned
        cal = [_fit_and_save(m, *futures(i, m), **fit) for i, m in enumerate(members)][0]
    else:
        gathered = [futures(i, m) for i, m in enumerate(members)]
        args, info = _pooled([g[0] for g in gathered], [g[1] for g in gathered], [m.path for m in members])
        cal = _fit_and_save(members[0], args, info, **fit)
        for m in members[1:]:       # the same model in every member
            say(f"wrote {cal.save(m.path, loop=loop)} (the pooled calibration)")
    if ensemble and ensemble_eligible(tr):
        if asked is None and hri is None and not ensemble_fold_trials(tr.path)[1]:   # the default, where it cannot
            say("the ensemble's own calibration skipped: the run's trials are too few to hold some out of every "
                "member (the members' calibrations apply)")
            return cal
        calibrate_ensemble(tr, hri=hri, samples=samples, every=every, seed=seed, progress=progress, method=method,
                           heteroscedastic=heteroscedastic, step_quantiles=step_quantiles)
    return cal


def ensemble_eligible(tr) -> bool:
    """Whether the trained run ``tr`` is an ensemble whose predictive is centred on its members' mean (the predictive
    :func:`calibrate_ensemble` calibrates)."""
    return bool(tr.is_ensemble) and getattr(tr.variant, "members_predictive", "mixture") == "centred"


def calibrate_ensemble(tr, *, hri: str | None = None, samples: int = 50, every: int = 5, seed: int = 0,
                       progress: bool = True, method: str = "residual", heteroscedastic: bool = HETEROSCEDASTIC,
                       step_quantiles: bool = STEP_QUANTILES):
    """Fit and store ``RUN/calibration_ensemble.json`` for the ensemble run ``tr`` (:func:`ensemble_eligible`): the
    residual error model of :func:`inference.calibration.fit_residual` fitted on the errors of the ensemble's mean,
    its draws the members' raw draws centred on that mean (``samples`` in all), at anchors every ``every`` frames of
    trials no member's stage 4 saw -- the ``hri`` trials, else the fold ensemble's held-out trials
    (:func:`inference.crossfit.ensemble_fold`, its members refitted in worker processes where complete folds are not
    there to reuse). Returns the calibration."""
    from inference.calibration import save_ensemble_calibration
    from inference.crossfit import ensemble_fold, ensemble_fold_dirs
    from inference.ensemble import ensemble_of_runs

    if method != "residual":
        raise ValueError(f"the ensemble's calibration is a residual error model; method {method!r} has none "
                         "(use --method residual, or --no-ensemble)")
    if not ensemble_eligible(tr):
        raise ValueError(f"{tr.path}: not an ensemble run whose predictive is centred on its members' mean "
                         "(members > 1, members_predictive = \"centred\")")
    say = print if progress else (lambda *a, **k: None)
    if hri is not None:
        from .evaluate import load_test_trials
        rep, _ = load_test_trials(hri, tr.variant, run=tr, seed_offset=20011)
        runs, trials = tr.member_runs, list(rep)
        where, source = f"the ensemble's errors on the trials of {hri}", str(hri)
    else:
        K = len(tr.member_runs)
        _, trials, _ = ensemble_fold_trials(tr.path)
        if not trials:
            raise RunError(f"the run's trials are too few to hold some of each gesture out of every member for the "
                           "ensemble's calibration; name held-out trials with --hri, or --no-ensemble",
                           source=str(tr.path / "hri_train.npz"))
        say(f"the ensemble's calibration: {K} fold members, stage 4 refitted without {len(trials)} trials held out "
            f"of every member ({FOLD_FRACTION:.0%})")
        calls = [(tr.path, i) for i in range(K)]
        _in_workers(ensemble_fold, calls, progress=progress, say=say, what="fold member")
        dirs = [ensemble_fold(*c, progress=False) for c in calls]       # built above: reused
        runs = [load_run(d) for d in dirs]
        where = (f"the fold ensemble's errors on the trials it held out ({', '.join(map(str, ensemble_fold_dirs(tr.path)))}"
                 f": every member's stages 1-3, stage 4 refitted on the other {1 - FOLD_FRACTION:.0%})")
        source = str(dirs[0] / "hri_val.npz")
    pred = ensemble_of_runs(runs, predictor=lambda r: r.predictor(calibration=None), name=tr.role)
    args, info = _futures(tr, trials, where, source, samples=samples, every=every, seed=seed, progress=progress,
                          collect=None, say=say, pred=pred)
    cal = fit_residual(*args, info={**info, "ensemble": len(runs), "members_predictive": "centred"},
                       heteroscedastic=heteroscedastic, step_quantiles=step_quantiles)
    path = save_ensemble_calibration(cal, tr.path)
    sd = np.sqrt(np.einsum("jhk,jhk->jh", cal.chol, cal.chol))
    say(f"wrote {path}: the ensemble mean's error model, std step 1 {sd[:, 0].mean():.3f} rad, step {sd.shape[1]} "
        f"{sd[:, -1].mean():.3f} rad (mean over joints)")
    return cal


def settings_of(run: str | Path, *, loop: bool = False) -> dict | None:
    """The :func:`calibrate_run` options that fitted ``RUN/calibration.json`` (``loop``:
    ``calibration_loop.json``), read back from the file, or None where the run holds none:
    ``method``, ``samples``, ``every``, ``seed``, ``hri`` (None: the run's validation trials),
    and for ``residual`` ``heteroscedastic``, ``step_quantiles``, ``pool_members``, ``folds``; for ``scale``
    ``smooth``."""
    from inference.calibration import read_calibration_file
    d = read_calibration_file(run, loop=loop)
    if d is None:
        return None
    out = {"method": d.get("method", "scale"), "samples": int(d.get("samples", 50)), "every": int(d.get("every", 5)),
           "seed": int(d.get("seed", 0)), "hri": d.get("hri"), "pool_members": "pooled_members" in d,
           "folds": len(d["folds"]) if isinstance(d.get("folds"), list) else 1}
    if not loop:        # calibrated on the ensemble's own errors too (or, for a single fit, the default)
        from inference.calibration import ENSEMBLE_FILE
        out["ensemble"] = out["method"] == "residual" and ((Path(run) / ENSEMBLE_FILE).exists() or ENSEMBLE)
    if out["method"] == "scale":
        out["smooth"] = int(d.get("smooth_steps", 1))
    else:
        out.update(heteroscedastic="spread_power" in d, step_quantiles=bool(d.get("step_quantiles")))
    return out


def is_calibrated(run: str | Path) -> bool:
    """True where every fit of ``run`` (each member of an ensemble) holds a calibration fitted for its
    present stage 4 (:func:`inference.calibration.is_current`), and where the run holds the ensemble's own
    calibration (``RUN/calibration_ensemble.json``), that one is current too."""
    from inference.calibration import ENSEMBLE_FILE, ensemble_is_current, is_current
    from inference.checkpoint import read_config
    from inference.shared_stages import fit_dirs
    v = read_config(Path(run))
    if not all(is_current(d) for d in fit_dirs(run, v.members)):     # the members' count alone
        return False
    return ensemble_is_current(run) if (Path(run) / ENSEMBLE_FILE).exists() else True


def ensure_calibrated(run: str | Path, *, like: str | Path | None = None, hri: str | None = None,
                      progress: bool = True):
    """Calibrate ``run`` (:func:`calibrate_run`) unless each of its fits already holds a current
    calibration; with the options that calibrated ``like`` (another run, e.g. the paper's method a
    Raw HR run is compared with: :func:`settings_of`), else :func:`calibrate_run`'s defaults; ``hri``:
    on these trials instead (as :func:`calibrate_run`'s). Returns True where it calibrated."""
    if is_calibrated(run):
        return False
    opts = settings_of(like) if like is not None else {}
    if opts is None:
        raise ValueError(f"{like}: holds no calibration.json to copy the options of")
    if hri is not None:
        opts["hri"] = hri
    calibrate_run(run, progress=progress, **opts)
    return True


def _collect(tr, *, hri, samples, every, seed, progress, collect, say, folds=1):
    """One single fit's calibration futures (see :func:`calibrate_run`): ``(samples (S, N, H, J), truth (N, H, J),
    mask (N, H)), info``. A fit that holds no validation trials (and no ``hri``): its ``folds`` fold runs'
    futures on the trials each held out, one after another along ``N`` (:mod:`inference.crossfit`)."""
    run = tr.path
    from inference.run import load_run_trials
    if hri is not None:
        from .evaluate import load_test_trials
        rep, raw = load_test_trials(hri, tr.variant, run=tr, seed_offset=20011)
        # the loop puts the person into the run's representation itself, frame by frame
        val = list(raw.resample(tr.rate_hz)) if collect is not None else list(rep)
        args, info = _futures(tr, val, f"the trials of {hri}", hri, samples=samples, every=every, seed=seed,
                              progress=progress, collect=collect, say=say)
        return args, {**info, "hri": str(hri)}
    if needs_fold(run):         # fitted on all its trials: the fold runs' errors on the trials their stage 4 never saw
        dirs = calibration_folds(run, folds=folds)
        share = (f"{1 - FOLD_FRACTION:.0%} of its training trials, its errors on the other {FOLD_FRACTION:.0%}"
                 if folds == 1 else f"{folds} folds of its training trials, each fold's errors on the trials it "
                 "held out (every trial once)")
        where = (f"cross-fitted: the run's stage 4 refitted on {share} ({', '.join(map(str, dirs))}; stages 1-3 "
                 "the run's)")
        parts = [_futures(load_run(d), list(load_run_trials(d, "val")), where, str(d / "hri_val.npz"),
                          samples=samples, every=every, seed=seed, progress=progress, collect=collect, say=say)
                 for d in dirs]
        if len(parts) == 1:
            return parts[0]
        args = _stacked([p[0] for p in parts], "cross-fitted calibration: the folds")
        info = dict(parts[0][1])
        info["trials"] = [t for p in parts for t in p[1]["trials"]]
        info["folds"] = [{"run": str(d), "trials": p[1]["trials"]} for d, p in zip(dirs, parts)]
        return args, info
    val = list(load_run_trials(tr.path, "val"))
    return _futures(tr, val, "validation trials stored in the run (RUN/hri_val.npz)", str(Path(run) / "hri_val.npz"),
                    samples=samples, every=every, seed=seed, progress=progress, collect=collect, say=say)


def _futures(tr, val: list, where: str, source: str, *, samples, every, seed, progress, collect, say, pred=None):
    """``tr``'s futures on the trials ``val`` (:func:`_collect`'s result for one run); ``pred``: predict them with
    this (uncalibrated) predictor instead of ``tr``'s own (open loop only)."""
    loop = collect is not None
    if not val:
        raise RunError("the run holds no validation trials to calibrate on (data.val_fraction = 0, or too few "
                       "trials per gesture); name held-out trials with --hri", source=source)
    spec = ProtocolSpec(every=every, horizon=tr.variant.horizon, samples=samples, seed=seed)
    report = (lambda k, rec: say(f"  calibration trial {k + 1}/{len(val)}: {rec.trial} ({rec.action})")) if progress \
        else None
    if loop:
        c = collect(tr, val, spec, report)
        where += ", closed loop from the recorded and the home start"
    else:
        pred = tr.predictor(calibration=None) if pred is None else pred
        c = run_protocols([pred], val, spec, protocols=("anchors",), progress=report)["anchors"][pred.name]
    if c.cat("robot_samples") is None:
        raise RunError(f"no calibration trial is long enough for a {spec.horizon}-frame horizon", source=source)
    info = {"fitted_on": where, "trials": [str(r.trial) for r in val], "every": every, "seed": seed,
            "predictive": tr.variant.model.predictive, "setting": "closed_loop" if loop else "open_loop"}
    return (c.cat("robot_samples"), c.cat("robot_true"), c.cat("robot_mask")), info


def _folds(runs: list, *, folds: int, progress: bool, say) -> None:
    """The calibration folds (:func:`inference.crossfit.calibration_folds`) of ``runs`` (single fits that hold no
    validation trials), up to one per core at once in worker processes."""
    if not runs:
        return
    from inference.workers import resolve_workers, run_in_workers

    calls = [(r.path,) for r in runs] if folds == 1 else [(r.path, k, folds) for r in runs for k in range(folds)]
    fn = calibration_fold if folds == 1 else calibration_fold_k
    share = f"{1 - FOLD_FRACTION:.0%} of their training trials" if folds == 1 else f"each of {folds} folds"
    say(f"cross-fitted calibration: stage 4 of {len(runs)} fit(s) refitted on {share} ({len(calls)} fits)")
    _in_workers(fn, calls, progress=progress, say=say, what="fold fit")


def _in_workers(fn, calls: list, *, progress: bool, say, what: str) -> None:
    """``fn(*call)`` for every call (stage-4 fits), up to one per core at once in worker processes, each reported
    as ``what`` finishes."""
    from inference.workers import resolve_workers, run_in_workers

    n = resolve_workers("auto", len(calls))
    if n > 1:
        run_in_workers(fn, calls, n, on_done=lambda i, _r, sec, _p: say(f"  {what} {i + 1} of {len(calls)}: {sec:.0f} s"))
    else:
        for c in calls:
            fn(*c, progress=progress)


def _stacked(parts: list, who: str) -> tuple:
    """Futures ``(samples (S, N_i, H, J), truth (N_i, H, J), mask (N_i, H))`` one after another along ``N``;
    ``who`` names the parts in the error raised where they drew different numbers of samples ``S``."""
    S = {p[0].shape[0] for p in parts}
    if len(S) != 1:
        raise ValueError(f"{who} drew different numbers of samples {sorted(S)}")
    return tuple(np.concatenate([p[k] for p in parts], axis=1 if k == 0 else 0) for k in range(3))


def _pooled(parts: list, infos: list, paths: list) -> tuple:
    """The members' futures one after another along ``N`` (each member's errors on its own validation trials) and
    an ``info`` saying whose: ``(samples, truth, mask), info``."""
    args = _stacked(parts, "pooled calibration: the members")
    info = dict(infos[0])
    info["pooled_members"] = [{"run": str(path), "trials": i["trials"], "futures": int(p[1].shape[0])}
                              for path, i, p in zip(paths, infos, parts)]
    info["trials"] = [t for i in infos for t in i["trials"]]
    info["fitted_on"] = (f"{infos[0]['fitted_on']}, every member's own, pooled over the {len(parts)} members "
                         "(each member's errors on trials it did not fit)")
    return args, info


def _fit_and_save(tr, args, info, *, method, smooth, loop, say, heteroscedastic, step_quantiles):
    """Fit the calibration on ``args`` and write it into ``tr``'s directory."""
    if method == "scale":
        cal = fit_spread(*args, smooth=smooth, info=info)
    else:
        cal = fit_residual(*args, info=info, heteroscedastic=heteroscedastic, step_quantiles=step_quantiles)
    path = cal.save(tr.path, loop=loop)
    if method == "scale":
        say(f"wrote {path}: spread scales {cal.scale.min():.2f} .. {cal.scale.max():.2f} "
            f"(step 1 mean {cal.scale[0].mean():.2f}, step {len(cal.scale)} mean {cal.scale[-1].mean():.2f})")
    else:
        sd = np.sqrt(np.einsum("jhk,jhk->jh", cal.chol, cal.chol))
        say(f"wrote {path}: residual error model, std step 1 {sd[:, 0].mean():.3f} rad, "
            f"step {sd.shape[1]} {sd[:, -1].mean():.3f} rad (mean over joints)"
            + (f", times the model's own spread to the power {cal.info['spread_power']}" if heteroscedastic else ""))
    return cal
