"""One winding of the wrist for the models (``data.robot_turns = "home"``).

Two of the YuMi's joints turn more than once (ABB axes 4 and 6, :func:`robot.model.full_turn_joints`):
an angle and the angle a full turn away put every link in the same place. The recorded waves
hold axis 4 at about -4.95 rad, every other gesture at about 1.37 rad: the same wrist, a turn
apart. Fitted on the trials as recorded, stages 3-4 learn that a wave needs a full turn of the
wrist, and a robot that starts from the home pose unwinds it before it waves.

With ``robot_turns = "home"`` every trial that stages 3-4 see is shifted by whole turns
(:func:`robot.model.winding_offset`, from its first frame) so that it starts in the winding nearest
the home pose -- no pose changes and the trajectory stays continuous -- and :class:`WindingPredictor`
puts a run's predictor between the models and the robot: the first robot frame it observes after
``reset`` fixes the episode's offset, every observed frame is shifted by it before the models read
it, and every prediction and command (``predict``'s ``robot``, ``robot_samples``, ``robot_samples_raw``;
``next_window``) is shifted back into the winding the robot is in. What the run stores (its trials,
joint ranges, home pose) and every score stay in the recorded joints.
"""
from __future__ import annotations

import numpy as np

from recordings import InteractionDataset
from robot.model import RIGHT_ARM_JOINTS, full_turn_joints, winding_offset

ROBOT_KEYS = ("robot", "robot_samples", "robot_samples_raw")


def turn_joints(channels) -> np.ndarray:
    """``(Dr,)`` bool: which of the robot's channels turn more than once -- ABB axes 4 and 6 where the
    channels are the YuMi's right arm (:data:`robot.model.RIGHT_ARM_JOINTS`, the recordings' order);
    none for another robot, whose limits the project does not know (the option then changes nothing)."""
    channels = tuple(str(c) for c in channels)
    return full_turn_joints() if channels == RIGHT_ARM_JOINTS else np.zeros(len(channels), bool)


def wound(ds: InteractionDataset, home: np.ndarray) -> InteractionDataset:
    """``ds`` with every trial's robot stream ``(T, 7)`` shifted into the winding nearest ``home``
    (:func:`robot.model.winding_offset` of its first frame); the other streams as they are."""
    home = np.asarray(home, float)
    return InteractionDataset([in_winding(r, home) for r in ds], name=ds.name)


def in_winding(rec, home: np.ndarray):
    """One trial of :func:`wound`: ``rec`` with its robot stream shifted by whole turns into the winding
    nearest ``home`` (``rec`` itself where no shift is needed)."""
    r = rec.streams["robot"]
    off = winding_offset(r[0], np.asarray(home, float), turn_joints(rec.channels["robot"]))
    if not np.any(off):
        return rec
    return rec.with_streams({**rec.streams, "robot": (r + off).astype(r.dtype)})


class Winding:
    """The episode's offset ``(Dr,)`` (whole turns) between the robot's winding and the models':
    fixed by the first robot frame after :meth:`reset` (:func:`robot.model.winding_offset`)."""

    def __init__(self, home, turns):
        self.home = np.asarray(home, float)
        self.turns = np.asarray(turns, bool)
        if self.turns.shape != self.home.shape:
            raise ValueError(f"winding: {self.turns.shape[0]} joint flags for a {self.home.shape[0]}-joint home pose")
        self.offset: np.ndarray | None = None

    def reset(self) -> None:
        self.offset = None

    def into(self, robot) -> np.ndarray:
        """Robot frame ``(Dr,)`` or frames ``(L, Dr)`` as recorded -> the models' winding (the first
        frame of the episode fixes the offset)."""
        robot = np.asarray(robot, np.float64)
        if self.offset is None:
            self.offset = winding_offset(robot if robot.ndim == 1 else robot[0], self.home, self.turns)
        return robot + self.offset

    def back(self, x):
        """The models' frames -> the robot's winding."""
        return x if self.offset is None or x is None else np.asarray(x) - self.offset

    def back_dict(self, out: dict) -> dict:
        out = dict(out)
        for k in ROBOT_KEYS:
            if k in out and out[k] is not None:
                out[k] = self.back(out[k])
        return out


def unwound(members) -> tuple[list, "Winding | None"]:
    """An ensemble's members without their :class:`WindingPredictor` wrappers, and the one
    :class:`Winding` the ensemble then applies itself (None where no member is wrapped; refused
    where only some are, or their home poses disagree)."""
    members = list(members)
    wrapped = [isinstance(m, WindingPredictor) for m in members]
    if not any(wrapped):
        return members, None
    if not all(wrapped):
        raise ValueError("an ensemble's members must agree on data.robot_turns: some see the robot in one winding "
                         "of the wrist ('home'), some as recorded")
    homes = np.stack([m.winding.home for m in members])
    if np.any(np.abs(homes - homes[0]) > np.pi / 2):
        raise ValueError("an ensemble's members put the wrist into different windings (their home poses differ)")
    return [m.inner for m in members], Winding(homes[0], members[0].winding.turns)


class WindingPredictor:
    """A predictor (``reset / observe / observe_many / advance / predict / next_window``) of a run
    fitted with ``robot_turns = "home"``, seen in the robot's own winding (see the module doc).
    ``home (Dr,)`` rad: the run's home pose; ``turns (Dr,)`` bool: the joints that turn more than once
    (:func:`turn_joints`, default the YuMi's). Everything else is the wrapped predictor's."""

    def __init__(self, inner, home, turns=None):
        self.inner = inner
        self.winding = Winding(home, full_turn_joints() if turns is None else turns)

    @property
    def offset(self) -> np.ndarray | None:
        return self.winding.offset

    def __getattr__(self, name):
        if name in ("inner", "winding"):      # not yet set (copy, pickle): no recursion
            raise AttributeError(name)
        return getattr(self.inner, name)

    def reset(self, **kw) -> None:
        self.winding.reset()
        self.inner.reset(**kw)

    def observe(self, human, robot, **kw):
        return self.inner.observe(human, self.winding.into(robot), **kw)

    def observe_many(self, human, robot, **kw) -> None:
        if len(robot):
            robot = self.winding.into(robot)
        self.inner.observe_many(human, robot, **kw)

    def advance(self, n: int) -> None:
        self.inner.advance(n)

    def predict(self, horizon: int, **kw) -> dict:
        return self.winding.back_dict(self.inner.predict(horizon, **kw))

    def next_window(self, **kw) -> np.ndarray:
        return self.winding.back(self.inner.next_window(**kw))


def winding_of(predictor, run):
    """``predictor`` as the robot sees it: wrapped in :class:`WindingPredictor` where ``run`` (a
    :class:`~inference.trained.TrainedRun`) was fitted with ``data.robot_turns = "home"``."""
    if run.variant.data.robot_turns == "home":
        return WindingPredictor(predictor, run.home_pose, turn_joints(run.manifest["channels"]["robot"]))
    return predictor
