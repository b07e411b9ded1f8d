"""Pyro models and guides of the four stages (model and guide side by side, one module each)."""
from .divergences import diag_normal, jsd_mc, kl_diag
from .dynamics import KL_DIRECTIONS, TaskDynamics
from .embedding import LIKELIHOODS, MotionEmbedding
from .embodiment import STAGE4_INPUTS, EmbodimentMapping

__all__ = ["KL_DIRECTIONS", "LIKELIHOODS", "STAGE4_INPUTS", "EmbodimentMapping", "MotionEmbedding",
           "TaskDynamics", "diag_normal", "jsd_mc", "kl_diag"]
