"""Running a sweep on Ray: one task per (variant, seed), training then evaluation.

Without an address a local Ray instance is started on this machine; with one
(``auto`` or ``HOST:PORT``) the sweep joins that cluster. Each task declares its
resources (``[resources] cpus``, ``gpus``), runs in its own run directory
``OUT/runs/<variant>/seed<k>/`` (``run/`` from ``ibg train``, ``eval/`` from
``ibg evaluate``) and writes ``task.json`` last, atomically: a directory with it is
complete, and a restarted sweep skips it. Failed tasks are retried once (Ray's
``max_retries=1, retry_exceptions=True``) and then reported in ``sweep.json``.
"""
from __future__ import annotations

import json
import os
import re
import time
import traceback
from pathlib import Path

from recordings.atomic import write_text

from .spec import SweepSpec


def task_dir(out: Path, name: str, seed: int) -> Path:
    return Path(out) / "runs" / re.sub(r"[^A-Za-z0-9_.=,\[\]-]+", "_", name) / f"seed{seed}"


def read_complete(d: Path) -> dict | None:
    f = Path(d) / "task.json"
    if not f.exists():
        return None
    try:
        t = json.loads(f.read_text())
    except json.JSONDecodeError:
        return None
    return t if t.get("status") == "done" else None


def run_task(variant: dict, seed: int, data: dict, evaluation: dict, directory: str, threads: int,
             stages_from: str | None = None) -> dict:
    """Train and evaluate one (variant, seed); returns the task summary (also ``task.json``).

    ``stages_from``: the run directory of a task whose stages 1-3 are this task's
    (:mod:`inference.shared_stages`): they are copied and only stage 4 is fitted."""
    import torch

    from evaluation.evaluate import evaluate
    from evaluation.protocol import ProtocolSpec
    from inference.run import train_run
    from inference.shared_stages import copy_stages_1_3
    from inference.variant import variant_from_dict

    torch.set_num_threads(max(1, int(threads)))
    t0 = time.perf_counter()
    d = Path(directory)
    v = variant_from_dict(variant)
    if stages_from is not None:
        copy_stages_1_3(stages_from, d / "run", v.members)
    train_run(v, d / "run", hhi=data.get("hhi"), hri=data["hri_train"], resume=True, progress=False)
    calibrated, why_not = calibrate_task_run(d / "run", data, bool(evaluation.get("calibrate", True)))
    spec = ProtocolSpec(every=int(evaluation.get("every", 10)), samples=int(evaluation.get("samples", 30)),
                        horizon=int(evaluation.get("horizon", 40)), seed=seed)
    res = evaluate([d / "run"], data["hri_test"], d / "eval", hhi=data.get("hhi_test"), spec=spec,
                   fit_missing=False, figures=False, progress=False).metrics
    role = next(iter(res["methods"]))
    methods = {}
    for name, e in res["methods"].items():
        methods[name] = {"nrmsd_mean": e["nrmsd_mean"], "paper_blocks_nrmsd_mean": e["paper_blocks"]["nrmsd_mean"],
                         "coverage_50": e.get("coverage_50"), "coverage_90": e.get("coverage_90"),
                         "crps_mean": e.get("crps_mean"), "energy_score_mean": e.get("energy_score_mean"),
                         "roughness_ratio": e.get("roughness_ratio"), "calibrated": bool(e.get("calibrated")),
                         "nrmsd_per_trial": e["nrmsd_per_trial"],
                         "paper_blocks_nrmsd_per_trial": e["paper_blocks"]["nrmsd_per_trial"]}
    if evaluation.get("closed_loop"):
        summary_cl = closed_loop_summary(d, data["hri_test"], role, evaluation.get("closed_loop_trials"), seed)
    else:
        summary_cl = None
    summary = {"status": "done", "variant": v.name, "seed": seed, "role": role, "methods": methods,
               "closed_loop": summary_cl, "stages_1_3_from": stages_from, "calibrated": calibrated,
               **({"not_calibrated": why_not} if why_not else {}),
               "seconds": round(time.perf_counter() - t0, 1), "pid": os.getpid()}
    write_text(d / "task.json", json.dumps(summary, indent=1))
    return summary


def calibrate_task_run(run: Path, data: dict, wanted: bool) -> tuple[bool, str | None]:
    """``[evaluation] calibrate``: the task's run calibrated post hoc (:func:`evaluation.calibrate.ensure_calibrated`,
    ``ibg calibrate``'s defaults) before it is evaluated, so that the sweep reports the predictive a user of the
    run gets. On its stored validation trials (cross-fitted where it holds none); a run trained on synthetic
    data on fresh synthetic trials (another seed than training and test). Returns ``(calibrated, why not)``:
    a run too small to calibrate (too few trials for a fold) is evaluated with the model's own predictive, and
    ``task.json``'s ``not_calibrated`` says why."""
    if not wanted:
        return False, None
    from evaluation.calibrate import ensure_calibrated
    from inference.checkpoint import RunError

    try:                            # a restarted task whose run is calibrated for its stage 4 is left as it is
        ensure_calibrated(run, hri="synthetic" if data.get("hri_train") == "synthetic" else None, progress=False)
    except RunError as exc:
        return False, str(exc)
    return True, None


#: the closed-loop baselines run in the tasks of the paper's method (they do not depend on the variant)
CLOSED_LOOP_BASELINES = ("promp", "gaussian", "hold_first", "gesture_mean", "gesture_recognised", "nearest_demo")


def closed_loop_summary(d: Path, hri_test: str, role: str, trials, seed: int) -> dict:
    """The closed-loop benchmark of one task's run: ``{policy: {start: {nrmsd_mean, ...,
    nrmsd_per_trial}}}`` (the run plays ``hme`` unless it is a Raw HR / Raw R variant)."""
    from simulation.closed_loop import closed_loop

    policy = role if role in ("raw_hr", "raw_r") else "hme"
    methods = (policy,) + (CLOSED_LOOP_BASELINES if role == "hme" else ())
    res = closed_loop([d / "run"], hri_test, d / "closed_loop", methods=methods, videos=False, figures=False,
                      fit_missing=False, progress=False, seed=seed, trials=trials,
                      predictive_samples=0)        # the loop's predictive check is `ibg closed-loop`'s, not the sweep's
    out = {name: _per_start(by_start) for name, by_start in res["methods"].items()}
    out["_policy"] = policy
    out["_latency_ms_p99"] = res.get("latency_ms", {}).get("p99")
    return out


def prepare_data(spec: SweepSpec, out: Path) -> dict:
    """Resolve the training and test data; ``hri_test = "holdout"`` writes a fixed test split."""
    data = dict(spec.data)
    data.setdefault("hri", "synthetic")
    data["hri_train"] = data["hri"]
    if data["hri_test"] == "holdout":
        from evaluation.reproduce import hold_out

        if data["hri"] == "synthetic":
            raise ValueError(f"sweep file {spec.path}: hri_test = 'holdout' needs a recorded hri file")
        train_p, test_p = out / "data" / "hri_train.npz", out / "data" / "hri_test.npz"
        if not (train_p.exists() and test_p.exists()):
            hold_out(data["hri"], out / "data", test_fraction=float(data.get("test_fraction", 0.25)),
                     seed=int(data.get("split_seed", 0)))
        data["hri_train"], data["hri_test"] = str(train_p), str(test_p)
        if data.get("select_on") == "validation":
            # model selection: split the training part again; the test split above is never read
            dev = int(data.get("dev_seed", 100))
            tr_p, va_p = out / "data" / f"select{dev}_train.npz", out / "data" / f"select{dev}_validation.npz"
            if not (tr_p.exists() and va_p.exists()):
                hold_out(train_p, out / "data", test_fraction=float(data.get("dev_fraction", 0.34)), seed=dev,
                         names=(tr_p.name, va_p.name))
            data["hri_train"], data["hri_test"] = str(tr_p), str(va_p)
            data["test_split_not_used"] = str(test_p)
    return data


def _per_start(by_start: dict) -> dict:
    """A method's closed-loop aggregates per start, as the sweep keeps them (with per-trial NRMSD)."""
    keys = ("nrmsd_mean", "nrmsd_dtw_mean", "nrmsd_wrapped_mean", "position_clamps", "safety_interventions", "contact_rate", "jerk_ratio")
    return {start: {**{k: a[k] for k in keys}, "nrmsd_per_trial": {r["trial"]: r["nrmsd"] for r in a["per_trial"]}}
            for start, a in by_start.items()}


def closed_loop_ensembles(out: Path, done: list[dict], hri_test: str, trials, say) -> dict:
    """``[evaluation] closed_loop_ensemble = true``: per variant with >= 2 complete seeds, the
    closed loop of its seeds' runs acting as one method (the mean of their predictions,
    ``ibg closed-loop --average-runs``), written to ``OUT/ensembles/<variant>/``:
    ``{variant: {"seeds": [...], "policy": ..., start: {nrmsd_mean, ..., nrmsd_per_trial}}}``."""
    from simulation.closed_loop import closed_loop

    by: dict = {}
    for t in done:
        by.setdefault(t["variant"], []).append(t)
    res = {}
    for name, ts in by.items():
        ts = sorted(ts, key=lambda t: t["seed"])
        if len(ts) < 2:
            continue
        policy = ts[0]["role"] if ts[0]["role"] in ("raw_hr", "raw_r") else "hme"
        runs = [task_dir(out, name, t["seed"]) / "run" for t in ts]
        d = Path(out) / "ensembles" / task_dir(out, name, 0).parent.name
        r = closed_loop(runs, hri_test, d, methods=(policy,), videos=False, figures=False, fit_missing=False,
                        progress=False, trials=trials, predictive_samples=0, average_runs=True)
        entry = {"seeds": [t["seed"] for t in ts], "policy": policy, **_per_start(r["methods"][policy])}
        res[name] = entry
        say(f"  ensemble of {len(ts)} seeds of {name}: closed loop "
            + ", ".join(f"{s} {entry[s]['nrmsd_mean']:.3f}" for s in r["methods"][policy]))
    return res


def task_key(task) -> tuple[str, int]:
    """``(variant name, seed)`` of a task tuple ``(variant, seed, ...)``."""
    return task[0].name, task[1]


def share_plan(tasks: list, complete: set) -> dict[tuple[str, int], tuple[str, int]]:
    """``{(name, seed): (source name, seed)}``: the tasks whose stages 1-3 are another task's of the
    same seed (:func:`inference.shared_stages.stages_1_3_key`), each mapped to the first such task
    of the sweep, which fits them. Tasks already ``complete`` (their keys) are left out (nothing to fit)."""
    from inference.shared_stages import group_by_stages

    plan = {}
    for group in group_by_stages([v for v, _ in tasks]):
        for i in group[1:]:
            if task_key(tasks[i]) not in complete:
                plan[task_key(tasks[i])] = task_key(tasks[group[0]])
    return plan


def _has_stages(run: Path, members: int) -> bool:
    from inference.shared_stages import STAGE_FILES, fit_dirs
    return all((d / f).exists() for d in fit_dirs(run, members) for f in STAGE_FILES)


def run_sweep(spec: SweepSpec, out: str | Path, *, address: str | None = None, num_cpus: int | None = None,
              progress: bool = True) -> dict:
    """Run every (variant, seed) task not yet complete; aggregate into ``OUT/sweep.json``."""
    import ray

    from .aggregate import aggregate, write_outputs

    say = print if progress else (lambda *a, **k: None)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    data = prepare_data(spec, out)
    tasks = spec.tasks()
    done, todo, complete = [], [], set()
    for v, seed in tasks:
        d = task_dir(out, v.name, seed)
        t = read_complete(d)
        (done.append(t) if t else todo.append((v, seed, d)))
        if t:
            complete.add((v.name, seed))
    say(f"sweep {spec.name}: {len(tasks)} tasks, {len(done)} already complete, {len(todo)} to run")
    plan = share_plan(tasks, complete) if spec.share_stages else {}
    waiting = {k: [j for j in range(len(todo)) if plan.get(task_key(todo[j])) == k] for k in set(plan.values())}
    if plan:
        say(f"  {len(plan)} task(s) share stages 1-3 with another task of their seed and fit stage 4 only "
            "(inference.shared_stages)")
    failed, shared = [], []
    t0 = time.perf_counter()
    if todo:
        started = False
        if not ray.is_initialized():
            if address:
                ray.init(address=address, log_to_driver=False)
            else:
                ray.init(num_cpus=num_cpus or os.cpu_count(), include_dashboard=False, log_to_driver=False)
            started = True
        try:
            remote = ray.remote(run_task).options(num_cpus=spec.cpus, num_gpus=spec.gpus, max_retries=1,
                                                  retry_exceptions=True)
            futures = {}

            def submit(j, stages_from=None):
                v, seed, d = todo[j]
                ref = remote.remote(v.to_dict(), seed, data, spec.evaluation, str(d), max(1, int(spec.cpus)),
                                    None if stages_from is None else str(stages_from))
                futures[ref] = (v.name, seed)
                if stages_from is not None:
                    shared.append({"task": f"{v.name} seed {seed}", "stages_1_3_from": str(stages_from)})
                return ref

            def release(source_key, ok):    # the source's stages exist (or it failed): its sharers may start
                refs = []
                for j in waiting.pop(source_key, []):
                    src = task_dir(out, *source_key) / "run"
                    refs.append(submit(j, src if ok and _has_stages(src, todo[j][0].members) else None))
                return refs

            pending = [submit(j) for j in range(len(todo)) if task_key(todo[j]) not in plan]
            for k in list(waiting):        # sources complete from an earlier sweep
                if k in complete:
                    pending += release(k, True)
            while pending:
                ready, pending = ray.wait(pending, num_returns=1)
                name, seed = futures[ready[0]]
                try:
                    done.append(ray.get(ready[0]))
                    say(f"  done   {name} seed {seed} ({len(done)}/{len(tasks)})")
                    pending += release((name, seed), True)
                except Exception as exc:       # the task failed twice (first try + one retry)
                    msg = "".join(traceback.format_exception_only(type(exc), exc)).strip().splitlines()[-1]
                    failed.append({"variant": name, "seed": seed, "error": msg[:500], "attempts": 2})
                    say(f"  FAILED {name} seed {seed}: {msg[:200]}")
                    pending += release((name, seed), False)
        finally:
            if started:
                ray.shutdown()
    result = aggregate(spec, done)
    if spec.evaluation.get("closed_loop") and spec.evaluation.get("closed_loop_ensemble"):
        result["closed_loop_ensembles"] = closed_loop_ensembles(out, done, data["hri_test"],
                                                                spec.evaluation.get("closed_loop_trials"), say)
    result["failed"] = failed
    result["shared_stages"] = shared
    result["wall_s"] = round(time.perf_counter() - t0, 1)
    result["tasks"] = {"total": len(tasks), "run": len(todo), "skipped_complete": len(tasks) - len(todo),
                       "failed": len(failed)}
    write_outputs(out, result)
    return result
