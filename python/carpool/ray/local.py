"""A multi-node Ray cluster on one machine, on loopback only (tests, benches, trying things).

:func:`local_cluster` starts ``ray.cluster_utils.Cluster`` with a head that has no
CPUs (so nothing runs on it) and ``num_workers`` worker nodes, every node on
127.0.0.1, the dashboard off and Ray's temporary files in a scratch folder; it
connects the driver, and shuts everything down when the ``with`` block ends, even on
an error.

``RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER=0`` is set for this process and the nodes it
starts: without it, Ray swaps 127.0.0.1 for the machine's external address and
listens there. Set it before ``import ray`` where you can; :func:`loopback_env` does.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
from collections.abc import Iterator
from typing import Any

_LOOPBACK = "127.0.0.1"


def loopback_env() -> None:
    """Makes Ray keep to 127.0.0.1 in this process and the ones it starts."""
    os.environ["RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"] = "0"
    import sys

    consts = sys.modules.get("ray._private.ray_constants")
    if consts is not None:
        # Ray read the variable at import; correct the value it keeps (children
        # read the environment variable set above).
        setattr(consts, "ENABLE_RAY_CLUSTER", False)  # noqa: B010 -- the module is Ray's private one


def _scratch_dir(temp_dir: str | None) -> tuple[str, bool]:
    if temp_dir is not None:
        os.makedirs(temp_dir, exist_ok=True)
        return temp_dir, False
    # Short path: Ray's unix sockets live below it (107-byte limit).
    return tempfile.mkdtemp(prefix="carpool-ray-", dir="/tmp"), True


@contextlib.contextmanager
def local_ray(num_cpus: int = 2, temp_dir: str | None = None, **init_kwargs: Any) -> Iterator[dict[str, Any]]:
    """``ray.init`` of a single local node on 127.0.0.1, dashboard off; shut down on exit."""
    loopback_env()
    import ray

    tmp, owned = _scratch_dir(temp_dir)
    try:
        ctx = ray.init(
            num_cpus=num_cpus,
            include_dashboard=False,
            _temp_dir=tmp,
            _node_ip_address=_LOOPBACK,
            **init_kwargs,
        )
        yield {"address": ctx.address_info.get("gcs_address"), "temp_dir": tmp}
    finally:
        ray.shutdown()
        if owned:
            shutil.rmtree(tmp, ignore_errors=True)


@contextlib.contextmanager
def local_cluster(
    num_workers: int = 2,
    cpus_per_worker: int = 1,
    temp_dir: str | None = None,
    object_store_memory: int = 150 * 1024**2,
    connect: bool = True,
    **init_kwargs: Any,
) -> Iterator[Any]:
    """A head with no CPUs plus ``num_workers`` worker nodes, all on 127.0.0.1.

    Yields the ``ray.cluster_utils.Cluster`` (``.address`` to connect from elsewhere);
    with ``connect`` the driver is connected (``ray.init(address=...)``). Everything
    is shut down on exit.
    """
    loopback_env()
    import ray
    from ray.cluster_utils import Cluster

    tmp, owned = _scratch_dir(temp_dir)
    common = {
        "node_ip_address": _LOOPBACK,
        "include_dashboard": False,
        "dashboard_host": _LOOPBACK,
        "object_store_memory": object_store_memory,
    }
    cluster = None
    # The Cluster helper writes its address file under Ray's default temp dir
    # (RAY_TMPDIR, else /tmp/ray): point that at the scratch folder too.
    old_tmpdir = os.environ.get("RAY_TMPDIR")
    os.environ["RAY_TMPDIR"] = tmp
    try:
        cluster = Cluster(
            initialize_head=True,
            head_node_args={**common, "num_cpus": 0, "temp_dir": os.path.join(tmp, "ray")},
        )
        for _ in range(num_workers):
            cluster.add_node(**common, num_cpus=cpus_per_worker)
        cluster.wait_for_nodes()
        if connect:
            ray.init(address=cluster.address, _node_ip_address=_LOOPBACK, **init_kwargs)
        yield cluster
    finally:
        ray.shutdown()
        if cluster is not None:
            cluster.shutdown()
        if old_tmpdir is None:
            os.environ.pop("RAY_TMPDIR", None)
        else:
            os.environ["RAY_TMPDIR"] = old_tmpdir
        if owned:
            shutil.rmtree(tmp, ignore_errors=True)
