"""The report of an evaluation: the paper's robot table (``table.md``) and PNG figures."""
from __future__ import annotations

from pathlib import Path

import numpy as np

LABELS = {"hme": "Human Motion Embedding (paper's method)", "raw_hr": "Raw Data HR", "raw_r": "Raw Data R",
          "hri_only": "HRI-only dynamics", "gaussian": "Gaussian model (DTW)", "promp": "Interaction ProMP",
          "hold": "hold last pose (floor)", "const_vel": "constant velocity (floor)"}


def _f(x, nd=3):
    return "-" if x is None else f"{x:.{nd}f}"


def write_table(result: dict) -> str:
    """Markdown: one row per method, our numbers under both protocols, the paper's beside."""
    paper = result["paper"]["nrmsd_mean"]
    lines = ["# Robot prediction on held-out trials", "",
             f"Test trials: {result['test_trials']['count']} ({result['test_trials']['source']}); "
             f"horizon {result['protocols']['anchors']['horizon']} frames; NRMSD = RMSD / joint range "
             "(training trials), mean over the 7 joints.", "",
             "| method | NRMSD (anchors) | paper formula (anchors) | NRMSD (paper_blocks) | coverage 50 / 90 % "
             "| paper's NRMSD |", "|---|---|---|---|---|---|"]
    rank = list(LABELS)
    order = sorted(result["methods"], key=lambda m: rank.index(m) if m in rank else len(rank))
    for m in order:
        e = result["methods"][m]
        cov = "-" if "coverage_50" not in e else f"{e['coverage_50']:.2f} / {e['coverage_90']:.2f}"
        lines.append(f"| {LABELS.get(m, m)} | {_f(e.get('nrmsd_mean'))} | {_f(e.get('nrmsd_paper_formula_mean'))} "
                     f"| {_f(e.get('paper_blocks', {}).get('nrmsd_mean'))} | {cov} | {_f(paper.get(m), 2)} |")
    best = min(result["methods"], key=lambda m: result["methods"][m]["nrmsd_mean"])
    best_b = min(result["methods"], key=lambda m: result["methods"][m].get("paper_blocks", {}).get("nrmsd_mean", 9))
    lines += ["", f"Best under `anchors`: **{LABELS.get(best, best)}**; under `paper_blocks`: "
                  f"**{LABELS.get(best_b, best_b)}**.", ""]
    c = result.get("hhi_vs_hri") or {}
    if c.get("hri_dynamics"):
        lines += ["## Human prediction: dynamics fitted on HHI vs on HRI humans (MSPE, m^2, mean over 1 s)", "",
                  "| dynamics fitted on | HRI test humans | HHI test humans |", "|---|---|---|"]
        for k, label in (("hhi_dynamics", "human-human data"), ("hri_dynamics", "human-robot data's human")):
            d = c[k]
            lines.append(f"| {label} | {_f(d.get('hri_test', {}).get('mspe_mean'), 5)} | "
                         f"{_f(d.get('hhi_test', {}).get('mspe_mean'), 5)} |")
        lines.append("")
    ent = (result.get("entrainment") or {}).get("per_gesture", {})
    if ent:
        lines += ["## Entrainment: human hand vs predicted robot joint", "",
                  "| gesture | peak normalised cross-correlation | lag (s) | trials |", "|---|---|---|---|"]
        for a, e in ent.items():
            lines.append(f"| {a} | {e['peak_mean']:+.2f} (abs {e['abs_peak_mean']:.2f}) | {e['lag_s_mean']:+.2f} "
                         f"| {e['trials']} |")
    return "\n".join(lines) + "\n"


def write_figures(out: Path, result: dict, res: dict, tests, scores: dict, runs: dict, methods, spec) -> list[str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from recordings.atomic import atomic_path

    files = []

    def save(fig, name):
        with atomic_path(out / name) as tmp:
            fig.savefig(tmp, dpi=110, bbox_inches="tight", format="png")
        plt.close(fig)
        files.append(name)

    H = spec.horizon
    t = np.arange(1, H + 1) / 40.0
    # MSPE over the horizon
    fig, ax = plt.subplots(figsize=(6, 3.6))
    c = result.get("hhi_vs_hri") or {}
    for key, label in (("hhi_dynamics", "dynamics from HHI"), ("hri_dynamics", "dynamics from HRI humans")):
        for test, ls in (("hri_test", "-"), ("hhi_test", "--")):
            d = (c.get(key) or {}).get(test)
            if d and d.get("mspe_per_step"):
                ax.plot(t, d["mspe_per_step"], ls, label=f"{label}, {test.replace('_', ' ')}")
    ax.set(xlabel="horizon (s)", ylabel="MSPE (m$^2$)", title="Human prediction error over the horizon")
    ax.legend(fontsize=7)
    save(fig, "mspe_horizon.png")
    # NRMSD over the horizon and per joint
    fig, axes = plt.subplots(1, 2, figsize=(11, 3.8))
    for name, e in result["methods"].items():
        axes[0].plot(t, e["nrmsd_per_step"], label=name)
    axes[0].set(xlabel="horizon (s)", ylabel="NRMSD", title="Robot NRMSD over the horizon (anchors)")
    axes[0].legend(fontsize=7)
    names = list(result["methods"])
    width = 0.8 / len(names)
    for i, name in enumerate(names):
        axes[1].bar(np.arange(7) + i * width, result["methods"][name]["nrmsd_per_joint"], width, label=name)
    axes[1].set_xticks(np.arange(7) + 0.4, ["ax1", "ax2", "ax7", "ax3", "ax4", "ax5", "ax6"])
    axes[1].set(ylabel="NRMSD", title="per joint (ABB axes, chain order)")
    save(fig, "nrmsd_horizon_joints.png")
    # predicted vs true trajectories, one test trial per gesture (paper_blocks predictions)
    shown = {}
    for rec in tests:
        shown.setdefault(rec.action, rec)
    model_names = [m.name for m in methods if m.name in ("hme", "raw_hr", "raw_r")]
    fig, axes = plt.subplots(len(shown), 3, figsize=(12, 2.6 * len(shown)), squeeze=False)
    for row, (action, rec) in enumerate(shown.items()):
        R = rec.streams["robot"]
        joints = np.argsort(R.var(0))[::-1][:3]
        for col, j in enumerate(joints):
            ax = axes[row, col]
            ax.plot(np.arange(len(R)) / 40.0, R[:, j], "k", lw=1.2, label="true")
            for name in model_names + ["gaussian"]:
                cb = res["paper_blocks"][name]
                for (trial, s), pred in zip(cb.index, np.concatenate(cb.robot_pred) if cb.robot_pred else []):
                    if trial == str(rec.trial):
                        tt = (s + np.arange(len(pred))) / 40.0
                        ax.plot(tt[tt <= len(R) / 40.0], pred[: int((tt <= len(R) / 40.0).sum()), j], lw=0.9,
                                color={"hme": "C0", "raw_hr": "C1", "raw_r": "C2", "gaussian": "C3"}[name],
                                label=name if s == cb.index[0][1] or False else None)
            ax.set_title(f"{action} (trial {rec.trial}), joint {j}", fontsize=8)
        axes[row, 0].legend(fontsize=6)
    fig.suptitle("paper_blocks: observe 10 frames, predict 30; true (black) and predicted", fontsize=9)
    save(fig, "trajectories.png")
    # Gaussian-model samples against the test trials
    gauss = next((m.b for m in methods if m.name == "gaussian"), None)
    if gauss is not None:
        rng = np.random.default_rng(0)
        fig, axes = plt.subplots(1, len(shown), figsize=(3.4 * len(shown), 3), squeeze=False)
        for i, (action, rec) in enumerate(shown.items()):
            if action not in gauss.models:
                continue
            j = int(np.argmax(rec.streams["robot"].var(0)))
            S = gauss.sample_trajectories(action, 20, rng)
            tt = np.arange(S.shape[1]) / 40.0
            axes[0, i].plot(tt, S[:, :, j].T, color="C3", alpha=0.25, lw=0.7)
            axes[0, i].plot(tt, gauss.models[action][j].mean, color="C3", lw=1.5)
            for r in tests:
                if r.action == action:
                    axes[0, i].plot(np.arange(len(r.streams["robot"])) / 40.0, r.streams["robot"][:, j], "k", lw=0.8)
            axes[0, i].set_title(f"{action}: joint {j}", fontsize=8)
        fig.suptitle("Gaussian model: samples (red) vs test trials (black)", fontsize=9)
        save(fig, "gaussian_samples.png")
    # factor analysis of d (human) and z^r (robot), first trial of each gesture
    picks = {}
    for trial, s in scores.items():
        picks.setdefault(s["action"], (trial, s))
    fig, axes = plt.subplots(len(picks), 2, figsize=(9, 2.4 * len(picks)), squeeze=False)
    for row, (action, (trial, s)) in enumerate(picks.items()):
        for col, key, title in ((0, "human_d", "human d"), (1, "robot_z", "robot z (predicted)")):
            f = s[key]
            axes[row, col].plot(np.arange(len(f)) / 40.0, f[:, 0], label="factor 1")
            axes[row, col].plot(np.arange(len(f)) / 40.0, f[:, 1], label="factor 2")
            axes[row, col].set_title(f"{action} (trial {trial}): {title}", fontsize=8)
    axes[0, 0].legend(fontsize=6)
    save(fig, "factors.png")
    return files
