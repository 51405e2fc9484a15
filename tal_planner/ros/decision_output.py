"""How the decision node's decision is made up and published (a part of `DecisionNode`): the
AbortDecision listing every candidate (TIMEOUT for the missing, the deadline fallback on a fresh
readiness plan, a second engine failure keeping the first's plan, an error answered "no feasible
site"), the chosen plan on /abort/plan, and /diagnostics.

A mixin: its methods run on the node, under the node's lock, with the node's state (declared
in `DecisionNode.__init__`).
"""
from __future__ import annotations

import copy
import math
import time
import traceback
import tal_msgs_py as T
from tal_planner.ros import convert as C
from tal_planner.ros.runner import guarded

__all__ = ["DecisionOutput"]


class DecisionOutput:
    """The decision's message, its plan and the node's /diagnostics, for `DecisionNode`."""

    # ------------------------------------------------------------------ decision
    def _decide(self, fid: int, deadline: bool, cause: str = "") -> None:
        """Decide failure fid now: at its deadline, or (cause) because no more candidates can come
        (the planner went inactive), which is decided as at the deadline. A second failure waiting
        for this one's decision follows at once."""
        e = self.pending.pop(fid)
        try:
            if e.get("second_of") is not None:
                d, plan = self._second_failure_decision(fid, e), None
            else:
                d, plan = self._make_decision(fid, e, deadline, cause)
        except Exception as exc:  # noqa: BLE001 - still answer, never silently
            self.errors_caught += 1
            self.get_logger().error(f"decision for failure {fid} failed: {exc!r}\n{traceback.format_exc(limit=6)}")
            d, plan = self._error_decision(fid, e, exc), None
        self._publish(d, plan)
        for f2, e2 in list(self.pending.items()):
            if e2.get("second_of") == fid:
                self._decide(f2, deadline=False)

    def _second_failure_decision(self, fid: int, e: dict):
        """The answer to a second engine failure during the abort of the first (docs/ros.md,
        "Second engine failure"): the first failure's plan stands, and the decision says so with
        its site and id; the second failure is outside the model (one-engine aborts are not
        planned), so no site is planned for it and no new plan goes out."""
        from tal_msgs.msg import AbortCandidate, AbortDecision
        first = e["second_of"]
        d1 = self.decided.get(first)
        d = AbortDecision()
        d.header.stamp = C.now_stamp(self)
        d.failure_id = fid
        d.failure_time_s = e["t_failure"]
        d.decision_latency_s = time.perf_counter() - e["wall"]
        why = (f"second engine failure (engine {e.get('engine', '?')} at t={e['t_failure']:.2f} s) during the abort "
               f"of failure {first}: outside the model (one-engine aborts are not planned)")
        entries = []
        for sid in list(self.p["sites"]):
            c = AbortCandidate()
            c.site_id, c.status, c.cost = sid, AbortCandidate.FAILED, math.nan
            c.reason = f"not planned: {why}"
            entries.append(c)
        d.candidates = entries
        if d1 is not None and d1.feasible:
            d.feasible, d.chosen_site_id = True, d1.chosen_site_id
            stands = f"failure {first}'s plan to {d1.chosen_site_id} STANDS (decided {d1.decision_latency_s:.2f} s after it)"
        else:
            d.feasible, d.chosen_site_id = False, ""
            stands = f"failure {first} has no feasible plan either ({d1.summary[:160] if d1 is not None else 'undecided'})"
        d.summary = (f"failure {fid}: SECOND ENGINE FAILURE: {why}; {stands}; no new plan"
                     + (f"; {e['id_note']}" if e.get("id_note") else ""))
        return d

    def _error_decision(self, fid, e, exc):
        from tal_msgs.msg import AbortDecision
        d = AbortDecision()
        d.header.stamp = C.now_stamp(self)
        d.failure_id, d.feasible, d.chosen_site_id = fid, False, ""
        d.failure_time_s = float(e.get("t_failure", math.nan))
        d.decision_latency_s = time.perf_counter() - e["wall"]
        d.summary = f"failure {fid}: NO FEASIBLE ABORT SITE (decision error: {type(exc).__name__}: {exc})"
        return d

    def _make_decision(self, fid: int, e: dict, deadline: bool, cause: str = ""):
        from tal_msgs.msg import AbortCandidate, AbortDecision
        latency = time.perf_counter() - e["wall"]
        deadline_s = e.get("deadline_s", self.p["deadline_s"])
        cands = dict(e["candidates"])
        entries = []
        for sid in list(self.p["sites"]):
            c = AbortCandidate()
            c.site_id = sid
            m = cands.get(sid)
            if m is None and sid in e.get("not_waited_for", {}):
                c.status, c.cost = AbortCandidate.TIMEOUT, math.nan
                c.reason = "not waited for: " + e["not_waited_for"][sid]
            elif m is None and cause:
                c.status, c.cost = AbortCandidate.TIMEOUT, math.nan
                c.reason = f"no plan: {cause}"
            elif m is None:
                c.status, c.cost = AbortCandidate.TIMEOUT, math.nan
                c.reason = f"no plan within the {deadline_s:.1f} s deadline"
            else:
                c.status, c.reason = m.status, m.reason
                c.cost = m.score_total if m.status == m.SOLVED else math.nan
            entries.append(c)
        feasible = sorted((C.plan_cost(m), sid) for sid, m in cands.items() if math.isfinite(C.plan_cost(m)))
        d = AbortDecision()
        d.header.stamp = C.now_stamp(self)
        d.failure_id = fid
        d.candidates = entries
        d.failure_time_s = e["t_failure"]
        d.decision_latency_s = latency
        listing = "; ".join(f"{c.site_id} {T.PLAN_STATUS_NAMES.get(c.status, c.status)}"
                            + (f" {c.cost:.4f}" if math.isfinite(c.cost) else "") for c in entries)
        if e["rejected"]:
            listing += "; rejected: " + "; ".join(e["rejected"])
        plan = None
        if feasible:
            cost, sid = feasible[0]
            plan = copy.deepcopy(cands[sid])
            plan.deadline_fallback = bool(deadline and len(cands) < len(entries))
            d.summary = (f"failure {fid}: abort to {sid} (cost {cost:.4f}) after {latency:.2f} s"
                         + (f" ({cause})" if cause else " at the deadline" if deadline else "")
                         + f"; candidates: {listing}")
        else:
            why = "no SOLVED candidate"
            if deadline and self.p["readiness_fallback"]:
                fresh, stale = self._fresh_readiness(e["t_failure"])
                if fresh:
                    cost, sid, rp, age, dist = fresh[0]
                    plan = copy.deepcopy(rp)
                    plan.failure_id, plan.from_readiness, plan.deadline_fallback = fid, True, True
                    plan.reason = (f"deadline fallback: readiness plan from t={plan.phase_boundary_times_s[0]:.1f} s, "
                                   f"{age:.1f} s before the failure, state {dist / 1e3:.0f} km from the failure state")
                    d.summary = (f"failure {fid}: " + (f"{cause}" if cause else f"deadline {deadline_s:.1f} s reached")
                                 + " without a feasible plan; FALLBACK on the readiness plan to {sid} (from t="
                                 f"{plan.phase_boundary_times_s[0]:.1f} s, {age:.1f} s before the failure, cost "
                                 f"{cost:.4f}); candidates: {listing}")
                else:
                    why += "; no fresh readiness plan (" + "; ".join(stale) + ")"
            elif deadline:
                why += "; readiness fallback off"
            if plan is None:
                d.summary = (f"failure {fid}: NO FEASIBLE ABORT SITE"
                             + (f" ({cause})" if cause else " by the deadline" if deadline else "")
                             + f" ({why}); candidates: {listing}")
        prov = e.get("provisional")
        if prov and prov.get("site_id"):
            d.summary += (f"; provisional plan to {prov['site_id']} (readiness {prov['age_s']:.1f} s old) published "
                          f"{prov['latency_s'] * 1e3:.1f} ms after the failure")
        if e.get("id_note"):
            d.summary += f"; {e['id_note']}"
        if deadline and not cause and len(cands) < len(entries):
            self.deadline_misses += 1
        if plan is not None:
            plan.header.stamp = d.header.stamp
            d.chosen_site_id, d.feasible = plan.site_id, True
        else:
            d.chosen_site_id, d.feasible = "", False
        return d, plan

    def _publish(self, d, plan) -> None:
        self.decided[d.failure_id] = d
        self.last_decision = d
        if plan is not None and self._active:
            self._pub_plan.publish(plan)
            self.published[T.ABORT_PLAN] = self.published.get(T.ABORT_PLAN, 0) + 1
        if self._active:
            self._pub_dec.publish(d)
            self.published[T.ABORT_DECISION] = self.published.get(T.ABORT_DECISION, 0) + 1
        if d.feasible:  # one severity per call site (rclpy refuses to change it between calls)
            self.get_logger().info(d.summary)
        else:
            self.get_logger().error(d.summary)

    @guarded
    def _publish_diagnostics(self) -> None:
        from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
        if self._pub_diag is None:
            return
        arr = DiagnosticArray()
        arr.header.stamp = C.now_stamp(self)
        st = DiagnosticStatus()
        st.name = f"{self.get_name()}: decision"
        st.hardware_id = self.get_name()
        with self._lock:
            t_now = self.states[-1][0] if self.states else math.nan
            ages = {s: t_now - rp.phase_boundary_times_s[0] for s, rp in self.readiness_plans.items()}
            d = self.last_decision
            kv = {"pending_failures": str(len(self.pending)), "decisions": str(len(self.decided)),
                  "deadline_misses": str(self.deadline_misses), "rejected_candidates": str(len(self.rejected)),
                  "callback_errors": str(self.errors_caught),
                  "last_decision": d.summary[:200] if d is not None else "",
                  "last_decision_latency_s": f"{d.decision_latency_s:.3f}" if d is not None else "nan",
                  "last_decision_feasible": str(d.feasible) if d is not None else "",
                  "substituted_failure_ids": str(len(self.ids.substitutions)),
                  "last_failure_id_substitution": self.ids.substitutions[-1][2] if self.ids.substitutions else "",
                  "planner_state": self.planner_state or "unknown"}
            kv.update({f"readiness_age_s/{s}": f"{a:.1f}" for s, a in ages.items()})
            bad_ids = list(self.flight_substitutions)
        if bad_ids:  # loud: an engine failure came with an id that could not be used
            st.level = DiagnosticStatus.ERROR
            st.message = f"engine failure with a bad failure_id: {bad_ids[-1]}"
        elif self.deadline_misses == 0 and self.errors_caught == 0:
            st.level, st.message = DiagnosticStatus.OK, "ok"
        else:
            st.level, st.message = DiagnosticStatus.WARN, "deadline misses or callback errors"
        st.values = [KeyValue(key=k, value=v) for k, v in kv.items()]
        arr.status = [st]
        self._pub_diag.publish(arr)
        self.diagnostics_published += 1  # not in `published` (that lists the TAL topics)
