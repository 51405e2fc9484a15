"""Planner node (lifecycle): abort readiness during the nominal ascent, a plan to every site
on an engine failure, in-flight re-plans after the decision. No numerics of its own: the
planning runs in ``site_workers`` processes (one per site, each its own AbortPlanner).

Lifecycle:
  configure  declare/read parameters, resolve the sites (unknown ids are kept and answered
             with FAILED candidates), start the worker processes and wait until each built
             its NLP, create the publishers. Nothing expensive is left for failure time.
  activate   subscribe /vehicle/state, /vehicle/engine_failure, /abort/decision,
             /abort/replan_request.
  deactivate drop the subscriptions (workers stay up).  cleanup/shutdown: stop the workers.

Topics out: /abort/candidates (AbortPlan: one per site and failure; readiness plans with
failure_id 0 and from_readiness), /abort/readiness (SiteReachability), /abort/plan
(solved in-flight re-plans to the chosen site), /diagnostics (DiagnosticArray, 1 Hz wall:
per-site worker health, last solve, readiness age, watchdog kills). Every result leaves the
node from the worker pool's monitor thread (rclpy publishers are thread-safe); publishers are
lifecycle publishers (an inactive node publishes nothing). Every callback is guarded: an
exception is logged (and, for a failure, answered with FAILED candidates), never fatal.
"""
from __future__ import annotations

import functools

import math
import threading
import time

from rclpy.lifecycle import LifecycleNode, TransitionCallbackReturn

import tal_msgs_py as T
from tal_planner.ros import convert as C
from tal_planner.ros.failure_events import FailureIds
from tal_planner.ros.params import PLANNER_PARAMS, declare_all, install_validation, values
from tal_planner.ros.planner_background import BackgroundSolves
from tal_planner.ros.planner_diagnostics import Diagnostics
from tal_planner.ros.planner_failures import DRAIN_MAX, FailureHandling
from tal_planner.ros.planner_replans import Replans
from tal_planner.ros.runner import guarded
from tal_planner.ros.site_workers import SiteWorkerPool


class PlannerNode(BackgroundSolves, FailureHandling, Replans, Diagnostics, LifecycleNode):
    """The planner's lifecycle node: parameters, data files, the worker pool, its inputs
    (/vehicle/state, /vehicle/engine_failure, /abort/decision, /abort/replan_request) and its
    results. Its parts, each a module: background solves on the nominal ascent
    (`planner_background`), engine failures (`planner_failures`), in-flight re-plans
    (`planner_replans`), /diagnostics (`planner_diagnostics`)."""
    #: worker process entry point (None: site_worker_process.worker_main; tests put a stand-in here)
    worker_target = None
    #: arguments for the stand-in (its planner_kwargs)
    worker_kwargs: dict | None = None

    def __init__(self, node_name: str = "tal_planner", **kw):
        self.pool: SiteWorkerPool | None = None
        self.errors_caught = 0
        super().__init__(node_name, **kw)
        declare_all(self, PLANNER_PARAMS)
        install_validation(self, PLANNER_PARAMS, self._apply_param, refuse=self._refuse_param)
        self.p: dict = {}
        self.sites: dict = {}          # known: id -> Site
        self.unknown: dict = {}        # unknown id -> reason
        self._lock = threading.RLock()
        self.awaiting_state = None       # (failure msg, timer): a failure waiting for the states queued before it
        self._subs = []
        self._pub_cand = self._pub_ready = self._pub_plan = self._pub_callout = None
        self.latest_msg = None           # last VehicleState received (valid or not)
        self.latest_state = None         # its planner dict, or None if invalid
        self.latest_invalid = ""         # why the last state was rejected
        self.latest_nominal = None       # (msg, state) of the last valid nominal-ascent state
        self.failures: dict[int, dict] = {}
        self.replan_aero = (0.0, 0.0)  # (lift, drag) scales of the latest re-plan request
        self.replan_requests: set[tuple] = set()  # (failure_id, stamp ns) handled: latched re-deliveries ignored
        self.active_failure: int | None = None
        self.chosen_site: str | None = None
        # abort readiness, per site (a slow site never holds up the others' rounds): solves in
        # flight grouped by the state time they plan from (one SiteReachability per group)
        self.readiness_groups: dict[float, dict] = {}
        self.readiness_submitted: dict[str, float] = {}  # site -> state time of its latest readiness solve
        self.readiness_newest: dict[str, float] = {}     # site -> state time of its newest finished one
        self.readiness_reachable: dict[str, bool] = {}   # site -> its latest readiness verdict (plan or proof)
        self.readiness_verdicts: dict[str, tuple] = {}   # site -> (state time, reachable?, cost) of that verdict
        self.verdict_source: dict[str, str] = {}         # site -> "readiness" (a solve) or "table" (readiness_from_table)
        self.table = None                                # the warm-start table's entries (configure), for their verdicts
        self.callouts: list[dict] = []                   # {t_s, site_id, text} of this flight
        self.boundary_pending: dict[str, float] = {}     # site -> failure time of its bisection solve out
        self.boundary_log: list[dict] = []               # {site_id, t_s, status, solve_time_s} of each
        self.reach_pending: dict[str, float] = {}        # site -> state time of its reach-margin solve out
        self.reach_partial: dict[str, dict] = {}         # site -> {t, state, margins, limits, solve_time_s} being measured
        self.reach_tried: dict[str, float] = {}          # site -> state time of its latest one (any outcome)
        self.reach_log: list[dict] = []                  # {site_id, t_s, status, solve_time_s, margins, reason}
        self.capability = None                           # capability.CapabilityTracker (configure)
        self._pub_cap = None
        self._cap_t = -math.inf                          # state time of the last AbortCapability
        self.pending_replan: tuple | None = None
        self.last_replan_t = -math.inf
        self.readiness_log: list[dict] = []
        self.results: list[dict] = []    # every result published (for tests and the demo)
        self.published: dict[str, int] = {}
        self._bad_state_logged = 0.0
        self._active = False
        self.diagnostics_published = 0
        self._pub_diag = None
        self._diag_timer = None
        self.health_events: list[tuple] = []   # (wall, what, site, detail)
        self.last_solve: dict[str, dict] = {}   # site -> {kind, status, solve_time_s, wall}
        self.watchdog_kills = 0
        self.propagated: list[dict] = []       # failures planned from a propagated state
        self.ids = FailureIds()                # failure ids handled (kept across flights)
        self.flight_substitutions: list[str] = []  # this flight's failure-id substitutions (why)
        self._state_sub = None                 # the /vehicle/state subscription (drained at a failure)
        self._drained_t = -math.inf            # newest state time taken by a drain (older deliveries skipped)
        self.replan_answers: list[dict] = []   # re-plan requests refused (request, reason), for tests

    def _refuse_param(self, name, value) -> str:
        """'' or why a (valid) change cannot be applied now: the parameters read only at configure
        are refused while the node is configured, rather than accepted and ignored."""
        if name in ("worker_start_timeout_s", "warm_table", "sites_file", "vehicle_file") and self.pool is not None:
            return (f"{name} is read at configure (the worker processes are built with it): set it while "
                    f"unconfigured (cleanup first), then configure")
        return ""

    def _apply_param(self, name, value) -> None:
        """Accepted parameter change: live ones take effect now (read-only/configure ones later)."""
        with self._lock:
            if self.p and name in self.p and name not in ("sites", "taem_box_margin", "start_method",
                                                          "worker_start_timeout_s", "warm_table",
                                                          "sites_file", "vehicle_file"):
                self.p[name] = value
                if name == "solve_timeout_s" and self.pool is not None:
                    self.pool.solve_timeout_s = float(value)

    # ------------------------------------------------------------------ lifecycle
    def on_configure(self, state) -> TransitionCallbackReturn:
        from tal_planner.ros.data_files import DataFileError, find_site
        from tal_planner.vehicle.sites import get_site
        self.p = values(self, PLANNER_PARAMS)
        try:  # the data files checked whole before anything starts: a bad one fails the configure
            catalogue = self._load_data_files()
        except DataFileError as exc:
            self.get_logger().error(f"configure failed: {exc}")
            self.p = {}
            return TransitionCallbackReturn.FAILURE
        self.sites, self.unknown = {}, {}
        for sid in self.p["sites"]:
            try:
                s = find_site(catalogue, sid) if catalogue is not None else get_site(sid)
                self.sites[s.id] = s
            except ValueError as exc:
                self.unknown[sid] = str(exc)
                self.get_logger().error(f"parameter sites: {exc} (its candidates will be FAILED)")
        self.get_logger().info(f"configure: starting {len(self.sites)} planner worker process(es) "
                               f"({self.p['start_method']}): {', '.join(self.sites) or 'none'}")
        t = time.perf_counter()
        # the failure's state propagation (casadi, scipy and the nominal ascent: ~0.7 s to import
        # and load) here, not in the first failure's callback; no callback imports a module
        from tal_planner.onboard import propagate
        nominal = propagate.nominal(self.p["model"])
        self._propagate = functools.partial(propagate.propagate_three_engine, asc=nominal)
        from tal_planner.onboard.warm_table import NO_TABLE
        extra = {"sites_file": self.p["sites_file"]} if self.p["sites_file"] else {}
        self.pool = SiteWorkerPool(list(self.sites), self._on_result, start_method=self.p["start_method"],
                                   veh_path=self.p["vehicle_file"] or None,
                                   log=lambda m: self.get_logger().error(m), on_event=self._on_worker_event,
                                   solve_timeout_s=self.p["solve_timeout_s"], target=self.worker_target,
                                   planner_kwargs=self.worker_kwargs or {
                                       "model": self.p["model"], "limits": self.p["limits"] or None,
                                       "box_margin": float(self.p["taem_box_margin"]),
                                       "warm_table": None if self.p["warm_table"] in NO_TABLE else self.p["warm_table"],
                                       **extra})
        self.pool.start(self.p["worker_start_timeout_s"])
        for s, err in self.pool.errors.items():
            self.get_logger().error(f"worker for {s}: {err}")
        self.get_logger().info(f"configure: workers ready in {time.perf_counter() - t:.1f} s "
                               f"(build per site: " + ", ".join(f"{k} {v:.1f} s" for k, v in
                                                                self.pool.build_times.items()) + ")")
        self._pub_cand = self.create_lifecycle_publisher(*_pubargs(T.ABORT_CANDIDATES))
        self._pub_ready = self.create_lifecycle_publisher(*_pubargs(T.ABORT_READINESS))
        self._pub_plan = self.create_lifecycle_publisher(*_pubargs(T.ABORT_PLAN))
        self._pub_cap = self.create_lifecycle_publisher(*_pubargs(T.ABORT_CAPABILITY))
        self.capability = self._make_capability()
        from std_msgs.msg import String
        self._pub_callout = self.create_lifecycle_publisher(String, C.CALLOUTS, T.qos_profile("events"))
        self._make_diagnostics()
        return TransitionCallbackReturn.SUCCESS

    def _load_data_files(self):
        """The sites_file's catalogue (None: the shipped one) after checking it and the vehicle_file
        (``data_files``); DataFileError, one line naming the file and the fault, for a bad one."""
        from tal_planner.ros.data_files import check_vehicle_file, load_sites_file
        catalogue = load_sites_file(self.p["sites_file"]) if self.p["sites_file"] else None
        if self.p["vehicle_file"]:
            check_vehicle_file(self.p["vehicle_file"], self.p["model"])
        if catalogue is not None:
            self.get_logger().info(f"configure: sites from {self.p['sites_file']} ({len(catalogue)} in it)")
        if self.p["vehicle_file"]:
            self.get_logger().info(f"configure: vehicle from {self.p['vehicle_file']}")
        return catalogue

    def on_activate(self, state) -> TransitionCallbackReturn:
        from tal_msgs.msg import AbortDecision, EngineFailure, ReplanRequest, VehicleState
        # best effort (REP 2003 sensor data): matches a reliable publisher and a best-effort one
        self._state_sub = self.create_subscription(VehicleState, T.VEHICLE_STATE, self._on_state,
                                                   T.qos_profile("state_sub"))
        self._subs = [
            self._state_sub,
            self.create_subscription(EngineFailure, T.ENGINE_FAILURE, self._on_failure,
                                     T.qos_for_topic(T.ENGINE_FAILURE)),
            self.create_subscription(AbortDecision, T.ABORT_DECISION, self._on_decision,
                                     T.qos_for_topic(T.ABORT_DECISION)),
            self.create_subscription(ReplanRequest, C.REPLAN_REQUEST, self._on_replan_request,
                                     T.qos_profile("events")),
        ]
        # a new activation is a new flight: forget the abort in progress (handled failure ids are
        # kept, so transient_local re-deliveries of old failures stay duplicates)
        with self._lock:
            self.active_failure, self.chosen_site = None, None
            self._drop_readiness()
            self.readiness_newest.clear()
            self.readiness_reachable.clear()
            self.readiness_verdicts.clear()
            self.verdict_source.clear()
            self.callouts.clear()
            self.boundary_log.clear()
            self.reach_log.clear()
            self.reach_tried.clear()
            self._cap_t = -math.inf
            if self.capability is not None:
                self.capability.reset()
            self.last_replan_t = -math.inf
            self.latest_msg = self.latest_state = self.latest_nominal = None
            self.pending_replan = None
            self._stop_awaiting_state()
            self._drained_t = -math.inf
            self.flight_substitutions.clear()
            self.p = values(self, PLANNER_PARAMS) | {"sites": self.p.get("sites", [])}
            if self.pool is not None:  # flight isolation: no warm start from the previous flight
                self.pool.reset_memory()
            self._active = True
        self.get_logger().info("active")
        ret = super().on_activate(state)
        with self._lock:  # the prediction, for subscribers before the first readiness round
            self._publish_capability(0.0)
        return ret

    def _answer_outstanding(self, why: str) -> None:
        """Leaving the active state: every request still out gets its answer now, while the
        publishers are still active (the decision node also learns it from the transition event):
        the active failure's sites not answered yet (their solves stopped), a failure waiting for
        its states, a re-plan waiting for its state."""
        if not self._active:
            return
        fid = self.active_failure
        rec = self.failures.get(fid) if fid is not None else None
        if rec is not None and not self.chosen_site:
            self._cancel_release_timer(rec)
            out = [s for s in list(rec.get("submitted", [])) + list(rec.get("waiting", {})) if s not in rec["answered"]]
            rec.get("waiting", {}).clear()
            for s in out:
                if self.pool is not None:
                    self.pool.cancel(s, fid)
                rec["answered"][s] = (False, math.nan)
                self._publish_result(C.failed_result(s, f"not planned: {why}", failure_id=fid,
                                                     site_name=self.sites[s].name, weights=self.p["weights"]))
        if self.awaiting_state is not None:
            f, _timer, wfid, _note = self.awaiting_state
            self._stop_awaiting_state()
            for s in list(self.sites) + list(self.unknown):
                self._publish_result(C.failed_result(s, f"not planned: {why}", failure_id=wfid,
                                                     weights=self.p["weights"]))
        if self.pending_replan is not None:
            rfid, t_req = self.pending_replan
            self.pending_replan = None
            self._refuse_replan(rfid, t_req, why)

    def on_deactivate(self, state) -> TransitionCallbackReturn:
        with self._lock:
            self._answer_outstanding("the planner was deactivated")
            self._active = False
        for s in self._subs:
            self.destroy_subscription(s)
        self._subs, self._state_sub = [], None
        return super().on_deactivate(state)

    def on_cleanup(self, state) -> TransitionCallbackReturn:
        with self._lock:
            self._active = False
        self._stop_pool()
        for p in (self._pub_cand, self._pub_ready, self._pub_plan, self._pub_callout):
            if p is not None:
                self.destroy_lifecycle_publisher(p) if hasattr(self, "destroy_lifecycle_publisher") \
                    else self.destroy_publisher(p)
        self._pub_cand = self._pub_ready = self._pub_plan = self._pub_callout = None
        if self._diag_timer is not None:
            self.destroy_timer(self._diag_timer)
            self._diag_timer = None
        if self._pub_diag is not None:
            self.destroy_publisher(self._pub_diag)
            self._pub_diag = None
        return TransitionCallbackReturn.SUCCESS

    def on_shutdown(self, state) -> TransitionCallbackReturn:
        with self._lock:
            self._answer_outstanding("the planner is shutting down")
            self._active = False
        self._stop_pool()
        return TransitionCallbackReturn.SUCCESS

    def _stop_pool(self):
        if self.pool is not None:
            self.pool.stop()
            self.pool = None

    def destroy_node(self):
        self._stop_pool()
        return super().destroy_node()

    # ------------------------------------------------------------------ inputs
    def _take_state(self, msg) -> bool:
        """Take a VehicleState as the latest (valid or not); False if it is not (invalid, or older
        than a state a drain already took: the executor delivering what it took before the drain)."""
        if math.isfinite(msg.t_s) and msg.t_s < self._drained_t:
            return False
        self.latest_msg = msg
        try:
            self.latest_state = C.state_from_msg(msg)
            self.latest_invalid = ""
            if msg.flight_phase == 0:
                self.latest_nominal = (msg, self.latest_state)
            return True
        except ValueError as exc:
            self.latest_state = None
            self.latest_invalid = str(exc)
            now = time.monotonic()
            if now - self._bad_state_logged > 5.0:
                self._bad_state_logged = now
                self.get_logger().warning(f"rejected vehicle state at t={msg.t_s}: {exc}")
            return False

    def _drain_states(self) -> int:
        """Take the states queued in the state subscription now, ahead of the executor (a failure
        must not wait for the executor to get to them, nor be planned from an older one)."""
        sub = self._state_sub
        n = 0
        if sub is None:
            return 0
        try:
            while n < DRAIN_MAX:
                with sub.handle:
                    got = sub.handle.take_message(sub.msg_type, sub.raw)
                if got is None:
                    break
                n += 1
                msg = got[0]
                self._take_state(msg)
                if math.isfinite(msg.t_s):
                    self._drained_t = max(self._drained_t, float(msg.t_s))
        except Exception as exc:  # noqa: BLE001 - a destroyed subscription (deactivated meanwhile)
            self.get_logger().info(f"state drain stopped: {exc!r}")
        return n

    @guarded
    def _on_state(self, msg) -> None:
        with self._lock:
            if not self._take_state(msg):
                return
            st = self.latest_state
            if self.awaiting_state is not None:
                f, _timer, wfid, wnote = self.awaiting_state
                if msg.flight_phase != 0 or float(f.t_failure_s) - st["t0"] <= self.p["max_state_age_s"]:
                    # fresh enough now, or the ascent's states are over (the abort's): decide on it
                    self._stop_awaiting_state()
                    self._handle_failure(f, wfid, wnote, waited=True)
                    return
            if self.pending_replan is not None and st["t0"] >= self.pending_replan[1] - 1e-6:
                fid, _ = self.pending_replan
                self.pending_replan = None
                self._start_replan(fid, "requested")
                return
            if msg.flight_phase == 0 and self.active_failure is None:
                self._readiness_from_table(st)
                self._maybe_readiness(st)
                self._maybe_boundary()
            elif msg.flight_phase in (msg.ABORT_ASCENT, msg.ENTRY) and self.p.get("replan_period_s", 0) > 0:
                if st["t0"] - self.last_replan_t >= self.p["replan_period_s"]:
                    self._start_replan(self.active_failure, "periodic")

    # ------------------------------------------------------------------ results (reader thread)
    @guarded
    def _on_result(self, res: dict) -> None:
        with self._lock:
            self.last_solve[res.get("site_id", "")] = {"kind": res.get("kind"), "status": res.get("status"),
                                                        "solve_time_s": res.get("solve_time_s", math.nan),
                                                        "wall": time.perf_counter()}
            if res["kind"] == "boundary":
                self._on_boundary_result(res)
                return
            if res["kind"] == "reach":
                self._on_reach_result(res)
                return
            if res["kind"] == "readiness":
                r = self.readiness_groups.get(res["t0"])
                if r is None or res["site_id"] not in r["pending"]:
                    # (the worker keeps a plan or a proof as its warm start; a pre-empted solve is gone)
                    what = ("kept by the worker as a warm start" if res["status"] in ("solved", "infeasible")
                            else f"{res['status']}: {str(res.get('reason', ''))[:100]}")
                    self.get_logger().info(f"readiness result for {res['site_id']} at t={res['t0']:.1f} s "
                                           f"arrived after its round was dropped (a failure or a new flight); {what}")
                    return
                r["results"][res["site_id"]] = res
                r["pending"].discard(res["site_id"])
                if res["status"] in ("solved", "infeasible"):  # a plan or a proof, not a killed or failed solve
                    self.readiness_newest[res["site_id"]] = max(res["t0"], self.readiness_newest.get(res["site_id"], -math.inf))
                    if res["t0"] >= self.readiness_verdicts.get(res["site_id"], (-math.inf,))[0]:
                        self.readiness_verdicts[res["site_id"]] = (
                            float(res["t0"]), res["status"] == "solved",
                            float(res.get("score_total", math.nan)) if res["status"] == "solved" else math.nan)
                        self.verdict_source[res["site_id"]] = "readiness"
                    self._callout(res["site_id"], res["status"] == "solved", res["t0"])
                    if self.capability is not None:
                        self.capability.observe(res["site_id"], res["t0"], res["status"] == "solved",
                                                cost=res.get("score_total", math.nan), miss=res.get("reach_miss"),
                                                binding=res.get("binding", ""))
                self._publish_result(res)
                if not r["pending"]:
                    self._finish_readiness(r)
                self._maybe_boundary()
                return
            self._publish_result(res)
            if res["kind"] == "failure":
                rec = self.failures.get(int(res.get("failure_id", 0)))
                if rec is not None and res["site_id"] in rec["submitted"]:
                    rec["answered"][res["site_id"]] = (res["status"] == "solved", float(res.get("score_total", math.nan)))
                    self._release_deferred(int(res["failure_id"]))

    def _count(self, topic: str) -> None:
        self.published[topic] = self.published.get(topic, 0) + 1

    def _publish_result(self, res: dict) -> None:
        if self._pub_cand is None or not self._active:
            return
        kind = res["kind"]
        msg = C.result_to_plan_msg(res, C.now_stamp(self), from_readiness=(kind == "readiness"))
        self.results.append(res)
        if kind == "replan" and res["status"] == "solved":
            self._pub_plan.publish(msg)
            self._count(T.ABORT_PLAN)
        else:
            self._pub_cand.publish(msg)
            self._count(T.ABORT_CANDIDATES)
        if kind != "readiness":
            self.get_logger().info(
                f"{kind} plan, failure {res['failure_id']} -> {res['site_id']}: {res['status']}"
                + (f", cost {res['score_total']:.4f}" if res["status"] == "solved" else f" ({res['reason'][:160]})")
                + f", {res['solve_time_s']:.1f} s, warm start: {res.get('warm_source', 'none')}")


def _pubargs(topic: str):
    from tal_planner.ros.recorder import get_message_class
    return get_message_class(T.TOPIC_TYPES[topic]), topic, T.qos_for_topic(topic)


def main(args=None) -> int:
    """`tal-planner-node [--ros-args ...]` (or `python -m tal_planner.ros.planner_node`): this node alone in
    its own process (`runner.run_node`: autostart, lifecycle services, SIGINT/SIGTERM exit 0). `--help`: the
    parameters, without starting ROS or building anything."""
    from tal_planner.ros.params import print_help_if_requested
    if print_help_if_requested(args, "tal-planner-node", "The TAL planner (lifecycle node): abort readiness during the "
                               "nominal ascent, a plan to every candidate site on an engine failure (one worker "
                               "process per site), in-flight re-plans after the decision.", PLANNER_PARAMS, "tal_planner"):
        return 0
    from tal_planner.ros.runner import run_node
    return run_node(PlannerNode, args=args, lifecycle=True, multi_threaded=True)


if __name__ == "__main__":
    import sys
    sys.exit(main())
