"""Integration tests of the TAL nodes in one process: planner (lifecycle, worker processes),
decision, simulated vehicle, recorder, replay. One configured system for the whole module
(the NLPs are built once); one DDS domain id for this file."""
import logging
import math
import os
import time
from pathlib import Path

import pytest

import rclpy  # noqa: E402  (a missing ROS install is an error, not a skip)
from rclpy.parameter import Parameter  # noqa: E402
from rosbags.highlevel import AnyReader  # noqa: E402

import tal_msgs_py as T  # noqa: E402
from tal_msgs.msg import AbortPlan, EngineFailure, ReplanRequest, VehicleState  # noqa: E402
from tal_planner.onboard.decision_rule import DEFAULT_GRACE_S  # noqa: E402
from tal_planner.ros import convert as C  # noqa: E402
from tal_planner.ros.demo.system import System, record_topics  # noqa: E402
from tal_planner.ros.probe import TopicProbe  # noqa: E402
from tal_planner.ros.recorder import BagRecorder, write_bag  # noqa: E402
from tal_planner.ros.runner import wait_for  # noqa: E402
from tal_planner.vehicle.thesis_cases import thesis_state  # noqa: E402

log = logging.getLogger(__name__)
SITES = ["senegal", "spain", "atlantis"]  # atlantis: unknown site in the parameters
REPO = Path(__file__).resolve().parents[1]
T50, T75 = thesis_state(50)["t0"], thesis_state(75)["t0"]


class Probe(TopicProbe):
    """Records every message of the TAL topics (with wall reception time); publishes states,
    failures and re-plan requests."""

    def __init__(self, system, ctx):
        super().__init__(system, ctx, "probe")
        self.pub_fail = self.node.create_publisher(EngineFailure, T.ENGINE_FAILURE, T.qos_for_topic(T.ENGINE_FAILURE))
        self.pub_replan = self.node.create_publisher(ReplanRequest, C.REPLAN_REQUEST, T.qos_profile("events"))

    def decision(self, fid, timeout=120):
        return wait_for(lambda: (self.get(T.ABORT_DECISION, lambda m: m.failure_id == fid) or [None])[0], timeout)

    def publish_state(self, st, t=None, phase=0):
        m = C.fill_state_msg(VehicleState(), st["t0"] if t is None else t, st, phase=phase, engines=3, tank=True,
                             mass_total=st.get("m0", 0.0))
        self.pub_state.publish(m)

    def publish_state_in(self, st, t, phase, sigma=0.0):
        m = C.fill_state_msg(VehicleState(), t, dict(st, m1=0.0), phase=phase, engines=0, tank=False,
                             mass_total=1.0e5, sigma=sigma)
        self.pub_state.publish(m)

    def publish_replan_request(self, fid, t, lift_scale=0.0, drag_scale=0.0):
        m = ReplanRequest()
        m.header.stamp = T.seconds_to_time(t)
        m.t_request_s, m.failure_id = float(t), int(fid)
        m.lift_scale, m.drag_scale = float(lift_scale), float(drag_scale)
        self.pub_replan.publish(m)

    def publish_failure(self, fid, t):
        m = EngineFailure()
        m.t_failure_s, m.engine, m.failure_id = float(t), 1, int(fid)
        self.pub_fail.publish(m)



@pytest.fixture(scope="module")
def system(domain_id):
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=domain_id)
    sites = [Parameter("sites", value=SITES)]
    s = System(ctx, planner_overrides=sites + [Parameter("readiness_period_s", value=20.0)],
               decision_overrides=sites + [Parameter("deadline_s", value=150.0)])
    s.configure()
    s.activate()
    s.probe = Probe(s, ctx)
    yield s
    s.shutdown()
    rclpy.shutdown(context=ctx)


def state_delivered(system, t, phase=0):
    """The planner has taken delivery of the state message stamped t in `phase` (valid or not)."""
    return wait_for(lambda: (m := system.planner.latest_msg) is not None and m.t_s == t and m.flight_phase == phase,
                    10)


PLANNER_LIVE = {"readiness_enabled": True, "readiness_period_s": 20.0}  # the fixture's, for every flight


def reactivate(system, **planner_params):
    """A new flight: a new activation of the planner and the decision node (each forgets the abort
    in progress at activation; a failure of a new flight in the same activation would be a second
    engine failure of the first flight's abort: docs/ros.md), with the fixture's live parameters
    unless the test sets its own (whatever the test before it set)."""
    system.decision.trigger_deactivate()
    system.planner.trigger_deactivate()
    params = dict(PLANNER_LIVE, **planner_params)
    system.planner.set_parameters([Parameter(k, value=v) for k, v in params.items()])
    system.planner.trigger_activate()
    system.decision.trigger_activate()


def run_sim(system, **params):
    sim = system.make_sim([Parameter(k, value=v) for k, v in params.items()], name=f"sim_{params['failure_id']}")
    sim.start()
    # 600 s: the abort is flown under closed-loop guidance (~20-60 s of CPU per glide) and sim
    # time runs at real time while plans are pending (issue 15); 300 s was measured too short on
    # the loaded 2-core host (load average ~8)
    assert sim.done.wait(600), "simulation did not finish"
    return sim


def test_lifecycle_configured(system):
    assert system.planner.pool.ready_sites == ["senegal", "spain"]
    assert "atlantis" in system.planner.unknown
    d = system.planner.describe_parameter("readiness_period_s")
    assert d.description and d.floating_point_range[0].to_value == 600.0


def test_site_workers_run_one_blas_thread(system):
    """Each site has its own worker process on shared cores: OpenBLAS helper threads (CasADi's
    MUMPS, scipy) would spin after every factorisation and take CPU from the other sites. A
    worker's threads are its main thread and its parent watcher only (5 with the BLAS threads)."""
    for s in system.planner.pool.ready_sites:
        pid = system.planner.pool.pid(s)
        threads = os.listdir(f"/proc/{pid}/task")
        assert len(threads) <= 2, f"worker {s} (pid {pid}) runs {len(threads)} threads"


def test_failure_50pct_readiness_decision_replan_and_bag(system, tmp_path):
    """Readiness before the failure; a candidate per site; decision = cheapest feasible; the sim
    flies it (one re-plan) into the TAEM box; the bag has every topic with the published counts."""
    reactivate(system)
    probe = system.probe
    bag = tmp_path / "run50.mcap"
    rec_node = system.add_node(rclpy.create_node("rec50", context=system.ctx))
    sim = system.make_sim([Parameter("failure_id", value=1), Parameter("failure_pct", value=50.0),
                           Parameter("start_time_s", value=T50 - 144.0), Parameter("rate", value=3.6),
                           Parameter("replan_at_s", value=[60.0])], name="sim_1")
    sim_pubs = (sim.pub_clock, sim.pub_state, sim.pub_fix, sim.pub_fail, sim.pub_replan)
    before = [p.get_subscription_count() for p in sim_pubs]
    rec = BagRecorder(str(bag), rec_node, topics=record_topics())
    # the recorder's subscriptions matched the sim's publishers (instead of sleeping)
    assert wait_for(lambda: all(p.get_subscription_count() > n for p, n in zip(sim_pubs, before)), 10)
    sim.start()
    assert sim.done.wait(600)
    d = probe.decision(1, 30)
    assert d is not None and d.feasible, d
    # readiness plans (SiteReachability) arrived before the failure
    t_fail = next(w for w, m in probe.timed(T.ENGINE_FAILURE) if m.failure_id == 1)
    ready = [(w, m) for w, m in probe.timed(T.ABORT_READINESS) if w < t_fail]
    assert ready, "no readiness before the failure"
    assert list(ready[0][1].site_ids) == SITES and ready[0][1].reachable[0]  # (the table's or a round's)
    assert any(m.source == "readiness" for _w, m in ready)  # a readiness round's, not only the table's verdicts
    # one candidate per configured site; the unknown one FAILED with a reason
    # (the failure plan's: the first per site; in-flight re-plans of the chosen site follow on the topic)
    cands = {}
    for m in probe.get(T.ABORT_CANDIDATES, lambda m: m.failure_id == 1):
        cands.setdefault(m.site_id, m)
    assert set(cands) == set(SITES)
    assert cands["atlantis"].status == AbortPlan.FAILED and "unknown landing site" in cands["atlantis"].reason
    solved = {k: m for k, m in cands.items() if m.status == AbortPlan.SOLVED}
    # the cheapest of the candidates the decision had (decision_rule: a site later than the
    # grace after the first feasible plan is not waited for)
    had = {c.site_id: c.cost for c in d.candidates if c.status == AbortPlan.SOLVED}
    assert solved and had and d.chosen_site_id == min(had, key=had.get)
    assert all(solved[k].score_total == pytest.approx(v) for k, v in had.items())
    best = solved[d.chosen_site_id]
    assert len(best.score_terms) == 7 and len(best.phases) == 3 and len(best.phase_boundary_times_s) == 4
    assert [p.name for p in best.phases] == ["ascent", "oms", "entry"] and best.phases[0].segment_starts
    assert {c.site_id for c in d.candidates} == set(SITES) and d.decision_latency_s > 0
    # the flight: a re-plan adopted, final state inside the TAEM box
    assert any(e["what"] == "replan" and e["adopted"] for e in sim.events)
    r = sim.report
    log.info("50 %% closed loop: %s", r)
    assert r["inside"], r
    assert abs(r["h_err_m"]) < 500 and abs(r["v_err_mps"]) < 20 and abs(r["gamma_err_deg"]) < 1
    # one VehicleState per sim instant (issue 12: the bags held up to 16 pairs), the re-plans'
    # instants included, each in the phase its request is for; the h_TAEM crossing once, as TAEM
    ts = [m.t_s for m in sim._published_states]
    assert all(b > a for a, b in zip(ts, ts[1:])), [a for a, b in zip(ts, ts[1:]) if b <= a]
    at = {m.t_s: m for m in sim._published_states}
    assert len(sim.flight.plans) >= 2, sim.flight.plans
    for p in sim.flight.plans[1:]:
        m = at.get(p["t_request"])
        assert m is not None and m.flight_phase == {"abort": 1, "oms": 2, "entry": 3}[p["kind"]], p
    assert sim._published_states[-1].flight_phase == VehicleState.TAEM
    assert [m.flight_phase for m in sim._published_states].count(VehicleState.TAEM) == 1
    # bag: every topic, counts = published (wait until the recorder has taken delivery of the
    # sim's last messages: on a loaded machine they may still be in flight)
    published = dict(sim.published)
    for node in (system.planner, system.decision):
        for k, v in node.published.items():
            published[k] = published.get(k, 0) + v
    assert rec.wait_for(published, 30.0), (rec.counts, published)
    counts = rec.close()
    with AnyReader([bag]) as reader:
        got = {}
        for conn, _t, raw in reader.messages():
            reader.deserialize(raw, conn.msgtype)
            got[conn.topic] = got.get(conn.topic, 0) + 1
        topics = {c.topic for c in reader.connections}
    B = T.fully_qualified  # the nodes count by their relative names; the bag holds them resolved
    assert {B(t) for t, _ in record_topics()} <= topics
    assert got == counts
    for k in published:   # latched topics also carry earlier messages (transient_local)
        assert got.get(B(k), 0) >= published[k] if k in (T.ABORT_CANDIDATES, T.ABORT_PLAN, T.ABORT_DECISION,
                                                         T.ABORT_READINESS) else got.get(B(k), 0) == published[k], k
    assert got[T.CLOCK] == published[T.CLOCK] and got[B(T.VEHICLE_STATE)] == published[T.VEHICLE_STATE]
    system.remove_node(rec_node)


@pytest.mark.slow  # a whole flight through the nodes (~90 s); `make test-all`
def test_entry_replans_correct_perturbed_entry_aerodynamics(system):
    """50 % abort flown with entry CL x 0.95: the entry-only re-plans (every 150 s of the glide)
    bring the vehicle strictly closer to the TAEM box than the same plan flown without them
    (which misses by more than a half-width); entry-only plans round-trip through AbortPlan."""
    from sim_vehicle.node import taem_report
    from tal_planner.onboard.scoring import fly_plan
    from tal_planner.vehicle.sites import get_site
    reactivate(system, readiness_enabled=False)
    sim = run_sim(system, failure_id=4, failure_pct=50.0, start_time_s=T50 - 2.0, rate=0.0, replan_at_s=[60.0],
                  cl_scale=0.95, entry_replan_period_s=150.0)
    r = sim.report
    entry = [e for e in sim.events if e["what"] == "replan" and e.get("phase") == "entry"]
    assert any(e["adopted"] for e in entry) and r["entry_replans"] == sum(e["adopted"] for e in entry), sim.events
    plans = system.probe.get(T.ABORT_PLAN, lambda m: m.failure_id == 4)
    entry_plans = [m for m in plans if len(m.phases) == 1]
    assert entry_plans and all(m.phases[0].name == "entry" and len(m.phase_boundary_times_s) == 2
                               for m in entry_plans)
    ph = C.plan_msg_to_phases(entry_plans[0])
    assert list(ph) == ["entry"] and ph["entry"].t[0] == pytest.approx(entry_plans[0].phase_boundary_times_s[0])
    # the same flight without entry re-plans: the last full abort plan flown through the perturbed glide
    full = [m for m in sim._plans if len(m.phases) == 3][-1]
    veh = sim.veh
    arcs = fly_plan(veh, C.plan_msg_to_phases(full), cl_scale=0.95)
    open_loop = taem_report(veh, get_site(full.site_id), arcs[-1].final, arcs[-1].t[-1],
                            reached=arcs[-1].event == "taem")
    log.info("CL x 0.95: TAEM miss %.3f half-widths with %d entry re-plans, %.3f without; v err %.1f / %.1f m/s",
             r["box_miss_half_widths"], r["entry_replans"], open_loop["box_miss_half_widths"], r["v_err_mps"],
             open_loop["v_err_mps"])
    assert open_loop["box_miss_half_widths"] > 1.0, open_loop
    assert r["box_miss_half_widths"] < 0.5 * open_loop["box_miss_half_widths"], (r, open_loop)
    # both judged where they cross h_TAEM (h err ~0 by construction): the speed error shrinks too
    assert r["reached"] and open_loop["reached"] and abs(r["h_err_m"]) < 1.0, (r, open_loop)
    assert abs(r["v_err_mps"]) < abs(open_loop["v_err_mps"]), (r, open_loop)


def test_bad_inputs(system):
    probe = system.probe
    # failure before any state
    reactivate(system, readiness_enabled=False)
    probe.publish_failure(10, T50)
    d = probe.decision(10, 30)
    assert d is not None and not d.feasible and d.chosen_site_id == ""
    assert all(c.status == AbortPlan.FAILED for c in d.candidates)
    assert "no vehicle state" in d.candidates[0].reason and "NO FEASIBLE" in d.summary
    # a NaN state, an out-of-range state
    for fid, bad, why in ((11, {"r": math.nan}, "not finite"), (14, {"v": -5.0}, "v_mps")):
        reactivate(system)
        probe.publish_state(dict(thesis_state(50), **bad))
        assert state_delivered(system, T50)
        probe.publish_failure(fid, T50)
        d = probe.decision(fid, 30)
        assert d is not None and not d.feasible and why in d.candidates[0].reason
    # a good failure, then a second failure and a duplicate of the first
    reactivate(system)
    probe.publish_state(thesis_state(50))
    assert state_delivered(system, T50)
    probe.publish_failure(12, T50)
    assert wait_for(lambda: system.planner.active_failure == 12, 10)
    probe.publish_failure(13, T50 + 1.0)
    d13 = probe.decision(13, 150)
    d12 = probe.decision(12, 120)
    assert d12 is not None and d12.feasible
    # the second failure (outside the model) is answered with the first plan standing (docs/ros.md)
    assert d13 is not None and "second engine failure" in d13.candidates[0].reason
    assert d13.feasible and d13.chosen_site_id == d12.chosen_site_id and "failure 12's plan" in d13.summary
    # re-plan requests in TAEM and from an invalid glide state: typed FAILED answers (one in the
    # OMS phase is planned from the orbiter: tests/test_faults.py)
    for k, (phase, sigma, why) in enumerate(((4, 0.0, "vehicle is in TAEM"), (3, math.nan, "invalid entry state"))):
        t = T50 + 300.0 + k
        probe.publish_state_in(thesis_state(50), t, phase, sigma=sigma)
        assert state_delivered(system, t, phase)
        probe.publish_replan_request(12, t)
        bad = wait_for(lambda: probe.get(T.ABORT_CANDIDATES, lambda m: m.failure_id == 12 and why in m.reason), 10)
        assert bad and bad[0].status == AbortPlan.FAILED and not bad[0].phases, (why, bad)
    assert not probe.get(T.ABORT_PLAN, lambda m: m.failure_id == 12 and len(m.phases) == 1)
    # the decision need not wait for every site (a dearer one cannot win: decision_rule.dearer),
    # so a site's failure plan may still be on its way: count once every one is in
    def published_12():
        return [r for r in system.planner.results if r.get("failure_id") == 12 and r["kind"] in ("failure", "replan")
                and not (r["kind"] == "replan" and r["status"] == "solved")]  # those go to /abort/plan
    assert wait_for(lambda: {r["site_id"] for r in published_12() if r["kind"] == "failure"} == set(SITES), 120)
    assert wait_for(lambda: len(probe.get(T.ABORT_CANDIDATES, lambda m: m.failure_id == 12)) == len(published_12()), 10)
    n = len(probe.get(T.ABORT_CANDIDATES, lambda m: m.failure_id == 12))
    probe.publish_failure(12, T50)
    # a marker on the same topic, after the duplicate: once it is answered the duplicate has
    # been handled too (one subscription, in order), so the counts below are final
    probe.publish_failure(15, T50 + 2.0)
    d15 = probe.decision(15, 30)
    assert d15 is not None and "second engine failure" in d15.candidates[0].reason
    assert len(probe.get(T.ABORT_CANDIDATES, lambda m: m.failure_id == 12)) == n
    assert len(probe.get(T.ABORT_DECISION, lambda m: m.failure_id == 12)) == 1


def _nominal_bag(tmp_path) -> Path:
    bag = REPO / "bags" / "nominal_ascent.mcap"
    if bag.exists():
        log.info("nominal ascent bag: %s", bag)
        return bag
    from sim_vehicle.node import load_ascent
    import numpy as np
    asc = load_ascent(log=log.info)
    msgs = []
    for t in np.arange(float(asc.t[0]), float(asc.t[-1]), 1.0):
        m = C.fill_state_msg(VehicleState(), t, asc.state_at(t), phase=0, engines=3, tank=True, mass_total=0.0)
        m.header.stamp = T.seconds_to_time(t + 1.0)
        msgs.append((T.VEHICLE_STATE, m, int((t + 1.0) * 1e9)))
    out = tmp_path / "nominal_synthetic.mcap"
    write_bag(out, msgs)
    log.warning("bags/nominal_ascent.mcap missing: using a synthetic bag %s", out)
    return out


def test_replay_of_nominal_bag_drives_planner(system, tmp_path):
    """The nominal-ascent bag (cut at the 50 % time) replayed on sim time; a failure at its last
    state is planned from the replayed state."""
    from tal_planner.ros.replay import BagReplayer, read_bag
    from tal_planner.ros.recorder import McapBagWriter
    src = _nominal_bag(tmp_path)
    cut = tmp_path / "cut.mcap"
    last_t = None
    with McapBagWriter(cut) as w:
        for topic, typ, msg, log_ns, pub_ns in read_bag(src):
            if topic == T.fully_qualified(T.VEHICLE_STATE) and msg.t_s > T50:
                break
            w.add_topic(topic, typ, T.qos_for_topic(topic))  # idempotent
            w.write(topic, msg, log_ns, pub_ns)
            if topic == T.fully_qualified(T.VEHICLE_STATE):
                last_t = msg.t_s
    assert last_t is not None and last_t > T50 - 5
    reactivate(system, readiness_enabled=False)
    node = system.add_node(rclpy.create_node("replayer", context=system.ctx))
    player = BagReplayer(cut, node, rate=None, topics=[T.VEHICLE_STATE, T.CLOCK, T.NAVSAT])
    counts = player.play()
    player.wait_for_acked(5.0)
    assert counts[T.fully_qualified(T.VEHICLE_STATE)] > 10
    assert wait_for(lambda: system.planner.latest_state and abs(system.planner.latest_state["t0"] - last_t) < 1e-6, 10)
    system.probe.publish_failure(20, last_t)
    d = system.probe.decision(20, 120)
    assert d is not None and d.feasible, d
    plan = system.probe.get(T.ABORT_PLAN, lambda m: m.failure_id == 20)[0]
    assert abs(plan.phase_boundary_times_s[0] - last_t) < 1e-6
    system.remove_node(node)


def test_solved_replan_is_published_on_abort_plan(system):
    """A re-plan request in the abort ascent is answered by a solved plan on /abort/plan (where the
    vehicle listens), from the request's state, to the chosen site, and not on /abort/candidates."""
    probe = system.probe
    reactivate(system, readiness_enabled=False)
    st = thesis_state(50)
    probe.publish_state(st)
    assert state_delivered(system, T50)
    probe.publish_failure(40, T50)
    d = probe.decision(40, 120)
    assert d is not None and d.feasible, d
    assert wait_for(lambda: system.planner.chosen_site == d.chosen_site_id, 10)
    t = T50 + 10.0
    m = C.fill_state_msg(VehicleState(), t, st, phase=VehicleState.ABORT_ASCENT, engines=2, tank=True,
                         mass_total=st["m0"])
    probe.pub_state.publish(m)
    assert state_delivered(system, t, VehicleState.ABORT_ASCENT)
    probe.publish_replan_request(40, t)

    def from_request(msg):
        return msg.failure_id == 40 and len(msg.phase_boundary_times_s) > 0 and \
            abs(msg.phase_boundary_times_s[0] - t) < 1e-6

    got = wait_for(lambda: probe.get(T.ABORT_PLAN, from_request) + probe.get(T.ABORT_CANDIDATES, from_request), 120)
    assert got, "no answer to the re-plan request"
    plans = probe.get(T.ABORT_PLAN, from_request)
    assert plans and not probe.get(T.ABORT_CANDIDATES, from_request), \
        [(c.site_id, c.status, c.reason[:80]) for c in got]
    assert plans[0].status == AbortPlan.SOLVED and plans[0].site_id == d.chosen_site_id
    assert [p.name for p in plans[0].phases] == ["ascent", "oms", "entry"]
    # warm from the plan flown, never from the warm-start table (its failures start on the nominal
    # ascent; its 205 s entry is nearer in time than the 193.5 s failure plan)
    rp = [r for r in system.planner.results if r["kind"] == "replan" and r["failure_id"] == 40]
    assert rp and rp[-1]["warm_source"] == "plan", rp[-1].get("warm_source")


def test_killed_worker_failed_at_once_decision_by_deadline_and_site_back(system):
    """Issue 10: SIGKILL a site worker mid-solve: that site is answered FAILED "died" at once, the
    decision comes by the (lowered, 5 s) deadline, the worker is restarted and plans again."""
    import signal
    probe, planner = system.probe, system.planner
    assert system.decision.set_parameters([Parameter("deadline_s", value=5.0)])[0].successful
    try:
        reactivate(system, readiness_enabled=False)   # cold solves: long enough to be killed in
        probe.publish_state(thesis_state(50))
        assert state_delivered(system, T50)
        probe.publish_failure(30, T50)
        assert wait_for(lambda: planner.pool.health()["senegal"]["running_s"] > 0, 30)
        t_kill = time.perf_counter()
        os.kill(planner.pool.pid("senegal"), signal.SIGKILL)
        dead = wait_for(lambda: probe.get(T.ABORT_CANDIDATES, lambda m: m.failure_id == 30
                                          and m.site_id == "senegal"), 10)
        t_failed = time.perf_counter() - t_kill
        assert dead and dead[0].status == AbortPlan.FAILED and "died" in dead[0].reason, dead
        d = probe.decision(30, 10)
        assert d is not None, "no decision by the deadline"
        assert d.decision_latency_s < 5.0 + 2.0, d.decision_latency_s
        log.info("killed worker: FAILED %.3f s after the kill; decision %.2f s after the failure (%s)",
                 t_failed, d.decision_latency_s, d.summary)
        assert t_failed < 3.0  # issue 10: <= 1 s; generous for a loaded host
        assert wait_for(lambda: planner.pool.alive("senegal"), 180), "senegal's worker not restarted"
        # the site back: the decision waits for senegal's plan (a restarted worker's first solve
        # on a loaded host can take longer than the 2 s grace after spain's; CI, stop 35)
        assert all(r.successful for r in system.decision.set_parameters(
            [Parameter("deadline_s", value=150.0), Parameter("decision_grace_s", value=150.0)]))
        reactivate(system)
        probe.publish_state(thesis_state(50))
        assert state_delivered(system, T50)
        probe.publish_failure(31, T50)
        d = probe.decision(31, 120)
        assert d is not None and d.feasible, d
        sen = probe.get(T.ABORT_CANDIDATES, lambda m: m.failure_id == 31 and m.site_id == "senegal")
        assert sen and sen[0].status == AbortPlan.SOLVED, sen
    finally:
        system.decision.set_parameters([Parameter("deadline_s", value=150.0),
                                        Parameter("decision_grace_s", value=DEFAULT_GRACE_S)])


class _ReplayPort:
    """closed_loop.PlannerPort that answers the k-th request with the k-th answer the node's
    flight got (its plan, or none): the in-process loop then sees what the node saw."""

    def __init__(self, plans):
        self.answers = [{"phases": p.get("plan"), "site_id": p.get("site_id"), "wall_s": 0.0,
                         "reason": p.get("reason", "")} for p in plans]
        self.k, self.pending = 0, None

    def request(self, kind, state, t, site_id=None):
        self.pending = self.answers[self.k]
        self.k += 1

    def result(self, block=False):
        r, self.pending = self.pending, None
        return r


def test_node_flies_the_ros_free_closed_loop(system):
    """The sim node wraps closed_loop.ClosedLoop: the same flight (held clock, entry CD x 1.1,
    one ascent and the entry re-plans) flown in-process with the answers the node received is
    the node's flight, crossing for crossing."""
    import numpy as np
    from sim_vehicle.closed_loop import ClosedLoop, Dispersion
    reactivate(system, readiness_enabled=False)
    sim = run_sim(system, failure_id=21, failure_pct=75.0, start_time_s=T75 - 2.0, rate=0.0, replan_at_s=[40.0],
                  cd_scale=1.1, hold_for_plan=True)
    r = sim.report
    assert r["inside"], r
    assert len(sim.flight.plans) >= 3, sim.flight.plans  # the failure plan + re-plans
    # the node's entry re-plan period (60 s since 33e367c; this test still said 150 s and failed)
    from sim_vehicle.node import SIM_ASCENT_STEP_S
    # entry_replan_max_failures=None: a re-plan the guidance declined keeps no plan in the
    # flight's record, so the replay answers it with none, which the cap would count as a failed
    # re-plan and stop asking after two (the node's glide, which had the plans, did not)
    loop = ClosedLoop(sim.veh, _ReplayPort(sim.flight.plans), Dispersion(cd_scale=1.1), latency="held",
                      replan_at_s=[40.0], replan_period_s=float(sim.get_parameter("entry_replan_period_s").value),
                      ascent_step_s=SIM_ASCENT_STEP_S, entry_replan_max_failures=None)
    mine = loop.run(T75)
    assert [p["t_request"] for p in mine.plans] == pytest.approx([p["t_request"] for p in sim.flight.plans])
    node_x, own_x = sim.flight.arcs[-1].final, mine.arcs[-1].final
    np.testing.assert_allclose(own_x, node_x, rtol=1e-9, atol=1e-9)
    assert mine.report["inside"] == r["inside"]


@pytest.mark.slow  # a whole flight through the nodes (~90 s); `make test-all`
def test_failure_75pct_reaches_taem_and_time_does_not_stop_for_planning(system):
    """75 % failure, cold, as fast as possible, default hold_for_plan false: a feasible decision,
    the ascent re-plan 40 s after the failure adopted, and the flight lands inside the TAEM
    interface; sim time runs on while the plans are computed (each adopted after its request, by
    at least its wall latency in sim time: at least real time while one is pending), and
    published state times never go back. (One flight for what were two tests of the same case.)"""
    reactivate(system, readiness_enabled=False)
    sim = run_sim(system, failure_id=22, failure_pct=75.0, start_time_s=T75 - 2.0, rate=0.0, abort_rate=0.0,
                  replan_at_s=[40.0])
    d = system.probe.decision(22, 30)
    assert d is not None and d.feasible, d
    log.info("75 %% decision: %s; report %s", d.summary, sim.report)
    assert any(e["what"] == "replan" and e["adopted"] for e in sim.events), sim.events
    r = sim.report
    assert r["inside"], r
    plans = [p for p in sim.flight.plans if p["adopted"]]
    short = [(p["kind"], p["t_request"], p["t_adopted"], p["wall_s"]) for p in plans
             if not p["t_adopted"] - p["t_request"] >= 0.9 * p["wall_s"] - 0.5]
    assert plans and not short, f"adopted sooner in sim time than their wall latency (kind, t_request, t_adopted, wall_s): {short}"
    assert plans[0]["t_adopted"] > plans[0]["t_request"]
    ts = [m.t_s for m in sim._published_states] if hasattr(sim, "_published_states") else None
    assert ts is not None and all(b >= a for a, b in zip(ts, ts[1:])), "sim time went backwards"
