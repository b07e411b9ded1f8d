"""``ibg demo``: the whole pipeline on the embedded synthetic data, end to end.

Synthetic human-human and human-robot data (simulated kinesthetic teaching on the YuMi
model); all four stages with ``configs/demo.toml``; evaluation against every baseline on
fresh synthetic test trials (the predictive calibrated post hoc on the run's validation trials first);
posterior predictive checks; one closed-loop
interaction in the simulator. Prints the table and where everything is.
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

CONFIGS = Path(__file__).resolve().parents[2] / "configs"


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("demo", help="the whole pipeline on synthetic data (10-12 minutes on 2 cores)",
                       description=__doc__.splitlines()[0])
    p.add_argument("--out", default="runs/demo", metavar="DIR", help="output folder (default runs/demo)")
    p.add_argument("--config", default=str(CONFIGS / "demo.toml"), help="variant (default configs/demo.toml)")
    p.add_argument("--samples", type=int, default=30, help="posterior-predictive samples per anchor (default 30)")
    p.add_argument("--render", choices=("mp4", "png", "none"), default="mp4")
    p.set_defaults(func=cmd_demo)


def cmd_demo(args: argparse.Namespace) -> int:
    from evaluation.calibrate import ensure_calibrated
    from evaluation.evaluate import evaluate
    from evaluation.ppc import ppc_of
    from evaluation.protocol import ProtocolSpec
    from inference.run import train_run
    from inference.variant import VariantError, load_variant
    from recordings import load, save_hhi, save_hri
    from recordings.synthetic import synth_human_human, synth_human_robot
    from simulation.closed_loop import closed_loop

    from .interact import _threads

    t0 = time.perf_counter()
    out = Path(args.out)
    data = out / "data"
    v = load_variant(args.config)
    steps = {}

    def step(name, t):
        steps[name] = round(time.perf_counter() - t, 1)
        print(f"[demo] {name}: {steps[name]} s")

    t = time.perf_counter()
    paths = {"hhi": data / "hhi.npz", "hri": data / "hri.npz", "hri_test": data / "hri_test.npz",
             "hhi_test": data / "hhi_test.npz"}
    if not all(p.exists() for p in paths.values()):
        save_hhi(synth_human_human(seed=v.seed), paths["hhi"])
        save_hri(synth_human_robot(seed=v.seed), paths["hri"])
        save_hri(synth_human_robot(seed=v.seed + 1, scale=0.25), paths["hri_test"])
        save_hhi(synth_human_human(seed=v.seed + 1, scale=0.1), paths["hhi_test"])
    step("synthetic data", t)
    t = time.perf_counter()
    run = out / "run"
    try:
        train_run(v, run, hhi=str(paths["hhi"]), hri=str(paths["hri"]), resume=True, progress=True)
    except VariantError:
        import shutil

        print(f"[demo] {run} holds a run of another variant: starting it afresh")
        shutil.rmtree(run)
        train_run(v, run, hhi=str(paths["hhi"]), hri=str(paths["hri"]), progress=True)
    step("training (4 stages)", t)
    t = time.perf_counter()
    ensure_calibrated(run)      # on the run's validation trials, as `ibg calibrate RUN` (the model's own under 'raw')
    step("post-hoc calibration of the predictive", t)
    t = time.perf_counter()
    spec = ProtocolSpec(samples=args.samples)
    ev = evaluate([run], str(paths["hri_test"]), out / "report", hhi=str(paths["hhi_test"]), spec=spec)
    step("open-loop evaluation", t)
    t = time.perf_counter()
    cal = ppc_of(ev, out / "ppc")
    step("posterior predictive checks", t)
    t = time.perf_counter()
    _threads(1)
    tests = list(load(paths["hri_test"]))
    one_each = ",".join(str(next(i for i, r in enumerate(tests) if r.action == a))
                        for a in dict.fromkeys(r.action for r in tests))
    fitted = [out / "report" / "fitted" / r for r in ("raw_hr", "raw_r")]
    cl = closed_loop([run, *[f for f in fitted if f.exists()]], str(paths["hri_test"]), out / "closed_loop",
                     trials=one_each, videos=args.render == "mp4")
    step("closed loop (every method, both starts, one trial per gesture)", t)
    print()
    print((out / "report" / "table.md").read_text())
    print("calibration (coverage of the central 50 % / 90 % intervals):")
    for k, e in cal["methods"].items():
        own = e.get("raw")
        print(f"  {k:<9} {e['coverage_50']:.2f} / {e['coverage_90']:.2f}"
              + (f" post-hoc calibrated, the model's own {own['coverage_50']:.2f} / {own['coverage_90']:.2f}" if own else "")
              + f"  (a calibrated model, {e['samples']} samples: "
              f"{e['expected_if_calibrated_50']:.2f} / {e['expected_if_calibrated_90']:.2f})")
    print()
    print((out / "closed_loop" / "table.md").read_text())
    print(f"report:      {out / 'report'} (metrics.json, table.md, {len(ev.metrics.get('figures', []))} figures)")
    print(f"ppc:         {out / 'ppc'} (calibration.json, NetCDF, figures)")
    print(f"closed loop: {out / 'closed_loop'} (closed_loop.json, table.md, closed_loop.png)")
    for g, path in (cl.get("videos") or {}).items():
        print(f"video:       {path}")
    print(f"total:       {time.perf_counter() - t0:.0f} s")
    return 0
