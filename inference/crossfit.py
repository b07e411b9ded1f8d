"""A calibration fold: what a run fitted on all its trials would have predicted for trials it never saw.

A post-hoc calibration (:mod:`inference.calibration`) is fitted on futures the fit never saw:
normally the run's validation trials (``RUN/hri_val.npz``, ``data.val_fraction``). A run fitted
on *all* its training trials (``data.val_fraction = 0``: a quarter more trials for every stage, at
the price of early stopping; docs/evaluation.md "Every training trial in every member") holds none.
Its calibration is then **cross-fitted**: :func:`calibration_fold` builds a *fold run* beside it --

* stages 1-3 copied from the run (frozen, bit-identical; they saw every trial);
* the run's training trials split, stratified by gesture, into ``1 - fraction`` and a held-out
  ``fraction`` (:meth:`recordings.InteractionDataset.split` with the run's seed: the trials a fit
  with ``data.val_fraction = fraction`` would have held out);
* stage 4 -- the robot's answer to the person, where the closed loop's errors come from -- refitted
  on the first part with the run's own variant and procedure (the same steps, no validation, the
  last step's parameters), the held-out part stored as the fold run's validation trials.

The fold run's errors on its held-out trials are what the calibration is fitted on; the
calibration is then stored in, and applied to, the run itself. Its stage 4 saw a quarter fewer
trials than the run's, so the errors it is fitted on are, if anything, a little larger than the
run's own: a conservative calibration. Stages 1-3 saw the held-out trials (they are not refitted:
stage 4 is where the answer is learnt, and refitting stages 1-3 would cost a whole fit).

``RUN/calibration_fold/`` holds the fold run (a run directory of its own, loadable with
:func:`inference.trained.load_run`); a complete fold of the same variant is reused.

With ``folds = K >= 2`` (:func:`calibration_folds`) the trials are instead partitioned, stratified by
gesture, into ``K`` parts and ``K`` fold runs are fitted (``RUN/calibration_folds/<K>/<k>/``), fold ``k``
holding out part ``k``: every training trial is held out once, so the calibration is fitted on errors
on all of them (``K`` times the stage-4 fits; a gesture with a single trial is never held out).
"""
from __future__ import annotations

import dataclasses
import json
import shutil
from pathlib import Path

import numpy as np

from recordings import InteractionDataset
from recordings.importers._common import save_back_to_back

from . import checkpoint as ckpt
from .variant import dump_variant

#: where a run's calibration fold lives (``RUN/calibration_fold/``)
FOLD_DIR = "calibration_fold"
#: where its K-fold calibration runs live (``RUN/calibration_folds/<K>/<k>/``)
FOLDS_DIR = "calibration_folds"
#: the share of the run's training trials the fold holds out (what ``data.val_fraction = 0.2`` holds out)
FOLD_FRACTION = 0.2


def fold_dir(run: str | Path) -> Path:
    """Where ``run``'s calibration fold lives."""
    return Path(run) / FOLD_DIR


def needs_fold(run: str | Path) -> bool:
    """Whether ``run`` (a single fit) holds no validation trials to calibrate on."""
    return int(ckpt.read_manifest(Path(run))["trials"].get("hri_val", 0)) == 0


def calibration_fold(run: str | Path, *, fraction: float = FOLD_FRACTION, progress: bool = False) -> Path:
    """The fold run of ``run`` (a single fit: one member of an ensemble) in :func:`fold_dir`, holding out
    ``fraction`` of every gesture's trials (the run's seed); see the module doc. Returns its directory
    (reused where complete for the same variant and fraction)."""
    from .run import load_run_trials

    run = Path(run)
    if not 0.0 < fraction < 1.0:
        raise ValueError(f"fraction must lie in (0, 1), got {fraction}")
    out = fold_dir(run)
    if _complete(run, out, {"fraction": fraction}):
        return out
    trials = list(load_run_trials(run, "train"))
    v = ckpt.read_config(run)
    sp = InteractionDataset(trials, name="run").split(test=0.0, val=fraction, seed=v.seed)
    held = sorted(int(r.trial) for r in sp.val)        # load_run_trials numbers the stored trials 0, 1, ...
    return _build(run, out, held, {"fraction": fraction}, progress=progress)


def fold_parts(actions: list[str], folds: int, seed: int) -> list[list[int]]:
    """A stratified partition of trials ``0 .. len(actions) - 1`` into ``folds`` held-out parts: each
    gesture's trials shuffled (``default_rng(seed)``) and dealt round the folds, each gesture starting
    where the previous one stopped (so the parts' sizes differ by at most one); a gesture with a single
    trial is never held out (its fold would not know it)."""
    if folds < 2:
        raise ValueError(f"folds must be >= 2 for a partition, got {folds}")
    rng = np.random.default_rng(seed)
    parts: list[list[int]] = [[] for _ in range(folds)]
    by: dict[str, list[int]] = {}
    for i, a in enumerate(actions):
        by.setdefault(a, []).append(i)
    nxt = 0
    for a in sorted(by):
        idx = np.array(by[a])
        if len(idx) < 2:
            continue
        rng.shuffle(idx)
        for i in idx:
            parts[nxt % folds].append(int(i))
            nxt += 1
    return [sorted(p) for p in parts]


def folds_dir(run: str | Path, folds: int) -> Path:
    """Where ``run``'s ``folds``-fold calibration runs live (``RUN/calibration_folds/<folds>/``)."""
    return Path(run) / FOLDS_DIR / str(int(folds))


def calibration_folds(run: str | Path, *, folds: int, progress: bool = False) -> list[Path]:
    """``folds`` fold runs of ``run`` (module doc): fold ``k`` holds out part ``k`` of :func:`fold_parts`
    (the run's seed). ``folds = 1``: ``[calibration_fold(run)]``. Complete folds are reused."""
    if folds == 1:
        return [calibration_fold(run, progress=progress)]
    return [calibration_fold_k(run, k, folds, progress=progress) for k in range(int(folds))]


def calibration_fold_k(run: str | Path, k: int, folds: int, *, progress: bool = False) -> Path:
    """Fold ``k`` of ``folds`` of :func:`calibration_folds` (one stage-4 fit; a worker's unit)."""
    from .run import load_run_trials

    run = Path(run)
    out = folds_dir(run, folds) / str(int(k))
    meta = {"folds": int(folds), "fold": int(k)}
    if _complete(run, out, meta):
        return out
    actions = [r.action for r in load_run_trials(run, "train")]
    held = fold_parts(actions, int(folds), ckpt.read_config(run).seed)[int(k)]
    if not held:
        raise ckpt.RunError(f"fold {k} of {folds} holds no trial out ({len(actions)} training trials); use fewer "
                            "folds", source=str(run / "hri_train.npz"))
    return _build(run, out, held, meta, progress=progress)


def _complete(run: Path, out: Path, meta: dict) -> bool:
    done = out / "fold.json"
    if not (done.exists() and ckpt.stage_path(out, 4).exists() and (out / "config.toml").exists()):
        return False
    info = json.loads(done.read_text())
    v = dataclasses.replace(ckpt.read_config(run), members=1)
    return all(info.get(key) == val for key, val in meta.items()) and ckpt.read_config(out) == v


def _build(run: Path, out: Path, held: list[int], meta: dict, *, progress: bool) -> Path:
    """The fold run in ``out`` holding out the run's stored training trials at positions ``held``."""
    from .run import load_run_trials, stored_keys, stored_prepared
    from .shared_stages import copy_stages_1_3
    from .staged import train_stages

    v = dataclasses.replace(ckpt.read_config(run), members=1)
    trials = list(load_run_trials(run, "train"))
    hold = set(held)
    kept = [r for i, r in enumerate(trials) if i not in hold]
    out_trials = [r for i, r in enumerate(trials) if i in hold]
    if not out_trials:
        raise ckpt.RunError(f"the run's {len(trials)} training trials are too few to hold some of each gesture "
                            "out for a calibration fold; name held-out trials with --hri",
                            source=str(run / "hri_train.npz"))
    if out.exists():
        shutil.rmtree(out)
    tmp = out.with_name(out.name + ".partial")
    if tmp.exists():
        shutil.rmtree(tmp)
    copy_stages_1_3(run, tmp, members=1)
    manifest = ckpt.read_manifest(run)
    manifest["trials"] = {**manifest["trials"], "hri_train": len(kept), "hri_val": len(out_trials)}
    manifest["calibration_fold_of"] = str(run)
    manifest.pop("schema", None)
    ckpt.write_manifest(tmp, manifest)
    keys = stored_keys(run)
    fold_train = InteractionDataset(kept, name="fold train")
    save_back_to_back(fold_train, tmp / "hri_train.npz", keys, "run")
    save_back_to_back(InteractionDataset(out_trials, name="fold held out"), tmp / "hri_val.npz", keys, "run")
    ckpt.write_config(tmp, dump_variant(v))
    # the run's normalisations and robot winding; no validation trials: the run's own procedure
    data = stored_prepared(run, v, train=fold_train, val=InteractionDataset([], name="(fold: none)"))
    train_stages(v, data, tmp, stages=[4], progress=progress)
    (tmp / "fold.json").write_text(json.dumps({
        **meta, "of": str(run), "held_out": sorted(hold),
        "held_out_note": "positions of the held-out trials in the run's RUN/hri_train.npz (as load_run_trials numbers them)",
        "note": "stages 1-3 copied from the run; stage 4 refitted on the other trials (inference.crossfit)"}, indent=1))
    tmp.rename(out)
    return out
