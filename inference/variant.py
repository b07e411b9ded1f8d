"""Declarative model variants: TOML files validated against a typed schema.

A variant file may inherit from another with ``base = "paper.toml"`` (resolved relative
to the file) and list only its differences; tables are merged key by key. Every field
is typed and has a default; a bad field gets an error naming it and the allowed values.

Schema (tables and fields) -- see ``configs/paper.toml`` for documented values:

* top level: ``name``, ``seed``, ``members``, ``members_predictive``, ``rate_hz``, ``window``, ``horizon``
* ``[data]``: ``hhi``, ``hri`` (paths or ``"synthetic"``), ``human_frame``, ``scale_arm``,
  ``arm_scale_frames``, ``canonical_arm``, ``robot_turns``, ``speed_augment``, ``speed_copies``, ``dynamics_augment_copies``,
  ``dynamics_yaw_deg``, ``dynamics_pitch_deg``, ``dynamics_speed``, ``dynamics_speed_centre``, ``dynamics_segment_ratio``, ``dynamics_reach``, ``dynamics_still_s``, ``hri_augment_copies``, ``hri_yaw_deg``, ``hri_pitch_deg``,
  ``hri_segment_ratio``, ``hri_blend_copies``, ``hri_blend_weight``, ``val_fraction``, ``dynamics_data``, ``dynamics_hri_augmented``, ``synthetic_scale``
* ``[model]``: ``z_dim``, ``d_dim``, ``hidden``, ``rnn_hidden``, ``stage4_rnn_hidden``, ``stage4_hidden``, ``cell``, ``likelihood``,
  ``obs_scale``, ``learn_obs_scale``, ``kl_direction``, ``jsd_weight``, ``jsd_samples``,
  ``stage4_input``, ``window_origin``, ``human_window_origin``, ``stage4_objective``, ``stage4_free_running_weight``, ``rollout_latent``, ``free_running_stride``, ``rollout_home_fraction``, ``rollout_prime_frames``, ``anchor_frames``, ``rollout_stride``, ``robot_rollout_stride``, ``predictive``, ``predictive_smoothing``, ``stage4_input_noise``, ``stage4_input_dropout``, ``rollout_feedback_noise``, ``stage4_clock_s``, ``stage4_clock_features``, ``stage4_tool_scale_m``
* ``[train]`` (defaults for every stage) and ``[train.stage1]`` .. ``[train.stage4]``
  (overrides): ``optimizer``, ``lr``, ``lr_final``, ``weight_decay``, ``batch_size``, ``steps``, ``eval_every``,
  ``patience``, ``kl_weight``, ``kl_anneal_steps``, ``clip_norm``, ``max_loss``, ``device``,
  ``chunk_frames``, ``burn_in``, ``rollout_segment``, ``ema_decay``, ``keep``, ``keep_top``, ``val_objective``
* ``[loop]``: ``execution``, ``ensemble_m``, ``chunk_frames``, ``prime_frames``, ``reach_radius_m``, ``reach_gain``, ``reach_max_step_rad``, ``reach_budget_s``, ``reach_target_m``, ``reach_gate``, ``feedback``, ``anchor_frames`` (how the run acts in the closed loop)
"""
from __future__ import annotations

import dataclasses
import tomllib
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any, Mapping, get_type_hints

from pgm.clock import clock_taus
from pgm.dynamics import KL_DIRECTIONS
from pgm.embedding import LIKELIHOODS
from pgm.embodiment import ROLLOUT_LATENTS, STAGE4_INPUTS, STAGE4_OBJECTIVES

WINDOW_ORIGINS = ("absolute", "previous_frame")


class VariantError(ValueError):
    """A variant file or field is invalid (the message names file and field)."""


def choice(*values, default):
    return field(default=default, metadata={"choices": values})


def bounded(default, *, lo=None, hi=None, lo_open=False):
    return field(default=default, metadata={"lo": lo, "hi": hi, "lo_open": lo_open})


@dataclass(frozen=True)
class DataSpec:
    hhi: str = "synthetic"            #: human-human data: a path any importer reads, or "synthetic"
    hri: str = "synthetic"            #: human-robot data: a path, or "synthetic"
    human_frame: str = choice("shoulder", "as_recorded", default="shoulder")
    scale_arm: bool = True            #: rescale each human to a reference arm length (HHI <-> HRI transfer)
    #: frames over which the (causal) arm scale is estimated, then fixed (20 = 0.5 s at 40 Hz)
    arm_scale_frames: int = bounded(20, lo=1)
    #: every frame's arm rebuilt along its segments' directions with fixed lengths (after the
    #: scale; recordings.transforms.canonical_arm): the two sets' proportions and a tracker's
    #: bone-length jitter leave the representation (issue 14). False: the recorded segments
    canonical_arm: bool = False
    #: the robot's joints that turn more than once (ABB axes 4 and 6, robot.model.full_turn_joints)
    #: as stages 3-4 see them: "recorded" (as the trials hold them: the waves keep axis 4 one full
    #: turn from every other gesture, the same wrist) or "home" (every trial shifted by whole turns
    #: so that it starts in the winding nearest the home pose, robot.model.winding_offset: one
    #: winding for every gesture, no pose changed; the predictors convert back to the winding the
    #: robot is in, inference.winding). Joint ranges, NRMSD and the stored trials stay as recorded;
    #: another robot than the YuMi's right arm has no joint wound (inference.winding.turn_joints)
    robot_turns: str = choice("recorded", "home", default="recorded")
    val_fraction: float = bounded(0.2, lo=0.0, hi=0.9)
    #: what stages 1-2 are fitted on: "hhi" (the human-human pairs, the paper), "hri" (the
    #: human-robot trials' humans alone), or "both" (the pairs plus the HRI humans as
    #: single-person sequences: no JSD term and no partner KL for them), or "hhi_then_hri"
    #: (fitted on the pairs, then stage 2 fine-tuned on the HRI humans)
    dynamics_data: str = choice("hhi", "hri", "both", "hhi_then_hri", default="hhi")
    #: "hhi_then_hri": SVI steps of the stage-2 fine-tuning on the HRI humans (stage 2's other settings)
    dynamics_finetune_steps: int = bounded(200, lo=1)
    #: "hhi_then_hri": SVI steps of fine-tuning stage 1 (the human embedding, fitted on the pairs)
    #: on the HRI humans' windows before stage 2 is fitted (stage 1's other settings; 0: stage 1
    #: stays as fitted on the pairs). The pairs' embedding reconstructs the HRI humans' windows
    #: ~5x worse than its own (docs/evaluation.md), which stage-2 fine-tuning alone cannot mend
    embedding_finetune_steps: int = bounded(0, lo=0)
    #: "both": the weight of the HRI humans' terms in stages 1-2 relative to the pairs' (1: equal per frame)
    hri_dynamics_weight: float = bounded(1.0, lo=0.0)
    #: "both" / "hhi_then_hri": stages 1-2 see the HRI humans of what stages 3-4 are fitted on --
    #: the training trials and their augmented copies (hri_augment_copies, speed_augment) -- instead
    #: of the training trials alone (False), so that the d read from a copy's person by the frozen
    #: stage 2 in stage 4 was fitted on such people too. Validation trials are never augmented
    dynamics_hri_augmented: bool = False
    #: training-time speed augmentation of the human-robot training trials (stages 3-4): copies
    #: played ``speed_copies`` speeds evenly spread over 1 +- speed_augment (0: none); the
    #: person and the robot are sped up together, as a faster or slower partner would be
    speed_augment: float = bounded(0.0, lo=0.0, hi=0.5)
    speed_copies: int = bounded(4, lo=1)
    #: training-time augmentation of what stages 1-2 are fitted on (issue 14): this many copies of
    #: each training trial, every person of a copy turned about their own shoulder by a random
    #: heading (uniform in +- dynamics_yaw_deg about the vertical) and elevation (+-
    #: dynamics_pitch_deg about the lateral axis), the trial played at a random speed in
    #: dynamics_speed_centre +- dynamics_speed (1 +- 0: none). Validation trials are never augmented
    dynamics_augment_copies: int = bounded(0, lo=0)
    dynamics_yaw_deg: float = bounded(0.0, lo=0.0, hi=180.0)
    dynamics_pitch_deg: float = bounded(0.0, lo=0.0, hi=90.0)
    dynamics_speed: float = bounded(0.0, lo=0.0, hi=0.5)
    #: the centre of the copies' speeds (< 1: slower on average; the HRI trials' people move
    #: slower than NuiSI's pairs, docs/evaluation.md)
    dynamics_speed_centre: float = bounded(1.0, lo=0.6, hi=1.5)
    #: ... and each person's motion shrunk (recordings.transforms.reduced_reach): the arm's
    #: segments turned only a fraction uniform in [1 - dynamics_reach, 1] of the way from their
    #: first-frame directions to their recorded ones (0: none): a person who reaches less far
    dynamics_reach: float = bounded(0.0, lo=0.0, hi=0.9)
    #: ... and its proportions changed: the upper arm scaled by 1 + a, the forearm by 1 - a,
    #: a uniform in +- dynamics_segment_ratio per person (the sets' segments differ: docs/evaluation.md)
    dynamics_segment_ratio: float = bounded(0.0, lo=0.0, hi=0.5)
    #: ... and framed by standing still: every person of a copy holds the copy's first pose for a
    #: time uniform in [0, dynamics_still_s] seconds before the motion and its last pose for
    #: another such time after it (the same times for both partners of a pair; 0: none). The
    #: human-robot trials' people stand 1-2 s before and 2-3.5 s after their gesture, NuiSI's
    #: pairs 0-0.4 s (docs/evaluation.md)
    dynamics_still_s: float = bounded(0.0, lo=0.0, hi=10.0)
    #: training-time augmentation of the person in the human-robot training trials (stages 3-4):
    #: this many copies of each, the person turned about their shoulder (heading +- hri_yaw_deg,
    #: elevation +- hri_pitch_deg) and re-proportioned (+- hri_segment_ratio, as above), the
    #: robot's recorded answer unchanged (0: none). Validation trials are never augmented
    hri_augment_copies: int = bounded(0, lo=0)
    hri_yaw_deg: float = bounded(0.0, lo=0.0, hi=180.0)
    hri_pitch_deg: float = bounded(0.0, lo=0.0, hi=90.0)
    hri_segment_ratio: float = bounded(0.0, lo=0.0, hi=0.5)
    #: training-time augmentation of the human-robot training trials (stages 3-4; 0: none): this many
    #: blends of each trial with another training trial of its gesture (drawn at random): the two
    #: aligned by DTW on person and robot together and averaged, frames and times, with the partner's
    #: weight uniform in [0, hri_blend_weight] (recordings.blend): interactions between two
    #: demonstrations, in their timing as in their poses. Validation trials are never blended
    hri_blend_copies: int = bounded(0, lo=0)
    hri_blend_weight: float = bounded(0.5, lo=0.0, hi=1.0)
    synthetic_scale: float = bounded(1.0, lo=0.0, lo_open=True)


@dataclass(frozen=True)
class ModelSpec:
    z_dim: int = bounded(5, lo=1)
    d_dim: int = bounded(5, lo=1)
    hidden: int = bounded(128, lo=1)
    rnn_hidden: int = bounded(64, lo=1)
    #: stage 4's own GRU width and MLP width (0: rnn_hidden / hidden): its capacity apart from stages 1-3
    stage4_rnn_hidden: int = bounded(0, lo=0)
    stage4_hidden: int = bounded(0, lo=0)
    cell: str = choice("gru", "lstm", default="gru")
    likelihood: str = choice(*LIKELIHOODS, default="normal")
    obs_scale: float = bounded(0.1, lo=0.0, lo_open=True)
    learn_obs_scale: bool = False
    kl_direction: str = choice(*KL_DIRECTIONS, default="pq")
    jsd_weight: float = bounded(1.0, lo=0.0)
    jsd_samples: int = bounded(8, lo=1)
    stage4_input: str = choice(*STAGE4_INPUTS, default="dynamics")
    #: what a window x_{t:t+w} is measured from: "absolute" (the normalised frames) or
    #: "previous_frame" (displacements from x_{t-1}, the last frame before the window)
    window_origin: str = choice(*WINDOW_ORIGINS, default="absolute")
    #: the same for the human's windows (stages 1-2 and the human's rollouts) alone: "same" (as
    #: window_origin), "absolute" or "previous_frame" (issue 14: displacements look alike whichever
    #: data set a person comes from -- the pairs' embedding reconstructs the HRI humans' windows
    #: ~9x better -- while the robot's windows can stay absolute for the closed loop)
    human_window_origin: str = choice("same", *WINDOW_ORIGINS, default="same")
    #: stage 4's objective: "teacher_forced" (the paper's KL on the recorded robot past),
    #: "free_running" (the chain generates its own past; recorded windows scored), or "both"
    stage4_objective: str = choice(*STAGE4_OBJECTIVES, default="teacher_forced")
    #: ``stage4_objective = "both"``: the free-running likelihood's weight against the teacher-forced
    #: KL (a tempered likelihood, ``pyro.poutine.scale``; 1: the two summed as they are). Refused with
    #: another objective, where there is nothing to weigh it against (:meth:`ModelSpec.__post_init__`)
    stage4_free_running_weight: float = bounded(1.0, lo=0.0, lo_open=True)
    #: free-running rollouts draw z^r: its "mean", or "sample" (loc + scale * eps, eps a latent site)
    rollout_latent: str = choice(*ROLLOUT_LATENTS, default="mean")
    #: free running: frames of each decoded window fed back before the next is decoded (1: every
    #: frame, as the receding loop executes; k: as the loop's "chunk" execution with chunk_frames = k)
    free_running_stride: int = bounded(1, lo=1)
    #: free running: the share of training rollouts started from the home pose (the training
    #: shakes' and fist bumps' mean first pose) instead of the trial's recorded first pose, so
    #: that the gesture is read from the person and not from where the arm starts
    rollout_home_fraction: float = bounded(0.0, lo=0.0, hi=1.0)
    #: stage 4 in training (0: off): every trial is seen as if person and robot had stood still
    #: for this many frames before it -- stage 2 reads the human's first frame P more times, and
    #: the free-running rollouts consume their start pose (with those inputs) P more times before
    #: they run -- as the primed closed loop ([loop] prime_frames) starts at test time
    rollout_prime_frames: int = bounded(0, lo=0)
    #: predictions continue from the last observed robot frame: its residual (observed - predicted)
    #: is added to the future, decaying as exp(-(k+1) / anchor_frames) (0: off; inference.predictor)
    anchor_frames: float = bounded(0.0, lo=0.0)
    #: frames of each decoded window fed back in rollouts (evaluation); 0: the whole window
    rollout_stride: int = bounded(0, lo=0)
    #: the same for the robot's windows (0: as rollout_stride); 1 feeds back only the first
    #: frame of each robot window, as free-running training and the receding closed loop do
    robot_rollout_stride: int = bounded(0, lo=0)
    #: what a posterior-predictive sample of the robot is: "observation" (the decoder's
    #: observation noise drawn on every frame and joint: the predictive of one recording) or
    #: "trajectory" (no observation noise: the spread comes from the sampled latent path)
    predictive: str = choice("observation", "trajectory", default="observation")
    #: Gaussian smoothing (std, frames) of the predicted robot futures along the horizon, mean and
    #: samples (0: none): removes the jumps between decoded windows (inference.predictor)
    predictive_smoothing: float = bounded(0.0, lo=0.0)
    #: stage 4 in training only (a regulariser; 0: off): the input stream u is drawn around what
    #: the frozen stage 2 gives. For "dynamics" u_t ~ N(loc, (k * scale)^2) with p(d_t | h_t)'s own
    #: scale (k = 1: d sampled from the model instead of its mean); for "human_raw" N(x^h_t, k^2)
    #: in normalised units (no effect with "none"). Validation and prediction always use the mean
    stage4_input_noise: float = bounded(0.0, lo=0.0)
    #: stage 4 in training only (a regulariser, ours, issue 13; 0: off): each channel of the person's input
    #: stream (d, or the raw pose; never the interaction clock's) is dropped for a whole rollout or chunk with
    #: this probability, the kept ones scaled by 1 / (1 - p) (inverted dropout over a sequence, as variational
    #: dropout drops an RNN's inputs), so that no one channel carries the answer. Validation and prediction
    #: read every channel
    stage4_input_dropout: float = bounded(0.0, lo=0.0, hi=0.9)
    #: free-running stage 4 in training only (0: off): Gaussian noise of this std (normalised
    #: units) added to every robot frame the rollout feeds back, so that the chain learns to
    #: return to the demonstration from states its own errors lead to (as DART perturbs a
    #: demonstrator); the scored windows are the recorded ones. No effect when teacher forced
    rollout_feedback_noise: float = bounded(0.0, lo=0.0)
    #: the interaction clock (ours, issue 13; 0: off): stage 4's robot cell also reads how long the
    #: interaction has run, as exp(-t / tau) for tau = (0.5, 1, 2) x this many seconds (pgm.clock),
    #: counted from the trial's first frame (priming frames read 0). Causal: an online loop knows
    #: how many frames it has run
    stage4_clock_s: float = bounded(0.0, lo=0.0)
    #: how many clock features (pgm.clock): tau = (0.5, 1, 2) x stage4_clock_s for 3, each further one twice
    #: as slow (4: also 4 x, 5: also 8 x), for the later phases of a long interaction
    stage4_clock_features: int = bounded(3, lo=1, hi=8)
    #: free-running stage 4 (ours, issue 13; 0: off): the rollouts are also scored by where they put
    #: the robot's tool -- the first frame of every decoded window (the frame the receding loop
    #: commands), through the arm's forward kinematics (robot.tool_torch), against the recorded
    #: frame's tool point, as a Gaussian of this std (m) per axis: joint-space errors that move the
    #: tool (the shoulder's) count more than those that do not. The robot stream must be the
    #: YuMi's right arm in chain order
    stage4_tool_scale_m: float = bounded(0.0, lo=0.0)

    def __post_init__(self):
        # a variant read from TOML and one made by dataclasses.replace (a derived Raw HR / Raw R run) alike
        if self.stage4_free_running_weight != 1.0 and self.stage4_objective != "both":
            raise VariantError(f"field 'model.stage4_free_running_weight': {self.stage4_free_running_weight} weighs the "
                               f"free-running likelihood against the teacher-forced KL and needs "
                               f"model.stage4_objective = \"both\", got {self.stage4_objective!r}")


@dataclass(frozen=True)
class TrainSpec:
    optimizer: str = choice("adam", "clipped_adam", default="clipped_adam")
    lr: float = bounded(1e-3, lo=0.0, lo_open=True)
    #: learning-rate schedule: the fraction of ``lr`` reached at the last step, decayed
    #: geometrically step by step (ClippedAdam's ``lrd``; 1: constant). Needs clipped_adam
    lr_final: float = bounded(1.0, lo=0.0, hi=1.0, lo_open=True)
    #: L2 penalty of the optimiser on every parameter (Adam's weight_decay; 0: none)
    weight_decay: float = bounded(0.0, lo=0.0)
    batch_size: int = bounded(256, lo=1)
    steps: int = bounded(2000, lo=1)
    eval_every: int = bounded(100, lo=1)
    patience: int = bounded(5, lo=0)    #: evaluations without improvement before stopping (0: never)
    kl_weight: float = bounded(1.0, lo=0.0)
    kl_anneal_steps: int = bounded(0, lo=0)  #: linear warm-up of the KL weight (stages 1 and 3)
    clip_norm: float = bounded(10.0, lo=0.0, lo_open=True)
    max_loss: float = bounded(1e8, lo=0.0, lo_open=True)  #: a loss above this counts as exploding
    #: stages 2 and 4 (teacher forced): cut the trials into chunks of this many frames, each
    #: preceded by ``burn_in`` frames that warm the recurrent state up but are not scored
    #: (truncated back-propagation: more sequences in parallel, shorter sequential paths);
    #: 0 keeps whole trials. ``batch_size`` then counts chunks.
    chunk_frames: int = bounded(0, lo=0)
    burn_in: int = bounded(40, lo=0)
    #: free-running stage 4: truncated back-propagation through its rollouts, in segments of this
    #: many frames (a multiple of ``model.free_running_stride``). The whole rollout still runs (the
    #: same windows are scored); the gradient stops at segment boundaries. 0: through the whole trial
    rollout_segment: int = bounded(0, lo=0)
    #: where a stage is fitted: "auto" (CUDA where torch sees a GPU, else the CPU), "cpu" or "cuda".
    #: Checkpoints are written from the CPU either way; predictions and the closed loop run on the CPU
    device: str = choice("auto", "cpu", "cuda", default="auto")
    #: exponential moving average of the parameters (Polyak averaging; 0: off): after every step
    #: the average moves towards the current parameters by 1 - ema_decay (0.99: over ~100 steps).
    #: Validation, early stopping and the stored stage use the averaged parameters (torch's
    #: ``swa_utils.AveragedModel``); the optimiser keeps stepping the raw ones
    ema_decay: float = bounded(0.0, lo=0.0, hi=0.9999)
    #: which parameters the fit keeps: "best" (those of the lowest validation loss, evaluated every
    #: ``eval_every`` steps) or "last" (the last step's; validation is still computed and logged, and
    #: early stopping still applies). Where the validation split is a few trials (stage 4: the HRI
    #: trials' ``data.val_fraction``), the lowest of its losses is mostly noise
    keep: str = choice("best", "last", default="best")
    #: with ``keep = "best"``: the kept parameters are the mean of the ``keep_top`` best-validated states
    #: (weight averaging of the checkpoints of one fit; non-float buffers from the best; 1: the best alone).
    #: The validation loss of the mean is computed once more and reported as the stage's ``best_val``
    keep_top: int = bounded(1, lo=1)
    #: what the validation loss (early stopping, ``keep = "best"``) scores: "objective" (the stage's whole
    #: objective) or "free_running" (stage 4 with ``model.stage4_objective = "both"``: the likelihood of the
    #: validation trials under the chain's own rollouts alone, from the recorded and home starts -- what the
    #: closed loop runs -- without the teacher-forced KL). Training is unchanged
    val_objective: str = choice("objective", "free_running", default="objective")


@dataclass(frozen=True)
class LoopSpec:
    """How the run acts in the closed loop (``ibg closed-loop``, ``ibg interact``, ``make demo``)."""

    #: "receding": command the first frame of each newly predicted window; "ensemble": average every
    #: window still covering the next frame, weights exp(-ensemble_m * age) (temporal ensembling)
    #: "chunk": execute the first chunk_frames frames of a window, then decode the next (0: the window)
    execution: str = choice("receding", "ensemble", "chunk", default="receding")
    ensemble_m: float = bounded(0.1, lo=0.0)
    chunk_frames: int = bounded(0, lo=0)
    #: before its first command the model consumes the first frame (person and robot) this many extra
    #: times, as if both had stood still that long: its recurrent states start settled, not from zeros
    prime_frames: int = bounded(0, lo=0)
    #: reach assist (simulation.assist, ours; not the paper's method): within this distance (m) of the
    #: person's wrist the commanded tool point is pulled onto it, reach_gain of the offset per step (0: off)
    reach_radius_m: float = bounded(0.0, lo=0.0)
    reach_gain: float = bounded(0.2, lo=0.0, hi=1.0, lo_open=True)
    #: the reach assist's joint change per step at most (rad, max over joints)
    reach_max_step_rad: float = bounded(0.02, lo=0.0, lo_open=True)
    #: seconds of an episode the reach assist may act on at most (one touch per greeting; 0: no limit)
    reach_budget_s: float = bounded(1.0, lo=0.0)
    #: the distance (m) from the person's wrist the reach assist's pull aims at: it stops there (0: onto the wrist;
    #: the recorded robot's tool at its touch is 1-3 cm from the wrist, the benchmark's contact 0.10 m)
    reach_target_m: float = bounded(0.0, lo=0.0, hi=0.099)
    #: what holds the reach assist back: "recognised": it acts only while an online gesture recogniser
    #: (open-end DTW against the run's training people, told nothing) names a gesture that greets by
    #: touching (the shake, the fist bumps), so that it never reaches into a waving hand; "none": never held
    reach_gate: str = choice("none", "recognised", default="none")
    #: what the run reads as the robot's own past in the loop: "readings" (the arm's joint readings) or
    #: "commands" (its own previous command, an efference copy: a late reading -- a real arm's actuation
    #: delay -- then does not enter its anchoring; simulation.policies)
    feedback: str = choice("readings", "commands", default="readings")
    #: the anchoring of the run's predictions in the loop (model.anchor_frames: the last observed frame's
    #: residual carried into the future, decaying over this many frames); -1: the model's own. In the loop
    #: the observed robot is the arm (or, fed its commands, the run's own previous command), not a recording
    anchor_frames: float = bounded(-1.0, lo=-1.0)

    def __post_init__(self):
        if self.anchor_frames < 0 and self.anchor_frames != -1.0:
            raise VariantError(f"field 'loop.anchor_frames': {self.anchor_frames} must be >= 0 (frames; 0: off) "
                               "or -1 (the model's model.anchor_frames)")


@dataclass(frozen=True)
class Variant:
    name: str = "paper"
    seed: int = 0
    #: the run is an ensemble of this many complete four-stage fits on the same data (seeds
    #: ``seed``, ``seed + 1000``, ``seed + 2000``, ...; member 0 is the run directory itself, member i in
    #: ``RUN/members/<i>/``): every use of the run commands the mean of the members'
    #: predictions and draws from the mixture of their predictives (inference.ensemble)
    members: int = bounded(1, lo=1)
    #: an ensemble run's predictive: "mixture" (each member's draws around its own mean, the mixture of
    #: the members' predictives) or "centred" (each member's draws, with its calibration, moved onto the
    #: ensemble's mean: the members' spreads without the spread between their means; inference.ensemble)
    members_predictive: str = choice("mixture", "centred", default="mixture")
    rate_hz: float = bounded(40.0, lo=0.0, lo_open=True)
    window: int = bounded(10, lo=1)
    horizon: int = bounded(40, lo=1)
    data: DataSpec = field(default_factory=DataSpec)
    model: ModelSpec = field(default_factory=ModelSpec)
    train: TrainSpec = field(default_factory=TrainSpec)
    loop: LoopSpec = field(default_factory=LoopSpec)
    stages: Mapping[int, TrainSpec] = field(default_factory=dict)

    def __post_init__(self):
        # checks that join two sections (each section checks its own fields): refused at load, before
        # any stage is fitted or copied
        seg, stride = self.stage_train(4).rollout_segment, self.model.free_running_stride
        if seg % stride:
            raise VariantError(f"field 'train.stage4.rollout_segment': {seg} must be a multiple of "
                               f"model.free_running_stride ({stride})")
        for stage in (1, 2, 3, 4):
            spec = self.stage_train(stage)
            if stage < 4 and spec.val_objective != "objective":
                raise VariantError(f"field 'train.stage{stage}.val_objective': {spec.val_objective!r} is stage 4's "
                                   "alone (stages 1-3 validate their objective); set it in [train.stage4]")
            if spec.keep_top > 1 and spec.keep != "best":
                raise VariantError(f"field 'train.stage{stage}.keep_top': {spec.keep_top} averages the best-validated "
                                   f"states and needs keep = \"best\", got {spec.keep!r}")
        if self.stage_train(4).val_objective == "free_running" and self.model.stage4_objective != "both":
            raise VariantError("field 'train.stage4.val_objective': \"free_running\" scores the free-running term of "
                               f"model.stage4_objective = \"both\", got {self.model.stage4_objective!r} (\"free_running\" "
                               "validates its rollouts already, \"teacher_forced\" has none)")

    @property
    def clock_taus(self) -> tuple[float, ...]:
        """The interaction clock's time constants in frames (``()``: no clock; :func:`pgm.clock.clock_taus` of
        ``model.stage4_clock_s``, ``rate_hz`` and ``model.stage4_clock_features``)."""
        return clock_taus(self.model.stage4_clock_s, self.rate_hz, self.model.stage4_clock_features)

    @property
    def loop_anchor_frames(self) -> float:
        """The anchoring of the run's predictions in the closed loop: ``[loop] anchor_frames`` where it is
        set (>= 0), else ``model.anchor_frames``."""
        return self.loop.anchor_frames if self.loop.anchor_frames >= 0 else self.model.anchor_frames

    def stage_train(self, stage: int) -> TrainSpec:
        """The training options of ``stage`` (1..4): ``[train]`` merged with ``[train.stageN]``."""
        return self.stages.get(stage, self.train)

    @property
    def human_origin(self) -> str:
        """What the human's windows are measured from (``model.human_window_origin``, resolved)."""
        m = self.model
        return m.window_origin if m.human_window_origin == "same" else m.human_window_origin

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        stages = d.pop("stages")
        d["train"] = dict(d["train"])
        base = dataclasses.asdict(self.train)
        for k, spec in stages.items():
            diff = {f: v for f, v in spec.items() if v != base[f]}
            if diff:
                d["train"][f"stage{k}"] = diff
        return d


_SECTIONS = {"data": DataSpec, "model": ModelSpec, "train": TrainSpec, "loop": LoopSpec}


def _check_value(cls, f: dataclasses.Field, value: Any, where: str):
    typ = get_type_hints(cls)[f.name]
    name = f"{where}{f.name}"
    if typ is bool:
        if not isinstance(value, bool):
            raise VariantError(f"field '{name}': expected true or false, got {value!r}")
    elif typ is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise VariantError(f"field '{name}': expected an integer, got {value!r}")
    elif typ is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise VariantError(f"field '{name}': expected a number, got {value!r}")
        value = float(value)
    elif typ is str:
        if not isinstance(value, str):
            raise VariantError(f"field '{name}': expected a string, got {value!r}")
    meta = f.metadata
    if "choices" in meta and value not in meta["choices"]:
        raise VariantError(f"field '{name}': {value!r} is not allowed; allowed values: "
                           + ", ".join(repr(c) for c in meta["choices"]))
    lo, hi = meta.get("lo"), meta.get("hi")
    if lo is not None and (value < lo or (meta.get("lo_open") and value == lo)):
        raise VariantError(f"field '{name}': {value!r} must be {'>' if meta.get('lo_open') else '>='} {lo}")
    if hi is not None and value > hi:
        raise VariantError(f"field '{name}': {value!r} must be <= {hi}")
    return value


def _build(cls, table: Mapping[str, Any], where: str, skip: tuple[str, ...] = ()):
    if not isinstance(table, Mapping):
        raise VariantError(f"field '{where.rstrip('.')}': expected a table, got {table!r}")
    known = {f.name: f for f in fields(cls)}
    for key in table:
        if key not in known and key not in skip:
            allowed = ", ".join(k for k in known if k not in ("data", "model", "train", "loop", "stages"))
            raise VariantError(f"unknown field '{where}{key}'; allowed fields: {allowed}")
    kwargs = {}
    for key, value in table.items():
        if key in skip or key in _SECTIONS and cls is Variant:
            continue
        kwargs[key] = _check_value(cls, known[key], value, where)
    return kwargs


def variant_from_dict(raw: Mapping[str, Any]) -> Variant:
    """Validate a merged dict (no ``base``) into a :class:`Variant`."""
    raw = dict(raw)
    top = _build(Variant, raw, "", skip=("base",) + tuple(_SECTIONS))
    train_raw = dict(raw.get("train", {}))
    stage_raw = {k: train_raw.pop(k) for k in list(train_raw) if k.startswith("stage")}
    sections = {
        "data": DataSpec(**_build(DataSpec, raw.get("data", {}), "data.")),
        "model": ModelSpec(**_build(ModelSpec, raw.get("model", {}), "model.")),
        "loop": LoopSpec(**_build(LoopSpec, raw.get("loop", {}), "loop.")),
    }
    train = TrainSpec(**_build(TrainSpec, train_raw, "train."))
    stages = {}
    for key, table in stage_raw.items():
        if key not in ("stage1", "stage2", "stage3", "stage4"):
            raise VariantError(f"unknown field 'train.{key}'; allowed stage tables: stage1, stage2, stage3, stage4")
        stages[int(key[-1])] = dataclasses.replace(train, **_build(TrainSpec, table, f"train.{key}."))
    for k in (1, 2, 3, 4):
        stages.setdefault(k, train)
    return Variant(**top, **sections, train=train, stages=stages)


def _merge(base: dict, over: Mapping) -> dict:
    out = dict(base)
    for k, v in over.items():
        out[k] = _merge(out[k], v) if isinstance(v, Mapping) and isinstance(out.get(k), Mapping) else v
    return out


def load_raw(path: str | Path, _seen: tuple[Path, ...] = ()) -> dict:
    """Read a variant file and the chain of ``base`` files it inherits from, merged."""
    path = Path(path).resolve()
    if path in _seen:
        raise VariantError(f"file {path}: 'base' inheritance loops back to itself")
    try:
        with open(path, "rb") as fh:
            raw = tomllib.load(fh)
    except FileNotFoundError:
        raise VariantError(f"file {path}: no such variant file") from None
    except tomllib.TOMLDecodeError as exc:
        raise VariantError(f"file {path}: not valid TOML ({exc})") from None
    base = raw.pop("base", None)
    if base is None:
        return raw
    if not isinstance(base, str):
        raise VariantError(f"file {path}: field 'base' must be a file name, got {base!r}")
    return _merge(load_raw(path.parent / base, _seen + (path,)), raw)


def load_variant(path: str | Path) -> Variant:
    """Load, inherit and validate a variant TOML file."""
    raw = load_raw(path)
    try:
        return variant_from_dict(raw)
    except VariantError as exc:
        raise VariantError(f"file {path}: {exc}") from None


def dump_variant(v: Variant) -> str:
    """The resolved variant as TOML text (round-trips through :func:`variant_from_dict`)."""
    import tomli_w
    return tomli_w.dumps(v.to_dict())
