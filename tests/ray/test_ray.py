"""carpool.ray.RolloutFleet on a three-node Ray cluster on this machine.

One module-scoped cluster (``carpool.ray.local.local_cluster``: a head with no
CPUs plus two one-CPU worker nodes, every node on 127.0.0.1, the dashboard off,
Ray's files in a scratch folder) serves every test, and is shut down at the end
even when a test fails. Checked here: the fleet gives the same bits as one
``VectorEnv`` of all its envs (whatever the placement), both ways of driving it,
and both fault modes.
"""

from __future__ import annotations

import os

os.environ["RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"] = "0"  # before Ray is imported

import time

import numpy as np
import pytest

ray = pytest.importorskip("ray")

import carpool  # noqa: E402
from carpool.ray import ActorFailedError, ConstantPolicy, LinearPolicy, RolloutFleet  # noqa: E402
from carpool.ray.local import local_cluster  # noqa: E402

# Every test here starts or uses a local Ray cluster (tens of seconds): `make test-fast`
# skips them, `make test` runs them.
pytestmark = [pytest.mark.timeout(180), pytest.mark.slow]

SHORT = {"max_episode_steps": 25}


@pytest.fixture(scope="module")
def cluster():
    with local_cluster(num_workers=2, cpus_per_worker=1, log_to_driver=False) as c:
        yield c


def actions(rng: np.random.Generator, n: int) -> np.ndarray:
    return rng.uniform(-1.0, 1.0, size=(n, 1)).astype(np.float32)


def assert_same(a: tuple, b: tuple, what: str) -> None:
    for x, y, name in zip(a, b, ("obs", "rewards", "terminations", "truncations")):
        assert np.array_equal(x, y), f"{what}: {name} differ"


def policy_for(fleet: RolloutFleet) -> LinearPolicy:
    w = np.zeros((len(fleet.obs_names), 1), np.float32)
    w[fleet.obs_names.index("e_y_m"), 0] = -0.3
    w[fleet.obs_names.index("e_psi_rad"), 0] = -1.0
    return LinearPolicy(w)


def test_fleet_spans_nodes_on_loopback(cluster):
    with RolloutFleet(2, 4, seed=0) as fleet:
        d = fleet.describe()
        assert {x["node_ip"] for x in d} == {"127.0.0.1"}
        assert len({x["node_id"] for x in d}) == 2, "SPREAD should put one actor on each worker node"
        # Each actor gets one CPU from Ray: its engine pool has one thread.
        assert [x["num_threads"] for x in d] == [1, 1]
        assert [x["env_indices"] for x in d] == [range(0, 4), range(4, 8)]
        assert fleet.num_envs == 8
        assert fleet.action_space.shape == (8, 1)
    for node in ray.nodes():
        assert node["NodeManagerAddress"] == "127.0.0.1"


def test_same_bits_as_one_vector_env(cluster):
    """2 x 8 envs with seed s == one VectorEnv(16, seed=s), autoresets included."""
    seed = 1234
    ref = carpool.VectorEnv(16, seed=seed, num_threads=1, **SHORT)
    with RolloutFleet(2, 8, seed=seed, **SHORT) as fleet:
        obs, _ = fleet.reset()
        r_obs, _ = ref.reset()
        assert np.array_equal(obs, r_obs)
        rng = np.random.default_rng(5)
        dones = 0
        for t in range(60):
            a = actions(rng, 16)
            got = fleet.step(a)
            want = ref.step(a)
            assert_same(got[:4], want[:4], f"step {t}")
            dones += int(np.sum(got[2] | got[3]))
        assert dones > 16, "the test should cover autoresets"
        # Explicit int seed, seed lists and masked resets agree as well.
        assert np.array_equal(fleet.reset(seed=99)[0], ref.reset(seed=99)[0])
        seeds = list(range(100, 116))
        assert np.array_equal(fleet.reset(seed=seeds)[0], ref.reset(seed=seeds)[0])
        mask = np.zeros(16, np.bool_)
        mask[[1, 9, 10]] = True
        assert np.array_equal(
            fleet.reset(options={"reset_mask": mask})[0], ref.reset(options={"reset_mask": mask})[0]
        )
        for t in range(10):
            a = actions(rng, 16)
            assert_same(fleet.step(a)[:4], ref.step(a)[:4], f"after resets, step {t}")
        assert fleet.faults == []
    ref.close()


def test_sample_and_pipelined_batches_match_stepping(cluster):
    """k steps of a policy inside the actors == stepping one VectorEnv with it;
    iter_samples (next batch in flight while one is consumed) continues seamlessly."""
    seed = 77
    ref = carpool.VectorEnv(8, seed=seed, num_threads=1, **SHORT)
    with RolloutFleet(2, 4, seed=seed, **SHORT) as fleet:
        pol = policy_for(fleet)
        obs0, _ = fleet.reset()
        r_obs, _ = ref.reset()
        batches = list(fleet.iter_samples(pol, num_steps=15, num_batches=3))
        assert len(batches) == 3
        obs = r_obs
        for b, ro in enumerate(batches):
            assert ro.obs.shape == (15, 8, len(fleet.obs_names))
            assert ro.num_env_steps == 15 * 8
            assert not ro.fault_reset.any()
            for t in range(15):
                assert np.array_equal(ro.obs[t], obs), f"batch {b} step {t}: obs"
                a = pol(obs)
                assert np.array_equal(ro.actions[t], a)
                obs, rew, term, trunc, _ = ref.step(a)
                assert np.array_equal(ro.rewards[t], rew)
                assert np.array_equal(ro.terminations[t], term)
                assert np.array_equal(ro.truncations[t], trunc)
            assert np.array_equal(ro.last_obs, obs)
        # Step mode continues from where the samples left off.
        a = np.full((8, 1), 0.1, np.float32)
        assert_same(fleet.step(a)[:4], ref.step(a)[:4], "step after samples")
        ro = fleet.sample(ConstantPolicy([0.0]), num_steps=2)
        assert np.all(ro.actions == 0.0)
    ref.close()


def test_bad_actions_are_refused_before_any_actor_steps(cluster):
    with RolloutFleet(2, 2, seed=0) as fleet:
        with pytest.raises(RuntimeError, match="reset"):
            fleet.step(np.zeros((4, 1), np.float32))
        fleet.reset()
        with pytest.raises(ValueError, match=r"shape \(4, 1\)"):
            fleet.step(np.zeros((3, 1), np.float32))
        with pytest.raises(TypeError, match="float"):
            fleet.step(np.zeros((4, 1), np.int64))
        bad = np.zeros((4, 1), np.float32)
        bad[3] = np.nan
        with pytest.raises(ValueError, match="finite"):
            fleet.step(bad)
        fleet.step(np.zeros((4, 1), np.float32))  # still usable
    with pytest.raises(ValueError, match="on_actor_failure"):
        RolloutFleet(1, 1, on_actor_failure="ignore")


def _wait_restarted(fleet: RolloutFleet, j: int, old_pid: int, timeout_s: float = 60.0) -> None:
    """Waits until Ray has restarted actor j (a new pid answers)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            info = ray.get(fleet.actors[j].describe.remote(), timeout=10)
            if info["pid"] != old_pid:
                return
        except (ray.exceptions.RayActorError, ray.exceptions.GetTimeoutError):
            pass
        time.sleep(0.2)
    raise AssertionError(f"actor {j} was not restarted within {timeout_s} s")


def _crash(fleet: RolloutFleet, j: int) -> None:
    """Ends actor j's process (os._exit inside it) and waits until Ray has seen it."""
    with pytest.raises(ray.exceptions.RayActorError):
        ray.get(fleet.actors[j].crash.remote(), timeout=60)


def test_restart_mode_resets_the_dead_actors_envs(cluster):
    seed = 5
    ref = carpool.VectorEnv(8, seed=seed, num_threads=1, **SHORT)
    with RolloutFleet(2, 4, seed=seed, on_actor_failure="restart", max_restarts=2, **SHORT) as fleet:
        obs, _ = fleet.reset()
        ref.reset()
        rng = np.random.default_rng(0)
        for _ in range(3):
            a = actions(rng, 8)
            last = fleet.step(a)[0]
            ref.step(a)
        old_pid = fleet.describe()[1]["pid"]

        # 1) ray.kill with restarts allowed: Ray brings the actor back un-reset.
        ray.kill(fleet.actors[1], no_restart=False)
        _wait_restarted(fleet, 1, old_pid)
        a = actions(rng, 8)
        obs, rew, term, trunc, infos = fleet.step(a)
        want = ref.step(a)
        np.testing.assert_array_equal(infos["fault_reset"], [False] * 4 + [True] * 4)
        np.testing.assert_array_equal(infos["_fault_reset"], infos["fault_reset"])
        assert len(fleet.faults) == 1
        ev = fleet.faults[0]
        assert (ev.actor_index, ev.env_indices, ev.restarted) == (1, range(4, 8), True)
        assert ev.old_pid == old_pid and ev.new_pid != old_pid
        # The untouched actor's envs went on exactly as before.
        assert_same(
            (obs[:4], rew[:4], term[:4], trunc[:4]), tuple(x[:4] for x in want[:4]), "healthy actor"
        )
        # NEXT_STEP: the dead actor's episodes end here (truncated, last observation) ...
        assert np.array_equal(obs[4:], last[4:]) and trunc[4:].all() and not term[4:].any()
        assert np.all(rew[4:] == 0)
        # ... and the next step is their reset transition, from the fault's reset seed.
        obs2, rew2, term2, trunc2, infos2 = fleet.step(actions(rng, 8))
        fresh = carpool.VectorEnv(4, seed=ev.reset_seed, env_index_offset=4, num_threads=1, **SHORT)
        assert np.array_equal(obs2[4:], fresh.reset()[0])
        assert np.all(rew2[4:] == 0) and not (term2[4:] | trunc2[4:]).any()
        assert "fault_reset" not in infos2
        fresh.close()

        # 2) A crash in the middle of a pipelined sample (os._exit in the actor).
        fleet.set_policy(policy_for(fleet))
        h = fleet.sample_async(None, num_steps=5)
        fleet.actors[0].crash.remote()
        h2 = fleet.sample_async(None, num_steps=5)  # queued behind the crash: fails too
        ro = fleet.sample_wait(h)
        ro2 = fleet.sample_wait(h2)
        hit = ro.fault_reset if ro.fault_reset.any() else ro2.fault_reset
        np.testing.assert_array_equal(hit, [True] * 4 + [False] * 4)
        assert len(fleet.faults) == 2 and fleet.faults[1].env_indices == range(0, 4)
        assert ro.obs.shape == ro2.obs.shape == (5, 8, len(fleet.obs_names))
        fleet.step(np.zeros((8, 1), np.float32))  # the fleet goes on
    ref.close()


def test_raise_mode_names_the_actor_and_its_envs(cluster):
    with RolloutFleet(2, 4, seed=0, on_actor_failure="raise") as fleet:
        fleet.reset()
        _crash(fleet, 1)
        with pytest.raises(ActorFailedError, match=r"actor 1 .*envs 4\.\.7 of 8") as err:
            fleet.step(np.zeros((8, 1), np.float32))
        assert err.value.actor_index == 1
        assert err.value.env_indices == range(4, 8)
        assert isinstance(err.value.cause, ray.exceptions.RayActorError)
        assert "on_actor_failure='raise'" in str(err.value)


def test_restart_mode_raises_once_restarts_are_used_up(cluster):
    with RolloutFleet(1, 2, seed=0, on_actor_failure="restart", max_restarts=1) as fleet:
        fleet.reset()
        zeros = np.zeros((2, 1), np.float32)
        _crash(fleet, 0)
        infos = fleet.step(zeros)[4]
        assert infos["fault_reset"].all() and len(fleet.faults) == 1
        fleet.step(zeros)  # the reset transition (NEXT_STEP): served by the fleet itself
        _crash(fleet, 0)
        with pytest.raises(ActorFailedError, match=r"actor 0 .*envs 0\.\.1 of 2.*max_restarts=1"):
            fleet.step(zeros)
