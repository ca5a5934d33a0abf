"""The privileged information over shared memory: each env's drawn parameters from a
``carpool serve`` session (``get_params()``, ``info_keys=["params"]``) and through the SB3
adapter on top of it (``get_param_array``, ``terminal_params``), the same bits as in
process."""

from __future__ import annotations

import numpy as np
import pytest

import carpool

HARD = "carpool/LaneKeepingHard-v0"


def _array(params: dict, names: list[str]) -> np.ndarray:
    return np.stack([np.asarray(params[k], np.float64) for k in names], axis=1)


@pytest.mark.timeout(60)
def test_params_over_shm_equal_in_process(serve, connect, reference) -> None:
    n = 5
    srv = serve(n, "--config", HARD, "--autoreset", "same_step", tag="params")
    remote = connect(srv.service, info_keys=["params"])
    local = reference(n, config=HARD, autoreset_mode="same_step", info_keys=["params"])
    names = local.param_names
    assert remote.param_names == names
    _, ri = remote.reset(seed=7)
    _, li = local.reset(seed=7)
    np.testing.assert_array_equal(_array(ri["params"], names), _array(li["params"], names))
    rng = np.random.default_rng(7)
    ended = 0
    for _ in range(60):
        a = rng.uniform(-1, 1, size=(n, 1)).astype(np.float32)
        *_, te, tr, ri = remote.step(a)
        *_, li = local.step(a)
        for k in names:
            np.testing.assert_array_equal(remote.get_params()[k], local.get_params()[k], err_msg=k)
            np.testing.assert_array_equal(ri["params"][k], li["params"][k], err_msg=k)
        done = te | tr
        if done.any():
            ended += int(done.sum())
            for k in names:  # the ended episodes' parameters, beside final_obs
                np.testing.assert_array_equal(ri["final_info"]["params"][k], li["final_info"]["params"][k])
            assert ri["final_info"]["_params"].tolist() == done.tolist()
    assert ended >= n


@pytest.mark.timeout(60)
def test_sb3_param_array_over_shm(serve, connect) -> None:
    sb3 = pytest.importorskip("carpool.sb3")
    n = 4
    srv = serve(n, "--config", HARD, "--autoreset", "same_step", tag="sb3params")
    venv = sb3.CarpoolVecEnv(connect(srv.service), terminal_params=True)
    ref = sb3.CarpoolVecEnv(n, config=HARD, num_threads=1, terminal_params=True)
    venv.seed(3)
    ref.seed(3)
    venv.reset()
    ref.reset()
    p = venv.get_param_array()
    assert p.dtype == np.float32 and p.shape == (n, len(carpool.PARAM_NAMES))
    np.testing.assert_array_equal(p, ref.get_param_array())
    ended = 0
    rng = np.random.default_rng(3)
    for _ in range(60):
        a = rng.uniform(-1, 1, size=(n, 1)).astype(np.float32)
        _, _, dones, infos = venv.step(a)
        _, _, rdones, rinfos = ref.step(a)
        assert dones.tolist() == rdones.tolist()
        np.testing.assert_array_equal(venv.get_param_array(), ref.get_param_array())
        for i in np.flatnonzero(dones):
            ended += 1
            np.testing.assert_array_equal(infos[i]["terminal_params"], rinfos[i]["terminal_params"])
    assert ended >= n
    ref.close()
