"""The abort planner end to end on thesis cases: acceptance by integration, typed outcomes,
the elastic verdict, scoring that can fail, and the guess."""
import math
import re

import numpy as np
import pytest

from tal_planner.vehicle import dynamics as dyn
from tal_planner.onboard import playback
from tal_planner.onboard.abort_problem import PARAMETERS, REACH_LINE, REACH_PARAMETERS, SLACKS, build_abort_problem
from tal_planner.onboard.guess import abort_guess
from tal_planner.onboard.planner import ACCEPT_TERM, AbortPlanner
from tal_planner.onboard.scoring import fly_plan, score_plan
from tal_planner.vehicle.sites import get_site
from tal_planner.ocp.solution import PhaseSolution
from tal_planner.vehicle.thesis_cases import thesis_state


@pytest.fixture(scope="module")
def planner():
    return AbortPlanner(warm_table=None)  # the retry ladder from cold (the table: test_abort_table.py)


@pytest.fixture(scope="module")
def plan50(planner):
    return planner.plan(thesis_state(50, planner.veh), get_site("senegal"))


def test_problem_parameters_cover_the_abort():
    pr = build_abort_problem()
    assert set(pr.parameters) == set(PARAMETERS)
    assert [ph.name for ph in pr.phases] == ["ascent", "oms", "entry"]
    assert set(pr.variables) == set(SLACKS)
    reach = build_abort_problem(reach=True)  # the reach-margin variant: its own NLP, never a plan's
    assert set(reach.parameters) == set(PARAMETERS) | set(REACH_PARAMETERS) and set(reach.variables) == set(SLACKS) | {REACH_LINE}


def test_50pct_senegal_is_solved_flyable_and_meets_the_constraints(planner, plan50):
    out, veh = plan50, planner.veh
    assert out.status == "solved", out.reason
    sol = out.solution
    assert sol.max_violation < 1e-5
    # independent integration with the plan's own interpolant (Eq. 7.1 terms 5-7)
    assert max(out.score.terms[4:]) <= ACCEPT_TERM
    assert len(out.score.terms) == 7 and out.score.total == pytest.approx(sum(out.score.terms))
    # TAEM interface (Eq. 7.2-7.4) on the plan
    xf = sol.phases["entry"].x[-1]
    site = get_site("senegal")
    assert xf[0] - veh.Re == pytest.approx(veh.taem_h, abs=1.0)
    assert xf[3] == pytest.approx(veh.taem_v, abs=0.1)
    assert xf[4] == pytest.approx(veh.taem_gamma, abs=1e-5)
    e = veh.taem_box_half_width * (1 + 1e-6)
    assert abs(xf[1] - site.lon) <= e and abs(xf[2] - site.lat) <= e
    # ...and on the integrated trajectory, within a few box half-widths' tenth
    xi = out.score.arcs[-1].final
    assert abs(xi[1] - site.lon) <= 1.1 * veh.taem_box_half_width
    # tank separation while climbing (Eq. 4.6); 80 % OMS rule (Eq. 4.7); phase-2 floor
    asc, oms = sol.phases["ascent"], sol.phases["oms"]
    assert asc.state("gamma")[-1] >= -1e-7
    m_end = oms.state("m")[-1]
    assert veh.orbiter_inert_mass - 1 <= m_end <= veh.orbiter_inert_mass + 0.2 * veh.oms_load + 1
    if oms.duration > 1.0:
        assert (oms.state("r") - veh.Re).min() >= veh.phase2_h_min - 1.0
    # mass drop at separation: tank + ME propellant left
    assert oms.state("m")[0] == pytest.approx(dyn.separation_mass(dict(zip(asc.states, asc.x[-1])), veh), abs=1.0)
    # entry flies gamma <= 0 and the rate-limited bank stays inside its bounds
    assert sol.phases["entry"].state("gamma").max() <= 1e-7
    assert np.abs(sol.phases["entry"].control("w3")).max() <= veh.bounds["w3"].hi + 1e-9
    # the JSON report carries what the CLI promises
    j = out.to_json()
    for key in ("site", "status", "reason", "score", "score_spline", "objective", "phase_times",
                "final_state", "solve_time_s", "iterations", "nodes"):
        assert key in j
    assert set(j["objective"]) >= {"J1", "J3"}


@pytest.mark.parametrize("integrator", ["scipy", "cvodes"])
def test_score_detects_a_wrong_plan(planner, plan50, integrator):
    """Eq. 7.1 terms 5-7 must blow up when the plan's controls are not the ones it claims."""
    veh, sol = planner.veh, plan50.solution
    bad = dict(sol.phases)
    ent = sol.phases["entry"]
    x = ent.x.copy()
    x[0, ent.states.index("sigma")] += math.radians(10.0)  # entry flown with 10 deg more bank
    bad["entry"] = PhaseSolution.from_arrays("entry", ent.t, x, ent.u, ent.states, ent.controls, ent.seg_start)
    xf_bad = fly_plan(veh, bad, integrator=integrator)[-1].final
    xf_ok = fly_plan(veh, sol, integrator=integrator)[-1].final
    e = veh.taem_box_half_width
    assert max(abs(xf_bad[1] - ent.x[-1, 1]), abs(xf_bad[2] - ent.x[-1, 2])) / e > 1.0
    assert abs(xf_ok[2] - ent.x[-1, 2]) / e < ACCEPT_TERM


@pytest.mark.parametrize("cl_scale", [1.0, 1.1])
def test_compiled_playback_agrees_with_scipy(planner, plan50, cl_scale):
    """The acceptance check's compiled CVODES playback and scipy DOP853 are independent
    integrators of the same equations: every phase ends in the same state (canonical scale),
    nominal and with perturbed entry aerodynamics; nonsense input is refused."""
    veh, sol = planner.veh, plan50.solution
    ref = fly_plan(veh, sol, cl_scale=cl_scale, cd_scale=cl_scale, rtol=1e-11)
    got = fly_plan(veh, sol, cl_scale=cl_scale, cd_scale=cl_scale, integrator="cvodes")
    for a, b in zip(ref, got):
        sc = playback.state_scales(veh, a.phase)
        # the entry ends at the h_TAEM crossing, located by each integrator's own event: 5e-6
        # (measured 1.7e-6 in gamma with casadi 3.8.2's CVODES at rtol 1e-10 against DOP853 at
        # 1e-11, i.e. 1e-4 deg: nothing to the acceptance, whose terms are 1e-3 and up)
        assert np.abs((a.final - b.final) / sc).max() < (5e-6 if a.phase == "entry" else 1e-7), a.phase
        assert b.t[0] == pytest.approx(a.t[0]) and b.t[-1] == pytest.approx(a.t[-1])
    with pytest.raises(ValueError, match="integrator"):
        fly_plan(veh, sol, integrator="euler")


def test_held_attitude_extension_finds_the_first_crossing(planner):
    """A glide 52 m above h_TAEM at the plan's end, at a held alpha of 35 deg (Banjul's plan at
    338.6 s): it falls through h_TAEM within a second, then pulls up above it again. The
    compiled extension (`playback.held_attitude_crossing`) finds that first crossing, as scipy's
    event-located DOP853 integration does (independent integrator and root finding); a scan of
    its 20 s chunk ends alone would miss it and fly on ~47 s to a later crossing."""
    from tal_planner.onboard.integrate import integrate_phase
    veh = planner.veh
    x0 = np.array([veh.Re + veh.taem_h + 52.0, -0.27629, 0.21844, 753.1, -0.0764, 0.27516, 112166.0,
                   0.605137, -0.114112])
    ref = integrate_phase(veh, "entry", x0, 0.0, 900.0, lambda t, x: np.zeros(2), rtol=1e-11, atol=1e-11,
                          events={"taem": lambda t, x: x[0] - veh.Re - veh.taem_h})
    t, x, crossed = playback.held_attitude_crossing(veh, x0, 0.0, 900.0)
    assert ref.event == "taem" and crossed
    assert ref.t[-1] < 2.0  # the first crossing, right after the start
    later = integrate_phase(veh, "entry", ref.final, ref.t[-1], ref.t[-1] + 20.0, lambda t, x: np.zeros(2))
    assert later.x[-1, 0] > veh.Re + veh.taem_h  # ... and above h_TAEM again 20 s later (the dip)
    assert t[-1] == pytest.approx(ref.t[-1], abs=1e-6)
    assert x[-1, 0] - veh.Re == pytest.approx(veh.taem_h, abs=1e-3)
    sc = playback.state_scales(veh, "entry")
    assert np.abs((x[-1] - ref.final) / sc).max() < 1e-6


def test_in_flight_replan_starts_from_the_plan_flown_from_now_on():
    """An ascent re-plan 10 s after the 25 % failure, from the state the plan itself predicts: warm
    from that plan taken from now on (`remaining.remaining_guess`; never the warm-start table, whose
    entries start on the nominal ascent), it converges in a few iterations to the plan's own
    continuation: the same TAEM point, the same cost to 1 %. As a raw vector (its
    ascent still starting at the failure state, 10 s back) it took 74 (12 shifted; 46 / 17 at
    20 s; at 50 % 14 / 13); shifted, with the barrier started at 1e-8 (IPOPT_REPLAN), 4 (at 1e-6,
    the failure plans' start: 12)."""
    from tal_planner.vehicle import dynamics as dyn
    from tal_planner.onboard.remaining import remaining_guess
    planner = AbortPlanner()  # the failure plan seeded from the shipped table, as on board
    site = get_site("senegal")
    base = planner.plan(thesis_state(25, planner.veh), site, spline_score=False)
    sol = base.solution
    asc = sol.phases["ascent"]
    t = asc.t0 + 10.0
    x = asc.interpolate(np.array([t]))[0][0]
    st = dict(zip(dyn.ASCENT_STATES, x), t0=t)
    out = planner.plan(st, site, warm=sol, in_flight=True, spline_score=False)
    assert out.status == "solved" and [a["step"] for a in out.attempts] == ["hard-warm"]
    assert out.iterations <= 8, out.iterations
    assert out.score.total == pytest.approx(base.score.total, rel=1e-2)  # (its integrals from now on)
    e = planner.veh.taem_box_half_width
    xa, xb = out.solution.phases["entry"].x[-1], sol.phases["entry"].x[-1]
    assert max(abs(xa[1] - xb[1]), abs(xa[2] - xb[2])) / e < 0.05  # the same TAEM point
    g = remaining_guess(sol, t)
    assert g.phases["ascent"].duration == pytest.approx(asc.tf - t)
    assert np.allclose(g.phases["ascent"].x(np.array([0.0]))[0], x)
    assert remaining_guess(sol, asc.tf + 1.0) is sol  # not inside the ascent: the plan as it is


def test_spline_and_perturbed_scores(planner, plan50):
    veh, sol = planner.veh, plan50.solution
    s_nom = score_plan(veh, sol, "plan")
    s_pert = score_plan(veh, sol, "plan", cl_scale=1.1, cd_scale=1.1)
    assert s_pert.terms[:4] == s_nom.terms[:4]  # plan properties, as in the thesis tables
    assert s_pert.terms[4] > 10 * s_nom.terms[4]  # +10 % entry aero changes the flown energy
    assert plan50.score_spline.control == "spline"


def test_phase_solution_roundtrip_from_arrays(plan50):
    ps = plan50.solution.phases["entry"]
    back = PhaseSolution.from_arrays(ps.name, ps.t, ps.x, ps.u, ps.states, ps.controls, ps.seg_start)
    tq = np.linspace(ps.t0, ps.tf, 57)
    assert np.allclose(back.interpolate(tq)[0], ps.interpolate(tq)[0], rtol=1e-12, atol=1e-9)


def test_100pct_spain_is_infeasible_with_a_checkable_reason(planner):
    out = planner.plan(thesis_state(100, planner.veh), get_site("spain"))
    assert out.status == "infeasible"
    # what the closest reachable point misses, in km (its numbers: tests/test_flyable.py)
    assert re.search(r"\d+ km (short|long) of the site downrange and \d+ km (left|right)", out.reason), out.reason
    assert out.elastic is not None and max(out.elastic.variables.values()) > 1.0  # misses by > 1 half-width
    # infeasible for the real box: the shrunk box's verdict was re-checked against the full one
    assert [a["step"] for a in out.attempts].count("elastic-warm") == 1
    assert math.isinf(out.cost)


def test_mesh_sequenced_cold_solve_matches_the_direct_one(planner, plan50):
    """A cold plan solves the coarsened mesh from the guess, then the planning mesh from it; the
    planning mesh straight from the guess (mesh_sequencing=False) reaches the same optimum."""
    steps = [a["step"] for a in plan50.attempts]
    assert steps == ["guess", "coarse", "hard"]
    coarse, fine = plan50.attempts[1], plan50.attempts[2]
    assert coarse["nodes"] < fine["nodes"] == sum(len(p.t) for p in plan50.solution.phases.values())
    direct = AbortPlanner(mesh_sequencing=False, prebuild=False, warm_table=None).plan(
        thesis_state(50, planner.veh), get_site("senegal"), spline_score=False)
    assert [a["step"] for a in direct.attempts] == ["guess", "hard"]
    # with the mated-stack limits the two starts end within 0.4 % of each other in J (measured:
    # 0.4533 vs 0.4516, neighbouring minima of the phase-1 boundary arcs); Eq. 7.1, made of the
    # trajectory's peaks, differs more between such neighbours (measured 2.727 vs 2.682, 1.7 %)
    assert direct.solution.objective == pytest.approx(plan50.solution.objective, rel=1e-2)
    assert direct.cost == pytest.approx(plan50.cost, rel=3e-2)


def test_warm_start_from_a_neighbouring_plan_is_faster(planner, plan50):
    st = dict(thesis_state(50, planner.veh))
    st["v"] += 5.0  # a slightly different failure state
    out = planner.plan(st, get_site("senegal"), warm=plan50.solution)
    assert out.status == "solved"
    assert out.attempts[0]["step"] == "hard-warm"
    assert out.iterations < 30  # primal-dual warm start: a handful of iterations


def test_guess_is_dynamically_consistent_and_aims_at_the_site(planner):
    veh = planner.veh
    st = thesis_state(75, veh)
    g, info = abort_guess(veh, st, get_site("senegal"))
    assert abs(info.range_error_km) < 500  # the glide ends near the site's range
    asc = g.phases["ascent"]
    x0 = asc.x(np.array([0.0]))[0]
    assert x0[0] == pytest.approx(st["r"]) and x0[3] == pytest.approx(st["v"])


@pytest.mark.parametrize("bad, match", [
    ({"v": float("nan")}, "finite"), ({"m1": -5.0}, "m1"), ({"phi": 2.0}, "latitude")])
def test_bad_states_are_rejected_with_the_field_named(planner, bad, match):
    st = dict(thesis_state(50, planner.veh), **bad)
    with pytest.raises(ValueError, match=match):
        planner.plan(st, get_site("senegal"))


def test_entry_replan_from_a_perturbed_glide_reduces_the_miss(planner, plan50):
    """Entry-only re-plan: from a state 300 s into a glide flown with CL x 0.95, the re-plan is
    solved (warm from the abort plan) and flying it misses the TAEM box by less than flying on."""
    veh, sol, site = planner.veh, plan50.solution, get_site("senegal")
    e = veh.taem_box_half_width
    perturbed = fly_plan(veh, sol, cl_scale=0.95)[-1]
    miss_before = max(abs(perturbed.final[1] - site.lon), abs(perturbed.final[2] - site.lat)) / e
    tk = sol.phases["entry"].t0 + 300.0
    xk = np.array([np.interp(tk, perturbed.t, perturbed.x[:, j]) for j in range(perturbed.x.shape[1])])
    st = dict(zip(dyn.ENTRY_STATES, xk), t0=tk, phase="entry")
    out = planner.plan(st, site, warm=sol, spline_score=False)
    assert out.status == "solved", out.reason
    assert list(out.solution.phases) == ["entry"] and out.solution.phases["entry"].t0 == pytest.approx(tk)
    assert out.score.terms[0] == 0.0 and max(out.score.terms[4:]) <= ACCEPT_TERM
    flown = fly_plan(veh, out.solution, cl_scale=0.95)[-1].final
    miss_after = max(abs(flown[1] - site.lon), abs(flown[2] - site.lat)) / e
    assert miss_before > 1.5 and miss_after < miss_before - 0.3
    with pytest.raises(ValueError, match="sigma"):
        planner.plan({k: v for k, v in st.items() if k != "sigma"}, site)


def test_entry_replans_warm_start_primal_dual_from_the_previous_plan(planner, plan50):
    """An entry re-plan starts from the rest of the previous plan with its multipliers (matched
    by name: the abort plan's entry rows for the first re-plan, the same NLP afterwards) and
    lands on the solution a cold entry solve finds."""
    sol, site = plan50.solution, get_site("senegal")
    ent = sol.phases["entry"]
    prev, outs = sol, []
    for dt in (200.0, 350.0):
        tk = ent.t0 + dt
        x, _ = ent.interpolate(tk)
        st = dict(zip(dyn.ENTRY_STATES, x[0]), t0=tk, phase="entry")
        out = planner.plan(st, site, warm=prev, spline_score=False)
        assert out.status == "solved", out.reason
        assert out.attempts[0]["step"] == "hard-warm" and out.attempts[0]["duals"] is True
        outs.append(out)
        prev = out.solution
    cold = planner.plan(st, site, spline_score=False)
    assert cold.status == "solved" and not any(a.get("duals") for a in cold.attempts)
    assert outs[-1].solution.objective == pytest.approx(cold.solution.objective, rel=1e-4)
    assert outs[-1].iterations < cold.iterations
    with pytest.raises(ValueError, match="alpha 60.00 deg outside"):
        planner.plan(dict(st, alpha=math.radians(60.0)), site)


def test_infeasibility_is_rechecked_warm_from_an_infeasible_neighbour(planner):
    """A readiness round that found a site infeasible hands its elastic solution on: the failure
    plan re-checks infeasibility warm (one elastic solve) instead of running the whole ladder."""
    site = get_site("spain")
    first = planner.plan(thesis_state(100, planner.veh), site, spline_score=False)
    assert first.status == "infeasible" and first.elastic is not None
    st = dict(thesis_state(100, planner.veh))
    st["v"] += 2.0
    again = planner.plan(st, site, warm=first.elastic, spline_score=False)
    assert again.status == "infeasible" and "downrange" in again.reason
    # one warm elastic solve against the shrunk box, one against the full box (the real verdict)
    assert [a["step"] for a in again.attempts] == ["elastic-warm", "elastic-warm"]
    assert again.iterations < first.iterations


def test_a_vanished_phase_never_lasts_less_than_zero():
    """IPOPT relaxes the duration bound 0 by ~1e-8: 100 % -> Senegal's phase 1 came back -8e-6 s
    long, its boundary times went backwards and the decision node rejected the only feasible
    site (benchmarks/latency.py, failure at MECO: NO FEASIBLE ABORT SITE)."""
    import numpy as np
    from tal_planner.onboard.abort_problem import DEFAULT_MESHES, build_abort_problem
    from tal_planner.ocp.transcription import Transcription
    tr = Transcription(build_abort_problem(), DEFAULT_MESHES)
    w = tr.x0_default.copy()
    w[tr._vars["ascent"]["offset"]] = -1e-8  # the ascent's duration variable, as IPOPT returned it
    res = {"x": w, "g": np.zeros(len(tr.g_names)), "f": 0.0, "lam_x": np.zeros_like(w),
           "lam_g": np.zeros(len(tr.g_names))}
    sol = tr._make_solution(res, tr.param_vector(None), {}, 0.0, (tr.lbx, tr.ubx))
    asc, oms = sol.phases["ascent"], sol.phases["oms"]
    assert asc.duration == 0.0 and asc.tf == asc.t0 == oms.t0 and np.all(np.diff(asc.t) >= 0)


def test_a_stop_asked_as_a_solve_ends_skips_the_acceptance(planner, plan50, monkeypatch):
    """A failure that comes while a readiness solve converges stops it there: the acceptance's
    integration (~0.1 s on two busy cores) is not run first for a plan nobody will use."""
    from tal_planner.ocp.transcription import Transcription
    from tal_planner.onboard.planner import PlanInterrupted
    stop, accepted = [False], []
    solve = Transcription.solve

    def solve_then_stop(self, *a, **kw):
        sol = solve(self, *a, **kw)
        stop[0] = True  # asked while IPOPT returned
        return sol
    monkeypatch.setattr(Transcription, "solve", solve_then_stop)
    monkeypatch.setattr(planner, "_accept", lambda sol: accepted.append(sol) or (True, None, "accepted"))
    with pytest.raises(PlanInterrupted, match="stopped on request"):
        # warm: the first solve is one the acceptance follows
        planner.plan(thesis_state(50), get_site("senegal"), warm=plan50.solution, should_stop=lambda: stop[0],
                     spline_score=False)
    assert accepted == []
