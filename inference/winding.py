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
from robot.model import full_turn_joints, winding_offset

ROBOT_KEYS = ("robot", "robot_samples", "robot_samples_raw")


def wound(ds: InteractionDataset, home: np.ndarray) -> InteractionDataset:
    """``ds`` with every trial's robot stream ``(T, 7)`` shifted into the winding nearest ``home``
    (:func:`robot.model.winding_offset` of its first frame); the other streams as they are."""
    home = np.asarray(home, float)
    turns = full_turn_joints()

    def one(rec):
        r = rec.streams["robot"]
        off = winding_offset(r[0], home, turns)
        if not np.any(off):
            return rec
        return rec.with_streams({**rec.streams, "robot": (r + off).astype(r.dtype)})

    return InteractionDataset([one(r) for r in ds], name=ds.name)


class WindingPredictor:
    """A predictor (``reset / observe / observe_many / advance / predict / next_window``) of a run
    fitted with ``robot_turns = "home"``, seen in the robot's own winding (see the module doc).
    ``home (Dr,)`` rad: the run's home pose. Everything else is the wrapped predictor's."""

    def __init__(self, inner, home):
        self.inner = inner
        self.home = np.asarray(home, float)
        self.turns = full_turn_joints()
        self.offset: np.ndarray | None = None        # (Dr,) rad, whole turns; fixed by the first frame

    def __getattr__(self, name):
        if name == "inner":      # not yet set (copy, pickle): no recursion
            raise AttributeError(name)
        return getattr(self.inner, name)

    def reset(self, **kw) -> None:
        self.offset = None
        self.inner.reset(**kw)

    def _shift(self, first) -> np.ndarray:
        if self.offset is None:
            self.offset = winding_offset(np.asarray(first, float), self.home, self.turns)
        return self.offset

    def observe(self, human, robot, **kw):
        robot = np.asarray(robot, np.float64)
        return self.inner.observe(human, robot + self._shift(robot), **kw)

    def observe_many(self, human, robot, **kw) -> None:
        robot = np.asarray(robot, np.float64)
        if len(robot):
            robot = robot + self._shift(robot[0])
        self.inner.observe_many(human, robot, **kw)

    def advance(self, n: int) -> None:
        self.inner.advance(n)

    def _back(self, x):
        return x if self.offset is None else np.asarray(x) - self.offset

    def predict(self, horizon: int, **kw) -> dict:
        out = dict(self.inner.predict(horizon, **kw))
        for k in ROBOT_KEYS:
            if k in out and out[k] is not None:
                out[k] = self._back(out[k])
        return out

    def next_window(self, **kw) -> np.ndarray:
        return self._back(self.inner.next_window(**kw))


def winding_of(predictor, run):
    """``predictor`` as the robot sees it: wrapped in :class:`WindingPredictor` where ``run`` (a
    :class:`~inference.trained.TrainedRun`) was fitted with ``data.robot_turns = "home"``."""
    if run.variant.data.robot_turns == "home":
        return WindingPredictor(predictor, run.home_pose)
    return predictor
