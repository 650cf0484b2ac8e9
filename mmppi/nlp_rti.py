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
* **Feedback**: solve the dense QP (DAQP, bundled with CasADi), apply U = U_bar + dU. The linearised
  collision constraints are soft (a slack s >= 0 per row at cost `slack_weight` s + s^2 / 2, an exact
  penalty): linearised at a guess that runs through an obstacle they can be infeasible.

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

from mmppi.nlp_derivatives import NZ
from model.vehicle import NU, NX

#: collision rows with a linearisation value above this [m^2] are dropped from the QP (inactive slots hold
#: +1e6; a far obstacle cannot be reached in one SQP step)
FAR_CONSTRAINT_M2 = 1e4
#: step sizes along the QP step tried by the line search (one batched rollout; the guess itself is step 0)
STEP_SIZES = (1.0, 0.5, 0.25, 0.1)


class RealTimeIteration:
    """`nlpsol`-like callable: `rti(x0=w_bar, p=P, lbx=, ubx=, lbg=, ubg=) -> {"x", "f", "lam_x", "lam_g"}`
    and `rti.stats()` (return_status, success, iter_count = 1, the phase times)."""

    def __init__(self, tr: Any, fns: dict[str, ca.Function], hessian_floor: float = 1e-6,
                 slack_weight: float = 1e4, step_limit: float = 0.3, rollout_kernel: Any = None) -> None:
        self.tr, T = tr, tr.horizon
        self.hessian_floor = hessian_floor
        self._stage = fns["nlp_stage"].map(T)
        self._jac = fns["nlp_stage_jac"].map(T)
        self._hess = fns["nlp_stage_hess"].map(T)
        self._ks = np.arange(T, dtype=float)[None, :]
        self.n_h = tr.n_h
        if self.n_h:
            self._collision = fns["nlp_collision"]
            self._col = fns["nlp_collision"].map(T)
            self._col_jac = fns["nlp_collision_jac"].map(T)
        self.slack_weight, self.step_limit = slack_weight, step_limit
        n, m = T * NU, T * self.n_h
        qp = {"h": ca.Sparsity.dense(n + (m > 0), n + (m > 0))}
        if m:
            qp["a"] = ca.Sparsity.dense(m, n + 1)
        self.qp = ca.conic("nlp_rti_qp", "daqp", qp, {"error_on_fail": False})
        self._stats: dict[str, Any] = {}
        self._rolls: dict[int, ca.Function] = {}
        self._cols: dict[int, ca.Function] = {}
        self._ev = rollout_kernel

    def stats(self) -> dict[str, Any]:
        return dict(self._stats)

    def _convex(self, H: np.ndarray) -> np.ndarray:
        """Stage Hessians (T, nz, nz) with eigenvalues clipped at `hessian_floor`."""
        H = 0.5 * (H + H.transpose(0, 2, 1))
        ev, V = np.linalg.eigh(H)
        return (V * np.maximum(ev, self.hessian_floor)[:, None, :]) @ V.transpose(0, 2, 1)

    def merit(self, x: np.ndarray, U: np.ndarray, dU: np.ndarray, steps: np.ndarray, lo: np.ndarray,
              hi: np.ndarray, pv: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Inputs (n, T, nu) = clip(U + steps_i dU), their states (n, T+1, nx), smooth costs (n,) and merit
        = cost + slack_weight x the largest collision violation [m^2] (n,), rolled out from x in one
        batched call (the compiled smooth rollout kernel, else CasADi's)."""
        T, n = self.tr.horizon, steps.size
        if self._ev is not None:
            res = self._ev(x, U[None], (steps[None, None, :] * dU[:, :, None]), np.zeros(n, np.int32),
                           pv[None], lo, hi, want_u=True, want_traj=True)
            Us, X, cost = res.u_used.transpose(2, 0, 1), res.traj.transpose(2, 0, 1), np.asarray(res.cost)
        else:
            Us = np.clip(U[None] + steps[:, None, None] * dU[None], lo, hi)
            if n not in self._rolls:
                self._rolls[n] = self.tr.rollout.map(n)
            Xc, cost = self._rolls[n](x, np.hstack(list(Us.transpose(0, 2, 1))), pv)
            X, cost = np.asarray(Xc).reshape(NX, n, T + 1).transpose(1, 2, 0), np.asarray(cost).ravel()
        merit = cost.copy()
        if self.n_h:
            if n not in self._cols:
                self._cols[n] = self._collision.map(n * T)
            h = np.asarray(self._cols[n](X[:, 1:].reshape(n * T, NX).T, np.tile(self._ks, n), pv))
            merit += self.slack_weight * np.maximum(0.0, -h.reshape(self.n_h, n, T)).max(axis=(0, 2))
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
        Z = np.concatenate([X[:-1], U], axis=1).T  # (nz, T)
        F, _ = self._stage(Z, self._ks, pv)
        AB, grad = self._jac(Z, self._ks, pv)
        Hs = self._hess(Z, self._ks, pv, 1.0, np.zeros((NX, T)))
        F, AB, grad = np.asarray(F), np.asarray(AB), np.asarray(grad)
        AB = AB.reshape(NX, T, NZ).transpose(1, 0, 2)  # (T, nx, nz)
        H = self._convex(np.asarray(Hs).reshape(NZ, T, NZ).transpose(1, 0, 2))
        defect = F.T - X[1:]  # (T, nx): the guess's multiple-shooting gaps
        # condensing: dz_k = M_k dU + m_k, M_k = [S_k; E_k], dx_{k+1} = A_k dx_k + B_k du_k + d_k
        n = T * NU
        M = np.zeros((T, NZ, n))
        m = np.zeros((T, NZ))
        S, s = np.zeros((NX, n)), np.zeros(NX)
        S_next = np.zeros((T, NX, n))
        s_next = np.zeros((T, NX))
        for k in range(T):
            M[k, :NX], m[k, :NX] = S, s
            M[k, NX + np.arange(NU), k * NU + np.arange(NU)] = 1.0
            S = AB[k] @ M[k]
            s = AB[k] @ m[k] + defect[k]
            S_next[k], s_next[k] = S, s
        # stage by stage (T small products): one (n x T nz) product is large enough for OpenBLAS to start
        # its threads, which then fight the rollout kernel's OpenMP threads for the cores (4x slower)
        Hc = (M.transpose(0, 2, 1) @ (H @ M)).sum(axis=0)
        gc = (M.transpose(0, 2, 1) @ ((H @ m[:, :, None])[:, :, 0] + grad.T)[:, :, None]).sum(axis=0)[:, 0]
        Uf = U.ravel()
        iu = tr.iu.ravel()
        # the input bounds, and a trust region of step_limit x the rate limits around the guess
        box = self.step_limit * np.maximum(np.abs(lbx[iu]), np.abs(ubx[iu]))
        lbu, ubu = np.maximum(lbx[iu] - Uf, -box), np.minimum(ubx[iu] - Uf, box)
        args: dict[str, Any] = {"h": 0.5 * (Hc + Hc.T), "g": gc, "lbx": lbu, "ubx": ubu}
        if self.n_h:  # soft: A dU + s >= -h_lin, one slack s >= 0 for all rows at cost slack_weight s + s^2/2
            mh = T * self.n_h
            h = np.asarray(self._col(X[1:].T, self._ks, pv)).T  # (T, n_h): h_k(x_bar_{k+1})
            Jh = np.asarray(self._col_jac(X[1:].T, self._ks, pv)).reshape(self.n_h, T, NX).transpose(1, 0, 2)
            A = (Jh @ S_next).reshape(T * self.n_h, n)
            lin = (h + np.einsum("kij,kj->ki", Jh, s_next)).ravel()
            far = h.ravel() > FAR_CONSTRAINT_M2
            A[far] = 0.0
            lba = np.where(far, -np.inf, -lin)
            Hq = np.zeros((n + 1, n + 1))
            Hq[:n, :n] = args["h"]
            Hq[n, n] = 1.0
            args = {"h": Hq, "g": np.r_[gc, self.slack_weight], "lbx": np.r_[lbu, 0.0],
                    "ubx": np.r_[ubu, np.inf], "a": np.hstack([A, (~far)[:, None].astype(float)]),
                    "lba": lba, "uba": np.full(mh, np.inf)}
        t1 = time.perf_counter()
        res = self.qp(**args)
        qs = self.qp.stats()
        dU = np.asarray(res["x"]).ravel()[:n]
        U_new, X_new, cost, alpha = self._line_search(x_meas, pv, U, dU.reshape(T, NU), lbx[iu], ubx[iu])
        ok = bool(qs.get("success")) and np.all(np.isfinite(X_new)) and np.isfinite(cost)
        status = f"RTI step (alpha {alpha:g})" if ok else f"QP failed: {qs.get('return_status', 'unknown')}"
        t3 = time.perf_counter()
        self._stats = {"return_status": status, "success": ok, "iter_count": 1, "step_size": alpha,
                       "qp_iterations": qs.get("iter_count"),
                       "t_preparation_ms": 1e3 * (t1 - t0), "t_feedback_ms": 1e3 * (t3 - t1)}
        w = tr.pack(X_new, U_new)
        return {"x": w, "f": cost, "lam_x": np.zeros(tr.n_w), "lam_g": np.zeros(tr.n_g)}


__all__ = ["FAR_CONSTRAINT_M2", "RealTimeIteration"]
