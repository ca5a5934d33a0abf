"""The iLQR passes of :mod:`carpool.mpc` (private): the forward rollout (open loop, the
cold start's guess, or the iLQR policy at several step sizes side by side) and the
regularized, clamped backward pass; see :mod:`carpool.mpc`'s module docs."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from carpool._mpc_model import F64, _Model, _Preview, _Traj, _wrap


class _Solver(_Model):
    """The solver's passes, mixed into :class:`carpool.mpc.MpcController` (which sets
    these attributes)."""

    _horizon: int
    _mu: F64

    # ------------------------------------------------------------------ the solver
    def _rollout(
        self,
        x0: F64,
        vx: F64,
        preview: _Preview,
        dss: F64,
        hss: F64,
        u_open: F64 | None = None,
        ref: _Traj | None = None,
        k_ff: F64 | None = None,
        k_fb: F64 | None = None,
        alphas: F64 | None = None,
        cold: npt.NDArray[np.bool_] | None = None,
    ) -> _Traj:
        """Forward simulation of M rows. Controls: ``u_open`` (H, M) open loop; or the
        iLQR policy u = clip(ū + α·k + K·(x − x̄)) around ``ref`` with ``alphas`` per row;
        rows with ``cold`` steer towards the steady-state angle as fast as allowed."""
        h = self._horizon
        m = x0.shape[0]
        xs = np.empty((h + 1, m, 5))
        us = np.empty((h, m))
        ss = np.zeros((h + 1, m))
        kap_step = np.empty((h, m))
        kap_ref = np.empty((h, m))
        rate = np.empty((h, m))
        bad = np.zeros(m, np.bool_)
        xs[0] = x0
        half = 0.5 * vx * self._dt
        for k in range(h):
            xk = xs[k]
            kap_step[k] = self._kappa(ss[k] + half, preview)
            if ref is not None and k_ff is not None and k_fb is not None and alphas is not None:
                dxk = xk - ref.x[k]
                dxk[:, 1] = _wrap(dxk[:, 1])
                u = ref.u[k] + alphas * k_ff[k] + np.einsum("mj,mj->m", k_fb[k], dxk)
            elif u_open is not None:
                u = u_open[k].copy()
            else:
                u = np.zeros(m)
            if cold is not None and cold.any():
                want = dss * self._kappa(ss[k] + 2.0 * half, preview)
                guess = (want - xk[:, 4]) / self._rate if self._rate > 0.0 else want / self._max_steer
                u = np.where(cold, guess, u)
            u = np.minimum(np.maximum(u, -1.0), 1.0)
            us[k] = u
            r = self._step(xk, u, vx, kap_step[k], jac=False)
            xn = r["x_next"]
            ok = np.isfinite(xn).all(axis=1) & (np.abs(xn[:, 2]) < 1e3) & (np.abs(xn[:, 3]) < 1e2)
            if not ok.all():
                bad |= ~ok
                xn[~ok] = xk[~ok]
                r["ds"][~ok] = 0.0
            xs[k + 1] = xn
            ss[k + 1] = ss[k] + r["ds"]
            rate[k] = r["rate"]
            kap_ref[k] = self._kappa(ss[k + 1], preview)
        t = _Traj(xs, us, ss, kap_step, kap_ref, rate, np.zeros(m))
        t.cost = self._cost(t, dss, hss)
        t.cost[bad | ~np.isfinite(t.cost)] = np.inf
        return t

    def _backward(self, t: _Traj, vx: F64, dss: F64, hss: F64) -> tuple[F64, F64, F64]:
        """The regularized, clamped backward pass along ``t``: feed-forward steps k (H,
        N), feedback gains K (H, N, 5) and the expected cost change of a full step (N,)
        (negative)."""
        h, n = self._horizon, t.x.shape[1]
        g = self._gains

        def state_terms(x: F64, kap: F64, w: float) -> tuple[F64, F64]:
            lx = np.zeros((n, 5))
            lx[:, 0] = 2.0 * w * g["q_e_y"] * x[:, 0]
            lx[:, 1] = 2.0 * w * g["q_e_psi"] * (x[:, 1] - hss * kap)
            lx[:, 4] = 2.0 * w * g["q_steer"] * (x[:, 4] - dss * kap)
            diag = 2.0 * w * np.array([g["q_e_y"], g["q_e_psi"], 0.0, 0.0, g["q_steer"]])
            return lx, diag

        # The value function at the horizon: the terminal cost.
        v_x, diag = state_terms(t.x[h], t.kap_ref[h - 1], g["terminal"])
        v_xx = np.broadcast_to(np.diag(diag), (n, 5, 5)).copy()
        k_ff = np.empty((h, n))
        k_fb = np.empty((h, n, 5))
        dv = np.zeros(n)
        mu = self._mu
        qr, rc = g["q_steer_rate"], g["r_command"]
        for k in range(h - 1, -1, -1):
            # The derivatives of stage k, at the trajectory's state and control.
            lin = self._step(t.x[k], t.u[k], vx, t.kap_step[k], jac=True)
            a_k, b_k = lin["A"], lin["B"]
            rho, drd, dru = lin["rate"], lin["drate_dd"], lin["drate_du"]
            if k >= 1:
                lx, diag = state_terms(t.x[k], t.kap_ref[k - 1], 1.0)
            else:
                lx, diag = np.zeros((n, 5)), np.zeros(5)
            lx[:, 4] += 2.0 * qr * rho * drd
            lu = 2.0 * qr * rho * dru + 2.0 * rc * t.u[k]
            luu = 2.0 * qr * dru**2 + 2.0 * rc
            lux4 = 2.0 * qr * dru * drd
            q_x = lx + np.einsum("nij,ni->nj", a_k, v_x)
            q_u = lu + np.einsum("ni,ni->n", b_k, v_x)
            va = v_xx @ a_k
            q_xx = np.swapaxes(a_k, 1, 2) @ va
            q_xx[:, np.arange(5), np.arange(5)] += diag
            q_xx[:, 4, 4] += 2.0 * qr * drd**2
            q_ux = np.einsum("ni,nij->nj", b_k, va)
            q_ux[:, 4] += lux4
            q_uu = luu + np.einsum("ni,nij,nj->n", b_k, v_xx, b_k)
            q_uu = np.maximum(q_uu, 1e-12)
            reg = q_uu * (1.0 + mu)
            kk = -q_u / reg
            kf = -q_ux / reg[:, None]
            # The box [−1, 1]: a clipped step has no feedback (clamped iLQR, scalar control).
            u_new = t.u[k] + kk
            clamped = (u_new > 1.0) | (u_new < -1.0)
            kk = np.where(clamped, np.clip(u_new, -1.0, 1.0) - t.u[k], kk)
            kf[clamped] = 0.0
            k_ff[k], k_fb[k] = kk, kf
            dv += kk * q_u + 0.5 * kk * kk * q_uu
            v_x = q_x + kf * (q_uu * kk + q_u)[:, None] + q_ux * kk[:, None]
            kq = kf[:, :, None] * q_ux[:, None, :]
            v_xx = q_xx + q_uu[:, None, None] * kf[:, :, None] * kf[:, None, :] + kq + np.swapaxes(kq, 1, 2)
            v_xx = 0.5 * (v_xx + np.swapaxes(v_xx, 1, 2))
        return k_ff, k_fb, dv
