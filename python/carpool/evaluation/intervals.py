"""Interval estimates of a benchmark figure over training seeds × evaluation episodes.

After Agarwal et al. (2021), "Deep Reinforcement Learning at the Edge of the Statistical
Precipice" (NeurIPS): a point estimate from a few training runs misleads; report the
estimate with a bootstrap confidence interval that resamples the runs. Their stratified
bootstrap (the ``rliable`` package) resamples runs within each task; here the task ×
split is fixed and a row pools two sources of chance, so the bootstrap resamples both:

* the **training seeds** (runs; a learned agent's S ≥ 3 trainings, a deterministic
  controller's S = 1, which contributes nothing), and
* the **evaluation episodes**: a split's E episodes are a sample of its distribution.
  Every seed is scored on the *same* E episodes (the benchmark's fixed protocol), so the
  design is crossed, not nested: one replicate draws S seed indices and, independently,
  E episode indices, both with replacement, and averages the S × E cells they pick.
  Drawing the episodes once per replicate, shared by the seeds, keeps an episode that
  is hard for every seed hard in every replicate (a nested bootstrap, episodes drawn per
  seed, would treat them as independent and give too narrow an interval).

The interval is the percentile interval of :data:`DEFAULT_REPLICATES` replicates of
the mean (the method ``rliable`` uses by default), from a fixed RNG seed, so a table
regenerates to the same digits. ``rliable`` is not used: it is not installed here and
its bootstrap resamples runs only (its scores are per-run aggregates), not the crossed
seed × episode layout.

::

    from carpool.evaluation.intervals import mean_interval
    ci = mean_interval(departed)          # (seeds, episodes) or (episodes,) array
    print(f"{ci.mean:.1%} [{ci.low:.1%}, {ci.high:.1%}]")
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any, Final

import numpy as np
import numpy.typing as npt

from carpool.errors import InputError

__all__ = ["DEFAULT_CONFIDENCE", "DEFAULT_REPLICATES", "Interval", "mean_interval"]

DEFAULT_CONFIDENCE: Final = 0.95
"""Coverage of the intervals the benchmark reports."""

DEFAULT_REPLICATES: Final = 2000
"""Bootstrap replicates per interval (the percentile bounds move by well under one
printed digit between RNG seeds at this count for 256 episodes)."""


@dataclass(frozen=True)
class Interval:
    """A mean over seeds × episodes with its bootstrap confidence interval."""

    mean: float
    """The point estimate: the mean over every (seed, episode) cell."""
    low: float
    """Lower bound of the interval."""
    high: float
    """Upper bound of the interval."""
    seeds: int
    """S, the training seeds (runs) pooled; 1 for a deterministic controller."""
    episodes: int
    """E, the evaluation episodes per seed."""
    confidence: float = DEFAULT_CONFIDENCE
    """The interval's nominal coverage."""

    def to_dict(self) -> dict[str, Any]:
        """The fields as a dict (for results.json)."""
        return asdict(self)


def mean_interval(
    scores: npt.ArrayLike,
    *,
    confidence: float = DEFAULT_CONFIDENCE,
    replicates: int = DEFAULT_REPLICATES,
    seed: int = 0,
) -> Interval:
    """The mean of ``scores`` and its crossed seed × episode bootstrap interval (see the
    module docs).

    Args:
        scores: float (S, E): seed s's score on episode e (0/1 for departures, the
            return for returns); a 1-D (E,) array is one seed. Finite values.
        confidence: Coverage in (0, 1) (default 0.95).
        replicates: Bootstrap replicates, >= 100.
        seed: Seed of the resampling RNG (fixed: the same data give the same bounds).

    Raises:
        carpool.InputError: an empty, non-finite or more than 2-D ``scores``, or a bad
            ``confidence`` / ``replicates``.
    """
    x = np.asarray(scores, np.float64)
    if x.ndim == 1:
        x = x[None, :]
    if x.ndim != 2 or x.size == 0:
        raise InputError(f"scores must be a non-empty (seeds, episodes) or (episodes,) array, got shape {x.shape}")
    if not np.isfinite(x).all():
        raise InputError("scores must be finite (a NaN or inf cell has no place in a mean)")
    if not 0.0 < confidence < 1.0:
        raise InputError(f"confidence must be in (0, 1), got {confidence!r}")
    if isinstance(replicates, bool) or not isinstance(replicates, (int, np.integer)) or replicates < 100:
        raise InputError(f"replicates must be an int >= 100, got {replicates!r}")
    s, e = x.shape
    rng = np.random.default_rng(seed)
    # A replicate's mean of the S × E picked cells is (seed counts) @ x @ (episode counts) / (S E):
    # counts of a multinomial draw are what drawing indices with replacement gives.
    seed_counts = rng.multinomial(s, np.full(s, 1.0 / s), size=replicates).astype(np.float64)  # (B, S)
    episode_counts = rng.multinomial(e, np.full(e, 1.0 / e), size=replicates).astype(np.float64)  # (B, E)
    means = ((seed_counts @ x) * episode_counts).sum(axis=1) / (s * e)
    alpha = (1.0 - confidence) / 2.0
    low, high = np.quantile(means, [alpha, 1.0 - alpha])
    return Interval(float(x.mean()), float(low), float(high), s, e, float(confidence))
