"""carpool.VectorEnv: the Gymnasium 1.x vector contract, in the manner of Gymnasium's
own tests/vector/, plus determinism, buffers, wrappers and every bad input.

The reference for autoreset and infos is gymnasium's own SyncVectorEnv over the
single env: with a seed list, env i of both draws from the stream of (seeds[i], 0),
so the two must agree bit for bit in every autoreset mode.
"""

from __future__ import annotations

import threading

import gymnasium
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode, SyncVectorEnv
from gymnasium.wrappers.vector import ClipAction, NormalizeObservation, NormalizeReward, RecordEpisodeStatistics

import carpool
from carpool import _core

ALL_INFO = ("reward_terms", "params", "status")
MODES = [AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP, AutoresetMode.DISABLED]
# Short episodes so that truncations happen within a test.
SHORT = {"max_episode_steps": 25}


def actions_for(rng: np.random.Generator, n: int, scale: float = 1.0) -> np.ndarray:
    return (scale * rng.uniform(-1.0, 1.0, size=(n, 1))).astype(np.float32)


def assert_info_equal(ours: dict, ref: dict, path: str = "infos") -> None:
    """Same keys, same masks, same values where masked (dtypes may differ: the
    reference batches Python floats as float64)."""
    assert set(ours) == set(ref), f"{path}: keys {sorted(ours)} != {sorted(ref)}"
    for k, rv in ref.items():
        ov = ours[k]
        if isinstance(rv, dict):
            assert isinstance(ov, dict), f"{path}.{k}"
            assert_info_equal(ov, rv, f"{path}.{k}")
        elif k.startswith("_"):
            assert ov.dtype == np.bool_ and ov.shape == rv.shape, f"{path}.{k}"
            np.testing.assert_array_equal(ov, rv, err_msg=f"{path}.{k}")
        elif k == "final_obs":
            assert ov.dtype == object and ov.shape == rv.shape
            for a, b in zip(ov, rv):
                assert (a is None) == (b is None), f"{path}.{k}"
                if a is not None:
                    np.testing.assert_array_equal(a, b)
        else:
            assert ov.shape == rv.shape, f"{path}.{k}"
            np.testing.assert_array_equal(ov.astype(np.float64), rv.astype(np.float64), err_msg=f"{path}.{k}")


# ---------------------------------------------------------------------------
# Attributes and spaces


def test_attributes_and_spaces():
    env = carpool.VectorEnv(6, seed=0)
    assert isinstance(env, gymnasium.vector.VectorEnv)
    assert env.num_envs == 6
    assert env.metadata["autoreset_mode"] is AutoresetMode.NEXT_STEP
    assert env.render_mode is None and env.render() is None
    assert env.closed is False
    assert env.spec is None
    so, sa = env.single_observation_space, env.single_action_space
    assert isinstance(so, gymnasium.spaces.Box) and so.dtype == np.float32 and so.shape == (len(env.obs_names),)
    assert isinstance(sa, gymnasium.spaces.Box) and sa.dtype == np.float32 and sa.shape == (1,)
    assert np.all(np.isfinite(so.low)) and np.all(np.isfinite(so.high))
    assert env.observation_space.shape == (6, *so.shape) and env.action_space.shape == (6, 1)
    assert env.observation_space == gymnasium.vector.utils.batch_space(so, 6)
    assert env.obs_names[:2] == ["e_y_m", "e_psi_rad"]
    assert env.reward_terms == ["lateral", "heading", "steer_rate", "progress", "off_lane"]
    assert env.max_episode_steps == 1000 and env.dt_s == pytest.approx(0.05)
    assert "dt_s" in env.config_toml()
    assert isinstance(env.np_random, np.random.Generator)
    env.close()
    assert env.closed


@pytest.mark.parametrize("mode", MODES)
def test_metadata_mode_is_the_enum(mode):
    env = carpool.VectorEnv(2, autoreset_mode=mode)
    assert env.metadata["autoreset_mode"] is mode
    # strings are accepted and normalised
    assert carpool.VectorEnv(2, autoreset_mode=mode.value).metadata["autoreset_mode"] is mode


@pytest.mark.parametrize("mode", MODES)
def test_spaces_contain_every_observation(mode):
    n = 16
    env = carpool.VectorEnv(n, seed=1, autoreset_mode=mode, **SHORT)
    rng = np.random.default_rng(0)
    obs, _ = env.reset(seed=1)
    assert obs in env.observation_space
    for _ in range(80):
        obs, rew, term, trunc, infos = env.step(actions_for(rng, n))
        assert obs in env.observation_space
        assert all(row in env.single_observation_space for row in obs)
        assert rew.shape == (n,) and rew.dtype == np.float32 and np.all(np.isfinite(rew))
        assert term.dtype == np.bool_ and trunc.dtype == np.bool_
        if mode == AutoresetMode.SAME_STEP and "final_obs" in infos:
            for o in infos["final_obs"][infos["_final_obs"]]:
                assert o in env.single_observation_space
        if mode == AutoresetMode.DISABLED and (term | trunc).any():
            obs, _ = env.reset(options={"reset_mask": term | trunc})


# ---------------------------------------------------------------------------
# Autoreset, in each mode, against gymnasium's SyncVectorEnv over the single env


@pytest.mark.parametrize("info_keys", [(), ALL_INFO])
@pytest.mark.parametrize("mode", MODES)
def test_autoreset_matches_sync_vector_env(mode, info_keys):
    n, steps = 5, 90
    seeds = [11, 22, 33, 44, 55]
    ours = carpool.VectorEnv(n, autoreset_mode=mode, info_keys=info_keys, **SHORT)
    ref = SyncVectorEnv(
        [lambda: carpool.LaneKeepingEnv(info_keys=info_keys, **SHORT) for _ in range(n)], autoreset_mode=mode
    )
    o1, i1 = ours.reset(seed=seeds)
    o2, i2 = ref.reset(seed=seeds)
    np.testing.assert_array_equal(o1, o2)
    assert_info_equal(i1, i2)
    rng = np.random.default_rng(5)
    n_done = 0
    for t in range(steps):
        a = actions_for(rng, n, 0.4)
        r1 = ours.step(a)
        r2 = ref.step(a)
        np.testing.assert_array_equal(r1[0], r2[0], err_msg=f"obs at step {t}")
        np.testing.assert_array_equal(r1[1], r2[1].astype(np.float32), err_msg=f"rewards at step {t}")
        np.testing.assert_array_equal(r1[2], r2[2])
        np.testing.assert_array_equal(r1[3], r2[3])
        assert_info_equal(r1[4], r2[4], f"infos at step {t}")
        done = r1[2] | r1[3]
        n_done += int(done.sum())
        if mode == AutoresetMode.DISABLED and done.any():
            o1, i1 = ours.reset(options={"reset_mask": done.copy()})
            o2, i2 = ref.reset(options={"reset_mask": done.copy()})
            np.testing.assert_array_equal(o1, o2)
            assert_info_equal(i1, i2)
    assert n_done >= n, "the rollout should include autoresets (terminations and truncations)"


def test_next_step_autoreset_semantics():
    n = 8
    env = carpool.VectorEnv(n, seed=3, **SHORT)
    env.reset(seed=3)
    rng = np.random.default_rng(1)
    prev_done = np.zeros(n, bool)
    seen = 0
    for _ in range(60):
        obs, rew, term, trunc, _ = env.step(actions_for(rng, n))
        # the step after a done: reset obs, reward 0, both flags False
        assert np.all(rew[prev_done] == 0.0)
        assert not term[prev_done].any() and not trunc[prev_done].any()
        seen += prev_done.sum()
        prev_done = term | trunc
    assert seen > 0
    # truncation exactly at max_episode_steps for envs that survive
    env2 = carpool.VectorEnv(4, seed=0, **{"max_episode_steps": 10, "randomization.enabled": False})
    env2.reset(seed=0)
    for k in range(1, 11):
        _, _, term, trunc, _ = env2.step(np.zeros((4, 1), np.float32))
        alive = ~term
        assert np.all(trunc[alive] == (k == 10))


def test_same_step_final_obs_is_the_next_step_obs_of_next_step_mode():
    n = 6
    a_seq = [actions_for(np.random.default_rng(t), n, 0.6) for t in range(70)]
    nxt = carpool.VectorEnv(n, autoreset_mode="next_step", **SHORT)
    same = carpool.VectorEnv(n, autoreset_mode="same_step", **SHORT)
    nxt.reset(seed=9)
    same.reset(seed=9)
    # Drive both with the same per-episode actions is not possible (NEXT_STEP spends
    # one step on the reset), so compare the first episode of each env only.
    ended = np.zeros(n, bool)
    for a in a_seq:
        o_n, _, te_n, tr_n, _ = nxt.step(a)
        o_s, _, te_s, tr_s, info = same.step(a)
        live = ~ended
        np.testing.assert_array_equal(te_n[live], te_s[live])
        done = (te_s | tr_s) & live
        not_done = live & ~done
        np.testing.assert_array_equal(o_n[not_done], o_s[not_done])
        for i in np.flatnonzero(done):
            assert info["_final_obs"][i]
            np.testing.assert_array_equal(info["final_obs"][i], o_n[i])
        if "final_obs" in info:
            assert info["final_obs"].dtype == object
            assert all(info["final_obs"][i] is None for i in np.flatnonzero(~info["_final_obs"]))
            assert set(info) == {"final_obs", "_final_obs", "final_info", "_final_info"}
            assert info["final_info"] == {}
            np.testing.assert_array_equal(info["_final_info"], info["_final_obs"])
        else:
            assert info == {}
        ended |= done
    assert ended.any()


def test_default_infos_are_empty():
    env = carpool.VectorEnv(4, seed=0)
    _, info = env.reset()
    assert info == {}
    _, _, _, _, info = env.step(np.zeros((4, 1), np.float32))
    assert info == {}


def test_info_keys_layout():
    n = 4
    env = carpool.VectorEnv(n, seed=0, info_keys=ALL_INFO)
    _, info = env.reset()
    assert set(info) == {"params", "_params"}
    assert info["_params"].dtype == np.bool_ and info["_params"].all()
    _, rew, _, _, info = env.step(np.zeros((n, 1), np.float32))
    assert set(info) == {"reward_terms", "_reward_terms", "params", "_params", "status", "_status"}
    terms = info["reward_terms"]
    assert set(terms) == {t for name in env.reward_terms for t in (name, "_" + name)}
    total = sum(terms[name].astype(np.float64) for name in env.reward_terms)
    np.testing.assert_allclose(total, rew, rtol=1e-5, atol=1e-5)
    assert info["status"].dtype == np.uint8 and info["status"].shape == (n,)
    for k in env.param_names:
        assert info["params"][k].shape == (n,)
        assert info["params"]["_" + k].all()
    with pytest.raises(ValueError, match="unknown info_keys"):
        carpool.VectorEnv(2, info_keys=("bogus",))


def test_status_bits_flag_off_lane():
    env = carpool.VectorEnv(8, seed=0, info_keys=("status",))
    env.reset(seed=0)
    for _ in range(200):
        _, _, term, _, info = env.step(np.ones((8, 1), np.float32))
        st = info["status"]
        if term.any():
            assert np.all(st[term] & carpool.STATUS_OFF_LANE)
            return
    pytest.fail("full steering should leave the lane")


# ---------------------------------------------------------------------------
# Partial reset by mask, seeding


def test_partial_reset_by_mask_keeps_other_rows():
    n = 6
    env = carpool.VectorEnv(n)
    env.reset(seed=[1, 2, 3, 4, 5, 6])
    rng = np.random.default_rng(0)
    for _ in range(5):
        before, *_ = env.step(actions_for(rng, n, 0.1))
    mask = np.array([True, False, True, False, False, True])
    obs, info = env.reset(seed=[7, 8, 9, 10, 11, 12], options={"reset_mask": mask})
    assert info == {}
    np.testing.assert_array_equal(obs[~mask], before[~mask])
    for i in np.flatnonzero(mask):
        single = carpool.LaneKeepingEnv()
        o, _ = single.reset(seed=[7, 8, 9, 10, 11, 12][i])
        np.testing.assert_array_equal(obs[i], o)
    # the envs not reset continue their episodes: stepping matches a never-reset twin
    twin = carpool.VectorEnv(n)
    twin.reset(seed=[1, 2, 3, 4, 5, 6])
    rng = np.random.default_rng(0)
    for _ in range(5):
        twin.step(actions_for(rng, n, 0.1))
    a = actions_for(rng, n, 0.1)
    o1, *_ = env.step(a)
    o2, *_ = twin.step(a)
    np.testing.assert_array_equal(o1[~mask], o2[~mask])


def test_partial_reset_infos_are_masked():
    env = carpool.VectorEnv(4, seed=0, info_keys=("params",))
    env.reset()
    mask = np.array([False, True, False, True])
    _, info = env.reset(options={"reset_mask": mask})
    np.testing.assert_array_equal(info["_params"], mask)
    np.testing.assert_array_equal(info["params"]["_mass_kg"], mask)
    assert np.all(info["params"]["mass_kg"][~mask] == 0)
    assert np.all(info["params"]["mass_kg"][mask] > 0)


def test_seed_int_is_deterministic_and_distinct():
    def first(seed):
        env = carpool.VectorEnv(8)
        obs, _ = env.reset(seed=seed)
        return obs, env.get_params()

    o1, p1 = first(42)
    o2, p2 = first(42)
    o3, p3 = first(43)
    np.testing.assert_array_equal(o1, o2)
    np.testing.assert_array_equal(p1["mass_kg"], p2["mass_kg"])
    assert not np.array_equal(p1["mass_kg"], p3["mass_kg"])
    # env i of seed s differs from env j of seed s
    assert len(np.unique(p1["mass_kg"])) == 8


def test_seed_int_is_not_the_list_of_consecutive_seeds():
    a = carpool.VectorEnv(4)
    b = carpool.VectorEnv(4)
    a.reset(seed=100)
    b.reset(seed=[100, 101, 102, 103])
    pa, pb = a.get_params()["mass_kg"], b.get_params()["mass_kg"]
    assert pa[0] == pb[0]  # env 0: stream (100, 0) in both
    assert not np.array_equal(pa[1:], pb[1:])


def test_seed_list_matches_single_envs_and_none_entries_continue():
    env = carpool.VectorEnv(3)
    obs, _ = env.reset(seed=[5, 6, 7])
    for i, s in enumerate([5, 6, 7]):
        o, _ = carpool.LaneKeepingEnv().reset(seed=s)
        np.testing.assert_array_equal(obs[i], o)
    # None entries continue that env's stream; the others are reseeded
    twin = carpool.VectorEnv(3)
    twin.reset(seed=[5, 6, 7])
    o_twin, _ = twin.reset()  # all continue
    obs2, _ = env.reset(seed=[None, 6, None])
    np.testing.assert_array_equal(obs2[[0, 2]], o_twin[[0, 2]])
    np.testing.assert_array_equal(obs2[1], obs[1])


def test_np_random_follows_the_seed():
    env = carpool.VectorEnv(2)
    env.reset(seed=7)
    assert env.np_random_seed == 7
    x = env.np_random.random()
    env.reset(seed=7)
    assert env.np_random.random() == x


def test_constructor_seed_seeds_the_first_reset():
    a = carpool.VectorEnv(4, seed=5)
    b = carpool.VectorEnv(4)
    np.testing.assert_array_equal(a.reset()[0], b.reset(seed=5)[0])
    # unseeded envs differ from run to run
    c, d = carpool.VectorEnv(4), carpool.VectorEnv(4)
    c.reset()
    d.reset()
    assert not np.array_equal(c.get_params()["mass_kg"], d.get_params()["mass_kg"])


def rollout(env: carpool.VectorEnv, steps: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    obs, _ = env.reset(seed=seed)
    out = [obs.copy()]
    for _ in range(steps):
        o, r, te, tr, info = env.step(actions_for(rng, env.num_envs, 0.5))
        out += [o.copy(), r.copy(), te.copy(), tr.copy()]
        if "params" in info:
            out.append(info["params"]["mass_kg"].copy())
    return out


def assert_same(a, b):
    assert len(a) == len(b)
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x, y)


def test_determinism_same_seed_twice():
    mk = lambda: carpool.VectorEnv(64, info_keys=("params",), **SHORT)  # noqa: E731
    assert_same(rollout(mk(), 80, seed=3), rollout(mk(), 80, seed=3))


@pytest.mark.parametrize("mode", ["next_step", "same_step"])
def test_determinism_across_thread_counts(mode):
    # more envs than one parallel chunk (512), so the two threads really share work
    n = 1300
    r1 = rollout(carpool.VectorEnv(n, num_threads=1, autoreset_mode=mode, **SHORT), 40)
    r2 = rollout(carpool.VectorEnv(n, num_threads=2, autoreset_mode=mode, **SHORT), 40)
    assert_same(r1, r2)


def test_env_index_offset_selects_the_global_streams():
    whole = carpool.VectorEnv(8)
    whole.reset(seed=1)
    half = carpool.VectorEnv(4, env_index_offset=4)
    half.reset(seed=1)
    np.testing.assert_array_equal(whole.get_params()["mass_kg"][4:], half.get_params()["mass_kg"])


# ---------------------------------------------------------------------------
# Params


def test_get_params():
    env = carpool.VectorEnv(16, seed=0)
    env.reset()
    p = env.get_params()
    assert list(p) == list(carpool.PARAM_NAMES) == env.param_names
    for k in ("mass_kg", "yaw_inertia_kgm2", "c_alpha_front_n_per_rad", "c_alpha_rear_n_per_rad"):
        assert p[k].shape == (16,) and p[k].dtype == np.float64
        assert len(np.unique(p[k])) > 1, f"{k} should be randomized"
    assert p["preset_index"].dtype == np.int64
    sedan = carpool.load_vehicle("sedan")
    assert np.all((p["mass_kg"] >= 0.8 * sedan["mass_kg"] - 1e-6) & (p["mass_kg"] <= 1.25 * sedan["mass_kg"] + 1e-6))


def test_nominal_variant_has_no_randomization():
    env = gymnasium.make_vec("carpool/LaneKeepingNominal-v0", num_envs=8, vectorization_mode="vector_entry_point")
    env.reset(seed=0)
    p = env.get_params()
    sedan = carpool.load_vehicle("sedan")
    for k in ("mass_kg", "yaw_inertia_kgm2", "c_alpha_front_n_per_rad", "c_alpha_rear_n_per_rad"):
        np.testing.assert_allclose(p[k], sedan[k])


# ---------------------------------------------------------------------------
# Buffers: copy=True returns arrays no later step writes into; copy=False reuses


def test_copy_true_returns_fresh_arrays():
    env = carpool.VectorEnv(8, seed=0)
    obs0, _ = env.reset()
    keep0 = obs0.copy()
    a = np.full((8, 1), 0.2, np.float32)
    r1 = env.step(a)
    keep1 = [x.copy() for x in r1[:4]]
    r2 = env.step(a)
    np.testing.assert_array_equal(obs0, keep0)
    for x, y in zip(r1[:4], keep1):
        np.testing.assert_array_equal(x, y)
    for x, y in zip(r1[:4], r2[:4]):
        assert x is not y and not np.shares_memory(x, y)
    # a partial reset returns a new array too
    obs3, _ = env.reset(options={"reset_mask": np.array([True] + [False] * 7)})
    assert not np.shares_memory(obs3, r2[0])


def test_copy_false_reuses_buffers():
    env = carpool.VectorEnv(8, seed=0, copy=False)
    obs0, _ = env.reset()
    a = np.zeros((8, 1), np.float32)
    r1 = env.step(a)
    r2 = env.step(a)
    assert r1[0] is r2[0] and r1[1] is r2[1] and obs0 is r1[0]
    assert "overwritten" in carpool.VectorEnv.__doc__


# ---------------------------------------------------------------------------
# Gymnasium's vector wrappers


def test_record_episode_statistics():
    n = 8
    env = RecordEpisodeStatistics(carpool.VectorEnv(n, seed=0, **SHORT))
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    ret = np.zeros(n)
    length = np.zeros(n, int)
    prev_done = np.zeros(n, bool)
    episodes = 0
    for _ in range(100):
        _, r, te, tr, info = env.step(actions_for(rng, n, 0.3))
        ret[prev_done] = 0
        length[prev_done] = 0
        ret += r
        length += ~prev_done
        done = te | tr
        if done.any():
            assert "episode" in info
            np.testing.assert_array_equal(info["_episode"], done)
            np.testing.assert_allclose(info["episode"]["r"][done], ret[done], rtol=1e-4)
            np.testing.assert_array_equal(info["episode"]["l"][done], length[done])
            episodes += done.sum()
        prev_done = done
    assert episodes > 0
    assert len(env.return_queue) > 0


@pytest.mark.parametrize(
    "wrap",
    [
        lambda e: NormalizeReward(e),
        lambda e: NormalizeObservation(e),
        lambda e: ClipAction(e),
        lambda e: NormalizeObservation(NormalizeReward(ClipAction(RecordEpisodeStatistics(e)))),
    ],
    ids=["NormalizeReward", "NormalizeObservation", "ClipAction", "stacked"],
)
def test_vector_wrappers(wrap):
    n = 8
    env = wrap(carpool.VectorEnv(n, seed=0, **SHORT))
    obs, _ = env.reset(seed=0)
    assert obs.shape == (n, len(carpool.VectorEnv(1).obs_names))
    rng = np.random.default_rng(0)
    for _ in range(60):
        # out-of-range actions: ClipAction must clip them; the env clips itself otherwise
        obs, rew, te, tr, _ = env.step((3.0 * rng.standard_normal((n, 1))).astype(np.float32))
        assert np.all(np.isfinite(obs)) and np.all(np.isfinite(rew))
    env.close()


def test_normalize_reward_same_step():
    env = NormalizeReward(carpool.VectorEnv(4, seed=0, autoreset_mode="same_step", **SHORT))
    env.reset()
    for _ in range(40):
        env.step(np.zeros((4, 1), np.float32))


# ---------------------------------------------------------------------------
# Registration


def test_make_vec_gives_the_native_env():
    env = gymnasium.make_vec("carpool/LaneKeeping-v0", num_envs=5, vectorization_mode="vector_entry_point")
    assert isinstance(env, carpool.VectorEnv) and env.num_envs == 5
    assert env.spec is not None and env.spec.id == "carpool/LaneKeeping-v0"
    env2 = gymnasium.make_vec(
        "carpool/LaneKeeping-v0", num_envs=2, vectorization_mode="vector_entry_point", speed_mps=15.0
    )
    env2.reset(seed=0)
    assert np.allclose(env2.get_params()["speed_mps"], 15.0)


# ---------------------------------------------------------------------------
# Bad input: a clear exception, and the env stays usable


@pytest.fixture
def env4():
    env = carpool.VectorEnv(4, seed=0)
    env.reset(seed=0)
    return env


GOOD = np.zeros((4, 1), np.float32)


@pytest.mark.parametrize(
    "bad, exc, match",
    [
        (np.zeros((4,), np.float32), ValueError, r"shape \(4, 1\)"),
        (np.zeros((4, 2), np.float32), ValueError, r"shape \(4, 1\)"),
        (np.zeros((3, 1), np.float32), ValueError, r"shape \(4, 1\)"),
        (np.zeros((4, 1), np.int64), TypeError, "dtype int64"),
        (np.zeros((4, 1), np.bool_), TypeError, "dtype bool"),
        (np.zeros((4, 1), np.complex64), TypeError, "dtype complex64"),
        (np.zeros((4, 1), object), TypeError, "dtype object"),
        (np.zeros((4, 2), np.float32)[:, :1], ValueError, "C-contiguous"),
        (np.zeros((4, 2), np.float64)[:, 1:], ValueError, "C-contiguous"),
        (np.zeros((8, 1), np.float32)[::2], ValueError, "C-contiguous"),
        (np.array([[0.0], [np.nan], [0.0], [0.0]], np.float32), ValueError, "non-finite action NaN for env 1"),
        (np.array([[0.0], [0.0], [np.inf], [0.0]], np.float32), ValueError, "non-finite action inf for env 2"),
        ([[0.0], [0.0]], ValueError, r"shape \(4, 1\)"),
        ("left", TypeError, "dtype"),
    ],
    ids=[
        "1d",
        "too-wide",
        "too-few",
        "int",
        "bool",
        "complex",
        "object",
        "strided-f32",
        "strided-f64",
        "every-other-row",
        "nan",
        "inf",
        "short-list",
        "str",
    ],
)
def test_bad_actions_raise_and_leave_the_env_usable(env4, bad, exc, match):
    twin = carpool.VectorEnv(4, seed=0)
    twin.reset(seed=0)
    with pytest.raises(exc, match=match):
        env4.step(bad)
    # nothing changed: the next good step matches an env that never saw the bad call
    r1, r2 = env4.step(GOOD), twin.step(GOOD)
    for x, y in zip(r1[:4], r2[:4]):
        np.testing.assert_array_equal(x, y)


def test_errors_are_carpool_errors(env4):
    with pytest.raises(carpool.InputError):
        env4.step(np.zeros((4,), np.float32))
    with pytest.raises(carpool.InputTypeError):
        env4.step(np.zeros((4, 1), np.int32))


def test_float64_and_lists_are_converted(env4):
    twin = carpool.VectorEnv(4, seed=0)
    twin.reset(seed=0)
    r1 = env4.step(np.full((4, 1), 0.25))
    r2 = twin.step([[0.25]] * 4)
    np.testing.assert_array_equal(r1[0], r2[0])


def test_nan_actions_can_be_zeroed_by_config():
    env = carpool.VectorEnv(2, seed=0, **{"action.non_finite": "zero"})
    env.reset()
    obs, rew, *_ = env.step(np.array([[np.nan], [0.0]], np.float32))
    assert np.all(np.isfinite(obs))


def test_calls_after_close_raise(env4):
    env4.close()
    env4.close()  # idempotent
    with pytest.raises(RuntimeError, match="closed"):
        env4.step(GOOD)
    with pytest.raises(RuntimeError, match="closed"):
        env4.reset()
    with pytest.raises(RuntimeError, match="closed"):
        env4.get_params()
    with pytest.raises(carpool.ClosedError):
        env4.core.step(GOOD, *[np.zeros(s, d) for s, d in [((4, 10), np.float32), (4, np.float32)]],
                       np.zeros(4, bool), np.zeros(4, bool))


def test_step_before_reset_raises():
    env = carpool.VectorEnv(2)
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.zeros((2, 1), np.float32))


@pytest.mark.parametrize(
    "seed, exc",
    [(-1, ValueError), (2**64, ValueError), (1.5, TypeError), ("1", TypeError), (True, TypeError),
     ([1, 2], ValueError), ([1, 2, 3, -4], ValueError), ([1, 2, 3, 4.0], TypeError)],
)
def test_bad_seeds(env4, seed, exc):
    with pytest.raises(exc):
        env4.reset(seed=seed)
    env4.step(GOOD)


@pytest.mark.parametrize(
    "options, exc, match",
    [
        ({"reset_mask": [True, False, True, False]}, TypeError, "numpy array"),
        ({"reset_mask": np.ones(3, bool)}, ValueError, "shape"),
        ({"reset_mask": np.ones(4, np.int8)}, TypeError, "dtype"),
        ({"reset_mask": np.zeros(4, bool)}, ValueError, "at least one True"),
        ({"reset_msk": np.ones(4, bool)}, ValueError, "unknown reset options"),
    ],
)
def test_bad_reset_options(env4, options, exc, match):
    with pytest.raises(exc, match=match):
        env4.reset(options=options)
    env4.step(GOOD)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"speed_mpss": 3.0}, "unknown field `speed_mpss`"),
        ({"reward.latral": 1.0}, "unknown field `latral`"),
        ({"reward": {"latral": 1.0}}, "unknown field `latral`"),
        ({"dt_s": -0.1}, "dt_s"),
        ({"reward.lateral": "high"}, "reward.lateral"),
        ({"vehicle": "spaceship"}, "spaceship"),
        ({"substeps": 0}, "substeps"),
        ({"speed_mps": None}, "speed_mps"),
    ],
)
def test_bad_config_raises_config_error(kwargs, match):
    with pytest.raises(carpool.ConfigError, match=match):
        carpool.VectorEnv(2, **kwargs)


def test_bad_constructor_arguments():
    with pytest.raises(ValueError, match="num_envs"):
        carpool.VectorEnv(0)
    with pytest.raises(TypeError, match="num_envs"):
        carpool.VectorEnv(2.5)
    with pytest.raises(ValueError, match="num_threads"):
        carpool.VectorEnv(2, num_threads=0)
    with pytest.raises(ValueError, match="autoreset_mode"):
        carpool.VectorEnv(2, autoreset_mode="sometimes")
    with pytest.raises(ValueError, match="render_mode"):
        carpool.VectorEnv(2, render_mode="human")
    with pytest.raises(TypeError, match="config"):
        carpool.VectorEnv(2, config=42)
    with pytest.raises(carpool.ConfigError, match="No such file|not found|nonexistent"):
        carpool.VectorEnv(2, config="/nonexistent/task.toml")


def test_config_from_dict_file_and_overrides(tmp_path):
    p = tmp_path / "task.toml"
    p.write_text("speed_mps = 12.0\n[reward]\nlateral = 3.0\n")
    env = carpool.VectorEnv(2, config=p, **{"randomization.enabled": False})
    env.reset(seed=0)
    assert np.allclose(env.get_params()["speed_mps"], 12.0)
    toml = env.config_toml()
    assert "lateral = 3.0" in toml
    env2 = carpool.VectorEnv(2, config={"speed_mps": 12.0}, reward={"heading": 2.0})
    assert "heading = 2.0" in env2.config_toml() and "lateral = 1.0" in env2.config_toml()


# ---------------------------------------------------------------------------
# The core: buffers, panics, threads


def core_buffers(n=4, od=10):
    return (
        np.zeros((n, od), np.float32),
        np.zeros(n, np.float32),
        np.zeros(n, bool),
        np.zeros(n, bool),
    )


def test_core_rejects_bad_output_buffers():
    core = _core.BatchEngine(4)
    obs, rew, te, tr = core_buffers()
    core.reset(obs, seed=0)
    a = np.zeros((4, 1), np.float32)
    with pytest.raises(TypeError, match="obs_out.*float32.*float64"):
        core.step(a, obs.astype(np.float64), rew, te, tr)
    with pytest.raises(ValueError, match="C-contiguous"):
        core.step(a, np.asfortranarray(obs), rew, te, tr)
    ro = obs.copy()
    ro.flags.writeable = False
    with pytest.raises(ValueError, match="not writeable"):
        core.step(a, ro, rew, te, tr)
    with pytest.raises(ValueError, match="truncated_out.*overlapping"):
        core.step(a, obs, rew, te, te)
    with pytest.raises(ValueError, match="obs_out"):
        core.step(obs.reshape(-1)[:4].reshape(4, 1), obs, rew, te, tr)  # actions alias the output
    with pytest.raises(ValueError, match="final_obs.*same_step"):
        _core.BatchEngine(4, autoreset="same_step").step(a, obs, rew, te, tr)
    with pytest.raises(TypeError, match="numpy array"):
        core.step([[0.0]] * 4, obs, rew, te, tr)
    core.step(a, obs, rew, te, tr)


def test_panic_becomes_internal_error_and_the_engine_is_refused():
    core = _core.BatchEngine(2)
    with pytest.raises(carpool.InternalError, match="deliberate panic"):
        core._panic_for_tests()
    obs, rew, te, tr = core_buffers(2)
    with pytest.raises(carpool.InternalError, match="disabled after an internal error"):
        core.reset(obs)


@pytest.mark.parametrize("threads", [1, 2])
def test_a_panic_inside_the_engine_poisons_it_until_every_env_is_reset(threads):
    """A panic in one shard of the engine's parallel work: InternalError naming it, then
    every step refused with an InternalError that says how to recover, until a reset of
    every env (masked resets count); then the env steps again, bit-identical to a fresh
    one. Unlike a panic at the boundary, this does not disable the engine for good."""
    n = 1500  # several shards of 512
    env = carpool.VectorEnv(n, seed=0, num_threads=threads, copy=False)
    fresh = carpool.VectorEnv(n, seed=0, num_threads=threads, copy=False)
    env.reset(seed=4)
    a = np.full((n, 1), 0.05, np.float32)
    env.step(a)
    with pytest.raises(carpool.InternalError, match=r"panicked in .*env 1400.*no longer trustworthy.*reset all envs"):
        env.core._panic_in_shard_for_tests(1400)
    with pytest.raises(carpool.InternalError, match=rf"refused step.*{n} of {n} envs have not been reset"):
        env.step(a)
    with pytest.raises(carpool.InternalError, match="refused params"):
        env.core.params(np.zeros((n, len(env.param_names)), np.float64))
    half = np.arange(n) < n // 2
    env.reset(seed=5, options={"reset_mask": half})
    with pytest.raises(carpool.InternalError, match=rf"{n - n // 2} of {n} envs have not been reset"):
        env.step(a)
    env.reset(seed=5, options={"reset_mask": ~half})
    obs_ref, _ = fresh.reset(seed=5)
    np.testing.assert_array_equal(env._obs, obs_ref)
    for _ in range(20):
        o1, r1, te1, tr1, _ = env.step(a)
        o2, r2, te2, tr2, _ = fresh.step(a)
        np.testing.assert_array_equal(o1, o2)
        np.testing.assert_array_equal(r1, r2)
        np.testing.assert_array_equal(te1 | tr1, te2 | tr2)
    env.close()
    fresh.close()


def test_spin_us_reaches_the_engine_and_bad_values_name_themselves():
    assert carpool.VectorEnv(4, num_threads=2).spin_us == (200, 50)
    assert carpool.VectorEnv(4, num_threads=2, spin_us=0).spin_us == (0, 0)
    assert carpool.VectorEnv(4, num_threads=2, spin_us=(300, 20.4)).spin_us == (300, 20)
    assert _core.BatchEngine(4, spin_us=np.float32(7.0)).spin_us == (7, 7)
    # Results do not depend on the spin budget.
    outs = []
    for spin in [None, 0, (10000, 0)]:
        env = carpool.VectorEnv(600, seed=1, num_threads=2, spin_us=spin)
        env.reset(seed=3)
        outs.append([env.step(np.full((600, 1), 0.3, np.float32))[0] for _ in range(30)])
        env.close()
    for other in outs[1:]:
        np.testing.assert_array_equal(np.stack(outs[0]), np.stack(other))
    for bad, pattern in [
        (-1, r"`spin_us` must be between 0 and 10000.*-1"),
        (1e6, r"`spin_us` must be between 0 and 10000.*1000000"),
        (float("nan"), r"`spin_us` must be between.*nan"),
        ((50, -3), r"`spin_us\[1\]` must be between.*-3"),
        ((1, 2, 3), r"\(helper_us, caller_us\), got 3 items"),
    ]:
        with pytest.raises(carpool.ConfigError, match=pattern):
            carpool.VectorEnv(4, num_threads=2, spin_us=bad)
    for bad in ["50", True, {"helper": 1}]:
        with pytest.raises(carpool.InputTypeError, match="`spin_us` must be a number of microseconds"):
            carpool.VectorEnv(4, spin_us=bad)


def test_two_threads_on_one_engine_get_a_clear_error():
    """Two threads stepping one engine: the second gets a clear RuntimeError. (That they
    collide at all shows that the step releases the GIL.)"""
    env = carpool.VectorEnv(65536, seed=0, num_threads=1, copy=False)
    env.reset()
    a = np.zeros((65536, 1), np.float32)
    errors: list[BaseException] = []
    stop = threading.Event()

    def worker():
        while not stop.is_set():
            try:
                env.step(a)
            except RuntimeError as e:
                errors.append(e)

    t = threading.Thread(target=worker)
    t.start()
    try:
        for _ in range(40):
            try:
                env.step(a)
            except RuntimeError as e:
                errors.append(e)
    finally:
        stop.set()
        t.join()
    assert errors, "concurrent steps should have collided at least once"
    assert all("busy" in str(e) for e in errors)
    assert all(isinstance(e, carpool.errors.StateError) for e in errors), [type(e) for e in errors]
    env.step(a)  # still usable
