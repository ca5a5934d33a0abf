"""``carpool.puffer``: carpool's engine as a native PufferLib 3 env.

Modules: :mod:`~carpool.puffer.env` (the env and its vectorization),
:mod:`~carpool.puffer.compat` (importing PufferLib without its side effects, its
multiprocessing fixed), :mod:`~carpool.puffer.train` (its trainer's config and policy).

:class:`CarpoolPufferEnv` is a ``pufferlib.PufferEnv`` in which each carpool env is
one agent. The engine (``carpool.BatchEngine``) writes observations, rewards,
terminals and truncations straight into the env's PufferLib buffers, with no copy:
into arrays it allocates itself, into the ``buf`` that ``pufferlib.vector.Serial``
slices out of its own, and into the shared memory that
``pufferlib.vector.Multiprocessing`` hands each worker process. The actions are read
where PufferLib put them.

::

    import carpool.puffer

    vecenv = carpool.puffer.make_vecenv(64, num_workers=2, config="carpool/LaneKeeping-v0")
    obs, infos = vecenv.reset(seed=0)
    obs, rewards, terminals, truncations, infos = vecenv.step(actions)   # actions float32 (64, 1)

Needs PufferLib 3.0 (``pufferlib==3.0.0``), whose PyPI sdist does not install with a
plain ``pip install`` next to carpool: ``scripts/install_pufferlib.sh`` (see
``docs/puffer.md``) builds it. Without it, importing this module raises
:class:`PufferLibMissingError`.

Same bits as :class:`carpool.VectorEnv`: a ``CarpoolPufferEnv`` of N envs reset with
seed s and stepped with some actions returns the bits a ``carpool.VectorEnv`` of N
envs in the same autoreset mode returns for ``reset(seed=s)`` and those actions.
Across a vectorized run, :func:`make_vecenv` / :func:`env_creators` give worker w the
global env indices ``[w*n, (w+1)*n)`` (``n = num_envs // num_workers``), as the Ray
fleet does, so the whole run is, bit for bit, one ``carpool.VectorEnv`` of all
``num_envs`` envs reset with the seed given to the vector env's ``reset``.

Autoreset: ``"same_step"`` by default, PufferLib's own convention (its Ocean envs reset
an env in the step that ends it): the observation of a done step is already the first
of the next episode, and the step's reward and flags are the ended episode's last.
``"next_step"`` is Gymnasium's default (the step after a done one resets the env,
ignores its action and returns reward 0); PufferLib's trainer would learn from that
extra transition as if it were real. ``"disabled"`` is refused: a native PufferEnv
resets its envs itself.

Infos: a list with one dict per env whose episode ended in the step, in ascending
env order, ``{"episode_return": float, "episode_length": int}``: the sum of the
episode's rewards (as the env returned them, before any clipping by a trainer) and
its number of steps. PufferLib's trainer averages every key over the dicts it
receives (its log's ``environment/episode_return``...). ``reset`` returns ``[]``.

Privileged information (for an asymmetric critic or a teacher; never the policy's
input): :meth:`CarpoolPufferEnv.get_param_array` reads every env's drawn parameters
(float32 (n, P), columns :attr:`CarpoolPufferEnv.param_names`) on demand; with
``privileged=True`` the env keeps them in :attr:`CarpoolPufferEnv.params` at every step,
and in same_step mode the ended episodes' in :attr:`CarpoolPufferEnv.final_params`.

PufferLib's trainer does not bootstrap truncated episodes (it reads only
``terminals``); carpool truncates at ``max_episode_steps`` and at the road's end.
For that trainer (``pufferlib.pufferl.PuffeRL``): :func:`import_pufferl` imports it
without the side effects of its import, :func:`train_config` makes its config (on the
CPU), :func:`mlp_policy` a policy of SB3's ``MlpPolicy`` shape
(``python/examples/train_puffer.py``).
"""

from carpool.puffer.env import (
    BUFFER_KEYS,
    CarpoolPufferEnv,
    Multiprocessing,
    PufferLibMissingError,
    env_creators,
    import_pufferl,
    make_vecenv,
    mlp_policy,
    train_config,
)

__all__ = [
    "BUFFER_KEYS",
    "CarpoolPufferEnv",
    "Multiprocessing",
    "PufferLibMissingError",
    "env_creators",
    "import_pufferl",
    "make_vecenv",
    "mlp_policy",
    "train_config",
]
