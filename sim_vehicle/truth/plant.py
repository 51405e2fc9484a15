"""The truth world for one flight: environment choice + dispersions -> a parameter vector, and
the compiled integration of each phase in ECI.

`TruthConfig` says which Earth, atmosphere and modelling options the world has (`wgs84()`: the
truth; `planner_equivalent(...)`: the planner's own world, for the cross-check);
`TruthWorld(config, dispersions)` flies phases: `fly(phase, z0, t0, t1, controls, ...)`.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from functools import lru_cache

import casadi as ca
import numpy as np

from . import earth as E, eom, integrator, vehicle_data
from .atmosphere import AtmosphereChoice
from .dispersions import Dispersions

__all__ = ["TruthConfig", "TruthWorld", "steppers", "DEFAULT_RTOL"]

# Integration tolerance (relative, and absolute relative to the planner's magnitudes: 1e-9 of
# Re = 6.4 mm, of sqrt(mu/Re) = 7.9 um/s per step). Measured against a 1e-12 reference in
# tests/test_truth_crosscheck.py and benchmarks/truth_speed.py: the whole entry glide's TAEM
# state within 1 m and 1 mm/s.
DEFAULT_RTOL = 1e-9


@dataclass(frozen=True)
class TruthConfig:
    earth: E.EarthModel = field(default_factory=E.EarthModel.wgs84)
    atmosphere: AtmosphereChoice = field(default_factory=AtmosphereChoice)
    thrust_frame: str = "earth"    # thrust/attitude reference velocity: "earth"-relative or "inertial"
    oms_aero: bool = True          # the orbiter's drag and lift in the coast/OMS phase
    alpha_oms_deg: float = 40.0    # attitude assumed for that (entry attitude, bank 0)
    rtol: float = DEFAULT_RTOL
    compile: bool = True

    @classmethod
    def wgs84(cls, **kw) -> "TruthConfig":
        return cls(**kw)

    @classmethod
    def planner_equivalent(cls, vd=None, omega: float = 0.0, atmosphere: AtmosphereChoice | None = None,
                           **kw) -> "TruthConfig":
        """The planner's world: sphere Re, point-mass mu, no J2, the thesis model's exponential
        atmosphere with a constant speed of sound (or `atmosphere`: the earth model's is US76), no
        air in the OMS phase; thrust steered on the inertial velocity (thesis) for omega = 0, on
        the Earth-relative one otherwise."""
        vd = vd or vehicle_data.load()
        return cls(earth=E.EarthModel.planner_sphere(vd.Re, vd.mu, omega),
                   atmosphere=atmosphere or AtmosphereChoice("exponential", vd.rho0, vd.H, vd.a_sound),
                   thrust_frame="inertial" if omega == 0.0 else "earth", oms_aero=False, **kw)

    def with_(self, **kw) -> "TruthConfig":
        return replace(self, **kw)


@lru_cache(maxsize=None)
def steppers(vehicle_path: str, compile: bool = True) -> dict:
    """Compiled DOP853 steppers, RHS and aux functions of the three phases (one per process)."""
    vd = vehicle_data.load(vehicle_path)
    out = {}
    for ph in ("ascent", "oms", "entry"):
        rhs = eom.build_rhs(ph, vd)
        out[ph] = dict(step=integrator.CompiledStepper(rhs, compile=compile),
                       rhs=integrator._compile(rhs) if compile else rhs,
                       aux=integrator._compile(eom.build_aux(ph, vd)) if compile else eom.build_aux(ph, vd))
    return out


class TruthWorld:
    """One flight's world: parameters from config + dispersions; integrates truth states z."""

    def __init__(self, config: TruthConfig | None = None, dispersions: Dispersions | None = None,
                 vehicle: vehicle_data.VehicleData | None = None):
        self.config = config or TruthConfig()
        self.disp = dispersions or Dispersions.nominal()
        self.vd = vehicle or vehicle_data.load()
        self.fns = steppers(self.vd.path, self.config.compile)
        self.t_fail = math.inf
        self._build_params()

    # ---- parameters ------------------------------------------------------------------------
    def _build_params(self):
        c, d, vd = self.config, self.disp, self.vd
        e = c.earth
        s = eom.slices()
        P = np.zeros(eom.NP)
        P[s["mu"]], P[s["a"]], P[s["f"]], P[s["j2"]], P[s["r_ref"]], P[s["omega"]] = e.mu, e.a, e.f, e.j2, e.r_ref, e.omega
        atm = c.atmosphere
        P[s["atm_exp"]] = 1.0 if atm.kind == "exponential" else 0.0
        P[s["rho0"]], P[s["H"]], P[s["a_const"]] = atm.rho0, atm.H, atm.a_sound
        P[s["drho"]], P[s["dT"]] = d.drho, d.dT
        P[s["wind"]] = d.winds.as_vector()
        for k in ("ascent_cl", "ascent_cd", "entry_cl", "entry_cd"):
            P[s[k]] = d.aero[k]
        P[s["me_tf"]], P[s["me_isp"]], P[s["oms_tf"]], P[s["oms_isp"]] = d.me_thrust, d.me_isp, d.oms_thrust, d.oms_isp
        P[s["fail_T0"]] = vd.me_thrust_per_engine if (d.failed_engine and math.isfinite(self.t_fail)) else 0.0
        P[s["t_fail"]] = self.t_fail if math.isfinite(self.t_fail) else 0.0
        P[s["fail_tau"]] = d.fail_tau_s
        P[s["inert_mass"]] = vd.orbiter_inert_mass + d.inert_mass_kg
        P[s["thrust_rot"]] = 1.0 if c.thrust_frame == "earth" else 0.0
        P[s["oms_aero"]] = 1.0 if c.oms_aero else 0.0
        P[s["alpha_oms"]] = math.radians(c.alpha_oms_deg)
        self.P_np = P
        self.P = ca.DM(P)

    def set_failure_time(self, t_fail: float):
        """The failed engine's tail-off starts at t_fail [s] (planner time)."""
        self.t_fail = float(t_fail)
        self._build_params()

    # ---- masses: planner variables <-> truth -------------------------------------------------
    @property
    def inert_mass(self) -> float:
        return self.vd.orbiter_inert_mass + self.disp.inert_mass_kg

    # ---- flying ----------------------------------------------------------------------------
    def scale(self, phase: str) -> np.ndarray:
        return eom.default_scale(phase, self.vd.Re, math.sqrt(self.vd.mu / self.vd.Re))

    def fly(self, phase: str, z0, t0: float, t1: float, controls, events=None, breaks=(),
            rtol: float | None = None) -> integrator.Result:
        """Integrate `phase` from truth state z0 at t0 to t1 or an event. controls: a callable
        (stage times (13,)) -> (nu, 13) array, or a constant control vector."""
        if not callable(controls):
            U = np.repeat(np.asarray(controls, float).reshape(-1, 1), integrator.STAGE_C.size, axis=1)
            Ud = ca.DM(U)
            controls = (lambda _tt, Ud=Ud: Ud)
        st = self.fns[phase]["step"]
        return integrator.integrate(st, z0, t0, t1, controls, self.P, self.scale(phase),
                                    rtol=rtol or self.config.rtol, events=events, breaks=breaks,
                                    h0=getattr(st, "last_h", None))

    def rhs(self, phase: str, z, t: float, u) -> np.ndarray:
        return np.asarray(self.fns[phase]["rhs"](z, t, u, self.P)).ravel()

    def aux(self, phase: str, z, t: float, u) -> dict:
        out = np.asarray(self.fns[phase]["aux"](z, t, u, self.P)).ravel()
        return dict(zip(eom.AUX_NAMES, (float(v) for v in out)))

    def geodetic_altitude(self, z) -> float:
        return float(E.geodetic_altitude(np.asarray(z[:3], float), self.config.earth))

    def energy(self, z) -> float:
        """Inertial specific energy of the point-mass + J2 field [J/kg] (conserved in a
        drag-free, thrust-free flight with omega irrelevant: the ECI field is static)."""
        r = np.asarray(z[:3], float)
        v = np.asarray(z[3:6], float)
        e = self.config.earth
        rn = np.linalg.norm(r)
        s = r[2] / rn
        U = -e.mu / rn * (1.0 - e.j2 * (e.r_ref / rn) ** 2 * 0.5 * (3.0 * s * s - 1.0))
        return 0.5 * float(v @ v) + float(U)
