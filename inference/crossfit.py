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
"""
from __future__ import annotations

import dataclasses
import json
import shutil
from pathlib import Path

from recordings import InteractionDataset
from recordings.importers._common import save_back_to_back

from . import checkpoint as ckpt
from .variant import dump_variant

#: where a run's calibration fold lives (``RUN/calibration_fold/``)
FOLD_DIR = "calibration_fold"
#: the share of the run's training trials the fold holds out (what ``data.val_fraction = 0.2`` holds out)
FOLD_FRACTION = 0.2


def fold_dir(run: str | Path) -> Path:
    """Where ``run``'s calibration fold lives."""
    return Path(run) / FOLD_DIR


def needs_fold(run: str | Path) -> bool:
    """Whether ``run`` (a single fit) holds no validation trials to calibrate on."""
    return int(ckpt.read_manifest(Path(run))["trials"].get("hri_val", 0)) == 0


def calibration_fold(run: str | Path, *, fraction: float = FOLD_FRACTION, progress: bool = False) -> Path:
    """The fold run of ``run`` (a single fit: one member of an ensemble) in :func:`fold_dir`; see the
    module doc. Returns its directory (reused where complete for the same variant and fraction)."""
    from .data import Prepared, augmented_hri
    from .run import load_run_trials, stored_prepared
    from .staged import train_stages

    run = Path(run)
    out = fold_dir(run)
    v = dataclasses.replace(ckpt.read_config(run), members=1)
    if not 0.0 < fraction < 1.0:
        raise ValueError(f"fraction must lie in (0, 1), got {fraction}")
    done = out / "fold.json"
    if done.exists() and ckpt.stage_path(out, 4).exists() and (out / "config.toml").exists():
        if json.loads(done.read_text()).get("fraction") == fraction and ckpt.read_config(out) == v:
            return out
    trials = load_run_trials(run, "train")
    sp = trials.split(test=0.0, val=fraction, seed=v.seed)
    if not len(sp.val):
        raise ckpt.RunError(f"the run's {len(trials)} training trials are too few to hold {fraction:.0%} of each "
                            "gesture out for a calibration fold; name held-out trials with --hri",
                            source=str(run / "hri_train.npz"))
    if out.exists():
        shutil.rmtree(out)
    tmp = out.with_name(out.name + ".partial")
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir(parents=True)
    for f in ("stage1.pt", "stage2.pt", "stage3.pt"):
        shutil.copyfile(run / f, tmp / f)
    manifest = ckpt.read_manifest(run)
    manifest["trials"] = {**manifest["trials"], "hri_train": len(sp.train), "hri_val": len(sp.val)}
    manifest["calibration_fold_of"] = str(run)
    manifest.pop("schema", None)
    ckpt.write_manifest(tmp, manifest)
    keys = _stored_keys(run)
    save_back_to_back(InteractionDataset(list(sp.train), name="fold train"), tmp / "hri_train.npz", keys, "run")
    save_back_to_back(InteractionDataset(list(sp.val), name="fold held out"), tmp / "hri_val.npz", keys, "run")
    ckpt.write_config(tmp, dump_variant(v))
    base = stored_prepared(run, v)                 # the run's normalisations and robot winding
    fold_train = InteractionDataset(list(sp.train), name="fold train")
    empty = InteractionDataset([], name="(fold: none)")
    data = Prepared(base.human_train, base.human_val, base.human_streams, fold_train, empty, base.human_norm,
                    base.robot_norm, augmented_hri(fold_train, v))
    data = data.with_robot_turns(v, manifest["home_pose_rad"])
    train_stages(v, data, tmp, stages=[4], progress=progress)    # no validation: the run's own procedure
    (tmp / "fold.json").write_text(json.dumps({
        "fraction": fraction, "of": str(run), "held_out": [int(r.trial) for r in sp.val],
        "held_out_note": "positions of the held-out trials in the run's RUN/hri_train.npz (as load_run_trials numbers them)",
        "note": "stages 1-3 copied from the run; stage 4 refitted on the other trials (inference.crossfit)"}, indent=1))
    tmp.rename(out)
    return out


def _stored_keys(run: Path):
    """The stream keys the run's trials are stored with (as :func:`inference.run.load_run_trials` reads them)."""
    from recordings.importers._common import StreamKey

    m = ckpt.read_manifest(run)
    ch, n = m["channels"], m["channel_counts"]
    return (StreamKey("human", "human", n["human"], "human_columns", tuple(ch["human"]), "m"),
            StreamKey("robot", "robot", n["robot"], "robot_columns", tuple(ch["robot"]), "rad"))
