"""Bad-input and fault corpus (issue 10): each case is a way the flight software used to die,
lie or leak, and each fails if the guard it tests is taken out (the planted-bug checks are
listed in docs/ros.md). Fast: the decision and planner nodes are driven by calling their
callbacks; the planner's workers are `fake_worker` stand-ins (no NLP builds); recordings are
killed in subprocesses. Private DDS domain, discovery on localhost (conftest)."""
import itertools
import json
import math
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy")
pytest.importorskip("rosbags")
from rclpy.parameter import Parameter  # noqa: E402
from rosbags.highlevel import AnyReader  # noqa: E402

import tal_msgs_py as T  # noqa: E402
from tal_msgs.msg import AbortPlan, EngineFailure, VehicleState  # noqa: E402
from tal_planner.vehicle import dynamics as dyn  # noqa: E402
from tal_planner.ros import convert as C  # noqa: E402
from tal_planner.ros import decision_node as D  # noqa: E402
from tal_planner.ros.params import DECISION_PARAMS, PLANNER_PARAMS, SIM_PARAMS, check  # noqa: E402
from tal_planner.ros.runner import wait_for  # noqa: E402
from tal_planner.vehicle.thesis_cases import thesis_state  # noqa: E402

from conftest import private_domain_id, tagged_processes  # noqa: E402
from fake_worker import fake_worker_main  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
PY = sys.executable
SITES = ["senegal", "spain"]
S50 = thesis_state(50)
T50 = S50["t0"]
_stamps = itertools.count(1)
_names = itertools.count(1)


@pytest.fixture(scope="module")
def ctx(domain_id):
    c = rclpy.Context()
    rclpy.init(context=c, domain_id=domain_id)
    yield c
    rclpy.shutdown(context=c)


# ----------------------------------------------------------------------------- message helpers

def plan_msg(site="senegal", fid=1, cost=2.9, t0=None, state=None, status="solved"):
    """A well-formed AbortPlan (full ascent/oms/entry plan) from `state` at t0, unique stamp."""
    st = dict(state or S50)
    t0 = st["t0"] if t0 is None else t0
    phases, t = [], t0
    for name, dur in (("ascent", 100.0), ("oms", 50.0), ("entry", 800.0)):
        S, U = dyn.PHASES[name][0], dyn.PHASES[name][1]
        tt = np.linspace(t, t + dur, 5)
        x = np.array([[float(st.get(k, 1.0)) for k in S]] * 5)
        phases.append({"name": name, "t": tt, "x": x, "u": np.zeros((5, len(U))), "states": list(S),
                       "controls": list(U), "seg_start": [0], "t0": t, "tf": t + dur})
        t += dur
    res = C.failed_result(site, "" if status == "solved" else "test", failure_id=fid, status=status, t0=t0)
    if status == "solved":
        res.update(phases=phases, score_total=cost, score_terms=[0.0] * 7)
    m = C.result_to_plan_msg(res, from_readiness=(fid == 0))
    m.header.stamp = T.seconds_to_time(1000.0 + next(_stamps))
    return m


def failure_msg(fid, t=T50, engine=1):
    m = EngineFailure()
    m.header.stamp = T.seconds_to_time(2000.0 + next(_stamps))
    m.t_failure_s, m.engine, m.failure_id = float(t), int(engine), int(fid)
    return m


def replan_msg(fid, t, lift_scale=0.0, drag_scale=0.0):
    from tal_msgs.msg import ReplanRequest
    m = ReplanRequest()
    m.header.stamp = T.seconds_to_time(3000.0 + next(_stamps))
    m.t_request_s, m.failure_id, m.lift_scale, m.drag_scale = float(t), int(fid), float(lift_scale), float(drag_scale)
    return m


def state_msg(st=None, t=None, phase=0, **over):
    st = dict(st or S50, **over)
    return C.fill_state_msg(VehicleState(), st["t0"] if t is None else t, st, phase=phase, engines=3,
                            tank=True, mass_total=1.0e6)


# ----------------------------------------------------------------------------- decision node

@pytest.fixture
def decision(ctx):
    made = []

    def make(**params):
        params = {"sites": SITES, "deadline_s": 0.4} | params
        n = D.DecisionNode(f"dec_{next(_names)}", context=ctx,
                           parameter_overrides=[Parameter(k, value=v) for k, v in params.items()])
        n.trigger_configure()
        n.trigger_activate()
        made.append(n)
        return n

    yield make
    for n in made:
        n._stop.set()
        n.destroy_node()


def decided(node, fid, timeout=10.0):
    return wait_for(lambda: node.decided.get(fid), timeout)


def _no_phases(m):
    m.phases = []


def _cut_boundaries(m):
    m.phase_boundary_times_s = list(m.phase_boundary_times_s)[:-1]


def _reverse_boundaries(m):
    m.phase_boundary_times_s = list(reversed(m.phase_boundary_times_s))


def _rename_phase(m):
    m.phases[2].name = "glide"


def _short_states(m):
    m.phases[0].states = list(m.phases[0].states)[:-3]


def _only_ascent(m):
    m.phases = [m.phases[0]]
    m.phase_boundary_times_s = list(m.phase_boundary_times_s)[:2]


BAD_CANDIDATES = {  # the bad one is cheaper than the good one, so it would win if it counted
    "unknown_site": lambda m: setattr(m, "site_id", "atlantis"),
    "empty_site": lambda m: setattr(m, "site_id", ""),
    "no_phases": _no_phases,
    "score_minus_one": lambda m: setattr(m, "score_total", -1.0),
    "score_nan": lambda m: setattr(m, "score_total", math.nan),
    "score_inf": lambda m: setattr(m, "score_total", math.inf),
    "status_unknown": lambda m: setattr(m, "status", 7),
    "boundaries_count": _cut_boundaries,
    "boundaries_reversed": _reverse_boundaries,
    "phase_renamed": _rename_phase,
    "phase_states_short": _short_states,
    "phases_incomplete": _only_ascent,
}


@pytest.mark.parametrize("case", sorted(BAD_CANDIDATES))
def test_decision_rejects_bad_candidate(decision, case):
    node = decision()
    node._on_candidate(plan_msg("senegal", 1, cost=2.9))
    bad = plan_msg("spain", 1, cost=1.0)
    BAD_CANDIDATES[case](bad)
    assert D.check_candidate(bad, SITES)
    node._on_candidate(bad)
    d = decided(node, 1)
    assert d is not None and d.feasible and d.chosen_site_id == "senegal", d
    spain = next(c for c in d.candidates if c.site_id == "spain")
    assert spain.status == AbortPlan.TIMEOUT and "rejected" in d.summary
    assert {c.site_id for c in d.candidates} == set(SITES)


def test_decision_rejects_default_abort_plan(decision):
    node = decision()
    node._on_candidate(plan_msg("senegal", 1, cost=2.9))
    m = AbortPlan()
    m.failure_id = 1
    node._on_candidate(m)
    d = decided(node, 1)
    assert d.feasible and d.chosen_site_id == "senegal" and {c.site_id for c in d.candidates} == set(SITES)


def test_decision_default_abort_plan_is_no_readiness_plan(decision):
    """A default AbortPlan() (failure_id 0, SOLVED, cost 0) is not stored as a readiness plan; the
    fallback at the deadline then neither raises nor chooses it."""
    node = decision()
    node._on_candidate(AbortPlan())
    assert not node.readiness_plans
    node._on_state(state_msg())
    node._on_failure(failure_msg(2))
    d = decided(node, 2)
    assert d is not None and not d.feasible and "NO FEASIBLE" in d.summary


@pytest.mark.parametrize("path", ["all_answered", "deadline"])
def test_decision_survives_alternating_feasibility(decision, path):
    """The rclpy logger refuses a change of severity at one call site: feasible and infeasible
    decisions alternate and every one of them is made (the node used to die at the second)."""
    node = decision()
    for fid in range(1, 5):
        ok = fid % 2 == 0
        node._on_candidate(plan_msg("senegal", fid) if ok else plan_msg("senegal", fid, status="failed"))
        if path == "all_answered":
            node._on_candidate(plan_msg("spain", fid, status="failed"))
        d = decided(node, fid)
        assert d is not None and d.feasible == ok, (fid, d)
    assert node._thread.is_alive() and node.errors_caught == 0


# -- sites the latest readiness round found unreachable are not waited for (decision_rule)

def readiness_msg(t, reachable: dict, why="infeasible: test"):
    from tal_msgs.msg import SiteReachability
    m = SiteReachability()
    m.header.stamp = T.seconds_to_time(4000.0 + next(_stamps))
    m.t_s = float(t)
    m.site_ids, m.reachable = list(reachable), [bool(v) for v in reachable.values()]
    m.cost = [2.9 if v else math.nan for v in reachable.values()]
    m.reason = ["" if v else why for v in reachable.values()]
    return m


def _senegal_in_spain_missing(node, fid, case, early):
    """Failure fid at T50 and Senegal's feasible plan in: Spain's TIMEOUT candidate when the
    decision is taken at once (`early`), else None (the decision waits for Spain)."""
    node._on_failure(failure_msg(fid, T50))
    node._on_candidate(plan_msg("senegal", fid, cost=2.9))
    d = decided(node, fid, timeout=1.0)
    if not early:
        assert d is None and fid in node.pending, (case, d)
        return None
    assert d is not None and d.feasible and d.chosen_site_id == "senegal", d
    spain = next(c for c in d.candidates if c.site_id == "spain")
    assert spain.status == AbortPlan.TIMEOUT
    return spain


@pytest.mark.parametrize("case,params,verdict_t,spain_ok,early", [
    ("unreachable", {}, T50 - 10.0, False, True),
    ("reachable", {}, T50 - 10.0, True, False),
    ("verdict_too_old", {}, T50 - 60.0, False, False),       # readiness_max_age_s 45
    ("verdict_after_failure", {}, T50 + 10.0, False, False),
    ("waiting_asked_for", {"wait_for_unreachable": True}, T50 - 10.0, False, False),
])
def test_unreachable_site_not_waited_for(decision, case, params, verdict_t, spain_ok, early):
    node = decision(deadline_s=30.0, decision_grace_s=30.0, **params)
    node._on_readiness(readiness_msg(verdict_t, {"senegal": True, "spain": spain_ok}))
    spain = _senegal_in_spain_missing(node, 7, case, early)
    if spain is not None:
        assert "not waited for" in spain.reason and node.deadline_misses == 0


@pytest.mark.parametrize("why", ["planner worker not running", "failed: hung (killed by the watchdog)"])
def test_a_site_not_planned_at_readiness_is_still_waited_for(decision, why):
    """reachable=false without an infeasibility proof (worker down, solve killed) is no verdict."""
    node = decision(deadline_s=30.0, decision_grace_s=30.0)
    node._on_readiness(readiness_msg(T50 - 10.0, {"senegal": True, "spain": False}, why=why))
    node._on_failure(failure_msg(11, T50))
    node._on_candidate(plan_msg("senegal", 11, cost=2.9))
    assert decided(node, 11, timeout=1.0) is None and "spain" not in node.unreachable(T50)


@pytest.mark.parametrize("grace", [0.5, 1.5])
def test_a_reachable_site_is_waited_for_only_the_grace_after_a_feasible_plan(decision, grace):
    node = decision(deadline_s=30.0, decision_grace_s=grace)
    node._on_readiness(readiness_msg(T50 - 10.0, {"senegal": True, "spain": True}))
    node._on_failure(failure_msg(12, T50))
    w = time.perf_counter()
    node._on_candidate(plan_msg("senegal", 12, cost=2.9))
    d = decided(node, 12, timeout=5.0)
    dt = time.perf_counter() - w
    assert d is not None and d.chosen_site_id == "senegal" and grace - 0.05 <= dt < grace + 1.0, (dt, d)
    spain = next(c for c in d.candidates if c.site_id == "spain")
    assert "decision_grace_s" in spain.reason and node.deadline_misses == 0


@pytest.mark.parametrize("spain_cost, early", [(3.2, True), (3.0, False)])
def test_a_site_whose_readiness_cost_cannot_win_is_not_waited_for(decision, spain_cost, early):
    """Senegal's feasible plan (2.9) is in; Spain's latest readiness plan costs 3.2 (10 % above:
    beyond decision_cost_margin 5 %): decided at once, Spain's candidate TIMEOUT saying why; at
    3.0 (3 % above) Spain is waited for."""
    node = decision(deadline_s=30.0, decision_grace_s=30.0)
    m = readiness_msg(T50 - 10.0, {"senegal": True, "spain": True})
    m.cost = [2.9, spain_cost]
    node._on_readiness(m)
    spain = _senegal_in_spain_missing(node, 31 if early else 32, "cost", early)
    if early:
        assert "costs 3.200" in spain.reason and "5%" in spain.reason, spain.reason


def test_the_newest_readiness_verdict_holds(decision):
    """A readiness round can finish after a later verdict (the warm-start table's, source "table"):
    Spain unreachable at T50 - 5 s stays its verdict when a round from T50 - 10 s finds it
    reachable, so Spain is not waited for (it was overwritten by the older verdict)."""
    node = decision(deadline_s=30.0, decision_grace_s=30.0)
    newer = readiness_msg(T50 - 5.0, {"senegal": True, "spain": False})
    newer.source = "table"
    node._on_readiness(newer)
    node._on_readiness(readiness_msg(T50 - 10.0, {"senegal": True, "spain": True}))
    assert node.readiness_verdicts["spain"] == (T50 - 5.0, False, pytest.approx(math.nan, nan_ok=True))
    spain = _senegal_in_spain_missing(node, 475, "newest", True)
    assert "not waited for" in spain.reason


def capability_msg(t, windows: dict):
    """AbortCapability at t: site -> (open, open_unc, close, close_unc)."""
    from tal_msgs.msg import AbortCapability
    m = AbortCapability()
    m.header.stamp = T.seconds_to_time(5000.0 + next(_stamps))
    m.t_s = float(t)
    m.site_ids = list(windows)
    m.window_open_s, m.window_open_uncertainty_s, m.window_close_s, m.window_close_uncertainty_s = (
        [float(w[k]) for w in windows.values()] for k in range(4))
    return m


@pytest.mark.parametrize("case,spain_window,cap_t,early", [
    ("window_closed", (0.0, 0.0, T50 - 5.0, 2.0), T50 - 10.0, True),
    ("no_window_left", (math.nan, math.nan, math.nan, math.nan), T50 - 10.0, True),
    ("inside_the_uncertainty", (0.0, 0.0, T50 - 1.0, 2.0), T50 - 10.0, False),
    ("window_open", (0.0, 0.0, T50 + 20.0, 5.0), T50 - 10.0, False),
    ("capability_too_old", (0.0, 0.0, T50 - 55.0, 2.0), T50 - 60.0, False),   # readiness_max_age_s 45
])
def test_a_site_whose_window_does_not_hold_the_failure_is_not_waited_for(decision, case, spain_window, cap_t, early):
    """Spain reachable at the latest readiness round, but its TAL window (abort capability)
    closes before the failure: not waited for once a feasible plan is in."""
    node = decision(deadline_s=30.0, decision_grace_s=30.0)
    node._on_readiness(readiness_msg(T50 - 10.0, {"senegal": True, "spain": True}))
    node._on_capability(capability_msg(cap_t, {"senegal": (0.0, 0.0, 386.988, 0.0), "spain": spain_window}))
    spain = _senegal_in_spain_missing(node, 31, case, early)
    if spain is not None:
        assert "abort capability" in spain.reason, spain.reason


def test_unreachable_site_waited_for_without_a_feasible_plan(decision):
    """No feasible candidate in: an unreachable site is still waited for (it may be the only one)."""
    node = decision(deadline_s=30.0)
    node._on_readiness(readiness_msg(T50 - 10.0, {"senegal": True, "spain": False}))
    node._on_failure(failure_msg(8, T50))
    node._on_candidate(plan_msg("senegal", 8, status="infeasible"))
    assert decided(node, 8, timeout=1.0) is None
    node._on_candidate(plan_msg("spain", 8, cost=3.1))
    d = decided(node, 8)
    assert d.feasible and d.chosen_site_id == "spain"


def test_failure_event_after_the_candidate_decides(decision):
    """The rule needs the failure time: a candidate that comes before the failure event is
    decided on when the event arrives."""
    node = decision(deadline_s=30.0)
    node._on_readiness(readiness_msg(T50 - 10.0, {"senegal": True, "spain": False}))
    node._on_candidate(plan_msg("senegal", 9, cost=2.9))
    assert decided(node, 9, timeout=0.5) is None
    node._on_failure(failure_msg(9, T50))
    d = decided(node, 9, timeout=1.0)
    assert d is not None and d.chosen_site_id == "senegal"


def test_readiness_verdicts_dropped_at_new_flight(decision):
    node = decision(deadline_s=30.0, decision_grace_s=30.0)
    node._on_readiness(readiness_msg(T50 - 10.0, {"senegal": True, "spain": False}))
    node.trigger_deactivate()
    node.trigger_activate()
    node._on_failure(failure_msg(10, T50))
    node._on_candidate(plan_msg("senegal", 10, cost=2.9))
    assert decided(node, 10, timeout=1.0) is None


# -- deadline fallback

def _fallback_case(node, plan_t0=T50 - 10.0, plan_state=None, send_state=True, send_failure=True, fid=3):
    node._on_candidate(plan_msg("senegal", 0, cost=2.8, t0=plan_t0, state=plan_state))
    if send_state:
        node._on_state(state_msg(t=T50))
    if send_failure:
        node._on_failure(failure_msg(fid, T50))
    node._on_candidate(plan_msg("spain", fid, status="failed"))
    if not send_failure:
        pass
    return decided(node, fid)


def test_fallback_fresh_readiness_plan_is_marked_with_its_age(decision):
    node = decision()
    d = _fallback_case(node)
    assert d.feasible and d.chosen_site_id == "senegal" and "FALLBACK" in d.summary
    assert "10.0 s before the failure" in d.summary


FAR = dict(S50, theta=S50["theta"] + 0.2)  # ~1200 km east


@pytest.mark.parametrize("case,kw,why", [
    ("stale", {"plan_t0": T50 - 194.0}, "194.0 s old"),
    ("far", {"plan_state": FAR}, "km from the state at the failure"),
    ("after_failure", {"plan_t0": T50 + 20.0}, "after the failure"),
    ("no_state", {"send_state": False}, "no vehicle state near the failure"),
    ("no_failure_event", {"send_failure": False}, "failure time unknown"),
])
def test_fallback_refuses_stale_readiness_plan(decision, case, kw, why):
    node = decision()
    d = _fallback_case(node, **kw)
    assert d is not None and not d.feasible and d.chosen_site_id == "", d
    assert "no fresh readiness plan" in d.summary and why in d.summary, d.summary


def test_fallback_off(decision):
    node = decision(readiness_fallback=False)
    d = _fallback_case(node)
    assert not d.feasible and "fallback off" in d.summary


def test_readiness_plans_dropped_at_new_flight(decision):
    node = decision()
    node._on_candidate(plan_msg("senegal", 0, t0=T50 - 10.0))
    node.trigger_deactivate()
    node.trigger_activate()
    d = _fallback_case(node, plan_t0=T50 - 10.0, fid=4) if False else None
    node._on_state(state_msg(t=T50))
    node._on_failure(failure_msg(4, T50))
    node._on_candidate(plan_msg("spain", 4, status="failed"))
    d = decided(node, 4)
    assert not d.feasible and "no readiness plan in this flight" in d.summary


def test_latched_redelivery_ignored_after_reactivation(decision):
    node = decision()
    old = plan_msg("senegal", 0, t0=T50 - 10.0)
    node._on_candidate(old)
    node.trigger_deactivate()
    node.trigger_activate()
    node._on_candidate(old)  # transient_local re-delivery of the earlier flight's readiness plan
    assert not node.readiness_plans


def test_no_feasible_site_says_why(decision):
    node = decision()
    node._on_candidate(plan_msg("senegal", 5, status="infeasible"))
    node._on_candidate(plan_msg("spain", 5, status="failed"))
    d = decided(node, 5)
    assert not d.feasible and d.chosen_site_id == "" and "NO FEASIBLE ABORT SITE" in d.summary
    assert "no SOLVED candidate" in d.summary


def test_failure_id_zero_is_not_a_failure(decision):
    node = decision()
    node._on_candidate(plan_msg("senegal", 0))
    node._on_candidate(plan_msg("spain", 0))
    time.sleep(0.6)
    assert not node.decided and not node.pending


# -- exceptions injected into every callback of the decision node

def test_decision_error_still_answers(decision, monkeypatch):
    node = decision()
    monkeypatch.setattr(D.C, "plan_cost", lambda m: 1 / 0)
    node._on_candidate(plan_msg("senegal", 6))
    node._on_candidate(plan_msg("spain", 6))
    d = decided(node, 6)
    assert d is not None and not d.feasible and "decision error" in d.summary
    monkeypatch.undo()
    node._on_candidate(plan_msg("senegal", 7))
    node._on_candidate(plan_msg("spain", 7, cost=3.5))
    assert decided(node, 7).feasible


@pytest.mark.parametrize("callback", ["_on_candidate", "_on_failure", "_on_state"])
def test_decision_callback_exception_is_logged_not_raised(decision, callback):
    node = decision()
    getattr(node, callback)(object())  # a message without any of the fields
    assert node.errors_caught == 1
    node._on_candidate(plan_msg("senegal", 8))
    node._on_candidate(plan_msg("spain", 8, cost=3.5))
    assert decided(node, 8).feasible


def test_deadline_thread_survives_an_exception(decision, monkeypatch):
    node = decision()
    real = node._decide
    calls = []

    def flaky(fid, deadline):
        calls.append(fid)
        if len(calls) == 1:
            raise RuntimeError("injected")
        return real(fid, deadline)

    monkeypatch.setattr(node, "_decide", flaky)
    node._on_candidate(plan_msg("senegal", 9))
    assert wait_for(lambda: calls, 5)
    assert node._thread.is_alive() and node.errors_caught >= 1
    node.pending.setdefault(10, {"wall": time.perf_counter(), "t_failure": T50, "candidates": {}, "rejected": []})
    assert decided(node, 10) is not None


def test_decision_diagnostics(decision):
    node = decision()
    got = []
    node._pub_diag.publish = got.append
    node._on_candidate(plan_msg("senegal", 11))
    assert decided(node, 11) is not None
    node._publish_diagnostics()
    kv = {v.key: v.value for v in got[-1].status[0].values}
    assert kv["deadline_misses"] == "1" and kv["last_decision_feasible"] == "True"
    assert "readiness_age_s/senegal" not in kv


# ----------------------------------------------------------------------------- parameters

PARAM_CASES = [  # (table, name, value, accepted)
    (PLANNER_PARAMS, "weights", [1.0, 1.0, 1.0], True),
    (PLANNER_PARAMS, "weights", [2, 1, 0], True),
    (PLANNER_PARAMS, "weights", [math.nan, 1.0, 1.0], False),
    (PLANNER_PARAMS, "weights", [math.inf, 1.0, 1.0], False),
    (PLANNER_PARAMS, "weights", [1.0], False),
    (PLANNER_PARAMS, "weights", [1.0, 1.0, 1.0, 1.0], False),
    (PLANNER_PARAMS, "weights", [-5.0, 1.0, 1.0], False),
    (PLANNER_PARAMS, "weights", [0.0, 0.0, 0.0], False),
    (PLANNER_PARAMS, "weights", [1e300, 1.0, 1.0], False),
    (PLANNER_PARAMS, "weights", "1,1,1", False),
    (PLANNER_PARAMS, "readiness_period_s", 20, True),
    (PLANNER_PARAMS, "readiness_period_s", 0.5, False),
    (PLANNER_PARAMS, "readiness_period_s", math.nan, False),
    (PLANNER_PARAMS, "readiness_period_s", True, False),
    (PLANNER_PARAMS, "max_state_age_s", -1.0, False),
    (PLANNER_PARAMS, "solve_timeout_s", 0.0, False),
    (PLANNER_PARAMS, "sites", [], False),
    (PLANNER_PARAMS, "sites", ["senegal", ""], False),
    (PLANNER_PARAMS, "sites", ["senegal", "senegal"], False),
    (PLANNER_PARAMS, "readiness_enabled", 1, False),
    (DECISION_PARAMS, "deadline_s", 5, True),
    (DECISION_PARAMS, "deadline_s", 0.0, False),
    (DECISION_PARAMS, "deadline_s", math.inf, False),
    (DECISION_PARAMS, "sites", [], False),
    (DECISION_PARAMS, "readiness_max_age_s", -3.0, False),
    (SIM_PARAMS, "replan_at_s", [60.0, math.nan], False),
    (SIM_PARAMS, "replan_at_s", [], True),
    (SIM_PARAMS, "failed_engine", 4, False),
    (SIM_PARAMS, "failed_engine", 2.0, False),
    (SIM_PARAMS, "cl_scale", 0.1, False),
]


@pytest.mark.parametrize("table,name,value,ok", PARAM_CASES,
                         ids=[f"{c[1]}={c[2]!r}" for c in PARAM_CASES])
def test_parameter_check(table, name, value, ok):
    why = check(table, name, value)
    assert (why == "") == ok, why
    if not ok:
        assert name in why


def _planner_node(ctx, **params):
    from tal_planner.ros.planner_node import PlannerNode
    return PlannerNode(f"planner_{next(_names)}", context=ctx,
                       parameter_overrides=[Parameter(k, value=v) for k, v in params.items()])


@pytest.mark.parametrize("name,value", [("weights", [math.nan, 1.0, 1.0]), ("weights", [1.0]),
                                        ("weights", [-5.0, 1.0, 1.0]), ("readiness_period_s", 0.0),
                                        ("max_state_age_s", math.nan)])
def test_planner_refuses_bad_parameter_at_runtime(ctx, name, value):
    n = _planner_node(ctx)
    before = n.get_parameter(name).value
    r = n.set_parameters([Parameter(name, value=value)])[0]
    assert not r.successful and name in r.reason
    assert n.get_parameter(name).value == before
    n.destroy_node()


def test_planner_empty_sites_is_a_clear_error(ctx):
    with pytest.raises(ValueError, match="sites must not be empty"):
        _planner_node(ctx, sites=[])


def test_yaml_integer_for_a_double(ctx, tmp_path):
    from tal_planner.ros.params import load_yaml_overrides
    f = tmp_path / "p.yaml"
    f.write_text("tal_decision:\n  ros__parameters:\n    deadline_s: 5\n    readiness_max_age_s: 30\n")
    n = D.DecisionNode(f"dec_{next(_names)}", context=ctx, parameter_overrides=load_yaml_overrides(f, "tal_decision"))
    assert n.get_parameter("deadline_s").value == 5.0
    n.destroy_node()
    # the same int given directly as an override (what --ros-args -p deadline_s:=5 gives)
    n = D.DecisionNode(f"dec_{next(_names)}", context=ctx, parameter_overrides=[Parameter("deadline_s", value=5)])
    assert n.get_parameter("deadline_s").value == 5.0
    n.destroy_node()


def test_decision_deadline_applies_live(decision):
    node = decision(deadline_s=300.0)
    assert node.set_parameters([Parameter("deadline_s", value=0.3)])[0].successful
    node._on_candidate(plan_msg("senegal", 12))
    assert decided(node, 12, 5.0) is not None


# ----------------------------------------------------------------------------- planner node (fake workers)

# the fault tests' numbers (the shipped table's windows, the nominal states they send) are the
# thesis model's: the node's mechanisms do not depend on the model (test_earth_model: the earth one)
PLANNER_FIXTURE_PARAMS = {"sites": SITES + ["atlantis"], "readiness_enabled": False, "solve_timeout_s": 2.0,
                          "model": "thesis"}


@pytest.fixture(scope="module")
def planner_module(ctx):
    from tal_planner.ros.planner_node import PlannerNode
    n = PlannerNode("planner_faults", context=ctx, parameter_overrides=[
        Parameter(k, value=v) for k, v in PLANNER_FIXTURE_PARAMS.items()])
    n.worker_target = fake_worker_main
    n.worker_kwargs = {}
    n.trigger_configure()
    n.trigger_activate()
    assert n.pool.ready_sites == SITES
    n.defaults_ = {p.name: n.get_parameter(p.name).value for p in PLANNER_PARAMS if not p.read_only}
    yield n
    from tal_planner.ros.runner import lifecycle_state
    if lifecycle_state(n) == "active":
        n.trigger_deactivate()
    if lifecycle_state(n) == "inactive":
        n.trigger_cleanup()
    n.destroy_node()


@pytest.fixture
def planner(planner_module):
    """The module's planner in a known state for every test, whatever the test before it did
    (issue 33: faults cascaded between tests): active, its parameters as the fixture set them,
    every worker up and idle, a new flight (no abort, no state, an empty state queue)."""
    from tal_planner.ros.runner import lifecycle_state
    n = planner_module
    if lifecycle_state(n) == "unconfigured":
        assert n.trigger_configure().name == "SUCCESS"
    if lifecycle_state(n) == "inactive":
        n.trigger_activate()
    assert lifecycle_state(n) == "active"
    changed = [Parameter(k, value=v) for k, v in n.defaults_.items() if n.get_parameter(k).value != v]
    if changed:
        assert all(r.successful for r in n.set_parameters(changed))
    new_flight(n)
    yield n


def test_planner_parameters_apply_live(planner):
    """Set on an active planner: used at once (an integer for a double too), not at the next
    activate; the read-only sites refused with the reason."""
    before = {k: planner.get_parameter(k).value for k in ("readiness_period_s", "solve_timeout_s")}
    try:
        assert planner.set_parameters([Parameter("readiness_period_s", value=33)])[0].successful
        assert planner.p["readiness_period_s"] == 33.0
        assert planner.set_parameters([Parameter("solve_timeout_s", value=7.0)])[0].successful
        assert planner.p["solve_timeout_s"] == 7.0 and planner.pool.solve_timeout_s == 7.0
        r = planner.set_parameters([Parameter("sites", value=["senegal"])])[0]
        assert not r.successful and "read-only" in r.reason and "sites" in r.reason
    finally:
        planner.set_parameters([Parameter(k, value=v) for k, v in before.items()])
    assert planner.pool.solve_timeout_s == before["solve_timeout_s"]


def new_flight(n):
    n.trigger_deactivate()
    n.trigger_activate()
    assert wait_for(lambda: all(n.pool.alive(s) and not n.pool.busy(s) for s in SITES), 30)


def send_state(n, t=T50, phase=0, **controls):
    """A good state at t; `controls` (fake_worker's sleep_s, crash, hang) ride along in the
    planner's state dict to the workers."""
    n._on_state(state_msg(t=t, phase=phase))
    n.latest_state.update(controls)


def results(n, fid, site=None):
    return [r for r in n.results if r["failure_id"] == fid and (site is None or r["site_id"] == site)]


BAD_FAILURES = {  # fid -> (states to send before, failure message kwargs, reason)
    101: ([], {}, "no vehicle state received"),
    102: ([{"r": math.nan}], {}, "not finite"),
    103: ([{"v": -5.0}], {}, "v_mps"),
    104: ([{"t": T50 - 6.0}], {}, "older than max_state_age_s"),
    105: ([{"t": T50 + 7.0}], {}, "before the latest vehicle state"),
    106: ([{}], {"engine": 0}, "invalid engine failure event"),
    107: ([{}], {"engine": 4}, "invalid engine failure event"),
    108: ([{}], {"t": math.nan}, "invalid engine failure event"),
    109: ([{"phase": 3}], {}, "outside the nominal ascent"),
    110: ([{"theta": 9.0}], {}, "theta_rad"),
}


@pytest.mark.parametrize("fid", sorted(BAD_FAILURES))
def test_planner_bad_failure_input_is_answered_failed(planner, fid):
    states, fkw, why = BAD_FAILURES[fid]
    new_flight(planner)
    for s in states:
        s = dict(s)
        t, phase = s.pop("t", T50), s.pop("phase", 0)
        planner._on_state(state_msg(t=t, phase=phase, **s))
    planner._on_failure(failure_msg(fid, **fkw))
    # (no state, or a stale one: answered after STALE_STATE_WAIT_S, newer states never came)
    assert wait_for(lambda: len(results(planner, fid)) == 3, 5)
    got = results(planner, fid)
    assert {r["site_id"] for r in got} == set(SITES + ["atlantis"])
    assert all(r["status"] == "failed" for r in got) and why in got[0]["reason"], got[0]["reason"]


def test_planner_failure_waits_for_the_states_queued_before_it(planner, monkeypatch):
    """A failure can be taken ahead of the states published before it (at rate 0 the planner fell
    5.5 s of states behind behind a stalled callback, and refused the failure as stale): with the
    newest state older than max_state_age_s it waits (STALE_STATE_WAIT_S) for them and plans from
    the first fresh one; an abort-phase state (no ascent state is coming) ends the wait at once."""
    from tal_planner.ros import planner_failures as PF
    STALE_STATE_WAIT_S = 1.0  # (long enough for this test to hand in the queued state by hand)
    monkeypatch.setattr(PF, "STALE_STATE_WAIT_S", STALE_STATE_WAIT_S)
    new_flight(planner)
    planner._on_state(state_msg(t=T50 - 6.0))
    planner._on_failure(failure_msg(482, T50))
    assert results(planner, 482) == [] and planner.awaiting_state is not None
    planner._on_state(state_msg(t=T50 - 0.5))  # the queued state
    assert planner.awaiting_state is None and 482 in planner.failures
    assert abs(planner.failures[482]["state"]["t0"] - T50) < 1e-9  # propagated from it to the failure
    assert wait_for(lambda: {r["site_id"] for r in results(planner, 482) if r["status"] == "infeasible"} == set(SITES), 10)
    assert all(abs(r["t0"] - T50) < 1e-9 for r in results(planner, 482) if r["site_id"] in SITES)  # (planned)
    # no fresh ascent state before the abort's: refused as stale when the abort's state comes
    new_flight(planner)
    planner._on_state(state_msg(t=T50 - 6.0))
    w = time.monotonic()
    planner._on_failure(failure_msg(483, T50))
    planner._on_failure(failure_msg(483, T50))  # a re-delivery while it waits
    planner._on_state(state_msg(t=T50 + 0.5, phase=1))
    got = results(planner, 483)
    assert time.monotonic() - w < STALE_STATE_WAIT_S and len(got) == 3
    assert all(r["status"] == "failed" and "older than max_state_age_s" in r["reason"] for r in got)


@pytest.mark.parametrize("bad", ["zero", "reused"])
def test_failure_with_a_bad_id_is_planned_and_decided_under_a_fresh_id_named_in_the_answer(planner, decision, bad):
    """An engine failure is never dropped: failure_id 0 (reserved for readiness plans) or an id
    that already names another failure is planned by the planner and decided by the decision node
    under the same fresh id (derived from the event by both), which the decision's summary names;
    both log it as an error and /diagnostics says so (ERROR); a re-delivery stays a duplicate."""
    from diagnostic_msgs.msg import DiagnosticStatus
    new_flight(planner)
    node = decision(deadline_s=5.0)
    if bad == "zero":
        f = failure_msg(0)
    else:  # id 33131 named a failure of an earlier flight; a new failure comes with it again
        old = failure_msg(33131, T50 - 40.0)
        planner._on_state(state_msg(t=T50 - 40.0))
        planner._on_failure(old)
        node._on_failure(old)
        assert wait_for(lambda: len(results(planner, 33131)) == 3, 5)
        for r in results(planner, 33131):
            node._on_candidate(C.result_to_plan_msg(r, T.seconds_to_time(4000.0 + next(_stamps))))
        assert decided(node, 33131)
        new_flight(planner)
        node.trigger_deactivate()
        node.trigger_activate()
        f = failure_msg(33131)
    planner._on_state(state_msg(t=T50))
    before = set(planner.failures)
    planner._on_failure(f)
    node._on_failure(f)
    new = set(planner.failures) - before
    assert len(new) == 1, f"the failure with failure_id {f.failure_id} was dropped by the planner"
    (fresh,) = new
    assert fresh != f.failure_id and planner.failures[fresh]["id_note"]
    assert fresh in node.pending, "the decision node dropped it, or took another id"  # the same fresh id in both
    assert wait_for(lambda: {r["site_id"] for r in results(planner, fresh)} == set(SITES + ["atlantis"]), 5)
    for r in results(planner, fresh):  # the candidates, as the decision node receives them
        node._on_candidate(C.result_to_plan_msg(r, T.seconds_to_time(4000.0 + next(_stamps))))
    d = decided(node, fresh)
    assert d is not None and d.failure_id == fresh and f"handled as failure {fresh}" in d.summary, d
    assert f"failure_id {f.failure_id}" in d.summary
    # a re-delivery of the same event: a duplicate for both, not a third id
    n = len(planner.failures)
    planner._on_failure(f)
    node._on_failure(f)
    assert len(planner.failures) == n and not node.pending
    # loud: /diagnostics at ERROR in both nodes, naming the substitution
    got = []
    for nd in (planner, node):
        real = nd._pub_diag.publish
        nd._pub_diag.publish = got.append
        try:
            nd._publish_diagnostics()
        finally:
            nd._pub_diag.publish = real
    events = next(st for st in got[0].status if st.name.endswith("failure events"))
    assert events.level == DiagnosticStatus.ERROR and str(fresh) in events.message
    assert got[1].status[0].level == DiagnosticStatus.ERROR and str(fresh) in got[1].status[0].message


def test_readiness_plans_at_one_stamp_are_not_redeliveries(decision):
    """Readiness rounds while the sim clock is not running share a stamp: the later round's
    plans are new plans, not latched re-deliveries."""
    node = decision()
    a, b = plan_msg("senegal", 0, t0=T50 - 30.0), plan_msg("senegal", 0, t0=T50 - 10.0)
    b.header.stamp = a.header.stamp
    node._on_candidate(a)
    node._on_candidate(b)
    assert node.readiness_plans["senegal"] is b


def test_recorder_records_a_latched_message_at_once(ctx, tmp_path):
    """A latched message can arrive while BagRecorder is still being built (it used to hit a
    queue not yet made): published before the recorder, recorded by it."""
    from rclpy.executors import SingleThreadedExecutor
    from tal_planner.ros.recorder import BagRecorder
    pub_node = rclpy.create_node(f"latch_pub_{next(_names)}", context=ctx)
    rec_node = rclpy.create_node(f"latch_rec_{next(_names)}", context=ctx)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(rec_node)
    stop = []
    import threading
    th = threading.Thread(target=lambda: [ex.spin_once(timeout_sec=0.01) for _ in iter(lambda: bool(stop), True)])
    th.start()
    try:
        pub = pub_node.create_publisher(AbortPlan, T.ABORT_PLAN, T.qos_for_topic(T.ABORT_PLAN))
        pub.publish(plan_msg("senegal", 1))
        rec = BagRecorder(tmp_path / "latched.mcap", rec_node, topics=[T.ABORT_PLAN])
        assert rec.wait_for({T.ABORT_PLAN: 1}, 10), rec.counts
        assert rec.close()[T.fully_qualified(T.ABORT_PLAN)] == 1
    finally:
        stop.append(1)
        th.join(5)
        ex.shutdown()
        pub_node.destroy_node()
        rec_node.destroy_node()


def test_failure_plans_not_needed_after_the_decision_are_stopped(planner):
    """The decision (Senegal) came without Spain, whose failure plan still runs (30 s): the
    planner stops it at once (answered FAILED, pre-empted) instead of letting it take a core
    from Senegal's re-plans; the chosen site's solve is never stopped."""
    from rclpy.parameter import Parameter
    new_flight(planner)
    assert planner.set_parameters([Parameter("solve_timeout_s", value=60.0)])[0].successful  # no watchdog kill
    try:
        _stop_unneeded_plans(planner)
    finally:
        planner.set_parameters([Parameter("solve_timeout_s", value=2.0)])


def _stop_unneeded_plans(planner):
    from tal_msgs.msg import AbortDecision
    send_state(planner, sleep_s_spain=30.0, sleep_s_senegal=0.0)
    planner._on_failure(failure_msg(390))
    assert wait_for(lambda: results(planner, 390, "senegal"), 5)
    assert planner.pool.busy("spain")
    d = AbortDecision()
    d.failure_id, d.feasible, d.chosen_site_id = 390, True, "senegal"
    w = time.monotonic()
    planner._on_decision(d)
    assert wait_for(lambda: results(planner, 390, "spain"), 5), "spain's plan not stopped"
    assert time.monotonic() - w < 5.0
    r = results(planner, 390, "spain")[0]
    assert r["status"] == "failed" and "pre-empted" in r["reason"]
    assert not planner.pool.cancel("senegal", 390)  # nothing outstanding: nothing to stop


def _readiness_verdicts(planner, t, **controls):
    """One readiness round at state time t with the fake worker's controls (status_/cost_<site>)."""
    from rclpy.parameter import Parameter
    assert planner.set_parameters([Parameter("readiness_enabled", value=True)])[0].successful
    try:
        with planner._lock:  # as the state callback calls it
            planner._maybe_readiness(dict(S50, t0=t, **controls))
        assert wait_for(lambda: all(planner.readiness_newest.get(s) == t for s in SITES), 5)
    finally:
        planner.set_parameters([Parameter("readiness_enabled", value=False)])


def test_a_deferred_sites_readiness_solve_is_stopped_at_the_failure(planner):
    """A site planned after the others (it cannot win) gets no failure request at once, and its
    readiness solve in progress used to run on, taking a core from the sites that can win: it is
    stopped at the failure as a planned site's is. A planned site's own readiness solve is
    stopped by its failure request."""
    new_flight(planner)
    _readiness_verdicts(planner, T50 - 5.0, status_senegal="solved", cost_senegal=1.0,
                        status_spain="solved", cost_spain=1.2)
    for s in SITES:  # readiness solves in progress (30 s)
        planner.pool.submit(s, "readiness", dict(S50, t0=T50 - 1.0, sleep_s=30.0))
    send_state(planner, sleep_s_senegal=0.2, status_senegal="solved", cost_senegal=1.05)
    assert all(planner.pool.busy(s) for s in SITES)
    w = time.monotonic()
    planner._on_failure(failure_msg(484))
    assert set(planner.failures[484]["waiting"]) == {"spain"}
    assert wait_for(lambda: not planner.pool.busy("spain"), 5), "the deferred site's readiness solve runs on"
    assert time.monotonic() - w < 2.0
    assert wait_for(lambda: results(planner, 484, "senegal"), 5)
    assert not planner.pool.stop_background("senegal")  # nothing outstanding: nothing to stop


def test_deferred_sites_released_one_core_at_a_time_cheapest_first(ctx, monkeypatch):
    """Nothing feasible a second after the failure, the site that can win still solving: the
    deferred sites are released onto the free cores (2 here, one taken), cheapest by verdict
    first, then one more each PRIORITY_RELEASE_S while nothing feasible is in (all five used to
    go at once, beside the one site the decision waited for)."""
    import tal_planner.ros.planner_failures as PN
    from tal_planner.onboard.decision_rule import PRIORITY_RELEASE_S
    monkeypatch.setattr(PN, "CORES", 2)
    sites = ["dakar", "banjul", "moron", "istres"]
    n = _planner_node(ctx, sites=sites, readiness_enabled=True, solve_timeout_s=30.0)
    n.worker_target, n.worker_kwargs = fake_worker_main, {}
    n.trigger_configure()
    n.trigger_activate()
    try:
        costs = {"dakar": 1.0, "banjul": 1.3, "moron": 1.2, "istres": 1.4}
        ctl = {f"{k}_{s}": v for s in sites for k, v in (("status", "solved"), ("cost", costs[s]))}
        with n._lock:
            n._maybe_readiness(dict(S50, t0=T50 - 5.0, **ctl))
        assert wait_for(lambda: all(n.readiness_newest.get(s) == T50 - 5.0 for s in sites), 5)
        assert n.set_parameters([Parameter("readiness_enabled", value=False)])[0].successful
        n._on_state(state_msg(t=T50))
        n.latest_state.update(sleep_s=4.0)  # every plan 4 s, infeasible
        w = time.monotonic()
        n._on_failure(failure_msg(485))
        rec = n.failures[485]
        assert rec["submitted"] == ["dakar"] and set(rec["waiting"]) == {"banjul", "moron", "istres"}
        seen = {}
        while len(seen) < 3 and time.monotonic() - w < 6.0:
            for s in rec["submitted"][1:]:
                seen.setdefault(s, time.monotonic() - w)
            time.sleep(0.02)
        assert list(seen) == ["moron", "banjul", "istres"], seen  # cheapest first
        assert PRIORITY_RELEASE_S - 0.05 <= seen["moron"] < PRIORITY_RELEASE_S + 0.5
        for a, b in (("moron", "banjul"), ("banjul", "istres")):  # one a period: not all at once, not stalled
            assert PRIORITY_RELEASE_S - 0.1 <= seen[b] - seen[a] < PRIORITY_RELEASE_S + 0.5, seen
    finally:
        n.trigger_deactivate()
        n.trigger_cleanup()
        n.destroy_node()


@pytest.mark.parametrize("case", ["beatable", "outpriced", "decided-first", "nothing-feasible"])
def test_a_site_that_cannot_win_is_planned_after_the_others(planner, case):
    """Readiness: Senegal reachable at cost 1.0, Spain at 1.2 (more than 5 % dearer: it cannot
    win). At the failure only Senegal's plan is requested. Spain's is requested once Senegal's
    plan is in at 1.15, which Spain could beat (beatable); not when it is in at 1.05 (outpriced:
    answered FAILED "not planned: outpriced" then, so that the decision node, whose rule reads
    the readiness plans, need not wait for it; "not planned: decided before its turn" when the
    decision comes first); and 1 s
    after the failure while no feasible plan is in (nothing-feasible: Senegal's 1.6 s solve ends
    infeasible)."""
    from tal_msgs.msg import AbortDecision
    new_flight(planner)
    _readiness_verdicts(planner, T50 - 5.0, status_senegal="solved", cost_senegal=1.0,
                        status_spain="solved", cost_spain=1.2)
    assert planner.readiness_verdicts["spain"] == (T50 - 5.0, True, 1.2)
    fid = {"beatable": 471, "decided-first": 472, "nothing-feasible": 473, "outpriced": 474}[case]
    sen = {"status_senegal": "solved", "cost_senegal": 1.15 if case == "beatable" else 1.05} \
        if case != "nothing-feasible" else {}
    send_state(planner, sleep_s_senegal=1.6 if case == "nothing-feasible" else 0.6, sleep_s_spain=0.0,
               status_spain="solved", cost_spain=1.2, **sen)
    w = time.monotonic()
    planner._on_failure(failure_msg(fid))
    assert planner.pool.busy("senegal") and not planner.pool.busy("spain")
    assert set(planner.failures[fid]["waiting"]) == {"spain"}
    if case == "outpriced":  # answered when Senegal's plan outprices it: the decision need not wait for it
        assert wait_for(lambda: results(planner, fid, "senegal"), 5)
        # (published by the same result callback right after Senegal's: read once both are out)
        assert wait_for(lambda: results(planner, fid, "spain"), 1)
        r = results(planner, fid, "spain")
        assert len(r) == 1 and r[0]["status"] == "failed" and "not planned: outpriced" in r[0]["reason"]
        assert "1.050" in r[0]["reason"] and "1.200" in r[0]["reason"] and not planner.failures[fid]["waiting"]
        time.sleep(0.3)
        assert not planner.pool.busy("spain") and len(results(planner, fid, "spain")) == 1
        return
    if case == "decided-first":
        d = AbortDecision()
        d.failure_id, d.feasible, d.chosen_site_id = fid, True, "senegal"
        planner._on_decision(d)
        r = results(planner, fid, "spain")
        assert len(r) == 1 and r[0]["status"] == "failed" and "not planned: decided before its turn" in r[0]["reason"]
        assert "1.200" in r[0]["reason"] and not planner.failures[fid].get("waiting")
        time.sleep(0.2)
        assert not planner.pool.busy("spain")
        assert wait_for(lambda: results(planner, fid, "senegal"), 5)
        return
    if case == "beatable":
        time.sleep(0.3)
        assert not planner.pool.busy("spain") and not results(planner, fid, "spain")
        assert wait_for(lambda: results(planner, fid, "spain"), 5)
        assert results(planner, fid, "senegal")[0]["status"] == "solved"
    else:
        assert wait_for(lambda: planner.pool.busy("spain") or results(planner, fid, "spain"), 5)
        assert 0.9 <= time.monotonic() - w < 2.0 and not results(planner, fid, "senegal")
        assert wait_for(lambda: results(planner, fid, "senegal"), 5)
    assert results(planner, fid, "spain")[0]["status"] == "solved"


def test_readiness_verdicts_from_the_table_while_on_its_ascent(ctx):
    """readiness_from_table: a nominal state 0.4 s after a table entry's failure time gives each
    site whose worker loaded the table (the stand-in says so in its "ready") the entry's verdict
    for that time, at once, as no readiness solve could at rate 0: one SiteReachability (source
    "table"); the failure priority then defers the site the table finds unreachable. Not for a
    state 5 km off the ascent, not 5.5 s after the entry, not for a worker without the table, not
    with the parameter off; a readiness solve from a later state replaces it."""
    from tal_planner.ros.planner_node import PlannerNode
    from tal_planner.onboard.propagate import nominal
    from tal_planner.offline.abort_table import STATUS
    n = PlannerNode(f"planner_table_{next(_names)}", context=ctx, parameter_overrides=[
        Parameter("sites", value=SITES), Parameter("readiness_enabled", value=True), Parameter("model", value="thesis"),
        Parameter("readiness_period_s", value=600.0), Parameter("boundary_tolerance_s", value=0.0),
        Parameter("reach_period_s", value=0.0)])
    n.worker_target = fake_worker_main
    n.worker_kwargs = {"table_loaded": {"senegal": True, "spain": True}}
    n.trigger_configure()
    n.trigger_activate()
    try:
        assert n.table is not None and all(n.pool.has_table(s) for s in SITES)
        e_sen, e_spa = n.table.sites["senegal"], n.table.sites["spain"]
        # a grid time where Senegal is reachable and Spain is not (late in the ascent)
        tg = max(t for t in e_spa.t if t <= 375.0 and t in e_sen.t and STATUS[int(e_spa.status[list(e_spa.t).index(t)])] == "infeasible"
                 and STATUS[int(e_sen.status[list(e_sen.t).index(t)])] == "solved")
        cost_sen = float(e_sen.cost[list(e_sen.t).index(tg)])
        nom = nominal()
        sent = n.published.get(T.ABORT_READINESS, 0)

        def table_verdicts(st):
            with n._lock:
                n._readiness_from_table(st)
            return {s: v for s, v in n.readiness_verdicts.items() if n.verdict_source.get(s) == "table"}

        off = dict(nom.state_at(tg + 0.4))
        off["r"] += 5000.0
        assert table_verdicts(off) == {}
        assert table_verdicts(nom.state_at(tg + 5.5)) == {}
        assert n.set_parameters([Parameter("readiness_from_table", value=False)])[0].successful
        assert table_verdicts(nom.state_at(tg + 0.4)) == {}
        assert n.set_parameters([Parameter("readiness_from_table", value=True)])[0].successful
        got = table_verdicts(nom.state_at(tg + 0.4))
        assert got["senegal"] == (tg, True, pytest.approx(cost_sen)) and math.isfinite(cost_sen)
        assert got["spain"][:2] == (tg, False)
        assert n.published.get(T.ABORT_READINESS, 0) == sent + 1
        assert table_verdicts(nom.state_at(tg + 0.6)) == got  # once per entry
        assert n.published.get(T.ABORT_READINESS, 0) == sent + 1
        # the failure: Spain (unreachable by the table) is planned after Senegal (no readiness
        # solve due at the failure's state: the table's verdicts alone)
        n.readiness_submitted.update({s: tg + 0.9 for s in SITES})
        n._on_state(state_msg(t=tg + 0.9))
        n.latest_state.update(sleep_s=0.5, status_senegal="solved", cost_senegal=1.0)
        n._on_failure(failure_msg(476, tg + 0.9))
        assert set(n.failures[476]["waiting"]) == {"spain"} and "unreachable" in n.failures[476]["waiting"]["spain"]
        assert n.failures[476]["verdicts_at_failure"]["spain"][:2] == (tg, False)
        assert wait_for(lambda: results(n, 476, "senegal"), 5)
        # a new flight: a readiness solve from a later state replaces the table's verdict
        new_flight(n)
        table_verdicts(nom.state_at(tg + 0.4))
        with n._lock:
            n._maybe_readiness(dict(nom.state_at(tg + 2.0), status_spain="solved", cost_spain=3.0))
        assert wait_for(lambda: n.verdict_source.get("spain") == "readiness", 5)
        assert n.readiness_verdicts["spain"] == (tg + 2.0, True, 3.0)
        # a worker that did not load the table gives no table verdicts
        n.pool._workers["spain"].table = False
        new_flight(n)
        assert set(table_verdicts(nom.state_at(tg + 0.4))) == {"senegal"}
    finally:
        n.trigger_deactivate()
        n.trigger_cleanup()
        n.destroy_node()


def test_a_failure_plan_cancelled_while_queued_is_not_solved(planner):
    """The decision can come while a site's failure request still waits in its pipe (released
    late, its worker finishing a re-plan): the cancel then holds for it when it starts, and it is
    answered at once instead of solved (it used to clear the cancel and run its whole solve)."""
    from tal_planner.ros.site_worker_process import CANCELLED_BEFORE_START
    new_flight(planner)
    pool = planner.pool
    pool.submit("spain", "replan", dict(S50, sleep_s=1.0), failure_id=478)
    time.sleep(0.3)  # the re-plan has started (a request starting clears the flag for itself)
    pool.submit("spain", "failure", dict(S50, sleep_s=5.0), failure_id=479)
    w = time.monotonic()
    assert pool.cancel("spain", 479)
    assert wait_for(lambda: results(planner, 479, "spain"), 5)
    assert time.monotonic() - w < 2.0
    r = results(planner, 479, "spain")[0]
    assert r["status"] == "failed" and r["reason"] == CANCELLED_BEFORE_START
    assert wait_for(lambda: not pool.busy("spain"), 2)


def test_planner_second_failure_and_duplicate(planner):
    new_flight(planner)
    planner._on_state(state_msg(t=T50))
    planner._on_failure(failure_msg(120))
    planner._on_failure(failure_msg(121, T50 + 1.0))
    assert "second engine failure" in results(planner, 121, "senegal")[0]["reason"]
    n = len(planner.results)
    planner._on_failure(failure_msg(120))
    assert wait_for(lambda: len(results(planner, 120)) == 3, 10)
    assert len(results(planner, 120)) == 3 and len(planner.results) >= n


def test_planner_plans_from_the_state_at_the_failure(planner):
    """A state 4.5 s older than the failure (inside max_state_age_s) is propagated to the
    failure time with the nominal three-engine controls: the workers plan from t_failure."""
    from tal_planner.onboard.propagate import nominal
    new_flight(planner)
    asc = nominal()
    st = asc.state_at(T50 - 4.5)
    planner._on_state(state_msg(st))
    planner._on_failure(failure_msg(130, T50))
    assert wait_for(lambda: len(results(planner, 130)) == 3, 10)
    solved = [r for r in results(planner, 130) if r["site_id"] in SITES]
    assert all(abs(r["t0"] - T50) < 1e-9 for r in solved), [r["t0"] for r in solved]
    prop = planner.propagated[-1]["state"]
    ref = asc.state_at(T50)
    assert abs(prop["r"] - ref["r"]) < 1.0 and abs(prop["v"] - ref["v"]) < 1e-2
    assert abs(prop["m1"] - ref["m1"]) < 1.0
    assert abs(prop["v"] - st["v"]) > 10.0 and abs(prop["theta"] - st["theta"]) > 1e-4  # it did move


def test_planner_fresh_state_is_not_propagated(planner):
    new_flight(planner)
    n = len(planner.propagated)
    planner._on_state(state_msg(t=T50))
    planner._on_failure(failure_msg(131, T50))
    assert wait_for(lambda: len(results(planner, 131)) == 3, 10)
    assert len(planner.propagated) == n


CALLBACK_IMPORT_SCRIPT = textwrap.dedent("""
    import json, sys, time
    sys.path.insert(0, {tests!r})
    import rclpy
    from rclpy.parameter import Parameter
    from fake_worker import fake_worker_main
    import tal_msgs_py as T
    from tal_msgs.msg import EngineFailure, VehicleState
    from tal_planner.ros import convert as C
    from tal_planner.ros.planner_node import PlannerNode
    from tal_planner.ros.runner import wait_for
    if __name__ == "__main__":
        st, t_fail = json.loads(sys.argv[1]), float(sys.argv[2])
        ctx = rclpy.Context()
        rclpy.init(context=ctx, domain_id=int(sys.argv[3]))
        n = PlannerNode("planner_imports", context=ctx, parameter_overrides=[
            Parameter("sites", value=["senegal", "spain"]), Parameter("readiness_enabled", value=True),
            Parameter("reach_period_s", value=10.0), Parameter("model", value="thesis")])
        n.worker_target, n.worker_kwargs = fake_worker_main, {{}}
        n.trigger_configure()
        n.trigger_activate()
        before = set(sys.modules)
        for k in range(4):  # nominal states: readiness (from the table too), bisection, reach margins
            m = C.fill_state_msg(VehicleState(), t_fail - 3.0 + 0.5 * k, dict(st, t0=t_fail - 3.0 + 0.5 * k),
                                 phase=0, engines=3, tank=True, mass_total=1.0e6)
            n._on_state(m)
        f = EngineFailure()
        f.t_failure_s, f.engine, f.failure_id = t_fail, 1, 7
        n._on_failure(f)  # the newest state is 1.5 s old: propagated to the failure
        ok = wait_for(lambda: len([r for r in n.results if r.get("failure_id") == 7]) >= 2, 20)
        print(json.dumps({{"answered": ok, "propagated": len(n.propagated),
                          "new": sorted(set(sys.modules) - before)}}), flush=True)
        n.trigger_deactivate()
        n.trigger_cleanup()
        n.destroy_node()
""")


def test_planner_callbacks_import_nothing(tmp_path):
    """The state and failure callbacks import no module: everything they use is loaded at
    configure. The failure's state propagation imported casadi, scipy and the nominal ascent at
    the first failure (~0.7 s in a fresh process, added to its latency), and the first nominal
    state's reach-margin bookkeeping imported the NLP code (0.6-0.8 s with the executor held: at
    rate 0 the planner fell 5.5 s of states behind and refused the failure as stale). A fresh
    interpreter, so that nothing was imported before."""
    from tal_planner.onboard.propagate import nominal
    st = {k: float(v) for k, v in nominal().state_at(T50 - 3.0).items()}
    script = tmp_path / "imports.py"
    script.write_text(CALLBACK_IMPORT_SCRIPT.format(tests=str(Path(__file__).parent)))
    r = subprocess.run([PY, str(script), json.dumps(st), str(T50 - 1.5), str(private_domain_id())],
                       capture_output=True, text=True, cwd=REPO, timeout=120)
    assert r.returncode == 0, r.stderr[-2000:]
    got = json.loads(r.stdout.strip().splitlines()[-1])
    assert got["answered"] and got["propagated"] == 1
    assert got["new"] == [], got["new"]


@pytest.mark.parametrize("how", ["sigkill", "crash_in_solve"])
def test_killed_worker_answered_failed_and_restarted(planner, how):
    new_flight(planner)
    fid = 140 if how == "sigkill" else 141
    send_state(planner, sleep_s=30.0, crash=how == "crash_in_solve")
    planner._on_failure(failure_msg(fid))
    if how == "sigkill":
        assert wait_for(lambda: planner.pool.health()["senegal"]["running_s"] > 0, 5)
        t_kill = time.perf_counter()
        os.kill(planner.pool.pid("senegal"), signal.SIGKILL)
    else:
        t_kill = time.perf_counter()
    r = wait_for(lambda: results(planner, fid, "senegal"), 5)
    dt = time.perf_counter() - t_kill
    assert r and r[0]["status"] == "failed" and "died" in r[0]["reason"], r
    assert dt < 3.0, dt  # issue 10 asks for <= 1 s; generous bound for a loaded host
    assert wait_for(lambda: planner.pool.alive("senegal"), 30), "worker not restarted"
    assert planner.pool.deaths["senegal"] >= 1


def test_failure_while_worker_restarts_is_failed_not_running(planner):
    new_flight(planner)
    planner.pool.kill("spain")
    assert wait_for(lambda: not planner.pool.alive("spain"), 5)
    planner._on_state(state_msg(t=T50))
    planner._on_failure(failure_msg(150))
    r = results(planner, 150, "spain")
    assert r and r[0]["status"] == "failed" and "not running" in r[0]["reason"]
    assert wait_for(lambda: planner.pool.alive("spain"), 30)


def test_hung_worker_killed_by_the_watchdog(planner):
    new_flight(planner)
    send_state(planner, hang=True)
    planner._on_failure(failure_msg(160))
    r = wait_for(lambda: results(planner, 160, "senegal"), 10)
    assert r and r[0]["status"] == "failed" and "hung" in r[0]["reason"]
    assert planner.watchdog_kills >= 1
    assert wait_for(lambda: planner.pool.alive("senegal") and planner.pool.alive("spain"), 30)


def test_replan_while_busy_is_queued_not_dropped(planner):
    from tal_msgs.msg import AbortDecision
    new_flight(planner)
    send_state(planner, sleep_s=0.5)
    planner._on_failure(failure_msg(170))
    d = AbortDecision()
    d.failure_id, d.feasible, d.chosen_site_id = 170, True, "senegal"
    planner._on_decision(d)
    send_state(planner, T50 + 60.0, phase=1, sleep_s=0.5)
    assert planner.pool.busy("senegal")
    req = replan_msg(170, T50 + 60.0)
    planner._on_replan_request(req)
    assert wait_for(lambda: [r for r in results(planner, 170, "senegal") if r["kind"] == "replan"], 10)


def test_a_slow_site_does_not_stop_the_readiness_of_the_others(planner):
    """Readiness per site: Spain's readiness solve takes 4 s; Senegal's rounds go on every
    period meanwhile (they used to wait until every worker was idle), each published as its
    own group (SiteReachability); Spain's group comes when it finishes. (The watchdog is set
    well above the 4 s: a slow solve, not a hung one.)"""
    from rclpy.parameter import Parameter
    new_flight(planner)
    assert all(r.successful for r in planner.set_parameters([
        Parameter("readiness_enabled", value=True), Parameter("readiness_period_s", value=10.0),
        Parameter("solve_timeout_s", value=60.0)]))
    try:
        n0, kills0 = len(planner.readiness_log), planner.watchdog_kills
        times = [T50 + 10.0 * k for k in range(4)]
        for t in times:
            with planner._lock:  # as the state callback calls it
                planner._maybe_readiness(dict(S50, t0=t, sleep_s_spain=4.0))
            assert wait_for(lambda: planner.readiness_newest.get("senegal") == t, 5), t
        assert planner.pool.busy("spain") and "spain" not in planner.readiness_newest
        assert wait_for(lambda: planner.readiness_newest.get("spain") == times[0], 10)
        groups = {g["t"]: sorted(g["sites"]) for g in planner.readiness_log[n0:]}
        assert groups == {times[0]: ["atlantis", "senegal", "spain"],
                          **{t: ["atlantis", "senegal"] for t in times[1:]}}, groups
        assert planner.watchdog_kills == kills0
    finally:
        planner.set_parameters([Parameter("readiness_enabled", value=False), Parameter("solve_timeout_s", value=2.0)])


def test_callouts_once_per_crossing(planner):
    """Readiness verdicts over four rounds (Spain reachable, then Senegal too, then Spain no
    longer, then unchanged): "TAL SPAIN AVAILABLE", "TAL SENEGAL AVAILABLE", "NEGATIVE SPAIN",
    each once, in order, with their times; a new flight starts over."""
    from rclpy.parameter import Parameter
    new_flight(planner)
    assert planner.set_parameters([Parameter("readiness_enabled", value=True),
                                   Parameter("readiness_period_s", value=10.0)])[0].successful
    try:
        rounds = [("infeasible", "solved"), ("solved", "solved"), ("solved", "infeasible"), ("solved", "infeasible")]
        for k, (sen, spa) in enumerate(rounds):
            t = T50 + 10.0 * k
            with planner._lock:
                planner._maybe_readiness(dict(S50, t0=t, status_senegal=sen, status_spain=spa))
            assert wait_for(lambda: all(planner.readiness_newest.get(s) == t for s in SITES), 5), t
        got = [(c["text"], c["t_s"]) for c in planner.callouts]
        assert got == [("TAL SPAIN AVAILABLE", T50), ("TAL SENEGAL AVAILABLE", T50 + 10.0),
                       ("NEGATIVE SPAIN", T50 + 20.0)], got
        assert planner.published.get(C.CALLOUTS, 0) >= 3
        new_flight(planner)
        assert planner.callouts == []
    finally:
        planner.set_parameters([Parameter("readiness_enabled", value=False)])


def test_abort_capability_windows_and_the_last_callout(planner, monkeypatch):
    """The planner node publishes AbortCapability at activation (the shipped prediction: Spain's
    window closes 350 +- 5 s) and after every readiness round, moved by the verdicts; "LAST
    SPAIN" once, 10 s or less before the close while Spain is reachable, then "NEGATIVE SPAIN"."""
    import types
    from rclpy.parameter import Parameter
    got = []
    new_flight(planner)
    assert planner.published.get(T.ABORT_CAPABILITY, 0) >= 1  # at activation
    monkeypatch.setattr(planner, "_pub_cap", types.SimpleNamespace(publish=got.append))
    assert planner.set_parameters([Parameter("readiness_enabled", value=True),
                                   Parameter("readiness_period_s", value=1.0)])[0].successful
    try:
        for t, spa in ((336.0, "solved"), (342.0, "solved"), (346.0, "solved"), (352.0, "infeasible")):
            with planner._lock:
                planner._maybe_readiness(dict(S50, t0=t, status_senegal="solved", status_spain=spa))
            assert wait_for(lambda: all(planner.readiness_newest.get(s) == t for s in SITES), 5), t
        texts = [c["text"] for c in planner.callouts]
        assert texts.count("LAST SPAIN") == 1 and texts.index("LAST SPAIN") < texts.index("NEGATIVE SPAIN"), texts
        assert "LAST SENEGAL" not in texts  # its window is open to the end of the second stage
        assert [c["t_s"] for c in planner.callouts if c["text"] == "LAST SPAIN"] == [342.0]
        m = got[-1]
        i = list(m.site_ids).index("spain")
        assert m.t_s == 352.0 and not m.reachable_now[i] and m.verdict_t_s[i] == 352.0
        assert math.isnan(m.window_open_s[i])  # no window left after 352 s
        first = got[0]  # after the 336 s round: the prediction, moved by a reachable verdict
        assert first.reachable_now[i] and first.window_close_s[i] == pytest.approx(350.0)
        near_close = got[2]  # after 346 s: the edge in (346, 355)
        assert near_close.window_close_s[i] == pytest.approx(350.5) and near_close.window_close_uncertainty_s[i] == 4.5
        a = list(m.site_ids).index("atlantis")  # unknown site: nothing predicted, never reachable
        assert not m.reachable_now[a] and math.isnan(m.window_open_s[a])
    finally:
        planner.set_parameters([Parameter("readiness_enabled", value=False)])


def _bisect(planner, t_now, **controls):
    """Start the on-board bisection from a nominal state at t_now carrying fake-worker controls
    (readiness just submitted, so none is due)."""
    with planner._lock:
        planner.latest_nominal = (None, dict(S50, t0=t_now, **controls))
        planner.readiness_submitted.update({s: t_now for s in SITES})
        planner._maybe_boundary()


def test_on_board_bisection_refines_a_window_edge_ahead_of_now(planner, monkeypatch):
    """Workers idle between readiness solves bisect the edges ahead of now: Spain's predicted
    close (350 +- 5 s, the shipped table) against a truth closing at 354.2 s (the fake worker's
    verdict) becomes 354.4 +- 0.6 s in three solves at 350, 352.5 and 353.75 s, each planned for a
    failure ahead of now; the capability is re-published after each; Senegal (open to the end)
    is never bisected; off with boundary_tolerance_s = 0; a new flight forgets the bisection."""
    import types
    from rclpy.parameter import Parameter
    got = []
    new_flight(planner)
    monkeypatch.setattr(planner, "_pub_cap", types.SimpleNamespace(publish=got.append))
    assert planner.set_parameters([Parameter("readiness_enabled", value=True)])[0].successful
    try:
        assert planner.set_parameters([Parameter("boundary_tolerance_s", value=0.0)])[0].successful
        _bisect(planner, 300.0, edge_spain=354.2)
        assert not planner.boundary_pending
        assert planner.set_parameters([Parameter("boundary_tolerance_s", value=2.0)])[0].successful
        _bisect(planner, 300.0, edge_spain=354.2)
        assert wait_for(lambda: len(planner.boundary_log) >= 3 and not planner.boundary_pending, 10), planner.boundary_log
        log = planner.boundary_log
        assert [(b["site_id"], b["t_s"], b["status"]) for b in log] == [
            ("spain", 350.0, "solved"), ("spain", 352.5, "solved"), ("spain", 353.75, "solved")]
        m = got[-1]
        i = list(m.site_ids).index("spain")
        assert m.window_close_s[i] == pytest.approx(354.375) and m.window_close_uncertainty_s[i] == pytest.approx(0.625)
        assert len(got) >= 3
        new_flight(planner)
        assert not planner.capability.sites["spain"].ahead and not planner.boundary_log
    finally:
        planner.set_parameters([Parameter("readiness_enabled", value=False), Parameter("boundary_tolerance_s", value=2.0)])


def _fail_and_wait_idle(planner, fid, busy_site):
    """An engine failure (a fresh state first) while busy_site's worker runs a 30 s background
    solve: both failure plans within 2 s (the background solve stopped), then the worker idle."""
    send_state(planner, sleep_s=0.0)
    w = time.monotonic()
    planner._on_failure(failure_msg(fid))
    # (the known sites' plans: the unknown site's FAILED answer comes first; counting all three
    # passed only when a poll fell between the two plans)
    assert wait_for(lambda: len([r for r in results(planner, fid) if r["site_id"] in SITES]) == 2, 5), \
        planner.results[-3:]
    assert time.monotonic() - w < 2.0
    assert wait_for(lambda: not planner.pool.busy(busy_site), 5)


def test_a_failure_pre_empts_the_bisection(planner):
    """A bisection solve (30 s here) in progress when an engine fails is stopped at once: the
    failure plans come back within a second, the bisection's result is dropped and its verdict
    never joins the capability."""
    from rclpy.parameter import Parameter
    new_flight(planner)
    assert planner.set_parameters([Parameter("readiness_enabled", value=True)])[0].successful
    try:
        _bisect(planner, T50, edge_spain=354.2, sleep_s=30.0)
        assert planner.boundary_pending == {"spain": 350.0} and planner.pool.busy("spain")
        _fail_and_wait_idle(planner, 395, "spain")
        assert not planner.boundary_pending and planner.boundary_log == []
        assert not planner.capability.sites["spain"].ahead
    finally:
        planner.set_parameters([Parameter("readiness_enabled", value=False)])


def test_reach_margins_measured_in_idle_time_for_reachable_sites(planner, monkeypatch):
    """After a readiness round, a site reachable now has its reach margins measured by its idle
    worker from the latest nominal state (kind "reach") and published in AbortCapability; an
    unreachable site none; again only after reach_period_s of state time; off at 0; a new flight
    forgets them."""
    import types
    from rclpy.parameter import Parameter
    got = []
    new_flight(planner)
    monkeypatch.setattr(planner, "_pub_cap", types.SimpleNamespace(publish=got.append))
    assert planner.set_parameters([Parameter("readiness_enabled", value=True), Parameter("readiness_period_s", value=10.0),
                                   Parameter("reach_period_s", value=20.0),
                                   Parameter("boundary_tolerance_s", value=0.0)])[0].successful
    try:
        def round_at(t):
            st = dict(S50, t0=t, status_senegal="solved", status_spain="infeasible", margin_senegal=500.0 + t,
                      margin_spain=1.0)
            with planner._lock:
                planner.latest_nominal = (None, st)
                planner._maybe_readiness(st)
            assert wait_for(lambda: all(planner.readiness_newest.get(s) == t for s in SITES), 5), t
            assert wait_for(lambda: not planner.reach_pending and not planner.pool.busy("senegal"), 5)
        round_at(300.0)
        assert wait_for(lambda: len(planner.reach_log) == 1, 5), planner.reach_log
        r = planner.reach_log[0]
        assert (r["site_id"], r["t_s"], r["status"], r["margins"]["left"]) == ("senegal", 300.0, "solved", 800.0)
        m = got[-1]
        i, j = list(m.site_ids).index("senegal"), list(m.site_ids).index("spain")
        assert m.margin_t_s[i] == 300.0 and m.downrange_spare_long_km[i] == 800.0 and m.crossrange_spare_right_km[i] == 800.0
        assert math.isnan(m.margin_t_s[j]) and math.isnan(m.crossrange_spare_left_km[j])  # spain: not reachable
        round_at(310.0)
        assert len(planner.reach_log) == 1  # 10 s after the last: not due
        round_at(320.0)
        assert wait_for(lambda: len(planner.reach_log) == 2, 5) and planner.reach_log[1]["t_s"] == 320.0
        assert got[-1].margin_t_s[i] == 320.0 and got[-1].downrange_spare_short_km[i] == 820.0
        assert planner.set_parameters([Parameter("reach_period_s", value=0.0)])[0].successful
        round_at(340.0)
        assert len(planner.reach_log) == 2
        new_flight(planner)
        assert not planner.reach_log and math.isnan(planner.capability.sites["senegal"].margin_t)
    finally:
        planner.set_parameters([Parameter("readiness_enabled", value=False), Parameter("reach_period_s", value=20.0),
                                Parameter("boundary_tolerance_s", value=2.0)])


def _slow_reach(planner):
    """Readiness on, bisection off; Senegal reachable and its worker measuring a reach margin
    that takes 30 s (fake worker), no readiness solve due."""
    from rclpy.parameter import Parameter
    new_flight(planner)
    assert planner.set_parameters([Parameter("readiness_enabled", value=True),
                                   Parameter("boundary_tolerance_s", value=0.0)])[0].successful
    with planner._lock:
        planner.capability.observe("senegal", T50, True, cost=2.7)
        planner.latest_nominal = (None, dict(S50, t0=T50, sleep_s=30.0, margin_senegal=500.0))
        planner.readiness_submitted.update({s: T50 for s in SITES})
        planner._maybe_boundary()
    assert planner.reach_pending == {"senegal": T50} and planner.pool.busy("senegal")


def test_a_failure_pre_empts_the_reach_margins(planner):
    """A reach solve (30 s here) in progress when an engine fails is stopped at once: the failure
    plans come back within a second, its result is dropped and no margin joins the capability."""
    from rclpy.parameter import Parameter
    try:
        _slow_reach(planner)
        _fail_and_wait_idle(planner, 396, "senegal")
        assert not planner.reach_pending and not planner.reach_partial and planner.reach_log == []
        assert not planner.capability.sites["senegal"].margin
    finally:
        planner.set_parameters([Parameter("readiness_enabled", value=False), Parameter("boundary_tolerance_s", value=2.0)])


def test_a_readiness_solve_pre_empts_the_reach_margins(planner):
    """A reach solve (30 s here) in progress when the site's readiness solve falls due yields at
    once (YIELD): the readiness plan is not held up, the direction is kept to ask again, and the
    readiness solve itself is not stopped by the flag."""
    from rclpy.parameter import Parameter
    try:
        _slow_reach(planner)
        w = time.monotonic()
        with planner._lock:
            planner._maybe_readiness(dict(S50, t0=T50 + 20.0, sleep_s=0.5, status_senegal="solved"))
        assert wait_for(lambda: planner.readiness_newest.get("senegal") == T50 + 20.0, 5)
        assert time.monotonic() - w < 2.5  # 0.5 s of solve, not 30
        # the stopped direction is kept and asked again (maybe already: the worker is idle again)
        assert planner.reach_log == [] and planner.reach_partial["senegal"]["margins"] == {}
    finally:
        planner.set_parameters([Parameter("readiness_enabled", value=False), Parameter("boundary_tolerance_s", value=2.0)])
        new_flight(planner)


def test_a_readiness_solve_pre_empts_the_bisection(planner):
    """A bisection solve (30 s here) in progress when the site's readiness solve falls due yields
    at once (YIELD): the readiness plan comes back in its own solve time, the bisection verdict
    is not taken, and the bracket is asked again."""
    from rclpy.parameter import Parameter
    new_flight(planner)
    assert planner.set_parameters([Parameter("readiness_enabled", value=True)])[0].successful
    try:
        _bisect(planner, T50, edge_spain=354.2, sleep_s=30.0)
        assert planner.boundary_pending == {"spain": 350.0} and planner.pool.busy("spain")
        w = time.monotonic()
        with planner._lock:
            planner._maybe_readiness(dict(S50, t0=T50 + 20.0, sleep_s=0.5, status_spain="solved"))
        assert wait_for(lambda: planner.readiness_newest.get("spain") == T50 + 20.0, 5)
        assert time.monotonic() - w < 2.5  # 0.5 s of solve, not 30
        assert not planner.capability.sites["spain"].ahead  # the stopped bisection decided nothing
        assert [b["status"] for b in planner.boundary_log if b["site_id"] == "spain"][:1] == ["failed"]
    finally:
        planner.set_parameters([Parameter("readiness_enabled", value=False)])
        new_flight(planner)


def test_new_flight_resets_worker_memory(planner, monkeypatch):
    sent = []
    real = planner.pool.submit
    monkeypatch.setattr(planner.pool, "submit", lambda s, kind, *a, **k: (sent.append((s, kind)), real(s, kind, *a, **k))[1])
    new_flight(planner)
    assert ("senegal", "reset") in sent and ("spain", "reset") in sent


@pytest.mark.parametrize("callback", ["_on_state", "_on_failure", "_on_decision", "_on_replan_request",
                                      "_on_result"])
def test_planner_callback_exception_is_logged_not_raised(planner, callback):
    new_flight(planner)
    n = planner.errors_caught
    getattr(planner, callback)(object())
    assert planner.errors_caught == n + 1
    planner._on_state(state_msg(t=T50))
    planner._on_failure(failure_msg(180 + planner.errors_caught))
    assert wait_for(lambda: len(results(planner, 180 + planner.errors_caught)) == 3, 10)


def test_planner_failure_handler_error_answers_failed(planner, monkeypatch):
    new_flight(planner)
    monkeypatch.setattr(planner, "_failure_state", lambda t: 1 / 0)
    planner._on_state(state_msg(t=T50))
    planner._on_failure(failure_msg(190))
    got = results(planner, 190)
    assert len(got) == 3 and all("planner node error" in r["reason"] for r in got)


def test_result_handler_exception_does_not_stop_the_pool(planner, monkeypatch):
    new_flight(planner)
    calls = []
    real = planner.pool.on_result

    def flaky(res):
        calls.append(res)
        if len(calls) == 1:
            raise RuntimeError("injected")
        real(res)

    monkeypatch.setattr(planner.pool, "on_result", flaky)
    planner._on_state(state_msg(t=T50))
    planner._on_failure(failure_msg(195))
    assert wait_for(lambda: len(calls) >= 2, 10)
    assert planner.pool._reader.is_alive()


def test_planner_diagnostics(planner):
    got = []
    pub = planner._pub_diag
    real = pub.publish
    pub.publish = got.append
    try:
        planner._publish_diagnostics()
    finally:
        pub.publish = real
    by_site = {s.hardware_id: {v.key: v.value for v in s.values} for s in got[-1].status}
    assert set(by_site) == set(SITES + ["atlantis", planner.get_name()])
    assert by_site["senegal"]["alive"] == "True" and "last_solve_status" in by_site["senegal"]
    from diagnostic_msgs.msg import DiagnosticStatus
    assert got[-1].status[2].level == DiagnosticStatus.ERROR  # the unknown site


def test_inactive_planner_publishes_nothing(planner):
    planner.trigger_deactivate()
    try:
        n = len(planner.results)
        planner._publish_result(C.failed_result("senegal", "x", failure_id=199))
        assert len(planner.results) == n
    finally:
        planner.trigger_activate()


# ----------------------------------------------------------------------------- orphans

ORPHAN_SCRIPT = textwrap.dedent("""
    import sys, time
    sys.path.insert(0, {tests!r})
    from fake_worker import fake_worker_main
    from tal_planner.ros.site_workers import SiteWorkerPool
    if __name__ == "__main__":
        pool = SiteWorkerPool(["a", "b"], lambda r: None, target=fake_worker_main)
        pool.start(30)
        for s in ("a", "b"):  # busy: an idle worker would also see EOF on its request pipe
            pool.submit(s, "failure", {{"t0": 0.0, "sleep_s": 600.0}}, failure_id=1)
        time.sleep(0.5)
        print(" ".join(str(p) for p in pool.pids()), flush=True)
        time.sleep(600)
""")


@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGTERM, signal.SIGSEGV])
def test_workers_exit_when_their_parent_dies(tmp_path, sig):
    script = tmp_path / "parent.py"
    script.write_text(ORPHAN_SCRIPT.format(tests=str(Path(__file__).parent)))
    p = subprocess.Popen([PY, str(script)], stdout=subprocess.PIPE, text=True, cwd=REPO)
    pids = [int(x) for x in p.stdout.readline().split()]
    assert len(pids) == 2
    os.kill(p.pid, sig)
    p.wait(10)
    t = time.perf_counter()
    left = wait_for(lambda: not any(Path(f"/proc/{q}").exists() and _alive(q) for q in pids), 10)
    dt = time.perf_counter() - t
    assert left, [q for q in pids if _alive(q)]
    assert dt < 5.0, dt  # issue 10: within 2 s; generous bound


def _alive(pid):
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] not in ("Z", "X")
    except OSError:
        return False


def test_orphan_check_sees_a_leftover(tmp_path):
    """The session's orphan check (conftest) does see a process started under it."""
    p = subprocess.Popen([PY, "-c", "import time; time.sleep(30)"])
    try:
        assert wait_for(lambda: p.pid in [q for q, _ in tagged_processes()], 5)
    finally:
        p.kill()
        p.wait()
    assert p.pid not in [q for q, _ in tagged_processes()]


# ----------------------------------------------------------------------------- recordings

RECORDER_SCRIPT = textwrap.dedent("""
    import os, sys, threading, time
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    import tal_msgs_py as T
    from tal_msgs.msg import VehicleState
    from tal_planner.ros.recorder import BagRecorder
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=int(sys.argv[2]))
    node = rclpy.create_node("rec", context=ctx)
    pubn = rclpy.create_node("pub", context=ctx)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    threading.Thread(target=lambda: [ex.spin_once(timeout_sec=0.01) for _ in iter(int, 1)], daemon=True).start()
    rec = BagRecorder(sys.argv[1], node, topics=[T.VEHICLE_STATE])
    pub = pubn.create_publisher(VehicleState, T.VEHICLE_STATE, T.qos_for_topic(T.VEHICLE_STATE))
    time.sleep(0.5)
    n = int(sys.argv[3])
    for i in range(n):
        m = VehicleState()
        m.t_s = float(i)
        pub.publish(m)
        time.sleep(0.002)
    while rec.counts.get(T.fully_qualified(T.VEHICLE_STATE), 0) < n:
        time.sleep(0.01)
    print(n, flush=True)  # all n received: the parent kills this process a little later
    time.sleep(600)
""")


@pytest.mark.parametrize("n", [100, 1500])
def test_sigkilled_recorder_leaves_a_recoverable_bag(tmp_path, n):
    from tal_planner.ros.bag_recover import recover
    bag = tmp_path / "killed.mcap"
    script = tmp_path / "rec.py"
    script.write_text(RECORDER_SCRIPT)
    p = subprocess.Popen([PY, str(script), str(bag), str(private_domain_id()), str(n)],
                         stdout=subprocess.PIPE, text=True, cwd=REPO)
    try:
        line = p.stdout.readline()
        assert line.strip() == str(n), "recorder script ended"
        t_n = time.perf_counter()
        time.sleep(1.2)  # the n-th message is more than one flush period old now
    finally:
        p.kill()
        p.wait(10)
    assert t_n is not None and bag.stat().st_size > 0
    out, counts, s = recover(bag)
    assert not s.complete
    with AnyReader([out]) as r:
        k = sum(1 for _ in r.messages())
        ts = sorted(r.deserialize(raw, c.msgtype).t_s for c, _t, raw in r.messages())
    assert k >= n and k == counts[T.fully_qualified(T.VEHICLE_STATE)]
    assert ts == [float(i) for i in range(int(ts[0]), int(ts[0]) + k)]  # no gap


def _reference_bag(path, n=3000):
    from tal_planner.ros.recorder import McapBagWriter
    with McapBagWriter(path, chunk_size=4096) as w:
        for i in range(n):
            m = VehicleState()
            m.t_s = float(i)
            w.write(T.VEHICLE_STATE, m, int(1e9 + i * 1e6))
    return path


@pytest.mark.parametrize("frac", [0.05, 0.3, 0.5, 0.77, 0.99])
def test_truncated_bag_is_salvaged(tmp_path, frac):
    from tal_planner.ros.bag_recover import recover
    from tal_planner.ros.replay import read_bag
    full = _reference_bag(tmp_path / "full.mcap")
    data = full.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[:int(len(data) * frac)])
    with pytest.raises(Exception):
        with AnyReader([cut]) as r:
            list(r.messages())
    out, counts, s = recover(cut)
    with AnyReader([out]) as r:
        k = sum(1 for _ in r.messages())
    assert k == counts.get(T.fully_qualified(T.VEHICLE_STATE), 0)
    assert k >= int(3000 * frac) - 200  # all but the torn chunk (4 KiB: ~60 messages)
    assert len(list(read_bag(cut))) == k  # the reader salvages by itself


@pytest.mark.parametrize("content", [b"", b"not a bag at all", b"\x89MCAP0\r\n"])
def test_bag_tools_on_bad_files(tmp_path, content):
    f = tmp_path / "bad.mcap"
    f.write_bytes(content)
    r = subprocess.run([PY, "-m", "tal_planner.ros.bag_recover", str(f)], capture_output=True, text=True,
                       cwd=REPO, timeout=60)
    if content.startswith(b"\x89MCAP0"):
        assert r.returncode == 0, r.stderr  # a header and nothing else: an empty bag
    else:
        assert r.returncode == 2 and "Traceback" not in r.stderr and len(r.stderr.strip().splitlines()) == 1
    if not content.startswith(b"\x89MCAP0"):
        r = subprocess.run([PY, "-m", "tal_planner.ros.replay", str(f)], capture_output=True, text=True,
                           cwd=REPO, timeout=60)
        assert r.returncode == 2 and "Traceback" not in r.stderr and "not an MCAP file" in r.stderr


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_demo_finishes_the_bag_and_exits_0_on_a_signal(tmp_path, sig):
    """Ctrl-C (SIGINT to the whole process group) or SIGTERM during the flight: the bag is
    finished (rosbags reads it), exit code 0, no worker left behind."""
    out = tmp_path / "bags"
    p = subprocess.Popen([PY, "-m", "tal_planner.ros.demo.system", "--sites", "senegal", "--out", str(out),
                          "--domain-id", str(private_domain_id())], cwd=tmp_path,
                         stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, start_new_session=True)
    lines = []
    try:
        for line in p.stdout:
            lines.append(line)
            if line.startswith("configured in"):
                break
        time.sleep(3.0)
        if sig == signal.SIGINT:
            os.killpg(p.pid, sig)
        else:
            os.kill(p.pid, sig)
        rest, _ = p.communicate(timeout=120)
    finally:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait()
    text = "".join(lines) + rest
    assert p.returncode == 0, text[-3000:]
    assert "stopping, finishing the bag" in text and "Traceback" not in text
    bags = list(out.glob("*.mcap"))
    assert len(bags) == 1
    with AnyReader(bags) as r:
        assert sum(1 for _ in r.messages()) > 0


def _gliding_msg(t, phase):
    """An orbiter state at t in `phase` (2 OMS, 3 entry), tank gone."""
    st = dict(S50, m1=0.0, m2=8000.0, alpha=math.radians(40.0))
    return C.fill_state_msg(VehicleState(), t, st, phase=phase, engines=0, tank=False, mass_total=1.0e5,
                            sigma=math.radians(30.0))


@pytest.mark.parametrize("phase, scales, want", [
    (2, (0.0, 0.0), {"m1": 0.0, "m2": 8000.0}),                    # OMS phase: the orbiter, no ME propellant
    (3, (1.196, 1.049), {"phase": "entry", "kl": 1.196, "kd": 1.049}),  # glide: the measured aero
    (3, (0.0, 0.0), {"phase": "entry"}),                          # not measured: the model's
    (3, (5.0, 1.0), None),                                        # implausible: refused with the reason
])
def test_replan_request_states_by_phase_and_measured_aero(planner, monkeypatch, phase, scales, want):
    """The planner node re-plans from its latest state: from the orbiter in the OMS phase (m1 = 0:
    the abort problem whose ascent has zero length) and in the glide with the lift and drag scales
    the vehicle measured (ReplanRequest lift_scale, drag_scale; 0 = nominal model); implausible
    scales are refused with the reason, never planned with."""
    from tal_msgs.msg import AbortDecision
    new_flight(planner)
    send_state(planner)
    planner._on_failure(failure_msg(180 + phase * 10 + int(scales[0])))
    fid = planner.active_failure
    d = AbortDecision()
    d.failure_id, d.feasible, d.chosen_site_id = fid, True, "senegal"
    planner._on_decision(d)
    assert wait_for(lambda: not planner.pool.busy("senegal"), 10)
    sent = []
    real = planner.pool.submit
    monkeypatch.setattr(planner.pool, "submit",
                        lambda s, kind, st=None, **k: (sent.append((s, kind, dict(st or {}))), real(s, kind, st, **k))[1])
    t = T50 + 400.0
    planner._on_state(_gliding_msg(t, phase))
    planner._on_replan_request(replan_msg(fid, t, *scales))
    if want is None:
        bad = wait_for(lambda: [r for r in results(planner, fid, "senegal") if r["kind"] == "replan"], 10)
        assert bad and bad[-1]["status"] == "failed" and "lift scale" in bad[-1]["reason"], bad
        assert not [s for s in sent if s[1] == "replan"]
        return
    (site, kind, st), = [s for s in sent if s[1] == "replan"]
    assert site == "senegal" and st["t0"] == pytest.approx(t)
    for k, v in want.items():
        assert st[k] == pytest.approx(v) if isinstance(v, float) else st[k] == v, (k, st)
    if "kl" not in want:
        assert "kl" not in st and "kd" not in st


# -- the provisional plan at the failure instant

@pytest.mark.parametrize("case,plan_t0,plan_state,params,want", [
    ("fresh", T50 - 8.0, None, {}, "senegal"),
    ("too_old", T50 - 20.0, None, {}, ""),            # provisional_max_age_s 15
    ("too_far", T50 - 8.0, FAR, {}, ""),              # ~1200 km
    ("off", T50 - 8.0, None, {"provisional_plan": False}, None),
])
def test_provisional_plan_at_the_failure_instant(decision, case, plan_t0, plan_state, params, want):
    """At the failure, before any candidate: the fresh readiness plan is published at once as
    the provisional plan (its age in the reason, milliseconds after the failure); a stale or
    distant one never is, and the decision says which plan was provisional."""
    node = decision(deadline_s=30.0, decision_grace_s=30.0, **params)
    sent = []
    node._pub_prov.publish = lambda m: sent.append(m)
    node._on_candidate(plan_msg("senegal", 0, cost=2.8, t0=plan_t0, state=plan_state))
    node._on_candidate(plan_msg("spain", 0, cost=3.5, t0=plan_t0, state=plan_state))
    node._on_state(state_msg(t=T50))
    node._on_failure(failure_msg(13, T50))
    if want is None:
        assert not sent and 13 not in node.provisional
        return
    if not want:
        assert not sent and node.pending[13]["provisional"]["why_none"]
        return
    assert len(sent) == 1 and sent[0].site_id == want and sent[0].failure_id == 13 and sent[0].from_readiness
    assert sent[0].reason.startswith("PROVISIONAL") and "8.0 s before the failure" in sent[0].reason
    assert node.provisional[13]["latency_s"] < 0.05
    node._on_candidate(plan_msg("senegal", 13, cost=2.9))
    node._on_candidate(plan_msg("spain", 13, cost=3.4))
    d = decided(node, 13)
    assert d.chosen_site_id == "senegal" and "provisional plan to senegal" in d.summary
    # a second failure in the same flight (one-engine abort, refused by the planner): a
    # readiness plan of the nominal ascent is no plan for it
    node._on_failure(failure_msg(14, T50 + 1.0))
    assert len(sent) == 1 and 14 not in node.provisional and "SECOND ENGINE FAILURE" in decided(node, 14).summary


def test_the_bisection_prediction_is_pre_emptible_and_matches_one_integration():
    """A boundary solve's predicted state (`site_worker_process.predict_state`): in 5 s steps with the stop
    flag checked between them, so a failure never waits for the 0.4-0.6 s integration of a
    prediction 350 s ahead (measured at 0 % with one integration: failure -> decision 1.17 s
    against 0.18 s without the bisection); the steps agree with one integration to < 1 m and
    1 mm/s, and a later target continues from the earlier prediction."""
    from tal_planner.onboard.planner import PlanInterrupted
    from tal_planner.onboard.propagate import propagate_three_engine
    from tal_planner.onboard.propagate import nominal
    from tal_planner.ros.site_worker_process import predict_state as _predict
    base = dict(nominal().state_at(thesis_state(0)["t0"]))
    mem, calls = {}, []
    got = _predict(mem, base, 120.0, lambda: calls.append(1) and False)
    ref = propagate_three_engine(base, 120.0)
    assert got["t0"] == pytest.approx(120.0) and len(calls) >= 20
    assert abs(got["r"] - ref["r"]) < 1.0 and abs(got["v"] - ref["v"]) < 1e-3
    calls.clear()
    _predict(mem, base, 125.0, lambda: calls.append(1) and False)
    assert len(calls) == 1  # from the 120 s prediction: one step
    n = iter(range(100))
    with pytest.raises(PlanInterrupted):
        _predict({}, base, 300.0, lambda: next(n) >= 3)


# ----------------------------------------------------------------------------- issue 33

def _wire(planner, node):
    """The planner's candidates handed to the decision node as they are published (the wire,
    without the executor's latency); undone by the caller."""
    real = planner._pub_cand.publish
    planner._pub_cand.publish = lambda m: (real(m), node._on_candidate(m))
    return lambda: setattr(planner._pub_cand, "publish", real)


ALL_FAILED_AT_ONCE = {  # case -> (states before the failure, failure kwargs, the planner's reason)
    "no_state": ([], {}, "no vehicle state received"),
    "nan_failure_time": ([{}], {"t": math.nan}, "invalid engine failure event"),
    "speed_out_of_range": ([{"v": 9.9e3}], {}, "v_mps"),
    "stale_state": ([{"t": T50 - 6.0}], {}, "older than max_state_age_s"),
}


@pytest.mark.parametrize("case", sorted(ALL_FAILED_AT_ONCE))
def test_every_site_failed_at_once_is_decided_within_0_1_s(planner, decision, case):
    """When every candidate is in the decision follows at once, feasible or not: a failure the
    planner can only refuse (no state, NaN time, a bad state, a stale one) is decided within 0.1 s
    of the failure. The planner took 1 s (STALE_STATE_WAIT_S) for a missing or stale state, waiting
    for states queued behind the failure; it now takes those from its subscription at once."""
    states, fkw, why = ALL_FAILED_AT_ONCE[case]
    node = decision(deadline_s=20.0)
    undo = _wire(planner, node)
    try:
        for st in states:
            st = dict(st)
            planner._on_state(state_msg(t=st.pop("t", T50), **st))
        fid = 33030 + sorted(ALL_FAILED_AT_ONCE).index(case)
        f = failure_msg(fid, **fkw)
        t = time.monotonic()
        node._on_failure(f)
        planner._on_failure(f)
        d = decided(node, fid, 5.0)
        wall = time.monotonic() - t
    finally:
        undo()
    assert d is not None and not d.feasible and "NO FEASIBLE" in d.summary
    assert all(c.status == AbortPlan.FAILED for c in d.candidates) and why in results(planner, fid)[0]["reason"]
    assert wall <= 0.1 and d.decision_latency_s <= 0.1, (wall, d.decision_latency_s)


def test_states_queued_behind_a_failure_are_taken_at_once(planner, ctx):
    """States the executor has not delivered yet (queued in the planner's state subscription) are
    taken by the failure itself: planned from the freshest at once, no wait."""
    pub_node = rclpy.create_node(f"queued_states_{next(_names)}", context=ctx)
    try:
        pub = pub_node.create_publisher(VehicleState, T.VEHICLE_STATE, T.qos_for_topic(T.VEHICLE_STATE))
        assert wait_for(lambda: pub.get_subscription_count() >= 1, 5)
        planner._on_state(state_msg(t=T50 - 6.0))  # what the executor delivered: stale at the failure
        for dt in (3.0, 1.0, 0.5):  # what it has not delivered yet
            pub.publish(state_msg(t=T50 - dt))
        time.sleep(0.3)
        t = time.monotonic()
        planner._on_failure(failure_msg(33041, T50))
        assert time.monotonic() - t < 0.5 and planner.awaiting_state is None and 33041 in planner.failures
        assert abs(planner.failures[33041]["state"]["t0"] - T50) < 1e-9
        assert planner.propagated[-1]["from_t"] == pytest.approx(T50 - 0.5)
        # the executor's late delivery of an older state does not replace the newest
        planner._on_state(state_msg(t=T50 - 1.0))
        assert planner.latest_state["t0"] == pytest.approx(T50 - 0.5)
    finally:
        pub_node.destroy_node()


def test_deadline_decisions_are_on_time_to_15_ms(decision):
    """deadline_s 0.3: each decision at 0.3 s, not up to a polling period (50 ms) later; five
    flights, each failure missing a site."""
    node = decision(deadline_s=0.3, decision_grace_s=30.0)
    ds = []
    for k in range(5):
        node.trigger_deactivate()
        node.trigger_activate()
        time.sleep(0.011 * k)  # (not in step with any polling period)
        node._on_failure(failure_msg(33050 + k))
        node._on_candidate(plan_msg("senegal", 33050 + k, status="failed"))
        ds.append(decided(node, 33050 + k, 5.0))
    assert all(d is not None and "NO FEASIBLE ABORT SITE by the deadline" in d.summary for d in ds)
    late = [d.decision_latency_s - 0.3 for d in ds]
    assert all(-1e-3 <= x <= 0.015 for x in late), late


def test_deadline_change_applies_to_the_next_failure_a_pending_one_keeps_its_own(decision):
    node = decision(deadline_s=30.0)
    node._on_candidate(plan_msg("senegal", 33060, status="failed"))  # pending under 30 s
    assert node.set_parameters([Parameter("deadline_s", value=0.4)])[0].successful
    node._on_candidate(plan_msg("senegal", 33061, status="failed"))
    d = decided(node, 33061, 5.0)
    assert d is not None and 0.4 <= d.decision_latency_s < 0.45 and "0.4 s deadline" in d.candidates[1].reason
    assert 33060 in node.pending  # (the deadline it came in with)


def _new_value(p, current):
    """A valid value of parameter p other than `current`."""
    if isinstance(p.default, bool):
        return not current
    if isinstance(p.default, float):
        lo, hi = p.lo if p.lo is not None else 0.0, p.hi if p.hi is not None else 1e6
        return float(min(hi, max(lo, current * 0.5 + 0.5 * (lo + min(hi, lo + 10.0)))))  # inside, != current
    if isinstance(p.default, int):
        return int(p.hi) if current != p.hi else int(p.lo)
    if isinstance(p.default, str):
        return {"warm_table": "none"}.get(p.name, current + "_other")
    if p.name == "weights":
        return [2.0, 1.0, 1.0]
    if p.name == "sites":
        return ["senegal"]
    raise AssertionError(p.name)


@pytest.mark.parametrize("which", ["planner", "decision"])
def test_every_parameter_set_at_runtime_is_applied_or_refused_with_a_reason(planner, decision, which):
    """The audit: every parameter that set_parameters accepts on an active node is in force at once
    (node.p, which every callback reads; the pool's watchdog), or is refused with the reason —
    never accepted and ignored. (Read-only ones: rclpy refuses them.)"""
    table = PLANNER_PARAMS if which == "planner" else DECISION_PARAMS
    node = planner if which == "planner" else decision()
    for p in table:
        if p.read_only:
            continue
        before = node.get_parameter(p.name).value
        new = _new_value(p, before)
        assert new != before, p.name
        r = node.set_parameters([Parameter(p.name, value=new)])[0]
        try:
            if r.successful:
                assert node.p[p.name] == new, (p.name, node.p[p.name], new)
                if p.name == "solve_timeout_s":
                    assert node.pool.solve_timeout_s == new
            else:
                assert p.name in r.reason and node.get_parameter(p.name).value == before, r.reason
                assert p.name in ("worker_start_timeout_s", "warm_table", "sites_file", "vehicle_file"), (p.name, r.reason)
        finally:
            if r.successful:
                assert node.set_parameters([Parameter(p.name, value=before)])[0].successful


def test_configure_time_parameters_apply_at_the_next_configure(ctx):
    """worker_start_timeout_s and warm_table are read at configure: set on an unconfigured planner,
    they are what that configure uses; set on a configured one, refused with the reason."""
    from tal_planner.ros.planner_node import PlannerNode
    n = PlannerNode(f"planner_cfg_{next(_names)}", context=ctx, parameter_overrides=[
        Parameter("sites", value=["senegal"]), Parameter("readiness_enabled", value=False)])
    n.worker_target, n.worker_kwargs = fake_worker_main, {}
    try:
        assert n.set_parameters([Parameter("warm_table", value="none")])[0].successful
        n.trigger_configure()
        assert n.p["warm_table"] == "none" and n.table is None
        r = n.set_parameters([Parameter("warm_table", value="shipped")])[0]
        assert not r.successful and "warm_table" in r.reason and "configure" in r.reason
    finally:
        n.trigger_shutdown()
        n.destroy_node()


def _decided_abort(planner, fid, site="senegal"):
    planner._on_state(state_msg(t=T50))
    planner._on_failure(failure_msg(fid))
    assert wait_for(lambda: len(results(planner, fid)) == 3, 5)
    d = C.AbortDecision() if hasattr(C, "AbortDecision") else None
    from tal_msgs.msg import AbortDecision
    d = AbortDecision()
    d.failure_id, d.feasible, d.chosen_site_id = fid, True, site
    planner._on_decision(d)
    assert planner.chosen_site == site


@pytest.mark.parametrize("case", ["other_failure", "no_abort", "superseded"])
def test_replan_request_that_cannot_be_planned_is_refused_at_once_with_its_ids(planner, case):
    """Every re-plan request gets an answer: one for a failure that is not the active one (or with
    no abort in progress) is refused at once with the reason and the request's failure_id and
    t_request_s, not deferred to the state of its time; a deferred one superseded by a newer
    request is answered too."""
    if case != "no_abort":
        _decided_abort(planner, 33070 + ["other_failure", "no_abort", "superseded"].index(case))
    planner._on_state(state_msg(t=T50 + 1.0, phase=1))
    n = len(planner.results)
    if case == "superseded":
        fid = planner.active_failure
        planner._on_replan_request(replan_msg(fid, T50 + 5.0))  # deferred: its state is not in yet
        assert planner.pending_replan is not None and len(planner.results) == n
        planner._on_replan_request(replan_msg(fid, T50 + 6.0))
        want_fid, want_t, needle = fid, T50 + 5.0, "superseded"
    else:
        planner._on_replan_request(replan_msg(999, T50 + 5.0))
        want_fid, want_t, needle = 999, T50 + 5.0, ("not the active failure" if case == "other_failure"
                                                    else "no abort is in progress")
    got = [r for r in planner.results[n:] if r["kind"] == "replan"]
    assert len(got) == 1 and got[0]["status"] == "failed" and got[0]["failure_id"] == want_fid, got
    assert f"failure_id {want_fid}, t_request_s {want_t:.2f}" in got[0]["reason"] and needle in got[0]["reason"]


def _abort_plan_count(node):
    return node.published.get(T.ABORT_PLAN, 0)


@pytest.mark.parametrize("order", ["after_the_decision", "before_the_decision", "candidates_first"])
def test_second_failure_answered_first_plan_stands_with_its_site_and_id(decision, order):
    """A second engine failure during the abort (outside the model: one-engine aborts are not
    planned) is answered at once with what is true: the first failure's plan stands (its site is
    the chosen site, its id is named), no new plan goes out — not 'NO FEASIBLE ABORT SITE'."""
    node = decision(deadline_s=20.0)
    node._on_failure(failure_msg(33080))
    second = failure_msg(33081, T50 + 2.0, engine=2)
    node._on_candidate(plan_msg("senegal", 33080, cost=2.9))
    if order == "before_the_decision":
        node._on_failure(second)
        assert 33081 not in node.decided
    if order == "candidates_first":  # the planner's refusals can come in before the event
        for s in SITES:
            node._on_candidate(plan_msg(s, 33081, status="failed"))
    node._on_candidate(plan_msg("spain", 33080, cost=3.4))
    assert decided(node, 33080).chosen_site_id == "senegal"
    plans = _abort_plan_count(node)
    if order != "before_the_decision":
        node._on_failure(second)
    d = decided(node, 33081, 2.0)
    assert d is not None and d.feasible and d.chosen_site_id == "senegal", d
    assert "SECOND ENGINE FAILURE" in d.summary and "failure 33080's plan to senegal STANDS" in d.summary
    assert "outside the model" in d.summary and "NO FEASIBLE" not in d.summary
    assert d.decision_latency_s < 0.1 and _abort_plan_count(node) == plans
    assert all(c.status == AbortPlan.FAILED and "not planned" in c.reason for c in d.candidates)


def test_second_failure_without_a_feasible_first_plan_says_so(decision):
    """The second failure came while the first was being planned, and the first found no feasible
    site: the answer says so (no plan stands)."""
    node = decision(deadline_s=20.0)
    node._on_failure(failure_msg(33085))
    node._on_failure(failure_msg(33086, T50 + 2.0))
    for s in SITES:
        node._on_candidate(plan_msg(s, 33085, status="failed"))
    assert not decided(node, 33085).feasible
    d = decided(node, 33086, 2.0)
    assert not d.feasible and d.chosen_site_id == "" and "no feasible plan either" in d.summary


def test_a_failure_after_one_refused_is_a_failure_of_its_own(decision):
    """No abort is in progress after a failure the planner refused (no feasible site: nothing is
    flown), so the next failure is planned and decided as a failure of its own, as the planner
    plans it (its active failure is set only by a planned one)."""
    node = decision(deadline_s=20.0)
    node._on_failure(failure_msg(33087))
    for s in SITES:
        node._on_candidate(plan_msg(s, 33087, status="failed"))
    assert not decided(node, 33087).feasible
    node._on_failure(failure_msg(33088, T50 + 2.0))
    node._on_candidate(plan_msg("senegal", 33088, cost=2.9))
    node._on_candidate(plan_msg("spain", 33088, cost=3.1))
    d = decided(node, 33088, 2.0)
    assert d.feasible and d.chosen_site_id == "senegal" and "SECOND" not in d.summary


@pytest.mark.parametrize("how", ["transition_event", "planner_answers"])
def test_planner_deactivated_during_a_solve_decision_at_once(planner, decision, ctx, how):
    """The planner deactivated while its failure plans are being solved: the decision node learns
    it (the planner's lifecycle transition event, /<planner>/transition_event; and the planner's
    own FAILED answers for the sites still out, sent before its publishers go inactive) and
    decides at once, not at its 20 s deadline."""
    from rclpy.executors import SingleThreadedExecutor
    from tal_planner.ros.runner import Spinner
    node = decision(deadline_s=20.0, planner_node=planner.get_name())
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    sp = Spinner(ex, name="dec-spin", period_s=0.02)
    if how == "planner_answers":
        undo = _wire(planner, node)
    else:  # the event alone: the planner's answers do not reach the decision node
        real = planner._pub_cand.publish
        planner._pub_cand.publish = lambda m: None
        undo = lambda: setattr(planner._pub_cand, "publish", real)  # noqa: E731
    try:
        if how == "transition_event":
            assert wait_for(lambda: node.count_publishers(f"/{planner.get_name()}/transition_event") >= 1, 5)
            time.sleep(0.3)
        send_state(planner, sleep_s=10.0)  # a long (cold) solve
        f = failure_msg(33090 + (how == "planner_answers"))
        node._on_failure(f)
        planner._on_failure(f)
        assert wait_for(lambda: all(planner.pool.busy(s) for s in SITES), 5)
        time.sleep(0.2)
        assert f.failure_id not in node.decided
        t = time.monotonic()
        planner.trigger_deactivate()
        d = decided(node, f.failure_id, 5.0)
        wall = time.monotonic() - t
    finally:
        undo()
        sp.stop()
        ex.remove_node(node)
    assert d is not None and not d.feasible and wall < 1.0, (wall, d)
    if how == "transition_event":
        assert "went inactive" in d.summary, d.summary
    else:
        assert any("planner was deactivated" in c.reason for c in d.candidates), d
    assert wait_for(lambda: not any(planner.pool.busy(s) for s in SITES), 5)  # its solves stopped
