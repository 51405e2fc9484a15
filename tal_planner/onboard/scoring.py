"""Independent integration of a plan and its Eq. 7.1 score (SPEC §6).

The plan's controls are played back through the equations of motion (scipy DOP853, or
CasADi/CVODES compiled for the plan's own interpolant — the planner's acceptance check —,
rtol = atol = 1e-10 on canonical magnitudes), segment by segment, either with the plan's own
interpolant (barycentric Lagrange per LGL segment: what the collocation assumed) or with a
cubic spline through the nodal controls (what the thesis did). Phase switches are flown like
the vehicle would: the tank and its ME propellant drop at separation (mass from the
*integrated* state), and entry starts from the integrated state with the plan's entry α and bank.
Controls are flown as the vehicle can (`actuators`: clipped at their bounds). The
entry is flown to the TAEM interface — the h_TAEM crossing (`taem`) — not to the plan's end time:
with the plan's controls up to its end, then (if still above h_TAEM) holding the last attitude.

Eq. 7.1, seven terms, summed:
  1 max a² in phase 1 / a_max²     2 max Qdot in phase 3 / Qdot_max   3 max q in phase 3 / q_max
  4 max a² in phase 3 / a_max²     5 1000 |e_f,opt − e_f,int| / |e_f,opt|
  6 |θ_f,opt − θ_f,int| / e_TAEM   7 |φ_f,opt − φ_f,int| / e_TAEM
Terms 1–4 are properties of the plan: peaks of its interpolant (controls clipped at their
bounds), found by maximisation (sampled, then zoomed in around the best samples), nominal
aerodynamics — as in the thesis, whose perturbed tables repeat them
unchanged; a phase of (near) zero duration contributes 0. Terms 5–7 compare the plan's end with
the flight's TAEM crossing (optionally with scaled entry CL/CD for the robustness study).
Beside the terms, a Score carries the TAEM report at the crossing (`taem.judge`), the flown
trajectory's path-constraint excesses (`path`) and the plan interpolant's control excursions
past their bounds (`control_excursion`).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from functools import partial

import casadi as ca
import numpy as np
from scipy.interpolate import CubicSpline

from tal_planner.vehicle import actuators
from tal_planner.vehicle import dynamics as dyn
from tal_planner.onboard import playback
from tal_planner.onboard import taem
from tal_planner.onboard.integrate import Arc, integrate_phase
from tal_planner.ocp.lgl import lgl_barycentric_weights, lgl_nodes
from tal_planner.ocp.solution import PhaseSolution, Solution
from tal_planner.vehicle import environment as env

CONTROL_MODES = ("plan", "spline")
RTOL = 1e-10  # integration tolerance (rtol = atol on canonical magnitudes)
INTEGRATORS = ("scipy", "cvodes")
VANISHED_S = 1e-3  # a phase shorter than this [s] has no load terms (it flies nothing)
EXTEND_MAX_S = 900.0  # s: a glide still above h_TAEM at the plan's end is flown on this long at most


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
    taem: dict = field(default_factory=dict)  # taem.judge at the flight's h_TAEM crossing
    path: dict = field(default_factory=dict)  # flown path-constraint excesses (path_excess)
    control_excursion: dict = field(default_factory=dict)  # plan interpolant past its bounds

    def as_dict(self) -> dict:
        d = {f"term{i + 1}": float(v) for i, v in enumerate(self.terms)}
        d["total"] = float(self.total)
        return d


def _segment_control_interpolant(ps: PhaseSolution, seg: int):
    """u(t) of one segment: the plan's own Lagrange polynomial through its LGL nodes, with the
    barycentric weights computed once (this is the integrator's hot path)."""
    a, N = ps.seg_start[seg], ps.mesh.nodes[seg]
    ta, tb = ps.segment_bounds()[seg]
    tau, lam = lgl_nodes(N), lgl_barycentric_weights(N)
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
        return [to_taem_crossing(veh, ent_p, fly(veh, ent_p, x), control, cl_scale, cd_scale, rtol, integrator)]
    asc_p, oms_p, ent_p = (phases[n] for n in ("ascent", "oms", "entry"))
    x = asc_p.x[0] if x0 is None else np.asarray(x0, float)
    asc = fly(veh, asc_p, x)
    xa = dict(zip(dyn.ASCENT_STATES, asc.final))
    x2 = np.concatenate([asc.final[:6], [float(dyn.separation_mass(xa, veh))]])
    oms = fly(veh, oms_p, x2)
    x3 = np.concatenate([oms.final, ent_p.x[0, 7:9]])  # plan's entry alpha and bank
    ent = fly(veh, ent_p, x3)
    return [asc, oms, to_taem_crossing(veh, ent_p, ent, control, cl_scale, cd_scale, rtol, integrator)]


def _phase_control(ps: PhaseSolution, mode: str):
    """u(t, x) over the whole phase (the plan's interpolant or the cubic spline)."""
    if mode == "spline" and len(ps.t) > 3:
        spline = CubicSpline(ps.t, ps.u, axis=0)
        return lambda t, x: spline(t)
    return lambda t, x: ps.interpolate(t)[1][0]


def to_taem_crossing(veh, ps: PhaseSolution, arc: Arc, mode: str = "plan", cl_scale: float = 1.0,
                     cd_scale: float = 1.0, rtol: float = RTOL, integrator: str = "scipy") -> Arc:
    """The entry arc cut at, or extended to, its first h_TAEM crossing (Arc.event = "taem").

    A crossing between two samples is located by integrating that stretch again: with a terminal
    event (scipy), or by Newton on the stretch's end time with the compiled integrator
    (integrator "cvodes" with the plan's controls: `playback.taem_crossing`). A glide still above
    h_TAEM at the plan's end flies on with its last attitude held (alpha and bank rates zero)
    for at most EXTEND_MAX_S. Arc.event is None if it never crosses."""
    h_taem = veh.Re + veh.taem_h
    ev = {"taem": lambda t, x: x[0] - h_taem}
    kw = dict(rtol=rtol, atol=rtol, cl_scale=cl_scale, cd_scale=cd_scale)
    k = taem.crossing_index(veh, arc.x[:, 0] - veh.Re)
    if k == 0:
        return Arc(arc.phase, arc.t[:1], arc.x[:1], arc.u[:1], "taem")
    if integrator == "cvodes" and mode == "plan":
        if k is not None:
            tc, xc = playback.taem_crossing(veh, ps, arc, k, rtol, cl_scale, cd_scale)
            uc = actuators.saturate(veh, "entry", ps.interpolate(np.array([tc]))[1][0])
            return Arc(arc.phase, np.append(arc.t[:k], tc), np.vstack([arc.x[:k], xc]),
                       np.vstack([arc.u[:k], uc]), "taem")
        t1 = float(arc.t[-1])
        te, xe, crossed = playback.held_attitude_crossing(veh, arc.final, t1, t1 + EXTEND_MAX_S, rtol,
                                                          cl_scale, cd_scale)
        ue = np.zeros((len(te), len(dyn.ENTRY_CONTROLS)))
        return Arc(arc.phase, np.concatenate([arc.t, te]), np.vstack([arc.x, xe]), np.vstack([arc.u, ue]),
                   "taem" if crossed else None)
    if k is not None:
        sub = integrate_phase(veh, "entry", arc.x[k - 1], arc.t[k - 1], arc.t[k] + 1.0,
                              _phase_control(ps, mode), events=ev, **kw)
        if sub.event == "taem":
            return Arc(arc.phase, np.concatenate([arc.t[:k - 1], sub.t]), np.vstack([arc.x[:k - 1], sub.x]),
                       np.vstack([arc.u[:k - 1], sub.u]), "taem")
        k = None  # round-off at a grazing sample: fly on from the end
    hold = np.zeros(len(dyn.ENTRY_CONTROLS))
    t1 = float(arc.t[-1])
    ext = integrate_phase(veh, "entry", arc.final, t1, t1 + EXTEND_MAX_S, lambda t, x: hold, events=ev, **kw)
    return Arc(arc.phase, np.concatenate([arc.t, ext.t[1:]]), np.vstack([arc.x, ext.x[1:]]),
               np.vstack([arc.u, ext.u[1:]]), ext.event)


def _dense(ps: PhaseSolution, per_segment: int = 12):
    if ps.duration <= 0:
        return ps.x, ps.u
    xs, us = [], []
    for s, (a, b) in enumerate(ps.segment_bounds()):
        x, u = ps.interpolate_segment(s, np.linspace(a, b, per_segment))
        xs.append(x), us.append(u)
    return np.vstack(xs), np.vstack(us)


_LOAD_FNS: dict = {}


def _load_fn(veh, phase: str):
    """casadi Function (x, u) -> the phase's Eq. 7.1 peak quantities, evaluated column-wise on
    (nx, m), (nu, m) matrices: ascent [a^2]; entry [Qdot, q, a^2] (SI). Built once per vehicle."""
    key = (id(veh), phase)
    if key in _LOAD_FNS and _LOAD_FNS[key][0] is veh:
        return _LOAD_FNS[key][1]
    sn, cn = dyn.PHASES[phase]
    xs, us = ca.SX.sym("x", len(sn)), ca.SX.sym("u", len(cn))
    x, u = dict(zip(sn, ca.vertsplit(xs))), dict(zip(cn, ca.vertsplit(us)))
    if phase == "ascent":
        out = [dyn.ascent_sensed_acceleration_sq(x, u, veh)]
    else:
        L = dyn.entry_loads(x, veh)
        out = [L["qdot"], L["q"], L["accel_sq"]]
    f = ca.Function(f"loads_{phase}", [xs, us], [ca.vertcat(*out)])
    _LOAD_FNS[key] = (veh, f)
    return f


def _peaks(veh, ps: PhaseSolution, per_segment: int = 16, refine: int = 3, zooms: int = 3) -> np.ndarray:
    """Peaks over the phase of each `_load_fn` quantity on the plan's interpolant (controls
    clipped at their bounds): sampled per segment, then around each of the `refine` best samples
    zoomed `zooms` times on 101-point grids (each zoom narrows the bracket 50x)."""
    F = _load_fn(veh, ps.name)

    def vals(t):
        x, u = ps.interpolate(t)
        return np.asarray(F(x.T, actuators.saturate(veh, ps.name, u).T))

    ts = np.concatenate([np.linspace(a, b, per_segment) for a, b in ps.segment_bounds()])
    V = vals(ts)
    best = V.max(axis=1)
    brackets = [(r, ts[max(i - 1, 0)], ts[min(i + 1, len(ts) - 1)])
                for r in range(V.shape[0]) for i in np.argsort(-V[r])[:refine]]
    for _ in range(zooms):  # all brackets in one batched evaluation per zoom
        brackets = [b for b in brackets if b[2] > b[1]]
        if not brackets:
            break
        grids = [np.linspace(lo, hi, 101) for _, lo, hi in brackets]
        W = vals(np.concatenate(grids))
        nxt = []
        for j, ((r, _, _), tt) in enumerate(zip(brackets, grids)):
            vv = W[r, 101 * j:101 * (j + 1)]
            k = int(np.argmax(vv))
            best[r] = max(best[r], float(vv[k]))
            nxt.append((r, tt[max(k - 1, 0)], tt[min(k + 1, 100)]))
        brackets = nxt
    return best


def plan_load_terms(veh, sol: Solution) -> tuple[float, float, float, float]:
    """Eq. 7.1 terms 1–4: peaks of the plan's interpolant (nominal aerodynamics); term 1 is 0
    for an entry-only re-plan and for a phase 1 of (near) zero duration (it flies nothing)."""
    a1 = 0.0
    asc = sol.phases.get("ascent")
    if asc is not None and asc.duration > VANISHED_S:
        a1 = float(_peaks(veh, asc)[0])
    qdot, q, acc = _peaks(veh, sol.phases["entry"])
    return a1 / veh.a_max ** 2, qdot / veh.qdot_max, q / veh.q_max, acc / veh.a_max ** 2


def ascent_envelope(veh, sol: Solution) -> dict | None:
    """Where phase 1 flies (dense on the plan's interpolant): flight Mach, altitude [km],
    dynamic pressure [kPa], heating indicator [kW/m^2] and aerodynamic acceleration
    sqrt(L^2 + D^2) [g0] as [min, max], and the speed drag removes, ∫ D dt [m/s]. None
    without a phase 1 (an entry re-plan) or for a vanished one."""
    ps = sol.phases.get("ascent")
    if ps is None or ps.duration <= VANISHED_S:
        return None
    X, _ = _dense(ps, 24)
    rows = [(dict(zip(dyn.ASCENT_STATES, x))) for x in X]
    aero = [dyn.ascent_aero(x, veh) for x in rows]
    loads = [dyn.ascent_loads(x, veh) for x in rows]
    mach = np.array([float(a["mach"]) for a in aero])
    acc = np.array([float(np.hypot(a["L"], a["D"])) for a in aero]) / veh.g0
    drag = np.array([float(a["D"]) for a in aero])
    t = np.concatenate([np.linspace(a, b, 24) for a, b in ps.segment_bounds()])

    def rng(v):
        return [float(np.min(v)), float(np.max(v))]

    return {"mach": rng(mach), "h_km": rng((X[:, 0] - veh.Re) / 1e3),
            "q_kPa": rng([float(L["q"]) / 1e3 for L in loads]),
            "qdot_kW_m2": rng([float(L["qdot"]) / 1e3 for L in loads]),
            "aero_accel_g": rng(acc), "drag_dv_mps": float(np.sum(0.5 * (drag[1:] + drag[:-1]) * np.diff(t))),
            "fit_mach_domain": [veh.bounds["ascent_mach"].lo, veh.bounds["ascent_mach"].hi]}


def _final(veh, x) -> dict:
    return {"r": float(x[0]), "h": float(x[0] - veh.Re), "theta": float(x[1]), "phi": float(x[2]),
            "v": float(x[3]), "gamma": float(x[4]), "chi": float(x[5]),
            "energy": float(env.energy(x[0], x[3], veh.mu))}


def path_excess(veh, arcs: list[Arc], phases: dict) -> dict[str, float]:
    """Largest excess of the FLOWN trajectory over each path / event constraint of the problem,
    in the constraint's units (<= 0: satisfied everywhere): phase-1 mated-stack q [Pa] and
    heating [W/m^2] (over max(limit, value at the start), as the NLP), q at separation [Pa],
    gamma at separation [rad, > 0 means descending], the phase-2 floor [m below 60 km, only if
    the phase lasts], entry gamma above its bound [rad], the altitude floor [m] and the
    attitude states (alpha, bank) past their bounds [rad]."""
    out: dict[str, float] = {}
    b = veh.bounds
    by = {a.phase: a for a in arcs}
    if "ascent" in by:
        A = by["ascent"]
        loads = [dyn.ascent_loads(dict(zip(dyn.ASCENT_STATES, x)), veh) for x in A.x]
        q = np.array([float(L["q"]) for L in loads])
        qd = np.array([float(L["qdot"]) for L in loads])
        out["ascent.mated_q_Pa"] = float((q - max(veh.mated_q_max, q[0])).max())
        out["ascent.mated_qdot_W_m2"] = float((qd - max(veh.mated_qdot_max, qd[0])).max())
        out["separation.q_Pa"] = float(q[-1] - veh.sep_q_max)
        out["separation.gamma_rad"] = float(veh.sep_gamma_min - A.x[-1, 4])
    if "oms" in by and phases["oms"].duration > VANISHED_S:
        out["oms.h_min_m"] = float((veh.Re + veh.phase2_h_min - by["oms"].x[:, 0]).max())
    E = by["entry"]
    g_max = max(b["gamma_entry_max"].hi, float(E.x[0, 4]))  # a re-plan may start slightly climbing
    out["entry.gamma_max_rad"] = float((E.x[:, 4] - g_max).max())
    out["h_min_m"] = float(max((veh.Re + b["h"].lo - a.x[:, 0]).max() for a in arcs))
    for a in arcs:  # rate-limited attitude past its bounds [rad]
        names = dyn.PHASES[a.phase][0]
        for st, (lo, hi) in actuators.attitude_bounds(veh, a.phase).items():
            col = a.x[:, names.index(st)]
            out[f"{a.phase}.{st}_rad"] = float(max((col - hi).max(), (lo - col).max()))
    return out


def control_excursion(veh, phases: dict, per_segment: int = 40) -> dict[str, float]:
    """Largest excursion of the plan's own control interpolant past the control bounds, per
    phase.control, in the control's units (0: within bounds; what the vehicle clips)."""
    out = {}
    for name, ps in phases.items():
        if ps.duration <= VANISHED_S:
            continue
        _, U = _dense(ps, per_segment)
        out.update({f"{name}.{k}": v for k, v in actuators.excursion(veh, name, U).items()})
    return out


def score_plan(veh, sol: Solution, control: str = "plan", cl_scale: float = 1.0,
               cd_scale: float = 1.0, load_terms: tuple | None = None, rtol: float = RTOL,
               integrator: str = "scipy") -> Score:
    """Eq. 7.1 for one plan (see module docstring); rtol and integrator of the playback (fly_plan)."""
    arcs = fly_plan(veh, sol, control, cl_scale, cd_scale, rtol=rtol, integrator=integrator)
    phases = sol.phases if isinstance(sol, Solution) else sol
    fo, fi = _final(veh, phases["entry"].x[-1]), _final(veh, arcs[-1].final)
    e_box = veh.taem_box_half_width
    t14 = plan_load_terms(veh, sol) if load_terms is None else tuple(load_terms)
    terms = t14 + (1000.0 * abs(fo["energy"] - fi["energy"]) / abs(fo["energy"]),
                   abs(fo["theta"] - fi["theta"]) / e_box,
                   abs(fo["phi"] - fi["phi"]) / e_box)
    return Score(tuple(float(t) for t in terms), float(sum(terms)), control, cl_scale, cd_scale, fo, fi, arcs,
                 taem=taem.judge(veh, site_of(sol), arcs[-1].final, float(arcs[-1].t[-1]),
                                 reached=arcs[-1].event == "taem"),
                 path=path_excess(veh, arcs, phases), control_excursion=control_excursion(veh, phases))


def site_of(sol: Solution):
    """The TAEM site a solution was planned to (from its NLP parameters site_lon/site_lat)."""
    import math
    from tal_planner.vehicle.sites import Site
    p = sol.params
    return Site("planned", "planned site", math.degrees(p["site_lon"]), math.degrees(p["site_lat"]),
                "the plan's NLP parameters")
