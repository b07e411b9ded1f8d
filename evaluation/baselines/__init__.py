"""Baselines and floors, on the one method interface (:mod:`.base`).

* ``gaussian``      -- the paper's DTW-aligned full-covariance Gaussian per gesture and joint
  (told the gesture in the open-loop tables, as in the paper; inferring it in closed loop);
* ``promp``         -- an interaction ProMP per gesture, with phase and gesture estimation;
* ``hold``, ``const_vel``, ``hold_first`` -- sanity floors;
* ``gesture_mean``  -- the per-gesture mean trajectory, told the gesture;
* ``gesture_recognised`` -- the same, the gesture recognised online from the person (not told);
* ``nearest_demo``  -- the nearest training demonstrations' robot, replayed from the person's
  phase (open-end DTW; not told).

``raw_hr`` and ``raw_r`` are stage-4 variants of the paper's model; they run through the
same generative chain as the method itself (:class:`evaluation.methods.ModelMethod`).
"""
from .base import Method, OnlineBaseline
from .floors import (ConstantVelocity, GestureMean, HoldFirstPose, HoldLastPose, NearestDemonstration,
                     RecognisedGestureMean)
from .gaussian import DTWGaussian, dtw_align
from .promp import InteractionProMP

BASELINES = {"gaussian": DTWGaussian, "promp": InteractionProMP, "hold": HoldLastPose,
             "const_vel": ConstantVelocity, "hold_first": HoldFirstPose, "gesture_mean": GestureMean}

__all__ = ["BASELINES", "ConstantVelocity", "DTWGaussian", "GestureMean", "HoldFirstPose", "HoldLastPose",
           "InteractionProMP", "Method", "NearestDemonstration", "OnlineBaseline", "RecognisedGestureMean", "dtw_align"]
