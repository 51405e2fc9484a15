"""Segment meshes, error estimate between nodes, and the mesh-refinement loop."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .lgl import barycentric_interpolate, barycentric_weights, lgl_nodes


@dataclass(frozen=True)
class Mesh:
    """Phase mesh: segment length fractions (sum 1) and LGL degree N per segment."""

    segments: tuple[float, ...]
    nodes: tuple[int, ...]

    def __init__(self, segments, nodes):
        seg = tuple(float(s) for s in segments)
        nod = tuple(int(n) for n in nodes)
        if len(seg) != len(nod) or not seg:
            raise ValueError("segments and nodes must have the same non-zero length")
        if abs(sum(seg) - 1.0) > 1e-9 or min(seg) <= 0:
            raise ValueError(f"segment fractions must be positive and sum to 1, got {seg}")
        if min(nod) < 1:
            raise ValueError("each segment needs N >= 1")
        total = sum(seg)
        object.__setattr__(self, "segments", tuple(s / total for s in seg))
        object.__setattr__(self, "nodes", nod)

    @staticmethod
    def uniform(n_segments: int, N: int) -> "Mesh":
        return Mesh([1.0 / n_segments] * n_segments, [N] * n_segments)

    @property
    def n_nodes(self) -> int:
        """Number of distinct nodes (segments share their boundary node)."""
        return sum(self.nodes) + 1

    def key(self) -> tuple:
        return (tuple(round(s, 12) for s in self.segments), self.nodes)

    def coarsened(self) -> "Mesh":
        """Mesh with each pair of neighbouring segments merged (degree: the larger of the two):
        about half the nodes, and every one of its segment boundaries is one of this mesh's.
        The first stage of a mesh-sequenced solve (coarse, then this mesh from it)."""
        seg, nod = list(self.segments), list(self.nodes)
        return Mesh([sum(seg[i:i + 2]) for i in range(0, len(seg), 2)],
                    [max(nod[i:i + 2]) for i in range(0, len(nod), 2)])


# ---------------------------------------------------------------------------------------------
# Error estimate


def _phase_dynamics_function(problem, phase):
    """Numeric f(x, u, p, t) -> dx/dt (physical) for one phase."""
    import casadi as ca

    from .problem import NodeVars

    x = ca.SX.sym("x", len(phase.states))
    u = ca.SX.sym("u", len(phase.controls))
    p = ca.SX.sym("p", len(problem.parameters))
    t = ca.SX.sym("t")
    nv = NodeVars(
        x={n: x[i] for i, n in enumerate(phase.states)},
        u={n: u[i] for i, n in enumerate(phase.controls)},
        p={n: p[i] for i, n in enumerate(problem.parameters)},
        t=t,
    )
    rhs = phase.dynamics(nv)
    f = ca.Function("f", [x, u, p, t], [ca.vertcat(*[rhs[n] for n in phase.states])])
    return lambda xx, uu, pp, tt: np.asarray(f(xx, uu, pp, tt)).ravel()


def _segment_rhs(f, pvec, tau, U, ta, tb):
    """(t, x) -> dynamics with the segment's Lagrange control interpolant (nodes tau on [-1, 1],
    node controls U), its barycentric weights computed once per segment, not per call (the
    integrator calls this ~10^4 times per plan)."""
    lam = barycentric_weights(tau)
    scale = 2.0 / (tb - ta)

    def rhs(t, x):
        return f(x, barycentric_interpolate(tau, U, (t - ta) * scale - 1.0, lam), pvec, t)
    return rhs


def estimate_errors(problem, solution, n_check: int | None = None, rtol: float = 1e-10):
    """Per phase, per segment: max over states and check points of |x_ivp - x_interp| / scale.

    x_ivp integrates the dynamics from the segment start (interpolated state) with the
    interpolated control (scipy solve_ivp, DOP853, tight tolerances); check points are
    n_check (default 2N+3) points strictly between the nodes.
    Returns {phase: np.ndarray(n_segments)} (dimensionless).
    """
    from scipy.integrate import solve_ivp

    pvec = np.array([solution.params[k] for k in problem.parameters], dtype=float)
    out = {}
    for phase in problem.phases:
        ps = solution.phases[phase.name]
        f = _phase_dynamics_function(problem, phase)
        sx = phase.state_scales()
        errs = []
        for s, (ta, tb) in enumerate(ps.segment_bounds()):
            N = ps.mesh.nodes[s]
            if tb - ta <= 1e-12 * max(1.0, abs(tb)):
                errs.append(0.0)
                continue
            m = n_check or 2 * N + 3
            tq = ta + (tb - ta) * (np.arange(1, m + 1) - 0.5) / m
            x0 = ps.interpolate_segment(s, np.array([ta]))[0][0]
            a = ps.seg_start[s]
            rhs = _segment_rhs(f, pvec, lgl_nodes(N), ps.u[a: a + N + 1], ta, tb)

            sol = solve_ivp(rhs, (ta, tb), x0, method="DOP853", t_eval=tq, rtol=rtol,
                            atol=1e-12 * sx)
            if not sol.success:
                errs.append(math.inf)
                continue
            xi = ps.interpolate_segment(s, tq)[0]
            errs.append(float(np.max(np.abs(sol.y.T - xi) / sx)))
        out[phase.name] = np.array(errs)
    return out


def refine_mesh(mesh: Mesh, errors, tol: float, n_max: int = 12, n_min: int = 4) -> Mesh:
    """p-then-h refinement of the segments whose error exceeds tol.

    Raise N by ceil(log10(err/tol)) + 1 (spectral convergence ~ one digit per node) while
    N stays <= n_max; otherwise split the segment into halves of degree max(n_min, N//2 + 1).
    """
    segs, nods = [], []
    for frac, N, err in zip(mesh.segments, mesh.nodes, errors):
        if not err > tol:
            segs.append(frac)
            nods.append(N)
            continue
        inc = int(math.ceil(math.log10(err / tol))) + 1 if math.isfinite(err) else n_max
        if N + inc <= n_max:
            segs.append(frac)
            nods.append(N + inc)
        else:
            segs += [frac / 2, frac / 2]
            nods += [max(n_min, N // 2 + 1)] * 2
    return Mesh(segs, nods)
