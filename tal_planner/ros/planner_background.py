"""The planner node's background solves on the nominal ascent (a part of `PlannerNode`):
abort readiness (a plan to every site every readiness_period_s, per site, verdicts from the
warm-start table between rounds), the on-board bisection of the TAL window edges, the reach
margins, and what they publish: /abort/readiness, /abort/capability and the call-outs.

A mixin: its methods run on the node, under the node's lock, with the node's state (their
attributes are declared in `PlannerNode.__init__`).
"""
from __future__ import annotations

import math
import time

import tal_msgs_py as T
from tal_planner.onboard.capability import DIRECTIONS
from tal_planner.ros import convert as C
from tal_planner.ros.site_worker_process import YIELDING

__all__ = ["BackgroundSolves", "STALE_REACH_PERIODS"]

STALE_REACH_PERIODS = 3.0  # a reach-margin set started this many reach periods ago is dropped unfinished


class BackgroundSolves:
    """Readiness, bisection and reach-margin solves of `PlannerNode`, and their publications."""

    def _make_capability(self):
        """The capability tracker of the known sites, predicted from the warm-start table the
        workers use (warm_table; 'none': no prediction, windows from readiness alone)."""
        from tal_planner.onboard.capability import CapabilityTracker, table_verdicts
        from tal_planner.onboard.warm_table import AbortTable, table_path
        path = table_path(self.p["warm_table"], self.p["model"])
        predicted, self.table = {}, None  # (a re-configure whose load fails keeps no older table)
        if path is not None:
            try:
                table = AbortTable.load(path)
                predicted = table_verdicts(table)
                self.table = table
                self.get_logger().info(f"abort capability predicted from {path} (built {table.meta.get('built', '?')})")
            except (OSError, ValueError, KeyError) as exc:
                self.get_logger().error(f"abort capability: no prediction ({type(exc).__name__}: {exc}); "
                                        "windows from readiness verdicts only")
        return CapabilityTracker(list(self.sites) + list(self.unknown), predicted)  # unknown: never reachable

    def _publish_capability(self, t_now: float) -> None:
        """AbortCapability for state time t_now (never before the last one published: a readiness
        group can finish after a bisection result published a later time), and the "LAST <SITE>"
        call-outs due."""
        if self.capability is None or self._pub_cap is None or not self._active:
            return
        t_now = self._cap_t = max(float(t_now), self._cap_t)
        from tal_msgs.msg import AbortCapability
        from tal_planner.onboard.capability import SNAPSHOT_FIELDS
        rows = self.capability.snapshot(t_now)
        m = AbortCapability()
        m.header.stamp = C.now_stamp(self)
        m.header.frame_id = "earth"
        m.t_s = float(t_now)
        m.site_ids = [r["site_id"] for r in rows]
        m.reachable_now = [r["reachable_now"] for r in rows]
        for field in SNAPSHOT_FIELDS:
            setattr(m, field, [float(r[field]) for r in rows])
        m.binding = [r["binding"] for r in rows]
        m.margin_limits = [r["margin_limits"] for r in rows]
        self._pub_cap.publish(m)
        self._count(T.ABORT_CAPABILITY)
        for site, text in self.capability.callouts(t_now):
            self._emit_callout(site, text, t_now)

    def _drop_readiness(self) -> None:
        """Forget the readiness, bisection and reach solves in flight (a failure pre-empts them; a new flight)."""
        self.readiness_groups.clear()
        self.readiness_submitted.clear()
        self.boundary_pending.clear()
        self.reach_pending.clear()
        self.reach_partial.clear()

    def _maybe_boundary(self) -> None:
        """On-board bisection of the TAL windows ahead of now: for the first site whose worker is
        idle, with no readiness solve due, and an edge bracket ahead wider than
        boundary_tolerance_s (`CapabilityTracker.bisection_target`), plan a failure at the
        bracket's midpoint from the latest nominal state propagated there (in the worker); one
        such solve at a time over all sites (the workers share the cores: with six sites on 2
        cores, concurrent bisection solves left readiness plans 25 s old, latency_sweep). Pre-empted
        by a failure like a readiness solve, and by a readiness solve falling due (site_workers
        YIELD; it used to wait, and with six sites a late-edge solve left Moron's readiness 25 s
        old, latency_sweep); the bracket is asked again later. With no edge to refine, the reach
        margins (`_maybe_reach`) share the same slot."""
        if (not self.p.get("readiness_enabled") or self.pool is None or self.capability is None
                or self.active_failure is not None or self.latest_nominal is None or not self._active):
            return
        if self.boundary_pending or self.reach_pending:
            return  # one background solve at a time: the workers share the cores, readiness first
        st = self.latest_nominal[1]
        t_now, period = st["t0"], self.p["readiness_period_s"]
        tol = float(self.p.get("boundary_tolerance_s", 0.0) or 0.0)
        for s in self.sites:
            if (tol <= 0 or not self.pool.alive(s) or self.pool.busy(s)
                    or t_now - self.readiness_submitted.get(s, -math.inf) >= period):
                continue
            t_b = self.capability.bisection_target(s, t_now, tol)
            if t_b is None or t_b <= t_now + 1e-3:
                continue
            try:
                self.pool.submit(s, "boundary", st, weights=self.p["weights"], t_ahead=t_b)
                self.boundary_pending[s] = t_b
                return
            except (RuntimeError, OSError) as exc:
                self.get_logger().info(f"bisection for {s} at t={t_b:.1f} s not started: {exc}")
        self._maybe_reach(st)

    def _maybe_reach(self, st: dict) -> None:
        """Reach margins (`tal_planner.onboard.reach`) for the first site reachable now whose worker is
        idle with no readiness solve due: the next direction of the set being measured, or a new
        set from the latest nominal state when the last was started reach_period_s of state time
        ago or more. One direction per request (0.1-2 s), so a readiness solve falling due waits
        for at most one (and pre-empts it: site_workers YIELD). Called by `_maybe_boundary` (its
        preconditions hold, nothing else out)."""
        period_r = float(self.p.get("reach_period_s", 0.0) or 0.0)
        t_now, period = st["t0"], self.p["readiness_period_s"]
        if period_r <= 0:
            self.reach_partial.clear()
            return
        # the set in progress first, then the site whose margins are oldest
        for s in sorted(self.sites, key=lambda s: (s not in self.reach_partial, self.reach_tried.get(s, -math.inf))):
            now = self.capability.sites[s].now if s in self.capability.sites else None
            if now is None or not now.reachable:
                self.reach_partial.pop(s, None)  # lost: what was measured no longer holds
                continue
            if s in self.reach_partial and t_now - self.reach_partial[s]["t"] > STALE_REACH_PERIODS * period_r:
                self.reach_partial.pop(s)  # too old to be worth finishing: a new set from now
            if (not self.pool.alive(s) or self.pool.busy(s)
                    or t_now - self.readiness_submitted.get(s, -math.inf) >= period):
                continue
            part = self.reach_partial.get(s)
            if part is None:
                if t_now - self.reach_tried.get(s, -math.inf) < period_r:
                    continue
                part = self.reach_partial[s] = {"t": float(t_now), "state": dict(st), "margins": {}, "limits": {},
                                                "solve_time_s": 0.0}
                self.reach_tried[s] = float(t_now)
            d = next(d for d in DIRECTIONS if d not in part["margins"])
            try:
                self.pool.submit(s, "reach", part["state"], weights=self.p["weights"], directions=[d])
                self.reach_pending[s] = part["t"]
                return
            except (RuntimeError, OSError) as exc:
                self.get_logger().info(f"reach margin {d} for {s} at t={part['t']:.1f} s not started: {exc}")

    def _on_reach_result(self, res: dict) -> None:
        """One direction's reach margin: kept until the set is complete, which then joins the
        capability (re-published); a pre-empted direction is asked again at the next idle slot,
        a failed one ends the set (tried again after reach_period_s). The next background solve
        starts."""
        s, t = res["site_id"], float(res["t0"])
        pending = self.reach_pending.get(s)
        if pending is None or abs(pending - t) > 1e-6:
            return  # dropped at a failure or a new flight
        del self.reach_pending[s]
        part = self.reach_partial.get(s)
        if part is None:  # the site was lost meanwhile
            self._maybe_boundary()
            return
        part["solve_time_s"] += float(res.get("solve_time_s", 0.0))
        if res["status"] == "solved":
            part["margins"].update(res.get("margins") or {})
            part["limits"].update({d: v for d, v in (res.get("limits") or {}).items() if v})
        elif "pre-empted" not in res.get("reason", ""):
            self._end_reach_set(s, res["status"], res.get("reason", ""))
            self.get_logger().info(f"reach margins: {s} at t={t:.1f} s not measured: {res.get('reason', '')[:200]}")
        if s in self.reach_partial and all(d in part["margins"] for d in DIRECTIONS):
            self._end_reach_set(s, "solved", "")
            if self.capability is not None:
                self.capability.observe_margin(s, t, part["margins"], part["limits"])
            self.get_logger().info(f"reach margins: {s} at t={t:.1f} s: " + ", ".join(
                f"{d} {v:.0f} km" for d, v in part["margins"].items()) + f" ({part['solve_time_s']:.2f} s)")
            if self.latest_nominal is not None:
                self._publish_capability(self.latest_nominal[1]["t0"])
        self._maybe_boundary()

    def _end_reach_set(self, s: str, status: str, reason: str) -> None:
        """The site's margin set in progress ends (complete, or failed): into reach_log."""
        part = self.reach_partial.pop(s)
        self.reach_log.append({"site_id": s, "t_s": part["t"], "status": status, "margins": dict(part["margins"]),
                               "limits": dict(part["limits"]), "solve_time_s": part["solve_time_s"], "reason": reason})

    def _on_boundary_result(self, res: dict) -> None:
        """A bisection verdict: joins the capability's prediction (a plan or a proof only), the
        capability is re-published, and the next bisection solve starts."""
        s, t_b = res["site_id"], float(res["t0"])
        if self.boundary_pending.get(s) is None or abs(self.boundary_pending[s] - t_b) > 1e-6:
            return  # dropped at a failure or a new flight
        del self.boundary_pending[s]
        self.boundary_log.append({"site_id": s, "t_s": t_b, "status": res["status"],
                                  "solve_time_s": float(res.get("solve_time_s", math.nan))})
        if res["status"] in ("solved", "infeasible") and self.capability is not None:
            self.capability.observe_ahead(s, t_b, res["status"] == "solved")
            self.get_logger().info(f"bisection: {s} at t={t_b:.1f} s {'reachable' if res['status'] == 'solved' else 'NOT reachable'}"
                                   f" ({res.get('solve_time_s', math.nan):.2f} s)")
            if self.latest_nominal is not None:
                self._publish_capability(self.latest_nominal[1]["t0"])
        else:
            self.get_logger().info(f"bisection: {s} at t={t_b:.1f} s {res['status']}: {res.get('reason', '')[:120]}")
        self._maybe_boundary()

    def _maybe_readiness(self, st: dict) -> None:
        """Start a readiness solve, from this nominal state, for every site whose worker is idle
        (or only busy with a bisection or reach-margin solve, which yields to it: site_workers
        YIELD) and whose latest readiness solve is a period old or more. Per site: a site still
        solving (a slow or cold solve) does not stop the rounds of the others."""
        if not self.p.get("readiness_enabled") or self.pool is None:
            return
        period, t = self.p["readiness_period_s"], st["t0"]
        due = [s for s in self.sites if self.pool.alive(s) and self.pool.outstanding_kinds(s) <= set(YIELDING)
               and t - self.readiness_submitted.get(s, -math.inf) >= period]
        if not due:
            return
        # registered before the submissions (a result can come back at once); sites due later
        # at the same state time join the group already there
        group = self.readiness_groups.setdefault(t, {"t": t, "wall": time.perf_counter(), "pending": set(),
                                                     "results": {}, "down": {}})
        group["down"].update({s: "planner worker not running" for s in self.sites if not self.pool.alive(s)})
        for s in due:
            group["pending"].add(s)
            self.readiness_submitted[s] = t
            try:
                self.pool.submit(s, "readiness", st, weights=self.p["weights"])
            except (RuntimeError, OSError) as exc:  # died meanwhile: the group says so
                group["pending"].discard(s)
                group["down"][s] = f"planner worker not running: {exc}"
        if not group["pending"]:
            self._finish_readiness(group)

    def _callout(self, site: str, reachable: bool, t: float) -> None:
        """Call out a crossed TAL boundary, once per crossing: "TAL <SITE> AVAILABLE" when a site's
        readiness verdict becomes reachable, "NEGATIVE <SITE>" when it stops being (logged,
        published on /abort/callouts, recorded). "LAST <SITE>": `_publish_capability`."""
        prev = self.readiness_reachable.get(site)
        self.readiness_reachable[site] = reachable
        if (prev is None and not reachable) or prev == reachable:
            return  # no crossing (a site never reachable yet is not called out)
        name = site.upper().replace("_", " ")
        self._emit_callout(site, f"TAL {name} AVAILABLE" if reachable else f"NEGATIVE {name}", t)

    def _emit_callout(self, site: str, text: str, t: float) -> None:
        self.callouts.append({"t_s": float(t), "site_id": site, "text": text})
        self.get_logger().warning(f"CALL-OUT: {text} (t={t:.1f} s)")
        if self._pub_callout is not None and self._active:
            from std_msgs.msg import String
            self._pub_callout.publish(String(data=f"{text} (t={t:.1f} s)"))
            self._count(C.CALLOUTS)

    def _finish_readiness(self, r: dict) -> None:
        """Publish the SiteReachability of a finished group: its sites, the sites whose worker was
        down when it started, and the unknown sites."""
        self.readiness_groups.pop(r["t"], None)
        if self._pub_ready is None or not self._active:
            return
        rows = []
        for s in [s for s in self.sites if s in r["results"] or s in r["down"]] + list(self.unknown):
            res = r["results"].get(s)
            if res is None:
                rows.append((s, False, math.nan, self.unknown.get(s) or r["down"].get(s, "planner worker not running")))
            else:
                ok = res["status"] == "solved"
                rows.append((s, ok, res["score_total"] if ok else math.nan, "" if ok else f"{res['status']}: {res['reason']}"))
        self._publish_reachability(r["t"], rows, "readiness")
        wall = time.perf_counter() - r["wall"]
        self.readiness_log.append({"t": r["t"], "wall_s": wall, "sites": {s: (ok, c) for s, ok, c, _w in rows}})
        self.get_logger().info(f"readiness t={r['t']:.1f} s ({wall:.1f} s wall): " + ", ".join(
            f"{s} {'OK %.3f' % c if ok else 'NO'}" for s, ok, c, _w in rows))
        self._publish_capability(r["t"])

    def _publish_reachability(self, t: float, rows: list[tuple], source: str) -> None:
        """One SiteReachability for state time t: rows (site, reachable?, cost, reason)."""
        from tal_msgs.msg import SiteReachability
        m = SiteReachability()
        m.header.stamp = C.now_stamp(self)
        m.header.frame_id = "earth"
        m.t_s = float(t)
        m.site_ids = [r[0] for r in rows]
        m.reachable = [bool(r[1]) for r in rows]
        m.cost = [float(r[2]) for r in rows]
        m.reason = [r[3] for r in rows]
        m.source = source
        self._pub_ready.publish(m)
        self._count(T.ABORT_READINESS)

    def _readiness_from_table(self, st: dict) -> None:
        """The warm-start table's verdicts for this nominal state (`AbortTable.verdict_for`: the state
        is an entry's failure state moved on by at most 5 s): for each site whose worker loaded the
        table (its NLP checked) and whose newest verdict is older than the entry, the entry (solved
        with its cost, or infeasible) is its readiness verdict for the entry's time. One
        SiteReachability (source "table") per entry time; a readiness solve from a later state
        replaces it. Parameter readiness_from_table."""
        if (not self.p.get("readiness_enabled") or not self.p.get("readiness_from_table", True)
                or self.table is None or self.pool is None or self._pub_ready is None or not self._active):
            return
        got: dict[float, dict] = {}
        for s in self.sites:
            if not self.pool.has_table(s):
                continue
            v = self.table.verdict_for(s, st)
            if v is not None and v[0] > self.readiness_verdicts.get(s, (-math.inf,))[0] + 1e-9:
                got.setdefault(v[0], {})[s] = v
        for t, vs in sorted(got.items()):
            self.readiness_verdicts.update(vs)
            self.verdict_source.update({s: "table" for s in vs})
            # (the unknown sites too, as in a readiness round's: never reachable, with the reason)
            self._publish_reachability(t, [(s, ok, c, "" if ok else f"infeasible: the warm-start table's verdict for "
                                            f"the nominal state of t={t:.1f} s") for s, (_t, ok, c) in vs.items()]
                                       + [(s, False, math.nan, why) for s, why in self.unknown.items()], "table")
            self.get_logger().info(f"readiness t={t:.1f} s from the warm-start table: " + ", ".join(
                f"{s} {'OK %.3f' % c if ok else 'NO'}" for s, (_t, ok, c) in vs.items()))
