"""Interaction recordings: the data layer every stage consumes.

``Recording`` (one trial), ``InteractionDataset`` (a list of trials with splitting,
resampling, normalisation, windowing), importers for the supported formats
(:func:`load`), and the synthetic gesture generator (:mod:`recordings.synthetic`).
"""
from .dataset import InteractionDataset, Split
from .errors import DataError, DataWarning
from .importers import FORMATS, detect_format, load, save_hhi, save_hri
from .normalise import Normaliser
from .recording import ACTIONS, AGENT_NAMES, HUMAN_CHANNELS, ROBOT_CHANNELS, Recording
from .windows import Windows, make_windows, pad_sequences

__all__ = ["ACTIONS", "AGENT_NAMES", "HUMAN_CHANNELS", "ROBOT_CHANNELS", "DataError", "DataWarning",
           "FORMATS", "InteractionDataset", "Normaliser", "Recording", "Split", "Windows",
           "detect_format", "load", "make_windows", "pad_sequences", "save_hhi", "save_hri"]
