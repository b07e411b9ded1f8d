"""Calibration study on validation trials only: predictive kind x post-hoc spread calibration.

For a trained run, the two predictives (``observation``: the decoder's noise on every frame;
``trajectory``: no observation noise, the spread from the sampled latent path) are drawn at
anchors of the run's stored *validation* trials, which are cut in two halves stratified
by gesture; the spread calibration (:func:`inference.calibration.fit_spread`) is fitted on
one half and judged on the other, both ways (two-fold cross-fitting), so no number below
is in-sample. Printed per predictive: coverage of the central 50 / 90 % intervals
(overall, range over steps), CRPS, energy score, roughness ratio, raw and with each
calibration (``scale``, ``residual``). The test
trials are never read: this is how ``model.predictive`` is chosen.

``--mean-smoothing F`` smooths the predicted futures (``model.predictive_smoothing``);
``--robot-stride K`` decodes the robot's windows every ``K`` frames in the rollouts
(``model.robot_rollout_stride``; default the run's); the NRMSD of the predictive mean is
printed beside the scores.

    python benchmarks/calibration.py RUN [--samples 50] [--every 5] [--smooth 1] [--robot-stride K] [--mean-smoothing F] [--json OUT]
"""
from __future__ import annotations

import argparse
import json

import numpy as np

from evaluation import metrics as M
from evaluation.ppc import finite_sample_coverage
from evaluation.protocol import ProtocolSpec, run_protocols
from evaluation.scores import roughness, sample_scores
from inference.calibration import fit_residual, fit_spread
from inference.run import load_run_trials
from inference.trained import load_run


def draw(pred, trials, spec):
    """``(samples (S, N, H, J), truth (N, H, J), mask (N, H), mean (N, H, J))`` at the anchors of ``trials``."""
    c = run_protocols([pred], trials, spec, protocols=("anchors",))["anchors"][pred.name]
    return c.cat("robot_samples"), c.cat("robot_true"), c.cat("robot_mask"), c.cat("robot_pred")


def summary(S, Y, Mk, samples):
    cov = {lv: M.central_interval_coverage(S, Y, lv / 100, Mk) for lv in (50, 90)}
    sc = sample_scores(S, Y, Mk)
    return {"coverage_50": cov[50]["overall"], "coverage_90": cov[90]["overall"],
            "per_step_50_range": [min(cov[50]["per_step"]), max(cov[50]["per_step"])],
            "per_step_90_range": [min(cov[90]["per_step"]), max(cov[90]["per_step"])],
            "expected_if_calibrated_90": finite_sample_coverage(0.9, samples),
            "crps_mean": sc["crps_mean"], "energy_score_mean": sc["energy_score_mean"],
            "roughness_ratio": sc["roughness_ratio"]}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run")
    ap.add_argument("--samples", type=int, default=50)
    ap.add_argument("--every", type=int, default=5)
    ap.add_argument("--smooth", type=int, default=1, help="moving average of the scales over steps")
    ap.add_argument("--robot-stride", type=int, default=None, help="robot windows decoded every K frames")
    ap.add_argument("--mean-smoothing", type=float, default=None,
                    help="Gaussian smoothing (frames) of the predicted futures (default: the run's)")
    ap.add_argument("--json", default=None)
    a = ap.parse_args(argv)
    tr = load_run(a.run)
    val = list(load_run_trials(tr.path, "val"))
    if len(val) < 2:
        raise SystemExit(f"{a.run}: the run holds {len(val)} validation trials; two folds need at least 2")
    folds = [[], []]
    for n, r in enumerate(sorted(val, key=lambda r: (r.action, str(r.trial)))):   # round robin within gestures
        folds[n % 2].append(r)
    spec = ProtocolSpec(every=a.every, horizon=tr.variant.horizon, samples=a.samples)
    result = {"run": str(tr.path), "robot_stride": a.robot_stride, "mean_smoothing": a.mean_smoothing, "folds": [[str(r.trial) for r in f] for f in folds], "predictives": {}}
    for kind in ("observation", "trajectory"):
        kw = {} if a.robot_stride is None else {"robot_stride": a.robot_stride}
        if a.mean_smoothing is not None:
            kw["smoothing"] = a.mean_smoothing
        pred = tr.predictor(calibration=None, obs_noise=kind == "observation", **kw)
        parts = [draw(pred, f, spec) for f in folds]       # per fold: samples, truth, mask, mean
        raw_S = np.concatenate([p[0] for p in parts], 1)
        Y = np.concatenate([p[1] for p in parts])
        Mk = np.concatenate([p[2] for p in parts])
        mean = np.concatenate([p[3] for p in parts])
        e = {"raw": summary(raw_S, Y, Mk, a.samples),
             "nrmsd_mean": M.nrmsd((mean - Y) ** 2, tr.joint_ranges, Mk)["mean"],
             "mean_roughness_ratio": roughness(mean, Mk) / roughness(Y, Mk)}
        print(f"{kind:11s} predictive mean: NRMSD {e['nrmsd_mean']:.4f}, roughness ratio "
              f"{e['mean_roughness_ratio']:.2f}", flush=True)
        for method in ("scale", "residual_gauss", "residual"):
            cal_S = []
            for k in (0, 1):
                fit = parts[1 - k][:3]
                cal = (fit_spread(*fit, smooth=a.smooth) if method == "scale" else
                       fit_residual(*fit, tails=method == "residual"))
                cal_S.append(cal.apply(parts[k][0], rng=np.random.default_rng(k)))
            e[method] = summary(np.concatenate(cal_S, 1), Y, Mk, a.samples)
        result["predictives"][kind] = e
        for which in ("raw", "scale", "residual_gauss", "residual"):
            s = e[which]
            print(f"{kind:11s} {which:10s} cov50 {s['coverage_50']:.3f} (steps {s['per_step_50_range'][0]:.2f}-"
                  f"{s['per_step_50_range'][1]:.2f})  cov90 {s['coverage_90']:.3f} (steps {s['per_step_90_range'][0]:.2f}-"
                  f"{s['per_step_90_range'][1]:.2f}; finite-S reference {s['expected_if_calibrated_90']:.3f})  "
                  f"CRPS {s['crps_mean']:.4f}  ES {s['energy_score_mean']:.3f}  roughness {s['roughness_ratio']:.1f}",
                  flush=True)
    if a.json:
        from recordings.atomic import write_text
        write_text(a.json, json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
