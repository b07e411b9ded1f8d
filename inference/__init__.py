"""Staged stochastic variational inference (the paper's Algorithm 1)."""
from .staged import STAGES, Models, build_models, load_models, train_stages
from .svi import FitResult, TrainingDiverged, fit_stage
from .variant import Variant, VariantError, dump_variant, load_variant, variant_from_dict

__all__ = ["STAGES", "FitResult", "Models", "TrainingDiverged", "Variant", "VariantError", "build_models",
           "dump_variant", "fit_stage", "load_models", "load_variant", "train_stages", "variant_from_dict"]
