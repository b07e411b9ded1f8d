"""Evaluation: what a trained run predicts, how well, how calibrated, and in the simulator.

* :mod:`.generation` -- filtering, open-loop rollout, posterior-predictive sampling;
* :mod:`.protocol`, :mod:`.metrics`, :mod:`.baselines`, :mod:`.entrainment` -- the two
  evaluation protocols, metrics as pure functions, the baselines;
* :mod:`.evaluate`, :mod:`.report`, :mod:`.reproduce` -- ``ibg evaluate`` / ``ibg reproduce``;
* :mod:`.ppc` -- posterior predictive checks with ArviZ (``ibg ppc``);
* :mod:`.online` -- the lean 40 Hz predictor; :mod:`.simulation` -- MuJoCo scene,
  playback and the closed loop (``ibg play``, ``ibg interact``);
* :mod:`.sweep` -- variants x seeds on Ray (``ibg sweep``).
"""
