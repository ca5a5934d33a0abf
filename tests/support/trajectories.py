"""Every env's trajectory under synchronous ``step()`` and under EnvPool's asynchronous
``async_reset``/``send``/``recv`` (groups sent back in shuffled orders), recorded for
comparison bit for bit: shared by the in-process and the shared-memory async tests."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
from gymnasium.vector import AutoresetMode

import carpool

# Short episodes so that autoresets happen within a test; the hard task draws noise and
# randomized vehicles, so that every env's trajectory is its own.
TASK = "carpool/LaneKeepingHard-v0"
SHORT = {"max_episode_steps": 9}
N, B, STEPS = 64, 16, 30


def assert_steps_equal(env: Any, ref: Any, steps: int, seed: int) -> None:
    """Steps ``env`` and the reference ``ref`` (both reset alike, one action column) with
    the same ``steps`` random action batches (from ``seed``) and asserts that their
    observations are equal, bit for bit: what a test checks after errors that must have
    changed nothing."""
    rng = np.random.default_rng(seed)
    for _ in range(steps):
        a = rng.uniform(-1, 1, (env.num_envs, 1)).astype(np.float32)
        np.testing.assert_array_equal(env.step(a)[0], ref.step(a)[0])


def per_env_actions(steps: int, n: int, seed: int = 7) -> np.ndarray:
    """Action k of env i: (steps, n, 1) float32."""
    rng = np.random.default_rng(seed)
    return rng.uniform(-1.0, 1.0, size=(steps, n, 1)).astype(np.float32)


def sync_trajectories(mode: AutoresetMode, acts: np.ndarray, **kw: Any) -> dict[str, np.ndarray]:
    """Every env's obs (steps+1), rewards, flags (steps) under step()."""
    env = carpool.VectorEnv(N, TASK, seed=3, autoreset_mode=mode, **SHORT, **kw)
    obs0, _ = env.reset()
    obs, rew, term, trunc, fin, terms = [obs0], [], [], [], [], []
    for a in acts:
        o, r, te, tr, info = env.step(a)
        obs.append(o)
        rew.append(r)
        term.append(te)
        trunc.append(tr)
        if "final_obs" in info:
            f = np.full((N, o.shape[1]), np.nan, np.float32)
            for i in np.flatnonzero(info["_final_obs"]):
                f[i] = info["final_obs"][i]
            fin.append(f)
        else:
            fin.append(np.full((N, o.shape[1]), np.nan, np.float32))
        if "reward_terms" in info:
            terms.append(np.stack([info["reward_terms"][k] for k in sorted(info["reward_terms"]) if k[0] != "_"], 1))
    env.close()
    out = {
        "obs": np.stack(obs),
        "rew": np.stack(rew),
        "term": np.stack(term),
        "trunc": np.stack(trunc),
        "final": np.stack(fin),
    }
    if terms:
        out["terms"] = np.stack(terms)
    return out


def async_trajectories(
    mode: AutoresetMode,
    acts: np.ndarray,
    order_seed: int,
    batch_size: int = B,
    make: Callable[[], carpool.VectorEnv] | None = None,
    **kw: Any,
) -> dict[str, np.ndarray]:
    """The same under async_reset/recv/send, groups sent back in a shuffled order and
    with their ids shuffled within each send. ``make``: the env (N envs of the task, seed
    3, ``batch_size``; e.g. over shared memory), closed here; default: in process."""
    if make is None:
        env = carpool.VectorEnv(N, TASK, seed=3, autoreset_mode=mode, batch_size=batch_size, **SHORT, **kw)
    else:
        env = make()
    rng = np.random.default_rng(order_seed)
    steps = acts.shape[0]
    d = env.single_observation_space.shape[0]
    obs = np.full((steps + 1, N, d), np.nan, np.float32)
    rew = np.full((steps, N), np.nan, np.float32)
    term = np.zeros((steps, N), np.bool_)
    trunc = np.zeros((steps, N), np.bool_)
    fin = np.full((steps, N, d), np.nan, np.float32)
    terms: np.ndarray | None = None
    k = np.zeros(N, np.int64)  # steps each env has taken
    env.async_reset()
    outstanding = -(-N // batch_size)  # groups readied or sent, not yet received
    held: list[np.ndarray] = []
    while True:
        o, r, te, tr, info = env.recv()
        outstanding -= 1
        ids = info["env_id"]
        assert ids.dtype == np.int32 and np.array_equal(ids, np.arange(ids[0], ids[0] + len(ids)))
        step_of = k[ids]
        assert (step_of == step_of[0]).all()
        t = int(step_of[0])
        obs[t, ids] = o
        if t > 0:
            rew[t - 1, ids], term[t - 1, ids], trunc[t - 1, ids] = r, te, tr
            if "final_obs" in info:
                for j in np.flatnonzero(info["_final_obs"]):
                    fin[t - 1, ids[j]] = info["final_obs"][j]
            if "reward_terms" in info:
                rt = info["reward_terms"]
                cols = np.stack([rt[c] for c in sorted(rt) if c[0] != "_"], 1)
                if terms is None:
                    terms = np.zeros((steps, N, cols.shape[1]), np.float32)
                terms[t - 1, ids] = cols
        if t < steps:
            held.append(ids)
        if not held and outstanding == 0:
            break
        # Send back a random one of the groups held (so the order of sends varies),
        # its ids shuffled; keep some held while others are in flight.
        while held and (rng.random() < 0.6 or outstanding == 0):
            g_ids = held.pop(int(rng.integers(len(held))))
            perm = rng.permutation(len(g_ids))
            ids_sent = g_ids[perm]
            env.send(acts[k[ids_sent[0]], ids_sent], ids_sent)
            k[g_ids] += 1
            outstanding += 1
    env.close()
    out = {"obs": obs, "rew": rew, "term": term, "trunc": trunc, "final": fin}
    if terms is not None:
        out["terms"] = terms
    return out


def assert_same(a: dict[str, np.ndarray], b: dict[str, np.ndarray]) -> None:
    assert set(a) == set(b)
    for key in a:
        np.testing.assert_array_equal(a[key], b[key], err_msg=key)  # NaN == NaN here: bits, not values
