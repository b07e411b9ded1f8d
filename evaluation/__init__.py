"""Evaluation: what a trained run predicts open loop, how well and how calibrated.

* :mod:`.baselines` -- the one method interface (``reset``/``observe``/``advance``/
  ``predict``) and the baselines and floors that implement it (trained runs implement it
  through :class:`inference.predictor.ChainPredictor`);
* :mod:`.protocol`, :mod:`.metrics`, :mod:`.entrainment` -- the two open-loop protocols,
  metrics as pure functions, entrainment;
* :mod:`.evaluate`, :mod:`.report`, :mod:`.reproduce` -- ``ibg evaluate`` / ``ibg reproduce``;
* :mod:`.ppc` -- posterior predictive checks with ArviZ (``ibg ppc``);
* :mod:`.sweep` -- variants x seeds on Ray (``ibg sweep``).

The closed loop (the simulated YuMi answering a person) is the next package downstream,
:mod:`simulation`.
"""
