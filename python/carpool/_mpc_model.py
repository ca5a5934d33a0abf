"""The prediction model of :mod:`carpool.mpc` (private): the actuator, one period of
the vehicle (:mod:`carpool.dynamics`), the projection onto the previewed road, and the
cost; see :mod:`carpool.mpc`'s module docs for the formulation."""

from __future__ import annotations

import itertools
import math
from concurrent.futures import ThreadPoolExecutor
from typing import Any, Final

import numpy as np
import numpy.typing as npt

from carpool import dynamics

F64 = npt.NDArray[np.float64]

_MIN_ROWS_PER_THREAD: Final = 256


def _wrap(a: F64) -> F64:
    """Angles wrapped into [−π, π] (as they are when within it)."""
    if float(np.max(np.abs(a), initial=0.0)) <= math.pi:
        return a
    return np.asarray((a + math.pi) % (2.0 * math.pi) - math.pi, dtype=np.float64)


class _Traj:
    """A batch of trajectories: states (H+1, M, 5), controls (H, M), distances ahead (H+1,
    M) [m], the curvature of each period (H, M) and at each state (H, M) [1/m], the
    steering rate of each period (H, M) [rad/s], and the cost (M,)."""

    __slots__ = ("cost", "kap_ref", "kap_step", "rate", "s", "u", "x")

    def __init__(self, x: F64, u: F64, s: F64, kap_step: F64, kap_ref: F64, rate: F64, cost: F64) -> None:
        self.x, self.u, self.s, self.kap_step, self.kap_ref, self.rate, self.cost = (
            x,
            u,
            s,
            kap_step,
            kap_ref,
            rate,
            cost,
        )


class _Preview:
    """The previewed curvature of N envs as pieces: on interval j of the preview
    distances, κ = k0[i·(P−1) + j] + slope[...]·(s − d_j); ``base`` (M,) the offset of
    each row's env (rows may repeat envs)."""

    __slots__ = ("base", "k0", "slope")

    def __init__(self, preview: F64, d: F64, rows: int) -> None:
        n, p = preview.shape
        if p >= 2:
            gap = np.diff(d)
            slope = np.diff(preview, axis=1) / np.where(gap > 0.0, gap, np.inf)
            self.k0: F64 = np.ascontiguousarray(preview[:, :-1]).reshape(-1)
            self.slope: F64 = np.ascontiguousarray(slope).reshape(-1)
            width = p - 1
        else:
            self.k0 = np.ascontiguousarray(preview[:, :1]).reshape(-1) if p else np.zeros(n)
            self.slope = np.zeros_like(self.k0)
            width = 1
        self.base = (np.arange(rows) % max(n, 1)) * width


class _Model:
    """The model's methods, mixed into :class:`carpool.mpc.MpcController` (which sets
    these attributes)."""

    _gains: dict[str, float]
    _dt: float
    _preview_m: F64
    _veh: dict[str, float]
    _tire: str
    _friction: float
    _integrator: str
    _substeps: int
    _jac_substeps: int
    _threads: int
    _pool: ThreadPoolExecutor | None
    _blend: float
    _relax: float
    _max_steer: float
    _rate: float
    _lag_alpha: float
    _wheelbase: float
    _understeer: float
    _sideslip_coef: float
    _lr: float

    # ------------------------------------------------------------------ the model
    def _target(self, delta: F64, u: F64) -> tuple[F64, F64, F64]:
        """The actuator's target angle τ [rad] and ∂τ/∂δ, ∂τ/∂u."""
        ms = self._max_steer
        if self._rate > 0.0:
            raw = delta + self._rate * u
            inside = (np.abs(raw) < ms).astype(np.float64)
            return np.minimum(np.maximum(raw, -ms), ms), inside, inside * self._rate
        return ms * u, np.zeros_like(u), np.full_like(u, ms)

    def _kappa(self, s: F64, road: _Preview) -> F64:
        """Curvature [1/m] at distances ``s`` (M,) ahead on each row's previewed road."""
        d = self._preview_m
        p = len(d)
        if p == 0:
            return np.zeros_like(s)
        if p == 1:
            return np.asarray(road.k0[road.base], np.float64)
        sc = np.minimum(np.maximum(s, d[0]), d[-1])
        j = np.minimum(np.searchsorted(d, sc, side="right") - 1, p - 2)
        idx = road.base + j
        return np.asarray(road.k0[idx] + road.slope[idx] * (sc - d[j]), np.float64)

    def _vehicle_step(self, pose: F64, u: F64, jac: bool) -> dict[str, Any]:
        kw: dict[str, Any] = {
            "integrator": self._integrator,
            "substeps": self._jac_substeps if jac else self._substeps,
            "tire": self._tire,
            "friction": self._friction,
            "blend_speed_mps": self._blend,
            "relaxation_s": self._relax,
        }
        if not jac:
            return {"x_next": dynamics.step("dynamic", self._veh, pose, u, self._dt, **kw)}
        m = pose.shape[0]
        if self._threads == 1 or m < 2 * _MIN_ROWS_PER_THREAD:
            return dynamics.step_jacobians("dynamic", self._veh, pose, u, self._dt, **kw)
        # The rows are independent: chunks on the pool's threads (the call releases the
        # GIL), the same bits as one call.
        parts = min(self._threads, m // _MIN_ROWS_PER_THREAD)
        cuts = np.linspace(0, m, parts + 1).astype(int)
        if self._pool is None:
            self._pool = ThreadPoolExecutor(self._threads, thread_name_prefix="carpool-mpc")
        futures = [
            self._pool.submit(dynamics.step_jacobians, "dynamic", self._veh, pose[a:b], u[a:b], self._dt, **kw)
            for a, b in itertools.pairwise(cuts)
        ]
        outs = [f.result() for f in futures]
        return {key: np.concatenate([o[key] for o in outs]) for key in ("x_next", "dx", "du")}

    def _step(self, x: F64, u: F64, vx: F64, kap: F64, jac: bool) -> dict[str, F64]:
        """One period for M rows: ``x`` (M, 5), ``u`` (M,), ``vx`` (M,), the period's
        curvature ``kap`` (M,). Returns ``x_next`` (M, 5), ``ds`` (M,) [m], ``rate``
        (M,) [rad/s] and with ``jac`` ``A`` (M, 5, 5), ``B`` (M, 5), ``drate_dd``,
        ``drate_du`` (M,). Non-finite results are flagged in ``bad`` (M,) and replaced
        by the start state."""
        delta = x[:, 4]
        tgt, dtgt_dd, dtgt_du = self._target(delta, u)
        a = self._lag_alpha
        dn = delta + a * (tgt - delta)
        m = x.shape[0]
        pose = np.zeros((m, 5))
        pose[:, 1:5] = x[:, 0:4]
        veh_u = np.empty((m, 2))
        veh_u[:, 0] = vx
        veh_u[:, 1] = dn
        out = self._vehicle_step(pose, veh_u, jac)
        phi: F64 = out["x_next"]
        # Projection onto the arc of curvature kap from the foot point (heading 0).
        pa, pb, ppsi = phi[:, 0], phi[:, 1], phi[:, 2]
        ka = kap * pa
        kb = 1.0 - kap * pb
        d2 = np.maximum(ka * ka + kb * kb, 1e-12)
        dist = np.sqrt(d2)
        small = np.abs(kap) < 1e-12
        ds = np.where(small, pa, np.arctan2(ka, kb) / np.where(small, 1.0, kap))
        num = 2.0 * pb - kap * (pa * pa + pb * pb)
        den = 1.0 + dist
        e_y = num / den
        e_psi = _wrap(ppsi - kap * ds)
        x_next = np.empty((m, 5))
        x_next[:, 0] = e_y
        x_next[:, 1] = e_psi
        x_next[:, 2:4] = phi[:, 3:5]
        x_next[:, 4] = dn
        res: dict[str, F64] = {"x_next": x_next, "ds": ds, "rate": a * (tgt - delta) / self._dt}
        if jac:
            ds_da = kb / d2
            ds_db = ka / d2
            dden_da = ka * kap / dist
            dden_db = -kb * kap / dist
            dey_da = (-2.0 * kap * pa * den - num * dden_da) / (den * den)
            dey_db = ((2.0 - 2.0 * kap * pb) * den - num * dden_db) / (den * den)
            dpsi_da = -kap * ds_da
            dpsi_db = -kap * ds_db
            dx = out["dx"]
            du = out["du"][:, :, 1]
            ddn_dd = 1.0 - a + a * dtgt_dd
            ddn_du = a * dtgt_du
            # d(pose_next)/d(x): the pose's columns Y, ψ, Vy, r are e_y, e_ψ, Vy, r; δ acts
            # through the held steer.
            dphi = np.empty((m, 5, 5))
            dphi[:, :, 0:4] = dx[:, :, 1:5]
            dphi[:, :, 4] = du * ddn_dd[:, None]
            dphi_du = du * ddn_du[:, None]
            big_a = np.zeros((m, 5, 5))
            big_a[:, 0, :] = dey_da[:, None] * dphi[:, 0, :] + dey_db[:, None] * dphi[:, 1, :]
            big_a[:, 1, :] = dpsi_da[:, None] * dphi[:, 0, :] + dpsi_db[:, None] * dphi[:, 1, :] + dphi[:, 2, :]
            big_a[:, 2, :] = dphi[:, 3, :]
            big_a[:, 3, :] = dphi[:, 4, :]
            big_a[:, 4, 4] = ddn_dd
            big_b = np.empty((m, 5))
            big_b[:, 0] = dey_da * dphi_du[:, 0] + dey_db * dphi_du[:, 1]
            big_b[:, 1] = dpsi_da * dphi_du[:, 0] + dpsi_db * dphi_du[:, 1] + dphi_du[:, 2]
            big_b[:, 2] = dphi_du[:, 3]
            big_b[:, 3] = dphi_du[:, 4]
            big_b[:, 4] = ddn_du
            res["A"], res["B"] = big_a, big_b
            res["drate_dd"] = a * (dtgt_dd - 1.0) / self._dt
            res["drate_du"] = a * dtgt_du / self._dt
        return res

    # ------------------------------------------------------------------ the cost
    def _refs(self, vx: F64) -> tuple[F64, F64]:
        """Per row: steady-state steer and heading error per unit curvature [rad·m]."""
        v2 = vx * vx
        return self._wheelbase + self._understeer * v2, -self._lr + self._sideslip_coef * v2

    def _cost(self, t: _Traj, dss: F64, hss: F64) -> F64:
        """Total cost of the trajectories (M,); ``dss``, ``hss`` (M,) from :meth:`_refs`."""
        g = self._gains
        x = t.x[1:]
        kap = t.kap_ref
        state = (
            g["q_e_y"] * x[:, :, 0] ** 2
            + g["q_e_psi"] * (x[:, :, 1] - hss * kap) ** 2
            + g["q_steer"] * (x[:, :, 4] - dss * kap) ** 2
        )
        state[-1] *= g["terminal"]
        ctrl = g["q_steer_rate"] * t.rate**2 + g["r_command"] * t.u**2
        return np.asarray(np.sum(state + ctrl, axis=0), np.float64)
