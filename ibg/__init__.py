"""``ibg`` ("imitating by generating"): the command line and the Python API of the suite.

    from ibg import fit, load
    model = fit("configs/smoke.toml", hhi="synthetic", hri="synthetic", out="runs/smoke")
    model = load("runs/smoke")
    model.predict(human, robot, anchor=100, horizon=40, samples=50)   # (50, 40, 7) rad
"""
from __future__ import annotations


def fit(config, *, hhi=None, hri=None, out, stages=(1, 2, 3, 4), resume: bool = False, progress: bool = True):
    """Fit the four stages of a variant and return the trained run.

    ``config``: a variant TOML path or a :class:`inference.Variant`; ``hhi``, ``hri``: a
    path any importer reads, ``"synthetic"`` or an :class:`recordings.InteractionDataset`
    (default: the variant's sources); ``out``: the run directory (written, self-contained).
    """
    from pathlib import Path

    from inference.run import train_run
    from inference.trained import load_run
    from inference.variant import Variant, load_variant

    v = config if isinstance(config, Variant) else load_variant(Path(config))
    train_run(v, out, hhi=hhi, hri=hri, stages=stages, resume=resume, progress=progress)
    return load_run(out)


def load(path):
    """A trained run directory as an :class:`inference.trained.TrainedRun`."""
    from inference.trained import load_run

    return load_run(path)


__all__ = ["fit", "load"]
