"""Solution of a transcribed problem: per-phase node values, interpolation, objective split,
solver report and constraint violations by row name."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .lgl import barycentric_matrix, lgl_barycentric_weights, lgl_nodes
from .mesh import Mesh


@dataclass
class PhaseSolution:
    """Node values of one phase (physical units). t: (n,) s; x: (n, nx); u: (n, nu).

    Segments share their boundary node; segment s covers nodes
    seg_start[s] .. seg_start[s] + mesh.nodes[s] (inclusive).
    """

    name: str
    t: np.ndarray
    x: np.ndarray
    u: np.ndarray
    states: list[str]
    controls: list[str]
    t0: float
    tf: float
    mesh: Mesh
    seg_start: list[int] = field(default_factory=list)

    @classmethod
    def from_arrays(cls, name: str, t, x, u, states, controls, seg_start) -> "PhaseSolution":
        """Rebuild from node arrays (e.g. a received plan message). seg_start: node index of
        each segment start; segment degrees follow from the spacing, fractions from t."""
        t, x, u = (np.asarray(a, dtype=float) for a in (t, x, u))
        n = len(t)
        starts = [int(a) for a in seg_start] or [0]
        nodes = [b - a for a, b in zip(starts, starts[1:] + [n - 1])]
        span = t[-1] - t[0]
        edges = [t[a] for a in starts] + [t[-1]]
        fr = [(b - a) / span for a, b in zip(edges, edges[1:])] if span > 0 else [1.0 / len(nodes)] * len(nodes)
        return cls(name, t, x.reshape(n, -1), u.reshape(n, -1), list(states), list(controls),
                   float(t[0]), float(t[-1]), Mesh(fr, nodes), starts)

    @property
    def names(self) -> list[str]:
        return self.states + self.controls

    @property
    def duration(self) -> float:
        return self.tf - self.t0

    def state(self, name: str) -> np.ndarray:
        return self.x[:, self.states.index(name)]

    def control(self, name: str) -> np.ndarray:
        return self.u[:, self.controls.index(name)]

    def segment_bounds(self) -> list[tuple[float, float]]:
        """(t_start, t_end) of every segment, s."""
        return [(self.t[a], self.t[a + N]) for a, N in zip(self.seg_start, self.mesh.nodes)]

    def _segment_eval(self, s: int, phi_local: np.ndarray):
        a, N = self.seg_start[s], self.mesh.nodes[s]
        B = barycentric_matrix(lgl_nodes(N), 2.0 * np.asarray(phi_local, float) - 1.0, lgl_barycentric_weights(N))
        sl = slice(a, a + N + 1)
        return B @ self.x[sl], B @ self.u[sl]

    def interpolate_segment(self, s: int, t) -> tuple[np.ndarray, np.ndarray]:
        """Lagrange interpolant of segment s at times t (s); returns (x (m,nx), u (m,nu))."""
        ta, tb = self.segment_bounds()[s]
        t = np.atleast_1d(np.asarray(t, dtype=float))
        phi = (t - ta) / (tb - ta) if tb > ta else np.zeros_like(t)
        return self._segment_eval(s, phi)

    def interpolate_fraction(self, phi) -> tuple[np.ndarray, np.ndarray]:
        """Interpolant at phase fractions phi in [0, 1] (well defined for zero duration)."""
        phi = np.clip(np.atleast_1d(np.asarray(phi, dtype=float)), 0.0, 1.0)
        edges = np.concatenate([[0.0], np.cumsum(self.mesh.segments)])
        seg = np.clip(np.searchsorted(edges, phi, side="right") - 1, 0, len(self.mesh.nodes) - 1)
        x = np.empty((phi.size, len(self.states)))
        u = np.empty((phi.size, len(self.controls)))
        for s in np.unique(seg):
            m = seg == s
            local = (phi[m] - edges[s]) / (edges[s + 1] - edges[s])
            x[m], u[m] = self._segment_eval(int(s), local)
        return x, u

    def interpolate(self, t) -> tuple[np.ndarray, np.ndarray]:
        """Per-segment barycentric Lagrange interpolant at times t (s): (x (m,nx), u (m,nu))."""
        t = np.atleast_1d(np.asarray(t, dtype=float))
        d = self.duration
        return self.interpolate_fraction((t - self.t0) / d if d > 0 else np.zeros_like(t))


@dataclass
class Solution:
    """Result of Transcription.solve. Scaled violations: rows as the NLP sees them."""

    phases: dict[str, PhaseSolution]
    objective: float
    objective_terms: dict[str, float]
    status: str
    success: bool
    iterations: int
    wall_time_s: float
    solver_stats: dict[str, Any]
    params: dict[str, float]
    x_raw: np.ndarray
    g_raw: np.ndarray
    lam_x: np.ndarray
    lam_g: np.ndarray
    structure_key: Any = None
    variables: dict[str, float] = field(default_factory=dict)  # static decision variables (physical)
    _g_names: list[str] = field(default_factory=list, repr=False)
    _g_bounds: tuple[np.ndarray, np.ndarray] = (np.zeros(0), np.zeros(0))
    _x_names: list[str] = field(default_factory=list, repr=False)
    _x_bounds: tuple[np.ndarray, np.ndarray] = (np.zeros(0), np.zeros(0))

    def _amounts(self):
        lg, ug = self._g_bounds
        lx, ux = self._x_bounds
        with np.errstate(invalid="ignore"):
            vg = np.maximum(np.maximum(lg - self.g_raw, self.g_raw - ug), 0.0)
            vx = np.maximum(np.maximum(lx - self.x_raw, self.x_raw - ux), 0.0)
        vg = np.where(np.isfinite(self.g_raw), vg, np.inf)
        return np.concatenate([vg, vx]), self._g_names + self._x_names

    @property
    def max_violation(self) -> float:
        """Largest scaled violation over all constraint rows and variable bounds."""
        amounts, _ = self._amounts()
        return float(amounts.max()) if amounts.size else 0.0

    def violations(self, top: int = 10, threshold: float = 0.0) -> list[tuple[str, float]]:
        """The `top` largest violations as (row name, scaled amount), largest first."""
        amounts, names = self._amounts()
        order = np.argsort(-amounts, kind="stable")[:top]
        return [(names[i], float(amounts[i])) for i in order if amounts[i] > threshold]

    def duration(self, phase: str) -> float:
        return self.phases[phase].duration
