"""Decision node (lifecycle): collects the candidates of a failure, chooses the
lowest-cost feasible (SOLVED) plan, publishes it on /abort/plan and an AbortDecision on
/abort/decision listing every candidate.

The decision is made when every expected site (parameter ``sites``) has answered or at the
wall-clock ``deadline_s`` after the failure (or its first candidate), whichever comes
first; and (``tal_planner.onboard.decision_rule``, unless ``wait_for_unreachable``) as soon as a
feasible candidate is in and every site still missing was found unreachable by the latest
readiness round (/abort/readiness, at most ``readiness_max_age_s`` before the failure) or whose
TAL window in the latest abort capability (/abort/capability) does not hold the failure time, or
``decision_grace_s`` after the first feasible candidate: proving a site infeasible takes
13-20 s late in the ascent. At the deadline, missing sites are listed as TIMEOUT; if no candidate is feasible
and ``readiness_fallback`` is on, the best *fresh* readiness plan of this flight (failure_id
0 on /abort/candidates; its state at most ``readiness_max_age_s`` before the failure and
within ``readiness_max_distance_m`` of the vehicle state at the failure) is chosen, marked
from_readiness + deadline_fallback, with its age in ``reason`` and the summary. With no
feasible site the decision says so (feasible=false, chosen_site_id "", summary with the
reason). Candidates that arrive after the decision are logged and ignored (in-flight
re-plans go to /abort/plan).

Robustness: every candidate is validated before it counts (``check_candidate``: a known site,
a known status, for SOLVED phases that form a plan, matching boundary times and a finite
non-negative cost); a rejected one is logged with its reason and never chosen. Every callback
and the deadline thread are guarded (an exception is logged and, for a failure in progress,
answered with a "no feasible site" decision); log severity is chosen per call site. An
activation is a new flight: pending failures and readiness plans are dropped, and latched
re-deliveries of earlier flights' messages (same stamp) are ignored. Publishers are lifecycle
publishers. /diagnostics (1 Hz wall): readiness age, last decision and latency, deadline misses,
rejected candidates.
"""
from __future__ import annotations

import math
import threading
import time
import traceback

from rclpy.lifecycle import LifecycleNode, TransitionCallbackReturn

import tal_msgs_py as T
from tal_planner.onboard.decision_rule import decide_now
from tal_planner.ros import convert as C
from tal_planner.ros.decision_context import PLANNER_CONFIRM_S, DecisionContext
from tal_planner.ros.decision_output import DecisionOutput
from tal_planner.ros.failure_events import FailureIds, msg_key
from tal_planner.ros.runner import DIAGNOSTICS, guarded
from tal_planner.ros.params import DECISION_PARAMS, declare_all, install_validation, values

def check_candidate(msg, sites) -> str:
    """'' if an AbortPlan may count as a candidate (of a site in ``sites``), else why not."""
    sid = msg.site_id
    if not sid:
        return "empty site_id"
    if sid not in sites:
        return f"site {sid!r} is not one of the decision's sites {list(sites)}"
    if msg.status not in T.PLAN_STATUS_NAMES:
        return f"unknown status {msg.status}"
    if msg.status != msg.SOLVED:
        return ""
    if not msg.phases:
        return "SOLVED without phases"
    try:
        C.plan_msg_to_phases(msg)
    except Exception as exc:  # noqa: BLE001 - any malformed content
        return f"SOLVED with malformed phases: {exc}"
    if len(msg.phase_boundary_times_s) != len(msg.phases) + 1:
        return (f"SOLVED with {len(msg.phase_boundary_times_s)} phase boundary times for "
                f"{len(msg.phases)} phases")
    tb = list(msg.phase_boundary_times_s)
    if not all(math.isfinite(t) for t in tb) or any(b < a for a, b in zip(tb, tb[1:])):
        return f"SOLVED with bad phase boundary times {tb}"
    if not math.isfinite(msg.score_total) or msg.score_total < 0:
        return f"SOLVED with cost {msg.score_total!r} (not a finite non-negative score)"
    return ""


class DecisionNode(DecisionContext, DecisionOutput, LifecycleNode):
    """The decision's lifecycle node: parameters, the failures and their candidates, the rule
    and the deadline thread. Its parts, each a module: what it knows beside the candidates
    (`decision_context`: readiness, capability, the planner's state) and the decision's message
    and publications (`decision_output`)."""
    def __init__(self, node_name: str = "tal_decision", **kw):
        self.errors_caught = 0
        super().__init__(node_name, **kw)
        declare_all(self, DECISION_PARAMS)
        self.p: dict = {}
        install_validation(self, DECISION_PARAMS, self._apply_param)
        self._lock = threading.RLock()
        self._subs = []
        self._pub_plan = self._pub_dec = self._pub_diag = self._pub_prov = None
        self.provisional: dict[int, dict] = {}    # failure_id -> the provisional plan published (site, age, ...)
        self.flight_failures: list[int] = []      # failure ids of this flight (activation), in order
        self._diag_timer = None
        self.pending: dict[int, dict] = {}
        self.decided: dict[int, object] = {}     # failure_id -> AbortDecision (kept across flights)
        self.readiness_plans: dict[str, object] = {}
        # site -> (t0 of its latest readiness verdict, SOLVED?, its cost: NaN for a proof)
        self.readiness_verdicts: dict[str, tuple] = {}
        self.capability: dict[str, dict] = {}  # site -> its window from the latest AbortCapability (+ "t_s")
        self.rejected: list[tuple[str, str]] = []  # (site_id, reason) of rejected candidates
        self._seen: set[tuple] = set()            # (topic, failure_id, site_id, stamp ns) of every flight
        self.states: list = []                    # recent VehicleState (t_s, r, theta, phi, v)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.published: dict[str, int] = {}
        self.deadline_misses = 0
        self.last_decision = None
        self._active = False
        self.diagnostics_published = 0
        self.ids = FailureIds()                   # failure ids handled (kept across flights)
        self.flight_substitutions: list[str] = []  # this flight's failure-id substitutions (why)
        self._wake = threading.Event()            # the deadline thread: a new due time
        self._planner_sub = None
        self.planner_state = ""                   # the planner's lifecycle state by its transition events ('' unknown)
        self.planner_events: list[tuple] = []     # (wall, start label, goal label)
        self._planner_left: float | None = None   # wall time it left the active state (None: active/unknown)

    def _apply_param(self, name, value) -> None:
        """Every parameter applies when set: the decision rule's at its next evaluation, deadline_s
        to the failures received after the change (each keeps the deadline it came in with),
        planner_node by subscribing the new planner's transition events at once."""
        with self._lock:
            if self.p and name in self.p:
                self.p[name] = value
        if name == "planner_node" and self._active:
            self._subscribe_planner_events(value)
        self._wake.set()

    def on_configure(self, state) -> TransitionCallbackReturn:
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.clock import Clock, ClockType
        from tal_msgs.msg import AbortDecision, AbortPlan
        self.p = values(self, DECISION_PARAMS)
        self._pub_plan = self.create_lifecycle_publisher(AbortPlan, T.ABORT_PLAN, T.qos_for_topic(T.ABORT_PLAN))
        self._pub_prov = self.create_lifecycle_publisher(AbortPlan, C.PROVISIONAL_PLAN, T.qos_for_topic(T.ABORT_PLAN))
        self._pub_dec = self.create_lifecycle_publisher(AbortDecision, T.ABORT_DECISION,
                                                        T.qos_for_topic(T.ABORT_DECISION))
        self._pub_diag = self.create_publisher(DiagnosticArray, DIAGNOSTICS, 10)
        self._diag_timer = self.create_timer(1.0, self._publish_diagnostics,
                                             clock=Clock(clock_type=ClockType.STEADY_TIME))
        self.get_logger().info(f"configure: sites {self.p['sites']}, deadline {self.p['deadline_s']} s")
        return TransitionCallbackReturn.SUCCESS

    def on_activate(self, state) -> TransitionCallbackReturn:
        from tal_msgs.msg import AbortCapability, AbortPlan, EngineFailure, SiteReachability, VehicleState
        with self._lock:  # a new flight
            self.pending.clear()
            self.readiness_plans.clear()
            self.readiness_verdicts.clear()
            self.capability.clear()
            self.flight_failures.clear()
            self.states.clear()
            self.p = values(self, DECISION_PARAMS)
            self._active = True
        self._subs = [
            self.create_subscription(AbortPlan, T.ABORT_CANDIDATES, self._on_candidate,
                                     T.qos_for_topic(T.ABORT_CANDIDATES)),
            self.create_subscription(EngineFailure, T.ENGINE_FAILURE, self._on_failure,
                                     T.qos_for_topic(T.ENGINE_FAILURE)),
            self.create_subscription(VehicleState, T.VEHICLE_STATE, self._on_state,
                                     T.qos_profile("state_sub")),  # best effort: any state publisher
            self.create_subscription(SiteReachability, T.ABORT_READINESS, self._on_readiness,
                                     T.qos_for_topic(T.ABORT_READINESS)),
            self.create_subscription(AbortCapability, T.ABORT_CAPABILITY, self._on_capability,
                                     T.qos_for_topic(T.ABORT_CAPABILITY)),
        ]
        with self._lock:
            self.flight_substitutions.clear()
        self._subscribe_planner_events(self.p["planner_node"])
        self._stop.clear()
        self._wake.clear()
        self._thread = threading.Thread(target=self._deadline_loop, name="tal-decision-deadline", daemon=True)
        self._thread.start()
        return super().on_activate(state)

    def _stop_deadline_thread(self) -> None:
        self._stop.set()
        self._wake.set()

    def on_deactivate(self, state) -> TransitionCallbackReturn:
        self._stop_deadline_thread()
        with self._lock:
            self._active = False
        for s in self._subs + ([self._planner_sub] if self._planner_sub is not None else []):
            self.destroy_subscription(s)
        self._subs, self._planner_sub = [], None
        return super().on_deactivate(state)

    def on_cleanup(self, state) -> TransitionCallbackReturn:
        self._stop_deadline_thread()
        if self._diag_timer is not None:
            self.destroy_timer(self._diag_timer)
            self._diag_timer = None
        return TransitionCallbackReturn.SUCCESS

    def on_shutdown(self, state) -> TransitionCallbackReturn:
        self._stop_deadline_thread()
        return TransitionCallbackReturn.SUCCESS

    # ------------------------------------------------------------------ inputs
    def _entry(self, fid: int) -> dict:
        e = self.pending.get(fid)
        if e is None:
            # the deadline in force when the failure (or its first candidate) came in
            e = {"wall": time.perf_counter(), "t_failure": math.nan, "candidates": {}, "rejected": [],
                 "deadline_s": float(self.p["deadline_s"])}
            self.pending[fid] = e
            self._wake.set()
        return e

    def _latched(self, topic: str, msg, key) -> bool:
        """True for a re-delivery (same topic, ids and stamp) of a message already handled in this
        or an earlier flight (transient_local after a re-activation)."""
        k = (topic, *key, T.time_to_ns(msg.header.stamp))
        if k in self._seen:
            return True
        self._seen.add(k)
        return False

    @guarded
    def _on_failure(self, msg) -> None:
        w0 = time.perf_counter()
        with self._lock:
            fid, note = self.ids.resolve(msg.failure_id, msg_key(msg))
            if fid is None:
                self.get_logger().info(f"engine failure: {note}; ignored")
                return
            if note:  # never dropped: planned and decided under a fresh id that the answer names
                self.flight_substitutions.append(note)
                self.get_logger().error(f"ENGINE FAILURE with a bad id: {note}")
            if fid in self.decided:  # decided from its candidates before its event came in
                return
            e = self._entry(fid)
            e["t_failure"] = float(msg.t_failure_s)
            e["engine"] = int(msg.engine)
            if note:
                e["id_note"] = note
            earlier = self._abort_in_progress(fid)
            self.flight_failures.append(fid)
            if earlier:
                # a second engine failure during the abort of the first: outside the model (one-engine
                # aborts are not planned); the first failure's plan stands, and the answer says so
                e["second_of"] = earlier[0]
                if not self._blocked(e):
                    self._decide(fid, deadline=False)
                return
            if self.p["provisional_plan"]:
                self._publish_provisional(fid, e, w0)
            inactive = self.planner_inactive()
            if inactive:
                self._decide(fid, deadline=True, cause=inactive)
                return
            self._maybe_decide(fid)
            self._wake.set()

    def _abort_in_progress(self, fid: int) -> list:
        """The failures of this flight, other than fid, whose abort is in progress: still being
        decided, or decided with a plan (after a failure with no feasible site nothing is flown,
        and the planner plans the next failure as its own)."""
        return [f for f in self.flight_failures if f != fid
                and (f in self.pending or (f in self.decided and self.decided[f].feasible))]

    def _blocked(self, e: dict) -> bool:
        """A second failure waits for the decision of the failure whose abort is in progress."""
        return e.get("second_of") is not None and e["second_of"] in self.pending

    @guarded
    def _on_candidate(self, msg) -> None:
        with self._lock:
            fid = int(msg.failure_id)
            t0 = msg.phase_boundary_times_s[0] if len(msg.phase_boundary_times_s) else math.nan
            if self._latched("candidate", msg, (fid, msg.site_id, msg.status, repr(msg.score_total),
                                                repr(msg.solve_time_s), msg.iterations, repr(t0), msg.reason)):
                return
            why = check_candidate(msg, self.p["sites"])
            if fid == 0:  # readiness plan
                if why:
                    self._reject(None, msg, why)
                    return
                if msg.status == msg.SOLVED:
                    self.readiness_plans[msg.site_id] = msg
                return
            if fid in self.decided:
                self.get_logger().info(f"candidate {msg.site_id} for failure {fid} after the decision: ignored")
                return
            e = self._entry(fid)
            earlier = self._abort_in_progress(fid) if fid not in self.flight_failures else []
            if earlier and e.get("second_of") is None:
                # the candidates of a failure whose event is not in yet, while another failure's
                # abort is in progress: a second failure (its event may come in after its answers)
                e["second_of"] = earlier[0]
            if why:
                self._reject(e, msg, why)
                return
            e["candidates"][msg.site_id] = msg
            if msg.status == msg.SOLVED and "first_feasible" not in e:
                e["first_feasible"] = time.perf_counter()
            self._maybe_decide(fid)

    def _maybe_decide(self, fid: int) -> None:
        e = self.pending.get(fid)
        if e is None or self._blocked(e):
            return
        if e.get("second_of") is not None:
            self._decide(fid, deadline=False)
            return
        answered = {s: m.status == m.SOLVED for s, m in e["candidates"].items()}
        unreachable = self.unreachable(e["t_failure"])
        closed = self.window_closed(e["t_failure"])
        dear = self.dearer(e)
        since = time.perf_counter() - e["first_feasible"] if "first_feasible" in e else None
        if decide_now(self.p["sites"], answered, unreachable | set(closed) | set(dear), since, self.p["decision_grace_s"]):
            missing = sorted(set(self.p["sites"]) - set(answered))
            e["not_waited_for"] = {s: ("unreachable at the latest readiness round, and a feasible plan was in"
                                       if s in unreachable else
                                       f"{closed[s]}, and a feasible plan was in" if s in closed else
                                       dear[s] if s in dear else
                                       f"a feasible plan was in for {self.p['decision_grace_s']:.1f} s (decision_grace_s)")
                                   for s in missing}
            self._decide(fid, deadline=False)

    def _reject(self, e, msg, why: str) -> None:
        self.rejected.append((msg.site_id, why))
        if e is not None:
            e["rejected"].append(f"{msg.site_id or '?'}: {why}")
        self.get_logger().warning(f"candidate {msg.site_id!r} (failure {msg.failure_id}) rejected: {why}")

    def _deadline_loop(self) -> None:
        """Sleeps until the next due time (a deadline, or the grace after a feasible plan), woken
        early by a new failure or a parameter change: decisions on time to a millisecond, not
        to the period of a polling loop."""
        while not self._stop.is_set():
            wait_s = 1.0
            try:
                with self._lock:
                    now = time.perf_counter()
                    gone = self.planner_inactive()
                    if self._planner_left is not None and not gone:
                        wait_s = min(wait_s, self._planner_left + PLANNER_CONFIRM_S - now + 1e-3)
                    for fid, e in list(self.pending.items()):
                        if fid not in self.pending or self._blocked(e):
                            continue
                        if gone:  # no candidate will come: decided now, as at the deadline
                            if not e.get("gone_logged"):
                                self.get_logger().error(f"{gone}: deciding failure {fid} now")
                            self._decide(fid, deadline=True, cause=gone)
                            continue
                        due = e["wall"] + e.get("deadline_s", self.p["deadline_s"])
                        if now >= due:
                            self._decide(fid, deadline=True)
                            continue
                        wait_s = min(wait_s, due - now)
                        if "first_feasible" in e:  # the grace after the first feasible plan
                            grace_due = e["first_feasible"] + self.p["decision_grace_s"]
                            if now >= grace_due:
                                self._maybe_decide(fid)
                            else:
                                wait_s = min(wait_s, grace_due - now)
            except Exception as exc:  # noqa: BLE001 - the deadline thread never dies
                self.errors_caught += 1
                self.get_logger().error(f"deadline loop: {exc!r}\n{traceback.format_exc(limit=6)}")
            self._wake.wait(max(0.0, wait_s))
            self._wake.clear()


def main(args=None) -> int:
    """`tal-decision-node [--ros-args ...]` (or `python -m tal_planner.ros.decision_node`): this node alone in
    its own process (`runner.run_node`: autostart, lifecycle services, SIGINT/SIGTERM exit 0). `--help`: the
    parameters, without starting ROS."""
    from tal_planner.ros.params import print_help_if_requested
    if print_help_if_requested(args, "tal-decision-node", "The TAL decision node (lifecycle): picks the cheapest feasible "
                               "site from the planner's candidates by the deadline, publishes the decision, the "
                               "chosen plan and the provisional plan at the failure instant.", DECISION_PARAMS, "tal_decision"):
        return 0
    from tal_planner.ros.runner import run_node
    return run_node(DecisionNode, args=args, lifecycle=True, multi_threaded=False)


if __name__ == "__main__":
    import sys
    sys.exit(main())
