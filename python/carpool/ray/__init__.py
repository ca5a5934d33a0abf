"""carpool on Ray: a fleet of :class:`carpool.VectorEnv` actors, and RLlib helpers.

Needs the ``ray`` extra (``pip install carpool[ray]``, which brings ``ray[rllib]``).

* :class:`RolloutFleet`: ``num_actors`` Ray actors, each owning a ``carpool.VectorEnv``
  of ``envs_per_actor`` envs whose thread pool is sized to the CPUs Ray gives the
  actor; stepped with one action batch, or asked for k steps of a policy, with the
  results back as batched numpy arrays.
* :mod:`carpool.ray.rllib`: configuring RLlib's env runners for
  ``carpool/LaneKeeping-v0`` (imported on demand; it imports RLlib).
"""

from __future__ import annotations

from carpool.ray.fleet import (
    ActorFailedError,
    ActorTimeoutError,
    ConstantPolicy,
    FaultEvent,
    LinearPolicy,
    Rollout,
    RolloutFleet,
)

__all__ = [
    "ActorFailedError",
    "ActorTimeoutError",
    "ConstantPolicy",
    "FaultEvent",
    "LinearPolicy",
    "Rollout",
    "RolloutFleet",
]
