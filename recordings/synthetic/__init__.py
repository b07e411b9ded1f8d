"""Seeded synthetic gesture recordings (the embedded default data)."""
from .human_human import PAPER_HHI_STATS, SynthConfig, synth_human_human, synth_trial
from .human_robot import PAPER_HRI_STATS, synth_human_robot
from .teaching import REST_POSES, teach, teach_dataset

__all__ = ["PAPER_HHI_STATS", "PAPER_HRI_STATS", "SynthConfig", "synth_human_human",
           "synth_human_robot", "synth_trial", "REST_POSES", "teach", "teach_dataset"]
