"""Compiled playback of a plan's controls (CasADi + SUNDIALS CVODES): the acceptance check's
integrator.

One CasADi integrator per (phase, LGL degree N, entry CL/CD scale, tolerance), over one mesh
segment in its normalised time s in [0, 1]:

    dz/ds = (t_b - t_a) f(z * sc, u(tau)) / sc,   tau = 2 s - 1,
    u(tau) = sum_j l_j(tau) U_j   (the plan's own Lagrange polynomial through the segment's
                                   N + 1 nodal controls: what the collocation assumed)

flown as the vehicle can (`actuators`: clipped at the bounds), with f the same
`tal_planner.dynamics` right-hand side as the NLP and the scipy path, and the
state scaled by canonical magnitudes (r / Re, v / v_circ, masses / 1e4 kg) like
`integrate.integrate_phase`, so rtol = atol act on comparable numbers. CVODES (Adams, error
controlled) is a different method from the collocation: an independent check, evaluated in C.
Measured on the thesis plans at rtol 1e-10: the same final states as scipy DOP853 to ~1e-8
(canonical scale; Eq. 7.1 terms 5-7 equal to ~1e-6) in 10-25 ms instead of 90-190 ms.
Units SI, time in s, states / controls in dynamics.*_STATES / *_CONTROLS order.
"""
from __future__ import annotations

import casadi as ca
import numpy as np

from . import actuators
from . import dynamics as dyn
from .integrate import Arc
from .ocp.lgl import lgl_nodes

_CACHE: dict[tuple, tuple[object, ca.Function]] = {}


def state_scales(veh, phase: str) -> np.ndarray:
    """Canonical magnitudes of a phase's states (the integrators' tolerance scale)."""
    names = dyn.PHASES[phase][0]
    return np.array([{"r": veh.Re, "v": veh.v_circ, "m1": 1e4, "m2": 1e4, "m": 1e4}.get(n, 1.0) for n in names])


def _lagrange_basis(tau: ca.SX, nodes: np.ndarray) -> list:
    out = []
    for j, tj in enumerate(nodes):
        lj = 1.0
        for m, tm in enumerate(nodes):
            if m != j:
                lj = lj * (tau - tm) / (tj - tm)
        out.append(lj)
    return out


def segment_integrator(veh, phase: str, N: int, n_out: int, rtol: float = 1e-10,
                       cl_scale: float = 1.0, cd_scale: float = 1.0) -> ca.Function:
    """CasADi integrator (x0 = z0 scaled state, p = [U (N+1 nodal controls, node-major), t_a,
    t_b]) -> xf: the scaled state at n_out equally spaced points of the segment (the last is its
    end). Built once per argument set and process (~0.1 s)."""
    key = (id(veh), phase, int(N), int(n_out), float(rtol), float(cl_scale), float(cd_scale))
    hit = _CACHE.get(key)
    if hit is not None and hit[0] is veh:
        return hit[1]
    sn, cn = dyn.PHASES[phase]
    nx, nu = len(sn), len(cn)
    sc = state_scales(veh, phase)
    z = ca.SX.sym("z", nx)
    s = ca.SX.sym("s")
    U = ca.SX.sym("U", nu * (N + 1))
    ta, tb = ca.SX.sym("ta"), ca.SX.sym("tb")
    basis = _lagrange_basis(2.0 * s - 1.0, lgl_nodes(N))
    u = [sum(basis[j] * U[j * nu + i] for j in range(N + 1)) for i in range(nu)]
    kw = {"cl_scale": cl_scale, "cd_scale": cd_scale} if phase == "entry" else {}
    x = [z[i] * sc[i] for i in range(nx)]
    u = actuators.saturate(veh, phase, u)  # as the vehicle flies it
    rates = dyn.rates_vector(phase, x, u, veh, **kw)
    ode = ca.vertcat(*[(tb - ta) * rates[i] / sc[i] for i in range(nx)])
    dae = {"x": z, "t": s, "p": ca.vertcat(U, ta, tb), "ode": ode}
    grid = list(np.linspace(0.0, 1.0, n_out + 1)[1:])
    opts = {"abstol": rtol, "reltol": rtol, "max_num_steps": 20000,
            "linear_multistep_method": "adams", "nonlinear_solver_iteration": "functional"}
    F = ca.integrator(f"playback_{phase}_{N}", "cvodes", dae, 0.0, grid, opts)
    _CACHE[key] = (veh, F)
    return F


def prepare(veh, meshes: dict, rtol: float = 1e-10) -> None:
    """Build, ahead of time, the integrators that playing back a plan on `meshes` ({phase:
    Mesh}) needs (nominal aerodynamics, N + 1 outputs per segment)."""
    for phase, mesh in meshes.items():
        for N in set(mesh.nodes):
            segment_integrator(veh, phase, N, N + 1, rtol)


def fly_phase(veh, ps, x0, rtol: float = 1e-10, cl_scale: float = 1.0, cd_scale: float = 1.0,
              n_out: int | None = None) -> Arc:
    """Integrate one phase of a plan (a PhaseSolution) from x0 with the plan's own control
    interpolant, segment by segment. n_out: output points per segment (default N + 1)."""
    x = np.asarray(x0, dtype=float)
    if ps.duration <= 1e-6:  # a vanished phase is a point
        return Arc(ps.name, np.array([ps.t0]), x[None, :], ps.u[:1].copy())
    sc = state_scales(veh, ps.name)
    ts, xs, us = [np.array([ps.t0])], [x[None, :]], [ps.u[:1]]
    for seg, (ta, tb) in enumerate(ps.segment_bounds()):
        a, N = ps.seg_start[seg], ps.mesh.nodes[seg]
        k = n_out or N + 1
        F = segment_integrator(veh, ps.name, N, k, rtol, cl_scale, cd_scale)
        U = ps.u[a:a + N + 1]
        out = F(x0=x / sc, p=np.concatenate([U.ravel(), [ta, tb]]))
        Z = np.asarray(out["xf"]).T * sc  # (k, nx)
        tq = np.linspace(ta, tb, k + 1)[1:]
        ts.append(tq), xs.append(Z), us.append(actuators.saturate(veh, ps.name, ps.interpolate_segment(seg, tq)[1]))
        x = Z[-1]
    return Arc(ps.name, np.concatenate(ts), np.vstack(xs), np.vstack(us))
