"""Independent integration of a plan and its Eq. 7.1 score (SPEC §6).

The plan's controls are played back through the equations of motion (scipy DOP853, or
CasADi/CVODES compiled for the plan's own interpolant — the planner's acceptance check —,
rtol = atol = 1e-10 on canonical magnitudes), segment by segment, either with the plan's own
interpolant (barycentric Lagrange per LGL segment: what the collocation assumed) or with a
cubic spline through the nodal controls (what the thesis did). Phase switches are flown like
the vehicle would: the tank and its ME propellant drop at separation (mass from the
*integrated* state), and entry starts from the integrated state with the plan's entry α and bank.

Eq. 7.1, seven terms, summed:
  1 max a² in phase 1 / a_max²     2 max Qdot in phase 3 / Qdot_max   3 max q in phase 3 / q_max
  4 max a² in phase 3 / a_max²     5 1000 |e_f,opt − e_f,int| / |e_f,opt|
  6 |θ_f,opt − θ_f,int| / e_TAEM   7 |φ_f,opt − φ_f,int| / e_TAEM
Terms 1–4 are properties of the plan (evaluated densely on its interpolant, nominal
aerodynamics — as in the thesis, whose perturbed tables repeat them unchanged); 5–7 compare
the plan with its integration (with optionally scaled entry CL/CD for the robustness study).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from functools import partial

import numpy as np
from scipy.interpolate import CubicSpline

from . import dynamics as dyn
from . import playback
from .integrate import Arc, integrate_phase
from .lgl import barycentric_weights, lgl_nodes
from .solution import PhaseSolution, Solution
from .vehicle import environment as env

CONTROL_MODES = ("plan", "spline")
RTOL = 1e-10  # integration tolerance (rtol = atol on canonical magnitudes)
INTEGRATORS = ("scipy", "cvodes")


@dataclass
class Score:
    """Eq. 7.1 terms (index 0 = term 1), total, and the integrated trajectory."""

    terms: tuple[float, ...]
    total: float
    control: str
    cl_scale: float
    cd_scale: float
    final_plan: dict
    final_integrated: dict
    arcs: list[Arc] = field(repr=False, default_factory=list)

    def as_dict(self) -> dict:
        d = {f"term{i + 1}": float(v) for i, v in enumerate(self.terms)}
        d["total"] = float(self.total)
        return d


def _segment_control_interpolant(ps: PhaseSolution, seg: int):
    """u(t) of one segment: the plan's own Lagrange polynomial through its LGL nodes, with the
    barycentric weights computed once (this is the integrator's hot path)."""
    a, N = ps.seg_start[seg], ps.mesh.nodes[seg]
    ta, tb = ps.segment_bounds()[seg]
    tau = lgl_nodes(N)
    lam = barycentric_weights(tau)
    U = ps.u[a:a + N + 1]
    span = (tb - ta) if tb > ta else 1.0

    def u_of_t(t, x=None):
        s = 2.0 * (t - ta) / span - 1.0
        d = s - tau
        k = np.flatnonzero(d == 0.0)
        if k.size:
            return U[k[0]].copy()
        c = lam / d
        return (c @ U) / c.sum()

    return u_of_t


def _control_fn(ps: PhaseSolution, mode: str, seg: int):
    if mode == "plan":
        return _segment_control_interpolant(ps, seg)
    spline = CubicSpline(ps.t, ps.u, axis=0) if len(ps.t) > 3 else None
    if spline is None:
        return _segment_control_interpolant(ps, seg)
    return lambda t, x: spline(t)


def _fly_phase(veh, ps: PhaseSolution, x0, mode, cl_scale, cd_scale, t_eval_per_seg=0, rtol=RTOL,
               integrator="scipy") -> Arc:
    """Integrate one phase segment by segment (control kinks sit on segment boundaries)."""
    if integrator == "cvodes" and mode == "plan":
        return playback.fly_phase(veh, ps, x0, rtol, cl_scale, cd_scale, n_out=t_eval_per_seg or None)
    kw = {"cl_scale": cl_scale, "cd_scale": cd_scale} if ps.name == "entry" else {}
    kw.update(rtol=rtol, atol=rtol)
    if ps.duration <= 1e-6:  # a vanished phase is a point
        return Arc(ps.name, np.array([ps.t0]), np.asarray(x0, float)[None, :], ps.u[:1].copy())
    ts, xs, us = [], [], []
    x = np.asarray(x0, dtype=float)
    for s, (a, b) in enumerate(ps.segment_bounds()):
        te = np.linspace(a, b, t_eval_per_seg) if t_eval_per_seg else None
        arc = integrate_phase(veh, ps.name, x, a, b, _control_fn(ps, mode, s), t_eval=te, **kw)
        ts.append(arc.t), xs.append(arc.x), us.append(arc.u)
        x = arc.final
    return Arc(ps.name, np.concatenate(ts), np.vstack(xs), np.vstack(us))


def fly_plan(veh, sol, control: str = "plan", cl_scale: float = 1.0, cd_scale: float = 1.0,
             x0: np.ndarray | None = None, t_eval_per_seg: int = 0, rtol: float = RTOL,
             integrator: str = "scipy") -> list[Arc]:
    """Integrate the plan's phases with its controls; x0 overrides the first phase's start.
    sol: a Solution or a mapping {phase name: PhaseSolution}; rtol (= atol, canonical units)
    of the integrator: "scipy" (DOP853, dense output at its steps) or "cvodes" (compiled,
    `playback`; plan controls only, output at N + 1 points per segment)."""
    if control not in CONTROL_MODES:
        raise ValueError(f"control must be one of {CONTROL_MODES}, got {control!r}")
    if integrator not in INTEGRATORS:
        raise ValueError(f"integrator must be one of {INTEGRATORS}, got {integrator!r}")
    fly = partial(_fly_phase, mode=control, cl_scale=cl_scale, cd_scale=cd_scale, t_eval_per_seg=t_eval_per_seg,
                  rtol=rtol, integrator=integrator)
    phases = sol.phases if isinstance(sol, Solution) else sol
    if "ascent" not in phases:  # an entry-only re-plan: glide from its own initial state
        ent_p = phases["entry"]
        x = ent_p.x[0] if x0 is None else np.asarray(x0, float)
        return [fly(veh, ent_p, x)]
    asc_p, oms_p, ent_p = (phases[n] for n in ("ascent", "oms", "entry"))
    x = asc_p.x[0] if x0 is None else np.asarray(x0, float)
    asc = fly(veh, asc_p, x)
    xa = dict(zip(dyn.ASCENT_STATES, asc.final))
    x2 = np.concatenate([asc.final[:6], [float(dyn.separation_mass(xa, veh))]])
    oms = fly(veh, oms_p, x2)
    x3 = np.concatenate([oms.final, ent_p.x[0, 7:9]])  # plan's entry alpha and bank
    ent = fly(veh, ent_p, x3)
    return [asc, oms, ent]


def _dense(ps: PhaseSolution, per_segment: int = 12):
    if ps.duration <= 0:
        return ps.x, ps.u
    xs, us = [], []
    for s, (a, b) in enumerate(ps.segment_bounds()):
        x, u = ps.interpolate_segment(s, np.linspace(a, b, per_segment))
        xs.append(x), us.append(u)
    return np.vstack(xs), np.vstack(us)


def plan_load_terms(veh, sol: Solution) -> tuple[float, float, float, float]:
    """Eq. 7.1 terms 1–4 from the plan (dense on its interpolant, nominal aerodynamics);
    term 1 is 0 for an entry-only re-plan (no phase 1 left)."""
    a1 = 0.0
    if "ascent" in sol.phases:
        X1, U1 = _dense(sol.phases["ascent"])
        a1 = max(float(dyn.ascent_sensed_acceleration_sq(dict(zip(dyn.ASCENT_STATES, x)),
                                                         dict(zip(dyn.ASCENT_CONTROLS, u)), veh))
                 for x, u in zip(X1, U1))
    X3, _ = _dense(sol.phases["entry"])
    loads = [dyn.entry_loads(dict(zip(dyn.ENTRY_STATES, x)), veh) for x in X3]
    return (a1 / veh.a_max ** 2,
            max(float(L["qdot"]) for L in loads) / veh.qdot_max,
            max(float(L["q"]) for L in loads) / veh.q_max,
            max(float(L["accel_sq"]) for L in loads) / veh.a_max ** 2)


def _final(veh, x) -> dict:
    return {"r": float(x[0]), "h": float(x[0] - veh.Re), "theta": float(x[1]), "phi": float(x[2]),
            "v": float(x[3]), "gamma": float(x[4]), "chi": float(x[5]),
            "energy": float(env.energy(x[0], x[3], veh.mu))}


def score_plan(veh, sol: Solution, control: str = "plan", cl_scale: float = 1.0,
               cd_scale: float = 1.0, load_terms: tuple | None = None, rtol: float = RTOL,
               integrator: str = "scipy") -> Score:
    """Eq. 7.1 for one plan (see module docstring); rtol and integrator of the playback (fly_plan)."""
    arcs = fly_plan(veh, sol, control, cl_scale, cd_scale, rtol=rtol, integrator=integrator)
    fo, fi = _final(veh, sol.phases["entry"].x[-1]), _final(veh, arcs[-1].final)
    e_box = veh.taem_box_half_width
    t14 = plan_load_terms(veh, sol) if load_terms is None else tuple(load_terms)
    terms = t14 + (1000.0 * abs(fo["energy"] - fi["energy"]) / abs(fo["energy"]),
                   abs(fo["theta"] - fi["theta"]) / e_box,
                   abs(fo["phi"] - fi["phi"]) / e_box)
    return Score(tuple(float(t) for t in terms), float(sum(terms)), control, cl_scale, cd_scale, fo, fi, arcs)
