"""``train_run``: variant + data sources -> a complete, self-contained run directory."""
from __future__ import annotations

import dataclasses
import shutil
from pathlib import Path
from typing import Iterable

import numpy as np

from recordings import InteractionDataset, Normaliser
from recordings.dataset import channel_ranges
from recordings.importers._common import StreamKey, load_back_to_back, save_back_to_back

from . import checkpoint as ckpt
from .data import Prepared, load_source, prepare
from .shared_stages import copy_stages_1_3, fit_dirs
from .staged import STAGES, train_stages
from .svi import FitResult
from .variant import Variant, VariantError, dump_variant
from .workers import resolve_workers, run_in_workers, worker_threads

#: Gestures whose first robot pose defines the shared ``home`` start (they agree within 0.15 rad).
HOME_GESTURES = ("hand_shake", "rocket", "parachute")


def resolve_sources(v: Variant, hhi, hri) -> Variant:
    """The variant with its data sources replaced by the given paths (made absolute) or
    ``"synthetic"``; a dataset object leaves the variant's source as a description."""
    def norm(spec, old):
        if spec is None:
            spec = old
        if isinstance(spec, InteractionDataset):
            return f"<dataset {spec.name}>"
        return spec if spec == "synthetic" else str(Path(spec).resolve())
    data = dataclasses.replace(v.data, hhi=norm(hhi, v.data.hhi), hri=norm(hri, v.data.hri))
    return dataclasses.replace(v, data=data)


def train_run(v: Variant, out: str | Path, *, hhi=None, hri=None, stages: Iterable[int] = STAGES,
              resume: bool = False, progress: bool = True, allow_pickle: bool = False,
              workers: int | str = 1) -> dict[int, FitResult | None]:
    """Resolve the variant, write ``RUN/config.toml``, load and prepare the data, store the
    run's data (manifest and HRI trials), fit the stages.

    ``hhi``/``hri``: paths, ``"synthetic"`` or :class:`~recordings.InteractionDataset` objects
    (default: the variant's sources).

    With ``members = K > 1`` the run is an ensemble: member 0 is fitted into ``out`` itself,
    member ``i`` (the same variant with seed :func:`member_seed`, ``seed + 1000 i``) into
    ``out/members/<i>/``, every member on the same loaded data; the returned results are
    member 0's. ``workers = N > 1`` fits up to ``N`` members at once, each in its own process
    with ``torch.get_num_threads() // N`` threads (``"auto"``: :func:`~inference.workers.auto_workers`); the
    members are the same fits (seeds, data, steps) either way, up to the rounding of
    multi-threaded sums. Per-stage progress bars are shown for ``workers = 1`` only.
    """
    out = Path(out)
    v_res = resolve_sources(v, hhi, hri)
    _check_resume(out, v_res, resume)
    n_workers = resolve_workers(workers, v_res.members)
    if v_res.members > 1:      # load the sources once: synthetic data stays the run's, not a member's seed
        hhi, hri = load_sources(v_res, hhi=hhi, hri=hri, allow_pickle=allow_pickle)
    say = print if progress else (lambda *a, **k: None)
    jobs = [(v_res, out)]
    for i in range(1, v_res.members):
        mv = dataclasses.replace(v_res, seed=member_seed(v_res.seed, i), members=1)
        mdir = member_dir(out, i)
        _check_resume(mdir, mv, resume)
        jobs.append((mv, mdir))
    if n_workers > 1:
        return _train_members_parallel(jobs, n_workers, hhi, hri, stages=stages, resume=resume, say=say,
                                       allow_pickle=allow_pickle)
    results = []
    for i, (mv, mdir) in enumerate(jobs):
        if v_res.members > 1:
            say(f"member {i + 1} of {v_res.members} (seed {mv.seed}) -> {mdir}", flush=True)
        results.append(_train_one(mv, mdir, hhi, hri, stages=stages, resume=resume, progress=progress,
                                  allow_pickle=allow_pickle))
    return results[0]


def _train_members_parallel(jobs, n_workers: int, hhi, hri, *, stages, resume: bool, say,
                            allow_pickle: bool) -> dict[int, FitResult | None]:
    """Fit the ``(variant, directory)`` jobs in ``n_workers`` worker processes
    (:func:`inference.workers.run_in_workers`); the first job's results."""
    threads = worker_threads(n_workers)
    K = len(jobs)
    say(f"fitting {K} members, {n_workers} at a time ({threads} thread{'s' * (threads > 1)} each; "
        f"progress per member)", flush=True)

    finished: set[int] = set()

    def done(i, _res, seconds, peak):
        finished.add(i)
        mem = "" if peak is None else f", peak {peak:.0f} MB"
        say(f"member {i + 1} of {K} (seed {jobs[i][0].seed}) fitted in {seconds:.0f} s{mem} -> {jobs[i][1]}",
            flush=True)

    import threading

    stop = threading.Event()

    def heartbeat():              # the workers show no bars: where each member is, from its log.jsonl
        while not stop.wait(HEARTBEAT_S):
            say(members_progress([d for _, d in jobs], finished), flush=True)

    beat = threading.Thread(target=heartbeat, name="ibg-members-progress", daemon=True)
    beat.start()
    calls = [(mv, mdir, hhi, hri, list(stages), resume, allow_pickle) for mv, mdir in jobs]
    try:
        return run_in_workers(_fit_member, calls, n_workers, on_done=done)[0]
    finally:
        stop.set()


#: seconds between the progress lines of members fitted in parallel
HEARTBEAT_S = 30.0


def members_progress(dirs, finished=()) -> str:
    """One line: where each member's fit is, read from the last record of its ``log.jsonl``
    (``waiting`` before its first step, ``done`` once fitted)."""
    parts = []
    for i, d in enumerate(dirs):
        rec = None if i in finished else _last_record(Path(d) / "log.jsonl")
        state = ("done" if i in finished else "waiting" if rec is None else
                 f"stage {rec.get('stage')}{' (fine-tuning)' if rec.get('phase') else ''} step {rec.get('step')}")
        parts.append(f"{i + 1}: {state}")
    return "members " + ", ".join(parts)


def _last_record(path: Path) -> dict | None:
    import json

    try:
        with open(path, "rb") as fh:
            fh.seek(0, 2)
            fh.seek(max(0, fh.tell() - 4096))
            lines = fh.read().decode("utf-8", "replace").splitlines()
    except OSError:
        return None
    for line in reversed(lines):
        try:
            return json.loads(line)
        except ValueError:
            continue
    return None


def _fit_member(v_res: Variant, out: Path, hhi, hri, stages, resume: bool,
                allow_pickle: bool) -> dict[int, FitResult | None]:
    """One member, in a worker process."""
    return _train_one(v_res, out, hhi, hri, stages=stages, resume=resume, progress=False, allow_pickle=allow_pickle)


#: member ``i`` of an ensemble run with seed ``s`` is fitted with seed ``s + MEMBER_SEED_STRIDE * i``: the
#: members of runs with different seeds (0, 1, 2, ... as a sweep gives them) never share a fit
MEMBER_SEED_STRIDE = 1000


def member_seed(seed: int, i: int) -> int:
    """The seed of member ``i`` of an ensemble run with seed ``seed`` (member 0: ``seed``)."""
    return int(seed) + MEMBER_SEED_STRIDE * int(i)


def member_dir(run: str | Path, i: int) -> Path:
    """Where member ``i`` (>= 1) of an ensemble run lives."""
    return Path(run) / "members" / str(i)


def _check_resume(out: Path, v_res: Variant, resume: bool) -> None:
    cfg = out / "config.toml"
    if resume and cfg.exists():
        if ckpt.read_config(out) != v_res:
            raise VariantError(f"file {cfg}: --resume with a different variant or data than the run was started "
                               "with; use a new --out directory")


def _train_one(v_res: Variant, out: Path, hhi, hri, *, stages, resume: bool, progress: bool,
               allow_pickle: bool) -> dict[int, FitResult | None]:
    out.mkdir(parents=True, exist_ok=True)
    ckpt.write_config(out, dump_variant(v_res))
    data, hri_raw = load_run_data(v_res, hhi=hhi, hri=hri, allow_pickle=allow_pickle)
    write_run_data(out, v_res, data, hri_raw)
    return train_stages(v_res, data, out, stages=stages, resume=resume, progress=progress)


def load_sources(v: Variant, *, hhi=None, hri=None, allow_pickle: bool = False):
    """``(hhi, hri)`` datasets of a variant: given datasets as they are, else the sources its
    config records (synthetic data seeded by ``v.seed``); ``hhi`` is None when stages 1-2 read
    the HRI humans (``data.dynamics_data = "hri"``)."""
    def source(given, spec, kind):
        if isinstance(given, InteractionDataset):
            return given
        return load_source(spec, kind, seed=v.seed, scale=v.data.synthetic_scale, allow_pickle=allow_pickle)
    return (source(hhi, v.data.hhi, "hhi") if v.data.dynamics_data != "hri" else None), source(hri, v.data.hri, "hri")


def load_run_data(v: Variant, *, hhi=None, hri=None, allow_pickle: bool = False):
    """Load and prepare a variant's training data (given datasets take precedence over the
    sources its config records)."""
    hhi_ds, hri_ds = load_sources(v, hhi=hhi, hri=hri, allow_pickle=allow_pickle)
    return prepare(v, hhi_ds, hri_ds), hri_ds


# ------------------------------------------------------------------ run data
def _stream_keys(data: Prepared) -> tuple[StreamKey, ...]:
    h, r = data.human_norm.channels["human"], data.robot_norm.channels["robot"]
    return (StreamKey("human", "human", len(h), "human_columns", tuple(h), "m"),
            StreamKey("robot", "robot", len(r), "robot_columns", tuple(r), "rad"))


def home_pose(trials) -> list[float]:
    """The mean first robot pose of the training trials of :data:`HOME_GESTURES` (all
    trials where none of those gestures is present)."""
    firsts = [r.streams["robot"][0] for r in trials if r.action in HOME_GESTURES]
    if not firsts:
        firsts = [r.streams["robot"][0] for r in trials]
    return np.mean(np.asarray(firsts, float), 0).tolist()


def write_run_data(run: Path, v: Variant, data: Prepared, hri_raw) -> None:
    """``RUN/run.json`` and the stored HRI trials (see :mod:`inference.checkpoint`)."""
    run = Path(run)
    keys = _stream_keys(data)
    train = list(data.hri_train) + list(data.hri_val)
    for name, ds in (("hri_train", data.hri_train), ("hri_val", data.hri_val)):
        if len(ds):
            save_back_to_back(ds, run / f"{name}.npz", keys, "run")
        else:
            (run / f"{name}.npz").unlink(missing_ok=True)
    digests = sorted({ckpt.trial_digest(r, "robot") for r in hri_raw if "robot" in r.streams and r.split != "test"})
    ckpt.write_manifest(run, {
        "channels": {"human": list(keys[0].default_columns), "robot": list(keys[1].default_columns)},
        "channel_counts": {"human": keys[0].width, "robot": keys[1].width},
        "human_streams": list(data.human_streams),
        "rate_hz": float(v.rate_hz),
        "representation": {"human_frame": v.data.human_frame, "scale_arm": v.data.scale_arm,
                           "arm_scale_frames": v.data.arm_scale_frames, "canonical_arm": v.data.canonical_arm,
                           "note": "human streams relative to the shoulder at the first frame, scaled causally to "
                                   "the reference arm length (recordings.transforms)"},
        "joint_ranges_rad": channel_ranges(train, "robot").tolist(),
        "home_pose_rad": home_pose(train),
        "gestures": sorted({r.action for r in train}),
        "trials": {"hri_train": len(data.hri_train), "hri_val": len(data.hri_val),
                   "human_train": len(data.human_train), "human_val": len(data.human_val)},
        "training_digests": {"hri_robot": digests},
        "sources": {"hhi": v.data.hhi, "hri": v.data.hri},
        "files": {"hri_train": "hri_train.npz", "hri_val": "hri_val.npz"},
    })


def stored_keys(run: Path, manifest: dict | None = None) -> tuple[StreamKey, ...]:
    """The stream keys a run's trials are stored with (``RUN/hri_train.npz``, ``RUN/hri_val.npz``), from its manifest
    (``manifest``: already read)."""
    m = ckpt.read_manifest(Path(run)) if manifest is None else manifest
    ch, n = m["channels"], m["channel_counts"]
    return (StreamKey("human", "human", n["human"], "human_columns", tuple(ch["human"]), "m"),
            StreamKey("robot", "robot", n["robot"], "robot_columns", tuple(ch["robot"]), "rad"))


def load_run_trials(run: Path, which: str = "both") -> InteractionDataset:
    """The HRI trials stored in a run (``"train"``, ``"val"`` or ``"both"``), in its representation."""
    run = Path(run)
    m = ckpt.read_manifest(run)
    keys = stored_keys(run, m)
    recs = []
    for name in (("hri_train", "hri_val") if which == "both" else (f"hri_{which}",)):
        path = run / f"{name}.npz"
        if path.exists():
            recs += list(load_back_to_back(path, keys, max_gap=0))
        elif m["trials"][name]:
            raise ckpt.RunError(f"the run's stored {name} trials are missing", source=str(path))
    return InteractionDataset(recs, name=f"{run} training trials")


def stored_prepared(run: Path, v: Variant | None = None, *, train: InteractionDataset | None = None,
                    val: InteractionDataset | None = None) -> Prepared:
    """The run's human-robot data and normalisations as :class:`Prepared` (no human-human
    trials): what fitting stage 4 again needs, without the original files (speed-augmented
    as ``v``, default the run's variant, declares). ``train`` / ``val``: other trials in the run's
    representation in place of its stored ones (a calibration fold's, :mod:`inference.crossfit`), with the
    run's normalisations and home pose."""
    payload = ckpt.load_stage(run, 3)
    norms = {k: Normaliser.from_state_dict(s) for k, s in payload["normalisers"].items()}
    empty = InteractionDataset([], name="(not stored)")
    v = v or ckpt.read_config(run)
    train = load_run_trials(run, "train") if train is None else train
    val = load_run_trials(run, "val") if val is None else val
    from .data import augmented_hri
    aug = augmented_hri(train, v)
    data = Prepared(empty, empty, tuple(payload["human_streams"]), train, val, norms["human"], norms["robot"], aug)
    return data.with_robot_turns(v, ckpt.read_manifest(run)["home_pose_rad"])


def derive_stage4_variant(run: str | Path, stage4_input: str, out: str | Path, *, name: str | None = None,
                          progress: bool = True, changes: dict | None = None, workers: int | str = 1) -> Path:
    """A run that shares ``run``'s stages 1-3 and refits stage 4 with another input.

    The stage-1..3 checkpoints, the manifest and the stored trials are copied (frozen,
    bit-identical); stage 4 is fitted on the run's stored training trials with
    ``stage4_input`` (``human_raw`` for "Raw HR", ``none`` for "Raw R") and any other
    ``changes`` to ``[model]`` (e.g. the objective). A complete ``out`` is reused. For an
    ensemble run every member is derived from its own stages (``out/members/<i>/``), up to
    ``workers`` of them at once (as :func:`train_run`).
    """
    run, out = Path(run), Path(out)
    base = ckpt.read_config(run)
    v = _derived_variant(base, stage4_input, name, changes)
    if (out / "config.toml").exists() and ckpt.stage_path(out, 4).exists():
        if ckpt.read_config(out) == v and all(ckpt.stage_path(member_dir(out, i), 4).exists()
                                               for i in range(1, v.members)):
            return out
    jobs = list(zip(fit_dirs(run, v.members), fit_dirs(out, v.members)))
    n_workers = resolve_workers(workers, len(jobs))
    bars = progress and n_workers == 1            # a worker's bars would interleave with the others'
    calls = [(src, dst, stage4_input, name, bars, changes) for src, dst in jobs]
    if n_workers > 1:
        run_in_workers(_derive_one, calls, n_workers)
    else:
        for c in calls:
            _derive_one(*c)
    return out


def _derived_variant(base: Variant, stage4_input: str, name: str | None, changes: dict | None) -> Variant:
    return dataclasses.replace(base, name=name or stage4_input,
                               model=dataclasses.replace(base.model, stage4_input=stage4_input, **(changes or {})))


def _derive_one(run: Path, out: Path, stage4_input: str, name: str | None, progress: bool,
                changes: dict | None) -> Path:
    """:func:`derive_stage4_variant` of one fit (a member's own stages 1-3)."""
    v = _derived_variant(ckpt.read_config(run), stage4_input, name, changes)
    if (out / "config.toml").exists() and ckpt.stage_path(out, 4).exists() and ckpt.read_config(out) == v:
        return out
    copy_stages_1_3(run, out, members=1)
    for f in ["run.json", "hri_train.npz", "hri_val.npz"]:
        if (run / f).exists():
            shutil.copyfile(run / f, out / f)
    ckpt.write_config(out, dump_variant(v))
    train_stages(v, stored_prepared(run, v), out, stages=[4], progress=progress)
    return out
