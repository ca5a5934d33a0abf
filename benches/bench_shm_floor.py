"""The floor under carpool's shared-memory round trip: a bare iceoryx2 request/reply
with the same transport (publish-subscribe of 64-byte blocks plus a notify per message,
iceoryx2 0.10's Python bindings) and the same sizes as a carpool step at N envs, but
no carpool code: the echo side replies at once with an uninitialized sample.

    .venv/bin/python benches/bench_shm_floor.py [--num-envs 1] [--steps 5000] [--spin-us 0]

Prints one JSON line: median and p99 round trip, µs. ``benches/bench_shm.py`` runs it
beside carpool's clients (``--floor``). Both sides are Python, as the Python client of
``carpool.shm`` is; ``carpool-shm-tool floor`` is the same from Rust. With ``--spin-us`` both sides
poll for the next message that long before they block on the event, as
``carpool serve --spin-us`` and ``carpool.shm.connect(spin_us=)`` do.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import time
from typing import Any

import iceoryx2 as iox2
import numpy as np

from carpool import _shm_layout as L

iox2.set_log_level_from_env_or(iox2.LogLevel.Error)

OBS_DIM = 10  # the default task's observation


def blocks(num_envs: int) -> tuple[int, int]:
    """Blocks of a step request (the actions) and of its reply (obs, reward, flags)."""
    request = math.ceil(4 * num_envs / L.ALIGN)
    reply = math.ceil((4 * num_envs * OBS_DIM + 4 * num_envs + 3 * num_envs) / L.ALIGN)
    return max(request, 1), max(reply, 1)


class Side:
    """One side of the echo: publishes on `send`, receives on `recv`, notifies `wake`,
    waits on `wait`."""

    def __init__(self, name: str, send: str, recv: str, wake: str, wait: str, max_blocks: int, spin_s: float) -> None:
        self.node = (
            iox2.NodeBuilder.new().signal_handling_mode(iox2.SignalHandlingMode.Disabled).create(iox2.ServiceType.Ipc)
        )

        def pubsub(topic: str) -> Any:
            return (
                self.node.service_builder(iox2.ServiceName.new(f"{name}/{topic}"))
                .publish_subscribe(iox2.Slice[L.Block64])
                .open_or_create()
            )

        def event(topic: str) -> Any:
            return self.node.service_builder(iox2.ServiceName.new(f"{name}/{topic}")).event().open_or_create()

        self.services = (pubsub(send), pubsub(recv), event(wake), event(wait))
        self.pub = self.services[0].publisher_builder().initial_max_slice_len(max_blocks).create()
        self.sub = self.services[1].subscriber_builder().create()
        self.notifier = self.services[2].notifier_builder().create()
        self.listener = self.services[3].listener_builder().create()
        self.spin_s = spin_s

    def send(self, nblocks: int) -> None:
        self.pub.loan_slice_uninit(nblocks).assume_init().send()
        self.notifier.notify()

    def receive(self, timeout_s: float) -> bool:
        deadline = time.perf_counter() + timeout_s
        while True:
            s = self.sub.receive()
            if s is not None:
                s.delete()
                return True
            if self.spin_s > 0:
                t_end = time.perf_counter() + self.spin_s
                while time.perf_counter() < t_end and not self.sub.has_samples():
                    pass
                if self.sub.has_samples():
                    continue
            left = deadline - time.perf_counter()
            if left <= 0:
                return False
            self.listener.timed_wait(iox2.Duration.from_secs_f64(min(left, 0.05)))


def echo(name: str, num_envs: int, spin_s: float, steps: int) -> None:
    req, rep = blocks(num_envs)
    side = Side(name, "reply", "request", "to-client", "to-server", rep, spin_s)
    print("ready", flush=True)
    for _ in range(steps):
        if not side.receive(10.0):
            return
        side.send(rep)


def measure(num_envs: int, steps: int, spin_us: float) -> dict[str, float]:
    name = f"carpool-floor/{os.getpid()}/{num_envs}"
    req, rep = blocks(num_envs)
    warmup = max(10, steps // 10)
    server = subprocess.Popen(
        [sys.executable, __file__, "--echo", name, "--num-envs", str(num_envs), "--spin-us", str(spin_us),
         "--steps", str(steps + warmup)],
        stdout=subprocess.PIPE, text=True,
    )
    try:
        assert server.stdout is not None
        if server.stdout.readline().strip() != "ready":
            raise RuntimeError("echo side did not start")
        side = Side(name, "request", "reply", "to-server", "to-client", req, spin_us * 1e-6)
        time.sleep(0.2)  # the echo side's subscriber is connected
        lat = []
        for k in range(steps + warmup):
            t = time.perf_counter()
            side.send(req)
            if not side.receive(10.0):
                raise RuntimeError(f"no echo to message {k}")
            if k >= warmup:
                lat.append(time.perf_counter() - t)
        a = np.asarray(lat) * 1e6
        return {"client": "iceoryx2-floor-python", "num_envs": num_envs, "median_us": float(np.median(a)),
                "p99_us": float(np.percentile(a, 99)), "request_blocks": req, "reply_blocks": rep}
    finally:
        server.wait(10)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--num-envs", type=int, default=1)
    ap.add_argument("--steps", type=int, default=5000)
    ap.add_argument("--spin-us", type=float, default=0.0)
    ap.add_argument("--echo", metavar="SERVICE", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.echo:
        echo(args.echo, args.num_envs, args.spin_us * 1e-6, args.steps)
        return
    print(json.dumps(measure(args.num_envs, args.steps, args.spin_us)))


if __name__ == "__main__":
    main()
