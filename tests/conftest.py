"""Shared fixtures: for the codegen tests a toy single-track vehicle step and a per-test random generator;
for the tests of tools/, the tool's module loaded by path (`load_tool`).

The toy step only exercises codegen with a realistic mix of operations; it is not the project's vehicle
model (that lives in ``model/``) and nothing outside the tests should depend on it.
"""

from __future__ import annotations

import importlib.util
import secrets
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).parents[1]


def load_tool(name: str):
    """The module of `tools/<name>.py` (tools/ is not a package)."""
    spec = importlib.util.spec_from_file_location(name, ROOT / "tools" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


#: Toy step dimensions: state, input, parameters.
TOY_NX, TOY_NU, TOY_NP = 9, 2, 60


def toy_vehicle_step(substeps: int = 2):
    """Toy nonlinear single-track step ``(x[9], u[2], k[1], p[60]) -> (x_next[9], stage_cost[1])``.

    State: X, Y [m], yaw [rad], vx, vy [m/s], yaw rate [rad/s], steer [rad], accel [m/s^2], path s [m].
    Input: steer rate [rad/s], jerk [m/s^3]. Parameters: vehicle and tyre (0-15), cost weights (16-31),
    reference (32-39), two obstacles (40-49), spare (50-59, small weights on a sinusoidal road).
    Explicit Euler with ``substeps`` sub-steps of dt = p[0] / substeps.
    """
    import casadi as ca

    x = ca.SX.sym("x", TOY_NX)
    u = ca.SX.sym("u", TOY_NU)
    k = ca.SX.sym("k", 1)
    p = ca.SX.sym("p", TOY_NP)
    dt = p[0] / substeps
    m, iz, lf, lr = p[1], p[2], p[3], p[4]
    b_t, c_t, d_t, e_t = p[5], p[6], p[7], p[8]
    mu, g, cd = p[9], p[10], p[11]

    def tyre(alpha, fz):
        ba = b_t * alpha
        return mu * d_t * fz * ca.sin(c_t * ca.atan(ba - e_t * (ba - ca.atan(ba))))

    s = x
    cost = 0
    for _ in range(substeps):
        px, py, yaw, vx, vy, r, delta, acc, sp = (s[i] for i in range(TOY_NX))
        vxs = ca.fmax(vx, 1.0)
        a_f = ca.atan2(vy + lf * r, vxs) - delta
        a_r = ca.atan2(vy - lr * r, vxs)
        fzf = m * g * lr / (lf + lr)
        fzr = m * g * lf / (lf + lr)
        fyf = tyre(a_f, fzf)
        fyr = tyre(a_r, fzr)
        drag = cd * vx * ca.fabs(vx)
        dvx = acc - drag / m + r * vy - fyf * ca.sin(delta) / m
        dvy = (fyf * ca.cos(delta) + fyr) / m - r * vx
        dr = (lf * fyf * ca.cos(delta) - lr * fyr) / iz
        # Low-speed blend: below 2 m/s use kinematic yaw rate (an if_else in the graph).
        r_kin = vx * ca.tan(delta) / (lf + lr)
        dr = ca.if_else(vx < 2.0, (r_kin - r) / 0.1, dr)
        speed = ca.sqrt(vx**2 + vy**2 + 1e-6)
        s = ca.vertcat(
            px + dt * (vx * ca.cos(yaw) - vy * ca.sin(yaw)),
            py + dt * (vx * ca.sin(yaw) + vy * ca.cos(yaw)),
            yaw + dt * r,
            vx + dt * dvx,
            vy + dt * dvy,
            r + dt * dr,
            ca.fmin(ca.fmax(delta + dt * u[0], -0.5), 0.5),
            acc + dt * u[1],
            sp + dt * speed,
        )
        px, py, yaw, vx, vy = s[0], s[1], s[2], s[3], s[4]
        road_y = p[32] * ca.sin(p[33] * px) + p[34]
        lat = py - road_y
        head = ca.atan2(
            ca.sin(yaw - ca.atan(p[32] * p[33] * ca.cos(p[33] * px))),
            ca.cos(yaw - ca.atan(p[32] * p[33] * ca.cos(p[33] * px))),
        )
        v_ref = p[35] * (1 - ca.exp(-0.1 * (k + 1)))
        c = p[16] * lat**2 + p[17] * head**2 + p[18] * (vx - v_ref) ** 2 + p[19] * s[5] ** 2
        c += p[20] * u[0] ** 2 + p[21] * u[1] ** 2 + p[22] * ca.fmax(ca.fabs(lat) - p[36], 0) ** 2
        slip = ca.atan(vy / vxs)
        c += p[23] * ca.fmax(ca.fabs(slip) - p[37], 0) ** 2
        for o in range(2):
            ox, oy, ovx, ovy, orad = (p[40 + 5 * o + i] for i in range(5))
            tt = (k + 1) * p[0]
            d2 = (px - ox - ovx * tt) ** 2 + (py - oy - ovy * tt) ** 2
            c += p[24 + o] * ca.exp(-d2 / (orad**2)) + p[26] * ca.if_else(ca.sqrt(d2) < orad, 1, 0)
        c += p[50] * ca.log1p(ca.fabs(s[7])) + p[51] * ca.tanh(s[6]) ** 2 + p[52] * ca.hypot(px, py) * 1e-3
        cost = cost + c * dt
    return ca.Function("toy_step", [x, u, k, p], [s, cost], ["x", "u", "k", "p"], ["x_next", "cost"])


def toy_params() -> np.ndarray:
    """A plausible parameter vector (60,) float64 for ``toy_vehicle_step``."""
    p = np.zeros(TOY_NP)
    p[0:12] = [0.05, 1500.0, 2500.0, 1.2, 1.4, 10.0, 1.9, 1.0, 0.97, 1.0, 9.81, 0.4]
    p[16:27] = [1.0, 2.0, 0.5, 0.1, 5.0, 0.1, 50.0, 20.0, 100.0, 100.0, 1000.0]
    p[32:38] = [1.5, 0.02, 0.0, 20.0, 1.5, 0.1]
    p[40:50] = [40.0, 0.5, 0.0, 0.0, 2.0, 80.0, -1.0, 5.0, 0.0, 1.5]
    p[50:53] = [0.01, 0.01, 0.01]
    return p


def toy_x0() -> np.ndarray:
    """Initial state (9,) float64: driving at 15 m/s, slightly yawed."""
    return np.array([0.0, 0.2, 0.05, 15.0, 0.1, 0.02, 0.01, 0.0, 0.0])


TOY_U_LO = np.array([-0.6, -8.0])
TOY_U_HI = np.array([0.6, 4.0])


@pytest.fixture(scope="session")
def toy_step():
    """The toy vehicle step ``casadi.Function`` (built once per session)."""
    pytest.importorskip("casadi")
    return toy_vehicle_step()


@pytest.fixture
def rng(request):
    """A fresh, unseeded-by-default numpy Generator; its seed is printed so a failure can be replayed.

    Set ``MMPPI_TEST_SEED`` to replay a failing run.
    """
    import os

    seed = int(os.environ.get("MMPPI_TEST_SEED") or secrets.randbits(32))
    print(f"[{request.node.name}] random seed {seed} (replay with MMPPI_TEST_SEED={seed})")
    return np.random.default_rng(seed)


def ego_state(vx_mps: float, **fields: float) -> np.ndarray:
    """A prediction-model state (nx,): zeros, vx = vx_mps, and any `State` field by its lower-case name."""
    from model.vehicle import NX, State

    x = np.zeros(NX)
    x[State.VX] = vx_mps
    for name, value in fields.items():
        x[State[name.upper()]] = value
    return x
