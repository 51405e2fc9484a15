"""The model world: the vehicle flown through the planner's own equations of motion
(`integrate.integrate_phase`, i.e. `dynamics`, in the planning model of `veh`) with a flight's
scale-factor dispersions (`Dispersion`: entry CL, CD, density; white navigation error). The
closed loop's world "model" (`closed_loop.FlightOptions.world`); the truth world's adapter
with the same methods is `sim_vehicle.truth_plant.TruthPlant`.

States in ``dynamics.*_STATES`` order, SI units.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from tal_planner.vehicle import dynamics as dyn
from tal_planner.onboard.guidance import GuidanceConfig
from tal_planner.onboard.integrate import Arc, integrate_phase
from tal_planner.ocp.solution import PhaseSolution

__all__ = ["Dispersion", "Plant"]


@dataclass
class Dispersion:
    cl_scale: float = 1.0
    cd_scale: float = 1.0
    rho_scale: float = 1.0
    nav_pos_sigma_m: float = 0.0
    nav_vel_sigma_mps: float = 0.0
    seed: int = 0

    def nav_error(self, rng, x, n_kin=6):
        """x (state array, *_STATES order) with navigation error: 1-sigma position in m on
        r/theta/phi, velocity in m/s on v and its direction."""
        x = np.array(x, float)
        if self.nav_pos_sigma_m <= 0 and self.nav_vel_sigma_mps <= 0:
            return x
        dp = rng.normal(0.0, self.nav_pos_sigma_m, 3)
        dv = rng.normal(0.0, self.nav_vel_sigma_mps, 3)
        r, v = x[0], x[3]
        x[0] += dp[0]
        x[1] += dp[1] / (r * math.cos(x[2]))
        x[2] += dp[2] / r
        x[3] += dv[0]
        x[4] += dv[1] / v
        x[5] += dv[2] / (v * math.cos(x[4]))
        return x


class Plant:
    """The vehicle: flies given controls through the model's equations with the flight's true
    aerodynamics. Entry: the autopilot flies attitude commands at the bounded rates."""

    def __init__(self, veh, disp: Dispersion, rtol: float = 1e-8, gcfg: GuidanceConfig | None = None,
                 entry_rtol: float = 1e-7):
        self.veh, self.disp, self.rtol, self.entry_rtol = veh, disp, rtol, entry_rtol
        self.gcfg = gcfg or GuidanceConfig()
        self.kl = disp.cl_scale * disp.rho_scale
        self.kd = disp.cd_scale * disp.rho_scale

    def fly_ascent_law(self, x, t0, t1, law, e_cutoff: float | None = None) -> Arc:
        """Mated ascent on a control law over [t0, t1]; stops where the main-engine propellant
        runs out (Arc.event = "depletion") or, given e_cutoff, where the specific energy
        v^2/2 - mu/r [J/kg] reaches it (Arc.event = "cutoff")."""
        ev = {"depletion": lambda t, xx: xx[6]}
        if e_cutoff is not None:
            mu = self.veh.mu
            ev["cutoff"] = lambda t, xx: e_cutoff - (0.5 * xx[3] * xx[3] - mu / xx[0])
        return integrate_phase(self.veh, "ascent", x, t0, t1, law, events=ev, rtol=self.rtol, atol=self.rtol)

    def fly_coast(self, x, t0, t1) -> Arc:
        """Orbiter alone after tank separation, engines off (OMS phase, T2 = 0), over [t0, t1]."""
        u0 = np.zeros(len(dyn.OMS_CONTROLS))
        return integrate_phase(self.veh, "oms", x, t0, t1, lambda t, _x: u0, rtol=self.rtol, atol=self.rtol)

    def fly_plan_phase(self, ps: PhaseSolution, x, t0, t1, e_cutoff: float | None = None) -> Arc:
        """Phase `ps` (ascent or oms) flown with the plan's controls (held at the phase's ends
        outside it) from x over [t0, t1]. The ascent stops where the main-engine propellant runs
        out (Arc.event = "depletion": the engines cut off, the tank goes) or, given e_cutoff,
        where the specific energy v^2/2 - mu/r reaches it (Arc.event = "cutoff")."""
        if t1 <= t0 + 1e-9:
            return Arc(ps.name, np.array([t0]), np.asarray(x, float)[None, :], ps.u[:1].copy())
        lo, hi = ps.t0, ps.tf
        ev = {"depletion": lambda t, xx: xx[6]} if ps.name == "ascent" else None
        if ev is not None and e_cutoff is not None:
            mu = self.veh.mu
            ev["cutoff"] = lambda t, xx: e_cutoff - (0.5 * xx[3] * xx[3] - mu / xx[0])
        return integrate_phase(self.veh, ps.name, x, t0, t1,
                               lambda t, _x: ps.interpolate(min(max(t, lo), hi))[1][0],
                               events=ev, rtol=self.rtol, atol=self.rtol)

    def fly_entry(self, x, t0, t1, alpha_cmd, sigma_cmd) -> Arc:
        """Entry glide over [t0, t1] with the autopilot on (alpha_cmd, sigma_cmd); stops at the
        h_TAEM crossing (Arc.event = "taem")."""
        h_t = self.veh.Re + self.veh.taem_h
        cfg = self.gcfg

        b = self.veh.bounds
        lo2, hi2, lo3, hi3 = b["w2"].lo, b["w2"].hi, b["w3"].lo, b["w3"].hi

        def law(_t, xx):  # guidance.autopilot_rates on floats (the plant's hot loop)
            return np.array([min(max((alpha_cmd - xx[7]) / cfg.tau_alpha_s, lo2), hi2),
                             min(max((sigma_cmd - xx[8]) / cfg.tau_sigma_s, lo3), hi3)])
        return integrate_phase(self.veh, "entry", x, t0, t1, law, events={"taem": lambda t, xx: xx[0] - h_t},
                               rtol=self.entry_rtol, atol=self.entry_rtol, cl_scale=self.kl, cd_scale=self.kd)

    def sensed(self, x):
        """Sensed (L, D) accelerations [m/s^2] in the glide (the IMU: the true aerodynamics)."""
        a = dyn.entry_aero(dict(zip(dyn.ENTRY_STATES, (float(v) for v in x))), self.veh, self.kl, self.kd)
        return float(a["L"]), float(a["D"])
