"""The report of an evaluation: the paper's robot table (``table.md``) and PNG figures."""
from __future__ import annotations

from pathlib import Path

import numpy as np

LABELS = {"hme": "Human Motion Embedding (paper's method)", "raw_hr": "Raw Data HR", "raw_r": "Raw Data R",
          "hri_only": "HRI-only dynamics", "hhi_hri": "HHI + HRI dynamics", "gaussian": "Gaussian model (DTW)",
          "promp": "Interaction ProMP",
          "hold": "hold last pose (floor)", "const_vel": "constant velocity (floor)",
          "hold_first": "hold the first pose (floor)", "gesture_mean": "per-gesture mean trajectory (floor)"}
#: what a run's stages 1-2 were fitted on (``data.dynamics_data``), for the transfer table
SOURCE_LABELS = {"hhi": "human-human pairs", "hri": "human-robot data's human", "both": "both at once",
                 "hhi_then_hri": "human-human pairs, fine-tuned on the HRI humans"}


def comparison_sources(c: dict) -> list[tuple[str, str]]:
    """``(key, label)`` of every dynamics source ``metrics.json`` ``hhi_vs_hri`` (``c``) may hold:
    the run under study (``hhi_dynamics``, its own ``source`` named), then the other runs' keys
    (:data:`inference.trained.DYNAMICS_KEYS`)."""
    from inference.trained import DYNAMICS_KEYS

    own = f"the run under study ({SOURCE_LABELS.get(c.get('source'), 'human-human data')})"
    return [("hhi_dynamics", own)] + [(key, SOURCE_LABELS[src]) for src, key in DYNAMICS_KEYS.items()]


def _f(x, nd=3):
    return "-" if x is None else f"{x:.{nd}f}"


def write_table(result: dict) -> str:
    """Markdown: one row per method, our numbers under both protocols, the paper's beside."""
    paper = result["paper"]["nrmsd_mean"]
    lines = ["# Robot prediction on held-out trials", "",
             f"Test trials: {result['test_trials']['count']} ({result['test_trials']['source']}); "
             f"horizon {result['protocols']['anchors']['horizon']} frames; NRMSD = RMSD / joint range "
             "(training trials), mean over the joints. *Told the gesture*: the method receives the test trial's "
             "gesture label; the others read it from the human.", "",
             "| method | told the gesture | NRMSD (anchors) | paper formula (anchors) | NRMSD (paper_blocks) "
             "| coverage 50 / 90 % | CRPS (rad) | energy score (rad) | roughness ratio | paper's NRMSD |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    rank = list(LABELS)
    order = sorted(result["methods"], key=lambda m: rank.index(m) if m in rank else len(rank))
    for m in order:
        e = result["methods"][m]
        cov = "-" if "coverage_50" not in e else f"{e['coverage_50']:.2f} / {e['coverage_90']:.2f}"
        told = "yes" if e.get("told_gesture") else "no"
        label = LABELS.get(m, m) + (" (post-hoc calibrated spread)" if e.get("calibrated") else "")
        lines.append(f"| {label} | {told} | {_f(e.get('nrmsd_mean'))} | {_f(e.get('nrmsd_paper_formula_mean'))} "
                     f"| {_f(e.get('paper_blocks', {}).get('nrmsd_mean'))} | {cov} | {_f(e.get('crps_mean'))} "
                     f"| {_f(e.get('energy_score_mean'), 3)} | {_f(e.get('roughness_ratio'), 1)} | {_f(paper.get(m), 2)} |")
    best = min(result["methods"], key=lambda m: result["methods"][m]["nrmsd_mean"])
    best_b = min(result["methods"], key=lambda m: result["methods"][m].get("paper_blocks", {}).get("nrmsd_mean", 9))
    lines += ["", f"Best under `anchors`: **{LABELS.get(best, best)}**; under `paper_blocks`: "
                  f"**{LABELS.get(best_b, best_b)}**.", ""]
    c = result.get("hhi_vs_hri") or {}
    sources = comparison_sources(c)
    if sum(1 for k, _ in sources if c.get(k)) >= 2:
        gestures = list((c.get("hold_last_frame") or {}).get("hri_test", {}).get("per_gesture", {}))
        lines += ["## Human prediction: dynamics fitted on HHI vs on HRI humans (MSPE, m^2, mean over 1 s)", "",
                  "Stage-1 reconstruction: the human embedding's own error on the test windows (what it cannot "
                  "represent, no dynamics on top of it can predict). Per gesture: the HRI test humans.", "",
                  "| dynamics fitted on | HRI test humans | HHI test humans | stage-1 reconstruction, HRI / HHI | "
                  + " | ".join(gestures) + (" |" if gestures else ""),
                  "|---|---|---|---|" + "---|" * len(gestures)]
        for k, label in sources + [("hold_last_frame", "floor: hold the last frame")]:
            d = c.get(k)
            if not d:
                continue
            hri, hhi = d.get("hri_test", {}), d.get("hhi_test", {})
            per = hri.get("per_gesture", {})
            lines.append(f"| {label} | {_f(hri.get('mspe_mean'), 5)} | {_f(hhi.get('mspe_mean'), 5)} | "
                         f"{_f(hri.get('embedding_mse'), 5)} / {_f(hhi.get('embedding_mse'), 5)} | "
                         + " | ".join(_f(per.get(g), 5) for g in gestures) + (" |" if gestures else ""))
        lines.append("")
    ent = (result.get("entrainment") or {}).get("per_gesture", {})
    if ent:
        lines += ["## Entrainment: human hand vs predicted robot joint", "",
                  "| gesture | peak normalised cross-correlation | lag (s) | trials |", "|---|---|---|---|"]
        for a, e in ent.items():
            lines.append(f"| {a} | {e['peak_mean']:+.2f} (abs {e['abs_peak_mean']:.2f}) | {e['lag_s_mean']:+.2f} "
                         f"| {e['trials']} |")
    return "\n".join(lines) + "\n"


def figure_mspe(metrics: dict, rate_hz: float):
    """Human MSPE over the horizon, dynamics from HHI vs from HRI humans."""
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 3.6))
    c = metrics.get("hhi_vs_hri") or {}
    for key, label in comparison_sources(c):
        for test, ls in (("hri_test", "-"), ("hhi_test", "--")):
            d = (c.get(key) or {}).get(test)
            if d and d.get("mspe_per_step"):
                ax.plot(np.arange(1, len(d["mspe_per_step"]) + 1) / rate_hz, d["mspe_per_step"], ls,
                        label=f"{label}, {test.replace('_', ' ')}")
    ax.set(xlabel="horizon (s)", ylabel="MSPE (m$^2$)", title="Human prediction error over the horizon")
    ax.legend(fontsize=7)
    return fig


def figure_nrmsd(metrics: dict, rate_hz: float):
    """Robot NRMSD over the horizon and per joint, every method (anchors protocol)."""
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 3.8))
    names = [n for n, e in metrics["methods"].items() if e.get("nrmsd_per_step")]
    for name in names:
        e = metrics["methods"][name]
        axes[0].plot(np.arange(1, len(e["nrmsd_per_step"]) + 1) / rate_hz, e["nrmsd_per_step"], label=name)
    axes[0].set(xlabel="horizon (s)", ylabel="NRMSD", title="Robot NRMSD over the horizon (anchors)")
    axes[0].legend(fontsize=7)
    width = 0.8 / max(len(names), 1)
    J = len(metrics["methods"][names[0]]["nrmsd_per_joint"]) if names else 7
    for i, name in enumerate(names):
        axes[1].bar(np.arange(J) + i * width, metrics["methods"][name]["nrmsd_per_joint"], width, label=name)
    axes[1].set_xticks(np.arange(J) + 0.4, [f"j{k + 1}" for k in range(J)])
    axes[1].set(ylabel="NRMSD", title="per joint (chain order)")
    return fig


def figure_trajectories(collected: dict, tests, names: list[str], rate_hz: float):
    """``paper_blocks`` predictions against one test trial per gesture (3 most varying joints)."""
    import matplotlib.pyplot as plt

    shown = {}
    for rec in tests:
        shown.setdefault(rec.action, rec)
    fig, axes = plt.subplots(len(shown), 3, figsize=(12, 2.6 * len(shown)), squeeze=False)
    for row, (action, rec) in enumerate(shown.items()):
        R = rec.streams["robot"]
        joints = np.argsort(R.var(0))[::-1][:3]
        for col, j in enumerate(joints):
            ax = axes[row, col]
            ax.plot(np.arange(len(R)) / rate_hz, R[:, j], "k", lw=1.2, label="true")
            for c_i, name in enumerate(names):
                cb = collected["paper_blocks"].get(name)
                if cb is None or not cb.robot_pred:
                    continue
                first = True
                for (trial, s), pred in zip(cb.index, np.concatenate(cb.robot_pred)):
                    if trial != str(rec.trial):
                        continue
                    n = int(min(len(pred), len(R) - s))
                    ax.plot((s + np.arange(n)) / rate_hz, pred[:n, j], lw=0.9, color=f"C{c_i}",
                            label=name if first else None)
                    first = False
            ax.set_title(f"{action} (trial {rec.trial}), joint {j}", fontsize=8)
        axes[row, 0].legend(fontsize=6)
    fig.suptitle("paper_blocks: observe 10 frames, predict 30; true (black) and predicted", fontsize=9)
    return fig


def figure_gaussian_samples(gauss, tests, rate_hz: float):
    """Samples of the Gaussian model against the test trials, one gesture per panel."""
    import matplotlib.pyplot as plt

    shown = {}
    for rec in tests:
        shown.setdefault(rec.action, rec)
    rng = np.random.default_rng(0)
    fig, axes = plt.subplots(1, len(shown), figsize=(3.4 * len(shown), 3), squeeze=False)
    for i, (action, rec) in enumerate(shown.items()):
        if action not in gauss.models:
            continue
        j = int(np.argmax(rec.streams["robot"].var(0)))
        S = gauss.sample_trajectories(action, 20, rng)
        tt = np.arange(S.shape[1]) / rate_hz
        axes[0, i].plot(tt, S[:, :, j].T, color="C3", alpha=0.25, lw=0.7)
        axes[0, i].plot(tt, gauss.models[action][j].mean, color="C3", lw=1.5)
        for r in tests:
            if r.action == action:
                axes[0, i].plot(np.arange(len(r.streams["robot"])) / rate_hz, r.streams["robot"][:, j], "k", lw=0.8)
        axes[0, i].set_title(f"{action}: joint {j}", fontsize=8)
    fig.suptitle("Gaussian model: samples (red) vs test trials (black)", fontsize=9)
    return fig


def figure_factors(scores: dict, rate_hz: float):
    """Factor analysis of ``d`` (human) and ``z^r`` (robot), first test trial of each gesture."""
    import matplotlib.pyplot as plt

    picks = {}
    for trial, s in scores.items():
        picks.setdefault(s["action"], (trial, s))
    fig, axes = plt.subplots(len(picks), 2, figsize=(9, 2.4 * len(picks)), squeeze=False)
    for row, (action, (trial, s)) in enumerate(picks.items()):
        for col, key, title in ((0, "human_d", "human d"), (1, "robot_z", "robot z (predicted)")):
            f = s[key]
            axes[row, col].plot(np.arange(len(f)) / rate_hz, f[:, 0], label="factor 1")
            axes[row, col].plot(np.arange(len(f)) / rate_hz, f[:, 1], label="factor 2")
            axes[row, col].set_title(f"{action} (trial {trial}): {title}", fontsize=8)
    axes[0, 0].legend(fontsize=6)
    return fig


def save_png(fig, path: Path) -> str:
    """Write a figure atomically as PNG and close it; returns the file name."""
    import matplotlib.pyplot as plt

    from recordings.atomic import atomic_path

    with atomic_path(Path(path)) as tmp:
        fig.savefig(tmp, dpi=110, bbox_inches="tight", format="png")
    plt.close(fig)
    return Path(path).name


def write_figures(out: Path, ev) -> list[str]:
    """The evaluation's PNG figures (each drawn by one of the ``figure_*`` functions)."""
    import matplotlib

    matplotlib.use("Agg")
    rate = ev.setup.main.rate_hz
    tests = list(ev.setup.tests)
    models = [m.name for m in ev.setup.methods if m.name in ("hme", "raw_hr", "raw_r")] + ["gaussian"]
    files = [save_png(figure_mspe(ev.metrics, rate), out / "mspe_horizon.png"),
             save_png(figure_nrmsd(ev.metrics, rate), out / "nrmsd_horizon_joints.png"),
             save_png(figure_trajectories(ev.collected, tests, models, rate), out / "trajectories.png")]
    gauss = next((m for m in ev.setup.methods if m.name == "gaussian"), None)
    if gauss is not None:
        files.append(save_png(figure_gaussian_samples(gauss, tests, rate), out / "gaussian_samples.png"))
    if ev.scores:
        files.append(save_png(figure_factors(ev.scores, rate), out / "factors.png"))
    return files
