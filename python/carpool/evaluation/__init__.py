"""Scoring policies on carpool's tasks: one concept per module.

* :mod:`~carpool.evaluation.evaluate`: :func:`evaluate` (episodes of a policy, their
  returns, departures and metrics) and :func:`trajectory` (one recorded episode);
* :mod:`~carpool.evaluation.metrics`: the per-episode metrics (lateral RMS, SDLP, ISO
  11270 comfort, axle saturation);
* :mod:`~carpool.evaluation.benchmark`: the benchmark runner, every policy on every
  split of a task with the fixed protocol (``python -m carpool.benchmark``).
"""

from carpool.evaluation.evaluate import EvalResult, as_policy, evaluate, trajectory

__all__ = ["EvalResult", "as_policy", "evaluate", "trajectory"]
