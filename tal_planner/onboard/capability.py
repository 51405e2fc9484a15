"""Abort capability on board: per site, reachable now, and its TAL window in failure time.

A *window* is an interval of failure times (sim s of the second stage) in which a TAL to the
site is feasible. Its edges come from verdicts at known failure times — a plan (reachable) or an
infeasibility proof (not) — each edge bracketed by the two neighbouring verdicts that differ,
placed at the bracket's midpoint, with half its width as the uncertainty.

Where the verdicts come from:
* **before flight** (the prediction): the shipped warm-start table (`abort_table`): a verdict
  every 10 s along the nominal ascent, planned on the ground with the onboard planner;
* **in flight**: every abort-readiness verdict (a plan or a proof from the vehicle's own nominal
  state, every readiness period). The past is what readiness found; the future is what the
  table predicts: the verdicts in use are the table's before the first readiness verdict, the
  readiness verdicts, then the table's after the newest one. A readiness verdict that
  disagrees with the prediction therefore moves the edge (its bracket is then the readiness
  time and the next predicted time), as a bisection step would, at no extra solve.

* **ahead of now** (the on-board bisection): the planner node plans, when a site's worker is
  idle, a failure later on this ascent (its predicted nominal state) at the midpoint of the
  nearest edge bracket ahead of now wider than the tolerance (`BISECTION_TOL_S`); each verdict
  joins the prediction (`SiteCapability.observe_ahead`), halving that bracket. Readiness
  verdicts still replace the prediction as the vehicle passes.

Call-outs (`CapabilityTracker.callouts`): "LAST <SITE>" once per window, when the time left to
its predicted close is at most `LAST_LEAD_S` while the site is reachable now (the last
readiness period in which a TAL there is still available); "TAL <SITE> AVAILABLE" and
"NEGATIVE <SITE>" are the planner node's, on each crossing of the readiness verdict.

ROS-free; the planner node publishes `CapabilityTracker.snapshot` as tal_msgs/AbortCapability.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

__all__ = ["BISECTION_TOL_S", "LAST_LEAD_S", "Point", "windows", "SiteCapability", "CapabilityTracker", "table_verdicts"]

LAST_LEAD_S = 10.0  # one readiness period: "LAST" is the last round before the predicted close
BISECTION_TOL_S = 2.0  # an edge is refined ahead of now until its bracket is at most this wide (+- 1 s)
T_END_S = 386.988   # end of the second stage on the nominal ascent (the thesis's 100 % point)
# the float fields of a snapshot row (= tal_msgs/AbortCapability's float arrays)
SNAPSHOT_FIELDS = ("verdict_t_s", "cost_now", "window_open_s", "window_open_uncertainty_s", "window_close_s",
                   "window_close_uncertainty_s", "time_to_close_s", "downrange_miss_km", "crossrange_miss_km",
                   "margin_t_s", "downrange_spare_long_km", "downrange_spare_short_km", "crossrange_spare_left_km",
                   "crossrange_spare_right_km")
# the reach margins' directions (`tal_planner.onboard.reach` measures them; defined here, where the node
# process needs them, so that it need not import the NLP code) -> their snapshot fields
DIRECTIONS = ("long", "short", "left", "right")
MARGIN_FIELDS = dict(zip(DIRECTIONS, ("downrange_spare_long_km", "downrange_spare_short_km",
                                      "crossrange_spare_left_km", "crossrange_spare_right_km")))


@dataclass(frozen=True)
class Point:
    """One verdict: failure time [s], reachable?, and where it came from ("table" | "readiness" |
    "ahead": the on-board bisection)."""
    t: float
    reachable: bool
    source: str = "table"


def windows(points, t_lo: float = 0.0, t_hi: float = T_END_S) -> list[dict]:
    """Reachable intervals of failure time from verdicts (any order): [{open_s, open_unc_s,
    close_s, close_unc_s}], an edge at its bracket's midpoint with half its width as the
    uncertainty; a window reachable at the first (last) verdict opens at t_lo (closes at t_hi)
    with uncertainty 0 (nothing is known outside the verdicts: the second stage's ends)."""
    ps = sorted(points, key=lambda p: p.t)
    out, cur = [], None
    for a, b in zip([None] + ps, ps):
        if b.reachable and (a is None or not a.reachable):
            cur = ({"open_s": t_lo, "open_unc_s": 0.0} if a is None else
                   {"open_s": 0.5 * (a.t + b.t), "open_unc_s": 0.5 * (b.t - a.t)})
        if a is not None and a.reachable and not b.reachable:
            cur.update(close_s=0.5 * (a.t + b.t), close_unc_s=0.5 * (b.t - a.t))
            out.append(cur)
            cur = None
    if cur is not None:
        cur.update(close_s=t_hi, close_unc_s=0.0)
        out.append(cur)
    return out


@dataclass
class SiteCapability:
    """One site: the predicted verdicts, the readiness verdicts seen, the latest one's figures."""
    site_id: str
    predicted: list[Point] = field(default_factory=list)
    observed: list[Point] = field(default_factory=list)
    cost_now: float = math.nan
    miss: dict = field(default_factory=dict)   # unreachable now: planner.reach_miss of the proof
    binding: str = ""
    ahead: list[Point] = field(default_factory=list)  # on-board bisection verdicts (predicted states)
    margin: dict = field(default_factory=dict)  # reach margins {direction: spare km} (tal_planner.onboard.reach)
    margin_t: float = math.nan                  # the state time they were measured at [s]
    margin_limits: dict = field(default_factory=dict)  # {direction: what stopped it if not the vehicle}

    def observe_margin(self, t: float, spare: dict, limits: dict | None = None) -> None:
        """Reach margins measured at state time t ({direction: km}). Ignored when older than the
        ones held or than the newest unreachable verdict (measured before the site was lost), or
        when the site is not reachable now. Shown only while it stays reachable (`margins_now`)."""
        lost = max((p.t for p in self.observed if not p.reachable), default=-math.inf)
        if self.now is None or not self.now.reachable or float(t) <= lost or float(t) < self.margin_t:
            return  # (margin_t NaN: none held, the last test is False)
        self.margin, self.margin_t = {d: float(v) for d, v in spare.items()}, float(t)
        self.margin_limits = {d: str(v) for d, v in (limits or {}).items() if v}

    def margins_now(self) -> tuple[float, dict]:
        """(state time, {direction: km}) of the margins, or (NaN, {}) when none is held: the site
        is not reachable now or none was measured since it became so (`observe_margin` takes
        them only for a site reachable now; an unreachable verdict clears them)."""
        return (self.margin_t, self.margin) if self.margin else (math.nan, {})

    def observe_ahead(self, t: float, reachable: bool) -> None:
        """A verdict for a failure at t later on this ascent, planned from its predicted state
        (the on-board bisection): it joins the prediction, replacing a predicted one at t."""
        self.ahead = sorted([p for p in self.ahead if abs(p.t - t) > 1e-6] + [Point(float(t), bool(reachable), "ahead")],
                            key=lambda p: p.t)

    def prediction(self) -> list[Point]:
        """The table's verdicts with the bisection's in between (a bisection verdict wins a tie)."""
        return sorted([p for p in self.predicted if all(abs(p.t - a.t) > 1e-6 for a in self.ahead)] + self.ahead,
                      key=lambda p: p.t)

    def bisection_target(self, t_now: float, tol_s: float = BISECTION_TOL_S) -> float | None:
        """The failure time to plan next to refine an edge ahead of now: the midpoint of the first
        bracket (neighbouring verdicts that differ) whose part after t_now is wider than tol_s;
        None when every edge ahead is known to tol_s."""
        ps = self.points()
        for a, b in zip(ps, ps[1:]):
            if a.reachable == b.reachable or b.t <= t_now:
                continue
            lo = max(a.t, t_now)
            if b.t - lo > tol_s:
                return 0.5 * (lo + b.t)
        return None

    def observe(self, t: float, reachable: bool, cost: float = math.nan, miss: dict | None = None,
                binding: str = "") -> None:
        """A readiness verdict at state time t (a plan or an infeasibility proof; not a failed
        solve). Verdicts older than the newest are kept for the past but do not move 'now'."""
        self.observed = [p for p in self.observed if abs(p.t - t) > 1e-6] + [Point(float(t), bool(reachable), "readiness")]
        self.observed.sort(key=lambda p: p.t)
        if float(t) >= self.observed[-1].t - 1e-6:
            self.cost_now = float(cost) if reachable else math.nan
            self.miss = {} if reachable else dict(miss or {})
            self.binding = "" if reachable else binding
            if not reachable:  # margins measured while it was reachable are no longer true
                self.margin, self.margin_t, self.margin_limits = {}, math.nan, {}

    @property
    def now(self) -> Point | None:
        """The newest readiness verdict (None before the first)."""
        return self.observed[-1] if self.observed else None

    def points(self) -> list[Point]:
        """Verdicts in use: predicted before the first readiness verdict, readiness, predicted after the newest."""
        pred = self.prediction()
        if not self.observed:
            return pred
        lo, hi = self.observed[0].t, self.observed[-1].t
        return [p for p in pred if p.t < lo - 1e-6] + self.observed + [p for p in pred if p.t > hi + 1e-6]

    def window_for(self, t: float) -> dict | None:
        """The window holding failure time t, else the next one after t, else None."""
        ws = windows(self.points())
        for w in ws:
            if w["close_s"] >= t:
                return w
        return None

    def surely_open(self, t: float) -> bool:
        """True when a failure at t is inside a window between its edges' brackets: no later than
        the window's last reachable verdict before its closing edge and no earlier than its first
        (what is known reachable, not merely not known closed). A window still reachable at the
        last verdict runs to the end of the second stage (`windows`: nothing is known after it)."""
        return any(w["open_s"] + w["open_unc_s"] <= t <= w["close_s"] - w["close_unc_s"]
                   for w in windows(self.points()))

    def closed_for(self, t: float) -> bool:
        """True when a failure at t is outside every window by more than the edges' uncertainty
        (the decision need not wait for this site)."""
        ws = windows(self.points())
        if not ws and not self.points():
            return False  # nothing known: not closed
        for w in ws:
            if w["open_s"] - w["open_unc_s"] <= t <= w["close_s"] + w["close_unc_s"]:
                return False
        return True


def table_verdicts(table) -> dict[str, list[Point]]:
    """Per site, the shipped warm-start table's verdicts as predicted points (solved = reachable,
    infeasible = not; a grid time not stored, e.g. a failed plan, is no verdict)."""
    from tal_planner.onboard.warm_table import STATUS
    return {sid: [Point(float(t), STATUS[int(s)] == "solved") for t, s in zip(e.t, e.status)]
            for sid, e in table.sites.items()}


class CapabilityTracker:
    """Capability of a set of sites along one flight (planner node state; ROS-free)."""

    def __init__(self, site_ids, predicted: dict[str, list[Point]] | None = None, last_lead_s: float = LAST_LEAD_S):
        predicted = predicted or {}
        self.sites = {s: SiteCapability(s, list(predicted.get(s, []))) for s in site_ids}
        self.last_lead_s = float(last_lead_s)
        self._last_called: set[str] = set()  # sites called "LAST" in their current window

    def reset(self) -> None:
        """A new flight: forget the readiness and bisection verdicts (both planned from the flight's
        own states) and the call-outs; the table's prediction stays."""
        for c in self.sites.values():
            c.observed, c.ahead, c.cost_now, c.miss, c.binding = [], [], math.nan, {}, ""
            c.margin, c.margin_t, c.margin_limits = {}, math.nan, {}
        self._last_called.clear()

    def observe(self, site_id: str, t: float, reachable: bool, **kw) -> None:
        """A readiness verdict for site_id (SiteCapability.observe); unreachable ends its window
        (a later window gets its own "LAST")."""
        if site_id in self.sites:
            self.sites[site_id].observe(t, reachable, **kw)
            if not self.sites[site_id].now.reachable:
                self._last_called.discard(site_id)

    def observe_ahead(self, site_id: str, t: float, reachable: bool) -> None:
        """A bisection verdict for site_id at failure time t ahead (SiteCapability.observe_ahead)."""
        if site_id in self.sites:
            self.sites[site_id].observe_ahead(t, reachable)

    def observe_margin(self, site_id: str, t: float, spare: dict, limits: dict | None = None) -> None:
        """Reach margins for site_id measured at state time t (SiteCapability.observe_margin)."""
        if site_id in self.sites:
            self.sites[site_id].observe_margin(t, spare, limits)

    def bisection_target(self, site_id: str, t_now: float, tol_s: float = BISECTION_TOL_S) -> float | None:
        c = self.sites.get(site_id)
        return None if c is None else c.bisection_target(t_now, tol_s)

    def callouts(self, t_now: float) -> list[tuple[str, str]]:
        """'LAST <SITE>' for every site reachable now whose window (not the second stage's end)
        closes within last_lead_s of t_now, once per window: (site_id, text), in site order."""
        out = []
        for sid, c in self.sites.items():
            now = c.now
            if now is None or not now.reachable:
                continue
            w = c.window_for(t_now)
            if w is None or w["close_s"] >= T_END_S - 1e-6 or w["open_s"] > t_now:
                continue
            if w["close_s"] - t_now <= self.last_lead_s and sid not in self._last_called:
                self._last_called.add(sid)
                out.append((sid, f"LAST {sid.upper().replace('_', ' ')}"))
        return out

    def snapshot(self, t_now: float) -> list[dict]:
        """Per site (in order; keys = the fields of tal_msgs/AbortCapability, SNAPSHOT_FIELDS): reachable now, verdict time, cost now, the window holding t_now
        or the next one (open/close with uncertainty, time to close), and for an unreachable site
        what its closest reachable plan misses (downrange + long / crossrange + left, km); for a
        reachable one its reach margins (km to spare, with their state time)."""
        rows = []
        for sid, c in self.sites.items():
            now, w = c.now, c.window_for(t_now)
            nan = math.nan
            margin_t, margin = c.margins_now()
            rows.append({
                "site_id": sid, "reachable_now": bool(now.reachable) if now else False,
                "verdict_t_s": now.t if now else nan, "cost_now": c.cost_now,
                "window_open_s": w["open_s"] if w else nan, "window_open_uncertainty_s": w["open_unc_s"] if w else nan,
                "window_close_s": w["close_s"] if w else nan, "window_close_uncertainty_s": w["close_unc_s"] if w else nan,
                "time_to_close_s": (w["close_s"] - t_now) if w else nan,
                "downrange_miss_km": float(c.miss.get("downrange_km", nan)),
                "crossrange_miss_km": float(c.miss.get("crossrange_km", nan)), "binding": c.binding,
                "margin_t_s": margin_t, **{f: float(margin.get(d, nan)) for d, f in MARGIN_FIELDS.items()},
                "margin_limits": "; ".join(f"{d}: {v}" for d, v in c.margin_limits.items()) if margin else "",
                "predicted": bool(c.predicted)})
        return rows
