"""carpool's Gymnasium vector env: N lane-keeping vehicles stepped by the Rust engine.

One concept per module, as Gymnasium's ``vector/``:

* :mod:`~carpool.vector.env`: :class:`VectorEnv` itself (reset, step, the EnvPool-style
  ``async_reset``/``send``/``recv``, parameters, diagnostics, Jacobians, rendering);
* :mod:`~carpool.vector.args`: the checks of every env's arguments (shared with the
  single env, the shared-memory env, the PufferLib env and the Ray fleet) and the spaces;
* :mod:`~carpool.vector.infos`: the infos of a step in Gymnasium's masked layout;
* :mod:`~carpool.vector.async_steps`: asynchronous stepping in groups of envs;
* :mod:`~carpool.vector.jacobians`: the exact step Jacobians at each env's state;
* :mod:`~carpool.vector.render`: pictures of the envs and their recorded paths.

The engine a vector env steps is described by :mod:`carpool.engine`.
"""

from carpool.vector.args import INFO_KEYS, RENDER_MODES, make_spaces
from carpool.vector.env import AutoresetMode, VectorEnv

__all__ = ["INFO_KEYS", "RENDER_MODES", "AutoresetMode", "VectorEnv", "make_spaces"]
