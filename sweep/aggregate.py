"""Sweep results: mean and standard deviation over seeds, paired tests, a table and a plot.

``sweep.json``::

    variants.<name>: role, seeds, calibrated (every seed's predictive calibrated post hoc:
                     ``[evaluation] calibrate``), nrmsd_mean {mean, std}, paper_blocks_nrmsd_mean {mean, std},
                     coverage_50 {mean, std}, coverage_90 {mean, std}, crps_mean {mean, std},
                     energy_score_mean {mean, std}, roughness_ratio {mean, std}
    baselines.<name>: the same over every task (they do not depend on the variant)
    reference: the variant the paired tests compare (the paper's method when present)
    paired_tests: [{reference, other, protocol, pairs, mean_difference, p_value, beats_beyond_noise}]

The paired test (:func:`evaluation.stats.paired_over_trials`): per test trial, the
reference's NRMSD against the other's (another variant, or a baseline of the same task),
each averaged over the seeds first -- the seeds re-run the same trials, so the pairs are
the trials, not seeds x trials -- then a one-sided Wilcoxon signed-rank test that the
reference's error is lower; "beats beyond noise" at p < 0.05.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from recordings.atomic import atomic_path, write_text

from evaluation.stats import paired_over_trials

from .runner import CLOSED_LOOP_BASELINES       # the closed-loop baselines the tasks ran

BASELINES = ("gaussian", "promp", "hold", "const_vel")
METRICS = ("nrmsd_mean", "paper_blocks_nrmsd_mean", "coverage_50", "coverage_90", "crps_mean",
           "energy_score_mean", "roughness_ratio")


def _ms(values) -> dict:
    vals = [v for v in values if v is not None]
    if not vals:
        return {"mean": None, "std": None, "n": 0}
    return {"mean": float(np.mean(vals)), "std": float(np.std(vals, ddof=1)) if len(vals) > 1 else 0.0,
            "n": len(vals)}


def _paired(ref: list[dict], ref_name: str, other: list[dict], other_name: str, key: str) -> dict | None:
    """The reference against another method over the test trials (seeds averaged within a trial)."""
    a: dict = {}
    b: dict = {}
    other_by_seed = {t["seed"]: t for t in other}
    for t in ref:
        o = other_by_seed.get(t["seed"])
        if o is None:
            continue
        ra, rb = t["methods"][ref_name][key], o["methods"][other_name][key]
        for trial in ra:
            if trial in rb:
                a.setdefault(trial, []).append(ra[trial])
                b.setdefault(trial, []).append(rb[trial])
    return paired_over_trials(a, b)


def aggregate(spec, tasks: list[dict]) -> dict:
    by_variant: dict[str, list[dict]] = {v.name: [] for v in spec.variants}      # the sweep file's order
    for t in tasks:
        by_variant.setdefault(t["variant"], []).append(t)
    by_variant = {k: v for k, v in by_variant.items() if v}
    variants = {}
    for name, ts in by_variant.items():
        role = ts[0]["role"]
        variants[name] = {"role": role, "seeds": sorted(t["seed"] for t in ts),
                          "calibrated": all(t["methods"][role].get("calibrated", False) for t in ts),
                          **{m: _ms([t["methods"][role].get(m) for t in ts]) for m in METRICS}}
    baselines = {b: {m: _ms([t["methods"][b].get(m) for t in tasks if b in t["methods"]]) for m in METRICS}
                 for b in BASELINES if any(b in t["methods"] for t in tasks)}
    ref = next((n for n, e in variants.items() if e["role"] == "hme"), next(iter(variants), None))
    tests = []
    if ref is not None:
        r_tasks, r_role = by_variant[ref], variants[ref]["role"]
        for key, protocol in (("nrmsd_per_trial", "anchors"), ("paper_blocks_nrmsd_per_trial", "paper_blocks")):
            for name, ts in by_variant.items():
                if name == ref:
                    continue
                t = _paired(r_tasks, r_role, ts, variants[name]["role"], key)
                if t:
                    tests.append({"reference": ref, "other": name, "protocol": protocol, **t})
            for b in baselines:
                t = _paired(r_tasks, r_role, r_tasks, b, key)
                if t:
                    tests.append({"reference": ref, "other": b, "protocol": protocol, **t})
    out = {"sweep": spec.name, "file": str(spec.path), "seeds": list(spec.seeds), "variants": variants,
           "baselines": baselines, "reference": ref, "paired_tests": tests}
    if any(t.get("closed_loop") for t in tasks):
        out["closed_loop"] = aggregate_closed_loop(by_variant, ref)
    return out


def _cl(tasks: list[dict], policy: str | None, start: str, key: str = "nrmsd_per_trial") -> dict:
    """``{trial: [value per seed]}`` of one closed-loop policy over the tasks."""
    per: dict = {}
    for t in tasks:
        cl = t.get("closed_loop") or {}
        name = policy or cl.get("_policy")
        e = (cl.get(name) or {}).get(start)
        if e:
            for trial, v in e[key].items():
                per.setdefault(trial, []).append(v)
    return per


def aggregate_closed_loop(by_variant: dict, ref: str | None) -> dict:
    """Closed-loop NRMSD (mean, sd over seeds) per variant and baseline and start, and the
    paired tests of the reference against every other (over trials, seeds averaged)."""
    starts = ("recorded", "home")
    rows: dict = {}
    for name, ts in by_variant.items():
        rows[name] = {s: _ms([((t.get("closed_loop") or {}).get(t["closed_loop"]["_policy"]) or {}).get(s, {})
                              .get("nrmsd_mean") for t in ts if t.get("closed_loop")]) for s in starts}
    base_tasks = by_variant.get(ref, [])
    for b in CLOSED_LOOP_BASELINES:
        if any(b in (t.get("closed_loop") or {}) for t in base_tasks):
            rows[b] = {s: _ms([t["closed_loop"][b][s]["nrmsd_mean"] for t in base_tasks
                               if b in (t.get("closed_loop") or {})]) for s in starts}
    tests = []
    if ref is not None:
        for s in starts:
            a = _cl(base_tasks, None, s)
            others = [(n, _cl(ts, None, s)) for n, ts in by_variant.items() if n != ref]
            others += [(b, _cl(base_tasks, b, s)) for b in CLOSED_LOOP_BASELINES]
            for name, b in others:
                t = paired_over_trials(a, b)
                if t:
                    tests.append({"reference": ref, "other": name, "start": s, **t})
    return {"nrmsd_mean": rows, "paired_tests": tests}


def _fmt(e: dict) -> str:
    return "-" if e["mean"] is None else f"{e['mean']:.4f} ± {e['std']:.4f}"


def table(result: dict) -> str:
    lines = [f"# Sweep {result['sweep']} (seeds {result['seeds']})", "",
             "| method | NRMSD anchors | NRMSD paper_blocks | coverage 50 % | coverage 90 % | CRPS (rad) "
             "| energy score (rad) | roughness ratio |", "|---|---|---|---|---|---|---|---|"]
    for name, e in result["variants"].items():
        lines.append(f"| {name} ({e['role']}{', calibrated' * bool(e.get('calibrated'))}) | "
                     + " | ".join(_fmt(e[m]) for m in METRICS) + " |")
    for name, e in result["baselines"].items():
        lines.append(f"| {name} (baseline) | " + " | ".join(_fmt(e[m]) for m in METRICS) + " |")
    if any(e.get("calibrated") for e in result["variants"].values()):
        lines += ["", "*calibrated*: the predictive calibrated post hoc on the run's own validation trials "
                      "(`ibg calibrate`'s defaults, `[evaluation] calibrate`); the model's own in each task's "
                      "eval/metrics.json under `raw`. The baselines' predictives are their own."]
    if result["paired_tests"]:
        lines += ["", f"Paired tests (one-sided Wilcoxon over the test trials, seeds averaged within each trial): "
                      f"does **{result['reference']}** have the lower NRMSD?", "",
                  "| other | protocol | trials | mean difference | p | beats beyond noise |",
                  "|---|---|---|---|---|---|"]
        for t in result["paired_tests"]:
            lines.append(f"| {t['other']} | {t['protocol']} | {t['pairs']} | {t['mean_difference']:+.4f} | "
                         f"{t['p_value']:.3g} | {'yes' if t['beats_beyond_noise'] else 'no'} |")
    cl = result.get("closed_loop")
    if cl:
        lines += ["", "## Closed loop (NRMSD executed vs recorded, mean ± sd over seeds)", "",
                  "| method | from the recorded start | from home |", "|---|---|---|"]
        for name, e in cl["nrmsd_mean"].items():
            lines.append(f"| {name} | {_fmt(e['recorded'])} | {_fmt(e['home'])} |")
        if cl["paired_tests"]:
            lines += ["", f"Paired tests, closed loop (one-sided Wilcoxon over the test trials, seeds averaged): "
                          f"does **{result['reference']}** have the lower NRMSD?", "",
                      "| other | start | trials | mean difference | p | beats beyond noise |", "|---|---|---|---|---|---|"]
            for t in cl["paired_tests"]:
                lines.append(f"| {t['other']} | {t['start']} | {t['pairs']} | {t['mean_difference']:+.4f} | "
                             f"{t['p_value']:.3g} | {'yes' if t['beats_beyond_noise'] else 'no'} |")
    ens = result.get("closed_loop_ensembles")
    if ens:
        lines += ["", "## Closed loop, each variant's seeds as one method (the mean of their predictions)", "",
                  "| variant | seeds | from the recorded start | from home | contact (recorded) |", "|---|---|---|---|---|"]
        for name, e in ens.items():
            lines.append(f"| {name} ({e['policy']}) | {len(e['seeds'])} | {_fmt_plain(e.get('recorded'))} | "
                         f"{_fmt_plain(e.get('home'))} | {(e.get('recorded') or {}).get('contact_rate', '-')} |")
    if result.get("failed"):
        lines += ["", "Failed tasks:"] + [f"- {f['variant']} seed {f['seed']}: {f['error']}" for f in result["failed"]]
    return "\n".join(lines) + "\n"


def _fmt_plain(e) -> str:
    return "-" if not e else f"{e['nrmsd_mean']:.3f}"


def write_outputs(out: Path, result: dict) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = [(n, e) for n, e in result["variants"].items()] + [(n, e) for n, e in result["baselines"].items()]
    if rows:
        fig, ax = plt.subplots(figsize=(max(5, 1.1 * len(rows)), 3.6))
        x = np.arange(len(rows))
        for k, (m, label) in enumerate((("nrmsd_mean", "anchors"), ("paper_blocks_nrmsd_mean", "paper_blocks"))):
            means = [e[m]["mean"] or 0 for _, e in rows]
            stds = [e[m]["std"] or 0 for _, e in rows]
            ax.bar(x + 0.38 * k, means, 0.38, yerr=stds, capsize=3, label=label)
        ax.set_xticks(x + 0.19, [n for n, _ in rows], rotation=30, ha="right", fontsize=7)
        ax.set(ylabel="NRMSD (mean ± sd over seeds)", title=f"sweep {result['sweep']}")
        ax.legend(fontsize=7)
        with atomic_path(out / "sweep.png") as tmp:
            fig.savefig(tmp, dpi=110, bbox_inches="tight", format="png")
        plt.close(fig)
    write_text(out / "table.md", table(result))
    write_text(out / "sweep.json", json.dumps(result, indent=1))
