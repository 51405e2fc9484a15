"""The ROS-free closed loop's pieces that need no planner: the bridge flown while the failure
plan is computed, the navigation error, and the plan clock/latency bookkeeping."""
from __future__ import annotations

import math

import numpy as np
import pytest

from tal_planner.vehicle import dynamics as dyn
from sim_vehicle.closed_loop import ClosedLoop, Dispersion, Plant, PlannerPort
from tal_planner.onboard.propagate import nominal
from tal_planner.vehicle.thesis_cases import thesis_state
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


@pytest.mark.parametrize("energy_cutoff", [False, True])
def test_the_bridge_cuts_off_and_the_orbiter_coasts(veh, energy_cutoff):
    """A failure at the nominal cut-off (100 %) with a 20 s plan. The bridge stops the main
    engines at the nominal cut-off energy (at once here); without that rule, at depletion (two
    engines burn the ~11 t left in ~12 s). Either way the tank goes and the orbiter coasts.
    Before this the bridge burnt on with negative propellant (m1 -6660 kg after 20 s, v 8236
    m/s: beyond orbital speed); with depletion only, 10 s of two-engine burn left Senegal
    unreachable from the state a plan could be asked for (83 s, no feasible plan)."""
    seen = []
    loop = ClosedLoop(veh, _Scripted(20.0), latency="measured", nominal=nominal(), bridge_cutoff=energy_cutoff,
                      on_state=lambda t, x, ph, arc: seen.append((t, ph, np.array(x))), ascent_step_s=5.0)
    t0 = thesis_state(100)["t0"]
    res = loop.run(t0)
    cut = [e for e in res.events if e["what"] in ("depletion", "cutoff")]
    assert len(cut) == 1, res.events
    if energy_cutoff:
        assert cut[0]["what"] == "cutoff" and cut[0]["t_s"] < t0 + 0.1, res.events
    else:
        assert cut[0]["what"] == "depletion" and t0 + 5.0 < cut[0]["t_s"] < t0 + 20.0, res.events
    mated = [x for _, ph, x in seen if len(x) == len(dyn.ASCENT_STATES)]
    assert min(x[6] for x in mated) > -1e-3  # never negative propellant
    coast = [(t, x) for t, ph, x in seen if ph == "oms"]
    assert coast and coast[-1][0] == pytest.approx(t0 + 20.0)
    # engines off: the orbiter keeps its mass (the tank and any propellant left went), and gains
    # no speed beyond what gravity gives
    x_cut = mated[-1]
    m_sep = coast[0][1][6]
    assert m_sep == pytest.approx(dyn.separation_mass(dict(zip(dyn.ASCENT_STATES, x_cut)), veh), rel=1e-9) or \
        m_sep == pytest.approx(float(dyn.separation_mass(dict(zip(dyn.ASCENT_STATES, x_cut)), veh)), rel=1e-9)
    assert all(x[6] == pytest.approx(m_sep) for _, x in coast)
    v_cut = max(x[3] for x in mated)
    assert max(x[3] for _, x in coast) < v_cut + 1.0
    assert v_cut < math.sqrt(veh.mu / x_cut[0]) + (5.0 if energy_cutoff else 300.0)


class _Canned(PlannerPort):
    """Answers every request with the same plan (phases) after `wall` s; records the requests."""

    def __init__(self, phases, wall):
        self.phases, self.wall, self.res, self.requests, self.states = phases, wall, None, [], []

    def request(self, kind, state, t, site_id=None):
        self.requests.append((kind, float(t), site_id))
        self.states.append(dict(state))
        ph = self.phases if self.phases is not None else _fake_plan(state["t0"], 200.0)
        self.res = {"phases": ph, "site_id": "senegal", "wall_s": self.wall, "reason": "canned"}

    def result(self, block=False):
        r, self.res = self.res, None
        return r


def _fake_plan(t0, dur):
    """A stand-in three-phase plan (constant controls) long enough for the loop's bookkeeping."""
    from tal_planner.ocp.solution import PhaseSolution

    def ph(name, a, b, nx, u):
        t = np.linspace(a, b, 5)
        return PhaseSolution.from_arrays(name, t, np.zeros((5, nx)), np.tile(u, (5, 1)),
                                         list(dyn.PHASES[name][0]), list(dyn.PHASES[name][1]), [0])
    return {"ascent": ph("ascent", t0, t0 + dur, 9, [3.0e6, 0.0, 0.0, 0.0, 0.0]),
            "oms": ph("oms", t0 + dur, t0 + dur, 7, [0.0, 0.0, 0.0]),
            "entry": ph("entry", t0 + dur, t0 + dur + 10.0, 9, [0.0, 0.0])}


@pytest.mark.parametrize("wall, catchups", [(10.0, 2), (1.0, 0)])
def test_a_late_plan_is_followed_by_a_re_plan_from_the_state_now(veh, wall, catchups, monkeypatch):
    """A plan adopted more than catchup_s after its request was made for a state the vehicle no
    longer has: the loop asks at once for a re-plan of the chosen site from the state now (at
    most catchup_max in a row, only with powered flight left). Without it a 15 s cold plan of
    a failure at 44 s was flown 15 s late open loop: 13 half-widths and 126 m/s off at TAEM
    (Monte Carlo seed 1, flight 3; with the re-plans: inside)."""
    t0 = thesis_state(25)["t0"]
    port = _Canned(_fake_plan(t0, 200.0), wall)
    loop = ClosedLoop(veh, port, latency="measured", nominal=nominal(), ascent_step_s=5.0, replan_period_s=0.0)
    monkeypatch.setattr(ClosedLoop, "_fly_oms_entry", lambda self, ph, t, x, site: self._result({"stub": True}))
    loop.run(t0)
    asks = port.requests
    assert asks[0] == ("abort", t0, None)
    assert len(asks) == 1 + catchups, asks
    for k, (kind, t, site) in enumerate(asks[1:], 1):  # each right at the previous adoption, for the chosen site
        assert kind == "abort" and site == "senegal" and t == pytest.approx(t0 + k * wall)


@pytest.mark.parametrize("pct, wall, lead", [(25, 3.0, 10.0), (25, 14.0, 10.0), (100, 3.0, 10.0)])
def test_the_failure_plan_is_asked_for_the_state_predicted_at_its_adoption(veh, pct, wall, lead, monkeypatch):
    """plan_lead_s: the failure plan is asked for the bridge state that far ahead (or 1 s
    before the bridge's cut-off; at 100 % that is at once: the failure state); a plan that takes less is
    adopted exactly at its start, unshifted, from the state it was planned for; a later one is
    shifted by its delay (and followed by a catch-up re-plan). Measured before (100 % -> Senegal,
    3 s latency): the 3 s of two-engine burn the plan never saw put TAEM 2.3 half-widths long."""
    t0 = thesis_state(pct)["t0"]
    port = _Canned(None, wall)
    seen = []
    loop = ClosedLoop(veh, port, latency="measured", nominal=nominal(), ascent_step_s=5.0, replan_period_s=0.0,
                      plan_lead_s=lead, catchup_s=2.0, on_state=lambda t, x, ph, arc: seen.append((t, np.array(x))))
    monkeypatch.setattr(ClosedLoop, "_fly_oms_entry", lambda self, ph, t, x, site: self._result({"stub": True}))
    res = loop.run(t0)
    first, st = res.plans[0], port.states[0]
    if pct < 100:
        assert st["t0"] == pytest.approx(t0 + lead)
    else:  # the failure at the nominal cut-off energy: the bridge cuts off at once, plan from the failure state
        assert st["t0"] == pytest.approx(t0) and [e["what"] for e in res.events][1] == "cutoff"
    assert first["t_request"] == pytest.approx(t0)
    on_time = wall <= st["t0"] - t0
    assert first["t_adopted"] == pytest.approx(max(st["t0"], t0 + wall))
    assert ("clock_shift_s" in first) == (not on_time)
    if on_time:  # the vehicle is where the plan starts (no navigation error here)
        x_at = [x for t, x in seen if t == pytest.approx(st["t0"])][-1]
        np.testing.assert_allclose(x_at[:6], [st[k] for k in dyn.ASCENT_STATES[:6]], rtol=1e-6)
        assert len(port.requests) == 1  # on time: no catch-up
    elif pct < 100:
        assert port.requests[1][0] == "abort" and port.requests[1][1] == pytest.approx(t0 + wall)
    else:  # the orbiter alone: no ascent left to re-plan
        assert len(port.requests) == 1


class _Timed(_Canned):
    """_Canned with one wall time per request (the last repeats); OMS re-plans get a plan whose
    OMS phase starts at their own state's time."""

    def __init__(self, walls, oms_s=300.0):
        super().__init__(None, walls[0])
        self.walls, self.oms_s = list(walls), oms_s

    def request(self, kind, state, t, site_id=None):
        self.wall = self.walls[min(len(self.requests), len(self.walls) - 1)]
        self.requests.append((kind, float(t), site_id))
        self.states.append(dict(state))
        t0 = state["t0"]
        ph = _fake_plan(t0, 0.0)
        ph["oms"] = _fake_plan(t0, self.oms_s)["ascent"].__class__.from_arrays(
            "oms", np.linspace(t0, t0 + self.oms_s, 5), np.zeros((5, 7)), np.zeros((5, 3)),
            list(dyn.OMS_STATES), list(dyn.OMS_CONTROLS), [0])
        self.res = {"phases": ph, "site_id": "senegal", "wall_s": self.wall, "reason": "canned"}


@pytest.mark.parametrize("walls, n_oms", [((20.0, 1.0), 1), ((20.0, 5.0, 5.0), 2), ((1.0,), 0)])
def test_a_plan_still_late_at_tank_separation_is_re_planned_from_the_orbiter(veh, walls, n_oms, monkeypatch):
    """A failure at the nominal cut-off (100 %): the bridge cuts off at once and the orbiter
    coasts. A failure plan that arrives 20 s later was made for a state the vehicle left long
    ago, and there is no powered ascent left to catch it up: the loop re-plans from the orbiter
    state in the OMS phase (kind "oms", OMS_STATES), adopts the answer when it arrives and flies
    its OMS phase; a re-plan itself late is followed by another (catchup_max 2 in all). On time
    (1 s, inside catchup_s): none. Measured before (Monte Carlo seed 1, flight 53, failure at
    384 s, 14-16 s failure plan): flown shifted, 2.7 half-widths long at TAEM."""
    t0 = thesis_state(100)["t0"]
    port = _Timed(walls)
    glide = {}

    def stub_glide(self, x, t, ent, site):
        glide.update(t=t, x=np.array(x))
        return self._result({"stub": True})
    monkeypatch.setattr(ClosedLoop, "_glide", stub_glide)
    seen = []
    loop = ClosedLoop(veh, port, latency="measured", nominal=nominal(), ascent_step_s=5.0, replan_period_s=0.0,
                      on_state=lambda t, x, ph, arc: seen.append((t, ph, np.array(x))))
    res = loop.run(t0)
    kinds = [k for k, _, _ in port.requests]
    assert kinds == ["abort"] + ["oms"] * n_oms, port.requests
    t_ask = t0 + walls[0]
    for k in range(n_oms):  # each from the orbiter state at the previous adoption, for the chosen site
        kind, t, site = port.requests[1 + k]
        assert site == "senegal" and t == pytest.approx(t_ask)
        st = port.states[1 + k]
        assert set(dyn.OMS_STATES) <= set(st) and "m1" not in st and st["t0"] == pytest.approx(t_ask)
        x_then = [x for tt, ph, x in seen if tt == pytest.approx(t_ask) and len(x) == len(dyn.OMS_STATES)][-1]
        assert st["m"] == pytest.approx(x_then[6])
        t_ask += walls[min(1 + k, len(walls) - 1)]
    adopted = [p for p in res.plans if p["adopted"]]
    assert len(adopted) == 1 + n_oms
    # the flight reaches the glide at the end of the last adopted plan's OMS phase
    assert glide["t"] == pytest.approx(adopted[-1]["plan"]["oms"].tf)


def test_oms_replan_state_is_the_orbiter_with_no_main_engine_propellant(veh):
    from sim_vehicle.closed_loop import oms_replan_state
    st = dict(zip(dyn.OMS_STATES, [6.48e6, -1.1, 0.47, 7700.0, 0.01, -0.14, veh.orbiter_inert_mass + 9000.0]), t0=400.0)
    out = oms_replan_state(st, veh)
    assert out["m1"] == 0.0 and out["m2"] == pytest.approx(9000.0) and out["t0"] == 400.0
    assert dyn.ascent_mass(out, veh) - veh.et_dry_mass == pytest.approx(st["m"])  # the orbiter's mass


@pytest.mark.parametrize("oms_s", [20.0, 0.0])
def test_one_state_per_sim_instant_the_new_phase_at_a_switch(veh, oms_s, monkeypatch):
    """on_state gets each sim instant once (issue 12: the bags held 2-16 pairs of /vehicle/state
    with one sim time). At tank separation that instant's state is the orbiter's (OMS_STATES,
    the separated mass), not the stack's last; at the OMS cut-off (or at once, with no OMS phase)
    it is the glide's."""
    t0 = thesis_state(25)["t0"]
    ph = _fake_plan(t0, 20.0)
    ph["oms"] = ph["oms"].__class__.from_arrays(
        "oms", np.linspace(t0 + 20.0, t0 + 20.0 + oms_s, 5), np.zeros((5, 7)), np.zeros((5, 3)),
        list(dyn.OMS_STATES), list(dyn.OMS_CONTROLS), [0])
    seen = []

    def stub_glide(self, x, t, ent, site):
        self._state(t, x, "entry", None)
        return self._result({"stub": True})
    monkeypatch.setattr(ClosedLoop, "_glide", stub_glide)
    loop = ClosedLoop(veh, _Canned(ph, 1.0), latency="measured", nominal=nominal(), ascent_step_s=5.0,
                      replan_period_s=0.0, on_state=lambda t, x, phase, arc: seen.append((t, phase, np.array(x))))
    res = loop.run(t0)
    ts = [t for t, _, _ in seen]
    assert all(b > a for a, b in zip(ts, ts[1:])), [t for t, b in zip(ts, ts[1:]) if b <= t]
    t_sep = res.plans[0]["plan"]["ascent"].tf  # the plan adopted 1 s late, its clock shifted
    at_sep = [(ph_, x) for t, ph_, x in seen if t == pytest.approx(t_sep, abs=1e-6)]
    assert len(at_sep) == 1 and at_sep[0][0] == ("oms" if oms_s else "entry"), at_sep
    mated = [x for _, ph_, x in seen if ph_ == "ascent"][-1]
    assert at_sep[0][1][6] == pytest.approx(float(dyn.separation_mass(dict(zip(dyn.ASCENT_STATES, mated)), veh)),
                                            rel=1e-3)  # the orbiter (the stack weighs ~3x more)
    assert seen[-1][1] == "entry" and seen[-1][0] == pytest.approx(t_sep + oms_s, abs=1e-6)


def test_one_state_per_sim_instant_when_the_tank_went_while_planning(veh, monkeypatch):
    """A 100 % failure with a 20 s plan: the orbiter coasts meanwhile, and the OMS phase the plan
    starts at its adoption is not a second state of that instant."""
    t0 = thesis_state(100)["t0"]
    seen = []
    monkeypatch.setattr(ClosedLoop, "_glide", lambda self, x, t, ent, site: self._result({"stub": True}))
    loop = ClosedLoop(veh, _Canned(None, 20.0), latency="measured", nominal=nominal(), ascent_step_s=5.0,
                      replan_period_s=0.0, catchup_s=0.0, on_state=lambda t, x, phase, arc: seen.append((t, phase)))
    res = loop.run(t0)
    assert res.plans[0]["adopted"] and res.plans[0]["t_adopted"] == pytest.approx(t0 + 20.0)
    ts = [t for t, _ in seen]
    assert all(b > a for a, b in zip(ts, ts[1:])), [t for t, b in zip(ts, ts[1:]) if b <= t]


class _TimedPlanner:
    """AbortPlanner stand-in: readiness plans (from the nominal stub) feasible per `ready`,
    failure plans feasible per `ok` after `delay` seconds of wall."""

    def __init__(self, ready, ok, delay, cost):
        self.ready, self.ok, self.delay, self.cost, self.veh = ready, ok, delay, cost, None

    def plan(self, state, site, weights, warm=None, spline_score=False):
        import time
        from types import SimpleNamespace
        readiness = state.get("readiness", False)
        feasible = self.ready[site.id] if readiness else self.ok[site.id]
        if not readiness:
            time.sleep(self.delay[site.id])
        sol = SimpleNamespace(phases={})
        return SimpleNamespace(site=site, feasible=feasible, status="solved" if feasible else "infeasible",
                               cost=self.cost[site.id] if feasible else math.inf, solution=sol if feasible else None,
                               elastic=sol, reason="" if feasible else "test")


class _NominalStub:
    t = np.array([0.0, 400.0])

    def state_at(self, t):
        return {"t0": t, "readiness": True}


@pytest.mark.parametrize("spain_ready,want_site,slow", [(False, "senegal", False), (True, "spain", True)])
def test_failure_decision_does_not_wait_for_a_site_readiness_found_unreachable(spain_ready, want_site, slow):
    """decision_rule in the in-process port: Spain's plan takes 0.8 s and is cheaper; Senegal's
    takes 0.05 s. Found unreachable by readiness, Spain is not waited for (latency ~0.05 s,
    Senegal flown); found reachable, it is (latency >= 0.8 s, Spain flown)."""
    from sim_vehicle.closed_loop import InProcessPlanner
    pl = _TimedPlanner(ready={"senegal": True, "spain": spain_ready}, ok={"senegal": True, "spain": True},
                       delay={"senegal": 0.05, "spain": 0.8}, cost={"senegal": 3.0, "spain": 2.0})
    port = InProcessPlanner(planner=pl, readiness_period_s=20.0, nominal=_NominalStub(), )
    port.request("abort", {"t0": 100.0}, 100.0)
    r = port.result()
    assert r["site_id"] == want_site
    assert (r["wall_s"] >= 0.8) == slow, r["wall_s"]
    assert port.waited_for == ({"senegal", "spain"} if slow else {"senegal"})


@pytest.mark.parametrize("spain_status,reachable_none", [("infeasible", True), ("failed", False)])
def test_no_plan_says_no_site_is_reachable_only_when_every_site_is_infeasible(spain_status, reachable_none):
    """Every site's failure plan infeasible: the answer is NO_SITE_REACHABLE (no TAL exists, the
    Monte Carlo's cause "no TAL site reachable"); one solver failure among them: "no plan"."""
    from types import SimpleNamespace
    from sim_vehicle.closed_loop import NO_SITE_REACHABLE, InProcessPlanner
    from tal_planner.offline.montecarlo import miss_cause
    pl = _TimedPlanner(ready={"senegal": True, "spain": True}, ok={"senegal": False, "spain": False},
                       delay={"senegal": 0.0, "spain": 0.0}, cost={"senegal": 3.0, "spain": 2.0})
    plan = pl.plan

    def plan_with_status(state, site, *a, **kw):
        o = plan(state, site, *a, **kw)
        return SimpleNamespace(**dict(vars(o), status=spain_status)) if site.id == "spain" and not o.feasible else o
    pl.plan = plan_with_status
    port = InProcessPlanner(planner=pl, readiness_period_s=20.0, nominal=_NominalStub())
    port.request("abort", {"t0": 100.0}, 100.0)
    r = port.result()
    assert r["phases"] is None and (r["reason"] == NO_SITE_REACHABLE) == reachable_none, r["reason"]
    rep = {"inside": False, "no_plan": True, "miss": "no abort plan: " + r["reason"]}
    assert miss_cause(rep) == ("no TAL site reachable" if reachable_none else "no plan")


class _SlowProofPlanner:
    """Stand-in whose every solve runs until its should_stop says stop (an endless proof)."""

    veh = None

    def __init__(self):
        self.stops = []

    def plan(self, state, site, weights, warm=None, spline_score=False, should_stop=None, in_flight=False):
        import time
        from tal_planner.onboard.planner import PlanInterrupted
        self.stops.append(should_stop)
        t_end = time.perf_counter() + 5.0
        while time.perf_counter() < t_end:
            if should_stop is not None and should_stop():
                raise PlanInterrupted("stopped")
            time.sleep(0.01)
        raise AssertionError("a re-plan ran past its deadline")


def test_an_in_flight_re_plan_stops_at_its_deadline():
    """An entry re-plan that would prove infeasibility for minutes (Monte Carlo seed 1: 40-460 s)
    stops at the re-plan deadline and is answered 'no plan'; the vehicle flies on."""
    import time
    from sim_vehicle.closed_loop import InProcessPlanner
    pl = _SlowProofPlanner()
    port = InProcessPlanner(planner=pl, replan_deadline_s=0.3)
    w = time.perf_counter()
    port.request("entry", {"t0": 900.0}, 900.0, "senegal")
    r = port.result()
    assert 0.25 < time.perf_counter() - w < 2.0
    assert r["phases"] is None and "0.3 s re-plan deadline" in r["reason"] and pl.stops[0] is not None


class _WithProvisional(_Canned):
    """_Canned, plus a provisional plan (phases) handed out once, `age` s old."""

    def __init__(self, phases, wall, provisional, age=10.0):
        super().__init__(phases, wall)
        self.prov, self.age = provisional, age

    def provisional(self):
        p, self.prov = self.prov, None
        return None if p is None else {"phases": p, "site_id": "spain", "t_state": p["ascent"].t0 - self.age,
                                       "age_s": self.age, "distance_m": 50e3}


def _provisional_and_its_flight(veh, t0, x0, dur=40.0):
    """A provisional plan (constant two-engine controls, beta = 0.2 rad, clock starting at t0)
    and, as the refined plan, the trajectory those controls fly from x0, integrated here in 0.5 s
    steps and interpolated linearly (what a refined plan from the failure state looks like when
    the provisional plan was close to optimal: the vehicle on the provisional is on it)."""
    from tal_planner.ocp.solution import PhaseSolution
    prov = _fake_plan(t0, dur)
    u = np.array([veh.T1_bounds.hi, 0.0, 0.0, 0.0, 0.2])
    t = np.linspace(t0, t0 + dur, 5)
    prov["ascent"] = PhaseSolution.from_arrays("ascent", t, np.zeros((5, 9)), np.tile(u, (5, 1)),
                                               dyn.ASCENT_STATES, dyn.ASCENT_CONTROLS, [0])
    plant, x, ts, xs = Plant(veh, Dispersion()), np.array(x0, float), [t0], [np.array(x0, float)]
    x[8] = 0.0  # alpha is taken from the plan at its start (the fake plan's: 0)
    xs[0] = x.copy()
    for k in range(int(dur / 0.5)):
        arc = plant.fly_plan_phase(prov["ascent"], x, t0 + 0.5 * k, t0 + 0.5 * (k + 1))
        x = arc.final
        ts.append(float(arc.t[-1]))
        xs.append(np.array(x))
    n = len(ts)
    refined = dict(prov)
    refined["ascent"] = PhaseSolution.from_arrays("ascent", ts, np.array(xs), np.tile(u, (n, 1)),
                                                  dyn.ASCENT_STATES, dyn.ASCENT_CONTROLS, list(range(n - 1)))
    return prov, refined


@pytest.mark.parametrize("refined_on_track", [True, False])
def test_the_provisional_plan_is_flown_until_the_refined_plan_takes_over(veh, refined_on_track, monkeypatch):
    """fly_provisional: from the failure the vehicle flies the provisional plan's controls (not
    the bridge's), its clock starting at the failure. When the refined plan arrives (3 s, over
    catchup_s) with the vehicle on it (independently integrated here), it is flown at its own
    times: no clock shift, no catch-up re-plan. A refined plan the vehicle is far from is shifted
    as after the bridge, and caught up."""
    t0 = thesis_state(50)["t0"]
    x0 = np.array([nominal().state_at(t0)[k] for k in dyn.ASCENT_STATES])
    prov, refined = _provisional_and_its_flight(veh, t0, x0)
    if not refined_on_track:
        refined = _fake_plan(t0, 200.0)  # states all zero: thousands of km away
    port = _WithProvisional(refined, 3.0, prov)
    loop = ClosedLoop(veh, port, latency="measured", nominal=nominal(), ascent_step_s=5.0, replan_period_s=0.0,
                      catchup_s=2.0, fly_provisional=True)
    monkeypatch.setattr(ClosedLoop, "_fly_oms_entry", lambda self, ph, t, x, site: self._result({"stub": True}))
    res = loop.run(t0)
    flown = [a for a in res.arcs if a.t[0] >= t0 - 1e-9 and a.t[-1] <= t0 + 3.0 + 1e-9 and len(a.t) > 1]
    assert flown and all(np.allclose(a.u, prov["ascent"].u[0]) for a in flown)  # the provisional's controls
    assert [e for e in res.events if e["what"] == "provisional plan"][0]["t_s"] == pytest.approx(t0)
    pv = res.report["provisional"]
    assert pv["site_id"] == "spain" and pv["refined_site_id"] == "senegal"
    assert pv["flown_s"] == pytest.approx(3.0) and pv["t_handover"] == pytest.approx(t0 + 3.0)
    first = res.plans[0]
    if refined_on_track:
        assert pv["mismatch_m"] < 50.0 and pv["mismatch_mps"] < 0.1, pv
        assert pv["handover"] == "on the refined plan's clock"
        assert "clock_shift_s" not in first and len(port.requests) == 1  # flown at its times, no catch-up
    else:
        assert pv["mismatch_m"] > 1e6 and pv["handover"] == "refined plan shifted"
        assert first["clock_shift_s"] == pytest.approx(3.0)
        assert port.requests[1][0] == "abort" and port.requests[1][1] == pytest.approx(t0 + 3.0)  # the catch-up


def test_without_fly_provisional_the_bridge_is_flown(veh, monkeypatch):
    """The same port with fly_provisional off: the bridge (nominal steering, gamma held), the
    refined plan shifted and caught up, no provisional in the report."""
    t0 = thesis_state(50)["t0"]
    x0 = np.array([nominal().state_at(t0)[k] for k in dyn.ASCENT_STATES])
    prov, refined = _provisional_and_its_flight(veh, t0, x0)
    port = _WithProvisional(refined, 3.0, prov)
    loop = ClosedLoop(veh, port, latency="measured", nominal=nominal(), ascent_step_s=5.0, replan_period_s=0.0,
                      catchup_s=2.0, fly_provisional=False)
    monkeypatch.setattr(ClosedLoop, "_fly_oms_entry", lambda self, ph, t, x, site: self._result({"stub": True}))
    res = loop.run(t0)
    flown = [a for a in res.arcs if a.t[-1] <= t0 + 3.0 + 1e-9 and len(a.t) > 1]
    assert flown and not any(np.allclose(a.u, prov["ascent"].u[0]) for a in flown)
    assert "provisional" not in res.report and res.plans[0]["clock_shift_s"] == pytest.approx(3.0)
    assert port.requests[1][0] == "abort" and port.requests[1][1] == pytest.approx(t0 + 3.0)  # the catch-up


def _entry_plan_50pct_senegal():
    """The entry phase of the 50 % -> Senegal plan (tests/data, as test_guidance reads it)."""
    from pathlib import Path
    from tal_planner.ocp.solution import PhaseSolution
    d = np.load(Path(__file__).parent / "data" / "entry_plan_50pct_senegal.npz")
    return PhaseSolution.from_arrays("entry", d["t"], d["x"], d["u"], [str(s) for s in d["states"]],
                                     [str(c) for c in d["controls"]], [int(s) for s in d["seg_start"]])


class _NeverFeasible(PlannerPort):
    """Answers every entry re-plan with no plan (as an infeasible one comes back)."""

    def __init__(self):
        self.requests, self.res = [], None

    def request(self, kind, state, t, site_id=None):
        self.requests.append((kind, float(t)))
        self.res = {"phases": None, "site_id": site_id, "wall_s": 0.1, "reason": "no feasible plan"}

    def result(self, block=False):
        r, self.res = self.res, None
        return r


@pytest.mark.parametrize("cap", [2, None])
def test_entry_replans_stop_after_the_failures_in_a_row(veh, cap):
    """FlightOptions.entry_replan_max_failures: after `cap` entry re-plans in a row came back
    without a plan the glide asks for no more (None: it asks every period to the end); the flight
    goes on under guidance and says so in its report."""
    plan = _entry_plan_50pct_senegal()
    port = _NeverFeasible()
    loop = ClosedLoop(veh, port, Dispersion(), replan_period_s=60.0, latency="held", nominal=object(),
                      entry_replan_max_failures=cap)
    rep = loop.glide(plan.t0, plan.x[0], plan, "senegal").report
    asked = [t for k, t in port.requests if k == "entry"]
    assert rep["reached"]
    if cap is None:
        assert len(asked) >= 6 and not rep["entry_replans_stopped"], asked  # a ~770 s glide, every 60 s
    else:
        assert len(asked) == cap and rep["entry_replans_stopped"], asked


def test_a_decision_before_the_provisional_plan_is_taken_is_reported(veh, monkeypatch):
    """The decision's plan is in at the first poll (held clock): the vehicle never flies the
    provisional plan, and the report says it was not flown (the demo summary prints it)."""
    t0 = thesis_state(50)["t0"]
    x0 = np.array([nominal().state_at(t0)[k] for k in dyn.ASCENT_STATES])
    prov, refined = _provisional_and_its_flight(veh, t0, x0)
    port = _WithProvisional(refined, 0.0, prov)
    loop = ClosedLoop(veh, port, latency="held", nominal=nominal(), ascent_step_s=5.0, replan_period_s=0.0,
                      fly_provisional=True)
    monkeypatch.setattr(ClosedLoop, "_fly_oms_entry", lambda self, ph, t, x, site: self._result({"stub": True}))
    pv = loop.run(t0).report["provisional"]
    assert pv["flown"] is False and pv["t_plan_s"] == pytest.approx(0.0, abs=1e-9)
    assert pv["handover"] == "not flown: the decision's plan came first"


def test_guidance_needs_replan_when_out_of_room(veh):
    """EntryGuidance.needs_replan: a correction past half its limit (2 p_scale) or a predicted
    residual beyond a tolerance asks for a re-plan; small corrections inside the tolerances do
    not; before the first cycle it does."""
    from tal_planner.onboard import guidance as G
    from tal_planner.vehicle.sites import get_site
    g = G.EntryGuidance(veh, get_site("senegal"))
    assert g.needs_replan()
    lim = 2.0 * np.asarray(g.cfg.p_scale)
    g.p = 0.4 * lim
    g.log.append({"res": np.array([0.5, -0.9, 0.0, 0.0])})
    assert not g.needs_replan()
    g.p = np.zeros(G.NP)
    g.p[3] = -0.55 * lim[3]
    assert g.needs_replan()
    g.p = np.zeros(G.NP)
    g.log.append({"res": np.array([0.2, 1.2, 0.0, 0.0])})
    assert g.needs_replan()
    g.log.append({"res": np.array([0.2, 0.1, np.inf, 0.0])})
    assert g.needs_replan()
    with pytest.raises(ValueError, match="entry_replan_when"):
        ClosedLoop(veh, _NeverFeasible(), Dispersion(), entry_replan_when="sometimes", nominal=object())


def test_entry_replans_only_when_needed_on_an_undispersed_glide(veh):
    """entry_replan_when="needed": the undispersed glide's guidance keeps well inside its room,
    so it asks (at most) the first re-plan, where "always" asks every period."""
    plan = _entry_plan_50pct_senegal()
    asks = {}
    for when in ("always", "needed"):
        port = _NeverFeasible()
        loop = ClosedLoop(veh, port, Dispersion(), replan_period_s=60.0, latency="held", nominal=object(),
                          entry_replan_max_failures=None, entry_replan_when=when)
        assert loop.glide(plan.t0, plan.x[0], plan, "senegal").report["inside"]
        asks[when] = sum(1 for k, _ in port.requests if k == "entry")
    assert asks["always"] >= 6 and asks["needed"] <= 1, asks


def _energy(veh, x):
    return 0.5 * x[3] * x[3] - veh.mu / x[0]


@pytest.mark.parametrize("case", ["late", "past", "short", "unreachable", "off"])
def test_main_engines_cut_off_at_the_plans_cut_off_energy(veh, case, monkeypatch):
    """meco_on_energy: the main engines of a plan cut off where the vehicle reaches the plan's
    cut-off energy v^2/2 - mu/r, not at the plan's (shifted) cut-off time, and the OMS phase
    starts from the actual cut-off. The plan here is a real 40 s two-engine trajectory from the
    50 % failure state. late: adopted 6 s late (clock shifted 6 s while the bridge burned on),
    cut off at the plan's energy before the shifted time; past: adopted after the bridge already
    passed the plan's cut-off energy, cut off at once; short: the plan's cut-off energy raised
    by 10 m/s of speed, the burn goes on past the plan's time until it is reached; unreachable:
    raised by 1 km/s, the burn stops meco_extend_max_s past the plan's time; off: the plan's
    (shifted) time, 6 s of extra burn (measured before the rule, truth Monte Carlo seed 5:
    Banjul plans adopted 6 s late at 368 s ended 10 and 23 half-widths long)."""
    from tal_planner.ocp.solution import PhaseSolution
    t0 = thesis_state(50)["t0"]
    x0 = np.array([nominal().state_at(t0)[k] for k in dyn.ASCENT_STATES])
    _, plan = _provisional_and_its_flight(veh, t0, x0)
    asc = plan["ascent"]
    if case in ("short", "unreachable"):
        X = asc.x.copy()
        X[-1, 3] += 10.0 if case == "short" else 1000.0
        asc = plan["ascent"] = PhaseSolution.from_arrays("ascent", asc.t, X, asc.u, dyn.ASCENT_STATES,
                                                         dyn.ASCENT_CONTROLS, asc.seg_start)
    e_plan = _energy(veh, asc.x[-1])
    wall = {"past": 60.0}.get(case, 6.0 if case in ("late", "off") else 0.0)
    got = {}

    def at_separation(self, ph, t, x, site):
        got.update(t=t, x=np.array(x), oms_t0=ph["oms"].t0, entry_t0=ph["entry"].t0)
        return self._result({"stub": True})
    monkeypatch.setattr(ClosedLoop, "_fly_oms_entry", at_separation)
    loop = ClosedLoop(veh, _Canned(plan, wall), latency="measured", nominal=nominal(), ascent_step_s=5.0,
                      replan_period_s=0.0, catchup_s=0.0, meco_on_energy=case != "off")
    loop.run(t0)
    tf_shifted = asc.tf + wall  # the plan's cut-off time on the shifted clock
    e_cut = _energy(veh, got["x"])
    if case == "off":
        assert got["t"] == pytest.approx(tf_shifted) and e_cut - e_plan > 0.15e6  # 6 s of two-engine burn: 0.27 MJ/kg
    elif case == "late":
        assert got["t"] < tf_shifted - 1.0 and e_cut == pytest.approx(e_plan, rel=1e-6)
    elif case == "past":
        assert got["t"] == pytest.approx(t0 + wall) and e_cut > e_plan
    elif case == "short":
        assert asc.tf < got["t"] < asc.tf + 5.0 and e_cut == pytest.approx(e_plan, rel=1e-6)
    else:
        assert got["t"] == pytest.approx(asc.tf + loop.meco_extend_max_s) and e_cut < e_plan
    # the OMS phase and the glide start from the actual cut-off
    assert got["oms_t0"] == pytest.approx(got["t"]) and got["entry_t0"] == pytest.approx(got["t"])


@pytest.mark.parametrize("peri_km, apo_km, phi_deg", [(200.0, 200.0, 0.0), (200.0, 1000.0, 28.5), (150.0, math.inf, 10.0)])
def test_osculating_apsides_of_known_orbits(peri_km, apo_km, phi_deg):
    """Apsides from the vis-viva equation, the state put at perigee with the Earth's rotation
    taken out of the east component (the earth model's v is Earth-relative): a circular orbit, a
    200 x 1000 km ellipse, an escape (apogee inf)."""
    from sim_vehicle.closed_loop import osculating_apsides
    veh = load_vehicle(model="earth")
    assert veh.omega > 7e-5  # the rotating Earth
    rp = veh.Re + peri_km * 1e3
    vp = (math.sqrt(veh.mu / rp) if apo_km == peri_km else
          math.sqrt(2.0 * veh.mu / rp) * 1.01 if math.isinf(apo_km) else
          math.sqrt(veh.mu * (2.0 / rp - 2.0 / (rp + veh.Re + apo_km * 1e3))))
    phi = math.radians(phi_deg)
    x = [rp, 0.3, phi, vp - veh.omega * rp * math.cos(phi), 0.0, 0.0]  # due east, at perigee
    apo, peri = osculating_apsides(x, veh)
    assert peri == pytest.approx(peri_km * 1e3, abs=1.0)
    assert apo == pytest.approx(apo_km * 1e3, abs=1.0) if math.isfinite(apo_km) else math.isinf(apo)


class _NoSite(PlannerPort):
    """Answers every request 'no plan' with `reason` after 2 s of wall."""

    def __init__(self, reason):
        self.reason, self.res = reason, None

    def request(self, kind, state, t, site_id=None):
        self.res = {"phases": None, "site_id": None, "wall_s": 2.0, "reason": self.reason}

    def result(self, block=False):
        r, self.res = self.res, None
        return r


@pytest.mark.parametrize("t_fail, reached", [(100.0, False), (370.0, True), (385.0, True)])
def test_with_no_tal_site_the_two_engines_press_to_the_nominal_cut_off(veh, t_fail, reached):
    """Every site infeasible (NO_SITE_REACHABLE): the bridge flies on to the nominal cut-off energy
    or to depletion and the report says which, with the cut-off state and its osculating apsides
    (a failure at 100 s runs dry short of it; late failures reach it). Another no-plan reason
    (a solver failure, a timeout) is no verdict on TAL, and no press is reported."""
    from sim_vehicle.closed_loop import NO_SITE_REACHABLE, osculating_apsides
    seen = []
    loop = ClosedLoop(veh, _NoSite(NO_SITE_REACHABLE), latency="measured", nominal=nominal(), ascent_step_s=5.0,
                      replan_period_s=0.0, on_state=lambda t, x, ph, arc: seen.append((t, ph, np.array(x))))
    res = loop.run(t_fail)
    rep = res.report
    press = rep["press_to_meco"]
    x_cut = [a for a in res.arcs if a.x.shape[1] == len(dyn.ASCENT_STATES)][-1].x[-1]  # the stack at cut-off
    assert seen[-1][0] >= press["t_s"] - 1e-6  # flown (and published) at least to the cut-off
    assert press["reached"] == reached and press["meco"] == ("cutoff" if reached else "depletion")
    e_cut = _energy(veh, x_cut)
    if reached:
        assert e_cut == pytest.approx(loop.e_cutoff, rel=1e-7) and press["energy_short_mj_per_kg"] < 1e-6
    else:
        assert x_cut[6] == pytest.approx(0.0, abs=1.0)  # the tank ran dry
        assert press["energy_short_mj_per_kg"] == pytest.approx((loop.e_cutoff - e_cut) / 1e6, rel=1e-6)
        assert press["energy_short_mj_per_kg"] > 1.0
    apo, peri = osculating_apsides(x_cut, veh)
    assert (press["apogee_m"], press["perigee_m"]) == pytest.approx((apo, peri), rel=1e-9)
    assert press["h_m"] == pytest.approx(x_cut[0] - veh.Re, abs=1.0)
    other = ClosedLoop(veh, _NoSite("no answer within the time-out"), latency="measured", nominal=nominal(),
                       ascent_step_s=5.0, replan_period_s=0.0).run(t_fail).report
    assert "press_to_meco" not in other and other["no_plan"]


class _CapPort(_NoSite):
    """No plan (a solver failure, not a verdict), and a readiness cut-off energy `cap`
    (None: none known)."""

    def __init__(self, cap):
        super().__init__("no answer within the time-out")
        self.cap, self.asked = cap, []

    def readiness_cutoff(self, state, t):
        self.asked.append((dict(state), t))
        return self.cap


@pytest.mark.parametrize("case", ["between", "below", "above", "off", "unknown"])
def test_the_bridge_cuts_off_at_the_readiness_plans_energy(veh, case):
    """bridge_cutoff_readiness: the bridge stops at the fresh readiness plans' cut-off energy when
    it is below the nominal one (between: at that energy, before the nominal cut-off; below the
    vehicle's energy at the failure: at once, where an energy event would never fire); above the
    nominal, option off or none known: at the nominal cut-off energy. Measured before it (truth
    Monte Carlo seed 6 at c4da194): failures at 367.6 and 368.0 s to Banjul whose plans took 22
    and 31 s found the bridge 3.2 MJ/kg past Banjul's readiness cut-off energy: 9.5 and 8.5
    half-widths out."""
    t0 = 340.0
    x0 = np.array([nominal().state_at(t0)[k] for k in dyn.ASCENT_STATES])
    e0 = _energy(veh, x0)
    ref = ClosedLoop(veh, _CapPort(None), latency=60.0, nominal=nominal(), ascent_step_s=5.0, replan_period_s=0.0)
    ref.run(t0)
    e_nom = ref.e_cutoff
    t_nom = next(e["t_s"] for e in ref.events if e["what"] == "cutoff")
    cap = {"between": 0.5 * (e0 + e_nom), "below": e0 - 1e5, "above": e_nom + 1e5}.get(case)
    port = _CapPort(cap if case != "off" else 0.5 * (e0 + e_nom))
    seen = []
    loop = ClosedLoop(veh, port, latency=60.0, nominal=nominal(), ascent_step_s=5.0, replan_period_s=0.0,
                      bridge_cutoff_readiness=case != "off", plan_lead_s=10.0,
                      on_state=lambda t, x, ph, arc: seen.append((t, np.array(x))))
    res = loop.run(t0)
    cuts = [e for e in res.events if e["what"] == "cutoff"]
    assert cuts, res.events  # (not depletion)
    cut = cuts[0]
    capped = any(e["what"] == "bridge cut-off from readiness" for e in res.events)
    if case == "between":
        assert capped and t0 < cut["t_s"] < t_nom - 1.0
        x_cut = [a for a in res.arcs if a.x.shape[1] == len(dyn.ASCENT_STATES)][-1].x[-1]  # the stack at cut-off
        assert _energy(veh, x_cut) == pytest.approx(cap, rel=1e-7)
    elif case == "below":
        assert capped and cut["t_s"] == pytest.approx(t0)
        assert res.plans[0]["t_state"] == pytest.approx(t0)  # (no 10 s plan lead past the cut-off)
    else:
        assert not capped and cut["t_s"] == pytest.approx(t_nom, abs=1e-3)
    assert len(port.asked) == (0 if case == "off" else 1) and all(t == t0 for _, t in port.asked)


def test_in_process_readiness_cutoff_is_the_highest_of_the_fresh_feasible_plans():
    """InProcessPlanner.readiness_cutoff: the highest ascent cut-off energy v^2/2 - mu/r among the
    readiness plans fresh by the provisional-plan rule (decision_rule.fresh_plans: at most 15 s
    old, within 150 km) and feasible, of the sites whose window surely holds the failure (the
    table's verdicts: no later than the last reachable one); an infeasible one (its elastic
    solution) never counts, nor a site in its closing edge's band (Spain here: reachable at 120 s,
    not at 130 s, the failure at 125 s), nor any without a table; none fresh: None."""
    from types import SimpleNamespace
    from sim_vehicle.closed_loop import InProcessPlanner
    from tal_planner.ocp.solution import PhaseSolution
    from tal_planner.vehicle.sites import get_site
    mu = 3.986e14
    speed = {"senegal": 7000.0, "spain": 7100.0, "dakar": 7300.0}  # dakar: infeasible

    solved, infeasible = 0, 1  # (warm_table.STATUS codes)

    class Table:  # (weak-referenceable, as the port's cache needs)
        def __init__(self, sites):
            self.sites = sites

    class Readiness:
        veh = SimpleNamespace(mu=mu)
        table = Table({
            "senegal": SimpleNamespace(t=[100.0, 120.0, 140.0], status=[solved, solved, solved]),
            "spain": SimpleNamespace(t=[100.0, 120.0, 130.0], status=[solved, solved, infeasible]),
            "dakar": SimpleNamespace(t=[100.0, 120.0, 140.0], status=[solved, solved, solved])})

        def plan(self, state, site, weights, warm=None, spline_score=False):
            x = np.zeros((2, 9))
            x[:, 0], x[:, 3] = 6.5e6, speed[site.id]
            sol = SimpleNamespace(phases={"ascent": PhaseSolution.from_arrays(
                "ascent", [state["t0"], state["t0"] + 10.0], x, np.zeros((2, 5)), dyn.ASCENT_STATES,
                dyn.ASCENT_CONTROLS, [0])})
            ok = site.id != "dakar"
            return SimpleNamespace(site=site, feasible=ok, status="solved" if ok else "infeasible", cost=1.0,
                                   solution=sol if ok else None, elastic=sol, reason="")

    class Nominal:
        t = np.array([0.0, 400.0])

        def state_at(self, t):
            return {"t0": t, "r": 6.5e6, "theta": 0.1, "phi": 0.2, "v": 7000.0}

    port = InProcessPlanner(sites=("senegal", "spain", "dakar"), planner=Readiness(), readiness_period_s=10.0,
                            nominal=Nominal())
    state = {"t0": 125.0, "r": 6.5e6, "theta": 0.1, "phi": 0.2}
    assert port.readiness_cutoff(state, 125.0) == pytest.approx(0.5 * 7000.0 ** 2 - mu / 6.5e6)  # senegal's
    assert port.readiness_cutoff(dict(state, t0=118.0), 118.0) == pytest.approx(0.5 * 7100.0 ** 2 - mu / 6.5e6)
    # at 121 s Dakar's window is sure again (its infeasible readiness verdict of 110 s is behind the
    # table's reachable 120 s): only its infeasible readiness plan keeps its 7300 m/s out
    assert port.readiness_cutoff(dict(state, t0=121.0), 121.0) == pytest.approx(0.5 * 7000.0 ** 2 - mu / 6.5e6)
    far = dict(state, theta=0.2)  # ~650 km away: not fresh
    assert port.readiness_cutoff(far, 125.0) is None
    Readiness.table = None  # nothing known of the windows: no cap
    assert port.readiness_cutoff(state, 125.0) is None
    assert get_site("dakar").id == "dakar"


def test_a_port_without_readiness_flies_with_the_nominal_cut_off(veh):
    """A planner port is duck-typed (request, result; provisional and readiness_cutoff optional):
    one without readiness_cutoff (an integrator's own, the ROS sim node's before) flies, the bridge
    on the nominal cut-off (measured before: the sim node died, AttributeError)."""
    class Bare:
        def __init__(self):
            self.res = None

        def request(self, kind, state, t, site_id=None):
            self.res = {"phases": None, "site_id": None, "wall_s": 60.0, "reason": "no answer"}

        def result(self, block=False):
            r, self.res = self.res, None
            return r
    loop = ClosedLoop(veh, Bare(), latency="measured", nominal=nominal(), ascent_step_s=5.0, replan_period_s=0.0)
    rep = loop.run(340.0).report
    assert rep["no_plan"] and not any(e["what"] == "bridge cut-off from readiness" for e in loop.events)
    assert loop.e_cutoff == loop.e_cutoff_nominal


@pytest.mark.parametrize("lead_m_per_s", [0.0, 60.0])
def test_the_provisional_plan_cuts_off_on_its_energy(veh, lead_m_per_s, monkeypatch):
    """The provisional plan's ascent (a real 40 s two-engine trajectory here) is flown to its
    cut-off energy, not to its clock's end: with the vehicle on it, at its energy (at about its
    time); with the vehicle 60 m/s faster at the failure than the plan's start (it was planned
    for a failure earlier on the ascent), before its time; no refined plan comes (60 s)."""
    t0 = thesis_state(50)["t0"]
    x0 = np.array([nominal().state_at(t0)[k] for k in dyn.ASCENT_STATES])
    _, prov = _provisional_and_its_flight(veh, t0, x0)
    pa = prov["ascent"]
    e_plan = _energy(veh, pa.x[-1])
    port = _WithProvisional(None, 60.0, prov, age=5.0)
    loop = ClosedLoop(veh, port, latency="measured", nominal=nominal(), ascent_step_s=5.0, replan_period_s=0.0,
                      fly_provisional=True, bridge_cutoff_readiness=False)
    monkeypatch.setattr(ClosedLoop, "_fly_abort", lambda self, rec, t, x, first=False: self._result({"stub": True}))
    x_fail = x0.copy()
    x_fail[3] += lead_m_per_s
    res = loop.run_from(t0, x_fail)
    cut = [e for e in res.events if e["what"] == "provisional plan cut-off"]
    assert cut, res.events
    x_cut = [a for a in res.arcs if a.x.shape[1] == len(dyn.ASCENT_STATES)][-1].x[-1]
    if lead_m_per_s == 0.0:
        assert _energy(veh, x_cut) == pytest.approx(e_plan, rel=1e-6) and cut[0]["t_s"] == pytest.approx(pa.tf, abs=0.5)
    else:
        assert cut[0]["t_s"] < pa.tf - 3.0 and _energy(veh, x_cut) == pytest.approx(e_plan, rel=1e-6)
