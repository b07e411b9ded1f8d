"""Variant sweeps and repeated seeds on Ray (``ibg sweep``)."""
from .aggregate import aggregate
from .runner import run_sweep, run_task
from .spec import SweepSpec, load_sweep

__all__ = ["SweepSpec", "aggregate", "load_sweep", "run_sweep", "run_task"]
