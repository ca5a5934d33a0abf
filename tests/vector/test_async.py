"""Asynchronous stepping (EnvPool's async_reset / send / recv) of carpool.VectorEnv.

The reference is synchronous ``step()`` on an env of the same seed: every env's
trajectory (observations, rewards, flags, infos) must be the same bits, whatever the
order in which groups are sent, in every autoreset mode; bad input raises a
CarpoolError and changes nothing.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import pytest
from gymnasium.vector import AutoresetMode

import carpool

from support.trajectories import (
    B,
    N,
    SHORT,
    STEPS,
    TASK,
    assert_same,
    async_trajectories,
    per_env_actions,
    sync_trajectories,
)


@pytest.mark.parametrize("mode", [AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP, AutoresetMode.DISABLED])
def test_async_trajectories_are_the_sync_bits(mode: AutoresetMode) -> None:
    acts = per_env_actions(STEPS, N)
    ref = sync_trajectories(mode, acts)
    assert ref["term"].any() or ref["trunc"].any(), "the test must cross episode ends"
    for order_seed in (0, 1):
        assert_same(async_trajectories(mode, acts, order_seed), ref)


def test_async_reward_terms_and_one_group_of_all_envs() -> None:
    acts = per_env_actions(12, N, seed=11)
    ref = sync_trajectories(AutoresetMode.NEXT_STEP, acts, info_keys=("reward_terms",))
    assert "terms" in ref
    got = async_trajectories(AutoresetMode.NEXT_STEP, acts, 5, info_keys=("reward_terms",))
    # Envs reset in a step (NEXT_STEP) report zero terms, masked out; compare the masked values.
    assert_same(got, ref)
    # batch_size = num_envs (the default): the async API works with one group.
    whole = async_trajectories(AutoresetMode.NEXT_STEP, acts, 6, batch_size=N, info_keys=("reward_terms",))
    assert_same(whole, ref)


@pytest.mark.parametrize("mode", [AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP])
def test_a_last_group_holding_the_rest_gives_the_sync_bits(mode: AutoresetMode) -> None:
    # B = 24 does not divide N = 64: groups [0, 24), [24, 48), [48, 64) (the engine's rule
    # for a range: whole blocks of 8, or ending at N).
    acts = per_env_actions(STEPS, N, seed=13)
    ref = sync_trajectories(mode, acts)
    env = carpool.VectorEnv(N, TASK, seed=3, autoreset_mode=mode, batch_size=24, **SHORT)
    env.async_reset()
    sizes = [len(env.recv()[4]["env_id"]) for _ in range(3)]
    assert sizes == [24, 24, 16]
    env.close()
    assert_same(async_trajectories(mode, acts, 3, batch_size=24), ref)


def test_num_envs_not_a_multiple_of_8_with_one_group() -> None:
    env = carpool.VectorEnv(13, seed=1)
    ref = carpool.VectorEnv(13, seed=1)
    env.async_reset()
    r_obs, _ = ref.reset()
    o, *_, info = env.recv()
    np.testing.assert_array_equal(o, r_obs)
    a = np.full((13, 1), 0.3, np.float32)
    env.send(a, info["env_id"])
    o, r, te, tr, info = env.recv()
    ro, rr, rte, rtr, _ = ref.step(a)
    np.testing.assert_array_equal(o, ro)
    np.testing.assert_array_equal(r, rr)
    np.testing.assert_array_equal(te, rte)
    np.testing.assert_array_equal(tr, rtr)
    env.close()
    ref.close()


def make_async(**kw: Any) -> carpool.VectorEnv:
    env = carpool.VectorEnv(N, TASK, seed=3, batch_size=B, **kw)
    env.async_reset()
    return env


def test_bad_batch_sizes() -> None:
    for bad in (0, -8, 65, 12, 20):  # out of range, not a multiple of 8
        with pytest.raises(carpool.InputError, match=f"batch_size={bad}|batch_size must be in"):
            carpool.VectorEnv(N, batch_size=bad)
    for bad_type in (16.0, "16", True):
        with pytest.raises(carpool.InputTypeError, match="batch_size must be an int"):
            carpool.VectorEnv(N, batch_size=bad_type)
    with pytest.raises(carpool.ConfigError, match="get_params"):
        carpool.VectorEnv(N, batch_size=B, info_keys=("params",))
    assert carpool.VectorEnv(N, batch_size=N).batch_size == N


def test_bad_sends_change_nothing() -> None:
    env = make_async()
    ref = make_async()
    *_, info = env.recv()
    ids = info["env_id"]
    ref.recv()
    a = np.zeros((B, 1), np.float32)
    cases: list[tuple[Any, Any, type[Exception], str]] = [
        (a, ids + N, carpool.InputError, "out of range"),
        (a, np.r_[ids[:-1], ids[0]], carpool.InputError, "repeated"),
        (a, np.r_[ids[:-1], ids[-1] + 1], carpool.InputError, "one group"),
        (a, ids[:-1], carpool.InputError, r"shape \(16,\)"),
        (a, ids.astype(np.float64), carpool.InputTypeError, "integers"),
        (a[:-1], ids, carpool.InputError, "actions must have shape"),
        (a.astype(np.int32), ids, carpool.InputTypeError, "float"),
        (np.where(np.arange(B)[:, None] == 5, np.nan, a).astype(np.float32), ids, carpool.InputError, "env 5"),
    ]
    for acts, env_ids, exc, msg in cases:
        with pytest.raises(exc, match=msg):
            env.send(acts, env_ids)
    # Group 1 has results waiting; sending to it is refused.
    with pytest.raises(carpool.StateError, match="results waiting"):
        env.send(a, np.arange(B, 2 * B))
    env.send(a, ids)
    with pytest.raises(carpool.StateError, match="in flight"):
        env.send(a, ids)
    with pytest.raises(carpool.StateError, match="recv"):
        env.step(np.zeros((N, 1), np.float32))
    with pytest.raises(carpool.StateError, match="recv"):
        env.reset()
    ref.send(a, ids)
    # Nothing was lost: the groups that follow are the reference's.
    for _ in range(4):
        o, r, *_ = env.recv()
        ro, rr, *_ = ref.recv()
        np.testing.assert_array_equal(o, ro)
        np.testing.assert_array_equal(r, rr)
    with pytest.raises(carpool.StateError, match="no step in flight"):
        env.recv()
    env.close()
    ref.close()


def test_reads_wait_for_steps_in_flight_and_close_does_not_hang() -> None:
    env = make_async()
    for _ in range(N // B):
        _, _, _, _, info = env.recv()
        env.send(np.full((B, 1), 0.5, np.float32), info["env_id"])
    # Reads of the engine's state wait for the steps in flight (never "engine busy").
    params = env.get_params()
    assert params["mass_kg"].shape == (N,)
    diag = env.get_diagnostics()
    assert np.isfinite(diag["sideslip_rad"]).all()
    env.close()
    with pytest.raises(carpool.ClosedError):
        env.recv()


def test_async_reset_starts_over_and_an_engine_without_range_steps_is_refused() -> None:
    env = make_async()
    env.recv()
    env.send(np.zeros((B, 1), np.float32), np.arange(B))
    env.async_reset(seed=3)  # drops what is outstanding, readies every group
    again, *_ = env.recv()
    fresh = make_async()
    np.testing.assert_array_equal(again, fresh.recv()[0])
    env.close()
    fresh.close()

    class WholeBatchOnly:
        """An engine without range steps."""

        def __init__(self) -> None:
            self._e = carpool._core.BatchEngine(N)

        def __getattr__(self, name: str) -> Any:
            if name == "submit_step":
                raise AttributeError(name)
            return getattr(self._e, name)

    with pytest.raises(carpool.ConfigError, match="WholeBatchOnly steps all its envs per call"):
        carpool.VectorEnv(N, batch_size=B, _core=WholeBatchOnly())


def test_a_masked_reset_after_async_steps_keeps_the_other_envs_last_observations() -> None:
    env = make_async()
    ref = carpool.VectorEnv(N, TASK, seed=3)
    ref.reset()
    a = per_env_actions(2, N, seed=2)
    for t in range(2):
        for _ in range(N // B):
            *_, info = env.recv()
            ids = info["env_id"]
            env.send(a[t, ids], ids)
        ref.step(a[t])
    for _ in range(N // B):
        env.recv()
    mask = np.zeros(N, np.bool_)
    mask[::5] = True
    obs, _ = env.reset(options={"reset_mask": mask})
    ref_obs, _ = ref.reset(options={"reset_mask": mask})
    np.testing.assert_array_equal(obs, ref_obs)
    # And synchronous steps go on from there with the same bits.
    np.testing.assert_array_equal(env.step(a[0])[0], ref.step(a[0])[0])
    env.close()
    ref.close()
