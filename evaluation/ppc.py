"""Posterior predictive checks with ArviZ: InferenceData, calibration, figures.

For every method that samples (the paper's method, Raw HR, Raw R, the Gaussian model,
the ProMP), the ``anchors`` protocol's posterior-predictive samples are arranged as

    posterior_predictive.robot  (chain, draw, trial, anchor, step, joint)   rad
    posterior_predictive.human  (chain, draw, trial, anchor, step, coord)   m   (the paper's method)
    observed_data.robot / human (trial, anchor, step, joint|coord)         the truth
    constant_data.trial_length (trial), anchor_frame (trial, anchor), mask (trial, anchor, step)

with trials padded to the largest anchor count (NaN, ``mask`` False) and coordinates
named by trial id and channel (``az.from_dict``; one chain, the samples as draws).
Calibration: empirical coverage of the central 50 % and 90 % intervals per horizon step
and joint, and the PIT values (the fraction of samples below the truth), whose ECDF a
calibrated model keeps on the diagonal. An interval between the empirical quantiles of
``S`` samples covers a draw of the same distribution only with probability about
``level * (S - 1) / (S + 1)`` (0.865 for 90 % at S = 50); ``calibration.json`` states this
finite-sample reference beside each coverage (``expected_if_calibrated_50/90``).
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from recordings import HUMAN_CHANNELS, ROBOT_CHANNELS
from recordings.atomic import atomic_path, write_text



def _pad(parts: list[np.ndarray], n_max: int, axis: int) -> np.ndarray:
    out = []
    for p in parts:
        pad = [(0, 0)] * p.ndim
        pad[axis] = (0, n_max - p.shape[axis])
        out.append(np.pad(p.astype(float), pad, constant_values=np.nan))
    return np.stack(out, axis=axis)          # the trial axis goes just before the anchor axis


def inference_data(c, trials: list, *, horizon: int):
    """ArviZ InferenceData of one method's ``Collected`` (anchors protocol)."""
    import arviz as az

    index = c.index
    trial_ids = [str(r.trial) for r in trials]
    counts = {t: sum(1 for tr, _ in index if tr == t) for t in trial_ids}
    keep = [t for t in trial_ids if counts[t]]
    n_max = max(counts.values())
    bounds = np.cumsum([0] + [counts[t] for t in keep])
    split = lambda arr, axis: [np.take(arr, np.arange(bounds[i], bounds[i + 1]), axis=axis) for i in range(len(keep))]
    S = c.cat("robot_samples")            # (S, N, H, 7)
    truth, mask = c.cat("robot_true"), c.cat("robot_mask")
    anchors = [np.array([a for tr, a in index if tr == t], float) for t in keep]
    pp = {"robot": _pad(split(S, 1), n_max, 1)[None]}               # (1, S, trial, anchor, H, 7)
    obs = {"robot": _pad(split(truth, 0), n_max, 0)}
    dims = {"robot": ["trial", "anchor", "step", "joint"]}
    coords = {"trial": keep, "anchor": np.arange(n_max), "step": np.arange(1, horizon + 1),
              "joint": list(ROBOT_CHANNELS), "coord": list(HUMAN_CHANNELS)}
    if c.human_samples:
        pp["human"] = _pad(split(c.cat("human_samples"), 1), n_max, 1)[None]
        obs["human"] = _pad(split(c.cat("human_true"), 0), n_max, 0)
        dims["human"] = ["trial", "anchor", "step", "coord"]
    lengths = np.array([len(r.streams["robot"]) for r in trials if str(r.trial) in keep])
    const = {"trial_length": lengths, "anchor_frame": _pad(anchors, n_max, 0),
             "mask": np.nan_to_num(_pad(split(mask.astype(float), 0), n_max, 0), nan=0.0).astype(bool)}
    cdims = {"trial_length": ["trial"], "anchor_frame": ["trial", "anchor"], "mask": ["trial", "anchor", "step"]}
    return az.from_dict(posterior_predictive=pp, observed_data=obs, constant_data=const, coords=coords,
                        dims={**dims, **cdims})


def pit_values(samples: np.ndarray, truth: np.ndarray, mask: np.ndarray | None = None, *,
               seed: int = 0) -> np.ndarray:
    """``samples (S, N, H, J)``, ``truth (N, H, J)`` -> randomised PIT values of the unmasked truths (flat).

    With ``k`` of the ``S`` samples below the truth, the PIT is ``(k + u) / (S + 1)``, ``u ~ U(0, 1)``
    (seeded): for a calibrated predictive ``k`` is uniform on ``0..S``, so this is exactly uniform on
    ``[0, 1]``. The plain fraction ``k / S`` is not: it is off the uniform CDF by up to ``1 / (S + 1)``
    (0.0099 at S = 100), more than ArviZ's band is wide for ~10^5 values (about +-0.003), so a
    calibrated model would leave the band."""
    samples = np.asarray(samples, float)
    k = (samples < np.asarray(truth, float)[None]).sum(0)
    pit = (k + np.random.default_rng(seed).uniform(size=k.shape)) / (samples.shape[0] + 1)
    if mask is not None:
        pit = pit[np.broadcast_to(mask[..., None], pit.shape)]
    return pit.reshape(-1)


#: PIT ECDF check: evaluation points on [0, 1], and ArviZ's simultaneous band (cached per sample size)
PIT_POINTS = np.linspace(0.0, 1.0, 101)
_BANDS: dict = {}


def pit_band(n: int, *, prob: float = 0.95, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """ArviZ's simultaneous ``prob`` band ``(lower, upper)`` of the ECDF of ``n`` iid uniform values at
    :data:`PIT_POINTS` (``arviz.stats.ecdf_utils.ecdf_confidence_band``, simulated, seeded): what
    ``pit_ecdf.png`` draws."""
    key = (int(n), float(prob), int(seed))
    if key not in _BANDS:
        from arviz.stats.ecdf_utils import ecdf_confidence_band

        rng = np.random.default_rng(seed)
        _BANDS[key] = ecdf_confidence_band(int(n), PIT_POINTS, PIT_POINTS, prob=prob, method="simulated",
                                           rvs=lambda size, random_state=None: rng.uniform(size=size))
    return _BANDS[key]


def pit_ecdf(pit: np.ndarray, *, prob: float = 0.95) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``pit (n,)`` -> its ECDF at :data:`PIT_POINTS` and :func:`pit_band`'s ``(lower, upper)`` for ``n`` values."""
    pit = np.sort(np.asarray(pit, float))
    lo, hi = pit_band(len(pit), prob=prob)
    return np.searchsorted(pit, PIT_POINTS, side="right") / len(pit), lo, hi


def pit_check(pit: np.ndarray, *, prob: float = 0.95) -> dict:
    """``pit (n,)`` -> ``pit_ecdf_max_deviation`` (the largest ``|ECDF(x) - x|`` over
    :data:`PIT_POINTS`), ``pit_ecdf_band_95`` (the band's largest half-width there) and
    ``pit_ecdf_in_band_95`` (the ECDF inside the band at every point). The band assumes independent
    values; the PIT values of one anchor's steps and joints are not, so it is a strict test."""
    if len(pit) < 2:
        return {}
    ecdf, lo, hi = pit_ecdf(pit, prob=prob)
    tag = f"{round(prob * 100):d}"
    return {"pit_ecdf_max_deviation": float(np.abs(ecdf - PIT_POINTS).max()),
            f"pit_ecdf_band_{tag}": float(np.maximum(PIT_POINTS - lo, hi - PIT_POINTS).max()),
            f"pit_ecdf_in_band_{tag}": bool(np.all((ecdf >= lo) & (ecdf <= hi)))}


def finite_sample_coverage(level: float, samples: int) -> float:
    """Coverage of the central ``level`` interval between empirical quantiles of ``samples``
    draws, for a new draw of the same distribution: about ``level (S - 1) / (S + 1)``."""
    return float(level * (samples - 1) / (samples + 1))


def _calibration_entry(c, *, raw: bool = False) -> dict | None:
    cov = c.coverage(raw=raw)
    if cov is None:
        return None
    e = {}
    for key, v in cov.items():
        k = key.split("_")[1]
        e[key] = v["overall"]
        e[f"per_step_{k}"] = v["per_step"]
        e[f"per_joint_{k}"] = v["per_joint"]
    S = c.cat("robot_samples_raw" if raw else "robot_samples")
    e["samples"] = int(S.shape[0])
    e["predictions"] = int(S.shape[1])
    for lv in (50, 90):
        e[f"expected_if_calibrated_{lv}"] = finite_sample_coverage(lv / 100, int(S.shape[0]))
    e.update(c.scores(raw=raw) or {})
    e.update(pit_check(_pit(c, raw=raw)))
    return e


def _pit(c, *, raw: bool = False) -> np.ndarray:
    """:func:`pit_values` of a method's pooled robot samples (``raw``: the model's own), computed
    once per method and kept on ``c`` (``calibration.json`` and ``pit_ecdf.png`` read the same values)."""
    key = ("raw" if raw else "samples", len(c.robot_samples))
    cache = c.__dict__.setdefault("_pit_cache", {})
    if key not in cache:
        cache[key] = pit_values(c.cat("robot_samples_raw" if raw else "robot_samples"), c.cat("robot_true"),
                                c.cat("robot_mask"))
    return cache[key]


def calibration(collected: dict) -> dict:
    """``{method: {coverage_50, coverage_90, per_step_50, per_step_90, per_joint_50,
    per_joint_90, crps_mean, crps_per_step, crps_per_joint, energy_score_mean,
    roughness_ratio, ...}}``; a method whose samples were post-hoc calibrated reports the
    calibrated predictive and, under ``raw``, the model's own."""
    out = {}
    for name, c in collected.items():
        e = _calibration_entry(c)
        if e is None:
            continue
        if c.calibrated:
            e["calibrated"] = True
            e["raw"] = _calibration_entry(c, raw=True)
        out[name] = e
    return out


def write_ppc(out: Path, collected: dict, trials: list, *, horizon: int, rate_hz: float = 40.0,
              figures: bool = True) -> dict:
    """NetCDF per method, ``calibration.json`` and the figures; returns the calibration."""
    import matplotlib

    matplotlib.use("Agg")
    from .report import save_png

    out.mkdir(parents=True, exist_ok=True)
    cal = calibration(collected)
    files = {}
    for name in cal:
        idata = inference_data(collected[name], trials, horizon=horizon)
        with atomic_path(out / f"ppc_{name}.nc") as tmp:
            idata.to_netcdf(str(tmp), engine="h5netcdf")
        files[name] = f"ppc_{name}.nc"
    result = {"methods": cal, "netcdf": files, "horizon": horizon,
              "note": "coverage of the central 50 % / 90 % predictive intervals over all test anchors, steps "
                      "and joints; a calibrated model covers 0.5 / 0.9, or expected_if_calibrated_* with "
                      "its finite number of samples"}
    if figures and cal:
        result["figures"] = [save_png(figure_coverage(cal, horizon, rate_hz), out / "coverage_per_step.png"),
                             save_png(figure_pit(collected, cal), out / "pit_ecdf.png"),
                             save_png(figure_crps(cal, horizon, rate_hz), out / "crps_per_step.png"),
                             save_png(figure_overlay(collected, trials, cal, horizon, rate_hz), out / "overlay_hdi.png")]
    write_text(out / "calibration.json", json.dumps(result, indent=1))
    return result


def figure_coverage(cal: dict, horizon: int, rate_hz: float):
    """Coverage of the central 50 % and 90 % intervals per horizon step, every method, nominal lines."""
    import matplotlib.pyplot as plt

    t = np.arange(1, horizon + 1) / rate_hz
    fig, axes = plt.subplots(1, 2, figsize=(11, 3.6))
    for c, (name, e) in enumerate(cal.items()):
        for ax, k in zip(axes, (50, 90)):
            ax.plot(t, e[f"per_step_{k}"], color=f"C{c}", label=name)
            if e.get("raw"):
                ax.plot(t, e["raw"][f"per_step_{k}"], color=f"C{c}", ls="--", lw=0.8, label=f"{name} (raw)")
    for ax, k in zip(axes, (50, 90)):
        ax.axhline(k / 100, color="k", ls="--", lw=0.8)
        ax.set(xlabel="horizon (s)", ylabel="empirical coverage", title=f"central {k} % interval", ylim=(0, 1))
    axes[0].legend(fontsize=7)
    return fig


def figure_crps(cal: dict, horizon: int, rate_hz: float):
    """CRPS (rad, mean over joints and anchors) per horizon step, every method; the model's
    own predictive dashed where a post-hoc calibration is applied."""
    import matplotlib.pyplot as plt

    t = np.arange(1, horizon + 1) / rate_hz
    fig, ax = plt.subplots(figsize=(6, 3.6))
    for k, (name, e) in enumerate(cal.items()):
        ax.plot(t, e["crps_per_step"], color=f"C{k}", label=name)
        if e.get("raw"):
            ax.plot(t, e["raw"]["crps_per_step"], color=f"C{k}", ls="--", lw=0.8, label=f"{name} (raw)")
    ax.set(xlabel="horizon (s)", ylabel="CRPS (rad)", title="CRPS per horizon step (lower is better)")
    ax.legend(fontsize=7)
    return fig


def figure_pit(collected: dict, cal: dict):
    """PIT ECDF minus the uniform, with ArviZ's simultaneous band, one panel per method."""
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(cal), figsize=(3.2 * len(cal), 3), squeeze=False)
    for ax, name in zip(axes[0], cal):
        c = collected[name]
        ecdf, lo, hi = pit_ecdf(_pit(c))
        ax.fill_between(PIT_POINTS, lo - PIT_POINTS, hi - PIT_POINTS, color="0.85", label="95 % band (ArviZ)")
        ax.plot(PIT_POINTS, ecdf - PIT_POINTS, color="C0", label="PIT ECDF - uniform")
        ax.axhline(0, color="k", lw=0.6)
        ax.set(xlabel="PIT", ylim=(min(-0.05, float((ecdf - PIT_POINTS).min()) * 1.2),
                                   max(0.05, float((ecdf - PIT_POINTS).max()) * 1.2)))
        ax.set_title(f"{name}: PIT ECDF - uniform", fontsize=8)
        ax.legend(fontsize=6)
    return fig


def figure_overlay(collected: dict, trials: list, cal: dict, horizon: int, rate_hz: float):
    """Sampled vs observed trajectories with 90 % HDI bands, one trial, three anchors, per joint."""
    import arviz as az
    import matplotlib.pyplot as plt

    name = "hme" if "hme" in cal else next(iter(cal))
    c = collected[name]
    S = c.cat("robot_samples")
    trial = c.index[0][0]
    rows = [i for i, (tr, _) in enumerate(c.index) if tr == trial]
    picks = rows[:: max(1, len(rows) // 3)][:3]
    rec = next(r for r in trials if str(r.trial) == trial)
    R = rec.streams["robot"]
    fig, axes = plt.subplots(7, 1, figsize=(9, 12), sharex=True)
    for j in range(7):
        ax = axes[j]
        ax.plot(np.arange(len(R)) / rate_hz, R[:, j], "k", lw=0.9)
        for i in picks:
            a = c.index[i][1]
            tt = (a + np.arange(horizon)) / rate_hz
            hdi = az.hdi(S[:, i, :, j][:, None, :].transpose(1, 0, 2), hdi_prob=0.9)   # (H, 2)
            ax.fill_between(tt, hdi[:, 0], hdi[:, 1], color="C0", alpha=0.3)
            ax.plot(tt, np.median(S[:, i, :, j], 0), color="C0", lw=1)
        ax.set_ylabel(ROBOT_CHANNELS[j].replace("yumi_r_", ""), fontsize=7)
    axes[0].set_title(f"{name}: 90 % HDI of the posterior predictive at three anchors, trial {trial} ({rec.action})",
                      fontsize=8)
    axes[-1].set_xlabel("time (s)")
    return fig


def ppc_of(ev, out) -> dict:
    """Posterior predictive checks of an :class:`~evaluation.evaluate.Evaluation` that drew
    samples (``spec.samples >= 2``): no method is fitted or sampled again."""
    if ev.spec.samples < 2:
        raise ValueError(f"posterior predictive checks need samples >= 2, got {ev.spec.samples}")
    tests = list(ev.setup.tests)
    sampling = {m.name for m in ev.setup.methods if m.samples}
    collected = {k: c for k, c in ev.collected["anchors"].items() if k in sampling}
    result = write_ppc(Path(out), collected, tests, horizon=ev.spec.horizon, rate_hz=ev.setup.main.rate_hz)
    result["test_trials"] = [str(r.trial) for r in tests]
    result["runs"] = {k: str(r.path) for k, r in ev.setup.by_role.items()}
    if ev.setup.members:
        from .evaluate import ensemble_entry

        result["ensemble"] = ensemble_entry(ev.setup)
    write_text(Path(out) / "calibration.json", json.dumps(result, indent=1))
    return result


def run_ppc(runs: list, hri: str, out, *, spec=None, fit_missing: bool = True, progress: bool = True,
            average_runs: bool = False) -> dict:
    """``ibg ppc``: posterior-predictive samples of every sampling method on the test trials
    (``average_runs``: the main role's runs as one method, :func:`evaluation.evaluate.setup`)."""
    from .evaluate import Evaluation, setup
    from .protocol import ProtocolSpec, run_protocols

    spec = spec or ProtocolSpec(samples=100)
    if spec.samples < 2:
        raise ValueError(f"posterior predictive checks need samples >= 2, got {spec.samples}")
    out = Path(out)
    st = setup(runs, hri, out, fit_missing=fit_missing, progress=progress, average_runs=average_runs)
    methods = [m for m in st.methods if m.samples]
    res = run_protocols(methods, list(st.tests), spec, protocols=("anchors",))
    st.methods = methods
    return ppc_of(Evaluation({}, res, st, spec, {}), out)
