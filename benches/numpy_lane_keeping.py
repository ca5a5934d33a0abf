#!/usr/bin/env python3
"""The lane-keeping task of carpool written in plain numpy: the baseline a user would
otherwise write, vectorized over envs.

It implements the same task as the Rust `LaneKeeping` with its default config
(`configs/tasks/lane_keeping.toml`):

* physics: the nonlinear dynamic bicycle model with linear tires (`docs/equations.md` §3) and
  the low-speed blend towards the kinematic model, classic RK4, 5 sub-steps of 0.01 s
  per 0.05 s control period, steering held over the period;
* roads: a pool of 16 random open roads of 1500 m (straights and arcs joined by
  clothoids, radius >= 60 m), stored as the same piecewise-arc table (samples every
  <= 0.5 m, each interval an exact arc of the mean curvature), and the same projection:
  a walk of at most 16 intervals from the env's cursor, the closed-form local projection
  onto the interval's arc, and a global nearest-sample fallback;
* observation: e_y, e_psi, Vy, r, steer, speed, road curvature 0/10/20/40 m ahead;
* reward: -(e_y/half lane)^2 - e_psi^2 - (d steer/max steer)^2 + progress/nominal - 50
  once on leaving the lane; terminated off lane (or on a numerical failure), truncated at
  the road's end or after 1000 steps; Gymnasium next-step autoreset;
* resets: random road, start arc length, e_y0 in +-0.5 m, e_psi0 in +-0.05 rad, and the
  four randomized parameters (Calpha_f, Calpha_r: x U(0.7, 1.3); m: x U(0.8, 1.25);
  Iz: scaled with m, x U(0.9, 1.1)).

The random roads and draws come from numpy's generator, not carpool's per-env streams,
so the numbers differ from the engine's, but the work per step is the same.

Usage:
    python benches/numpy_lane_keeping.py --selftest
    python benches/numpy_lane_keeping.py --check     # against target/release/carpool
    python benches/numpy_lane_keeping.py --bench 1,64,1024 [--min-seconds 1] [--min-steps 20] [--json]
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from dataclasses import dataclass

import numpy as np

# --- the default task (configs/tasks/lane_keeping.toml) -------------------------------

DT_S = 0.05
SUBSTEPS = 5
MAX_EPISODE_STEPS = 1000
SPEED_MPS = 20.0
BLEND_SPEED_MPS = 3.0
RELAXATION_S = 0.05
VX_FLOOR_MPS = 1e-3
MAX_SPEED_MPS = 40.0
LANE_WIDTH_M = 3.5
DS_M = 0.5
PREVIEW_M = (0.0, 10.0, 20.0, 40.0)
INIT_LATERAL_M = 0.5
INIT_HEADING_RAD = 0.05
W_LATERAL, W_HEADING, W_STEER_RATE, W_PROGRESS, OFF_LANE_PENALTY = 1.0, 1.0, 1.0, 1.0, 50.0
ABSURD = 1e3

# Road generator (`RoadConfig::default()`).
ROAD_POOL = 16
ROAD_LENGTH_M = 1500.0
KAPPA_MAX = 1.0 / 60.0
KAPPA_RATE_MAX = 1.0 / (60.0 * 40.0)
SEG_MIN_M, SEG_MAX_M = 30.0, 150.0
STRAIGHT_P = 0.3

# Projection (carpool-env road/table.rs).
MAX_WALK_STEPS = 16
FALLBACK_LATERAL_LANES = 2.0
TINY_CURVATURE = 1e-9

# The sedan preset (configs/vehicles/sedan.toml).
SEDAN = dict(m=1573.0, iz=2873.0, lf=1.10, lr=1.58, cf=160000.0, cr=160000.0, max_steer=0.61)

# The bench's steering command (crates/carpool-cli/src/bench.rs): env i steers
# STEER_AMPLITUDE * sin(STEER_PHASE * i) of full lock at every step.
STEER_AMPLITUDE = 0.02
STEER_PHASE = 0.37


def wrap_angle(a):
    """Wraps to (-pi, pi]."""
    r = a - 2 * np.pi * np.floor((a + np.pi) / (2 * np.pi))
    return np.where(r <= -np.pi, r + 2 * np.pi, r)


# --- roads ----------------------------------------------------------------------------


def generate_pieces(rng: np.random.Generator, length_m=ROAD_LENGTH_M):
    """Random curvature profile: (length, kappa_start, kappa_end) pieces, as
    carpool-env's road/generate.rs."""
    pieces = []
    total = 0.0
    kappa = 0.0

    def push(length, k0, k1):
        nonlocal total
        remaining = length_m - total
        if length >= remaining:
            pieces.append((remaining, k0, k0 + (k1 - k0) * remaining / length))
            total = length_m
            return False
        pieces.append((length, k0, k1))
        total += length
        return True

    while True:
        if not push(rng.uniform(SEG_MIN_M, SEG_MAX_M), kappa, kappa):
            break
        target = 0.0 if rng.random() < STRAIGHT_P else rng.uniform(-KAPPA_MAX, KAPPA_MAX)
        if target != kappa:
            rate = KAPPA_RATE_MAX * rng.uniform(0.5, 1.0)
            if not push(abs(target - kappa) / rate, kappa, target):
                break
            kappa = target
    return pieces


def sinc(h):
    h = np.asarray(h, dtype=float)
    small = np.abs(h) < 1e-4
    safe = np.where(small, 1.0, h)
    return np.where(small, 1.0 - h * h / 6.0 + h**4 / 120.0, np.sin(safe) / safe)


@dataclass
class Road:
    """One road table: n + 1 samples at spacing ds; interval i is an exact arc of
    curvature kappa[i] from sample i."""

    x: np.ndarray
    y: np.ndarray
    heading: np.ndarray
    cos: np.ndarray
    sin: np.ndarray
    kappa: np.ndarray
    ds: float
    length: float

    @property
    def n(self):
        return len(self.x) - 1

    @staticmethod
    def from_pieces(pieces, ds_m=DS_M):
        lengths = np.array([p[0] for p in pieces])
        k0 = np.array([p[1] for p in pieces])
        k1 = np.array([p[2] for p in pieces])
        turn = k0 * lengths + (k1 - k0) * lengths / 2.0
        starts = np.concatenate([[0.0], np.cumsum(lengths)])
        th_starts = np.concatenate([[0.0], np.cumsum(turn)])
        length = starts[-1]
        n = int(max(math.ceil(length / ds_m - 1e-9), 1))
        ds = length / n
        s = np.arange(n) * ds
        j = np.clip(np.searchsorted(starts, s, side="right") - 1, 0, len(pieces) - 1)
        u = np.clip(s - starts[j], 0.0, lengths[j])
        theta = th_starts[j] + k0[j] * u + (k1[j] - k0[j]) * u * u / (2.0 * lengths[j])
        theta = np.append(theta, th_starts[-1])
        kappa = np.empty(n + 1)
        kappa[:n] = np.diff(theta) / ds
        kappa[n] = kappa[n - 1]
        half = 0.5 * kappa[:n] * ds
        chord = ds * sinc(half)
        x = np.concatenate([[0.0], np.cumsum(chord * np.cos(theta[:n] + half))])
        y = np.concatenate([[0.0], np.cumsum(chord * np.sin(theta[:n] + half))])
        return Road(x, y, theta, np.cos(theta), np.sin(theta), kappa, ds, length)


class RoadPool:
    """K roads of equal length stacked into (K, n + 1) arrays, indexed flat."""

    def __init__(self, roads):
        n = roads[0].n
        assert all(r.n == n for r in roads), "roads of a pool must have the same table size"
        self.n = n
        self.ds = roads[0].ds
        self.inv_ds = 1.0 / self.ds
        self.length = roads[0].length
        self.stride = n + 1
        cat = lambda f: np.concatenate([getattr(r, f) for r in roads])  # noqa: E731
        self.x, self.y, self.heading = cat("x"), cat("y"), cat("heading")
        self.cos, self.sin, self.kappa = cat("cos"), cat("sin"), cat("kappa")
        self.count = len(roads)

    def locate(self, road, s):
        s = np.clip(s, 0.0, self.length)
        i = np.minimum((s * self.inv_ds).astype(np.int64), self.n - 1)
        return i, s - i * self.ds

    def curvature_at(self, road, s):
        i, _ = self.locate(road, s)
        return self.kappa[road * self.stride + i]

    def pose_at(self, road, s):
        i, u = self.locate(road, s)
        idx = road * self.stride + i
        k = self.kappa[idx]
        half = 0.5 * k * u
        chord = u * sinc(half)
        h = self.heading[idx]
        x = self.x[idx] + chord * np.cos(h + half)
        y = self.y[idx] + chord * np.sin(h + half)
        return i * self.ds + u, x, y, h + k * u, k

    def _walk(self, road, i, x, y):
        """Walks each env from interval i towards its point, <= MAX_WALK_STEPS steps.
        Returns the settled interval and whether the step bound was hit."""
        base = road * self.stride
        i = i.copy()
        for _ in range(MAX_WALK_STEPS + 1):
            j = base + i
            a0 = (x - self.x[j]) * self.cos[j] + (y - self.y[j]) * self.sin[j]
            a1 = (x - self.x[j + 1]) * self.cos[j + 1] + (y - self.y[j + 1]) * self.sin[j + 1]
            d = np.where(a0 < 0.0, -1, np.where(a1 > 0.0, 1, 0))
            d[((d < 0) & (i == 0)) | ((d > 0) & (i == self.n - 1))] = 0
            if not d.any():
                return i, np.zeros(len(i), dtype=bool)
            moving = d != 0
            i += d
        # Moved on the (MAX_WALK_STEPS + 1)-th look: the bound was hit.
        return i - d, moving

    def _local(self, road, i, x, y):
        j = road * self.stride + i
        dx, dy = x - self.x[j], y - self.y[j]
        c, s = self.cos[j], self.sin[j]
        a = dx * c + dy * s
        b = dy * c - dx * s
        k = self.kappa[j]
        q = 1.0 - k * b
        ka = k * a
        tiny = np.abs(k) < TINY_CURVATURE
        s_loc = np.where(tiny, a / q, np.arctan2(ka, q) / np.where(tiny, 1.0, k))
        e_y = (2.0 * b - k * (a * a + b * b)) / (1.0 + np.sqrt(q * q + ka * ka))
        return s_loc, e_y

    def project(self, road, x, y, cursor):
        """Projects points onto their roads from cursors (updated in place): arc length,
        e_y, road heading, curvature, beyond_end."""
        i, hit = self._walk(road, cursor, x, y)
        s_loc, e_y = self._local(road, i, x, y)
        far = hit | (np.abs(e_y) > FALLBACK_LATERAL_LANES * LANE_WIDTH_M)
        if far.any():
            for e in np.flatnonzero(far):
                r = road[e]
                xs = self.x[r * self.stride : r * self.stride + self.n + 1]
                ys = self.y[r * self.stride : r * self.stride + self.n + 1]
                g = int(np.argmin((xs - x[e]) ** 2 + (ys - y[e]) ** 2))
                g = min(g, self.n - 1)
                gi, _ = self._walk(road[e : e + 1], np.array([g]), x[e : e + 1], y[e : e + 1])
                gs, ge = self._local(road[e : e + 1], gi, x[e : e + 1], y[e : e + 1])
                if hit[e] or abs(ge[0]) < abs(e_y[e]):
                    i[e], s_loc[e], e_y[e] = gi[0], gs[0], ge[0]
        cursor[:] = i
        j = road * self.stride + i
        s = i * self.ds + s_loc
        return s, e_y, self.heading[j] + self.kappa[j] * s_loc, self.kappa[j], (s < 0.0) | (s > self.length)


def road_pool(seed=0, count=ROAD_POOL):
    rng = np.random.default_rng(seed)
    return RoadPool([Road.from_pieces(generate_pieces(rng)) for _ in range(count)])


def straight_pool(length_m=ROAD_LENGTH_M):
    return RoadPool([Road.from_pieces([(length_m, 0.0, 0.0)])])


# --- physics --------------------------------------------------------------------------


def derivative(x, y, psi, vy, r, vx, delta, lf, lr, cf, cr, m, iz, w, kin_gain, vy_kin, r_kin, inv_vx):
    """The dynamic bicycle model (`docs/equations.md` §3) blended to the kinematic one below the
    blend speed."""
    theta_f = np.arctan((vy + lf * r) * inv_vx)
    theta_r = np.arctan((vy - lr * r) * inv_vx)
    fyf = cf * (delta - theta_f)
    fyr = cr * (-theta_r)
    vy_dot = (fyf + fyr) / m - vx * r
    r_dot = (lf * fyf - lr * fyr) / iz
    c, s = np.cos(psi), np.sin(psi)
    return (
        vx * c - vy * s,
        vx * s + vy * c,
        r,
        w * vy_dot + kin_gain * (vy_kin - vy),
        w * r_dot + kin_gain * (r_kin - r),
    )


def advance(state, vx, delta, p, dt=DT_S, substeps=SUBSTEPS):
    """One control period: `substeps` RK4 steps with steering and speed held."""
    h = dt / substeps
    lf, lr, cf, cr, m, iz = p["lf"], p["lr"], p["cf"], p["cr"], p["m"], p["iz"]
    t = np.clip(vx / BLEND_SPEED_MPS, 0.0, 1.0)
    w = t * t * (3.0 - 2.0 * t)
    kin_gain = (1.0 - w) / RELAXATION_S
    r_kin = vx * np.tan(delta) / (lf + lr)
    vy_kin = lr * r_kin
    inv_vx = 1.0 / np.maximum(vx, VX_FLOOR_MPS)
    args = (vx, delta, lf, lr, cf, cr, m, iz, w, kin_gain, vy_kin, r_kin, inv_vx)
    for _ in range(substeps):
        k1 = derivative(*state, *args)
        k2 = derivative(*[s + 0.5 * h * k for s, k in zip(state, k1)], *args)
        k3 = derivative(*[s + 0.5 * h * k for s, k in zip(state, k2)], *args)
        k4 = derivative(*[s + h * k for s, k in zip(state, k3)], *args)
        state = tuple(s + h / 6.0 * (a + 2.0 * b + 2.0 * c + d) for s, a, b, c, d in zip(state, k1, k2, k3, k4))
    return state


# --- the task -------------------------------------------------------------------------


class NumpyLaneKeeping:
    """N lane-keeping envs, stepped together (Gymnasium next-step autoreset)."""

    OBS_DIM = 6 + len(PREVIEW_M)

    def __init__(self, num_envs, roads: RoadPool | None = None, seed=0, randomize=True):
        self.n = num_envs
        self.roads = roads if roads is not None else road_pool(0)
        self.rng = np.random.default_rng(seed)
        self.randomize = randomize
        z = np.zeros(num_envs)
        self.state = (z.copy(), z.copy(), z.copy(), z.copy(), z.copy())
        self.vx = z.copy()
        self.steer = z.copy()
        self.p = {k: np.full(num_envs, v) for k, v in SEDAN.items()}
        self.road = np.zeros(num_envs, dtype=np.int64)
        self.cursor = np.zeros(num_envs, dtype=np.int64)
        self.s_prev = z.copy()
        self.steps = np.zeros(num_envs, dtype=np.int64)
        self.pending = np.zeros(num_envs, dtype=bool)
        self.reserve_m = MAX_EPISODE_STEPS * DT_S * SPEED_MPS + max(PREVIEW_M) + 5.0
        self.nominal_step_m = max(SPEED_MPS, 1.0) * DT_S
        self.obs = np.zeros((num_envs, self.OBS_DIM), dtype=np.float32)

    def _reset_envs(self, idx, e_y0=None, e_psi0=None):
        """Starts new episodes for envs `idx`; writes their observation rows."""
        k = len(idx)
        if k == 0:
            return
        rng = self.rng
        if self.randomize:
            self.p["cf"][idx] = SEDAN["cf"] * rng.uniform(0.7, 1.3, k)
            self.p["cr"][idx] = SEDAN["cr"] * rng.uniform(0.7, 1.3, k)
            m = SEDAN["m"] * rng.uniform(0.8, 1.25, k)
            self.p["m"][idx] = m
            self.p["iz"][idx] = SEDAN["iz"] * m / SEDAN["m"] * rng.uniform(0.9, 1.1, k)
        road = rng.integers(0, self.roads.count, k)
        s0 = rng.random(k) * max(self.roads.length - self.reserve_m, 0.0)
        ey = INIT_LATERAL_M * (2.0 * rng.random(k) - 1.0) if e_y0 is None else np.full(k, e_y0)
        ep = INIT_HEADING_RAD * (2.0 * rng.random(k) - 1.0) if e_psi0 is None else np.full(k, e_psi0)
        s, px, py, ph, pk = self.roads.pose_at(road, s0)
        x, y, psi, vy, r = self.state
        x[idx] = px - ey * np.sin(ph)
        y[idx] = py + ey * np.cos(ph)
        psi[idx] = ph + ep
        vy[idx] = 0.0
        r[idx] = SPEED_MPS * pk
        self.vx[idx] = SPEED_MPS
        self.steer[idx] = 0.0
        self.road[idx] = road
        self.cursor[idx] = self.roads.locate(road, s0)[0]
        self.s_prev[idx] = s
        self.steps[idx] = 0
        self.pending[idx] = False
        obs, *_ = self._observe(idx)
        self.obs[idx] = obs

    def _observe(self, idx):
        x, y, psi, vy, r = (a[idx] for a in self.state)
        road = self.road[idx]
        cursor = self.cursor[idx]
        s, e_y, heading, _, beyond = self.roads.project(road, x, y, cursor)
        self.cursor[idx] = cursor
        e_psi = wrap_angle(psi - heading)
        obs = np.empty((len(idx), self.OBS_DIM))
        obs[:, 0] = e_y
        obs[:, 1] = e_psi
        obs[:, 2] = vy
        obs[:, 3] = r
        obs[:, 4] = self.steer[idx]
        obs[:, 5] = self.vx[idx]
        for k, d in enumerate(PREVIEW_M):
            obs[:, 6 + k] = self.roads.curvature_at(road, s + d)
        ds = s - self.s_prev[idx]
        self.s_prev[idx] = s
        return obs.astype(np.float32), e_y, e_psi, ds, beyond

    def reset(self, e_y0=None, e_psi0=None):
        self._reset_envs(np.arange(self.n), e_y0, e_psi0)
        return self.obs

    def step(self, actions):
        """actions: (N,) steering in [-1, 1]. Returns obs, reward, terminated, truncated."""
        pending = self.pending.copy()
        prev = self.steer
        target = np.clip(actions, -1.0, 1.0).astype(np.float64) * self.p["max_steer"]
        self.steer = np.where(pending, prev, target)
        self.state = advance(self.state, self.vx, self.steer, self.p)

        everyone = np.arange(self.n)
        x, y, psi, vy, r = self.state
        sane = (
            np.isfinite(x)
            & np.isfinite(y)
            & np.isfinite(psi)
            & np.isfinite(vy)
            & np.isfinite(r)
            & (np.abs(vy) < ABSURD)
            & (np.abs(r) < ABSURD)
        )
        if not sane.all():
            # Park failed vehicles where the projection stays finite; their rows are
            # overwritten below.
            for a in self.state:
                a[~sane] = 0.0
        obs, e_y, e_psi, ds, beyond = self._observe(everyone)
        half = 0.5 * LANE_WIDTH_M
        off_lane = np.abs(e_y) > half
        dsteer = (self.steer - prev) / self.p["max_steer"]
        reward = (
            -W_LATERAL * (e_y / half) ** 2
            - W_HEADING * e_psi**2
            - W_STEER_RATE * dsteer**2
            + W_PROGRESS * ds / self.nominal_step_m
            - np.where(off_lane, OFF_LANE_PENALTY, 0.0)
        )
        terminated = off_lane
        truncated = ~off_lane & beyond
        if not sane.all():
            obs[~sane] = 0.0
            reward[~sane] = -OFF_LANE_PENALTY
            terminated = terminated | ~sane
            truncated = truncated & sane
        self.obs[:] = obs
        reward = reward.astype(np.float32)

        # Time limit and next-step autoreset.
        self.steps += 1
        truncated |= ~terminated & (self.steps >= MAX_EPISODE_STEPS)
        self.pending = terminated | truncated
        if pending.any():
            idx = np.flatnonzero(pending)
            self._reset_envs(idx)
            reward[idx] = 0.0
            terminated[idx] = False
            truncated[idx] = False
            self.pending[idx] = False
        return self.obs, reward, terminated, truncated

    def integrate_only(self):
        """The bare physics of one control period (no road, reward or resets)."""
        self.state = advance(self.state, self.vx, self.steer, self.p)


# --- self-test ------------------------------------------------------------------------


def selftest():
    ok = True

    def check(name, cond, detail):
        nonlocal ok
        ok &= bool(cond)
        print(f"[{'ok' if cond else 'FAIL'}] {name}: {detail}")

    # 1. Straight road, zero steer, starting on the centreline aligned: stays at e_y = 0.
    env = NumpyLaneKeeping(64, roads=straight_pool(2000.0), seed=1, randomize=True)
    env.reserve_m = 1200.0
    env.reset(e_y0=0.0, e_psi0=0.0)
    max_ey = max_epsi = 0.0
    zero = np.zeros(env.n, dtype=np.float32)
    for _ in range(200):
        obs, rew, term, trunc = env.step(zero)
        max_ey = max(max_ey, float(np.abs(obs[:, 0]).max()))
        max_epsi = max(max_epsi, float(np.abs(obs[:, 1]).max()))
        assert not (term.any() or trunc.any())
    check("straight road, zero steer", max_ey < 1e-9 and max_epsi < 1e-12, f"max|e_y| = {max_ey:.2e} m, max|e_psi| = {max_epsi:.2e} rad over 200 steps")

    # 2. Constant steer: the yaw rate settles at the linear steady state
    #    r_ss = Vx*delta / (L + K*Vx^2), K = m (lr Car - lf Caf) / (L Caf Car).
    rng = np.random.default_rng(2)
    n = 256
    p = {
        "cf": SEDAN["cf"] * rng.uniform(0.7, 1.3, n),
        "cr": SEDAN["cr"] * rng.uniform(0.7, 1.3, n),
        "m": SEDAN["m"] * rng.uniform(0.8, 1.25, n),
        "lf": np.full(n, SEDAN["lf"]),
        "lr": np.full(n, SEDAN["lr"]),
    }
    p["iz"] = SEDAN["iz"] * p["m"] / SEDAN["m"] * rng.uniform(0.9, 1.1, n)
    p["cf"][0], p["cr"][0], p["m"][0], p["iz"][0] = SEDAN["cf"], SEDAN["cr"], SEDAN["m"], SEDAN["iz"]
    vx = rng.choice([10.0, 20.0, 30.0], n)
    delta = rng.uniform(0.002, 0.01, n) * rng.choice([-1.0, 1.0], n)
    z = np.zeros(n)
    state = (z.copy(), z.copy(), z.copy(), z.copy(), z.copy())
    for _ in range(300):  # 15 s
        state = advance(state, vx, delta, p)
    L = p["lf"] + p["lr"]
    K = p["m"] * (p["lr"] * p["cr"] - p["lf"] * p["cf"]) / (L * p["cf"] * p["cr"])
    r_ss = vx * delta / (L + K * vx**2)
    rel = np.abs(state[4] / r_ss - 1.0)
    check(
        "steady-state yaw rate",
        rel.max() < 0.01,
        f"max |r/r_ss - 1| = {rel.max():.2e} over {n} vehicles (sedan at 20 m/s: K = {K[0]:.3e} rad/(m/s^2))",
    )

    # 3. Projection: points offset from the centreline of a generated road come back as
    #    the same arc length and offset.
    pool = road_pool(3, count=4)
    m = 2000
    road = rng.integers(0, pool.count, m)
    s_true = rng.uniform(0.0, pool.length, m)
    off = rng.uniform(-1.7, 1.7, m)
    s, px, py, ph, _ = pool.pose_at(road, s_true)
    x, y = px - off * np.sin(ph), py + off * np.cos(ph)
    cursor = np.clip(pool.locate(road, s_true)[0] + rng.integers(-4, 5, m), 0, pool.n - 1)
    ps, pe, _, _, _ = pool.project(road, x, y, cursor)
    err = max(np.abs(ps - s).max(), np.abs(pe - off).max())
    check("projection round trip", err < 1e-9, f"max error {err:.2e} m over {m} points")

    # 4. A zero-action rollout of the full task runs, ends episodes and stays finite.
    env = NumpyLaneKeeping(256, seed=4)
    env.reset()
    zero = np.zeros(env.n, dtype=np.float32)
    total, dones = 0.0, 0
    for _ in range(200):
        obs, rew, term, trunc = env.step(zero)
        total += float(rew.mean())
        dones += int((term | trunc).sum())
    check("zero-action rollout", np.isfinite(total) and np.isfinite(obs).all(), f"mean reward/step {total / 200:.3f}, {dones} episodes ended in 200 steps")
    return ok


# --- cross-check against the engine ---------------------------------------------------

ARC_TASK = """
[init]
lateral_offset_m = 0.0
heading_offset_rad = 0.0
[randomization]
enabled = false
[road]
pool_size = 1
[road.spec]
kind = "segments"
[[road.spec.segments]]
kind = "arc"
radius_m = {radius}
length_m = 1500.0
direction = "left"
"""


def check_against_engine(carpool_bin, steps=200):
    """Zero-action rollouts on constant-radius arcs (deterministic: no offsets, nominal
    vehicle) through `carpool rollout` and through this file: per-step rewards (lateral,
    heading, progress and off-lane terms) and episode ends must agree."""
    import subprocess
    import tempfile
    from pathlib import Path

    ok = True
    for radius in (60.0, 100.0, 400.0):
        with tempfile.TemporaryDirectory() as d:
            cfg, out = Path(d) / "arc.toml", Path(d) / "arc.csv"
            cfg.write_text(ARC_TASK.format(radius=radius))
            subprocess.run(
                [str(carpool_bin), "rollout", "--config", str(cfg), "--num-envs", "1", "--steps", str(steps),
                 "--threads", "1", "--quiet", "--out", str(out)],
                check=True,
            )
            rust = np.loadtxt(out, delimiter=",", skiprows=1)
        pool = RoadPool([Road.from_pieces([(1500.0, 1.0 / radius, 1.0 / radius)])])
        env = NumpyLaneKeeping(1, roads=pool, randomize=False)
        env.reset(0.0, 0.0)
        rew, done = [], []
        for _ in range(steps):
            _, r, t, tr = env.step(np.zeros(1, dtype=np.float32))
            rew.append(float(r[0]))
            done.append(bool(t[0] or tr[0]))
            if done[-1]:
                break
        k = len(rew)  # compare the first episode (later resets draw from different streams)
        err = float(np.abs(rust[:k, 1] - np.array(rew)).max())
        same_end = bool(np.array_equal(rust[:k, 4] > 0, np.array(done)))
        good = err < 1e-4 and same_end
        ok &= good
        print(f"[{'ok' if good else 'FAIL'}] arc R={radius:g} m vs engine: {k} steps, max |reward diff| = {err:.1e}, "
              f"episode end {'at the same step' if same_end else 'DIFFERS'}")
    return ok


# --- bench ----------------------------------------------------------------------------


def vm_hwm_kib():
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1])
    except OSError:
        pass
    return 0


def bench(n, min_seconds, min_steps, mode, warmup=5):
    env = NumpyLaneKeeping(n, seed=0)
    env.reset()
    actions = (STEER_AMPLITUDE * np.sin(STEER_PHASE * np.arange(n, dtype=np.float32))).astype(np.float32)
    for _ in range(warmup):
        env.step(actions)
    fn = env.step if mode == "full" else (lambda _a: env.integrate_only())
    steps = 0
    t0 = time.perf_counter()
    while True:
        fn(actions)
        steps += 1
        elapsed = time.perf_counter() - t0
        if steps >= min_steps and elapsed >= min_seconds:
            break
    return {
        "impl": "numpy",
        "mode": mode,
        "num_envs": n,
        "steps": steps,
        "seconds": elapsed,
        "env_steps_per_s": n * steps / elapsed,
        "substeps_per_s": n * steps * SUBSTEPS / elapsed,
        "hwm_kib": vm_hwm_kib(),
    }


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--selftest", action="store_true", help="check the physics and the projection")
    ap.add_argument("--check", action="store_true", help="compare with the engine (`target/release/carpool rollout`)")
    ap.add_argument("--carpool", default=None, help="path of the carpool binary (default target/release/carpool)")
    ap.add_argument("--bench", type=str, help="comma-separated numbers of envs to time")
    ap.add_argument("--mode", choices=["full", "integrate"], default="full")
    ap.add_argument("--min-seconds", type=float, default=1.0)
    ap.add_argument("--min-steps", type=int, default=20)
    ap.add_argument("--json", action="store_true", help="one JSON object per run")
    args = ap.parse_args(argv)
    if not (args.selftest or args.check or args.bench):
        ap.error("give --selftest, --check or --bench")
    if args.selftest and not selftest():
        return 1
    if args.check:
        from pathlib import Path

        exe = Path(args.carpool) if args.carpool else Path(__file__).resolve().parent.parent / "target/release/carpool"
        if not check_against_engine(exe):
            return 1
    if args.bench:
        for n in (int(v) for v in args.bench.split(",")):
            r = bench(n, args.min_seconds, args.min_steps, args.mode)
            if args.json:
                print(json.dumps(r), flush=True)
            else:
                print(f"numpy N={n:<7} mode={args.mode:<9} {r['env_steps_per_s']:12.4e} env-steps/s ({r['steps']} steps in {r['seconds']:.2f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
