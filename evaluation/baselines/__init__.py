"""Baselines evaluated beside the paper's method, on the same anchors (see :mod:`.base`).

* ``gaussian``  -- the paper's DTW-aligned full-covariance Gaussian per gesture and joint;
* ``promp``     -- an interaction ProMP per gesture, with phase estimation;
* ``hold``, ``const_vel`` -- sanity floors.

``raw_hr`` and ``raw_r`` are stage-4 variants of the paper's model; they run through
:class:`evaluation.generation.Generator` like the method itself.
"""
from .base import Baseline
from .floors import ConstantVelocity, HoldLastPose
from .gaussian import DTWGaussian, dtw_align
from .promp import InteractionProMP

BASELINES = {"gaussian": DTWGaussian, "promp": InteractionProMP, "hold": HoldLastPose,
             "const_vel": ConstantVelocity}

__all__ = ["BASELINES", "Baseline", "ConstantVelocity", "DTWGaussian", "HoldLastPose", "InteractionProMP",
           "dtw_align"]
