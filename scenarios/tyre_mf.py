"""Pacejka Magic-Formula combined-slip tyre (MF-2002 structure, no camber, no turn slip).

Pacejka, "Tire and Vehicle Dynamics", 3rd ed. 2012, sec. 4.3.2, eqs. (4.E9)-(4.E67), with the coefficients
of `scenarios.plant_params.TyreParams` (CommonRoad / ADAMS). With F_z0 the nominal load and
dfz = (F_z - F_z0) / F_z0:

    pure longitudinal  F_x0 = D_x sin(C_x atan(B_x k - E_x (B_x k - atan(B_x k)))) + S_Vx,  k = kappa + S_Hx
                       D_x = mu_x F_z,  mu_x = mu (1 + p_dx2 / p_dx1 dfz),  B_x = p_kx1 F_z / (C_x D_x)
    pure lateral       F_y0 = D_y sin(C_y atan(B_y a - E_y (B_y a - atan(B_y a)))) + S_Vy,  a = alpha + S_Hy
                       D_y = mu_y F_z,  mu_y = mu (1 + p_dy2 / p_dy1 dfz),  B_y = K_y / (C_y D_y)
                       K_y = p_ky1 F_z0 sin(2 atan(F_z / (p_ky2 F_z0))) / sin(2 atan(1 / p_ky2))
    combined           F_x = G_xa F_x0,   G_xa = cos(C_xa atan(B_xa a_s - E_xa(...))) / (same at a_s = S_Hxa)
                       F_y = G_yk F_y0 + S_Vyk,  G_yk likewise in k_s = kappa + S_Hyk
                       (G's slips scaled by p_d1 / mu: the similarity method, see below)

Road friction: mu is the *peak friction coefficient at the nominal load*, in both directions (Pacejka's
lambda_mux = mu / p_dx1, lambda_muy = mu / p_dy1). Slip stiffnesses (K_x, K_y) do not depend on mu, so the
peak slip shrinks with mu, as a brush model predicts: F(slip; mu) = (mu / p_d1) F_measured(slip p_d1 / mu)
exactly for pure slip. The combined-slip weights G are evaluated at the same scaled slips (Pacejka's
similarity method, sec. 4.3.3), so the friction ellipse keeps its measured shape on every road.

Robustness: every B is computed as a stiffness per load over a friction coefficient (no division by F_z);
F_z is clipped at 0 (a lifted wheel gives exactly zero force); G_xa, G_yk are clipped at 0 (the fitted
cosines turn negative at very large combined slip, which would reverse the force); no sqrt or division can
see a zero argument. So the forces are finite for all finite inputs, including zero speed and zero load.

One coefficient object (`MagicFormula`) serves two evaluators with the same equations: `forces` (numpy,
vectorised over any shape, e.g. the four wheels) and `forces_scalar` (plain floats; the plant's inner loop,
where numpy's per-call overhead on 4-element arrays would dominate).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from scenarios.plant_params import TyreParams


class _ScalarMath:
    """The few numpy functions the formulas use, for Python floats."""

    sin = staticmethod(math.sin)
    cos = staticmethod(math.cos)
    atan = staticmethod(math.atan)

    @staticmethod
    def maximum(a: float, b: float) -> float:
        return a if a > b else b


@dataclass(frozen=True)
class MagicFormula:
    """Effective coefficients of one tyre (offsets applied or zeroed), ready to evaluate."""

    mu_ref_x: float  # p_dx1: peak friction of the measured surface (similarity scaling of combined slip)
    mu_ref_y: float  # p_dy1
    c_x: float
    d_x_ratio: float  # p_dx2 / p_dx1
    e_x: float
    k_x: float  # p_kx1: K_x / F_z
    s_hx: float
    s_vx: float  # S_Vx / F_z
    c_y: float
    d_y_ratio: float
    e_y: float
    k_y_nominal: float  # p_ky1: K_y / F_z at F_z0 (< 0)
    p_ky2: float
    k_y_norm: float  # sin(2 atan(1 / p_ky2))
    s_hy: float
    s_vy: float  # S_Vy / F_z
    r_bx1: float
    r_bx2: float
    r_cx1: float
    r_ex1: float
    r_hx1: float
    r_by1: float
    r_by2: float
    r_by3: float
    r_cy1: float
    r_ey1: float
    r_hy1: float
    r_vy1: float
    r_vy4: float
    r_vy5: float
    r_vy6: float
    fz0: float
    g_x0: float  # G_xa denominator (its value at alpha = 0)
    g_y0: float  # G_yk denominator (its value at kappa = 0)
    peak_x_arg: float  # x* with C_x atan(x* - E_x (x* - atan x*)) = pi / 2: peak slip kappa* = x* / B_x

    @classmethod
    def from_params(cls, p: TyreParams) -> MagicFormula:
        on = 1.0 if p.use_offsets else 0.0

        def g0(b: float, c: float, e: float, s: float) -> float:
            bs = b * s
            return math.cos(c * math.atan(bs - e * (bs - math.atan(bs))))

        # Newton on h(x) = (1 - E) x + E atan x - tan(pi / (2 C)) (monotone for E <= 1).
        target = math.tan(math.pi / (2 * p.p_cx1)) if p.p_cx1 > 1 else 1e3
        x = 1.0
        for _ in range(50):
            h = (1 - p.p_ex1) * x + p.p_ex1 * math.atan(x) - target
            x -= h / ((1 - p.p_ex1) + p.p_ex1 / (1 + x * x))
        return cls(
            mu_ref_x=p.p_dx1, mu_ref_y=p.p_dy1,
            c_x=p.p_cx1, d_x_ratio=p.p_dx2 / p.p_dx1, e_x=p.p_ex1, k_x=p.p_kx1,
            s_hx=on * p.p_hx1, s_vx=on * p.p_vx1,
            c_y=p.p_cy1, d_y_ratio=p.p_dy2 / p.p_dy1, e_y=p.p_ey1, k_y_nominal=p.p_ky1, p_ky2=p.p_ky2,
            k_y_norm=math.sin(2 * math.atan(1 / p.p_ky2)) if p.p_ky2 > 0 else 1.0,
            s_hy=on * p.p_hy1, s_vy=on * p.p_vy1,
            r_bx1=p.r_bx1, r_bx2=p.r_bx2, r_cx1=p.r_cx1, r_ex1=p.r_ex1, r_hx1=on * p.r_hx1,
            r_by1=p.r_by1, r_by2=p.r_by2, r_by3=on * p.r_by3, r_cy1=p.r_cy1, r_ey1=p.r_ey1,
            r_hy1=on * p.r_hy1, r_vy1=on * p.r_vy1, r_vy4=p.r_vy4, r_vy5=p.r_vy5, r_vy6=p.r_vy6,
            fz0=p.nominal_load_n,
            g_x0=g0(p.r_bx1, p.r_cx1, p.r_ex1, on * p.r_hx1),
            g_y0=g0(p.r_by1, p.r_cy1, p.r_ey1, on * p.r_hy1),
            peak_x_arg=x,
        )

    # ------------------------------------------------------------------------------------------------------
    def _eval(self, kappa, alpha, fz, mu, xp):
        fz = xp.maximum(fz, 0.0)
        dfz = (fz - self.fz0) / self.fz0
        atan, sin, cos = xp.atan, xp.sin, xp.cos
        # Friction coefficients; floored at 10 % of mu so a huge load cannot flip their sign.
        mu_x = xp.maximum(mu * (1.0 + self.d_x_ratio * dfz), 0.1 * mu)
        mu_y = xp.maximum(mu * (1.0 + self.d_y_ratio * dfz), 0.1 * mu)
        # pure longitudinal
        b_x = self.k_x / (self.c_x * mu_x)
        k = kappa + self.s_hx
        bk = b_x * k
        fx0 = mu_x * fz * sin(self.c_x * atan(bk - self.e_x * (bk - atan(bk)))) + self.s_vx * fz
        # pure lateral; K_y / F_z at F_z -> 0 tends to 2 p_ky1 / (p_ky2 norm), the floor avoids 0 / 0
        if self.p_ky2 > 0:
            ratio = xp.maximum(fz, 1e-3 * self.fz0) / (self.p_ky2 * self.fz0)
            ky_per_fz = self.k_y_nominal * sin(2.0 * atan(ratio)) / (self.k_y_norm * self.p_ky2 * ratio)
        else:
            ky_per_fz = self.k_y_nominal
        b_y = ky_per_fz / (self.c_y * mu_y)
        a = alpha + self.s_hy
        ba = b_y * a
        fy0 = mu_y * fz * sin(self.c_y * atan(ba - self.e_y * (ba - atan(ba)))) + self.s_vy * fz
        # Combined-slip weights, evaluated at slips scaled by p_d1 / mu (similarity: on a road of friction
        # mu the pure-slip curves are the measured ones stretched by mu / p_d1 in slip; the weights must
        # follow, else a low-mu tyre would keep most of F_x at its (small) peak slip angle).
        kappa_c = kappa * (self.mu_ref_x / mu)
        alpha_c = alpha * (self.mu_ref_y / mu)
        b_xa = self.r_bx1 * cos(atan(self.r_bx2 * kappa_c))
        a_s = b_xa * (alpha_c + self.r_hx1)
        g_xa = xp.maximum(cos(self.r_cx1 * atan(a_s - self.r_ex1 * (a_s - atan(a_s)))) / self.g_x0, 0.0)
        b_yk = self.r_by1 * cos(atan(self.r_by2 * (alpha_c - self.r_by3)))
        k_s = b_yk * (kappa_c + self.r_hy1)
        g_yk = xp.maximum(cos(self.r_cy1 * atan(k_s - self.r_ey1 * (k_s - atan(k_s)))) / self.g_y0, 0.0)
        fy = g_yk * fy0
        if self.r_vy1 != 0.0:
            s_vyk = (mu_y * fz * self.r_vy1 * cos(atan(self.r_vy4 * alpha_c))
                     * sin(self.r_vy5 * atan(self.r_vy6 * kappa_c)))
            fy = fy + s_vyk
        return g_xa * fx0, fy

    def forces(self, kappa, alpha_rad, fz_n, mu) -> tuple[np.ndarray, np.ndarray]:
        """(F_x, F_y) [N] in the wheel frame; arguments broadcast (e.g. shape (4,) for the four wheels).

        kappa: slip ratio [-] (> 0 driving); alpha_rad: slip angle [rad] (> 0: contact point moves left,
        force to the right); fz_n: normal load [N]; mu: peak road friction at the nominal load [-].
        """
        kappa, alpha_rad, fz_n, mu = (np.asarray(v, dtype=float) for v in (kappa, alpha_rad, fz_n, mu))
        return self._eval(kappa, alpha_rad, fz_n, mu, np)

    def forces_scalar(self, kappa: float, alpha_rad: float, fz_n: float, mu: float) -> tuple[float, float]:
        """`forces` for one wheel, plain Python floats (same equations, ~10x faster than numpy per call)."""
        return self._eval(kappa, alpha_rad, fz_n, mu, _ScalarMath)

    def peak_slip(self, fz_n: float, mu: float) -> float:
        """Slip ratio kappa* > 0 of the pure-longitudinal force peak at load fz_n and friction mu."""
        dfz = (max(fz_n, 0.0) - self.fz0) / self.fz0
        mu_x = max(mu * (1.0 + self.d_x_ratio * dfz), 0.1 * mu)
        return self.peak_x_arg * self.c_x * mu_x / self.k_x
