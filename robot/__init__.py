"""The simulated ABB YuMi: one MJCF model, Pinocchio kinematics, the safety filter.

Everything that sends joint commands to a robot, simulated or real, goes through
:class:`~robot.safety.SafetyFilter`.
"""
from .kinematics import IKError, IKResult, Yumi
from .model import MODEL_PATH, RIGHT_ARM_JOINTS, YumiFacts, facts
from .placement import HumanPlacement, fit_placement
from .safety import SafetyFilter, SafetyLimits, SafetyReport

__all__ = ["HumanPlacement", "fit_placement", "IKError", "IKResult", "MODEL_PATH", "RIGHT_ARM_JOINTS", "SafetyFilter", "SafetyLimits",
           "SafetyReport", "Yumi", "YumiFacts", "facts"]
