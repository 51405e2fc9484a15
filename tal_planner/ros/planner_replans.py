"""The planner node's in-flight re-plans (a part of `PlannerNode`): periodic and requested
(/abort/replan_request) re-plans of the chosen site from the vehicle's state (abort ascent,
OMS phase from the orbiter, entry glide with the measured lift and drag scales); every request
is answered, a refused one with its reason and ids.

A mixin: its methods run on the node, under the node's lock, with the node's state (their
attributes are declared in `PlannerNode.__init__`).
"""
from __future__ import annotations

import math

import tal_msgs_py as T
from tal_planner.ros import convert as C
from tal_planner.ros.runner import guarded

__all__ = ["Replans"]


class Replans:
    """Re-plan requests and periodic re-plans of `PlannerNode`."""

    @guarded
    def _on_replan_request(self, msg) -> None:
        with self._lock:
            key = (int(msg.failure_id), T.time_to_ns(msg.header.stamp), float(msg.t_request_s))
            if key in self.replan_requests:  # transient_local re-delivery (e.g. after a re-activation)
                return
            self.replan_requests.add(key)
            fid, t_req = int(msg.failure_id), float(msg.t_request_s)
            # every request gets an answer: one that cannot be planned is refused at once, with the
            # reason and the request's ids (not deferred to a state that may never come)
            why = self._replan_refusal(fid, t_req)
            if why:
                self._refuse_replan(fid, t_req, why)
                return
            # measured lift and drag scales for an entry re-plan (0: not measured, the model's)
            self.replan_aero = (float(msg.lift_scale), float(msg.drag_scale))
            if self.latest_state is not None and self.latest_state["t0"] < t_req - 1e-6:
                # the state of the request time is still in the executor's queue: plan from it
                if self.pending_replan is not None:  # (answered, not dropped)
                    self._refuse_replan(*self.pending_replan, f"superseded by the request for t={t_req:.2f} s")
                self.pending_replan = (fid, t_req)
                return
            self._start_replan(fid, "requested")

    def _replan_refusal(self, fid: int, t_req: float) -> str:
        """'' if a re-plan request can be planned (its state permitting), else why not."""
        if not math.isfinite(t_req):
            return f"t_request_s {t_req} is not finite"
        if self.active_failure is None:
            return "no abort is in progress (no active failure)"
        if fid != self.active_failure:
            return f"failure {fid} is not the active failure ({self.active_failure})"
        if self.chosen_site is None:
            return f"failure {fid} has no decision (no chosen site) yet"
        return ""

    def _refuse_replan(self, fid: int, t_req: float, why: str) -> None:
        """A FAILED re-plan answer on /abort/candidates naming the request (failure_id, t_request_s)."""
        reason = f"re-plan request (failure_id {fid}, t_request_s {t_req:.2f}) refused: {why}"
        self.get_logger().warning(reason)
        self.replan_answers.append({"failure_id": fid, "t_request_s": t_req, "reason": reason})
        self._publish_result(C.failed_result(self.chosen_site or "", reason, kind="replan", failure_id=fid,
                                             weights=self.p["weights"], t0=t_req))

    def _replan_state(self):
        """(planner state, '') for a re-plan from the latest state, or (None, reason): a full abort
        re-plan in the abort ascent (tank attached) or in the OMS phase (from the orbiter, m1 = 0),
        an entry-only re-plan in the entry glide."""
        msg = self.latest_msg
        if self.latest_state is None:
            return None, f"no valid vehicle state for the re-plan: {self.latest_invalid or 'none received'}"
        if msg.flight_phase == msg.ABORT_ASCENT and msg.tank_attached:
            return self.latest_state, ""
        if msg.flight_phase == msg.OMS and not msg.tank_attached:
            # the orbiter after tank separation: the abort problem with no main-engine propellant
            # left, whose ascent phase has zero length (docs/guidance.md, "OMS-phase re-plan")
            return dict(self.latest_state, m1=0.0), ""
        if msg.flight_phase == msg.ENTRY:
            try:
                return C.entry_state_from_msg(msg, *self.replan_aero), ""
            except ValueError as exc:
                return None, f"invalid entry state for the re-plan: {exc}"
        return None, ("re-plans start in the abort ascent (tank attached), the OMS phase or the entry glide; "
                      "vehicle is in "
                      f"{T.FLIGHT_PHASE_NAMES.get(msg.flight_phase)}"
                      + ("" if msg.flight_phase != msg.ABORT_ASCENT else " without the tank"))

    def _start_replan(self, fid, why: str) -> None:
        site = self.chosen_site
        reason, st = "", None
        if fid is None or fid != self.active_failure:
            reason = f"re-plan request for failure {fid}, but the active failure is {self.active_failure}"
        elif site is None:
            reason = "re-plan requested before a decision"
        else:
            st, reason = self._replan_state()
        if not reason and (self.pool is None or not self.pool.alive(site)):
            reason = f"planner worker for {site} is not running"
        if reason:
            self.get_logger().warning(f"re-plan ({why}): {reason}")
            self._publish_result(C.failed_result(site or "", reason, kind="replan", failure_id=fid or 0,
                                                 weights=self.p["weights"], t0=float(self.latest_msg.t_s)
                                                 if self.latest_msg is not None else math.nan))
            return
        if self.pool.busy(site):  # queued behind the solve in progress (never dropped)
            self.get_logger().info(f"re-plan ({why}) of failure {fid}: worker {site} busy, request queued")
        self.last_replan_t = st["t0"]
        self.get_logger().info(f"re-plan ({why}, {st.get('phase', 'abort')}) of failure {fid} to {site} from "
                               f"t={st['t0']:.1f} s (warm start: previous plan)")
        try:
            self.pool.submit(site, "replan", st, failure_id=fid, weights=self.p["weights"],
                             deadline_s=self.p["replan_deadline_s"])
        except (RuntimeError, OSError) as exc:
            self._publish_result(C.failed_result(site, f"planner worker for {site} is not running: {exc}",
                                                 kind="replan", failure_id=fid, weights=self.p["weights"],
                                                 t0=st["t0"]))
