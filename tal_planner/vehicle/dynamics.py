"""Per-phase right-hand sides of the TAL problem, composed from ``tal_planner.vehicle``.

State/control choices (lead decisions, docs/model.md "Vehicle model"):

Phase 1 "ascent" (ME burn, ET attached, Eq. 3.19)
  x = r, theta, phi, v, gamma, chi, m1, m2, alpha      u = T1, T2, w1, sigma, beta
  a_v = -D + T cos(beta)/m ; a_gamma = (L + T sin(beta)/m) cos(sigma) ;
  a_chi = (L + T sin(beta)/m) sin(sigma) ; T = T1 + T2 ; m = orbiter + ET_dry + m1 + m2
  m1' = -T1/(Isp1 g0) ; m2' = -T2/(Isp2 g0) ; alpha' = w1 ; ascent aero with M = v/a.
  (angles sigma, beta used directly instead of u1..u4 = cos/sin pairs + unit-norm equalities)
Phase 2 "oms" (ET dropped, exo-atmospheric, Eq. 3.20)
  x = r, theta, phi, v, gamma, chi, m                  u = T2, zeta, psi
  u5 = cos(zeta)cos(psi), u6 = sin(zeta)cos(psi), u7 = sin(psi);
  a_v = T2 u5/m ; a_gamma = T2 u7/m ; a_chi = T2 u6/m ; m' = -T2/(Isp2 g0).
Phase 3 "entry" (unpowered glide, Eq. 3.21)
  x = r, theta, phi, v, gamma, chi, m, alpha, sigma    u = w2, w3
  a_v = -D ; a_gamma = L cos(sigma) ; a_chi = L sin(sigma) ; m' = 0 ; alpha' = w2 ; sigma' = w3
  (bank is a rate-limited STATE, SPEC §7.2).

Every function takes mappings name -> float or casadi expression and returns a dict in the
same order as the *_STATES tuples; SI units throughout (m, s, kg, rad, N).
"""
from __future__ import annotations

from typing import Mapping

import casadi as ca

from tal_planner.vehicle import aero_ascent, aero_entry, environment as env, loads
from tal_planner.vehicle.eom import point_mass_rates
from tal_planner.vehicle.propulsion import mass_flow

__all__ = [
    "ASCENT_STATES", "ASCENT_CONTROLS", "OMS_STATES", "OMS_CONTROLS", "ENTRY_STATES",
    "ENTRY_CONTROLS", "PHASES",
    "ascent_mass", "ascent_aero", "ascent_rates", "ascent_sensed_acceleration",
    "ascent_sensed_acceleration_sq", "ascent_loads", "oms_direction", "oms_rates",
    "entry_aero", "entry_rates", "entry_loads", "specific_energy", "separation_mass",
    "rates", "rates_vector", "casadi_rhs",
]

ASCENT_STATES = ("r", "theta", "phi", "v", "gamma", "chi", "m1", "m2", "alpha")
ASCENT_CONTROLS = ("T1", "T2", "w1", "sigma", "beta")
OMS_STATES = ("r", "theta", "phi", "v", "gamma", "chi", "m")
OMS_CONTROLS = ("T2", "zeta", "psi")
ENTRY_STATES = ("r", "theta", "phi", "v", "gamma", "chi", "m", "alpha", "sigma")
ENTRY_CONTROLS = ("w2", "w3")

PHASES = {
    "ascent": (ASCENT_STATES, ASCENT_CONTROLS),
    "oms": (OMS_STATES, OMS_CONTROLS),
    "entry": (ENTRY_STATES, ENTRY_CONTROLS),
}

_KIN = ("r", "theta", "phi", "v", "gamma", "chi")


def _kin(x, a_v, a_gamma, a_chi, veh) -> dict:
    g = env.gravity(x["r"], veh.mu)
    out = point_mass_rates(x["r"], x["theta"], x["phi"], x["v"], x["gamma"], x["chi"],
                           a_v, a_gamma, a_chi, g, veh.omega)
    return dict(zip(_KIN, out))


def specific_energy(x: Mapping, veh):
    """e = v^2/2 - mu/r [J/kg] of any phase's state (Eq. 5.1)."""
    return env.energy(x["r"], x["v"], veh.mu)


# ---- phase 1: ascent ---------------------------------------------------------------------

def ascent_mass(x: Mapping, veh):
    """Total phase-1 mass m = orbiter_inert + ET_dry + m1 + m2 [kg]."""
    return veh.orbiter_inert_mass + veh.et_dry_mass + x["m1"] + x["m2"]


def ascent_aero(x: Mapping, veh) -> dict:
    """Phase-1 aerodynamics: h, rho, Mach, CL, CD and lift/drag accelerations L, D [m/s^2]."""
    h = env.altitude(x["r"], veh.Re)
    rho = env.air_density(h, veh)
    M = aero_ascent.mach(x["v"], veh.a_sound)
    CL, CD = aero_ascent.coefficients(x["alpha"], M, veh)
    L, D = loads.lift_drag(rho, x["v"], CL, CD, veh.S, ascent_mass(x, veh))
    return dict(h=h, rho=rho, mach=M, CL=CL, CD=CD, L=L, D=D)


def _ascent_accel(x, u, veh):
    """Velocity-frame acceleration components: (along-velocity, normal in the lift plane)."""
    a = ascent_aero(x, veh)
    m = ascent_mass(x, veh)
    T = u["T1"] + u["T2"]
    a_par = -a["D"] + T * ca.cos(u["beta"]) / m
    a_nor = a["L"] + T * ca.sin(u["beta"]) / m
    return a_par, a_nor


def ascent_rates(x: Mapping, u: Mapping, veh) -> dict:
    """Phase-1 rates (Eq. 3.19 with angle controls). Thrust bounds live in the NLP bounds."""
    a_par, a_nor = _ascent_accel(x, u, veh)
    out = _kin(x, a_par, a_nor * ca.cos(u["sigma"]), a_nor * ca.sin(u["sigma"]), veh)
    out["m1"] = -mass_flow(u["T1"], veh.me_isp, veh.g0)
    out["m2"] = -mass_flow(u["T2"], veh.oms_isp, veh.g0)
    out["alpha"] = u["w1"]
    return out


def ascent_sensed_acceleration_sq(x: Mapping, u: Mapping, veh):
    """|L + D + T/m|^2 [m^2/s^4]: drag along -v, lift and the thrust's normal part in the
    lift plane (bank only rotates that plane, so it drops out of the magnitude)."""
    a_par, a_nor = _ascent_accel(x, u, veh)
    return a_par * a_par + a_nor * a_nor


def ascent_sensed_acceleration(x: Mapping, u: Mapping, veh):
    """Sensed acceleration magnitude a = |L + D + T/m| [m/s^2] (Eq. 5.1)."""
    return ca.sqrt(ascent_sensed_acceleration_sq(x, u, veh))


def ascent_loads(x: Mapping, veh) -> dict:
    """Phase-1 heating rate [W/m^2], dynamic pressure [Pa] and Mach (for reporting)."""
    a = ascent_aero(x, veh)
    return dict(qdot=loads.heating_rate(a["rho"], x["v"], veh),
                q=loads.dynamic_pressure(a["rho"], x["v"]), mach=a["mach"])


def separation_mass(x: Mapping, veh):
    """Orbiter mass just after tank separation m(t1+) = m(t1-) - ET_dry - m1 (Eq. 5.15)."""
    return ascent_mass(x, veh) - veh.et_dry_mass - x["m1"]


# ---- phase 2: OMS burn -------------------------------------------------------------------

def oms_direction(u: Mapping):
    """Unit thrust direction (u5, u6, u7) from Euler angles zeta, psi (Eq. 3.20)."""
    cz, sz = ca.cos(u["zeta"]), ca.sin(u["zeta"])
    cp, sp = ca.cos(u["psi"]), ca.sin(u["psi"])
    return cz * cp, sz * cp, sp


def oms_rates(x: Mapping, u: Mapping, veh) -> dict:
    """Phase-2 rates (Eq. 3.20): OMS thrust only, no aerodynamics."""
    u5, u6, u7 = oms_direction(u)
    a = u["T2"] / x["m"]
    out = _kin(x, a * u5, a * u7, a * u6, veh)
    out["m"] = -mass_flow(u["T2"], veh.oms_isp, veh.g0)
    return out


# ---- phase 3: entry ----------------------------------------------------------------------

def entry_aero(x: Mapping, veh, cl_scale=1.0, cd_scale=1.0) -> dict:
    """Entry aerodynamics: h, rho, CL, CD and lift/drag accelerations L, D [m/s^2] (Eq. 3.4)."""
    h = env.altitude(x["r"], veh.Re)
    rho = env.air_density(h, veh)
    CL, CD = aero_entry.coefficients(x["alpha"], veh, cl_scale, cd_scale)
    L, D = loads.lift_drag(rho, x["v"], CL, CD, veh.S, x["m"])
    return dict(h=h, rho=rho, CL=CL, CD=CD, L=L, D=D)


def entry_rates(x: Mapping, u: Mapping, veh, cl_scale=1.0, cd_scale=1.0) -> dict:
    """Phase-3 rates (Eq. 3.21) with bank sigma as a state (sigma' = w3)."""
    a = entry_aero(x, veh, cl_scale, cd_scale)
    out = _kin(x, -a["D"], a["L"] * ca.cos(x["sigma"]), a["L"] * ca.sin(x["sigma"]), veh)
    out["m"] = 0.0 * x["m"]
    out["alpha"] = u["w2"]
    out["sigma"] = u["w3"]
    return out


def entry_loads(x: Mapping, veh, cl_scale=1.0, cd_scale=1.0) -> dict:
    """Entry path quantities of J3 (Eq. 5.17): qdot [W/m^2], q [Pa], accel_sq = L^2 + D^2 [m^2/s^4]."""
    a = entry_aero(x, veh, cl_scale, cd_scale)
    return dict(qdot=loads.heating_rate(a["rho"], x["v"], veh),
                q=loads.dynamic_pressure(a["rho"], x["v"]),
                accel_sq=loads.aero_accel_sq(a["L"], a["D"]))


# ---- generic access ----------------------------------------------------------------------

def rates(phase: str, x: Mapping, u: Mapping, veh, **kw) -> dict:
    """Dispatch to ascent_rates / oms_rates / entry_rates by phase name."""
    if phase == "ascent":
        return ascent_rates(x, u, veh)
    if phase == "oms":
        return oms_rates(x, u, veh)
    if phase == "entry":
        return entry_rates(x, u, veh, **kw)
    raise ValueError(f"unknown phase {phase!r}; known: {list(PHASES)}")


def rates_vector(phase: str, xvec, uvec, veh, **kw) -> list:
    """Rates as a list in *_STATES order from state/control sequences in *_STATES/*_CONTROLS order."""
    sn, cn = PHASES[phase]
    x = {k: xvec[i] for i, k in enumerate(sn)}
    u = {k: uvec[i] for i, k in enumerate(cn)}
    d = rates(phase, x, u, veh, **kw)
    return [d[k] for k in sn]


def casadi_rhs(phase: str, veh, sym=ca.SX, **kw) -> ca.Function:
    """casadi Function f(x, u) -> xdot (column vectors in *_STATES/*_CONTROLS order, SI)."""
    sn, cn = PHASES[phase]
    xs, us = sym.sym("x", len(sn)), sym.sym("u", len(cn))
    f = ca.vertcat(*rates_vector(phase, [xs[i] for i in range(len(sn))],
                                 [us[i] for i in range(len(cn))], veh, **kw))
    return ca.Function(f"{phase}_rhs", [xs, us], [f], ["x", "u"], ["xdot"])
