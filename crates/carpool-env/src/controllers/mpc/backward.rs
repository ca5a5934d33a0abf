//! The backward pass: the regularized, clamped Riccati recursion of iLQR along a
//! trajectory (Li & Todorov 2004; the box as in Tassa, Mansard & Todorov 2014). The
//! control is scalar, so the box QP is a clip: where ū + k leaves [−1, 1] the step is
//! clipped and the feedback gain zeroed. Levenberg–Marquardt regularization of the
//! control Hessian per env: Q̃_uu = Q_uu·(1 + μ).

use carpool_dynamics::simd::{SimdKernel, SimdLevel};
use carpool_dynamics::{F64x8, Real};

use super::cost::{References, Weights};
use super::forward::{Policy, Trajectory};
use super::model::{Linear, NX, State};

/// Smallest Q_uu used (the control cost keeps it positive; this guards r_command = 0).
const MIN_QUU: f64 = 1e-12;

type Matrix = [State; NX];

/// Writes the policy of a backward pass along `t` (with stage derivatives `lin`) into
/// `policy`; returns the expected change of the cost of a full step (≤ 0). Compiled
/// per SIMD level.
pub(super) fn backward(
    weights: &Weights,
    refs: &References,
    t: &Trajectory,
    lin: &[Linear],
    mu: F64x8,
    policy: &mut Policy,
) -> F64x8 {
    struct Kernel<'a> {
        weights: &'a Weights,
        refs: &'a References,
        t: &'a Trajectory,
        lin: &'a [Linear],
        mu: F64x8,
        policy: &'a mut Policy,
    }
    impl SimdKernel for Kernel<'_> {
        type Output = F64x8;
        #[inline(always)]
        fn run(self) -> F64x8 {
            pass(self.weights, self.refs, self.t, self.lin, self.mu, self.policy)
        }
    }
    SimdLevel::detect().run(Kernel { weights, refs, t, lin, mu, policy })
}

#[inline(always)]
fn pass(weights: &Weights, refs: &References, t: &Trajectory, lin: &[Linear], mu: F64x8, policy: &mut Policy) -> F64x8 {
    let h = t.u.len();
    let zero = F64x8::splat(0.0);
    let (one, lo, hi) = (F64x8::splat(1.0), F64x8::splat(-1.0), F64x8::splat(1.0));
    // The value function at the horizon: the terminal cost.
    let term = weights.state_terms(refs, &t.x[h], t.kappa_ref[h - 1], weights.terminal);
    let mut v_x = term.lx;
    let mut v_xx: Matrix = [[zero; NX]; NX];
    for i in 0..NX {
        v_xx[i][i] = term.lxx[i];
    }
    let mut dv = zero;
    for k in (0..h).rev() {
        let Linear { a, b, drate_dsteer: drd, drate_du: dru } = &lin[k];
        // The stage's cost: its state's (none for the given x_0) and its control's.
        let (mut lx, mut lxx) = if k >= 1 {
            let s = weights.state_terms(refs, &t.x[k], t.kappa_ref[k - 1], 1.0);
            (s.lx, s.lxx)
        } else {
            ([zero; NX], [zero; NX])
        };
        let [lu, luu, lux4, lx4, lxx4] = weights.control_terms(t.u[k], t.rate[k], *drd, *dru);
        lx[4] = lx[4] + lx4;
        lxx[4] = lxx[4] + lxx4;
        // Q's terms: q_x = l_x + Aᵀ·V_x, q_u = l_u + Bᵀ·V_x, Q_xx = l_xx + Aᵀ·V_xx·A,
        // Q_ux = l_ux + Bᵀ·V_xx·A, Q_uu = l_uu + Bᵀ·V_xx·B.
        let mut q_x = lx;
        let mut q_u = lu;
        for i in 0..NX {
            for j in 0..NX {
                q_x[j] = q_x[j] + a[i][j] * v_x[i];
            }
            q_u = q_u + b[i] * v_x[i];
        }
        // V_xx·A and Bᵀ·V_xx.
        let mut va: Matrix = [[zero; NX]; NX];
        let mut bv: State = [zero; NX];
        for i in 0..NX {
            for l in 0..NX {
                let v = v_xx[i][l];
                for j in 0..NX {
                    va[i][j] = va[i][j] + v * a[l][j];
                }
                bv[l] = bv[l] + b[i] * v;
            }
        }
        let mut q_xx: Matrix = [[zero; NX]; NX];
        for i in 0..NX {
            for l in 0..NX {
                let ali = a[l][i];
                for j in 0..NX {
                    q_xx[i][j] = q_xx[i][j] + ali * va[l][j];
                }
            }
            q_xx[i][i] = q_xx[i][i] + lxx[i];
        }
        let mut q_ux: State = [zero; NX];
        let mut q_uu = luu;
        for i in 0..NX {
            for j in 0..NX {
                q_ux[j] = q_ux[j] + b[i] * va[i][j];
            }
            q_uu = q_uu + bv[i] * b[i];
        }
        q_ux[4] = q_ux[4] + lux4;
        let q_uu = q_uu.max(F64x8::splat(MIN_QUU));
        let reg = q_uu * (one + mu);
        let mut kk = -q_u / reg;
        let mut kf: State = [zero; NX];
        for j in 0..NX {
            kf[j] = -q_ux[j] / reg;
        }
        // The box: a clipped step has no feedback (clamped iLQR, scalar control).
        let u_new = t.u[k] + kk;
        let clamped = u_new.gt(hi) | u_new.lt(lo);
        kk = F64x8::select(clamped, u_new.clamp(lo, hi) - t.u[k], kk);
        for g in &mut kf {
            *g = F64x8::select(clamped, zero, *g);
        }
        policy.step[k] = kk;
        policy.gain[k] = kf;
        dv = dv + kk * q_u + F64x8::splat(0.5) * kk * kk * q_uu;
        // V_x = Q_x + K·(Q_uu·k + Q_u) + Q_ux·k;
        // V_xx = Q_xx + Q_uu·K·Kᵀ + K·Q_uxᵀ + Q_ux·Kᵀ, symmetrized.
        let gain_scale = q_uu * kk + q_u;
        for j in 0..NX {
            v_x[j] = q_x[j] + kf[j] * gain_scale + q_ux[j] * kk;
        }
        for i in 0..NX {
            for j in 0..NX {
                v_xx[i][j] = q_xx[i][j] + q_uu * kf[i] * kf[j] + kf[i] * q_ux[j] + q_ux[i] * kf[j];
            }
        }
        let half = F64x8::splat(0.5);
        for i in 0..NX {
            for j in i + 1..NX {
                let m = half * (v_xx[i][j] + v_xx[j][i]);
                v_xx[i][j] = m;
                v_xx[j][i] = m;
            }
        }
    }
    dv
}
