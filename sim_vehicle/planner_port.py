"""Where a closed-loop flight's plans come from: the port (`PlannerPort`) and the port that
calls `AbortPlanner` in this process (`InProcessPlanner`: the Monte Carlo, the tests; the
simulated-vehicle node supplies one that talks ROS). The failure plan is decided as the
decision node decides (`onboard.decision_rule`), from emulated abort readiness.
"""
from __future__ import annotations

import math
import time
import weakref

from tal_planner.onboard.decision_rule import DEFAULT_GRACE_S, decision_time

__all__ = ["PlannerPort", "InProcessPlanner", "NO_SITE_REACHABLE", "oms_replan_state"]

# the failure plan's answer when every site's plan is infeasible (a verdict on each): no TAL exists
# from this state, which is the truth, unlike a solver's failure or a timeout
NO_SITE_REACHABLE = "no TAL site reachable: every site's plan infeasible"


class PlannerPort:
    """Where plans come from. `request(kind, state, t)` starts planning ("abort": from an
    ascent state dict, "entry": from an entry state dict); `result(block)` returns the
    finished answer {phases, site_id, wall_s} (phases None: no plan) or None while pending."""

    def request(self, kind: str, state: dict, t: float, site_id: str | None = None):
        raise NotImplementedError

    def result(self, block: bool = False):
        raise NotImplementedError

    def provisional(self):
        """The provisional plan of the failure (a fresh readiness plan, published at the failure
        instant) once it is in, as {phases, site_id, t_state, ...}, each at most once; None
        while there is none (a port without one: always)."""
        return None

    def readiness_cutoff(self, state: dict, t: float) -> float | None:
        """The cut-off energy [J/kg] the fresh readiness plans ask of the two engines for a failure
        at t in `state` (the bridge stops there, `ClosedLoop.bridge_cutoff_readiness`); None:
        not known (a port without readiness: the nominal cut-off)."""
        return None


# planner -> {(site, t_r, weights): (warm start, feasible?)}: per planner object, not per id()
# (an id is reused once its object is gone)
_READINESS_CACHE: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()
_PREDICTED: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()  # warm-start table -> capability.table_verdicts


class InProcessPlanner(PlannerPort):
    """`AbortPlanner` called in this process: the failure plan to each site (cheapest feasible
    wins), ascent and entry re-plans to the chosen site warm-started from the last plan. The
    call blocks; its wall time is the measured latency. For the failure plan the planner node
    solves the sites in parallel workers and the decision node decides by `decision_rule`, so
    the latency is that decision's time: the slowest site's, except that once a feasible plan
    is in, a site the readiness plan found unreachable, or whose TAL window (the abort
    capability: the warm-start table's prediction moved by that readiness verdict) does not hold
    the failure, is not waited for, nor any site more than decision_grace_s (nor chosen if later). In-flight re-plans stop after replan_deadline_s of
    wall (planner.REPLAN_DEADLINE_S, 15 s; 0 = none): answered "no plan", the vehicle flies on.

    readiness_period_s > 0 emulates the planner node's abort readiness: on the nominal ascent
    it plans to every site every period (from the nominal state at t = k * period), and a
    failure's plan to a site is warm-started from that site's latest readiness plan finished
    before the failure, i.e. from t_r = the latest k * period <= t_request - readiness_lag_s
    (lag: the round's own solve time on board, 0.6-0.8 s measured for two sites; 2 s allows 2.5x).
    Readiness plans are solved cold once per (site, t_r) and kept for the process (the nominal
    ascent is the same for every flight); their time is not latency (they precede the failure).
    As in the node, an infeasible readiness plan's elastic solution is the warm start.
    0: every failure plan cold."""

    def __init__(self, sites=("senegal", "spain"), planner=None, veh=None, weights=(1.0, 1.0, 1.0),
                 readiness_period_s: float = 0.0, readiness_lag_s: float = 2.0, nominal=None,
                 decision_grace_s: float = DEFAULT_GRACE_S, replan_deadline_s: float | None = None):
        from tal_planner.onboard.planner import AbortPlanner
        from tal_planner.vehicle.sites import get_site
        self.planner = planner or AbortPlanner(veh)
        self.sites = [get_site(s) for s in sites]
        self.weights = weights
        self.readiness_period_s, self.readiness_lag_s = float(readiness_period_s), float(readiness_lag_s)
        self.decision_grace_s = float(decision_grace_s)
        from tal_planner.onboard.planner import REPLAN_DEADLINE_S
        self.replan_deadline_s = float(REPLAN_DEADLINE_S if replan_deadline_s is None else replan_deadline_s)
        if self.readiness_period_s > 0 and nominal is None:
            from tal_planner.onboard.propagate import nominal as _nom
            nominal = _nom(self.planner.veh.model)
        self.nominal = nominal
        self.warm = None
        self._res = None
        self._prov = None                # the provisional plan of the last failure request
        self.outcomes: list = []
        self.failure_statuses: dict[str, str] = {}  # site id -> the failure plan's status
        self.readiness_used: dict = {}   # site id -> t_r of the readiness plan warm-starting the failure plan
        self.readiness_unreachable: set = set()  # sites that readiness plan was infeasible for
        self.readiness_verdict: dict = {}  # site id -> (t_r, reachable) of the readiness plan used
        self.window_closed_for: set = set()  # sites whose TAL window did not hold the last failure
        self.waited_for: set = set()     # sites the last failure decision waited for (decision_rule)
        self.cpu_s = 0.0                 # process CPU of the requests answered (failure plan, re-plans)
        self.readiness_cpu_s = 0.0       # ... of the readiness plans solved for them (once per process)

    def _readiness(self, site, t_request: float):
        """(t_r, warm start, reachable?, cost) of the site's latest readiness plan finished
        before a request at t_request (None: readiness off, or no round finished yet)."""
        if self.readiness_period_s <= 0:
            return None
        lo, hi = float(self.nominal.t[0]), float(self.nominal.t[-1])
        k = math.floor((min(t_request, hi) - self.readiness_lag_s - lo) / self.readiness_period_s + 1e-9)
        if k < 0:
            return None  # no readiness round had finished yet
        t_r = lo + k * self.readiness_period_s
        cache = _READINESS_CACHE.setdefault(self.planner, {})
        key = (site.id, round(t_r, 6), tuple(self.weights))
        if key not in cache:
            c0 = time.process_time()
            o = self.planner.plan(self.nominal.state_at(t_r), site, self.weights, spline_score=False)
            cache[key] = (o.solution if o.status == "solved" else o.elastic, o.feasible, float(o.cost))
            self.readiness_cpu_s += time.process_time() - c0
        return (t_r, *cache[key])

    def readiness_warm(self, site, t_request: float, r=None):
        """The warm start a failure at t_request gets for `site` from readiness (None: cold);
        r: its `_readiness` tuple if already looked up."""
        r = self._readiness(site, t_request) if r is None else r
        if r is None:
            return None
        t_r, warm, reachable, _cost = r
        self.readiness_used[site.id] = t_r
        self.readiness_verdict[site.id] = (t_r, bool(reachable))
        if not reachable:
            self.readiness_unreachable.add(site.id)
        return warm

    def _fresh_readiness(self, state: dict, t: float, ready: dict):
        """([(cost, site id, age, distance)] cheapest first, {site id: plan}) of the feasible
        readiness plans (`ready`: site id -> `_readiness` tuple or None) fresh for a failure at t
        in `state` (ascent state dict) by `decision_rule.fresh_plans` (within
        PROVISIONAL_MAX_AGE_S / _DISTANCE_M): the decision node's provisional-plan rule."""
        from tal_planner.onboard.decision_rule import PROVISIONAL_MAX_AGE_S, PROVISIONAL_MAX_DISTANCE_M, fresh_plans
        plans, sols = {}, {}
        for sid, r in ready.items():
            if r is not None and r[2]:
                t_r, sols[sid], _ok, cost = r
                plans[sid] = (cost, dict(self.nominal.state_at(t_r), t=t_r))
        ok, _why = fresh_plans(plans, t, state, PROVISIONAL_MAX_AGE_S, PROVISIONAL_MAX_DISTANCE_M)
        return ok, sols

    def _provisional_plan(self, state: dict, t: float, ready: dict):
        """The decision node's provisional plan for a failure at t in `state` (ascent state dict):
        the cheapest fresh feasible readiness plan (`_fresh_readiness`), as {phases, site_id,
        t_state, age_s, distance_m, cost}; None if no plan is fresh."""
        ok, sols = self._fresh_readiness(state, t, ready)
        if not ok:
            return None
        cost, sid, age, dist = ok[0]
        return {"phases": dict(sols[sid].phases), "site_id": sid, "t_state": t - age, "age_s": age,
                "distance_m": dist, "cost": cost}

    def readiness_cutoff(self, state: dict, t: float) -> float | None:
        """The highest main-engine cut-off energy v^2/2 - mu/r [J/kg] among the fresh feasible
        readiness plans for a failure at t in `state` (`_fresh_readiness`) of the sites whose TAL
        window surely holds the failure (`SiteCapability.surely_open`), the most any of them asks
        of the two engines; None without one (readiness off, no warm-start table to know the
        windows by, none fresh, feasible and sure)."""
        if self.readiness_period_s <= 0:
            return None
        ready = {s.id: self._readiness(s, t) for s in self.sites}
        # only the sites whose window surely holds the failure (no later than its last reachable
        # verdict): in the band of a closing edge, or past it, the engines press on, since a cut-off
        # there would give up the press to the nominal cut-off if no site proves reachable
        # (measured at 8583027: a failure at 380.2 s cut off at once, 1.16 MJ/kg short, no TAL)
        for s in self.sites:
            self.readiness_warm(s, t, ready[s.id])  # (its verdict moves the capability, as in the node)
        sure = {s.id for s in self.sites if (c := self._capability(s)) is not None and c.surely_open(float(t))}
        ok, sols = self._fresh_readiness(state, t, {sid: r for sid, r in ready.items() if sid in sure})
        mu = self.planner.veh.mu
        es = [0.5 * xf[3] * xf[3] - mu / xf[0] for xf in (sols[sid].phases["ascent"].x[-1] for _c, sid, _a, _d in ok)]
        return max(es) if es else None

    def provisional(self):
        """The provisional plan of the last failure request (once; None if there is none)."""
        p, self._prov = self._prov, None
        return p

    def _capability(self, site):
        """The site's abort capability as the planner node has it: predicted from the planner's
        warm-start table, moved by the readiness verdict used (None without a table)."""
        from tal_planner.onboard.capability import SiteCapability, table_verdicts
        table = getattr(self.planner, "table", None)
        if table is None:
            return None
        pred = _PREDICTED.get(table)
        if pred is None:
            pred = _PREDICTED[table] = table_verdicts(table)
        c = SiteCapability(site.id, pred.get(site.id, []))
        if site.id in self.readiness_verdict:
            c.observe(*self.readiness_verdict[site.id])
        return c

    def window_closed(self, site, t_fail: float) -> bool:
        """Does the site's TAL window (`_capability`) not hold a failure at t_fail? (False without
        a table: nothing predicted.)"""
        c = self._capability(site)
        return c is not None and c.closed_for(float(t_fail))

    def _plan_request(self, kind, state, t, site_id, get_site, stop):
        """(plan or None if none feasible, decision time [s] of a failure plan else None) of one
        request; `stop` bounds the in-flight re-plans."""
        if kind == "abort" and (site_id is None or self.warm is None):
            return self._failure_plan(state, t)
        # an in-flight re-plan of the chosen site, warm from the plan being flown: ascent
        # ("abort"), from the orbiter after tank separation ("oms": the abort problem from a
        # mated state with no main-engine propellant, its ascent phase of zero length), or the
        # glide ("entry")
        st = (state if kind == "abort" else oms_replan_state(state, self.planner.veh) if kind == "oms"
              else dict(state, phase="entry"))
        best = self.planner.plan(st, get_site(site_id), self.weights, warm=self.warm, spline_score=False,
                                 should_stop=stop, in_flight=True)
        self.outcomes.append(best)
        return (best if best.feasible else None), None

    def _failure_plan(self, state, t):
        """The failure plan to every site, decided as the decision node does: (plan, decision time)."""
        answers, outs = {}, {}
        ready = {s.id: self._readiness(s, t) for s in self.sites}  # the latest readiness round's, per site
        try:
            self._prov = self._provisional_plan(state, t, ready)
        except (KeyError, TypeError, ValueError) as exc:  # never at the failure plan's expense
            self._prov, self.provisional_error = None, f"{type(exc).__name__}: {exc}"
        self.readiness_unreachable, self.readiness_verdict = set(), {}
        for s in self.sites:
            warm = self.readiness_warm(s, t, ready[s.id])
            ws = time.perf_counter()
            o = self.planner.plan(state, s, self.weights, warm=warm, spline_score=False)
            answers[s.id], outs[s.id] = (time.perf_counter() - ws, o.feasible), o
            self.outcomes.append(o)
        self.failure_statuses = {sid: o.status for sid, o in outs.items()}
        # the planner node solves the sites side by side, one worker each, and the decision
        # node decides by decision_rule: latency is the time of that decision (at most the
        # slowest site's), not the sum this process spends on the sites one after another
        self.window_closed_for = {s.id for s in self.sites if self.window_closed(s, t)}
        ready_costs = {sid: r[3] for sid, r in ready.items() if r is not None and r[2]}  # as the decision node has them
        t_dec, self.waited_for = decision_time(answers, self.readiness_unreachable | self.window_closed_for,
                                               self.decision_grace_s, costs={k: o.cost for k, o in outs.items()},
                                               readiness_costs=ready_costs)
        best = min((outs[s.id] for s in self.sites if s.id in self.waited_for and outs[s.id].feasible),
                   key=lambda o: o.cost, default=None)
        return best, t_dec

    def request(self, kind, state, t, site_id=None):
        from tal_planner.vehicle.sites import get_site
        from tal_planner.onboard.planner import PlanInterrupted, deadline
        w, c0, r0 = time.perf_counter(), time.process_time(), self.readiness_cpu_s
        t_dec, why = None, "no feasible plan"
        stop = deadline(self.replan_deadline_s) if self.replan_deadline_s > 0 else None
        try:
            best, t_dec = self._plan_request(kind, state, t, site_id, get_site, stop)
        except PlanInterrupted:  # (failure plans have no deadline: the decision's rule bounds them)
            best, why = None, f"stopped at the {self.replan_deadline_s:g} s re-plan deadline"
        if t_dec is not None:  # the failure plan: latency = the decision's time
            w = time.perf_counter() - t_dec
        if best is not None:
            self.warm = best.solution
        elif kind == "abort" and t_dec is not None and set(self.failure_statuses.values()) == {"infeasible"}:
            why = NO_SITE_REACHABLE  # a verdict on every site, not a solver's failure or a timeout
        self.cpu_s += time.process_time() - c0 - (self.readiness_cpu_s - r0)
        self._res = {"phases": dict(best.solution.phases) if best else None,
                     "site_id": best.site.id if best else site_id, "wall_s": time.perf_counter() - w,
                     "reason": best.reason if best else why}

    def result(self, block=False):
        r, self._res = self._res, None
        return r


def oms_replan_state(st: dict, veh) -> dict:
    """Planner state {t0, r, theta, phi, v, gamma, chi, m1, m2} of the orbiter after tank
    separation (an OMS_STATES dict with m, or an ascent dict with m1, m2): m1 = 0, so the
    abort problem's ascent phase has zero length and the plan is OMS phase + glide."""
    out = {k: float(st[k]) for k in ("t0", "r", "theta", "phi", "v", "gamma", "chi")}
    m2 = float(st["m"]) - veh.orbiter_inert_mass if "m" in st else float(st["m2"])
    out.update(m1=0.0, m2=max(0.0, m2))
    return out
