"""carpool.puffer: the native PufferLib env, its buffers, vectorization and trainer."""

from __future__ import annotations

import importlib
import os
import signal
import subprocess
import sys
import time
import warnings

import numpy as np
import pytest

# carpool.puffer imports pufferlib (and undoes the side effects of its import: a `resources`
# symlink in the cwd, a global warning filter); it raises PufferLibMissingError, an
# ImportError, without it.
puffer = pytest.importorskip(
    "carpool.puffer", reason="PufferLib: scripts/install_pufferlib.sh (make puffer)", exc_type=ImportError
)

import carpool  # noqa: E402

import pufferlib  # noqa: E402 -- imported (side effects undone) by carpool.puffer above
CarpoolPufferEnv = puffer.CarpoolPufferEnv
make_vecenv = puffer.make_vecenv

SHORT = {"max_episode_steps": 25}
MODES = ["same_step", "next_step"]


def _actions(rng: np.random.Generator, n: int) -> np.ndarray:
    # Wide enough that some vehicles leave the lane (terminations) within the 25 steps.
    return rng.uniform(-1.0, 1.0, size=(n, 1)).astype(np.float32)


def _bits(a: np.ndarray) -> np.ndarray:
    return a.view(np.uint32) if a.dtype == np.float32 else a


def _assert_same(got: tuple[np.ndarray, ...], ref: tuple[np.ndarray, ...]) -> None:
    for g, r in zip(got, ref, strict=True):
        assert g.dtype == r.dtype and g.shape == r.shape
        np.testing.assert_array_equal(_bits(g), _bits(r))


def _run_against_vector_env(vecenv, n: int, mode: str, seed: int, steps: int = 60) -> tuple[int, int]:
    """Resets ``vecenv`` and a carpool.VectorEnv of n envs with ``seed``, steps both with
    the same actions, asserts the same bits every step; returns (terminations, truncations)."""
    ref = carpool.VectorEnv(n, autoreset_mode=mode, num_threads=1, **SHORT)
    obs, _ = vecenv.reset(seed=seed)
    o_ref, _ = ref.reset(seed=seed)
    _assert_same((obs,), (o_ref,))
    rng = np.random.default_rng(seed)
    n_term = n_trunc = 0
    for _ in range(steps):
        a = _actions(rng, n)
        o, r, te, tr, _ = vecenv.step(a)
        o_r, r_r, te_r, tr_r, _ = ref.step(a)
        _assert_same((o, r, te, tr), (o_r, r_r, te_r, tr_r))
        n_term += int(te.sum())
        n_trunc += int(tr.sum())
    ref.close()
    return n_term, n_trunc


@pytest.mark.parametrize("mode", MODES)
def test_same_bits_as_vector_env(mode):
    env = CarpoolPufferEnv(8, num_threads=1, autoreset_mode=mode, **SHORT)
    assert isinstance(env, pufferlib.PufferEnv)
    assert env.num_agents == 8 and env.autoreset_mode.name.lower() == mode
    n_term, n_trunc = _run_against_vector_env(env, 8, mode, seed=7)
    assert n_term > 0 and n_trunc > 0  # both kinds of autoreset happened
    env.close()


def test_engine_writes_into_the_given_buffers():
    n, d = 6, 10
    # As pufferlib.vector.Serial passes them: row slices of larger buffers.
    big = {
        "observations": np.full((2 * n, d), np.nan, np.float32),
        "rewards": np.zeros(2 * n, np.float32),
        "terminals": np.zeros(2 * n, np.bool_),
        "truncations": np.zeros(2 * n, np.bool_),
        "masks": np.ones(2 * n, np.bool_),
        "actions": np.zeros((2 * n, 1), np.float32),
    }
    buf = {k: v[n:] for k, v in big.items()}
    env = CarpoolPufferEnv(n, buf=buf, num_threads=1, **SHORT)
    for k in ("observations", "rewards", "terminals", "truncations", "masks", "actions"):
        assert getattr(env, k) is buf[k]
    ref = carpool.VectorEnv(n, autoreset_mode="same_step", num_threads=1, **SHORT)
    ptrs = {k: buf[k].ctypes.data for k in buf}
    obs, _ = env.reset(seed=3)
    assert obs is buf["observations"]
    np.testing.assert_array_equal(obs, ref.reset(seed=3)[0])
    assert np.isnan(big["observations"][:n]).all()  # nothing outside its rows
    rng = np.random.default_rng(1)
    for _ in range(30):
        buf["actions"][:] = _actions(rng, n)  # PufferLib's way: actions in the buffer, stepped in place
        o, r, te, tr, _ = env.step(env.actions)
        assert o is buf["observations"] and r is buf["rewards"] and te is buf["terminals"] and tr is buf["truncations"]
        _assert_same((o, r, te, tr), ref.step(buf["actions"].copy())[:4])
    assert {k: buf[k].ctypes.data for k in buf} == ptrs
    assert np.isnan(big["observations"][:n]).all()
    env.close()
    ref.close()


@pytest.mark.timeout(60)
@pytest.mark.parametrize("backend", ["native", "serial", "multiprocessing"])
def test_vectorized_runs_equal_one_vector_env_of_all_envs(backend):
    workers = 1 if backend == "native" else 2
    vecenv = make_vecenv(8, workers, backend=backend, autoreset_mode="same_step", **SHORT)
    try:
        assert vecenv.num_agents == 8
        _run_against_vector_env(vecenv, 8, "same_step", seed=11, steps=40)
    finally:
        vecenv.close()


def test_workers_get_their_own_env_index_ranges():
    creators, args, kwargs = puffer.env_creators(12, 3, "carpool/LaneKeeping-v0", env_index_offset=100)
    assert creators == [CarpoolPufferEnv] * 3 and args == [(), (), ()]
    assert {k["owner_pid"] for k in kwargs} == {os.getpid()}
    assert [(k["num_envs"], k["env_index_offset"], k["seed_offset"]) for k in kwargs] == [
        (4, 100, 0),
        (4, 104, 1),
        (4, 108, 2),
    ]
    env = CarpoolPufferEnv(**kwargs[2], num_threads=1)
    assert env.env_index_offset == 108
    ref = carpool.VectorEnv(112, config="carpool/LaneKeeping-v0", autoreset_mode="same_step", num_threads=1)
    # Worker 2 of a Serial/Multiprocessing run is reset with seed + 2: the streams of
    # global envs 108..111 of the vector env's seed.
    np.testing.assert_array_equal(env.reset(seed=5 + 2)[0], ref.reset(seed=5)[0][108:])
    env.close()
    ref.close()


class _PointerEnv(CarpoolPufferEnv):
    """Reports where its buffers are, from inside a Multiprocessing worker."""

    def reset(self, seed=None):
        obs, _ = super().reset(seed)
        ptrs = {k: getattr(self, k).ctypes.data for k in ("observations", "rewards", "terminals", "truncations")}
        return obs, [{"offset": self.env_index_offset, **ptrs}]


@pytest.mark.timeout(60)
def test_multiprocessing_workers_write_into_the_shared_memory():
    _, args, kwargs = puffer.env_creators(8, 2, num_threads=1, autoreset_mode="same_step", **SHORT)
    vecenv = pufferlib.vector.make(
        [_PointerEnv] * 2,
        env_args=args,
        env_kwargs=kwargs,
        backend=puffer.Multiprocessing,
        num_envs=2,
        num_workers=2,
    )
    try:
        _, infos = vecenv.reset(seed=0)
        assert sorted(i["offset"] for i in infos) == [0, 4]
        buf = vecenv.buf  # the shared-memory arrays, (workers, agents per worker, ...)
        for info in infos:
            w = info["offset"] // 4
            # Forked workers map the shared memory at the parent's addresses.
            for k in ("observations", "rewards", "terminals", "truncations"):
                assert info[k] == buf[k][w].ctypes.data, k
        _run_against_vector_env(vecenv, 8, "same_step", seed=2, steps=30)
    finally:
        vecenv.close()


@pytest.mark.parametrize("mode", MODES)
def test_infos_report_episode_return_and_length_at_episode_ends(mode):
    n = 6
    env = CarpoolPufferEnv(n, num_threads=1, autoreset_mode=mode, **SHORT)
    _, infos = env.reset(seed=4)
    assert infos == []
    rng = np.random.default_rng(4)
    ret = np.zeros(n)
    length = np.zeros(n, np.int64)
    resetting = np.zeros(n, np.bool_)
    ended = 0
    for _ in range(80):
        _, r, te, tr, infos = env.step(_actions(rng, n))
        ret += r
        length += 1
        if mode == "next_step":
            assert not r[resetting].any()  # the reset step: reward 0, no episode's
            ret[resetting] = 0.0
            length[resetting] = 0
        done = te | tr
        want = [(float(ret[i]), int(length[i])) for i in np.flatnonzero(done)]
        assert [set(i) for i in infos] == [{"episode_return", "episode_length"}] * len(want)
        assert [(i["episode_return"], i["episode_length"]) for i in infos] == want
        assert all(1 <= i["episode_length"] <= SHORT["max_episode_steps"] for i in infos)
        ended += len(infos)
        if mode == "same_step":
            ret[done] = 0.0
            length[done] = 0
        else:
            resetting = done
    assert ended > n
    env.close()


@pytest.mark.timeout(60)
def test_multiprocessing_infos_reach_the_main_process_and_reset_after_them():
    vecenv = make_vecenv(4, 2, autoreset_mode="same_step", max_episode_steps=5)
    assert isinstance(vecenv, puffer.Multiprocessing)
    try:
        for seed in (0, 1):
            # The second reset follows a step that brought infos: PufferLib 3.0.0's own
            # Multiprocessing hangs there (carpool.puffer.Multiprocessing fixes it).
            vecenv.reset(seed=seed)
            lengths = []
            for _ in range(10):
                *_, infos = vecenv.step(np.zeros((4, 1), np.float32))
                lengths += [i["episode_length"] for i in infos]
            assert lengths == [5] * 8  # zero steering stays in the lane: every episode is truncated at 5
    finally:
        vecenv.close()


@pytest.mark.timeout(60)
def test_orphaned_multiprocessing_workers_exit():
    # A process that builds a Multiprocessing vector env and dies without closing it.
    code = (
        "import os, carpool.puffer as p; v = p.make_vecenv(4, 2); v.reset(seed=0); "
        "print(' '.join(str(q.pid) for q in v.processes), flush=True); os._exit(0)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    pids = [int(x) for x in out.stdout.split()]
    assert len(pids) == 2
    deadline = time.monotonic() + 20
    alive = pids
    while alive and time.monotonic() < deadline:
        time.sleep(0.2)
        alive = [q for q in pids if os.path.exists(f"/proc/{q}") and "Z" not in _proc_state(q)]
    assert not alive, f"workers {alive} outlived their owner"


def _proc_state(pid: int) -> str:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0]
    except OSError:
        return "Z"


def test_bad_input_raises_carpool_errors():
    env = CarpoolPufferEnv(4, num_threads=1)
    with pytest.raises(carpool.StateError, match="reset"):
        env.step(np.zeros((4, 1), np.float32))
    env.reset(seed=0)
    with pytest.raises(carpool.InputError, match="shape"):
        env.step(np.zeros((3, 1), np.float32))
    with pytest.raises(carpool.InputTypeError, match="float"):
        env.step(np.zeros((4, 1), np.int32))
    with pytest.raises(carpool.InputError):
        env.step(np.full((4, 1), np.nan, np.float32))
    with pytest.raises(carpool.InputError, match="contiguous"):
        env.step(np.zeros((4, 2), np.float64)[:, :1])
    with pytest.raises(carpool.InputTypeError):
        env.reset(seed="zero")
    env.close()
    env.close()  # idempotent
    with pytest.raises(carpool.ClosedError):
        env.reset()

    with pytest.raises(carpool.ConfigError, match="disabled"):
        CarpoolPufferEnv(4, autoreset_mode="disabled")
    with pytest.raises(carpool.ConfigError, match="nonsense"):
        CarpoolPufferEnv(4, nonsense=1)
    with pytest.raises(carpool.InputError, match="seed_offset"):
        CarpoolPufferEnv(4, seed=1, seed_offset=2)
    with pytest.raises(carpool.InputTypeError, match="seed_offset"):
        CarpoolPufferEnv(4, seed_offset=1.5)
    good = {
        "observations": np.zeros((4, 10), np.float32),
        "rewards": np.zeros(4, np.float32),
        "terminals": np.zeros(4, np.bool_),
        "truncations": np.zeros(4, np.bool_),
        "masks": np.ones(4, np.bool_),
        "actions": np.zeros((4, 1), np.float32),
    }
    with pytest.raises(carpool.InputError, match="masks"):
        CarpoolPufferEnv(4, buf={k: v for k, v in good.items() if k != "masks"})
    with pytest.raises(carpool.InputTypeError, match="rewards"):
        CarpoolPufferEnv(4, buf={**good, "rewards": np.zeros(4, np.float64)})
    with pytest.raises(carpool.InputError, match="observations"):
        CarpoolPufferEnv(4, buf={**good, "observations": np.zeros((4, 9), np.float32)})
    with pytest.raises(carpool.InputError, match="writeable"):
        ro = good["terminals"].copy()
        ro.flags.writeable = False
        CarpoolPufferEnv(4, buf={**good, "terminals": ro})

    with pytest.raises(carpool.ConfigError, match="multiple"):
        make_vecenv(5, 2)
    with pytest.raises(carpool.ConfigError, match="backend"):
        make_vecenv(4, 2, backend="ray")
    with pytest.raises(carpool.ConfigError, match="num_workers"):
        make_vecenv(4, 2, backend="native")
    with pytest.raises(carpool.ConfigError, match="seed"):
        puffer.env_creators(4, 2, seed=1)
    with pytest.raises(carpool.ConfigError, match="unknown"):
        puffer.train_config(no_such_key=1)
    with pytest.raises(carpool.ConfigError, match="hidden"):
        puffer.mlp_policy(CarpoolPufferEnv(1, num_threads=1), hidden=())


def test_missing_pufferlib_raises_a_carpool_error(monkeypatch):
    for name in [m for m in sys.modules if m == "carpool.puffer" or m.startswith("carpool.puffer.")]:
        monkeypatch.delitem(sys.modules, name)
    monkeypatch.setitem(sys.modules, "pufferlib", None)  # `import pufferlib` now raises ImportError
    with pytest.raises(carpool.CarpoolError, match=r"install_pufferlib\.sh") as info:
        importlib.import_module("carpool.puffer")
    assert isinstance(info.value, ImportError)
    assert type(info.value).__name__ == "PufferLibMissingError"


def test_import_leaves_no_symlink_and_no_warning_filter(tmp_path):
    code = (
        "import os, warnings, carpool; before = list(warnings.filters); import carpool.puffer; "
        "assert not os.path.lexists('resources'), os.listdir('.'); "
        "assert list(warnings.filters) == before, 'warning filters changed'; print('ok')"
    )
    out = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "ok" and "Gym has been unmaintained" not in out.stderr


@pytest.mark.timeout(120)
def test_pufferlib_trainer_trains_on_it_and_logs_the_episode_infos(tmp_path):
    torch = pytest.importorskip("torch")
    handler = signal.getsignal(signal.SIGINT)
    pufferl = puffer.import_pufferl()
    assert signal.getsignal(signal.SIGINT) is handler  # pufferl's import sets os._exit(0) on SIGINT
    assert not any(f[0] == "error" and f[2] is RuntimeWarning for f in warnings.filters)

    torch.set_num_threads(1)
    vecenv = make_vecenv(16, config="carpool/LaneKeeping-v0", num_threads=1, max_episode_steps=10)
    policy = puffer.mlp_policy(vecenv)
    # SB3's MlpPolicy with net_arch=[64, 64] on 10 observations, 1 action: 9859 parameters.
    assert sum(p.numel() for p in policy.parameters()) == 9859
    config = puffer.train_config(
        total_timesteps=16 * 16,  # one epoch: train() then logs (it logs at the end or every 0.25 s)
        bptt_horizon=16,
        minibatch_size=128,
        update_epochs=1,
        data_dir=str(tmp_path),
        seed=0,
    )
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # autocast(device_type="cuda") without CUDA
        trainer = pufferl.PuffeRL(config, vecenv, policy)
        try:
            before = [p.detach().clone() for p in policy.parameters()]
            stats = trainer.evaluate()
            lengths = list(stats["episode_length"])
            returns = list(stats["episode_return"])
            assert len(lengths) == len(returns) >= 16 and 1 <= min(lengths) and max(lengths) <= 10
            logs = trainer.train()
            assert trainer.global_step == 16 * 16
            assert any(not torch.equal(a, b) for a, b in zip(before, policy.parameters(), strict=True))
            assert logs is not None
            assert logs["environment/episode_length"] == pytest.approx(np.mean(lengths))
            assert logs["environment/episode_return"] == pytest.approx(np.mean(returns))
        finally:
            trainer.utilization.stop()
            vecenv.close()
    assert not os.path.lexists("resources")


@pytest.mark.parametrize("mode", MODES)
def test_privileged_params_buffers_follow_the_episodes(mode):
    """``privileged=True``: ``params`` float32 (n, P) is every env's current parameters
    after each reset and step (a new episode's from the step that starts it), and in
    same_step mode ``final_params`` holds the ended episodes' rows; get_param_array reads
    them on demand either way."""
    n = 6
    kw = dict(config="carpool/LaneKeepingHard-v0", num_threads=1, autoreset_mode=mode, **SHORT)
    env = CarpoolPufferEnv(n, privileged=True, **kw)
    ref = carpool.VectorEnv(n, info_keys=("params",), **{k: v for k, v in kw.items() if k != "config"},
                            config="carpool/LaneKeepingHard-v0")
    names = env.param_names
    assert names == list(carpool.PARAM_NAMES)

    def as_array(params):
        return np.stack([np.asarray(params[k], np.float64) for k in names], axis=1).astype(np.float32)

    env.reset(seed=5)
    _, rinfo = ref.reset(seed=5)
    assert env.params.dtype == np.float32 and env.params.shape == (n, len(names))
    np.testing.assert_array_equal(env.params, as_array(rinfo["params"]))
    assert (env.final_params is not None) == (mode == "same_step")
    rng = np.random.default_rng(5)
    ended = 0
    for _ in range(80):
        a = _actions(rng, n)
        before = env.params.copy()
        _, _, te, tr, _ = env.step(a)
        *_, rinfo = ref.step(a)
        np.testing.assert_array_equal(env.params, as_array(rinfo["params"]))
        np.testing.assert_array_equal(env.get_param_array(), env.params)
        done = te | tr
        ended += int(done.sum())
        if mode == "same_step" and done.any():
            np.testing.assert_array_equal(env.final_params[done], before[done])
            np.testing.assert_array_equal(env.final_params[done], as_array(rinfo["final_info"]["params"])[done])
    assert ended > n
    plain = CarpoolPufferEnv(2, **kw)
    assert plain.params is None and plain.final_params is None
    plain.reset(seed=1)
    assert plain.get_param_array().shape == (2, len(names))
    with pytest.raises(carpool.InputTypeError, match="float32"):
        plain.get_param_array(np.zeros((2, len(names))))
    with pytest.raises(carpool.InputTypeError, match="privileged"):
        CarpoolPufferEnv(2, privileged="yes")
    for e in (env, ref, plain):
        e.close()
