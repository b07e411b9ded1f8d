"""Wall time, steps per second and peak memory of each training stage on the real data.

Stages 1-2 on NuiSI (``../shared/data/nuisi/hhi.npz``), stages 3-4 on the YuMi training
trials (``../shared/data/buetepage_hri/train.npz``), with ``configs/paper.toml`` (or
``--config``). ``--compare FILE`` fits a second variant on the same data in the same run
and prints the ratios, since these machines are noisy: ``benchmarks/whole_trials.toml`` is
the previous code path (stages 2 and 4 back-propagating through whole trials),
``benchmarks/before_regularisers.toml`` paper.toml without its stage-4 regularisers.
``--compare-previous`` fits the same variant a second time on the code path before 2026-12-21
(``nn.GRU``'s sequence pass instead of :mod:`pgm.fused_gru`'s kernels, stage 2's heads on every
frame instead of the scored ones, torch's ``linear`` backward instead of :mod:`pgm.linear`'s, the JSD
through ``log_prob`` instead of :func:`pgm.divergences.jsd_mc`'s short form, stage 4's segment starts
on the numpy mirrors instead of :mod:`pgm.segment_starts`' loop, the segments with gradients in eager
torch instead of :mod:`pgm.segment_roll`'s kernels, ``dist.Normal`` instead of
:class:`pgm.embedding.ChannelNormal`, stage 4's masked windows element by element instead of
:class:`pgm.window_likelihood.WindowNormal`: the same model and loss; with two threads the segments'
rollouts are also split between them, :mod:`pgm.segment_roll`). Peak memory
is the process's maximum resident set size. One fit is timed: a variant with ``members = K``
(paper.toml: 4) fits K of them, which the output states.

``--compare-blas`` fits the same variant a second time with the training kernels' BLAS at its own thread
count (:data:`pgm.kernels.TRAINING_ONE_BLAS` off, the code path before 2026-12-24).

``--compare-whole`` fits the same variant a second time with stage 4's free-running rollouts in two passes, the
segment starts' and the segments' (:data:`pgm.segment_roll.WHOLE` off, the code path before 2026-12-25), instead
of one pass over the whole rollout kept as its segments.

``--workers N`` times the whole ensemble run instead (``inference.run.train_run``, all stages):
its K members one after another (``workers = 1``, the previous code path) and N at a time in
worker processes, in the same run, with the ratio and the largest worker's peak memory.

    python benchmarks/train.py [--config configs/paper.toml] [--compare benchmarks/whole_trials.toml] [--stages 1,2,3,4]
    python benchmarks/train.py --compare-previous
    python benchmarks/train.py --compare-blas
    python benchmarks/train.py --compare-whole [--stages 4]
    python benchmarks/train.py --workers 2 [--config configs/paper.toml]
"""
from __future__ import annotations

import argparse
import contextlib
import io
import json
import re
import resource
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT.parent / "shared" / "data"


def peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


#: the switches of the code paths added on 2026-12-21 (module, attribute): the previous path sets them False
SWITCHES = (("pgm.fused_gru", "ENABLED"), ("pgm.dynamics", "TaskDynamics.score_frames_only"), ("pgm.linear", "ENABLED"),
            ("pgm.divergences", "FAST_JSD"), ("pgm.segment_starts", "ENABLED"), ("pgm.embedding", "CHANNEL_NORMAL"),
            ("pgm.segment_roll", "ENABLED"), ("pgm.window_likelihood", "ENABLED"), ("pgm.segment_roll", "WHOLE"))


@contextlib.contextmanager
def previous_code_path():
    """The training code path before 2026-12-21: ``nn.GRU``, stage 2's heads on every frame, torch's own
    ``linear`` backward, the JSD through ``log_prob``, stage 4's segment starts on the numpy mirrors, its
    segments with gradients in eager torch, the normal likelihood over its expanded scale and the masked
    windows element by element (the same model, loss and random draws)."""
    import importlib

    def owner(module, attr):
        obj = importlib.import_module(module)
        *path, name = attr.split(".")
        for p in path:
            obj = getattr(obj, p)
        return obj, name

    targets = [owner(m, a) for m, a in SWITCHES]
    saved = [getattr(o, n) for o, n in targets]
    for o, n in targets:
        setattr(o, n, False)
    try:
        yield
    finally:
        for (o, n), v in zip(targets, saved):
            setattr(o, n, v)


def fit(config: str, hhi: str, hri: str, stages: list[int], label: str) -> dict:
    from inference import checkpoint as ckpt
    from inference.data import load_source, prepare
    from inference.run import resolve_sources, write_run_data
    from inference.staged import train_stages
    from inference.variant import dump_variant, load_variant

    v = resolve_sources(load_variant(config), hhi, hri)
    out = Path(tempfile.mkdtemp(prefix=f"ibg-bench-{label}-"))
    ckpt.write_config(out, dump_variant(v))
    t0 = time.perf_counter()
    hri_ds = load_source(v.data.hri, "hri", seed=v.seed)
    data = prepare(v, load_source(v.data.hhi, "hhi", seed=v.seed), hri_ds)
    write_run_data(out, v, data, hri_ds)
    rows = {"data": {"seconds": round(time.perf_counter() - t0, 2)}}
    print(f"[{label}] data preparation: {rows['data']['seconds']:.1f} s", flush=True)
    for stage in (1, 2, 3, 4):
        if stage not in stages and stage > max(stages):
            break
        t = time.perf_counter()
        res = train_stages(v, data, out, stages=[stage], progress=False)[stage]
        dt = time.perf_counter() - t
        rows[stage] = {"seconds": round(dt, 2), "steps": res.steps, "steps_per_s": round(res.steps / dt, 2),
                       "best_val": res.best_val, "peak_rss_mb": round(peak_rss_mb(), 1)}
        print(f"[{label}] stage {stage}: {dt:6.1f} s, {res.steps} steps ({res.steps / dt:.2f}/s), "
              f"best val {'-' if res.best_val is None else f'{res.best_val:.4g}'}, peak RSS {peak_rss_mb():.0f} MB", flush=True)
    rows["total_s"] = round(sum(r["seconds"] for r in rows.values() if isinstance(r, dict)), 1)
    rows["run"] = str(out)
    rows["members"] = v.members
    print(f"[{label}] total {rows['total_s']} s -> {out}")
    if v.members > 1:      # one fit is timed; an ensemble run (members = K) fits K of them, one after another
        print(f"[{label}] the variant is an ensemble of {v.members} such fits (members = {v.members}): "
              f"`ibg train` takes about {v.members} x {rows['total_s']} s = {v.members * rows['total_s']:.0f} s")
    return rows


def ensemble(config: str, hhi: str, hri: str, workers: int) -> dict:
    """The whole ensemble run of ``config``, members one after another and ``workers`` at a time."""
    from inference.run import train_run
    from inference.variant import load_variant

    v = load_variant(config)
    rows = {"members": v.members}
    for n in (1, workers):
        out = Path(tempfile.mkdtemp(prefix=f"ibg-bench-workers{n}-"))
        t = time.perf_counter()
        if n == 1:
            train_run(v, out, hhi=hhi, hri=hri, workers=1, progress=False)
        else:      # the workers report their own peaks (VmHWM) in their lines
            buf = io.StringIO()
            with contextlib.redirect_stdout(buf):
                train_run(v, out, hhi=hhi, hri=hri, workers=n, progress=True)
            print(buf.getvalue(), end="", flush=True)
        dt = time.perf_counter() - t
        peak = (peak_rss_mb() if n == 1 else
                max((float(x) for x in re.findall(r"peak (\d+) MB", buf.getvalue())), default=float("nan")))
        rows[f"workers_{n}"] = {"seconds": round(dt, 1), "run": str(out), "peak_rss_mb": round(peak, 1)}
        print(f"[workers {n}] {v.members} members in {dt:.1f} s ({dt / v.members:.1f} s per member), peak RSS "
              f"{rows[f'workers_{n}']['peak_rss_mb']:.0f} MB{' (largest worker)' if n > 1 else ''}", flush=True)
    a, b = rows["workers_1"]["seconds"], rows[f"workers_{workers}"]["seconds"]
    rows["speedup"] = round(a / max(b, 1e-9), 2)
    print(f"workers {workers} vs 1: {rows['speedup']:.2f}x faster ({b:.1f} s vs {a:.1f} s)")
    return rows


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--config", default=str(ROOT / "configs" / "paper.toml"))
    ap.add_argument("--compare", default=None, help="a second variant file, fitted in the same run")
    ap.add_argument("--compare-previous", action="store_true",
                    help="fit the variant again on the code path before 2026-12-21 (every switch of SWITCHES off)")
    ap.add_argument("--compare-blas", action="store_true",
                    help="fit the variant again with the training kernels' BLAS at its own thread count (the code "
                         "path before 2026-12-24: pgm.kernels.TRAINING_ONE_BLAS off)")
    ap.add_argument("--compare-whole", action="store_true",
                    help="fit the variant again with stage 4's rollouts in a segment starts' pass and a segments' "
                         "pass (the code path before 2026-12-25: pgm.segment_roll.WHOLE off)")
    ap.add_argument("--hhi", default=str(DATA / "nuisi" / "hhi.npz"))
    ap.add_argument("--hri", default=str(DATA / "buetepage_hri" / "train.npz"))
    ap.add_argument("--stages", default="1,2,3,4")
    ap.add_argument("--workers", type=int, default=0,
                    help="time the whole ensemble run with its members one after another and N at a time")
    args = ap.parse_args()
    for p in (args.hhi, args.hri):
        if not Path(p).exists():
            print(f"skipped: real data not found at {p}", file=sys.stderr)
            return 0
    if args.workers:
        print(json.dumps({"ensemble": ensemble(args.config, args.hhi, args.hri, args.workers)}))
        return 0
    stages = [int(s) for s in args.stages.split(",")]
    if sum(map(bool, (args.compare, args.compare_previous, args.compare_blas, args.compare_whole))) > 1:
        ap.error("--compare, --compare-previous, --compare-blas and --compare-whole: choose one")   # before a fit
    res = {"config": fit(args.config, args.hhi, args.hri, stages, "config")}
    one_switch = {"compare_blas": ("pgm.kernels", "TRAINING_ONE_BLAS", "blas-threads"),
                  "compare_whole": ("pgm.segment_roll", "WHOLE", "two-passes")}
    chosen = [key for key in one_switch if getattr(args, key)]
    if chosen:                   # the variant again with one switch of the code path off
        import importlib

        module, attr, label = one_switch[chosen[0]]
        owner = importlib.import_module(module)
        saved = getattr(owner, attr)
        setattr(owner, attr, False)
        try:
            res["compare"] = fit(args.config, args.hhi, args.hri, stages, label)
        finally:
            setattr(owner, attr, saved)
    elif args.compare_previous:
        with previous_code_path():
            res["compare"] = fit(args.config, args.hhi, args.hri, stages, "previous")
    elif args.compare:
        res["compare"] = fit(args.compare, args.hhi, args.hri, stages, "compare")
    if "compare" in res:
        print("ratios compare / config (time; > 1: the config is faster):")
        for k in ["data"] + [s for s in (1, 2, 3, 4) if s in res["config"]]:
            a, b = res["config"][k]["seconds"], res["compare"][k]["seconds"]
            print(f"  {k}: {b / max(a, 1e-9):.2f}x  ({b:.1f} s vs {a:.1f} s)")
        print(f"  total: {res['compare']['total_s'] / max(res['config']['total_s'], 1e-9):.2f}x")
    print(json.dumps(res, default=str))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
