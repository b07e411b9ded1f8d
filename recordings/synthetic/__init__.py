"""Seeded synthetic gesture recordings (the embedded default data)."""
from .human_human import PAPER_HHI_STATS, SynthConfig, synth_human_human, synth_trial

__all__ = ["PAPER_HHI_STATS", "SynthConfig", "synth_human_human", "synth_trial"]
