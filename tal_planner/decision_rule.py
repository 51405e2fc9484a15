"""When the abort decision is taken: the rule the decision node and the in-process planner
port (the Monte Carlo's) share.

The sites are planned side by side. The decision waits for every site, except that once a
feasible plan is in, a site that the latest abort-readiness round on the nominal ascent found
*unreachable* (infeasible) is not waited for: proving a TAL infeasible (IPOPT's infeasibility
detection, then the elastic solve that says by how much) took 13-20 s late in the ascent against
1.7-4 s for the reachable site's warm plan (seed 1 flight 28, failure at 358 s, two processes on
2 cores), and the vehicle flies on meanwhile. The price is optimality
only, never safety: the plan flown is feasible, and a site that became reachable since the
readiness round (its window opened in the last round period) is missed only if its plan would
also have come in after the reachable one's.

Nor is a site waited for more than `grace_s` after the first feasible plan came in: a site
reachable at the last readiness round can become unreachable by the failure (its window
closing), and its solve is then the same slow proof (seed 1 flights 28 / 29, failures at 358 s:
Spain reachable at the 350 s round, the decision 14-19 s after the failure, Senegal's plan in
at 2-4 s). DEFAULT_GRACE_S = 2 s: the abort cost of the sites differs by a few percent at most
(thesis: Senegal is the best site at every point), the vehicle's state by ~10 km per second.
"""
from __future__ import annotations

__all__ = ["DEFAULT_GRACE_S", "decide_now", "decision_time"]

DEFAULT_GRACE_S = 2.0


def decide_now(sites, answered: dict, unreachable=frozenset(), since_feasible_s: float | None = None,
               grace_s: float = float("inf")) -> bool:
    """True when the decision can be taken: every site in `sites` has answered, or a feasible
    plan is in (`answered`: site -> feasible?) and every site still missing is in `unreachable`
    (the sites the latest readiness round found infeasible), or the first feasible plan came in
    `since_feasible_s` >= `grace_s` ago."""
    missing = [s for s in sites if s not in answered]
    if not missing:
        return True
    if not any(answered.values()):
        return False
    return all(s in unreachable for s in missing) or (since_feasible_s is not None and since_feasible_s >= grace_s)


def decision_time(answers: dict, unreachable=frozenset(), grace_s: float = float("inf")):
    """(time, sites answered by then) of the decision for sites solved side by side, from
    `answers`: site -> (wall time of its solve [s], feasible?)."""
    got: dict = {}
    t_feasible = None
    for s, (w, ok) in sorted(answers.items(), key=lambda kv: kv[1][0]):
        if t_feasible is not None and w > t_feasible + grace_s:
            return t_feasible + grace_s, set(got)  # the grace ran out before this answer
        got[s] = ok
        if ok and t_feasible is None:
            t_feasible = w
        if decide_now(answers, got, unreachable):
            return w, set(got)
    return 0.0, set()  # no site
