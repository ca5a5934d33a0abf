"""Picklable policies for :meth:`carpool.ray.RolloutFleet.sample`: each maps an (n, obs_dim)
float32 observation batch to an (n, action_dim) action batch inside the actor."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from carpool.errors import InputError

__all__ = ["ConstantPolicy", "LinearPolicy"]


class ConstantPolicy:
    """A policy for :meth:`RolloutFleet.sample`: the same action for every env."""

    def __init__(self, action: Sequence[float] | np.ndarray):
        self.action = np.asarray(action, dtype=np.float32).reshape(-1)

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        return np.broadcast_to(self.action, (obs.shape[0], self.action.size)).astype(np.float32)


class LinearPolicy:
    """A policy for :meth:`RolloutFleet.sample`: ``clip(obs @ weight + bias, low, high)``.

    ``weight``: (obs_dim, action_dim); ``bias``: (action_dim,) or None.
    """

    def __init__(
        self,
        weight: np.ndarray,
        bias: np.ndarray | None = None,
        low: float = -1.0,
        high: float = 1.0,
    ):
        self.weight = np.asarray(weight, dtype=np.float32)
        if self.weight.ndim != 2:
            raise InputError(f"weight must be (obs_dim, action_dim), got shape {self.weight.shape}")
        self.bias = (
            np.zeros(self.weight.shape[1], np.float32) if bias is None else np.asarray(bias, dtype=np.float32)
        )
        self.low, self.high = float(low), float(high)

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        a = obs @ self.weight
        a += self.bias
        np.clip(a, self.low, self.high, out=a)
        return a
