"""Hard entry limits on board (issue 32; docs/model.md, "Hard limits on board"): `limits="hard"`
makes the vehicle's load factor, dynamic pressure and heating limits path constraints; the
thesis study keeps the thesis's soft J3."""
import math

import pytest

from tal_planner.onboard.abort_problem import DEFAULT_LIMITS, build_abort_problem, build_entry_problem
from tal_planner.onboard.planner import AbortPlanner
from tal_planner.vehicle import dynamics as dyn
from tal_planner.vehicle.config import load_vehicle
from tal_planner.vehicle.sites import get_site
from tal_planner.vehicle.thesis_cases import thesis_state

THESIS = load_vehicle()
EARTH = load_vehicle(model="earth")
G0 = 9.80665


def _peaks(sol, veh):
    """Peak sensed aerodynamic acceleration [g], dynamic pressure [Pa] and heating [W/m^2] of a
    plan's entry, computed here from the SPEC's formulas (rho0 e^(-h/H), L, D on S / m)."""
    out = [0.0, 0.0, 0.0]
    ph = sol.phases["entry"]
    cl0, cl1 = veh.entry_cl
    cd0, cd1, cd2 = veh.entry_cd
    for x in ph.x:
        s = dict(zip(dyn.ENTRY_STATES, x))
        rho = 1.225 * math.exp(-(s["r"] - 6378e3) / 7000.0)
        q = 0.5 * rho * s["v"] ** 2
        a = s["alpha"]
        cl, cd = cl0 + cl1 * a, cd0 + cd1 * a + cd2 * a * a
        acc = q * 250.0 * math.hypot(cl, cd) / s["m"]
        qdot = 2.0e8 * math.sqrt(rho / 1.225) * (s["v"] / math.sqrt(3.986004418e14 / 6378e3)) ** 3.15
        out = [max(out[0], acc / G0), max(out[1], q), max(out[2], qdot)]
    return out


def test_defaults_soft_for_the_thesis_model_hard_on_board():
    assert DEFAULT_LIMITS == {"thesis": "soft", "earth": "hard"}
    assert AbortPlanner(veh=THESIS, warm_table=None, prebuild=False).limits == "soft"
    assert AbortPlanner(veh=EARTH, warm_table=None, prebuild=False).limits == "hard"
    with pytest.raises(ValueError, match="limits"):
        build_abort_problem(THESIS, limits="firm")


def test_hard_limits_add_rows_and_soft_adds_none():
    def rows(pr):
        return {c.name for c in pr.phase("entry").path}
    assert not rows(build_abort_problem(THESIS, limits="soft")) & {"hard_load_factor", "hard_q", "hard_qdot"}
    assert {"hard_load_factor", "hard_q", "hard_qdot"} <= rows(build_abort_problem(THESIS, limits="hard"))
    assert {"hard_load_factor", "hard_q", "hard_qdot"} <= rows(build_entry_problem(EARTH))
    assert EARTH.hard_load_factor_max == pytest.approx(3.0 * G0)


def test_100pct_senegal_pulls_more_than_3g_soft_and_at_most_3g_hard():
    """The thesis's soft J3 lets 100 % -> Senegal pull ~4 g; with hard limits the earth model's
    plan (75 %: from 100 % the earth model's honest phase 2 leaves Senegal out of reach, long)
    stays within 3 g (and the limits on q and heating), and the thesis model's case, which
    cannot, is infeasible with the limits named in its reason."""
    site = get_site("senegal")
    soft = AbortPlanner(veh=THESIS, warm_table=None).plan(thesis_state(100, THESIS), site)
    assert soft.status == "solved" and _peaks(soft.solution, THESIS)[0] > 3.5
    earth = AbortPlanner(veh=EARTH, warm_table=None)
    late = earth.plan(thesis_state(100, EARTH), site)
    assert late.status == "infeasible" and " long of the site" in late.reason, late.reason
    hard = earth.plan(thesis_state(75, EARTH), site)
    assert hard.status == "solved", hard.reason
    n, q, qdot = _peaks(hard.solution, EARTH)
    assert n <= 3.0 + 1e-6 and q <= 16.37e3 and qdot <= 2.83e6, (n, q, qdot)
    th = AbortPlanner(veh=THESIS, warm_table=None, limits="hard").plan(thesis_state(100, THESIS), site)
    assert th.status == "infeasible" and "hard entry limits: load factor 3.0 g" in th.reason, th.reason


def _final_gamma_rate(sol):
    """dgamma/dt [rad/s] at the end of a plan's entry, from its own interpolant over the last
    0.2 s (a finite difference: independent of the rate expression the event uses)."""
    ph = sol.phases["entry"]
    x = ph.interpolate([ph.tf - 0.2, ph.tf])[0]
    return float(x[1, 4] - x[0, 4]) / 0.2


def test_hard_plans_arrive_at_taem_steady_and_soft_ones_pull_out():
    """limits="hard" adds the event taem.gamma_rate (|gamma'| <= 0.1 deg/s at the final node,
    vehicle.toml taem_gamma_rate_max): the plan arrives in a steady glide. The same case with the
    thesis's soft limits ends in a pull-out (gamma' several tenths of a deg/s), where the judged
    speed and flight-path angle move with every metre of navigated altitude."""
    names = {e.name for e in build_abort_problem(EARTH, limits="hard").events}
    assert "taem.gamma_rate" in names
    assert "taem.gamma_rate" not in {e.name for e in build_abort_problem(EARTH, limits="soft").events}
    assert "taem.gamma_rate" in {e.name for e in build_entry_problem(EARTH).events}
    assert EARTH.taem_gamma_rate_max == pytest.approx(math.radians(0.1))
    site, st = get_site("dakar"), thesis_state(75, EARTH)
    hard = AbortPlanner(veh=EARTH, warm_table=None, limits="hard").plan(st, site, spline_score=False)
    soft = AbortPlanner(veh=EARTH, warm_table=None, limits="soft").plan(st, site, spline_score=False)
    assert hard.feasible and soft.feasible, (hard.reason, soft.reason)
    g_hard, g_soft = _final_gamma_rate(hard.solution), _final_gamma_rate(soft.solution)
    assert abs(g_hard) <= math.radians(0.11), math.degrees(g_hard)  # 0.1 deg/s at the node, FD over 0.2 s
    assert g_soft > math.radians(0.3), math.degrees(g_soft)
