"""carpool.sb3.CarpoolVecEnv: the stable-baselines3 VecEnv contract, wrappers, PPO/SAC."""

from __future__ import annotations

import time

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")
torch = pytest.importorskip("torch")

from stable_baselines3 import PPO, SAC  # noqa: E402
from stable_baselines3.common.evaluation import evaluate_policy  # noqa: E402
from stable_baselines3.common.monitor import Monitor  # noqa: E402
from stable_baselines3.common.vec_env import VecEnv, VecMonitor, VecNormalize  # noqa: E402

import carpool  # noqa: E402
from carpool.sb3 import CarpoolVecEnv  # noqa: E402

torch.set_num_threads(1)
SHORT = {"max_episode_steps": 25}


def test_is_a_vec_env_with_the_right_spaces():
    venv = CarpoolVecEnv(4, seed=0)
    assert isinstance(venv, VecEnv)
    assert venv.num_envs == 4
    assert venv.observation_space == venv.venv.single_observation_space
    assert venv.action_space == venv.venv.single_action_space
    assert venv.render_mode is None
    obs = venv.reset()
    assert obs.shape == (4, venv.observation_space.shape[0]) and obs.dtype == np.float32
    assert venv.reset_infos == [{}, {}, {}, {}]
    venv.close()


def test_wraps_an_existing_vector_env_and_rejects_the_wrong_mode():
    v = carpool.VectorEnv(3, autoreset_mode="same_step")
    assert CarpoolVecEnv(v).num_envs == 3
    with pytest.raises(ValueError, match="SAME_STEP"):
        CarpoolVecEnv(carpool.VectorEnv(3))
    with pytest.raises(ValueError, match="copy=True"):
        CarpoolVecEnv(carpool.VectorEnv(3, autoreset_mode="same_step", copy=False))


def test_same_step_semantics_terminal_observation_and_timelimit():
    n = 8
    venv = CarpoolVecEnv(n, seed=1, **SHORT)
    ref = carpool.VectorEnv(n, autoreset_mode="same_step", **SHORT)
    obs = venv.reset()
    o_ref, _ = ref.reset(seed=1)
    np.testing.assert_array_equal(obs, o_ref)
    rng = np.random.default_rng(0)
    n_trunc = n_term = 0
    for _ in range(60):
        a = rng.uniform(-0.5, 0.5, size=(n, 1)).astype(np.float32)
        obs, rew, dones, infos = venv.step(a)
        o_ref, r_ref, te, tr, i_ref = ref.step(a)
        np.testing.assert_array_equal(obs, o_ref)
        np.testing.assert_array_equal(rew, r_ref)
        np.testing.assert_array_equal(dones, te | tr)
        assert isinstance(infos, list) and len(infos) == n and all(isinstance(d, dict) for d in infos)
        assert len({id(d) for d in infos}) == n  # one dict per env
        for i in range(n):
            if dones[i]:
                np.testing.assert_array_equal(infos[i]["terminal_observation"], i_ref["final_obs"][i])
                assert infos[i]["TimeLimit.truncated"] == bool(tr[i] and not te[i])
                n_trunc += infos[i]["TimeLimit.truncated"]
                n_term += not infos[i]["TimeLimit.truncated"]
            else:
                assert infos[i] == {}
    assert n_trunc > 0 and n_term > 0


def test_returned_arrays_are_fresh():
    venv = CarpoolVecEnv(4, seed=0)
    venv.reset()
    a = np.zeros((4, 1), np.float32)
    o1, r1, d1, _ = venv.step(a)
    keep = o1.copy(), r1.copy()
    r1 += 100.0  # SB3 adds to rewards in place
    o2, r2, d2, _ = venv.step(a)
    np.testing.assert_array_equal(o1, keep[0])
    assert not np.shares_memory(o1, o2) and not np.shares_memory(r1, r2) and not np.shares_memory(d1, d2)


def test_info_dicts_are_fresh_to_every_holder_and_kept_ones_never_change():
    venv = CarpoolVecEnv(8, seed=0, **SHORT)
    venv.reset()
    a = np.zeros((8, 1), np.float32)
    kept = []
    seen_done = False
    for t in range(60):
        _, _, dones, infos = venv.step(a)
        assert len({id(i) for i in infos}) == 8, "one dict per env"
        for i, info in enumerate(infos):
            if dones[i]:
                seen_done = True
                assert set(info) == {"terminal_observation", "TimeLimit.truncated"}
            else:
                assert info == {}, f"step {t}, env {i}: {info}"
        # What a wrapper or callback does: write into every info; keep some of them.
        for i, info in enumerate(infos):
            info["written_at"] = t
        if t % 7 == 0:
            kept.append((t, infos))
        del infos
    assert seen_done
    for t, infos in kept:
        assert all(info["written_at"] == t for info in infos), "a kept info changed"


def test_recycle_info_dicts_reuses_only_unreferenced_dicts():
    from carpool._core import recycle_info_dicts

    pool = [{} for _ in range(4)]
    held = pool[1]
    held["x"] = 1
    pool[2]["y"] = 2  # written, then dropped by its holder: only the pool has it
    pool[3] = "not a dict"
    ids = [id(d) for d in pool]
    out = recycle_info_dicts(pool)
    assert out is not pool and out == [{}, {}, {}, {}]
    assert id(out[0]) == ids[0] and id(out[2]) == ids[2], "unreferenced dicts are reused"
    assert out[1] is not held and held == {"x": 1}, "a held dict is left alone"
    assert isinstance(pool[3], dict) and out[3] is pool[3]


def test_sb3_seeds_reproduce_a_dummy_vec_env_of_gymnasium_envs():
    import gymnasium
    from stable_baselines3.common.vec_env import DummyVecEnv

    n = 4
    ours = CarpoolVecEnv(n, seed=7, sb3_seeds=True)
    theirs = DummyVecEnv([lambda: gymnasium.make("carpool/LaneKeeping-v0") for _ in range(n)])
    theirs.seed(7)
    o1, o2 = ours.reset(), theirs.reset()
    np.testing.assert_array_equal(o1, o2)
    rng = np.random.default_rng(0)
    for _ in range(30):
        a = rng.uniform(-0.05, 0.05, (n, 1)).astype(np.float32)
        s1, s2 = ours.step(a), theirs.step(a)
        for x, y in zip(s1[:3], s2[:3]):
            np.testing.assert_array_equal(x, y)
    # The default seeds env i with the stream of (7, i): other episodes.
    assert not np.array_equal(CarpoolVecEnv(n, seed=7).reset(), o1)
    with pytest.raises(carpool.InputTypeError, match="sb3_seeds"):
        CarpoolVecEnv(n, sb3_seeds=1)


def test_seed_is_honoured_at_the_next_reset():
    venv = CarpoolVecEnv(4)
    assert venv.seed(5) == [5, 6, 7, 8]
    o1 = venv.reset()
    p1 = venv.get_params()["mass_kg"]
    venv.seed(5)
    o2 = venv.reset()
    np.testing.assert_array_equal(o1, o2)
    np.testing.assert_array_equal(p1, venv.get_params()["mass_kg"])
    venv.seed(6)
    venv.reset()
    assert not np.array_equal(p1, venv.get_params()["mass_kg"])
    # same bits as the VectorEnv seeded with the int
    v = carpool.VectorEnv(4)
    np.testing.assert_array_equal(v.reset(seed=5)[0], o1)
    # the constructor seed is the first reset's
    np.testing.assert_array_equal(CarpoolVecEnv(4, seed=5).reset(), o1)


def test_set_options_is_honoured_at_the_next_reset():
    venv = CarpoolVecEnv(4, seed=0)
    o0 = venv.reset()
    mask = np.array([False, True, False, False])
    venv.seed(99)
    venv.set_options({"reset_mask": mask})
    o1 = venv.reset()
    np.testing.assert_array_equal(o1[~mask], o0[~mask])
    assert not np.array_equal(o1[mask], o0[mask])
    # consumed: the next reset resets everything again
    assert venv._options == [{}] * 4
    venv.set_options({"bogus": 1})
    with pytest.raises(ValueError, match="unknown reset options"):
        venv.reset()


def test_attr_methods_return_lists():
    venv = CarpoolVecEnv(3, seed=0)
    venv.reset()
    assert venv.get_attr("render_mode") == [None, None, None]
    assert venv.get_attr("num_envs", indices=[0, 2]) == [3, 3]
    venv.set_attr("my_flag", 7)
    assert venv.get_attr("my_flag", indices=1) == [7]
    res = venv.env_method("get_params", indices=[0, 1])
    assert len(res) == 2 and "mass_kg" in res[0]
    assert venv.env_is_wrapped(Monitor) == [False, False, False]
    with pytest.raises(AttributeError):
        venv.get_attr("no_such_attribute")


def test_info_keys_reach_the_per_env_infos():
    venv = CarpoolVecEnv(4, seed=0, info_keys=("reward_terms", "params", "status"), **SHORT)
    venv.reset()
    assert set(venv.reset_infos[0]) == {"params"}
    for _ in range(30):
        _, rew, dones, infos = venv.step(np.ones((4, 1), np.float32))
        for i, info in enumerate(infos):
            assert set(info) >= {"reward_terms", "params", "status"}
            assert sum(info["reward_terms"].values()) == pytest.approx(float(rew[i]), abs=1e-4)
            if dones[i]:
                assert "terminal_observation" in info


def test_vec_monitor_and_vec_normalize():
    venv = VecNormalize(VecMonitor(CarpoolVecEnv(8, seed=0, **SHORT)), gamma=0.99)
    obs = venv.reset()
    assert obs.shape == (8, venv.observation_space.shape[0])
    episodes = 0
    for _ in range(60):
        obs, rew, dones, infos = venv.step(np.zeros((8, 1), np.float32))
        for i in np.flatnonzero(dones):
            assert "episode" in infos[i] and "terminal_observation" in infos[i]
            assert np.all(np.abs(infos[i]["terminal_observation"]) <= venv.clip_obs)
            episodes += 1
    assert episodes >= 8
    venv.close()


@pytest.mark.timeout(240)
def test_ppo_trains_and_improves_over_the_untrained_policy():
    """A short PPO run under VecMonitor: the mean evaluation return must improve.

    Measured here (2 cores): untrained ≈ -24, after 40k steps ≈ +140 (200-step
    episodes; the maximum is ≈ 200), in about 5 s of training.
    """
    kw = dict(num_threads=1, max_episode_steps=200)
    venv = VecMonitor(CarpoolVecEnv(32, seed=0, **kw))
    model = PPO(
        "MlpPolicy",
        venv,
        n_steps=64,
        batch_size=256,
        n_epochs=4,
        learning_rate=1e-3,
        policy_kwargs=dict(net_arch=[32, 32]),
        device="cpu",
        seed=0,
        verbose=0,
    )
    eval_env = VecMonitor(CarpoolVecEnv(16, seed=123, **kw))
    before, _ = evaluate_policy(model, eval_env, n_eval_episodes=32, deterministic=True)
    t0 = time.perf_counter()
    model.learn(40_000)
    train_s = time.perf_counter() - t0
    eval_env.seed(123)
    after, _ = evaluate_policy(model, eval_env, n_eval_episodes=32, deterministic=True)
    print(f"PPO: mean eval return before {before:.1f}, after {after:.1f} ({train_s:.1f} s of training)")
    assert after > before + 50.0
    # VecMonitor saw the training episodes
    assert len(model.ep_info_buffer) > 0


@pytest.mark.timeout(120)
def test_sac_runs():
    venv = VecNormalize(VecMonitor(CarpoolVecEnv(2, seed=0, num_threads=1, **SHORT)))
    model = SAC(
        "MlpPolicy", venv, learning_starts=50, batch_size=32, policy_kwargs=dict(net_arch=[16]), device="cpu", seed=0
    )
    model.learn(300)
    r, _ = evaluate_policy(model, venv, n_eval_episodes=2)
    assert np.isfinite(r)


def test_evaluate_policy_without_monitor_warns_like_sb3():
    model = PPO("MlpPolicy", CarpoolVecEnv(2, seed=0), n_steps=8, batch_size=8, device="cpu")
    with pytest.warns(UserWarning, match="Monitor"):
        evaluate_policy(model, CarpoolVecEnv(2, seed=0, **SHORT), n_eval_episodes=2)


def test_get_images_and_render_tile_every_envs_picture():
    venv = carpool.VectorEnv(4, render_mode="rgb_array", render_size=(64, 48),
                             autoreset_mode=carpool.AutoresetMode.SAME_STEP)
    env = CarpoolVecEnv(venv)
    env.reset()
    images = env.get_images()
    assert len(images) == 4 and all(im.shape == (48, 64, 3) for im in images)
    np.testing.assert_array_equal(images[2], venv.render(index=2))
    assert env.render(mode="rgb_array").shape == (96, 128, 3)  # SB3 tiles them 2 x 2
    env.close()
    plain = CarpoolVecEnv(carpool.VectorEnv(2, autoreset_mode=carpool.AutoresetMode.SAME_STEP))
    assert plain.get_images() == [None, None]
    plain.close()


def test_importing_stable_baselines3_prints_nothing() -> None:
    # The old gym is kept out of the environment (PufferLib's one import of it falls back
    # to gymnasium): with it present, SB3 prints gym's deprecation notice at every import.
    import subprocess
    import sys

    out = subprocess.run(
        [sys.executable, "-c", "import stable_baselines3, carpool.sb3"],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert out.returncode == 0, out.stderr
    assert out.stdout == "" and out.stderr == "", out.stdout + out.stderr


def test_param_array_and_terminal_params_pair_each_episode_with_its_parameters():
    """The privileged information: get_param_array is the new episodes' parameters (those
    of the returned observations), each done env's info["terminal_params"] the ended
    episode's, beside terminal_observation; both float32 with the columns of param_names."""
    n = 6
    kw = dict(config="carpool/LaneKeepingHard-v0", **SHORT)
    venv = CarpoolVecEnv(n, seed=3, terminal_params=True, **kw)
    ref = carpool.VectorEnv(n, autoreset_mode="same_step", info_keys=("params",), **kw)
    names = venv.param_names
    assert names == list(carpool.PARAM_NAMES) and names == ref.param_names
    venv.reset()
    _, rinfo = ref.reset(seed=3)

    def as_array(params):
        return np.stack([np.asarray(params[k], np.float64) for k in names], axis=1).astype(np.float32)

    p = venv.get_param_array()
    assert p.dtype == np.float32 and p.shape == (n, len(names))
    np.testing.assert_array_equal(p, as_array(rinfo["params"]))
    out = np.full_like(p, np.nan)
    assert venv.get_param_array(out) is out
    np.testing.assert_array_equal(out, p)
    rng = np.random.default_rng(0)
    ended = 0
    for _ in range(60):
        a = rng.uniform(-1, 1, size=(n, 1)).astype(np.float32)
        before = venv.get_param_array()
        _, _, dones, infos = venv.step(a)
        *_, rinfo = ref.step(a)
        now = venv.get_param_array()
        np.testing.assert_array_equal(now, as_array(rinfo["params"]))
        for i in range(n):
            if dones[i]:
                ended += 1
                tp = infos[i]["terminal_params"]
                assert tp.dtype == np.float32 and tp.shape == (len(names),)
                np.testing.assert_array_equal(tp, before[i])  # the ended episode's
                np.testing.assert_array_equal(tp, as_array(rinfo["final_info"]["params"])[i])
                assert "terminal_observation" in infos[i]
            else:
                assert "terminal_params" not in infos[i]
                np.testing.assert_array_equal(now[i], before[i])  # parameters change only at a reset
    assert ended > n
    # A new episode draws new parameters (the task randomizes friction).
    assert len(np.unique(now[:, names.index("friction")])) > 1
    with pytest.raises(carpool.InputError, match="float32"):
        venv.get_param_array(np.zeros((n, len(names)), np.float64))
    with pytest.raises(carpool.InputTypeError, match="terminal_params"):
        CarpoolVecEnv(2, terminal_params=1)
    plain = CarpoolVecEnv(2, seed=0, **SHORT)
    plain.reset()
    for _ in range(30):
        *_, infos = plain.step(np.ones((2, 1), np.float32))
        assert all("terminal_params" not in i for i in infos)
    venv.close()
    ref.close()
    plain.close()
