"""The infos of :class:`carpool.VectorEnv`'s reset, step and recv, in Gymnasium's
masked layout: each key ``k`` holds an array with one row per env of the call (N, or B
for a group of ``recv``) and a bool mask ``"_k"``; nested dicts recurse. In same_step
mode the envs that ended report their last observation in ``final_obs`` and their last
step's info in ``final_info``, as ``gymnasium.vector.SyncVectorEnv`` does."""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any, NamedTuple

import numpy as np

__all__ = ["StepInfos", "StepOutputs", "masked"]


class StepOutputs(NamedTuple):
    """One step's outputs (N rows, or B for a group); the info sources (terms, status,
    final_obs) are None when not requested / not in same_step mode."""

    obs: np.ndarray
    reward: np.ndarray
    terminated: np.ndarray
    truncated: np.ndarray
    terms: np.ndarray | None
    status: np.ndarray | None
    final_obs: np.ndarray | None


def masked(values: Mapping[str, np.ndarray], mask: np.ndarray) -> dict[str, Any]:
    """A nested info dict: each value with its own copy of ``mask``."""
    d: dict[str, Any] = {}
    for k, v in values.items():
        d[k] = v
        d["_" + k] = mask.copy()
    return d


def _add(infos: dict[str, Any], vals: Mapping[str, Any], mask: np.ndarray) -> None:
    for k, v in vals.items():
        infos[k] = masked(v, mask) if isinstance(v, dict) else v
        infos["_" + k] = mask.copy()


class StepInfos:
    """Builds the infos of one env's calls.

    Args:
        term_names: The reward terms' names (columns of a step's ``terms``).
        params: Every env's parameters (a dict of (N,) arrays), when the infos report
            them (``info_keys`` has ``params``; whole-batch calls only); None otherwise.
    """

    def __init__(self, term_names: tuple[str, ...], params: Callable[[], dict[str, np.ndarray]] | None) -> None:
        self._term_names = term_names
        self._params = params
        self._params_prev: dict[str, np.ndarray] | None = None

    def _step_values(self, rows: np.ndarray, out: StepOutputs) -> dict[str, Any]:
        """The step-only info values (reward terms, status), zero outside ``rows``."""
        vals: dict[str, Any] = {}
        if out.terms is not None:
            t = out.terms
            terms = {}
            for j, name in enumerate(self._term_names):
                col = t[:, j].copy()
                col[~rows] = 0
                terms[name] = col
            vals["reward_terms"] = terms
        if out.status is not None:
            st = out.status.copy()
            st[~rows] = 0
            vals["status"] = st
        return vals

    def reset(self, n: int, mask: np.ndarray | None) -> dict[str, Any]:
        """The infos of a reset of the envs of ``mask`` (all when None) of ``n``."""
        infos: dict[str, Any] = {}
        if self._params is not None:
            params = self._params()
            rmask = np.ones(n, np.bool_) if mask is None else mask.copy()
            if mask is not None:
                for v in params.values():
                    v[~mask] = 0
            infos["params"] = masked(params, rmask)
            infos["_params"] = rmask
            self._params_prev = self._params()
        return infos

    def step(self, stepped: np.ndarray, out: StepOutputs) -> dict[str, Any]:
        """The infos of a step in which the envs of ``stepped`` stepped (the others were
        reset by it, NEXT_STEP)."""
        infos: dict[str, Any] = {}
        _add(infos, self._step_values(stepped, out), stepped)
        if self._params is not None:
            # Params are in every step and reset info: all envs report them.
            params = self._params()
            _add(infos, {"params": params}, np.ones(stepped.shape[0], np.bool_))
            self._params_prev = params
        return infos

    def same_step(self, done: np.ndarray, out: StepOutputs) -> dict[str, Any]:
        """The infos of a same_step-mode step in which the envs of ``done`` ended (and
        were reset: ``out.final_obs`` holds their last observations)."""
        n = done.shape[0]
        infos: dict[str, Any] = {}
        idx = np.flatnonzero(done)
        final_obs = np.empty(n, dtype=object)
        fin = out.final_obs
        assert fin is not None
        for i in idx:
            final_obs[i] = fin[i].copy()
        # Layout of SyncVectorEnv: final_obs, final_info (the last step's info of the
        # envs that ended), then the step info of the others / reset info of the ended.
        infos["final_obs"] = final_obs
        infos["_final_obs"] = done.copy()
        final_info: dict[str, Any] = {}
        _add(final_info, self._step_values(done, out), done)
        alive = ~done
        top: dict[str, Any] = {}
        _add(top, self._step_values(alive, out), alive)
        if self._params is not None:
            params = self._params()  # ended envs: the new episode's
            prev = self._params_prev if self._params_prev is not None else params
            old = {}
            for k, v in prev.items():
                o = np.zeros_like(v)
                o[done] = v[done]
                old[k] = o
            _add(final_info, {"params": old}, done)
            _add(top, {"params": params}, np.ones(n, np.bool_))
            self._params_prev = params
        infos["final_info"] = final_info
        infos["_final_info"] = done.copy()
        infos.update(top)
        return infos
