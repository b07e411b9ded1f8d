"""Evaluation: metrics, baselines, posterior predictive checks and simulation (to come with the evaluation, PPC and simulated-YuMi issues)."""
