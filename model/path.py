"""Reference path parametrised by arc length, with contouring and lag errors (Liniger et al. 2015).

A path is a chain of at most `n_slots` segments, lines (curvature 0) and circular arcs, stored as rows
`[s_start_m, x_m, y_m, psi_rad, curvature_1pm]` (start arc length, start pose, constant curvature). The
last used segment extends beyond its end, and the first one before its start, so any theta is defined.
Unused slots start at `UNUSED_SEGMENT_S_M` and are never selected.

For a path position theta the reference point is (x_r, y_r) with tangent angle phi, and

    e_c = sin(phi) (X - x_r) - cos(phi) (Y - y_r)      contouring error (positive right of the path)
    e_l = -cos(phi) (X - x_r) - sin(phi) (Y - y_r)     lag error

(A. Liniger, A. Domahidi, M. Morari, "Optimization-based autonomous racing of 1:43 scale RC cars",
Optimal Control Applications and Methods 36(5), 2015, eqs. 6-7.) The signed lateral offset used for the
road edges is d = -e_c (positive left). Road edges are signed lateral offsets `left_edge_m > right_edge_m`.

Symbolically the segment is chosen first by comparisons (cheap selects), then the arc is evaluated once:
    x = x0 + s sinc(k s / 2) cos(psi0 + k s / 2),  y = y0 + s sinc(k s / 2) sin(psi0 + k s / 2),
    phi = psi0 + k s,   s = theta - s_start,
which is exact for lines (k = 0) and arcs alike and has no division by the curvature.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

SX = Any

SEGMENT_COLUMNS = ("s_start_m", "x_m", "y_m", "psi_rad", "curvature_1pm")
UNUSED_SEGMENT_S_M = 1.0e9


@dataclass(frozen=True)
class ReferencePath:
    """A numeric reference path: segment rows (n, 5) as in the module docstring, plus road edges [m]."""

    segments: np.ndarray
    left_edge_m: float = 5.25  # two 3.5 m lanes, path on the centre of the right lane
    right_edge_m: float = -1.75

    def __post_init__(self) -> None:
        seg = np.atleast_2d(np.asarray(self.segments, dtype=float))
        if seg.ndim != 2 or seg.shape[1] != len(SEGMENT_COLUMNS) or seg.shape[0] == 0:
            raise ValueError(f"ReferencePath.segments must have shape (n >= 1, 5) with columns "
                             f"{SEGMENT_COLUMNS}, got {seg.shape}")
        if not np.all(np.isfinite(seg)):
            raise ValueError("ReferencePath.segments must be finite")
        if np.any(np.diff(seg[:, 0]) <= 0):
            raise ValueError(f"ReferencePath.segments: s_start_m must increase, got {seg[:, 0].tolist()}")
        if not self.left_edge_m > self.right_edge_m:
            raise ValueError(f"ReferencePath.left_edge_m = {self.left_edge_m} must be > right_edge_m = "
                             f"{self.right_edge_m}")
        object.__setattr__(self, "segments", seg)
        # plain-float copies for the scalar paths (`_point_scalar`, `nearest_s`: every control step)
        object.__setattr__(self, "_rows", [tuple(r) for r in seg.tolist()])
        object.__setattr__(self, "_starts", seg[:, 0].tolist())

    # --- construction -------------------------------------------------------------------------------
    @classmethod
    def straight(cls, x0_m: float = 0.0, y0_m: float = 0.0, psi0_rad: float = 0.0, **edges: float):
        return cls(np.array([[0.0, x0_m, y0_m, psi0_rad, 0.0]]), **edges)

    @classmethod
    def from_pieces(cls, pieces: list[tuple[float, float]], x0_m: float = 0.0, y0_m: float = 0.0,
                    psi0_rad: float = 0.0, **edges: float) -> ReferencePath:
        """Chain pieces `(length_m, curvature_1pm)`; curvature 0 is a line, > 0 turns left."""
        rows, s, x, y, psi = [], 0.0, x0_m, y0_m, psi0_rad
        for length, kappa in pieces:
            if not length > 0:
                raise ValueError(f"ReferencePath piece length must be > 0, got {length}")
            rows.append([s, x, y, psi, kappa])
            x, y, psi = _arc_end(x, y, psi, kappa, length)
            s += length
        return cls(np.array(rows), **edges)

    # --- numeric evaluation (plots, scenarios, tests) -----------------------------------------------
    def point(self, s_m: np.ndarray | float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(x, y, phi) at arc lengths s_m (numpy, vectorised; a Python float gives floats, computed alike)."""
        if isinstance(s_m, float | int):  # scalar fast path (every control step): plain floats
            return self._point_scalar(float(s_m))
        s = np.asarray(s_m, dtype=float)
        idx = np.clip(np.searchsorted(self.segments[:, 0], s, side="right") - 1, 0, len(self.segments) - 1)
        s0, x0, y0, p0, k = (self.segments[idx, j] for j in range(5))
        ds = s - s0
        half = 0.5 * k * ds
        chord = ds * np.sinc(half / np.pi)
        return x0 + chord * np.cos(p0 + half), y0 + chord * np.sin(p0 + half), p0 + k * ds

    def _point_scalar(self, s: float) -> tuple[float, float, float]:
        starts = self._starts
        i = min(max(bisect.bisect_right(starts, s) - 1, 0), len(starts) - 1)
        return _on_segment(*self._rows[i], s)

    def project(self, x_m: float, y_m: float, s_guess_m: float, window_m: float = 30.0) -> float:
        """Arc length of the path point closest to (x, y), searched within s_guess +- window [m]."""
        s = np.linspace(s_guess_m - window_m, s_guess_m + window_m, 601)
        px, py, _ = self.point(s)
        i = int(np.argmin((px - x_m) ** 2 + (py - y_m) ** 2))
        fine = np.linspace(s[max(i - 1, 0)], s[min(i + 1, len(s) - 1)], 101)
        px, py, _ = self.point(fine)
        return float(fine[int(np.argmin((px - x_m) ** 2 + (py - y_m) ** 2))])

    def nearest_s(self, x_m: float, y_m: float, s_lo_m: float, s_hi_m: float) -> float:
        """Arc length in [s_lo, s_hi] of the path point closest to (x, y), in closed form per segment (the
        exact minimiser on each line or arc piece, or an end of the piece's part in the interval); the first
        segment extends before its start and the last beyond its end, as everywhere. A cheap, exact
        alternative to `project` for callers that know the interval (every control step)."""
        rows, starts = self._rows, self._starts
        best_s, best_d2 = float(s_lo_m), math.inf
        for i, (s0, x0, y0, p0, k) in enumerate(rows):
            lo = s_lo_m if i == 0 else max(s_lo_m, s0)
            hi = s_hi_m if i == len(rows) - 1 else min(s_hi_m, starts[i + 1])
            if lo > hi:
                continue
            if k == 0.0:
                cands = [min(max(s0 + (x_m - x0) * math.cos(p0) + (y_m - y0) * math.sin(p0), lo), hi)]
            else:
                cx, cy = x0 - math.sin(p0) / k, y0 + math.cos(p0) / k  # centre of the arc
                tangent = math.atan2(y_m - cy, x_m - cx) + math.copysign(0.5 * math.pi, k)
                period = 2.0 * math.pi / abs(k)
                ds = (tangent - p0) / k  # one arc length with the point's tangent angle; others +- periods
                ds_in = (lo - s0) + (ds - (lo - s0)) % period
                cands = [lo, hi] + ([s0 + ds_in] if s0 + ds_in <= hi else [])
            for c in cands:
                px, py, _ = _on_segment(s0, x0, y0, p0, k, c)
                d2 = (px - x_m) ** 2 + (py - y_m) ** 2
                if d2 < best_d2:
                    best_s, best_d2 = c, d2
        return best_s

    def lateral_offset(self, x_m: float, y_m: float, s_m: float) -> float:
        """Signed lateral offset (left positive) of (x, y) from the path point at s [m]."""
        px, py, phi = self.point(s_m)
        return float(-math.sin(phi) * (x_m - px) + math.cos(phi) * (y_m - py))

    def edge_polyline(self, s_m: np.ndarray, offset_m: float) -> tuple[np.ndarray, np.ndarray]:
        """Points at a signed lateral offset (left positive) along the path, for drawing."""
        x, y, phi = self.point(s_m)
        return x - offset_m * np.sin(phi), y + offset_m * np.cos(phi)

    def padded(self, n_slots: int) -> np.ndarray:
        """Segment rows padded with unused slots to (n_slots, 5) for the flat parameter vector."""
        n = len(self.segments)
        if n > n_slots:
            raise ValueError(f"path has {n} segments but the model was built with {n_slots} slots "
                             f"(build_step(n_path_segments={n}))")
        out = np.zeros((n_slots, 5))
        out[:n] = self.segments
        out[n:, 0] = UNUSED_SEGMENT_S_M + np.arange(n_slots - n)
        return out


def _on_segment(s0: float, x0: float, y0: float, p0: float, k: float, s: float) -> tuple[float, float, float]:
    """(x, y, phi) at arc length s on the segment row `[s0, x0, y0, p0, k]` (extended beyond its ends)."""
    ds = s - s0
    half = 0.5 * k * ds
    chord = ds * (math.sin(half) / half if half != 0.0 else 1.0)  # ds sinc(half / pi)
    return x0 + chord * math.cos(p0 + half), y0 + chord * math.sin(p0 + half), p0 + k * ds


def _arc_end(x: float, y: float, psi: float, kappa: float, length: float) -> tuple[float, float, float]:
    half = 0.5 * kappa * length
    chord = length * float(np.sinc(half / np.pi))
    return x + chord * math.cos(psi + half), y + chord * math.sin(psi + half), psi + kappa * length


# --- symbolic ------------------------------------------------------------------------------------------
def _sinc(a: SX) -> SX:
    """sin(a)/a with its Taylor series near 0 (both branches finite, so no NaN leaks through a select)."""
    import casadi as ca

    small = ca.fabs(a) < 1e-3
    safe = ca.if_else(small, 1.0, a)
    return ca.if_else(small, 1.0 - a * a / 6.0, ca.sin(safe) / safe)


def reference_point(theta_m: SX, segments: list[list[SX]]) -> tuple[SX, SX, SX]:
    """Symbolic (x_r, y_r, phi) at path position theta for segment rows (list of 5-element rows)."""
    import casadi as ca

    chosen = list(segments[0])
    for row in segments[1:]:
        take = theta_m >= row[0]
        chosen = [ca.if_else(take, new, old) for new, old in zip(row, chosen, strict=True)]
    s0, x0, y0, psi0, kappa = chosen
    ds = theta_m - s0
    half = 0.5 * kappa * ds
    chord = ds * _sinc(half)
    return x0 + chord * ca.cos(psi0 + half), y0 + chord * ca.sin(psi0 + half), psi0 + kappa * ds


def contouring_lag(x_m: SX, y_m: SX, ref: tuple[SX, SX, SX]) -> tuple[SX, SX]:
    """(e_c, e_l) of point (x, y) against a reference point (x_r, y_r, phi)."""
    import casadi as ca

    xr, yr, phi = ref
    s, c = ca.sin(phi), ca.cos(phi)
    return s * (x_m - xr) - c * (y_m - yr), -c * (x_m - xr) - s * (y_m - yr)


def lateral_offset(x_m: SX, y_m: SX, ref: tuple[SX, SX, SX]) -> SX:
    """Signed lateral offset d = -e_c (positive left of the path) [m]."""
    import casadi as ca

    xr, yr, phi = ref
    return -ca.sin(phi) * (x_m - xr) + ca.cos(phi) * (y_m - yr)
