"""The truth world behind the closed loop's plant interface.

`TruthPlant` has the methods of the planner's closed-loop `Plant` (fly_ascent_law, fly_coast,
fly_plan_phase, fly_entry, sensed: same signatures, `Arc` results in the planner's state order
and variables) but flies them in `sim_vehicle.truth`: ECI Newton's law, J2, WGS-84, US76 with
perturbations, winds, dispersed aerodynamics, propulsion and masses.

It keeps the TRUE state (ECI) between calls and hands out planner coordinates for the planning
model `model`:
  "thesis": non-rotating; inertial velocity; longitude in the inertial frame (= ECEF at t = 0);
  "earth":  rotating Earth; Earth-fixed longitude/latitude, Earth-relative v, gamma, chi
            (omega of the truth's Earth, 7.2921159e-5 rad/s; t = planner time from the 0 % point).
The position is read "geocentric" (the sphere's r, geocentric latitude) or "geodetic" (frame:
r = Re + geodetic altitude, geodetic latitude and horizontal: what a navigator over the
ellipsoid reports; `conversions.FRAMES`). The closed loop uses "geodetic".
A method given the state it last returned (same time, same kinematic components) continues from
its internal truth, so nothing is lost to the round trip through planner variables; the masses
and attitude angles are always taken from the x given (the closed loop sets them at tank
separation and at a plan's start). Any other x re-initialises the truth from x.

Masses: the planner's m1 (ME propellant) and m2/m are what the vehicle's gauging believes; the
truth has m1_true = m1 + dm_ME and an orbiter inert mass dm_inert heavier (dispersions), so
m_true = m + dm_inert after tank separation.
"""
from __future__ import annotations

import math

import numpy as np

from tal_planner.onboard.guidance import GuidanceConfig
from tal_planner.onboard.integrate import Arc
from tal_planner.vehicle import dynamics as dyn

from scipy.integrate import solve_ivp

from sim_vehicle.truth import conversions as conv
from sim_vehicle.truth import integrator
from sim_vehicle.truth.dispersions import Dispersions
from sim_vehicle.truth.navigation import Imu, NavigationError
from sim_vehicle.truth.plant import TruthConfig, TruthWorld

__all__ = ["TruthPlant"]

_NSTATE = {"ascent": len(dyn.ASCENT_STATES), "oms": len(dyn.OMS_STATES), "entry": len(dyn.ENTRY_STATES)}


class TruthPlant:
    """Closed-loop plant flying in the truth world (see the module docstring).

    veh: the planner's VehicleConfig (for h_TAEM and mu of the cut-off energy, as the planner
    states them); disp: the flight's `Dispersions` (default: all off); model: "thesis" | "earth";
    config: the truth's `TruthConfig` (default: WGS-84, J2, rotation, US76);
    t_fail: failure time (default: the start of the first ascent call)."""

    def __init__(self, veh, disp: Dispersions | None = None, model: str = "earth",
                 config: TruthConfig | None = None, gcfg: GuidanceConfig | None = None,
                 t_fail: float | None = None, rtol: float | None = None, frame: str = "geocentric"):
        if model not in conv.MODELS:
            raise ValueError(f"model {model!r}: one of {conv.MODELS}")
        if frame not in conv.FRAMES:
            raise ValueError(f"frame {frame!r}: one of {conv.FRAMES}")
        self.veh, self.model, self.frame = veh, model, frame
        self.disp = disp or Dispersions.nominal()
        cfg = config or TruthConfig()
        if rtol is not None:
            cfg = cfg.with_(rtol=rtol)
        self.world = TruthWorld(cfg, self.disp)
        self.rtol = cfg.rtol
        self.gcfg = gcfg or GuidanceConfig()
        self.omega = cfg.earth.omega
        sw = self.disp.switches
        self.nav = NavigationError(self.disp.nav_seed, on=sw.navigation)
        self.imu = Imu(self.disp.nav_seed, on=sw.imu)
        self._last = None  # (phase, t, x returned, z truth)
        self._t_fail = t_fail
        if t_fail is not None:
            self.world.set_failure_time(t_fail)
        self.reinitialised = 0

    # ---- state conversion ------------------------------------------------------------------
    def _kin_to_planner(self, z, t: float) -> np.ndarray:
        if self.frame == "geodetic":
            return conv.kinematics_to_geodetic_planner(z[:3], z[3:6], t, self.model, self.omega,
                                                       self.world.config.earth, self.veh.Re)
        return conv.kinematics_to_planner(z[:3], z[3:6], t, self.model, self.omega)

    def _planner_to_kin(self, x, t: float):
        if self.frame == "geodetic":
            return conv.geodetic_planner_to_kinematics(x, t, self.model, self.omega, self.world.config.earth,
                                                       self.veh.Re)
        return conv.planner_to_kinematics(x, t, self.model, self.omega)

    def to_planner(self, phase: str, z, t: float) -> np.ndarray:
        k = self._kin_to_planner(z, t)
        d = self.disp
        if phase == "ascent":
            rest = [z[6] - d.me_propellant_kg, z[7], z[8]]
        elif phase == "oms":
            rest = [z[6] - d.inert_mass_kg]
        else:
            rest = [z[6] - d.inert_mass_kg, z[7], z[8]]
        return np.concatenate([k, rest])

    def to_truth(self, phase: str, x, t: float) -> np.ndarray:
        """Truth state for planner state x at t, continuing the internal truth if x is the last
        state returned (see the module docstring)."""
        x = np.asarray(x, float)
        if len(x) != _NSTATE[phase]:
            raise ValueError(f"{phase} state needs {_NSTATE[phase]} components, got {len(x)}")
        last = self._last
        if last is not None and abs(t - last[1]) <= 1e-9 and np.array_equal(x[:6], last[2][:6]):
            rv = last[3][:6]
        else:
            R, V = self._planner_to_kin(x, t)
            rv = np.concatenate([R, V])
            self.reinitialised += 1
        d = self.disp
        if phase == "ascent":
            rest = [x[6] + d.me_propellant_kg, x[7], x[8]]
        elif phase == "oms":
            rest = [x[6] + d.inert_mass_kg]
        else:
            rest = [x[6] + d.inert_mass_kg, x[7], x[8]]
        return np.concatenate([rv, rest])

    def _arc(self, phase: str, res, u_of) -> Arc:
        X = np.array([self.to_planner(phase, z, t) for t, z in zip(res.t, res.z)])
        U = np.array([u_of(t, z) for t, z in zip(res.t, res.z)])
        self._last = (phase, float(res.t[-1]), X[-1].copy(), res.z[-1].copy())
        self.last_truth = res
        return Arc(phase, np.asarray(res.t, float), X, U, res.event)

    def _flown(self, phase: str, nu: int, u_at):
        def f(t, z):
            a = self.world.aux(phase, z, t, u_at(t, z))
            return np.array([a[f"u{i}"] for i in range(nu)])
        return f

    def _failure(self, t0: float):
        if self._t_fail is None:
            self._t_fail = float(t0)
            self.world.set_failure_time(t0)

    def _planner_energy_event(self, e_cutoff: float):
        mu = self.veh.mu

        def g(t, z):
            k = self._kin_to_planner(z, t)
            return e_cutoff - (0.5 * k[3] * k[3] - mu / k[0])
        return g

    # ---- the Plant interface ---------------------------------------------------------------
    def fly_ascent_law(self, x, t0, t1, law, e_cutoff: float | None = None) -> Arc:
        """Mated ascent on a state-feedback law u = law(t, x_planner) over [t0, t1]; stops at
        main-engine propellant depletion (event "depletion", true m1 = 0) or where the planner's
        specific energy v^2/2 - mu/r reaches e_cutoff (event "cutoff")."""
        self._failure(t0)
        z0 = self.to_truth("ascent", x, t0)
        w = self.world
        if t1 <= t0:
            return self._arc("ascent", integrator.Result(np.array([t0]), z0[None, :]),
                             lambda t, z: np.asarray(law(t, self.to_planner("ascent", z, t)), float))

        def u(t, z):
            return np.asarray(law(t, self.to_planner("ascent", z, t)), float)
        sc = w.scale("ascent")

        def rhs(t, s):
            z = s * sc
            return w.rhs("ascent", z, t, u(t, z)) / sc
        evs = [lambda t, s: s[6] * sc[6]]
        names = ["depletion"]
        if e_cutoff is not None:
            g = self._planner_energy_event(e_cutoff)
            evs.append(lambda t, s: g(t, s * sc))
            names.append("cutoff")
        for e in evs:
            e.terminal, e.direction = True, -1
        sol = solve_ivp(rhs, (t0, t1), z0 / sc, method="DOP853", rtol=self.rtol, atol=self.rtol, events=evs)
        if sol.status < 0:
            raise RuntimeError(f"truth ascent integration failed: {sol.message}")
        hit = next((n for n, te in zip(names, sol.t_events) if len(te)), None) if sol.status == 1 else None
        res = integrator.Result(sol.t, sol.y.T * sc, hit)
        return self._arc("ascent", res, self._flown("ascent", 5, u))

    def fly_coast(self, x, t0, t1) -> Arc:
        """Orbiter alone after tank separation, engines off, over [t0, t1]."""
        z0 = self.to_truth("oms", x, t0)
        u0 = np.zeros(3)
        res = self.world.fly("oms", z0, t0, t1, u0)
        return self._arc("oms", res, self._flown("oms", 3, lambda t, z: u0))

    def fly_plan_phase(self, ps, x, t0, t1, e_cutoff: float | None = None) -> Arc:
        """Phase ps (ascent or oms) flown with the plan's controls (held at the phase's ends
        outside it) from x over [t0, t1]; the ascent stops at depletion (event "depletion") or,
        given e_cutoff, where the specific energy of the true state in the planner's frame (no
        navigation error: slightly optimistic) reaches it (event "cutoff")."""
        phase = ps.name
        nu = len(ps.controls)
        if t1 <= t0 + 1e-9:
            self._last = (phase, float(t0), np.asarray(x, float).copy(), self.to_truth(phase, x, t0))
            return Arc(phase, np.array([t0]), np.asarray(x, float)[None, :], ps.u[:1].copy())
        if phase == "ascent":
            self._failure(t0)
        z0 = self.to_truth(phase, x, t0)
        lo, hi = ps.t0, ps.tf

        def controls(tt):
            return ps.interpolate(np.clip(tt, lo, hi))[1].T
        breaks = sorted({b for seg in ps.segment_bounds() for b in seg} | {lo, hi})
        ev = {"depletion": lambda t, z: z[6]} if phase == "ascent" else None
        if ev is not None and e_cutoff is not None:
            ev["cutoff"] = self._planner_energy_event(e_cutoff)
        res = self.world.fly(phase, z0, t0, t1, controls, events=ev, breaks=breaks)
        return self._arc(phase, res, self._flown(phase, nu, lambda t, z: controls(np.array([t]))[:, 0]))

    def fly_entry(self, x, t0, t1, alpha_cmd, sigma_cmd) -> Arc:
        """Entry glide over [t0, t1] with the autopilot on (alpha_cmd, sigma_cmd) at the
        guidance's time constants and the rate limits; stops where the geodetic altitude
        crosses h_TAEM downwards (event "taem")."""
        z0 = self.to_truth("entry", x, t0)
        u = np.array([0.0, 0.0, float(alpha_cmd), float(sigma_cmd), 1.0,
                      float(self.gcfg.tau_alpha_s), float(self.gcfg.tau_sigma_s)])
        h_t = self.veh.taem_h
        w = self.world
        res = w.fly("entry", z0, t0, t1, u, events={"taem": lambda t, z: w.geodetic_altitude(z) - h_t})
        return self._arc("entry", res, self._flown("entry", 2, lambda t, z: u))

    def sensed(self, x):
        """Sensed (L, D) accelerations [m/s^2] in the glide: the truth's aerodynamic
        accelerations through the IMU (scale factor, bias, noise)."""
        t = self._last[1] if self._last is not None else 0.0
        z = self.to_truth("entry", x, t)
        a = self.world.aux("entry", z, t, np.zeros(7) + np.array([0, 0, 0, 0, 0, 1, 1]))
        L, D = self.imu.sense([a["L"], a["D"]])
        return float(L), float(D)

    # ---- beyond the Plant interface --------------------------------------------------------
    def navigated(self, x, t: float, phase: str | None = None) -> np.ndarray:
        """Planner state x at t as the navigation sees it: the Gauss-Markov ECI position and
        velocity errors added to the truth, converted back to planner variables."""
        if phase is None:
            phase = "oms" if len(x) == _NSTATE["oms"] else (self._last[0] if self._last is not None
                                                           and self._last[0] != "oms" else "ascent")
        z = self.to_truth(phase, x, t).copy()
        dp, dv = self.nav.at(t)
        z[:3] += dp
        z[3:6] += dv
        xn = self.to_planner(phase, z, t)
        xn[6:] = np.asarray(x, float)[6:]
        return xn

    def truth_state(self):
        """(phase, t, ECI truth state) of the last state returned."""
        return None if self._last is None else (self._last[0], self._last[1], self._last[3].copy())

    def taem_state(self) -> dict:
        """Geodetic altitude, Earth-relative speed, flight-path angle, geodetic latitude and
        longitude (Earth-fixed) of the last truth state: the judge's view."""
        ph, t, z = self.truth_state()
        from sim_vehicle.truth import earth as E
        e = self.world.config.earth
        r_ecef, v_rel = E.eci_to_ecef(z[:3], z[3:6], t, e.omega)
        lat, lon, h = E.ecef_to_geodetic(r_ecef, e)
        east, north, up = E.enu_basis(r_ecef, e)
        v = float(np.linalg.norm(v_rel))
        return dict(t=t, h=float(h), lat=float(lat), lon=float(lon), v=v,
                    gamma=math.asin(float(v_rel @ up) / v),
                    chi=math.atan2(float(v_rel @ north), float(v_rel @ east)))
