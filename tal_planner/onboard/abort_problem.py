"""The three-phase TAL abort problem (SPEC §2-4) as a generic `ocp.Problem`.

Phases (names used everywhere): "ascent" (two-engine ME burn, ET attached), "oms"
(optional exo-atmospheric OMS burn, may shrink to zero length) and "entry" (unpowered glide
to the TAEM interface). States/controls and right-hand sides: `tal_planner.vehicle.dynamics`.

Everything that changes from one abort to the next is an NLP *parameter* (failure state,
failure time, site, weights k1..k3, e_nom, elastic weight), so one NLP serves every case and
is never rebuilt at failure time. The TAEM box can be made elastic (non-negative static
slacks in box half-widths, east/west/north/south, with an exact L1 penalty) to measure how
far a site is out of reach;
for the hard problem the slacks are fixed to zero by a per-solve bound override.

Costs (SPEC §4), integrals in canonical time units (Re / sqrt(mu/Re) ~ 806.8 s):
  J1 = (e(t1) - e_nom)/|e_nom| + ∫ (a/a_max)^2 dt          (the |e_nom| decision)
  J3 = ∫ [k1 Qdot/Qdot_max + k2 q/q_max + k3 a^2/a_max^2] dt
plus small control-smoothing terms (SPEC §7.2), each reported by name.
"""
from __future__ import annotations

import math

import casadi as ca

from tal_planner.vehicle import actuators
from tal_planner.vehicle import dynamics as dyn
from tal_planner.ocp.mesh import Mesh
from tal_planner.ocp import Event, PathConstraint, Phase, Problem, StaticVariable
from tal_planner.vehicle import environment as env
from tal_planner.vehicle.config import VehicleConfig, load_vehicle

KIN = ("r", "theta", "phi", "v", "gamma", "chi")
INITIAL_STATE = KIN + ("m1", "m2")  # fixed at the failure (alpha is left free: decision, docs/model.md)
PARAMETERS = ("t0",) + tuple(f"{s}0" for s in INITIAL_STATE) + (
    "site_lon", "site_lat", "k1", "k2", "k3", "e_nom", "slack_weight", "box_fraction", "aim_dlon", "aim_dlat")
# aim_dlon, aim_dlat [rad]: the planned box's centre offset from the site (0; the planner re-aims
# a plan whose flown crossing drifts from its planned end, AbortPlanner._plan)
# The reach-margin variant (build_abort_problem(reach=True), tal_planner.onboard.reach; a plan's NLP never
# has these): reach_x, reach_y, reach_z, the reach vector d (Earth-fixed, per TAEM-box
# half-width), whose Mayer term "reach" -d.p_TAEM / e_TAEM rewards moving the TAEM point along d;
# line_x, line_y, line_z, the unit normal c (Earth-fixed) of a great circle, and the static
# variable "reach_line" = c.p_TAEM / e_TAEM (event "reach.line"), whose bounds hold the TAEM point
# in a band about that great circle.
REACH_PARAMETERS = ("reach_x", "reach_y", "reach_z", "line_x", "line_y", "line_z")
REACH_LINE = "reach_line"
# Entry-only re-plan (vehicle already gliding): the entry state, attitude included, is fixed.
ENTRY_INITIAL_STATE = KIN + ("m", "alpha", "sigma")
ENTRY_PARAMETERS = ("t0",) + tuple(f"{s}0" for s in ENTRY_INITIAL_STATE) + (
    "site_lon", "site_lat", "k1", "k2", "k3", "slack_weight", "box_fraction", "kl", "kd", "aim_dlon", "aim_dlat")
# kl, kd: the re-plan's lift and drag scales, i.e. the products (rho CL)/(rho CL)_model and
# (rho CD)/(rho CD)_model the vehicle has measured in the glide (guidance.EntryGuidance's
# estimates; 1 = the nominal model). The entry equations see only these products.
AERO_SCALE_RANGE = (0.5, 2.0)  # accepted estimates (the Monte Carlo's dispersions span 0.77-1.27)
ENTRY_MESHES = {"entry": Mesh.uniform(10, 8)}
ENTRY_MIN_DURATION = 20.0  # s: an entry re-plan this close to TAEM is pointless

SLACKS = ("slack_lon_east", "slack_lon_west", "slack_lat_north", "slack_lat_south")  # >= 0, half-widths

# Default mesh (segments x LGL degree). Entry needs the resolution (SPEC §7.4).
DEFAULT_MESHES = {
    "ascent": Mesh.uniform(4, 8),
    "oms": Mesh.uniform(2, 6),
    "entry": Mesh.uniform(12, 8),
}

# Control smoothing weights: weight * sum((Δu/scale)^2) over consecutive nodes (SPEC §7.2).
SMOOTHING = {
    "ascent": {"sigma": 1e-1, "beta": 1e-1, "T1": 1e-2, "T2": 1e-4, "w1": 1e-4},
    "oms": {"zeta": 1e-3, "psi": 1e-3, "T2": 1e-4},
    "entry": {"w2": 1e-4, "w3": 1e-4},
}


# The NLP holds the mated-stack limits this fraction inside them at its nodes, so that the flown
# trajectory holds the limits themselves between nodes (0 % -> Senegal at the full limit: the
# flight passed the heating limit by 2 kW/m^2 between nodes of its 800 s phase 1, measured).
MATED_MARGIN = 0.03
#: Entry load limits (docs/model.md, "Hard limits on board"): "soft" is the thesis's J3 alone,
#: "hard" adds the vehicle's load factor, dynamic pressure and heating limits as path
#: constraints; None = the planning model's default (the study's thesis model soft, on board hard)
LIMITS = ("soft", "hard")
DEFAULT_LIMITS = {"thesis": "soft", "earth": "hard"}
#: the hard limits are held this fraction inside at the nodes (the flight between nodes)
HARD_MARGIN = 0.03


def resolve_limits(limits, veh: VehicleConfig) -> str:
    limits = DEFAULT_LIMITS[veh.model] if limits is None else limits
    if limits not in LIMITS:
        raise ValueError(f"limits must be one of {LIMITS}, got {limits!r}")
    return limits

# Bounds also held between nodes (at segment midpoints, Phase.interpolant_bounds): the ones
# plans ride — full thrust, ascent alpha on its lower limit, entry alpha on 45 deg, the bank and
# the entry attitude rates. Without them the entry alpha interpolant reached 45.2-45.7 deg (bound
# 45), and without the rates' rows the alpha-rate interpolant of 0 % -> Senegal k = (1, 1, 3)
# reached -1.19 deg/s between nodes (bound 1): clipped in flight, the glide's alpha drifted
# 1.1 deg from the plan in one segment and the flight missed by 0.74 half-widths (measured,
# tools/diag_fly.py). The vehicle clips whatever still passes its bounds (`actuators`).
INTERPOLANT_BOUNDS = {
    "ascent": ("T1", "T2", "alpha"),
    "oms": ("T2",),
    "entry": ("alpha", "sigma", "w2", "w3"),
}


def model_tag(veh: VehicleConfig, limits: str = "soft") -> str:
    """The planning model, a digest of the vehicle data a problem is built from and, when hard,
    the limits (`Problem.tag`: a plan or table entry of one never passes for another's)."""
    return f"{veh.model}/{veh.data_digest()[:16]}" + ("" if limits == "soft" else f"/{limits}")


def scales(veh: VehicleConfig) -> dict[str, float]:
    """Per-variable scales (physical = scale * NLP variable). Length, speed and time are
    canonical (SPEC §1); masses and thrusts use round figures that make them O(1)."""
    return {
        "r": veh.Re, "theta": 1.0, "phi": 1.0, "v": veh.scale_speed, "gamma": 1.0, "chi": 1.0,
        "m1": 1e5, "m2": 1e4, "m": 1e5, "alpha": 1.0, "sigma": 1.0,
        "T1": 1e6, "T2": 1e4, "w1": 0.01, "w2": 0.01, "w3": 0.01, "beta": 1.0,
        "zeta": 1.0, "psi": 1.0,
    }


def kinematic_bounds(veh: VehicleConfig) -> dict[str, tuple[float, float]]:
    b = veh.bounds
    return {
        "r": (veh.Re + b["h"].lo, veh.Re + b["h"].hi), "theta": tuple(b["lon"]),
        "phi": tuple(b["lat"]), "v": tuple(b["v"]), "gamma": tuple(b["gamma"]),
        "chi": tuple(b["chi"]),
    }


def build_abort_problem(veh: VehicleConfig | None = None, reach: bool = False, limits: str | None = None) -> Problem:
    """The three-phase problem with every abort-specific number a parameter; reach=True: its
    reach-margin variant (REACH_PARAMETERS, the "reach" term, the "reach.line" band); limits:
    `LIMITS` (None: the model's default)."""
    veh = veh or load_vehicle()
    limits = resolve_limits(limits, veh)
    b, sc, kin = veh.bounds, scales(veh), kinematic_bounds(veh)
    budget = veh.mass_budget()
    a_max2 = veh.a_max ** 2
    ascent = Phase(
        "ascent", list(dyn.ASCENT_STATES), list(dyn.ASCENT_CONTROLS),
        dynamics=lambda n: dyn.ascent_rates(n.x, n.u, veh),
        state_bounds={**kin, "m1": (0.0, 1e6), "m2": (0.0, veh.oms_load),
                      "alpha": tuple(b["alpha_ascent"])},
        control_bounds=actuators.control_bounds(veh, "ascent", plan=True),
        scales=sc,
        path=_mated_limits(veh),
        lagrange={"accel": lambda n: dyn.ascent_sensed_acceleration_sq(n.x, n.u, veh) / a_max2},
        duration_bounds=tuple(b["duration_ascent"]),
        control_smoothing=SMOOTHING["ascent"],
        interpolant_bounds=INTERPOLANT_BOUNDS["ascent"],
    )
    oms = Phase(
        "oms", list(dyn.OMS_STATES), list(dyn.OMS_CONTROLS),
        dynamics=lambda n: dyn.oms_rates(n.x, n.u, veh),
        state_bounds={**kin, "m": budget.entry_mass_bounds()},
        control_bounds=actuators.control_bounds(veh, "oms", plan=True),
        scales=sc,
        path=[PathConstraint("h_min", lambda n: n.x["r"] - veh.Re, lo=veh.phase2_h_min,
                             only_if_active=True, scale=1e4)],
        duration_bounds=tuple(b["duration_oms"]),
        control_smoothing=SMOOTHING["oms"],
        interpolant_bounds=INTERPOLANT_BOUNDS["oms"],
    )
    entry = _entry_phase(veh, limits=limits)

    events = [Event(f"initial.{s}", (lambda bd, s=s: bd.initial("ascent")[s] - bd.p[f"{s}0"]),
                    scale=sc[s]) for s in INITIAL_STATE]
    events += [Event(f"separation.{s}", (lambda bd, s=s: bd.initial("oms")[s] - bd.final("ascent")[s]),
                     scale=sc[s]) for s in KIN]
    events += [
        # Eq. 4.5 / 5.15: the tank and the ME propellant left in it drop at separation.
        Event("separation.mass", lambda bd: bd.initial("oms")["m"] - dyn.separation_mass(bd.final("ascent"), veh),
              scale=sc["m"]),
        # Mated-stack limit at tank separation (vehicle.toml sep_q_max): out of the sensible atmosphere.
        Event("separation.q_max", lambda bd: dyn.ascent_loads(bd.final("ascent"), veh)["q"], -math.inf,
              (1.0 - MATED_MARGIN) * veh.sep_q_max, scale=veh.sep_q_max),
        # Eq. 4.6: climbing when the tank separates.
        Event("separation.gamma_min", lambda bd: bd.final("ascent")["gamma"], lo=veh.sep_gamma_min, hi=math.inf),
        # Eq. 4.7: at least 80 % of the OMS propellant burned by the end of phase 2.
        Event("oms.burn_80pct", lambda bd: bd.final("oms")["m"], *budget.oms_end_window(), scale=1e3),
    ]
    events += [Event(f"entry_interface.{s}", (lambda bd, s=s: bd.initial("entry")[s] - bd.final("oms")[s]),
                     scale=sc[s]) for s in KIN + ("m",)]
    events += _taem_events(veh, limits)

    def energy_term(bd):
        xf = bd.final("ascent")
        return (env.energy(xf["r"], xf["v"], veh.mu) - bd.p["e_nom"]) / ca.fabs(bd.p["e_nom"])

    mayer = {
        "energy": energy_term,
        "slack": _slack_penalty,
    }
    defaults = {name: 0.0 for name in PARAMETERS}
    defaults.update(k1=1.0, k2=1.0, k3=1.0, e_nom=-3.0e7, slack_weight=0.0, r0=veh.Re + 1e5, v0=3000.0,
                    box_fraction=1.0)
    variables = {s: StaticVariable(0.0, 50.0) for s in SLACKS}
    if reach:
        e = veh.taem_box_half_width
        events.append(Event("reach.line", lambda bd: _unit_dot(bd, "line") / e - bd.v[REACH_LINE]))
        mayer["reach"] = lambda bd: -_unit_dot(bd, "reach") / e
        defaults.update({name: 0.0 for name in REACH_PARAMETERS})
        variables[REACH_LINE] = StaticVariable()
    return Problem([ascent, oms, entry], events, mayer=mayer, parameters=defaults, variables=variables,
                   t0="t0", time_unit=veh.scale_time, tag=model_tag(veh, limits))


def _mated_limits(veh: VehicleConfig) -> list[PathConstraint]:
    """Phase-1 envelope of the mated stack (vehicle.toml [mated]): dynamic pressure and heating
    indicator at most (1 - MATED_MARGIN) x their limits at the nodes — so the flown trajectory
    between nodes stays under the limits themselves — or at most their value at the failure
    state when that is already beyond (a dispersed start must be feasible and must not get worse)."""
    k = 1.0 - MATED_MARGIN

    def at_start(n, key):
        return dyn.ascent_loads({"r": n.p["r0"], "v": n.p["v0"], "m1": n.p["m10"], "m2": n.p["m20"],
                                 "alpha": 0.0}, veh)[key]
    return [
        PathConstraint("mated_q", lambda n: dyn.ascent_loads(n.x, veh)["q"]
                       - ca.fmax(k * veh.mated_q_max, at_start(n, "q")), hi=0.0, scale=veh.mated_q_max),
        PathConstraint("mated_qdot", lambda n: dyn.ascent_loads(n.x, veh)["qdot"]
                       - ca.fmax(k * veh.mated_qdot_max, at_start(n, "qdot")), hi=0.0, scale=veh.mated_qdot_max),
    ]


def _hard_limits(veh: VehicleConfig, aero, replan: bool) -> list[PathConstraint]:
    """The entry's hard load limits (vehicle.toml hard_*): sensed aerodynamic acceleration,
    dynamic pressure and heating indicator at most (1 - HARD_MARGIN) x the limit at the nodes;
    for a re-plan, or at most their value at its initial state when that is already beyond (a
    dispersed glide must not be refused for where it already is, and must not get worse)."""
    k = 1.0 - HARD_MARGIN
    n_lim = (k * veh.hard_load_factor_max) ** 2  # [m/s^2]^2: vehicle.toml gives it in g0, loaded in SI

    def at_start(n, key):
        x0 = {"r": n.p["r0"], "v": n.p["v0"], "alpha": n.p["alpha0"], "m": n.p["m0"]}
        return dyn.entry_loads(x0, veh, *aero(n))[key]

    def lim(n, key, value):
        return ca.fmax(value, at_start(n, key)) if replan else value
    return [
        PathConstraint("hard_load_factor", lambda n: dyn.entry_loads(n.x, veh, *aero(n))["accel_sq"]
                       - lim(n, "accel_sq", n_lim), hi=0.0, scale=n_lim),
        PathConstraint("hard_q", lambda n: dyn.entry_loads(n.x, veh)["q"] - lim(n, "q", k * veh.hard_q_max),
                       hi=0.0, scale=veh.hard_q_max),
        PathConstraint("hard_qdot", lambda n: dyn.entry_loads(n.x, veh)["qdot"] - lim(n, "qdot", k * veh.hard_qdot_max),
                       hi=0.0, scale=veh.hard_qdot_max),
    ]


def _entry_phase(veh: VehicleConfig, min_duration: float | None = None, replan: bool = False,
                 limits: str = "soft") -> Phase:
    """Phase 3, unpowered glide (Eq. 3.21) with J3 (Eq. 5.17); bank is a rate-limited state.

    For a re-plan (`replan`) the lift and drag are scaled by the parameters kl, kd (the
    aerodynamics measured in flight); the heating rate and dynamic pressure stay those of the
    model density (the scales do not separate density from the coefficients).
    gamma <= 0 (the thesis's entry bound) is a state bound; for a re-plan (`replan`) it becomes
    the path constraint gamma <= max(0, gamma0): a perturbed glide may be climbing slightly
    when it re-plans (measured: up to +2e-3 rad), and the fixed initial node must be feasible."""
    b, sc, kin = veh.bounds, scales(veh), kinematic_bounds(veh)
    a_max2 = veh.a_max ** 2
    dur = tuple(b["duration_entry"]) if min_duration is None else (min_duration, b["duration_entry"].hi)
    g_max = b["gamma_entry_max"].hi
    entry_kin = dict(kin, gamma=(b["gamma"].lo, b["gamma"].hi if replan else g_max))
    path = [PathConstraint("gamma_max", lambda n: n.x["gamma"] - ca.fmax(n.p["gamma0"], g_max), hi=0.0)] \
        if replan else []

    def aero(n):
        return (n.p["kl"], n.p["kd"]) if replan else (1.0, 1.0)
    if limits == "hard":
        path = path + _hard_limits(veh, aero, replan)
    return Phase(
        "entry", list(dyn.ENTRY_STATES), list(dyn.ENTRY_CONTROLS),
        dynamics=lambda n: dyn.entry_rates(n.x, n.u, veh, *aero(n)),
        state_bounds={**entry_kin, "m": veh.mass_budget().entry_mass_bounds(),
                      "alpha": tuple(b["alpha_entry"]), "sigma": tuple(b["sigma_entry"])},
        control_bounds=actuators.control_bounds(veh, "entry", plan=True),
        scales=sc,
        path=path,
        lagrange={
            "heat": lambda n: n.p["k1"] * dyn.entry_loads(n.x, veh)["qdot"] / veh.qdot_max,
            "pressure": lambda n: n.p["k2"] * dyn.entry_loads(n.x, veh)["q"] / veh.q_max,
            "accel": lambda n: n.p["k3"] * dyn.entry_loads(n.x, veh, *aero(n))["accel_sq"] / a_max2,
        },
        duration_bounds=dur,
        control_smoothing=SMOOTHING["entry"],
        interpolant_bounds=INTERPOLANT_BOUNDS["entry"],
    )


def _taem_events(veh: VehicleConfig, limits: str = "soft", replan: bool = False) -> list[Event]:
    """Eq. 7.2-7.4 at the end of entry: TAEM altitude, speed, flight-path angle, and the box
    (elastic through the non-negative slacks, in half-widths); with hard limits also a steady
    arrival, |gamma'| <= taem_gamma_rate_max at the final node (vehicle.toml: why)."""
    e_box = veh.taem_box_half_width
    steady = []
    if limits == "hard":
        def gamma_rate(bd):
            aero = (bd.p["kl"], bd.p["kd"]) if replan else (1.0, 1.0)
            return dyn.entry_rates(bd.final("entry"), {"w2": 0.0, "w3": 0.0}, veh, *aero)["gamma"]
        g = veh.taem_gamma_rate_max
        steady = [Event("taem.gamma_rate", gamma_rate, -g, g, scale=g)]
    return steady + [
        Event("taem.altitude", lambda bd: bd.final("entry")["r"] - veh.Re, veh.taem_h, veh.taem_h, scale=1e3),
        Event("taem.speed", lambda bd: bd.final("entry")["v"], veh.taem_v, veh.taem_v, scale=100.0),
        Event("taem.gamma", lambda bd: bd.final("entry")["gamma"], veh.taem_gamma, veh.taem_gamma, scale=0.1),
        # box_fraction < 1 plans to a box shrunk by a margin (closed-loop residuals stay inside)
        Event("taem.box_lon", lambda bd: (bd.final("entry")["theta"] - bd.p["site_lon"] - bd.p["aim_dlon"])
              / (e_box * bd.p["box_fraction"])
              - bd.v["slack_lon_east"] + bd.v["slack_lon_west"], -1.0, 1.0),
        Event("taem.box_lat", lambda bd: (bd.final("entry")["phi"] - bd.p["site_lat"] - bd.p["aim_dlat"])
              / (e_box * bd.p["box_fraction"])
              - bd.v["slack_lat_north"] + bd.v["slack_lat_south"], -1.0, 1.0),
    ]


def _unit_dot(bd, prefix: str):
    """v . p: p the Earth-fixed unit vector of the TAEM point (from its longitude and latitude),
    v the parameter vector (prefix_x, prefix_y, prefix_z)."""
    xf = bd.final("entry")
    lon, lat = xf["theta"], xf["phi"]
    p = (ca.cos(lat) * ca.cos(lon), ca.cos(lat) * ca.sin(lon), ca.sin(lat))
    return sum(bd.p[f"{prefix}_{c}"] * pc for c, pc in zip("xyz", p))


def _slack_penalty(bd):
    """Exact (L1) penalty: the slacks stay at zero whenever the box can be reached."""
    return bd.p["slack_weight"] * sum(bd.v[s] for s in SLACKS)


def build_entry_problem(veh: VehicleConfig | None = None, limits: str | None = None) -> Problem:
    """Entry-only re-plan from a state in the glide (phase 3 of the abort problem, same
    dynamics, J3, bounds, TAEM conditions and limits; the current attitude alpha, sigma is fixed)."""
    veh = veh or load_vehicle()
    limits = resolve_limits(limits, veh)
    sc = scales(veh)
    events = [Event(f"initial.{s}", (lambda bd, s=s: bd.initial("entry")[s] - bd.p[f"{s}0"]), scale=sc[s])
              for s in ENTRY_INITIAL_STATE]
    defaults = {name: 0.0 for name in ENTRY_PARAMETERS}
    defaults.update(k1=1.0, k2=1.0, k3=1.0, r0=veh.Re + 6e4, v0=5000.0, m0=veh.orbiter_inert_mass,
                    box_fraction=1.0, kl=1.0, kd=1.0)
    return Problem([_entry_phase(veh, ENTRY_MIN_DURATION, replan=True, limits=limits)], events + _taem_events(veh, limits, replan=True),
                   mayer={"slack": _slack_penalty}, parameters=defaults,
                   variables={s: StaticVariable(0.0, 50.0) for s in SLACKS},
                   t0="t0", time_unit=veh.scale_time, tag=model_tag(veh, limits))


def entry_parameters(state: dict, site, weights=(1.0, 1.0, 1.0), slack_weight: float = 0.0,
                     box_fraction: float = 1.0) -> dict:
    """NLP parameters of the entry re-plan: state {t0, r, theta, phi, v, gamma, chi, m, alpha,
    sigma} (SI) with optional kl, kd (measured lift and drag scales, default 1), site, weights,
    box_fraction (planned box / TAEM box)."""
    p = {f"{s}0": float(state[s]) for s in ENTRY_INITIAL_STATE}
    p.update(kl=float(state.get("kl", 1.0)), kd=float(state.get("kd", 1.0)))
    k1, k2, k3 = (float(k) for k in weights)
    p.update(t0=float(state.get("t0", 0.0)), site_lon=site.lon, site_lat=site.lat,
             k1=k1, k2=k2, k3=k3, slack_weight=float(slack_weight), box_fraction=float(box_fraction))
    return p


def abort_parameters(state: dict, site, weights=(1.0, 1.0, 1.0), e_nom: float | None = None,
                     slack_weight: float = 0.0, box_fraction: float = 1.0) -> dict:
    """NLP parameters for one abort: state {t0, r, theta, phi, v, gamma, chi, m1, m2} (SI),
    site (sites.Site), weights (k1, k2, k3), e_nom [J/kg] (default: thesis_cases),
    box_fraction (planned box / TAEM box; 1 = the thesis's box)."""
    if e_nom is None:
        from tal_planner.vehicle.thesis_cases import nominal_final_energy
        e_nom = nominal_final_energy()
    p = {f"{s}0": float(state[s]) for s in INITIAL_STATE}
    k1, k2, k3 = (float(k) for k in weights)
    p.update(t0=float(state.get("t0", 0.0)), site_lon=site.lon, site_lat=site.lat,
             k1=k1, k2=k2, k3=k3, e_nom=float(e_nom), slack_weight=float(slack_weight),
             box_fraction=float(box_fraction))
    return p
