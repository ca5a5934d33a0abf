"""The trainer side of :mod:`carpool.puffer`: :func:`train_config`, the config of
PufferLib's trainer (``pufferlib.pufferl.PuffeRL``) on the CPU, and :func:`mlp_policy`, a
policy of stable-baselines3's ``MlpPolicy`` shape for it. Import them from
``carpool.puffer`` (and the trainer with ``carpool.puffer.import_pufferl()``).
"""

from __future__ import annotations

import ast
import configparser
import os
from typing import Any

import numpy as np

from carpool.errors import ConfigError
from carpool.puffer.compat import pufferlib_import
from carpool.vector.args import is_int

with pufferlib_import("pufferlib"):
    import pufferlib


def train_config(**overrides: Any) -> dict[str, Any]:
    """The config of PufferLib's trainer (``pufferlib.pufferl.PuffeRL(config, vecenv,
    policy)``): the ``[train]`` section of PufferLib's ``config/default.ini``, parsed as
    ``pufferl.load_config`` parses it (without reading the command line), with CPU
    defaults on top, then ``overrides``.

    The CPU defaults: ``device="cpu"``, ``optimizer="adam"`` (the default ``"muon"``
    needs the ``heavyball`` package) with ``learning_rate=3e-4``, ``compile=False``,
    ``use_rnn=False`` (``load_config`` sets it from the policy), ``env`` (the name the
    dashboard shows) ``"carpool"``.

    Args:
        **overrides: Trainer keys to set (``total_timesteps``, ``bptt_horizon``,
            ``minibatch_size``, ``update_epochs``, ``data_dir``, ``seed``...). An
            unknown key raises ``carpool.ConfigError``.

    Returns:
        A new dict.
    """
    path = os.path.join(os.path.dirname(pufferlib.__file__), "config", "default.ini")
    parser = configparser.ConfigParser()
    if not parser.read(path) or not parser.has_section("train"):
        raise ConfigError(f"PufferLib's trainer defaults are missing: no [train] section in {path}")
    config: dict[str, Any] = {}
    for key, text in parser["train"].items():
        try:
            config[key] = ast.literal_eval(text)
        except (ValueError, SyntaxError):
            config[key] = text.strip()
    config.update(device="cpu", optimizer="adam", learning_rate=3e-4, compile=False, use_rnn=False, env="carpool")
    unknown = sorted(set(overrides) - set(config))
    if unknown:
        raise ConfigError(f"unknown PufferLib trainer keys {unknown}; known: {sorted(config)}")
    config.update(overrides)
    return config


def mlp_policy(env: Any, hidden: tuple[int, ...] = (64, 64), log_std_init: float = -1.0) -> Any:
    """A policy for PufferLib's trainer of the size and shape of stable-baselines3's
    ``MlpPolicy`` with ``net_arch=list(hidden)`` (what ``python/examples/train_ppo.py``
    trains): separate tanh MLPs for the policy and the value, a linear action mean, a
    state-independent log std (``log_std_init``), SB3's orthogonal initialisation. Needs
    torch (imported here).

    Args:
        env: The vector env or :class:`CarpoolPufferEnv` (its
            ``single_observation_space`` and ``single_action_space``, a Box).
        hidden: Hidden layer sizes, each >= 1.
        log_std_init: Initial log standard deviation of the actions.

    Returns:
        A ``torch.nn.Module`` with ``forward_eval(obs, state)`` and ``forward(obs,
        state)``, each returning ``(torch.distributions.Normal, values (B, 1))``, as
        ``PuffeRL`` calls them.
    """
    sizes = tuple(hidden)
    if not sizes or not all(is_int(h) and h >= 1 for h in sizes):
        raise ConfigError(f"hidden must be a non-empty tuple of ints >= 1, got {hidden!r}")
    import torch
    from torch import nn

    obs_dim = int(np.prod(env.single_observation_space.shape))
    act_dim = int(np.prod(env.single_action_space.shape))

    def mlp() -> Any:
        layers: list[Any] = []
        width = obs_dim
        for h in sizes:
            layers += [nn.Linear(width, int(h)), nn.Tanh()]
            width = int(h)
        return nn.Sequential(*layers)

    class MlpPolicy(nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.pi = mlp()
            self.vf = mlp()
            self.action_mean = nn.Linear(sizes[-1], act_dim)
            self.value_head = nn.Linear(sizes[-1], 1)
            self.log_std = nn.Parameter(torch.full((act_dim,), float(log_std_init)))
            gains = ((self.pi, 2**0.5), (self.vf, 2**0.5), (self.action_mean, 0.01), (self.value_head, 1.0))
            for module, gain in gains:
                for layer in module.modules():
                    if isinstance(layer, nn.Linear):
                        nn.init.orthogonal_(layer.weight, gain=gain)
                        nn.init.zeros_(layer.bias)

        def forward_eval(self, observations: Any, state: Any = None) -> tuple[Any, Any]:
            x = observations.reshape(observations.shape[0], -1).float()
            mean = self.action_mean(self.pi(x))
            dist = torch.distributions.Normal(mean, self.log_std.exp().expand_as(mean))
            return dist, self.value_head(self.vf(x))

        def forward(self, observations: Any, state: Any = None) -> tuple[Any, Any]:
            return self.forward_eval(observations, state)

    return MlpPolicy()
