"""The truth's engines run only on the propellant they have (sim_vehicle/truth/propulsion.py).

An OMS burn commanded for longer than the tanks hold stops at the dry orbiter: the mass never
falls below it, and the speed gained is the rocket equation's for the propellant there was
(Tsiolkovsky, computed here), not for the burn time commanded. Before this, a plan burning the
OMS to its last kilogram, flown with a lower dispersed Isp, left the truth orbiter lighter than
its dry mass and every entry re-plan was refused for an infeasible initial mass.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from sim_vehicle.truth import Dispersions, TruthConfig
from sim_vehicle.truth.plant import TruthWorld

PROPELLANT_KG = 400.0


def _burn(world, seconds, thrust_fraction):
    vd = world.vd
    r = 6378137.0 + 300e3
    v = math.sqrt(3.986004418e14 / r)
    m_dry = world.inert_mass
    z0 = np.array([r, 0.0, 0.0, 0.0, v, 0.0, m_dry + PROPELLANT_KG])
    u = np.array([thrust_fraction * vd.oms_thrust_max, 0.0, 0.0])
    return z0, world.fly("oms", z0, 0.0, seconds, u), m_dry


def test_oms_burn_stops_at_the_dry_mass_with_the_rocket_equations_speed():
    disp = Dispersions.nominal().with_(oms_isp=-0.03, oms_thrust=0.02)
    w = TruthWorld(TruthConfig(), disp)
    vd = w.vd
    isp_true = vd.oms_isp * (1.0 - 0.03)
    mdot = vd.oms_thrust_max * 1.02 / (isp_true * vd.g0)
    t_empty = PROPELLANT_KG / mdot
    z0, res, m_dry = _burn(w, 3.0 * t_empty, 1.0)
    m = res.z[:, 6]
    assert m.min() >= m_dry - 1e-3, m.min() - m_dry          # never lighter than the dry orbiter (to mg)
    assert m[-1] <= m_dry + 1.0                               # the tanks are empty (ramp: last kg)
    _, coast, _ = _burn(w, 3.0 * t_empty, 0.0)
    dv = np.linalg.norm(res.z[-1, 3:6] - coast.z[-1, 3:6])
    dv_rocket = isp_true * vd.g0 * math.log((m_dry + PROPELLANT_KG) / m_dry)
    assert abs(dv - dv_rocket) / dv_rocket < 0.01, (dv, dv_rocket)


def test_a_burn_within_the_propellant_is_not_cut_short():
    w = TruthWorld(TruthConfig(), Dispersions.nominal())
    vd = w.vd
    mdot = vd.oms_thrust_max / (vd.oms_isp * vd.g0)
    t = 0.5 * PROPELLANT_KG / mdot
    z0, res, m_dry = _burn(w, t, 1.0)
    assert abs((z0[6] - res.z[-1, 6]) - mdot * t) < 1e-6 * mdot * t


def test_main_engine_depletion_is_an_event_of_the_truth_ascent():
    """The stack's main engines run dry: the truth plant says "depletion" (the closed loop then
    separates the tank) at the time the propellant lasts, not at the end of the interval: the
    event on z[6] still fires with the last-kilogram ramp (both integrators step past the
    ramp's millisecond time constant and cross zero)."""
    from sim_vehicle.truth_plant import TruthPlant
    from tal_planner.vehicle import dynamics as dyn
    from tal_planner.vehicle.config import load_vehicle
    veh = load_vehicle()
    plant = TruthPlant(veh, Dispersions.nominal(), model="thesis", config=TruthConfig.planner_equivalent())
    m1 = 3000.0
    x0 = np.array([veh.Re + 110e3, math.radians(-70.0), math.radians(33.0), 6000.0, math.radians(1.0),
                   math.radians(35.0), m1, veh.oms_load, math.radians(2.0)])

    def law(t, x):
        return np.array([veh.me_thrust_max, 0.0, 0.0, 0.0, 0.0])
    mdot = veh.me_thrust_max / (veh.me_isp * veh.g0)
    arc = plant.fly_ascent_law(x0, 100.0, 200.0, law)
    assert arc.event == "depletion"
    assert float(arc.t[-1]) - 100.0 == pytest.approx(m1 / mdot, abs=0.05)
    # flown from a plan (the compiled integrator: accurate enough that z[6] never crosses 0)
    from tal_planner.ocp.lgl import lgl_nodes
    from tal_planner.ocp.solution import PhaseSolution
    n = 8
    t = 100.0 + (np.asarray(lgl_nodes(n)) + 1.0) * 0.5 * 100.0
    U = np.tile([veh.me_thrust_max, 0.0, 0.0, 0.0, 0.0], (n + 1, 1))
    ps = PhaseSolution.from_arrays("ascent", t, np.zeros((n + 1, len(dyn.ASCENT_STATES))), U,
                                   list(dyn.ASCENT_STATES), list(dyn.ASCENT_CONTROLS), [0])
    plant2 = TruthPlant(veh, Dispersions.nominal(), model="thesis", config=TruthConfig.planner_equivalent())
    arc = plant2.fly_plan_phase(ps, x0, 100.0, 200.0)
    assert arc.event == "depletion"
    assert float(arc.t[-1]) - 100.0 == pytest.approx(m1 / mdot, abs=0.05)


def test_the_truth_ascent_of_a_plan_cuts_off_at_an_energy():
    """TruthPlant.fly_plan_phase(e_cutoff=...): the ascent stops ("cutoff") where the specific
    energy v^2/2 - mu/r of the state in the planner's frame reaches e_cutoff, here the energy of
    the same flight 20 s in (flown without it), before the propellant runs out."""
    from sim_vehicle.truth_plant import TruthPlant
    from tal_planner.ocp.lgl import lgl_nodes
    from tal_planner.ocp.solution import PhaseSolution
    from tal_planner.vehicle import dynamics as dyn
    from tal_planner.vehicle.config import load_vehicle
    veh = load_vehicle()
    x0 = np.array([veh.Re + 110e3, math.radians(-70.0), math.radians(33.0), 6000.0, math.radians(1.0),
                   math.radians(35.0), 30000.0, veh.oms_load, math.radians(2.0)])
    n = 8
    t = 100.0 + (np.asarray(lgl_nodes(n)) + 1.0) * 0.5 * 100.0
    U = np.tile([veh.me_thrust_max, 0.0, 0.0, 0.0, 0.0], (n + 1, 1))
    ps = PhaseSolution.from_arrays("ascent", t, np.zeros((n + 1, len(dyn.ASCENT_STATES))), U,
                                   list(dyn.ASCENT_STATES), list(dyn.ASCENT_CONTROLS), [0])

    def energy(x):
        return 0.5 * x[3] ** 2 - veh.mu / x[0]
    free = TruthPlant(veh, Dispersions.nominal(), model="thesis", config=TruthConfig.planner_equivalent())
    e20 = energy(free.fly_plan_phase(ps, x0, 100.0, 120.0).final)
    plant = TruthPlant(veh, Dispersions.nominal(), model="thesis", config=TruthConfig.planner_equivalent())
    arc = plant.fly_plan_phase(ps, x0, 100.0, 200.0, e_cutoff=e20)
    assert arc.event == "cutoff" and float(arc.t[-1]) == pytest.approx(120.0, abs=0.01)
    assert energy(arc.final) == pytest.approx(e20, rel=1e-7)
