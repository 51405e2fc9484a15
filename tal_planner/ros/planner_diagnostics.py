"""The planner node's /diagnostics (a part of `PlannerNode`): one status per site worker
(alive, deaths, last solve, readiness and verdict ages, watchdog kills, callback errors) and one
for the failure events (loud when a failure came with a bad id), every second of wall time.

A mixin: its methods run on the node with the node's state (declared in `PlannerNode.__init__`).
"""
from __future__ import annotations

import math
import time

from rclpy.clock import Clock, ClockType

from tal_planner.ros import convert as C
from tal_planner.ros.runner import DIAGNOSTICS, guarded

__all__ = ["Diagnostics"]


class Diagnostics:
    """Worker health and /diagnostics of `PlannerNode`."""

    def _make_diagnostics(self):
        from diagnostic_msgs.msg import DiagnosticArray
        self._pub_diag = self.create_publisher(DiagnosticArray, DIAGNOSTICS, 10)
        self._diag_timer = self.create_timer(1.0, self._publish_diagnostics, clock=Clock(clock_type=ClockType.STEADY_TIME))

    def _on_worker_event(self, what: str, site: str, detail: str) -> None:
        self.health_events.append((time.perf_counter(), what, site, detail))
        if what == "hung":
            self.watchdog_kills += 1
        msg = f"worker {site}: {what} ({detail})"
        if what == "restarted":
            self.get_logger().info(msg)
        else:
            self.get_logger().error(msg)

    @guarded
    def _publish_diagnostics(self) -> None:
        from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
        if self._pub_diag is None:
            return
        arr = DiagnosticArray()
        arr.header.stamp = C.now_stamp(self)
        health = self.pool.health() if self.pool is not None else {}
        with self._lock:
            t_now = self.latest_state["t0"] if self.latest_state else math.nan
            ready_age = {s: t_now - t for s, t in self.readiness_newest.items()}
            verdict = {s: (t_now - v[0], self.verdict_source.get(s, "")) for s, v in self.readiness_verdicts.items()}
        for s in list(self.sites) + list(self.unknown):
            st = DiagnosticStatus()
            st.name = f"{self.get_name()}: worker {s}"
            st.hardware_id = s
            h = health.get(s, {})
            last = self.last_solve.get(s, {})
            if s in self.unknown:
                st.level, st.message = DiagnosticStatus.ERROR, self.unknown[s]
            elif h.get("alive"):
                st.level, st.message = DiagnosticStatus.OK, "worker alive" + (" (busy)" if h.get("outstanding") else "")
            elif h.get("building"):
                st.level, st.message = DiagnosticStatus.WARN, "worker restarting (building its NLP)"
            else:
                st.level, st.message = DiagnosticStatus.ERROR, "worker not running: " + str(h.get("error", ""))
            kv = {"alive": str(bool(h.get("alive"))), "deaths": str(h.get("deaths", 0)),
                  "last_death": h.get("last_death", ""), "running_s": f"{h.get('running_s', 0.0):.2f}",
                  "last_solve_kind": last.get("kind", ""), "last_solve_status": last.get("status", ""),
                  "last_solve_time_s": f"{last.get('solve_time_s', math.nan):.3f}",
                  "readiness_age_s": f"{ready_age.get(s, math.nan):.1f}",
                  "verdict_age_s": f"{verdict.get(s, (math.nan,))[0]:.1f}", "verdict_source": verdict.get(s, ("", ""))[1],
                  "watchdog_kills": str(self.watchdog_kills),
                  "callback_errors": str(self.errors_caught)}
            st.values = [KeyValue(key=k, value=str(v)) for k, v in kv.items()]
            arr.status.append(st)
        st = DiagnosticStatus()  # the failure events: loud when one came with a bad id
        st.name, st.hardware_id = f"{self.get_name()}: failure events", self.get_name()
        with self._lock:
            bad = list(self.flight_substitutions)
            kv = {"active_failure": str(self.active_failure if self.active_failure is not None else ""),
                  "substituted_failure_ids": str(len(self.ids.substitutions)),
                  "last_failure_id_substitution": self.ids.substitutions[-1][2] if self.ids.substitutions else "",
                  "replan_requests_refused": str(len(self.replan_answers))}
        if bad:
            st.level, st.message = DiagnosticStatus.ERROR, f"engine failure with a bad failure_id: {bad[-1]}"
        else:
            st.level, st.message = DiagnosticStatus.OK, "ok"
        st.values = [KeyValue(key=k, value=v) for k, v in kv.items()]
        arr.status.append(st)
        self._pub_diag.publish(arr)
        self.diagnostics_published += 1  # not in `published` (that lists the TAL topics)
