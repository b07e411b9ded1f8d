"""From recordings to the tensors each stage is fitted on.

Stages 1-2 consume human data (human-human by default, ``data.dynamics_data``), stages
3-4 human-robot data. Each source is resampled to the variant's rate, the humans are
put into one representation (:mod:`recordings.transforms`), the trials are split into
train and validation (by trial, seeded, stratified by action; a file's published
``test`` trials are never used), and normalisations are fitted on the training trials
only.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from recordings import InteractionDataset, Normaliser, load
from recordings.errors import DataError
from recordings.synthetic import synth_human_human, synth_human_robot
from recordings.transforms import canonical_arm, scale_arm, shoulder_frame

from .variant import Variant
from .winding import in_winding


def load_source(spec: str, kind: str, *, seed: int, scale: float = 1.0, allow_pickle: bool = False) -> InteractionDataset:
    """``spec`` is a path any importer reads, or ``"synthetic"`` (seeded generator of ``kind``)."""
    if spec == "synthetic":
        return synth_human_human(seed=seed, scale=scale) if kind == "hhi" else synth_human_robot(seed=seed, scale=scale)
    return load(Path(spec), allow_pickle=allow_pickle)


def prepare_humans(ds: InteractionDataset, v: Variant) -> InteractionDataset:
    """Resample to ``v.rate_hz`` and put every human stream into the variant's representation."""
    ds = ds.resample(v.rate_hz)
    if v.data.human_frame == "shoulder":
        ds = ds.map(shoulder_frame)
    if v.data.scale_arm:
        frames = v.data.arm_scale_frames
        ds = ds.map(lambda r: scale_arm(r, frames=frames))
    if v.data.canonical_arm:
        ds = ds.map(canonical_arm)
    return ds


def online_representation(v: Variant):
    """The same representation as :func:`prepare_humans`, applied frame by frame (causal)."""
    from recordings.transforms import OnlineHumanFrame

    return OnlineHumanFrame(shoulder=v.data.human_frame == "shoulder", scale=v.data.scale_arm,
                            frames=v.data.arm_scale_frames, canonical=v.data.canonical_arm)


def training_trials(ds: InteractionDataset) -> InteractionDataset:
    """Drop trials whose published split is ``test`` (they are for evaluation only)."""
    return InteractionDataset([r for r in ds if r.split != "test"], name=ds.name)


def require_streams(ds: InteractionDataset, streams: tuple[str, ...], role: str) -> None:
    missing = [s for s in streams if s not in ds.streams]
    if missing:
        raise DataError(f"{role} needs stream(s) {missing}; the data has {list(ds.streams)}", source=ds.name)


@dataclass
class Prepared:
    """Train/validation trials of both sources and the fitted normalisations."""

    human_train: InteractionDataset
    human_val: InteractionDataset
    human_streams: tuple[str, ...]
    hri_train: InteractionDataset
    hri_val: InteractionDataset
    human_norm: Normaliser
    robot_norm: Normaliser
    hri_augmented: InteractionDataset | None = None   #: training trials and their augmented copies (augmented_hri)
    #: ``dynamics_data = "both"`` / ``"hhi_then_hri"``: the HRI humans that stages 1-2 (stage 2) are
    #: fitted (fine-tuned) on besides the pairs
    dynamics_hri_train: InteractionDataset | None = None
    dynamics_hri_val: InteractionDataset | None = None
    human_augmented: InteractionDataset | None = None   #: stages 1-2's training trials and their augmented copies
    #: ``data.robot_turns = "home"``: what stages 3-4 are fitted and validated on, the robot in the winding
    #: nearest the home pose (:func:`inference.winding.wound`); None: as recorded (``hri_fit`` / ``hri_val``)
    hri_fit_wound: InteractionDataset | None = None
    hri_val_wound: InteractionDataset | None = None

    @property
    def human_fit(self) -> InteractionDataset:
        """What stages 1-2 are fitted on: the augmented training trials, else the training trials."""
        return self.human_augmented if self.human_augmented is not None else self.human_train

    @property
    def hri_fit(self) -> InteractionDataset:
        """What stages 3-4 are fitted on: the augmented training trials, else the training trials
        (in one winding of the wrist where ``data.robot_turns = "home"``)."""
        if self.hri_fit_wound is not None:
            return self.hri_fit_wound
        return self.hri_augmented if self.hri_augmented is not None else self.hri_train

    @property
    def hri_val_fit(self) -> InteractionDataset:
        """What stages 3-4 are validated on: the validation trials (wound as :attr:`hri_fit`)."""
        return self.hri_val_wound if self.hri_val_wound is not None else self.hri_val

    def with_robot_turns(self, v: Variant, home) -> "Prepared":
        """This data with ``hri_fit_wound`` / ``hri_val_wound`` set where ``v.data.robot_turns = "home"``
        (``home (Dr,)``: the winding's reference, the run's home pose); unchanged otherwise."""
        if v.data.robot_turns != "home":
            return self
        from .winding import wound
        base = self.hri_augmented if self.hri_augmented is not None else self.hri_train
        return dataclasses.replace(self, hri_fit_wound=wound(base, home), hri_val_wound=wound(self.hri_val, home))


def prepare(v: Variant, hhi: InteractionDataset | None, hri: InteractionDataset | None) -> Prepared:
    """Split and normalise; ``hhi`` may be None when ``v.data.dynamics_data == "hri"``."""
    if hri is None:
        raise DataError("stages 3-4 need human-robot data", field="hri")
    hri = prepare_humans(training_trials(hri), v)
    require_streams(hri, ("human", "robot"), "human-robot data")
    hri_split = hri.split(test=0.0, val=v.data.val_fraction, seed=v.seed)
    if v.data.dynamics_data != "hri":
        if hhi is None:
            raise DataError("stages 1-2 need human-human data (or data.dynamics_data = 'hri')", field="hhi")
        hhi = prepare_humans(training_trials(hhi), v)
        require_streams(hhi, ("human", "partner"), "human-human data")
        sp = hhi.split(test=0.0, val=v.data.val_fraction, seed=v.seed)
        h_train, h_val, streams = sp.train, sp.val, ("human", "partner")
    else:
        h_train, h_val, streams = hri_split.train, hri_split.val, ("human",)
    share = {"partner": "human"} if "partner" in streams else None
    human_norm = h_train.fit_normaliser(list(streams), share=share)
    home = None
    if v.data.robot_turns == "home":      # the robot's normalisation in the winding the models see
        from .run import home_pose
        from .winding import wound
        home = home_pose(list(hri_split.train))
        robot_norm = wound(hri_split.train, home).fit_normaliser(["robot"])
    else:
        robot_norm = hri_split.train.fit_normaliser(["robot"])  # the HRI human uses human_norm["human"]
    augmented = augmented_hri(hri_split.train, v)
    extra = (None, None)
    if v.data.dynamics_data in ("both", "hhi_then_hri"):
        humans = augmented if (v.data.dynamics_hri_augmented and augmented is not None) else hri_split.train
        extra = (humans, hri_split.val)
    h_aug = dynamics_augmented(h_train, streams, v) if v.data.dynamics_augment_copies else None
    out = Prepared(h_train, h_val, streams, hri_split.train, hri_split.val, human_norm, robot_norm, augmented,
                   *extra, human_augmented=h_aug)
    return out if home is None else out.with_robot_turns(v, home)


def dynamics_augmented(ds: InteractionDataset, streams: tuple[str, ...], v: Variant) -> InteractionDataset:
    """The trials and ``data.dynamics_augment_copies`` copies of each: every person (stream)
    of a copy turned about their shoulder by its own random heading and elevation, the copy
    played at a random speed, each person's arm re-proportioned and their reach shrunk, the
    copy framed by standing still (``data.dynamics_yaw_deg``, ``dynamics_pitch_deg``,
    ``dynamics_speed``, ``dynamics_speed_centre``, ``dynamics_segment_ratio``,
    ``dynamics_reach``, ``dynamics_still_s``; seeded by the
    variant's seed). The copies' ids end in ``~k``; the
    normalisation stays the one fitted on the trials themselves."""
    d = v.data
    copies = people_copies(ds, streams, copies=d.dynamics_augment_copies, yaw_deg=d.dynamics_yaw_deg,
                           pitch_deg=d.dynamics_pitch_deg, speed=d.dynamics_speed,
                           speed_centre=d.dynamics_speed_centre, reach=d.dynamics_reach,
                           segment_ratio=d.dynamics_segment_ratio, still_s=d.dynamics_still_s,
                           rng=np.random.default_rng([v.seed, 14]))
    return InteractionDataset(list(ds) + _canonical(copies, v), name=ds.name)


def _canonical(recs: list, v: Variant) -> list:
    """``data.canonical_arm``: augmented copies put back into the canonical arm (a re-proportioned
    copy's segment directions are its original's: it becomes that arm again)."""
    return [canonical_arm(r) for r in recs] if v.data.canonical_arm else recs


def hri_person_copies(ds: InteractionDataset, v: Variant) -> list:
    """``data.hri_augment_copies`` copies of each human-robot training trial in which only the
    person is changed -- turned about their shoulder (``data.hri_yaw_deg``, ``hri_pitch_deg``)
    and re-proportioned (``hri_segment_ratio``) -- while the robot's answer stays the recorded
    one: stages 3-4 learn that the same answer belongs to the same gesture by a person who
    stands or is built a little differently. Ids end in ``~k``."""
    d = v.data
    return people_copies(ds, ("human",), copies=d.hri_augment_copies, yaw_deg=d.hri_yaw_deg,
                         pitch_deg=d.hri_pitch_deg, speed=0.0, segment_ratio=d.hri_segment_ratio,
                         rng=np.random.default_rng([v.seed, 13]))


def hri_blends(ds: InteractionDataset, v: Variant) -> list:
    """``data.hri_blend_copies`` blends of each human-robot training trial with another training trial
    of its gesture (:func:`recordings.blend.aligned_blend`: aligned by DTW on the person and the robot,
    each channel divided by its spread over the trials; the partner drawn at random and weighted
    uniformly in ``[0, data.hri_blend_weight]``). A gesture with one trial gets no blends. Ids
    ``<trial>+<partner>@<weight>``. The YuMi's wrist joints, which turn more than once, are blended in the
    trial's winding (:func:`inference.winding.in_winding`)."""
    from recordings.blend import aligned_blend

    recs = list(ds)
    if not recs:
        return []
    streams = sorted(recs[0].streams)
    scales = {s: np.maximum(np.concatenate([np.asarray(r.streams[s], float) for r in recs]).std(0), 1e-6)
              for s in streams}
    rng = np.random.default_rng([v.seed, 17])
    out = []
    for _ in range(v.data.hri_blend_copies):
        for r in recs:
            mates = [m for m in recs if m.action == r.action and m is not r]
            if not mates:
                continue
            # the YuMi's wrist blended in the trial's winding: never two windings of one pose averaged into a third
            m = in_winding(mates[int(rng.integers(len(mates)))], np.asarray(r.streams["robot"], float)[0])
            w = float(rng.uniform(0.0, v.data.hri_blend_weight))
            out.append(dataclasses.replace(aligned_blend(r, m, w, scales=scales), trial=f"{r.trial}+{m.trial}@{w:.2f}"))
    return out


def people_copies(ds: InteractionDataset, streams: tuple[str, ...], *, copies: int, yaw_deg: float,
                  pitch_deg: float, speed: float, segment_ratio: float, rng, still_s: float = 0.0,
                  speed_centre: float = 1.0, reach: float = 0.0) -> list:
    """``copies`` copies of each trial of ``ds`` (the trials themselves not included): every
    person (stream) of a copy turned about their shoulder by a heading uniform in
    ``+- yaw_deg`` and an elevation in ``+- pitch_deg``, the upper arm scaled by ``1 + a`` and
    the forearm by ``1 - a`` (``a`` uniform in ``+- segment_ratio``), (``reach > 0``) their
    motion shrunk to a fraction uniform in ``[1 - reach, 1]`` of its angles
    (:func:`recordings.transforms.reduced_reach`), the copy played at a speed uniform in
    ``speed_centre +- speed`` (every stream, the robot's too), then (``still_s > 0``) its first
    frame held for a time uniform in ``[0, still_s]`` s before it and its last frame for another
    such time after it (every stream together). Copies' ids end in ``~k``."""
    import dataclasses

    from recordings.transforms import held_still, reduced_reach, reproportion_arm, turn_about_origin

    out = []
    for k in range(1, copies + 1):
        for r in ds:
            c = r
            for s in streams:
                yaw, pitch = np.deg2rad(rng.uniform(-1, 1, 2) * [yaw_deg, pitch_deg])
                c = turn_about_origin(c, s, yaw=float(yaw), pitch=float(pitch))
                if segment_ratio:
                    a = float(rng.uniform(-1, 1) * segment_ratio)
                    c = reproportion_arm(c, s, upper=1.0 + a, fore=1.0 - a)
                if reach:
                    c = reduced_reach(c, s, fraction=1.0 - float(rng.uniform(0, reach)))
            factor = speed_centre + rng.uniform(-1, 1) * speed
            if speed > 0 or speed_centre != 1.0:
                c = played_at(c, factor)
            if still_s > 0:
                lead, tail = np.rint(rng.uniform(0, still_s, 2) * c.rate_hz).astype(int)
                c = held_still(c, lead=int(lead), tail=int(tail))
            out.append(dataclasses.replace(c, trial=f"{r.trial}~{k}"))
    return out


def augmented_hri(train: InteractionDataset, v: Variant) -> InteractionDataset | None:
    """What stages 3-4 are fitted on beyond the training trials: the speed-augmented copies
    (``data.speed_augment``) and the copies with a changed person (``data.hri_augment_copies``),
    both of the recorded trials (put back into the canonical arm where ``data.canonical_arm``);
    ``None`` where neither is declared."""
    speed, people = v.data.speed_augment > 0, bool(v.data.hri_augment_copies)
    blends = bool(v.data.hri_blend_copies)
    if not (speed or people or blends):
        return None
    base = speed_augmented(train, v) if speed else train
    copies = (list(base)[len(train):] + (hri_person_copies(train, v) if people else [])
              + (hri_blends(train, v) if blends else []))
    name = base.name if not people else f"{train.name} (augmented)" if speed else train.name
    return InteractionDataset(list(train) + _canonical(copies, v), name=name)


def speeds(v: Variant) -> list[float]:
    """The augmentation speeds: ``speed_copies`` factors evenly over ``1 +- speed_augment`` (1 excluded)."""
    a, n = v.data.speed_augment, v.data.speed_copies
    grid = np.linspace(1 - a, 1 + a, n + 1) if n > 1 else np.array([1 - a, 1 + a])
    return [float(s) for s in grid if not np.isclose(s, 1.0)][:max(n, 1)]


def speed_augmented(ds: InteractionDataset, v: Variant) -> InteractionDataset:
    """The trials and their copies played at :func:`speeds` (a trial played at speed ``s``
    is resampled to ``rate / s`` and read at ``rate``: ``s > 1`` is faster). The copies'
    ids end in ``@speed``; they are training trials only (never validation)."""
    import dataclasses

    out = list(ds)
    for s in speeds(v):
        for r in ds:
            out.append(dataclasses.replace(played_at(r, s), trial=f"{r.trial}@{s:.3f}"))
    return InteractionDataset(out, name=f"{ds.name} (speed-augmented)")


def played_at(rec, speed: float):
    """``rec`` played at ``speed`` (``> 1``: faster): resampled to ``rate / speed`` and read at
    its own rate."""
    import dataclasses

    from recordings.resample import resample_recording

    return dataclasses.replace(resample_recording(rec, rec.rate_hz / speed), rate_hz=rec.rate_hz)


def _t(x: np.ndarray) -> torch.Tensor:
    return torch.as_tensor(np.ascontiguousarray(x))


def previous_frames(x: np.ndarray) -> np.ndarray:
    """``(B, T, D) -> (B, T, D)``: frame ``t - 1`` for every ``t`` (frame 0 for ``t = 0``)."""
    return np.concatenate([x[:, :1], x[:, :-1]], axis=1)


def _windows(ds: InteractionDataset, stream: str, norm: Normaliser, norm_stream: str, window: int,
             origin: str) -> tuple[np.ndarray, np.ndarray, object]:
    """Normalised frames ``(B, T, D)`` and windows ``(B, T, w, D)`` measured from ``origin``."""
    w = ds.windows(stream, window)
    x, mask, _ = ds.sequences(stream)
    xn = norm.transform(norm_stream, x) * mask[..., None]
    wn = norm.transform(norm_stream, w.x)
    if origin == "previous_frame":
        wn = wn - previous_frames(xn)[:, :, None, :]
    elif origin != "absolute":
        raise ValueError(f"window origin must be 'absolute' or 'previous_frame', got {origin!r}")
    return xn, wn * w.frame_mask[..., None], w


def window_tensor(ds: InteractionDataset, streams: tuple[str, ...], norm: Normaliser, window: int,
                  origin: str = "absolute") -> torch.Tensor:
    """All complete windows of ``streams`` (pooled), normalised: ``(N, w, D)``."""
    if len(ds) == 0:
        return torch.zeros(0, window, 1)
    parts = []
    for s in streams:
        _, wn, w = _windows(ds, s, norm, s, window, origin)
        parts.append(wn[w.step_mask])
    return _t(np.concatenate(parts, axis=0).astype(np.float32))


def target_windows(ds: InteractionDataset, stream: str, norm: Normaliser, window: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Absolute normalised windows ``(B, T, w, D)`` of ``stream`` and their frame mask
    ``(B, T, w)`` (False past each trial's end): the targets of free-running training."""
    w = ds.windows(stream, window)
    wn = norm.transform(stream, w.x) * w.frame_mask[..., None]
    return _t(wn.astype(np.float32)), _t(w.frame_mask)


def sequence_tensors(ds: InteractionDataset, stream: str, norm: Normaliser, norm_stream: str,
                     window: int, origin: str = "absolute") -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """``x (B, T, D)`` normalised frames, ``windows (B, T, w, D)`` (measured from ``origin``)
    and ``mask (B, T)`` (complete windows)."""
    xn, wn, w = _windows(ds, stream, norm, norm_stream, window, origin)
    return _t(xn.astype(np.float32)), _t(wn.astype(np.float32)), _t(w.step_mask)


def chunk_sequences(batch: dict, chunk: int, burn_in: int) -> dict:
    """Cut a batch of padded sequences ``(B, T, ...)`` (with ``mask (B, T)``) into chunks.

    Chunk ``k`` of a trial covers frames ``k * chunk - burn_in .. (k + 1) * chunk - 1``; its
    first ``burn_in`` frames (none for the first chunk) only warm the recurrent state up:
    their mask is False. Chunks without a scored frame are dropped; the last chunk of a
    trial is padded with its last frame (mask False), so scales stay valid distributions. Every tensor of the
    batch is cut the same way: ``(n_chunks, burn_in + chunk, ...)``; per-trial values ``(B,)``
    (``pair``, ``weight``) become each chunk's ``(n_chunks,)``.
    """
    mask = batch["mask"]
    B, T = mask.shape
    L = burn_in + chunk
    pieces: dict = {k: [] for k in batch}
    for b in range(B):
        for start in range(0, T, chunk):
            lo = max(0, start - burn_in)
            scored = torch.zeros(T, dtype=torch.bool)
            scored[start:start + chunk] = True
            m = mask[b] & scored
            if not m.any():
                continue
            for k, v in batch.items():
                if v.dim() == 1:       # a per-trial value (``pair``, ``weight``): each chunk keeps its trial's
                    pieces[k].append(v[b])
                    continue
                x = (m if k == "mask" else v[b])[lo:start + chunk]
                pad = L - x.shape[0]
                if pad:    # the mask pads False; data repeat their last frame (scales stay valid)
                    fill = x.new_zeros((pad,) + x.shape[1:]) if k == "mask" else x[-1:].expand((pad,) + x.shape[1:])
                    x = torch.cat([x, fill], 0)
                pieces[k].append(x)
    return {k: torch.stack(v) for k, v in pieces.items()}
