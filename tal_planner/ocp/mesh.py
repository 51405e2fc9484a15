"""Segment meshes, error estimate between nodes, and the mesh-refinement loop."""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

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


DEGREE_CAP = 12  # controls up to this LGL degree share one compiled integrator per phase
_INTEGRATORS: dict = {}  # (id(problem), phase, degree cap, rtol) -> (problem, casadi integrator)


@lru_cache(maxsize=None)
def chebyshev_coefficients(N: int) -> np.ndarray:
    """(N+1, N+1) matrix C: the Chebyshev coefficients c = C u of the degree-N polynomial through
    values u at the LGL nodes (u(tau) = sum_j c_j T_j(tau), tau in [-1, 1]); once per N, read-only."""
    C = np.linalg.inv(np.polynomial.chebyshev.chebvander(lgl_nodes(N), N))
    C.setflags(write=False)
    return C


def _interval_integrator(problem, phase, cap: int, rtol: float):
    """CasADi CVODES integrator over one stretch [s0, s1] of a segment [ta, tb] (s in [0, 1]):
    x0 = the scaled state x / scale at s0, p = [Chebyshev coefficients of the controls (nu x (cap+1),
    column-major), problem parameters, ta, tb, s0, s1] -> xf = the scaled state at s1. The control
    is the segment's own polynomial (as in the collocation), the dynamics the phase's, unscaled."""
    import casadi as ca

    from .problem import NodeVars

    key = (id(problem), phase.name, cap, float(rtol))
    hit = _INTEGRATORS.get(key)
    if hit is not None and hit[0] is problem:
        return hit[1]
    nx, nu, npar = len(phase.states), len(phase.controls), len(problem.parameters)
    sc = np.asarray(phase.state_scales(), float)
    z, sig = ca.SX.sym("z", nx), ca.SX.sym("sigma")
    C, p = ca.SX.sym("C", nu, cap + 1), ca.SX.sym("p", npar)
    ta, tb, s0, s1 = (ca.SX.sym(n) for n in ("ta", "tb", "s0", "s1"))
    s = s0 + (s1 - s0) * sig
    tau = 2.0 * s - 1.0
    T = [ca.SX(1.0), tau]  # Chebyshev T_j(tau) by the recurrence
    for _ in range(2, cap + 1):
        T.append(2.0 * tau * T[-1] - T[-2])
    u = ca.mtimes(C, ca.vertcat(*T[:cap + 1]))
    x = [z[i] * sc[i] for i in range(nx)]
    nv = NodeVars(x={n: x[i] for i, n in enumerate(phase.states)}, u={n: u[i] for i, n in enumerate(phase.controls)},
                  p={n: p[i] for i, n in enumerate(problem.parameters)}, t=ta + (tb - ta) * s)
    rhs = phase.dynamics(nv)
    ode = ca.vertcat(*[(s1 - s0) * (tb - ta) * rhs[n] / sc[i] for i, n in enumerate(phase.states)])
    dae = {"x": z, "t": sig, "p": ca.vertcat(ca.vec(C), p, ta, tb, s0, s1), "ode": ode}
    opts = {"abstol": 1e-12, "reltol": rtol, "max_num_steps": 100000,
            "linear_multistep_method": "adams", "nonlinear_solver_iteration": "functional"}
    F = ca.integrator(f"mesh_error_{phase.name}_{cap}", "cvodes", dae, 0.0, [1.0], opts)
    _INTEGRATORS[key] = (problem, F)
    return F


def prepare_error_estimates(problem, rtol: float = 1e-10) -> None:
    """Build, ahead of time, the compiled integrators estimate_errors uses (~0.05 s a phase)."""
    for phase in problem.phases:
        _interval_integrator(problem, phase, DEGREE_CAP, rtol)


def estimate_errors(problem, solution, n_check: int | None = None, rtol: float = 1e-10,
                    integrator: str = "cvodes"):
    """Per phase, per segment: max over states and check points of |x_ivp - x_interp| / scale.

    x_ivp integrates the dynamics from the segment start (interpolated state) with the
    segment's control polynomial, at tight tolerances (rtol, absolute 1e-12 of the state
    scale): integrator "cvodes" (compiled CasADi/SUNDIALS, Adams, from check point to check
    point; one integrator per phase) or "scipy" (solve_ivp DOP853, the dynamics called from
    Python: ~20x slower). Check points: n_check (default 2N+3) points strictly between the
    nodes. Returns {phase: np.ndarray(n_segments)} (dimensionless).
    """
    if integrator not in ("cvodes", "scipy"):
        raise ValueError(f"integrator must be 'cvodes' or 'scipy', got {integrator!r}")
    from scipy.integrate import solve_ivp

    pvec = np.array([solution.params[k] for k in problem.parameters], dtype=float)
    out = {}
    for phase in problem.phases:
        ps = solution.phases[phase.name]
        f = _phase_dynamics_function(problem, phase) if integrator == "scipy" else None
        sx = np.asarray(phase.state_scales(), float)
        errs = []
        for s, (ta, tb) in enumerate(ps.segment_bounds()):
            N = ps.mesh.nodes[s]
            if tb - ta <= 1e-12 * max(1.0, abs(tb)):
                errs.append(0.0)
                continue
            m = n_check or 2 * N + 3
            sq = (np.arange(1, m + 1) - 0.5) / m
            tq = ta + (tb - ta) * sq
            x0 = ps.interpolate_segment(s, np.array([ta]))[0][0]
            a = ps.seg_start[s]
            U = ps.u[a: a + N + 1]
            if integrator == "scipy":
                sol = solve_ivp(_segment_rhs(f, pvec, lgl_nodes(N), U, ta, tb), (ta, tb), x0, method="DOP853",
                                t_eval=tq, rtol=rtol, atol=1e-12 * sx)
                if not sol.success:
                    errs.append(math.inf)
                    continue
                X = sol.y.T
            else:
                cap = max(DEGREE_CAP, N)
                F = _interval_integrator(problem, phase, cap, rtol)
                coef = np.zeros((len(phase.controls), cap + 1))
                coef[:, :N + 1] = (chebyshev_coefficients(N) @ U).T
                head = np.concatenate([coef.ravel(order="F"), pvec, [ta, tb]])
                X, z, s_prev = np.empty((m, len(sx))), x0 / sx, 0.0
                try:
                    for q, sk in enumerate(sq):
                        z = np.asarray(F(x0=z, p=np.concatenate([head, [s_prev, sk]]))["xf"]).ravel()
                        X[q], s_prev = z * sx, sk
                except RuntimeError:  # the integrator failed (e.g. a blow-up): no estimate
                    errs.append(math.inf)
                    continue
            xi = ps.interpolate_segment(s, tq)[0]
            errs.append(float(np.max(np.abs(X - xi) / sx)))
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
