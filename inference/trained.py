"""A trained run as one object: what notebooks, evaluation and the closed loop load.

:func:`load_run` reads a run directory (checkpoints, config, manifest) into a
:class:`TrainedRun`, which builds the generative chain on either array library and the
online predictor, applies the run's human representation to recorded humans, and
predicts the robot's future at an anchor (:meth:`TrainedRun.predict`).
"""
from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from pgm.chain import Chain
from pgm.lean import lean
from pgm.ops import NUMPY, TORCH
from recordings import InteractionDataset, Recording

from . import checkpoint as ckpt
from .data import online_representation, prepare_humans
from .predictor import ChainPredictor
from .staged import STAGES, Models, load_models
from .variant import Variant

BACKENDS = ("torch", "numpy")


#: ``metrics.json`` ``hhi_vs_hri`` key of a comparison run by the source its stages 1-2 were fitted on
#: (``data.dynamics_data``); the run under study is reported as ``hhi_dynamics`` whatever its source
#: (``hhi_vs_hri.source`` names it).
DYNAMICS_KEYS = {"hhi": "pairs_only_dynamics", "hri": "hri_dynamics", "both": "both_dynamics",
                 "hhi_then_hri": "finetuned_dynamics"}


def role_of(v: Variant) -> str:
    """The part a run plays in a comparison: ``hme`` (the paper's method: stage 4 driven by
    dynamics fitted on the human-human pairs, ``dynamics_data = "hhi"``, or on them and then
    fine-tuned on the HRI humans, ``"hhi_then_hri"``, as ``configs/paper.toml`` does),
    ``raw_hr``, ``raw_r``, ``hri_only`` (dynamics fitted on the HRI humans alone) or
    ``hhi_hri`` (on both human sources at once, ``dynamics_data = "both"``)."""
    if v.data.dynamics_data == "hri":
        return "hri_only"
    if v.data.dynamics_data == "both":
        return "hhi_hri"
    # dynamics_pose (ours: d and the raw pose) is a variant of the paper's method and plays its part
    return {"dynamics": "hme", "human_raw": "raw_hr", "none": "raw_r", "dynamics_pose": "hme"}[v.model.stage4_input]


class TrainedRun:
    """The four frozen stages of a run with its normalisations and manifest."""

    def __init__(self, path: Path | None, variant: Variant, models: Models, norms: dict, manifest: dict):
        self.path, self.variant, self.models, self.norms, self.manifest = path, variant, models, norms, manifest
        self._chains: dict[str, Chain] = {}

    @property
    def role(self) -> str:
        return role_of(self.variant)

    @property
    def name(self) -> str:
        return self.variant.name

    @property
    def joint_ranges(self) -> np.ndarray:
        """``(Dr,)`` the robot's joint ranges over the run's training trials (NRMSD units)."""
        return np.asarray(self.manifest["joint_ranges_rad"], float)

    @property
    def home_pose(self) -> np.ndarray:
        return np.asarray(self.manifest["home_pose_rad"], float)

    @property
    def rate_hz(self) -> float:
        return float(self.variant.rate_hz)

    @property
    def calibration(self):
        """The run's post-hoc spread calibration (``RUN/calibration.json``, ``ibg calibrate``), or None."""
        if not hasattr(self, "_calibration"):
            from .calibration import load_calibration
            self._calibration = load_calibration(self.path) if self.path is not None else None
        return self._calibration

    @property
    def ensemble_calibration(self):
        """An ensemble run's calibration of its centred predictive on its own mean's errors
        (``RUN/calibration_ensemble.json``, ``ibg calibrate``; :mod:`inference.calibration`), or None."""
        if not hasattr(self, "_ensemble_calibration"):
            from .calibration import load_ensemble_calibration
            self._ensemble_calibration = (load_ensemble_calibration(self.path)
                                          if self.path is not None and self.is_ensemble else None)
        return self._ensemble_calibration

    @property
    def loop_calibration(self):
        """The closed loop's calibration (``RUN/calibration_loop.json``, ``ibg calibrate --loop``), or None."""
        if not hasattr(self, "_loop_calibration"):
            from .calibration import load_calibration
            self._loop_calibration = load_calibration(self.path, loop=True) if self.path is not None else None
        return self._loop_calibration

    def training_trials(self) -> InteractionDataset:
        """The HRI training and validation trials stored in the run (its representation)."""
        from .run import load_run_trials
        return load_run_trials(self.path)

    # ----------------------------------------------------------- generation
    def chain(self, backend: str = "torch") -> Chain:
        """The generative chain on the torch modules or on their numpy mirrors."""
        if backend not in BACKENDS:
            raise ValueError(f"backend must be one of {BACKENDS}, got {backend!r}")
        if backend not in self._chains:
            m = self.models
            stages = (m.human, m.dynamics, m.robot, m.embodiment)
            if backend == "numpy":
                stages = tuple(lean(s) for s in stages)
            self._chains[backend] = Chain(*stages, stage4_input=self.variant.model.stage4_input,
                                          relative=self.variant.model.window_origin == "previous_frame",
                                          human_relative=self.variant.human_origin == "previous_frame",
                                          ops=NUMPY if backend == "numpy" else TORCH,
                                          clock=self.variant.clock_taus)
        return self._chains[backend]

    # ------------------------------------------------------------ members
    @property
    def is_ensemble(self) -> bool:
        return self.variant.members > 1

    def single(self) -> "TrainedRun":
        """Member 0 alone: this run's own four stages, as a single fit (``members = 1``)."""
        if not self.is_ensemble:
            return self
        return TrainedRun(self.path, dataclasses.replace(self.variant, members=1), self.models, self.norms,
                          self.manifest)

    @property
    def member_runs(self) -> list["TrainedRun"]:
        """The fits of an ensemble run (``members = K``), each a single run: member 0 (this
        directory's stages, :meth:`single`) and ``RUN/members/<i>/``; ``[self]`` for a single fit."""
        if not self.is_ensemble:
            return [self]
        if not hasattr(self, "_members"):
            from .run import member_dir, member_seed

            runs = [self.single()]
            for i in range(1, self.variant.members):
                m = load_run(member_dir(self.path, i))
                want = dataclasses.replace(self.variant, seed=member_seed(self.variant.seed, i), members=1)
                if m.variant != want:
                    raise ckpt.RunError(f"member {i} of the ensemble run was not fitted with the run's variant "
                                        f"(seed {want.seed}, members = 1)", source=str(m.path))
                runs.append(m)
            self._members = runs
        return self._members

    def predictor(self, *, backend: str = "numpy", **kwargs):
        """An online predictor (:class:`~inference.predictor.ChainPredictor`) of this run;
        the rollout stride, anchoring and predictive default to the variant's, and the
        run's calibration (if any) is applied (``calibration=None``: the model's own).
        An ensemble run (``members = K``) gives the :class:`~inference.ensemble.EnsemblePredictor`
        of its members' predictors, each with its own calibration (or none, ``calibration=None``), and with
        its predictive centred, the ensemble's own calibration where the run holds one
        (``RUN/calibration_ensemble.json``, :attr:`ensemble_calibration`)."""
        if self.is_ensemble:
            if kwargs.get("calibration", False) not in (False, None):
                raise ValueError("an ensemble run's members carry their own calibrations: pass calibration=None "
                                 "or none; or build the members' predictors from run.member_runs")
            from .ensemble import ensemble_of_runs

            ens = ensemble_of_runs(self.member_runs, predictor=lambda r: r.predictor(backend=backend, **kwargs),
                                   name=self.role)
            if "calibration" not in kwargs and ens.predictive == "centred":    # the ensemble's own, where it holds one
                ens.calibration = self.ensemble_calibration
            return ens
        hn, rn = self.norms["human"], self.norms["robot"]
        kwargs.setdefault("stride", self.variant.model.rollout_stride or None)
        kwargs.setdefault("robot_stride", self.variant.model.robot_rollout_stride or None)
        kwargs.setdefault("anchor_frames", self.variant.model.anchor_frames)
        kwargs.setdefault("smoothing", self.variant.model.predictive_smoothing)
        kwargs.setdefault("obs_noise", self.variant.model.predictive == "observation")
        if "calibration" not in kwargs:          # not read at all when the caller names one (or None)
            kwargs["calibration"] = self.calibration
        from .winding import winding_of
        return winding_of(ChainPredictor(self.chain(backend), (hn.mean["human"], hn.std["human"]),
                                         (rn.mean["robot"], rn.std["robot"]), name=self.role, **kwargs), self)

    def online_representation(self):
        """The run's human representation, frame by frame (causal)."""
        return online_representation(self.variant)

    def represent(self, human: np.ndarray, *, rate_hz: float | None = None) -> np.ndarray:
        """A recorded human arm ``(T, Dh)`` (at the run's rate) in the run's representation."""
        human = np.asarray(human, np.float32)
        if human.ndim != 2 or human.shape[1] != self.models.dynamics.channels:
            raise ValueError(f"human must be (T, {self.models.dynamics.channels}), got {human.shape}")
        rec = Recording(streams={"human": human}, channels={"human": tuple(self.norms["human"].channels["human"])},
                        units={"human": "m"}, rate_hz=rate_hz or self.rate_hz, action="hand_shake",
                        active=np.ones(len(human), bool), source="<array>", trial=0)
        return prepare_humans(InteractionDataset([rec]), self.variant)[0].streams["human"]

    def predict(self, human: np.ndarray, robot: np.ndarray, *, anchor: int, horizon: int | None = None,
                samples: int = 0, seed: int = 0, represented: bool = False, backend: str = "torch") -> np.ndarray:
        """The robot's frames ``anchor .. anchor + horizon - 1`` (rad) after observing the
        human and robot frames before ``anchor``.

        ``human (T, Dh)`` as recorded (put through the run's representation here, causally)
        unless ``represented``; ``robot (T, Dr)`` rad. Returns ``(horizon, Dr)`` (the mean,
        ``samples = 0``) or ``(samples, horizon, Dr)`` posterior-predictive samples.
        """
        horizon = horizon or self.variant.horizon
        human, robot = np.asarray(human, float), np.asarray(robot, float)
        if len(human) != len(robot):
            raise ValueError(f"human and robot must have the same frames, got {len(human)} and {len(robot)}")
        if not 1 <= anchor <= len(robot):
            raise ValueError(f"anchor must be in 1..{len(robot)} (frames observed before it), got {anchor}")
        if not represented:
            human = self.represent(human)
        p = self.predictor(backend=backend, seed=seed)
        p.observe_many(human[:anchor], robot[:anchor])
        out = p.predict(horizon, samples=samples, human=False)
        return out["robot_samples"] if samples else out["robot"]


def load_run(path: str | Path, stages=STAGES) -> TrainedRun:
    """Read a run directory; every missing, corrupted or incompatible file is named."""
    path = Path(path)
    if not (path / "config.toml").exists():
        raise ckpt.RunError("not a run directory (no config.toml); make one with `ibg train`", source=str(path))
    v, models, norms = load_models(path, stages)
    if v.members > 1:          # an ensemble run: its members must be there (they are loaded on first use)
        from .run import member_dir

        for i in range(1, v.members):
            if not (member_dir(path, i) / "config.toml").exists():
                raise ckpt.RunError(f"member {i} of this ensemble run (members = {v.members}) is missing; "
                                    "finish it with `ibg train ... --resume`", source=str(member_dir(path, i)))
    return TrainedRun(path, v, models, norms, ckpt.read_manifest(path))
