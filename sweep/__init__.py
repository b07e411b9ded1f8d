"""Studies: variant sweeps and repeated seeds on Ray (``ibg sweep``).

The last package downstream: a task trains a variant (:mod:`inference`), evaluates it open
loop (:mod:`evaluation`) and, with ``[evaluation] closed_loop = true``, in closed loop
(:mod:`simulation`); the aggregate compares variants and baselines over seeds with paired
tests over the test trials (:mod:`evaluation.stats`).
"""
from .aggregate import aggregate
from .runner import run_sweep, run_task
from .spec import SweepSpec, load_sweep

__all__ = ["SweepSpec", "aggregate", "load_sweep", "run_sweep", "run_task"]
