"""``reproduce``: the whole study on the real data, from recordings to the paper's table.

1. Hold out a test split of the human-robot recordings (``test_fraction`` of each
   gesture's trials, seeded; written to ``DIR/data/hri_test.npz``; the rest to
   ``hri_train.npz``). Model selection (early stopping) uses a validation split of the
   training trials only.
2. Train the paper's method (``configs/paper.toml``, or ``config``: stages 1-2 on the
   human-human training split, 3-4 on the YuMi training trials) and the same variant with
   its dynamics fitted on the HRI humans (``data.dynamics_data = "hri"``, as
   ``configs/hri_only.toml``), into ``DIR/runs/``.
3. Calibrate each run's predictive post hoc on its own validation trials (``ibg calibrate``'s
   defaults, :func:`evaluation.calibrate.calibrate_run`; ``calibrate=False`` / ``--no-calibrate``
   leaves the model's own), so that the report's coverage, CRPS and energy score are those of
   the predictive ``ibg evaluate``, ``ppc`` and ``interact`` then use, the model's own beside
   them under ``raw``.
4. Evaluate (:func:`evaluation.evaluate.evaluate`): Raw HR and Raw R are fitted there on
   the same training data (and calibrated as the paper's run is), the baselines too; the
   human-human test split is the NuiSI file's published one.
"""
from __future__ import annotations

import dataclasses
import time
from pathlib import Path

from inference.run import train_run
from inference.variant import load_variant
from recordings import load, save_hri

from .calibrate import ensure_calibrated
from .evaluate import evaluate
from .protocol import ProtocolSpec

CONFIGS = Path(__file__).resolve().parents[1] / "configs"
DEFAULT_DATA = Path(__file__).resolve().parents[2] / "shared" / "data"


def hold_out(hri: str | Path, folder: str | Path, *, test_fraction: float, seed: int,
             names: tuple[str, str] = ("hri_train.npz", "hri_test.npz")):
    """Split ``hri``'s trials (each gesture's ``test_fraction``, seeded) and write
    ``folder/hri_train.npz`` and ``folder/hri_test.npz`` (or ``names``); returns both paths and the split."""
    sp = load(hri).split(test=test_fraction, val=0.0, seed=seed)
    train_path, test_path = Path(folder) / names[0], Path(folder) / names[1]
    save_hri(sp.train, train_path)
    save_hri(sp.test, test_path)
    return train_path, test_path, sp


def reproduce(out: str | Path, *, hri: str | Path | None = None, hhi: str | Path | None = None,
              config: str | Path | None = None, test_fraction: float = 0.25, seed: int = 0,
              spec: ProtocolSpec = ProtocolSpec(samples=50), calibrate: bool = True, progress: bool = True) -> dict:
    t0 = time.perf_counter()
    out = Path(out)
    hri = Path(hri or DEFAULT_DATA / "buetepage_hri" / "train.npz")
    hhi = Path(hhi or DEFAULT_DATA / "nuisi" / "hhi.npz")
    for p, what in ((hri, "--hri"), (hhi, "--hhi")):
        if not p.exists():
            from recordings.errors import DataError

            raise DataError(f"{what}: no such file (give the path, or place the shared data at {DEFAULT_DATA})",
                            source=str(p), field=what)
    train_path, test_path, sp = hold_out(hri, out / "data", test_fraction=test_fraction, seed=seed)
    say = print if progress else (lambda *a, **k: None)
    say(f"held out {len(sp.test)} of {len(sp.train) + len(sp.test)} human-robot trials as the test split "
        f"({test_path})")
    timings = {}
    runs = []
    paper = load_variant(Path(config) if config else CONFIGS / "paper.toml")
    hri_only = dataclasses.replace(paper, name="hri_only",
                                   data=dataclasses.replace(paper.data, dynamics_data="hri"))
    for name, variant in (("paper", paper), ("hri_only", hri_only)):
        run = out / "runs" / name
        t = time.perf_counter()
        say(f"training {name} -> {run}")
        train_run(variant, run, hhi=str(hhi), hri=str(train_path), resume=True, progress=progress,
                  workers="auto")
        timings[f"train_{name}_s"] = round(time.perf_counter() - t, 1)
        if calibrate:
            t = time.perf_counter()
            if ensure_calibrated(run, progress=progress):
                timings[f"calibrate_{name}_s"] = round(time.perf_counter() - t, 1)
        runs.append(run)
    t = time.perf_counter()
    result = evaluate(runs, str(test_path), out / "report", hhi=str(hhi), spec=spec, progress=progress).metrics
    timings["evaluate_s"] = round(time.perf_counter() - t, 1)
    timings["total_s"] = round(time.perf_counter() - t0, 1)
    result["reproduce"] = {"timings": timings, "test_fraction": test_fraction, "seed": seed, "calibrated": calibrate,
                           "hri": str(hri), "hhi": str(hhi)}
    import json

    from recordings.atomic import write_text

    write_text(out / "report" / "metrics.json", json.dumps(result, indent=1))
    return result
