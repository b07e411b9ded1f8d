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

**An ensemble's fold** (:func:`ensemble_fold`): the members of an ensemble run each hold out their own
validation trials, so no trial is unseen by every member, and the ensemble's mean -- what the robot is
commanded, and what the centred predictive scatters around -- has no errors on unseen trials to calibrate
on. The ensemble fold holds out one ``fraction`` of the trials the run was given (member 0's stored
training and validation trials together, stratified by gesture, the run's seed) from *every* member: member
``i``'s fold (``RUN/calibration_ensemble_fold/<i>/``) is its stages 1-3 copied and its stage 4 refitted on
the rest, as above. The fold members' ensemble errs on the held-out trials as the run's ensemble would on
trials it never saw (with a fifth fewer trials for stage 4: conservatively).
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
#: where an ensemble run's fold members live (``RUN/calibration_ensemble_fold/<i>/``)
ENSEMBLE_FOLD_DIR = "calibration_ensemble_fold"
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


def ensemble_fold_trials(run: str | Path, *, fraction: float = FOLD_FRACTION) -> tuple[list, list, list[int]]:
    """``(kept, held, positions)``: the trials an ensemble run was given (member 0's stored training trials, then
    its validation trials, in the run's representation), split stratified by gesture with the run's seed into the
    ``1 - fraction`` every fold member fits and the ``fraction`` held out of all of them (module doc); ``positions``:
    the held-out trials' positions in that list."""
    from .run import load_run_trials

    run = Path(run)
    if not 0.0 < fraction < 1.0:
        raise ValueError(f"fraction must lie in (0, 1), got {fraction}")
    trials = [dataclasses.replace(r, trial=i)           # numbered as one list (each file numbers its own from 0)
              for i, r in enumerate(list(load_run_trials(run, "train")) + list(load_run_trials(run, "val")))]
    sp = InteractionDataset(trials, name="run").split(test=0.0, val=fraction, seed=ckpt.read_config(run).seed)
    hold = sorted(int(r.trial) for r in sp.val)
    out = set(hold)
    return [r for i, r in enumerate(trials) if i not in out], [trials[i] for i in hold], hold


def ensemble_fold(run: str | Path, member: int, *, fraction: float = FOLD_FRACTION, progress: bool = False) -> Path:
    """Member ``member``'s fold of the ensemble run ``run`` (module doc): its stages 1-3 copied, stage 4 refitted on
    the trials :func:`ensemble_fold_trials` keeps; reused where complete. Returns its directory (a single fit)."""
    from .shared_stages import fit_dirs

    run = Path(run)
    dirs = fit_dirs(run, ckpt.read_config(run).members)
    if not 0 <= int(member) < len(dirs):
        raise ValueError(f"member must be in 0..{len(dirs) - 1}, got {member}")
    src, out = dirs[int(member)], run / ENSEMBLE_FOLD_DIR / str(int(member))
    kept, held, pos = ensemble_fold_trials(run, fraction=fraction)
    meta = {"fraction": fraction, "ensemble_member": int(member), "held_out_of_run": pos}
    if _complete(src, out, meta):
        return out
    return _build_from(src, out, kept, held, meta, progress=progress,
                       held_note="positions of the held-out trials among the run's stored training trials followed "
                                 "by its validation trials (member 0's RUN/hri_train.npz, RUN/hri_val.npz)")


def ensemble_fold_dirs(run: str | Path) -> list[Path]:
    """Where an ensemble run's fold members live (complete or not)."""
    return [Path(run) / ENSEMBLE_FOLD_DIR / str(i) for i in range(ckpt.read_config(Path(run)).members)]


def _build(run: Path, out: Path, held: list[int], meta: dict, *, progress: bool) -> Path:
    """The fold run in ``out`` holding out the run's stored training trials at positions ``held``."""
    from .run import load_run_trials

    trials = list(load_run_trials(run, "train"))
    hold = set(held)
    return _build_from(run, out, [r for i, r in enumerate(trials) if i not in hold],
                       [r for i, r in enumerate(trials) if i in hold], {**meta, "held_out": sorted(hold)},
                       progress=progress)


def _build_from(run: Path, out: Path, kept: list, out_trials: list, meta: dict, *, progress: bool,
                held_note: str = "positions of the held-out trials in the run's RUN/hri_train.npz (as load_run_trials "
                                 "numbers them)") -> Path:
    """The fold run in ``out``: ``run``'s stages 1-3, stage 4 refitted on ``kept``, ``out_trials`` stored as its
    validation trials (both in the run's representation)."""
    from .run import stored_keys, stored_prepared
    from .shared_stages import copy_stages_1_3
    from .staged import train_stages

    v = dataclasses.replace(ckpt.read_config(run), members=1)
    trials = kept + out_trials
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
        **meta, "of": str(run), "held_out_note": held_note,
        "note": "stages 1-3 copied from the run; stage 4 refitted on the other trials (inference.crossfit)"}, indent=1))
    tmp.rename(out)
    return out
