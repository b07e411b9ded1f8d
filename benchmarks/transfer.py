"""Human-dynamics transfer study: stages 1-2 fitted on HHI, HRI or both, judged on both.

For each ``data.dynamics_data`` in ``hhi`` (NuiSI pairs, the paper), ``hri`` (the YuMi
trials' humans), ``both`` (pairs plus HRI humans) and ``hhi_then_hri`` (the pairs, then
fine-tuned on the HRI humans: ``configs/paper.toml``'s own), and each seed, stages 1-2 of
``--config`` (its other data settings kept, e.g. paper.toml's still copies of the pairs) are
fitted on the training sources; stages 3-4 get one step only (the human MSPE does not
depend on them). Then the human MSPE over the 1 s horizon (m^2, the run's
representation) of the HRI test humans and of both partners of the HHI test pairs
(NuiSI's published test split) is printed per source and seed, with the ratio to the
dynamics fitted on the HRI humans themselves, stage 1's reconstruction error of both test
sets (:func:`evaluation.evaluate.embedding_error`: what the embedding cannot represent, no
dynamics can predict) and the floor of holding the last frame (issue 14's first goal: HHI-only within
1.3x). ``--hri-train`` / ``--hri-test`` name the YuMi split (e.g. the files a sweep wrote
in DIR/data); choose settings on a validation split, report on the test split.

    python benchmarks/transfer.py --hri-train TRAIN.npz --hri-test TEST.npz [--seeds 0,1,2]
        [--sources hhi,hri,both,hhi_then_hri] [--config configs/paper.toml] [--workers 2] [--json OUT]
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
HHI = ROOT.parent / "shared" / "data" / "nuisi" / "hhi.npz"


def one(config: str, source: str, seed: int, hhi: str, hri_train: str, hri_test: str, weight: float) -> dict:
    import torch

    torch.set_num_threads(1)
    from evaluation.evaluate import embedding_error, hold_mspe, human_mspe, load_test_trials
    from evaluation.protocol import ProtocolSpec
    from inference.run import train_run
    from inference.trained import load_run
    from inference.variant import load_variant

    v = load_variant(config)
    stages = dict(v.stages)
    for k in (3, 4):
        stages[k] = dataclasses.replace(v.stage_train(k), steps=1, eval_every=1, patience=0)
    v = dataclasses.replace(v, seed=seed, name=f"{source}_s{seed}", stages=stages,
                            data=dataclasses.replace(v.data, dynamics_data=source, hri_dynamics_weight=weight),
                            model=dataclasses.replace(v.model, stage4_objective="teacher_forced"))
    out = Path(tempfile.mkdtemp(prefix=f"ibg-transfer-{source}-{seed}-"))
    t0 = time.perf_counter()
    train_run(v, out / "run", hhi=hhi, hri=hri_train, progress=False)
    fit_s = time.perf_counter() - t0
    run = load_run(out / "run")
    spec = ProtocolSpec(every=10)
    hri_t = list(load_test_trials(hri_test, run.variant, run=run)[0])
    hhi_t = list(load_test_trials(hhi, run.variant, kind="hhi")[0])
    a = human_mspe(run, hri_t, spec)
    b = human_mspe(run, hhi_t, spec, ("human", "partner"))
    return {"source": source, "seed": seed, "fit_s": round(fit_s, 1), "hri_test_mspe": a.get("mspe_mean"),
            "hhi_test_mspe": b.get("mspe_mean"),
            "hri_test_embedding_mse": embedding_error(run, hri_t).get("mse_mean"),
            "hhi_test_embedding_mse": embedding_error(run, hhi_t, ("human", "partner")).get("mse_mean"),
            "hri_test_hold_mspe": hold_mspe(hri_t, spec)["mspe_mean"],
            "hhi_test_hold_mspe": hold_mspe(hhi_t, spec, ("human", "partner"))["mspe_mean"],
            "hri_test_per_gesture": a.get("per_gesture"), "run": str(out / "run")}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default=str(ROOT / "configs" / "paper.toml"))
    ap.add_argument("--hhi", default=str(HHI))
    ap.add_argument("--hri-train", required=True)
    ap.add_argument("--hri-test", required=True)
    ap.add_argument("--seeds", default="0")
    ap.add_argument("--sources", default="hhi,hri,both,hhi_then_hri")
    ap.add_argument("--weight", type=float, default=1.0, help="hri_dynamics_weight of 'both'")
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--json", default=None)
    a = ap.parse_args(argv)
    for p in (a.hhi, a.hri_train, a.hri_test):
        if not Path(p).exists():
            print(f"skipped: {p} not found", file=sys.stderr)
            return 0
    jobs = [(a.config, s, int(k), a.hhi, a.hri_train, a.hri_test, a.weight)
            for k in a.seeds.split(",") for s in a.sources.split(",")]
    with ProcessPoolExecutor(max_workers=a.workers) as ex:
        rows = []
        for r in ex.map(one, *zip(*jobs)):
            rows.append(r)
            print(f"{r['source']:5s} seed {r['seed']}: HRI test humans {r['hri_test_mspe']:.5f} m^2, "
                  f"HHI test pairs {r['hhi_test_mspe']:.5f} m^2; stage-1 reconstruction "
                  f"{r['hri_test_embedding_mse']:.5f} / {r['hhi_test_embedding_mse']:.5f} m^2 (fit {r['fit_s']:.0f} s)",
                  flush=True)
    by = {}
    for r in rows:
        by.setdefault(r["source"], []).append(r)
    ref = {r["seed"]: r["hri_test_mspe"] for r in by.get("hri", [])}
    print("\nsource  HRI test MSPE (mean over seeds)  ratio to HRI-fitted (per seed)  HHI test MSPE")
    import numpy as np
    for s, rs in by.items():
        ratios = [r["hri_test_mspe"] / ref[r["seed"]] for r in rs if r["seed"] in ref]
        print(f"{s:6s}  {np.mean([r['hri_test_mspe'] for r in rs]):.5f}                         "
              f"{' '.join(f'{x:.2f}' for x in ratios):28s}  {np.mean([r['hhi_test_mspe'] for r in rs]):.5f}")
    if rows:
        print(f"floor (hold the last frame): HRI test humans {rows[0]['hri_test_hold_mspe']:.5f}, "
              f"HHI test pairs {rows[0]['hhi_test_hold_mspe']:.5f} m^2")
    if a.json:
        from recordings.atomic import write_text
        write_text(a.json, json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
