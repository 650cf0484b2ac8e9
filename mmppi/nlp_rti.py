"""Real-time iteration (SQP-RTI) for the NLP MPC: one convex QP per control step, warm-started.

The same multiple-shooting problem as IPOPT solves (`mmppi.nlp_problem`), the same compiled per-stage
functions (`mmppi.nlp_derivatives`). Each control step takes exactly one SQP step from the linearisation
point w_bar = the previous solution shifted one step with x_bar_0 = the measured state (Diehl et al.,
"Real-time optimization for large scale nonlinear processes", 2001; Gros et al. 2020):

* **Preparation** (needs w_bar and p, not the QP solution): evaluate, at every stage, F(z_bar_k), the
  Jacobian [A_k B_k] = dF/dz, the cost gradient and the cost Hessian; convexify each stage Hessian by
  clipping its eigenvalues at `hessian_floor` (the dynamics' and constraints' curvature is left out: a
  generalised Gauss-Newton Hessian, always positive definite after the clip); linearise the collision
  constraints; condense the states out (dx_{k+1} = A_k dx_k + B_k du_k + d_k, dx_0 = 0), giving a dense
  QP in the T nu input steps with simple bounds from the rate limits.
* **Feedback**: solve the dense QP (DAQP, the `daqp` package), apply U = U_bar + dU. The linearised
  collision constraints are soft (a slack s >= 0 per row at cost `slack_weight` s + s^2 / 2, an exact
  penalty): linearised at a guess that runs through an obstacle they can be infeasible.

The stage quantities, the collision constraints and the line search's rollouts are evaluated by this
project's batched C kernels (`codegen.compile`, `codegen.compile_rollout`; numpy in and out, no CasADi call
in the loop), or with `compiled=False` by the same functions in CasADi (no compiler needed).

The states of the plan are then the rollout of U from the measured state (no defects carry over), and the
cost is its smooth cost. A QP that fails, or a non-finite result, is a failed solve: the caller's fallback
applies (the previous plan shifted). Both phases run inside one control step here (the state arrives
first), and both are timed: `stats()["t_preparation_ms"]`, `["t_feedback_ms"]`. In a deployment the
preparation can run before the state arrives, on the predicted state; here the closed loop's latency
mode charges the sum.
"""

from __future__ import annotations

import time
from typing import Any

import casadi as ca
import numpy as np

import codegen
from mmppi.nlp_derivatives import NZ
from model.vehicle import NU, NX

#: collision rows with a linearisation value above this [m^2] are dropped from the QP (inactive slots hold
#: +1e6; a far obstacle cannot be reached in one SQP step)
FAR_CONSTRAINT_M2 = 1e4
#: step sizes along the QP step tried by the line search (one batched rollout; the guess itself is step 0)
STEP_SIZES = (1.0, 0.5, 0.25, 0.1)
#: DAQP's infinity
QP_INF = 1e30
#: DAQP exit flags that count as solved (1 optimal, 2 optimal with soft constraints)
QP_SOLVED = (1, 2)


class RealTimeIteration:
    """`nlpsol`-like callable: `rti(x0=w_bar, p=P, lbx=, ubx=, lbg=, ubg=) -> {"x", "f", "lam_x", "lam_g"}`
    and `rti.stats()` (return_status, success, iter_count = 1, step_size, the phase times)."""

    def __init__(self, tr: Any, fns: dict[str, ca.Function], hessian_floor: float = 1e-6,
                 slack_weight: float = 1e4, step_limit: float = 0.3, compiled: bool = True) -> None:
        import daqp  # imported here, not in the first control step (it took part of that step's time)

        self._daqp = daqp
        self.tr, T = tr, tr.horizon
        self.hessian_floor, self.slack_weight, self.step_limit = hessian_floor, slack_weight, step_limit
        self.n_h = tr.n_h
        backend = "c" if compiled else "casadi"
        z, k, p = ca.SX.sym("z", NZ), ca.SX.sym("k"), ca.SX.sym("p", tr.n_params)
        F, c = fns["nlp_stage"](z, k, p)
        A, grad = fns["nlp_stage_jac"](z, k, p)
        H = fns["nlp_stage_hess"](z, k, p, 1.0, ca.DM.zeros(NX))  # the cost's Hessian alone
        stage = ca.Function("nlp_rti_stage", [z, k, p], [F, A, grad, H]).expand()
        self._stage = codegen.compile(stage, backend, "float64", threads=1)
        if self.n_h:
            x = ca.SX.sym("x", NX)
            h, Jh = fns["nlp_collision"](x, k, p), fns["nlp_collision_jac"](x, k, p)
            collision = ca.Function("nlp_rti_collision", [x, k, p], [h, Jh]).expand()
            self._collision = codegen.compile(collision, backend, "float64", threads=1)
        self._roll = codegen.compile_rollout(tr.step, T, backend=backend, dtype="float64", threads=1)
        self._ks = np.arange(T, dtype=float)[:, None]
        n = T * NU
        self._M0 = np.zeros((T, NZ, n))  # the input rows of the condensing matrices: dz_k[u] = du_k
        for i in range(T):
            self._M0[i, NX + np.arange(NU), i * NU + np.arange(NU)] = 1.0
        self._stats: dict[str, Any] = {}

    def stats(self) -> dict[str, Any]:
        return dict(self._stats)

    def _convex_root(self, H: np.ndarray) -> np.ndarray:
        """R (T, nz, nz) with R_k' R_k = the stage Hessian H_k with its eigenvalues clipped at
        `hessian_floor` (R_k = diag(sqrt(lambda)) V')."""
        H = 0.5 * (H + H.transpose(0, 2, 1))
        ev, V = np.linalg.eigh(H)
        return np.sqrt(np.maximum(ev, self.hessian_floor))[:, :, None] * V.transpose(0, 2, 1)

    def solve_qp(self, H: np.ndarray, g: np.ndarray, A: np.ndarray, lo: np.ndarray,
                 hi: np.ndarray) -> tuple[np.ndarray, bool, str, int]:
        """min 0.5 v'Hv + g'v s.t. lo[:n] <= v <= hi[:n], lo[n:] <= A v <= hi[n:] (DAQP):
        (v, solved, status, iterations)."""
        v, _, flag, info = self._daqp.solve(H, g, A, np.minimum(hi, QP_INF), np.maximum(lo, -QP_INF))
        return np.asarray(v), flag in QP_SOLVED, f"DAQP exit flag {flag}", int(info.get("iterations", -1))

    def merit(self, x: np.ndarray, U: np.ndarray, dU: np.ndarray, steps: np.ndarray, lo: np.ndarray,
              hi: np.ndarray, pv: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Inputs (n, T, nu) = clip(U + steps_i dU), their states (n, T+1, nx), smooth costs (n,) and merit
        = cost + slack_weight x the largest collision violation [m^2] (n,), in one batched rollout."""
        T, n = self.tr.horizon, steps.size
        res = self._roll(x, U[None], steps[None, None, :] * dU[:, :, None], np.zeros(n, np.int32), pv[None],
                         lo, hi, want_u=True, want_traj=True)
        Us, X, cost = res.u_used.transpose(2, 0, 1), res.traj.transpose(2, 0, 1), np.asarray(res.cost)
        merit = cost.copy()
        if self.n_h:
            h, _ = self._collision(X[:, 1:].reshape(n * T, NX), np.tile(self._ks, (n, 1)),
                                   np.broadcast_to(pv, (n * T, pv.size)))
            merit += self.slack_weight * np.maximum(0.0, -h.reshape(n, T * self.n_h)).max(axis=1)
        return Us, X, cost, merit

    def _line_search(self, x: np.ndarray, pv: np.ndarray, U: np.ndarray, dU: np.ndarray, lo: np.ndarray,
                     hi: np.ndarray) -> tuple[np.ndarray, np.ndarray, float, float]:
        """The best of the guess (step 0) and the `STEP_SIZES` along dU by merit: (U, X, cost, step)."""
        steps = np.r_[0.0, STEP_SIZES]
        Us, X, cost, merit = self.merit(x, U, dU, steps, lo[:NU], hi[:NU], pv)
        merit = np.where(np.isfinite(merit), merit, np.inf)
        best = int(np.argmin(merit)) if np.isfinite(merit).any() else 1
        return Us[best], X[best], float(cost[best]), float(steps[best])

    def __call__(self, x0: np.ndarray, p: np.ndarray, lbx: np.ndarray, ubx: np.ndarray, lbg: np.ndarray,
                 ubg: np.ndarray, **_duals: Any) -> dict[str, Any]:
        t0 = time.perf_counter()
        tr, T = self.tr, self.tr.horizon
        X, U = tr.unpack(x0)
        P = np.asarray(p, dtype=float).ravel()
        x_meas, pv = P[:NX], P[NX:]
        X[0] = x_meas
        Z = np.concatenate([X[:-1], U], axis=1)  # (T, nz)
        pT = np.broadcast_to(pv, (T, pv.size))
        F, AB, grad, Hs = self._stage(Z, self._ks, pT)
        R = self._convex_root(Hs)
        defect = F - X[1:]  # (T, nx): the guess's multiple-shooting gaps
        # condensing: dz_k = M_k dU + m_k, M_k = [S_k; E_k], dx_{k+1} = A_k dx_k + B_k du_k + d_k, dx_0 = 0
        n = T * NU
        M, m = self._M0.copy(), np.zeros((T, NZ))
        S_next, s_next = np.empty((T, NX, n)), np.empty((T, NX))
        for k in range(T):
            S_next[k] = AB[k] @ M[k]
            s_next[k] = AB[k] @ m[k] + defect[k]
            if k + 1 < T:
                M[k + 1, :NX], m[k + 1, :NX] = S_next[k], s_next[k]
        # Hc = sum_k M_k' H_k M_k = G' G with G the stacked R_k M_k: one (n x T nz) product, 0.24 ms on one
        # core here against 0.61 ms for the T stage products summed (0.56 against 1.49 ms with both cores
        # busy)
        G = (R @ M).reshape(T * NZ, n)
        Hc = G.T @ G
        Hm = (R.transpose(0, 2, 1) @ (R @ m[:, :, None]))[:, :, 0]
        gc = (M.transpose(0, 2, 1) @ (Hm + grad)[:, :, None]).sum(axis=0)[:, 0]
        Uf = U.ravel()
        iu = tr.iu.ravel()
        # the input bounds, and a trust region of step_limit x the rate limits around the guess
        box = self.step_limit * np.maximum(np.abs(lbx[iu]), np.abs(ubx[iu]))
        lbu, ubu = np.maximum(lbx[iu] - Uf, -box), np.minimum(ubx[iu] - Uf, box)
        Hq, gq = 0.5 * (Hc + Hc.T), gc
        A, lo, hi = np.zeros((0, n)), lbu, ubu
        if self.n_h:  # soft: Jh dx + s >= -h, one slack s >= 0 for all rows at cost slack_weight s + s^2 / 2
            h, Jh = self._collision(X[1:], self._ks, pT)  # (T, n_h), (T, n_h, nx) at x_bar_{k+1}
            near = (h < FAR_CONSTRAINT_M2).ravel()
            rows = (Jh @ S_next).reshape(T * self.n_h, n)[near]
            lin = (h + np.einsum("kij,kj->ki", Jh, s_next)).ravel()[near]
            Hq = np.zeros((n + 1, n + 1))
            Hq[:n, :n], Hq[n, n] = 0.5 * (Hc + Hc.T), 1.0
            gq = np.r_[gc, self.slack_weight]
            A = np.hstack([rows, np.ones((rows.shape[0], 1))])
            lo = np.r_[lbu, 0.0, -lin]
            hi = np.r_[ubu, np.inf, np.full(lin.size, np.inf)]
        t1 = time.perf_counter()
        v, solved, qp_status, qp_iterations = self.solve_qp(Hq, gq, A, lo, hi)
        dU = v[:n]
        U_new, X_new, cost, alpha = self._line_search(x_meas, pv, U, dU.reshape(T, NU), lbx[iu], ubx[iu])
        ok = solved and bool(np.all(np.isfinite(X_new))) and np.isfinite(cost)
        if ok:
            status = f"RTI step (alpha {alpha:g})"
        else:
            status = f"QP failed: {qp_status}" if not solved else "RTI step: non-finite rollout or cost"
        t2 = time.perf_counter()
        self._stats = {"return_status": status, "success": ok, "iter_count": 1, "step_size": alpha,
                       "qp_iterations": qp_iterations,
                       "t_preparation_ms": 1e3 * (t1 - t0), "t_feedback_ms": 1e3 * (t2 - t1)}
        w = tr.pack(X_new, U_new)
        return {"x": w, "f": cost, "lam_x": np.zeros(tr.n_w), "lam_g": np.zeros(tr.n_g)}


__all__ = ["FAR_CONSTRAINT_M2", "RealTimeIteration", "STEP_SIZES"]
