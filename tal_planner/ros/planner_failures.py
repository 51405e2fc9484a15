"""The planner node's engine-failure handling (a part of `PlannerNode`): a failure is never
dropped (a bad id is replaced, a stale state waits for the states queued before it, a fault is
answered FAILED), it is planned to every site from the state at the failure (propagated when
older), the sites that cannot win are planned after the others (`decision_rule.plan_later`,
released by `decision_rule.release`), and the decision stops the plans it no longer needs.

A mixin: its methods run on the node, under the node's lock, with the node's state (their
attributes are declared in `PlannerNode.__init__`).
"""
from __future__ import annotations

import math
import os
import threading
import time

import tal_msgs_py as T
from tal_planner.onboard.decision_rule import PRIORITY_RELEASE_S, plan_later, release, release_order
from tal_planner.ros import convert as C
from tal_planner.ros.failure_events import msg_key
from tal_planner.ros.runner import guarded

__all__ = ["FailureHandling", "STALE_STATE_WAIT_S", "DRAIN_MAX", "CORES"]

# A failure whose newest nominal state is too old (max_state_age_s) first takes the states queued
# in its state subscription at once (`_drain_states`: the executor can be behind), then waits this
# long (wall) for any still on the way before it is refused as stale. It was 1 s without the drain:
# every stale or missing state cost the decision that second (issue 33)
STALE_STATE_WAIT_S = 0.05
# at most this many queued states taken in one drain (the state topic keeps 10)
DRAIN_MAX = 100
# the cores the site workers share (deferred failure plans are released onto the free ones)
CORES = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)


def _start_timer(delay_s: float, fn, *args) -> threading.Timer:
    """fn(*args) after delay_s (wall) on its own daemon thread; cancel() stops it."""
    timer = threading.Timer(delay_s, fn, args=args)
    timer.daemon = True
    timer.start()
    return timer


class FailureHandling:
    """Engine failures, deferred sites and the decision, for `PlannerNode`."""

    def _failure_state(self, t_fail: float, st: dict | None = None):
        """(state at the failure, note): the latest state, propagated to t_fail with the nominal
        three-engine controls when it is older (by at most max_state_age_s, checked before)."""
        st = dict(self.latest_state if st is None else st)
        if t_fail - st["t0"] <= 1e-6:
            return st, ""
        t_w = time.perf_counter()
        out = self._propagate(st, t_fail)
        note = (f"state of t={st['t0']:.2f} s propagated {t_fail - st['t0']:.2f} s to the failure "
                f"(nominal three-engine controls, {time.perf_counter() - t_w:.2f} s wall)")
        self.propagated.append({"from_t": st["t0"], "to_t": t_fail, "state": dict(out)})
        return out, note

    def _on_failure_failed(self, exc, msg) -> None:
        """The failure callback raised: every site is answered FAILED with the reason (under the id
        the failure was handled under: never 0, which would read as readiness plans)."""
        key = msg_key(msg)
        fid = next((f for f, k in self.ids.events.items() if k == key), None)
        if fid is None:
            fid, _note = self.ids.resolve(msg.failure_id, key)
        if fid is None:
            return
        reason = f"planner node error while handling the failure: {type(exc).__name__}: {exc}"
        for s in list(self.sites) + list(self.unknown):
            self._publish_result(C.failed_result(s, reason, failure_id=fid, weights=self.p.get("weights", (1, 1, 1))))

    def _awaiting(self, fid: int) -> bool:
        return self.awaiting_state is not None and self.awaiting_state[2] == fid

    def _stop_awaiting_state(self) -> None:
        if self.awaiting_state is not None:
            self.awaiting_state[1].cancel()
            self.awaiting_state = None

    @guarded
    def _awaiting_state_timeout(self, fid: int) -> None:
        """STALE_STATE_WAIT_S after a failure that found only a stale state: the states queued by
        then taken, decide on what there is."""
        with self._lock:
            if self._awaiting(fid):
                f, _timer, wfid, wnote = self.awaiting_state
                self.awaiting_state = None
                self._drain_states()
                self._handle_failure(f, wfid, wnote, waited=True)

    def _stale_at_failure(self, t_fail: float) -> bool:
        """Newer ascent states may still be queued: the latest state is a nominal-ascent one more
        than max_state_age_s older than the failure, or there is none yet."""
        if self.latest_msg is None:
            return True
        return (self.latest_msg.flight_phase == 0 and self.latest_state is not None
                and t_fail - self.latest_state["t0"] > self.p["max_state_age_s"])

    @guarded
    def _on_failure(self, msg) -> None:
        """An EngineFailure: never dropped. A bad id (0, reserved for readiness plans, or one that
        already names another failure) is replaced by a fresh one derived from the event
        (`failure_events`: the decision node derives the same), logged as an error and counted in
        /diagnostics; a re-delivery of a failure handled is ignored."""
        with self._lock:
            fid, note = self.ids.resolve(msg.failure_id, msg_key(msg))
            if fid is None:
                self.get_logger().info(f"engine failure: {note}; ignored")
                return
            if note:
                self.flight_substitutions.append(note)
                self.get_logger().error(f"ENGINE FAILURE with a bad id: {note}")
            self._handle_failure(msg, fid, note)

    def _handle_failure(self, msg, fid: int, note: str = "", waited: bool = False) -> None:
        t_fail = float(msg.t_failure_s)
        with self._lock:
            if fid in self.failures or self._awaiting(fid):
                self.get_logger().info(f"failure {fid} already handled; ignored (duplicate delivery)")
                return
            stale = (not waited and self.awaiting_state is None and self.active_failure is None and self._active
                     and math.isfinite(t_fail) and self._stale_at_failure(t_fail))
            if stale:
                # the failure can come in ahead of the states published before it (a stalled
                # executor, a state burst at rate 0): take the ones queued now, and wait a moment for
                # any still on the way rather than refuse a plan that they could have given
                self._drain_states()
                stale = self._stale_at_failure(t_fail)
            if stale:
                self.awaiting_state = (msg, _start_timer(STALE_STATE_WAIT_S, self._awaiting_state_timeout, fid),
                                       fid, note)
                self.get_logger().warning(f"failure {fid} at t={t_fail:.2f} s: the newest state is more than "
                                          f"max_state_age_s={self.p['max_state_age_s']} s older; waiting up to "
                                          f"{STALE_STATE_WAIT_S} s for the states queued before it")
                return
            rec = {"t_failure": t_fail, "wall": time.perf_counter(), "engine": int(msg.engine), "submitted": [],
                   "id_note": note}
            self.failures[fid] = rec
            self.get_logger().warning(f"ENGINE FAILURE id {fid}: engine {msg.engine} at t={t_fail:.2f} s"
                                      + (f" ({note})" if note else ""))
            reason, lst = self._failure_refusal(msg, fid, t_fail)
            st, note = None, ""
            if not reason:
                try:
                    st, note = self._failure_state(t_fail, lst)
                except (ValueError, RuntimeError) as exc:
                    reason = f"cannot propagate the latest state to the failure time: {exc}"
            if reason:
                self.get_logger().error(f"failure {fid}: {reason}")
                for s in list(self.sites) + list(self.unknown):
                    self._publish_result(C.failed_result(s, reason, failure_id=fid, weights=self.p["weights"],
                                                         site_name=getattr(self.sites.get(s), "name", s)))
                return
            if note:
                self.get_logger().warning(f"failure {fid}: {note}")
            for s in self.unknown:
                self._publish_result(C.failed_result(s, self.unknown[s], failure_id=fid, weights=self.p["weights"]))
            # the sites that cannot win by the latest readiness verdicts are planned after the
            # others (decision_rule.plan_later): they take no core from the sites that can
            later = plan_later(self.readiness_verdicts, t_fail) if self.p.get("failure_priority", True) else {}
            # what the priority went on (the readiness plans' and verdicts' state times, as at
            # this failure: a benchmark reading them later, or at the sim's publish, would race)
            rec.update(state=st, waiting={}, answered={},
                       verdicts_at_failure={s: v + (self.verdict_source.get(s, ""),)
                                            for s, v in self.readiness_verdicts.items()},
                       readiness_newest_at_failure=dict(self.readiness_newest))
            for s in self.sites:
                if s in later and self.pool is not None and self.pool.alive(s):
                    rec["waiting"][s] = later[s]
                    self.pool.stop_background(s)  # (its readiness solve is of no use now)
                else:
                    self._submit_failure(fid, s, st)
            if rec["submitted"] or rec["waiting"]:
                self.active_failure = fid
                self._drop_readiness()
            self.get_logger().info(f"failure {fid}: planning from t={st['t0']:.2f} s to "
                                   f"{', '.join(rec['submitted'])}" + "".join(
                                       f"; {s} after them ({why})" for s, why in rec["waiting"].items()))
            if rec["waiting"]:
                self._release_deferred(fid)

    def _failure_refusal(self, msg, fid: int, t_fail: float) -> tuple[str, dict | None]:
        """('' or why failure fid cannot be planned, the nominal state to plan it from): a second
        failure during an abort, an invalid event, no state, an invalid or a too old one, a failure
        outside the nominal ascent or too far before the latest state."""
        reason = ""
        if self.active_failure is not None:
            reason = (f"second engine failure (id {fid}) while the abort for failure {self.active_failure} "
                      f"is in progress: a one-engine abort is outside the model; keeping failure "
                      f"{self.active_failure}'s plan")
        elif not (1 <= msg.engine <= 3) or not math.isfinite(t_fail):
            reason = f"invalid engine failure event (engine {msg.engine}, t_failure_s {t_fail})"
        # the vehicle flies on after the failure (time does not stop for planning): states of
        # the abort published after t_fail leave the failure's own nominal state the one to use
        lmsg, lst = self.latest_msg, self.latest_state
        if (lmsg is not None and lmsg.flight_phase != 0 and lst is not None and lst["t0"] >= t_fail - 1e-6
                and self.latest_nominal is not None):
            lmsg, lst = self.latest_nominal
        if reason:
            pass
        elif lmsg is None:
            reason = "no vehicle state received before the engine failure"
        elif lst is None:
            reason = f"latest vehicle state is invalid: {self.latest_invalid}"
        elif t_fail - lst["t0"] > self.p["max_state_age_s"]:
            reason = (f"latest vehicle state (t={lst['t0']:.2f} s) is older than "
                      f"max_state_age_s={self.p['max_state_age_s']} s at the failure")
        elif lmsg.flight_phase != 0:
            reason = "engine failure outside the nominal ascent (flight phase " \
                     f"{T.FLIGHT_PHASE_NAMES.get(lmsg.flight_phase)})"
        elif lst["t0"] - t_fail > self.p["max_state_age_s"]:
            reason = (f"engine failure at t={t_fail:.2f} s is {lst['t0'] - t_fail:.2f} s before "
                      f"the latest vehicle state (t={lst['t0']:.2f} s): more than "
                      f"max_state_age_s={self.p['max_state_age_s']} s")
        return reason, lst

    def _submit_failure(self, fid: int, s: str, st: dict) -> None:
        """Send failure fid's plan request from state st to site s's worker (answered FAILED at
        once if the worker is down; rec["submitted"] lists the sites it was sent to)."""
        site = self.sites[s]
        rec = self.failures[fid]
        if self.pool is None or not self.pool.alive(s):
            self._publish_result(C.failed_result(s, f"planner worker for {s} is not running: "
                                                    f"{self.pool.errors.get(s, '') if self.pool else ''}",
                                                 failure_id=fid, site_name=site.name, weights=self.p["weights"]))
            return
        if self.pool.busy(s):
            self.get_logger().info(f"failure {fid}: worker {s} busy (readiness), request queued")
        try:
            self.pool.submit(s, "failure", st, failure_id=fid, weights=self.p["weights"])
        except (RuntimeError, OSError) as exc:
            self._publish_result(C.failed_result(s, f"planner worker for {s} is not running: {exc}",
                                                 failure_id=fid, site_name=site.name, weights=self.p["weights"]))
            return
        rec["submitted"].append(s)

    def _release_deferred(self, fid: int) -> None:
        """Plan the deferred sites of failure fid that `decision_rule.release` says are due."""
        rec = self.failures.get(fid)
        if rec is None or not rec.get("waiting") or fid != self.active_failure:
            return
        since = time.perf_counter() - rec["wall"]
        due = release(rec["waiting"], self.readiness_verdicts, rec["answered"], set(rec["submitted"]),
                      since, cores=CORES)
        for s in release_order(due, self.readiness_verdicts):
            why = rec["waiting"].pop(s)
            self.get_logger().info(f"failure {fid}: planning {s} now (deferred: {why})")
            self._submit_failure(fid, s, rec["state"])
        best = min((c for ok, c in rec["answered"].values() if ok), default=math.inf)
        if math.isfinite(best):
            # a feasible plan is in and outprices the sites still waiting, for good (the cheapest
            # plan in only falls): answered now, so the decision does not wait for them (its own
            # rule takes the site's latest readiness plan, not this verdict: measured, Spain 5.0 %
            # above Senegal's verdict at 87.1 s, deferred here, waited for there to the 2 s grace)
            outpriced = sorted(rec["waiting"].items())
            rec["waiting"].clear()  # (before the answers go out: whoever sees one sees the record done)
            for s, why in outpriced:
                self._publish_result(C.failed_result(
                    s, f"not planned: outpriced by the feasible plan in (cost {best:.3f}; {why})", failure_id=fid,
                    site_name=self.sites[s].name, weights=self.p["weights"]))
        if not rec["waiting"]:
            self._cancel_release_timer(rec)
        elif "timer" not in rec:
            # nothing feasible in (else none would wait): the next release PRIORITY_RELEASE_S after
            # the failure, then a period later, whatever answers; on its own thread, on time even
            # while the executor is busy
            delay = PRIORITY_RELEASE_S - since if since < PRIORITY_RELEASE_S else PRIORITY_RELEASE_S
            rec["timer"] = _start_timer(delay, self._release_timer, fid)

    @guarded
    def _release_timer(self, fid: int) -> None:
        with self._lock:
            rec = self.failures.get(fid)
            if rec is not None:
                self._cancel_release_timer(rec)
                self._release_deferred(fid)

    @staticmethod
    def _cancel_release_timer(rec: dict) -> None:
        timer = rec.pop("timer", None)
        if timer is not None:
            timer.cancel()

    @guarded
    def _on_decision(self, msg) -> None:
        with self._lock:
            if msg.failure_id != self.active_failure:
                return
            if msg.feasible:
                self.chosen_site = msg.chosen_site_id
                self.last_replan_t = self.latest_state["t0"] if self.latest_state else -math.inf
            # the decision node ignores candidates after its decision: stop the failure plans
            # still being solved (e.g. an unreachable site's infeasibility proof, not waited
            # for) so they do not take the cores from the chosen site's re-plans
            for s in self.sites:
                if s != msg.chosen_site_id and self.pool is not None and self.pool.cancel(s, msg.failure_id):
                    self.get_logger().info(f"failure {msg.failure_id}: {s}'s plan stopped (decided without it)")
            rec = self.failures.get(int(msg.failure_id))
            if rec is not None and rec.get("waiting"):  # deferred sites never planned: say so
                self._cancel_release_timer(rec)
                for s, why in sorted(rec.pop("waiting").items()):
                    self._publish_result(C.failed_result(
                        s, f"not planned: decided before its turn ({why})", failure_id=int(msg.failure_id),
                        site_name=self.sites[s].name, weights=self.p["weights"]))
