"""Seeded synthetic gesture recordings (the embedded default data)."""
from .human_human import PAPER_HHI_STATS, SynthConfig, synth_human_human, synth_trial
from .human_robot import PAPER_HRI_STATS, retarget_arm, synth_human_robot

__all__ = ["PAPER_HHI_STATS", "PAPER_HRI_STATS", "SynthConfig", "retarget_arm", "synth_human_human",
           "synth_human_robot", "synth_trial"]
