"""The ROS-free closed loop's pieces that need no planner: the bridge flown while the failure
plan is computed, the navigation error, and the plan clock/latency bookkeeping."""
from __future__ import annotations

import math

import numpy as np
import pytest

from tal_planner import dynamics as dyn
from tal_planner.closed_loop import ClosedLoop, Dispersion, Plant, PlannerPort
from tal_planner.propagate import nominal
from tal_planner.thesis_cases import thesis_state
from tal_planner.vehicle.config import load_vehicle


@pytest.fixture(scope="module")
def veh():
    return load_vehicle()


def test_bridge_holds_the_flight_path_angle_on_two_engines(veh):
    """60 s after a 50 % failure on two engines: the nominal three-engine steering sinks the
    vehicle (gamma 0.44 -> -3.5 deg, measured), the bridge holds gamma within 1.5 deg and
    never asks more than the thrust-angle bounds."""
    nom = nominal()
    t0 = thesis_state(50)["t0"]
    x0 = np.array([nom.state_at(t0)[k] for k in dyn.ASCENT_STATES])
    plant = Plant(veh, Dispersion())
    law = nom.law
    plain = plant.fly_ascent_law(x0, t0, t0 + 60.0, lambda t, x: law(t))
    bridge = plant.fly_ascent_law(x0, t0, t0 + 60.0, ClosedLoop(veh, None, nominal=nom)._bridge_law(float(x0[4])))
    assert math.degrees(x0[4] - plain.x[-1, 4]) > 3.0  # the dispersion of the bridge matters
    assert abs(math.degrees(bridge.x[-1, 4] - x0[4])) < 1.5, math.degrees(bridge.x[-1, 4])
    b = veh.bounds["beta"]
    assert b.lo - 1e-12 <= bridge.u[:, 4].min() and bridge.u[:, 4].max() <= b.hi + 1e-12
    # two engines: thrust clipped at the two-engine limit
    assert bridge.u[:, 0].max() <= veh.T1_bounds.hi + 1e-6


def test_navigation_error_statistics():
    d = Dispersion(nav_pos_sigma_m=100.0, nav_vel_sigma_mps=1.0)
    rng = np.random.default_rng(0)
    x = np.array([6.45e6, -0.9, 0.45, 6000.0, 0.01, 0.2, 1e5, 0.7, 0.1])
    errs = np.array([d.nav_error(rng, x) - x for _ in range(4000)])
    r, v = x[0], x[3]
    pos = np.column_stack([errs[:, 0], errs[:, 1] * r * math.cos(x[2]), errs[:, 2] * r])
    vel = np.column_stack([errs[:, 3], errs[:, 4] * v, errs[:, 5] * v * math.cos(x[4])])
    np.testing.assert_allclose(pos.std(axis=0), 100.0, rtol=0.05)
    np.testing.assert_allclose(vel.std(axis=0), 1.0, rtol=0.05)
    assert np.all(errs[:, 6:] == 0.0)  # mass and attitude untouched
    assert np.array_equal(Dispersion().nav_error(rng, x), x)


class _Scripted(PlannerPort):
    """Answers each request with no plan after `wall` seconds of 'planning'."""

    def __init__(self, wall):
        self.wall, self.res = wall, None

    def request(self, kind, state, t, site_id=None):
        self.res = {"phases": None, "site_id": "senegal", "wall_s": self.wall, "reason": "scripted"}

    def result(self, block=False):
        r, self.res = self.res, None
        return r


@pytest.mark.parametrize("latency, flown", [("measured", 7.5), (3.0, 3.0), ("held", 0.0)])
def test_the_vehicle_flies_on_while_the_plan_is_computed(veh, latency, flown):
    """The answer to the failure request is due `latency` after it; until then the vehicle
    flies (states emitted, time running), then the flight ends without a plan."""
    seen = []
    loop = ClosedLoop(veh, _Scripted(7.5), latency=latency, nominal=nominal(),
                      on_state=lambda t, x, ph, arc: seen.append(t), ascent_step_s=1.0)
    t0 = thesis_state(75)["t0"]
    res = loop.run(t0)
    assert res.report["no_plan"] and not res.report["inside"]
    assert res.plans[0]["t_ready"] == pytest.approx(t0 + flown)
    assert max(seen) == pytest.approx(t0 + flown) and all(b >= a for a, b in zip(seen, seen[1:]))
