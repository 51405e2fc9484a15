"""What the decision node knows beside the candidates (a part of `DecisionNode`): the vehicle's
latest state, this flight's readiness plans and verdicts (/abort/readiness, /abort/candidates
failure_id 0), the abort capability's TAL windows (/abort/capability), the planner's lifecycle
state by its transition events, and what they say at a failure: the sites not to wait for
(`decision_rule`), the fresh readiness plans (the provisional plan, the deadline fallback).

A mixin: its methods run on the node, under the node's lock, with the node's state (declared
in `DecisionNode.__init__`).
"""
from __future__ import annotations

import copy
import math
import time
from tal_planner.onboard.decision_rule import dearer, fresh_plans
from tal_planner.ros import convert as C
from tal_planner.ros.runner import guarded

__all__ = ["DecisionContext", "plan_start_state", "PLANNER_CONFIRM_S", "PRIMARY_STATE_ACTIVE"]

PRIMARY_STATE_ACTIVE = 3  # lifecycle_msgs/msg/State
# the planner's leaving the active state is acted on once it has held this long (wall): the
# transition events come over DDS apart from the failures, and a re-activation's events
# (deactivate, activate: four events within milliseconds) arriving late would otherwise decide
# a failure of the new activation as if the planner were gone
PLANNER_CONFIRM_S = 0.15


def plan_start_state(msg) -> dict:
    """{t, r, theta, phi, v} at the first node of a plan's first phase."""
    ph = C.plan_msg_to_phases(msg)
    first = next(iter(ph.values()))
    x = {n: float(v) for n, v in zip(first.states, first.x[0])}
    return {"t": float(first.t[0]), **{k: x[k] for k in ("r", "theta", "phi", "v") if k in x}}


class DecisionContext:
    """Readiness, capability and planner-state inputs of `DecisionNode`, and what they imply."""

    def _subscribe_planner_events(self, planner_node: str) -> None:
        """The planner's lifecycle transition events (``/<planner_node>/transition_event``): a
        planner that leaves the active state answers no more candidates, and the failures
        waiting for them are decided at once (`_on_planner_transition`)."""
        from lifecycle_msgs.msg import TransitionEvent
        from rclpy.qos import QoSProfile
        if self._planner_sub is not None:
            self.destroy_subscription(self._planner_sub)
            self._planner_sub = None
        name = str(planner_node).strip()
        with self._lock:
            self.planner_state, self._planner_left = "", None
        if not name:
            return
        # a relative name is the planner's node in this node's namespace (<ns>/<name>/transition_event)
        topic = name.rstrip("/") + "/transition_event"
        self._planner_sub = self.create_subscription(TransitionEvent, topic, self._on_planner_transition,
                                                     QoSProfile(depth=10))

    @guarded
    def _on_state(self, msg) -> None:
        vals = (msg.t_s, msg.r_m, msg.theta_rad, msg.phi_rad, msg.v_mps)
        if not all(math.isfinite(v) for v in vals):
            return
        with self._lock:
            self.states.append(vals)
            if len(self.states) > 200:
                del self.states[:100]

    @guarded
    def _on_readiness(self, msg) -> None:
        """A readiness round's verdicts (SiteReachability): kept per site with the round's time."""
        t = float(msg.t_s)
        if not math.isfinite(t) or len(msg.site_ids) != len(msg.reachable):
            self.get_logger().warning(f"malformed readiness verdicts at t={msg.t_s}: ignored")
            return
        with self._lock:
            if self._latched("readiness", msg, (repr(t), msg.source)):  # (a solve and the table can share t)
                return
            reasons = list(msg.reason) + [""] * (len(msg.site_ids) - len(msg.reason))
            costs = list(msg.cost) + [math.nan] * (len(msg.site_ids) - len(msg.cost))
            for sid, ok, why, c in zip(msg.site_ids, msg.reachable, reasons, costs):
                # a verdict is a SOLVED plan or an infeasibility proof ("infeasible: ..."); a site
                # not planned (worker down, solve killed or failed) has none and stays waited for
                # the newest verdict per site (a readiness solve can finish after a later
                # verdict from the warm-start table: SiteReachability.source)
                if (ok or why.startswith("infeasible")) and t >= self.readiness_verdicts.get(str(sid), (-math.inf,))[0]:
                    self.readiness_verdicts[str(sid)] = (t, bool(ok), float(c) if ok else math.nan)

    @guarded
    def _on_capability(self, msg) -> None:
        """The planner's abort capability: per site, the TAL window holding (or next after) its t_s."""
        n = len(msg.site_ids)
        arrays = (msg.window_open_s, msg.window_open_uncertainty_s, msg.window_close_s, msg.window_close_uncertainty_s)
        if not math.isfinite(msg.t_s) or any(len(a) != n for a in arrays):
            self.get_logger().warning(f"malformed abort capability at t={msg.t_s}: ignored")
            return
        with self._lock:
            if self._latched("capability", msg, (repr(float(msg.t_s)),)):
                return
            for sid, lo, dlo, hi, dhi in zip(msg.site_ids, *arrays):
                self.capability[str(sid)] = {"t_s": float(msg.t_s), "open_s": lo, "open_unc_s": dlo,
                                             "close_s": hi, "close_unc_s": dhi}

    def window_closed(self, t_fail: float) -> dict:
        """Sites whose TAL window (latest AbortCapability, from at most readiness_max_age_s before
        the failure) does not hold t_fail beyond its edges' uncertainty: site -> why."""
        out = {}
        if self.p.get("wait_for_unreachable", False) or not math.isfinite(t_fail):
            return out
        for s, w in self.capability.items():
            if not -1e-6 <= t_fail - w["t_s"] <= self.p["readiness_max_age_s"]:
                continue
            if not math.isfinite(w["open_s"]):
                out[s] = f"no TAL window left after t={w['t_s']:.1f} s (abort capability)"
            elif t_fail > w["close_s"] + w["close_unc_s"]:
                out[s] = f"its TAL window closed at {w['close_s']:.1f} ± {w['close_unc_s']:.1f} s (abort capability)"
            elif t_fail < w["open_s"] - w["open_unc_s"]:
                out[s] = f"its TAL window opens at {w['open_s']:.1f} ± {w['open_unc_s']:.1f} s (abort capability)"
        return out

    @guarded
    def _on_planner_transition(self, msg) -> None:
        """The planner left the active state (deactivate, cleanup, shutdown, error): no candidate
        will come from it, so every failure waiting for candidates is decided now, as at its
        deadline (the readiness fallback included); a failure while it is inactive likewise."""
        start, goal = msg.start_state.label, msg.goal_state.label
        with self._lock:
            self.planner_events.append((time.perf_counter(), start, goal))
            self.planner_state = goal
            if goal in ("active", "activating"):
                self._planner_left = None
            elif msg.start_state.id == PRIMARY_STATE_ACTIVE:
                self._planner_left = time.perf_counter()
                self.planner_left_why = f"the planner {self.p.get('planner_node', '')!r} went inactive ({start} -> {goal})"
                self._wake.set()  # decided by the deadline thread once it has held PLANNER_CONFIRM_S

    def planner_inactive(self) -> str:
        """'' while the planner is active (or its state is unknown, or it left the active state less
        than PLANNER_CONFIRM_S ago), else why it is not."""
        if self._planner_left is None or time.perf_counter() - self._planner_left < PLANNER_CONFIRM_S:
            return ""
        return self.planner_left_why

    def unreachable(self, t_fail: float) -> set:
        """Sites whose latest readiness verdict, from at most readiness_max_age_s before the
        failure at t_fail, was infeasible (none if wait_for_unreachable or the failure time is
        unknown)."""
        if self.p.get("wait_for_unreachable", False) or not math.isfinite(t_fail):
            return set()
        return {s for s, (t_r, ok, _c) in self.readiness_verdicts.items()
                if not ok and -1e-6 <= t_fail - t_r <= self.p["readiness_max_age_s"]}

    def dearer(self, e: dict) -> dict:
        """Sites that cannot win the failure `e`: their latest readiness cost (at most
        readiness_max_age_s before the failure) above the cheapest SOLVED candidate in by more
        than decision_cost_margin (`decision_rule.dearer`): site -> why. None with
        wait_for_unreachable."""
        t_fail = e.get("t_failure", math.nan)
        if self.p.get("wait_for_unreachable", False) or not math.isfinite(t_fail):
            return {}
        best = min((float(m.score_total) for m in e["candidates"].values() if m.status == m.SOLVED), default=math.inf)
        fresh = {s: c for s, (t_r, ok, c) in self.readiness_verdicts.items()
                 if ok and -1e-6 <= t_fail - t_r <= self.p["readiness_max_age_s"]}
        margin = float(self.p.get("decision_cost_margin", 0.05))
        return {s: (f"its readiness plan (t={self.readiness_verdicts[s][0]:.1f} s) costs {fresh[s]:.3f}, more than "
                    f"{margin:.0%} above the feasible plan in ({best:.3f})")
                for s in dearer(fresh, best, margin)}

    def _fresh_readiness(self, t_fail: float, max_age_s: float | None = None, max_distance_m: float | None = None):
        """[(cost, site, plan, age_s, distance_m)] of the readiness plans usable as a fallback (or,
        with the provisional limits, as the provisional plan), and the reasons of those that are
        not (or of why none can be)."""
        max_age = self.p["readiness_max_age_s"] if max_age_s is None else max_age_s
        max_dist = self.p["readiness_max_distance_m"] if max_distance_m is None else max_distance_m
        if not math.isfinite(t_fail):
            return [], ["failure time unknown (no engine failure event received)"]
        before = [s for s in self.states if s[0] <= t_fail + 1e-6]
        if not before or t_fail - before[-1][0] > max_age:
            return [], ["no vehicle state near the failure to check the readiness plans against"]
        ts, r, th, ph, _v = before[-1]
        plans, why = {}, []
        for sid, rp in self.readiness_plans.items():
            try:
                plans[sid] = (C.plan_cost(rp), plan_start_state(rp))
            except Exception as exc:  # noqa: BLE001
                why.append(f"{sid}: unreadable readiness plan ({exc})")
        ok, stale = fresh_plans(plans, t_fail, {"r": r, "theta": th, "phi": ph}, max_age, max_dist)
        why += stale
        if not self.readiness_plans:
            why.append("no readiness plan in this flight")
        return [(cost, sid, self.readiness_plans[sid], age, dist) for cost, sid, age, dist in ok], why

    def _publish_provisional(self, fid: int, e: dict, w0: float) -> None:
        """The freshest feasible readiness plan of the cheapest site, at once, on
        /abort/provisional_plan (from_readiness; its age and state distance in `reason`) — only
        within provisional_max_age_s / provisional_max_distance_m; otherwise none, and why is
        logged. Something to fly at the failure instant; the decision's plan replaces it."""
        earlier = [f for f in self.flight_failures if f != fid]
        if earlier:  # a readiness plan is a plan for a first failure on the nominal ascent
            e["provisional"] = {"site_id": "", "why_none": f"an abort is already in progress (failure {earlier[0]})"}
            self.get_logger().info(f"failure {fid}: no provisional plan (abort for failure {earlier[0]} in progress)")
            return
        fresh, stale = self._fresh_readiness(e["t_failure"], self.p["provisional_max_age_s"],
                                             self.p["provisional_max_distance_m"])
        if not fresh:
            e["provisional"] = {"site_id": "", "why_none": "; ".join(stale)}
            self.get_logger().info(f"failure {fid}: no provisional plan ({'; '.join(stale)})")
            return
        cost, sid, rp, age, dist = fresh[0]
        plan = copy.deepcopy(rp)
        plan.failure_id, plan.from_readiness, plan.deadline_fallback = fid, True, False
        plan.reason = (f"PROVISIONAL: readiness plan from t={plan.phase_boundary_times_s[0]:.1f} s, {age:.1f} s "
                       f"before the failure, state {dist / 1e3:.0f} km from the failure state; replaced by the "
                       f"decision's plan")
        plan.header.stamp = C.now_stamp(self)
        if self._pub_prov is not None:
            self._pub_prov.publish(plan)
        w1 = time.perf_counter()
        e["provisional"] = {"site_id": sid, "age_s": age, "distance_m": dist, "cost": cost,
                            "latency_s": w1 - w0, "published_wall": w1}  # perf_counter, this process
        self.provisional[fid] = e["provisional"]
        self.get_logger().warning(f"failure {fid}: PROVISIONAL plan to {sid} (readiness plan {age:.1f} s old, "
                                  f"{dist / 1e3:.0f} km) after {e['provisional']['latency_s'] * 1e3:.1f} ms")
