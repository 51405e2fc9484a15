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
"""
from __future__ import annotations

__all__ = ["decide_now", "decision_time"]


def decide_now(sites, answered: dict, unreachable=frozenset()) -> bool:
    """True when the decision can be taken: every site in `sites` has answered, or a feasible
    plan is in (`answered`: site -> feasible?) and every site still missing is in `unreachable`
    (the sites the latest readiness round found infeasible)."""
    missing = [s for s in sites if s not in answered]
    if not missing:
        return True
    return any(answered.values()) and all(s in unreachable for s in missing)


def decision_time(answers: dict, unreachable=frozenset()):
    """(time, sites answered by then) of the decision for sites solved side by side, from
    `answers`: site -> (wall time of its solve [s], feasible?)."""
    got: dict = {}
    for s, (w, ok) in sorted(answers.items(), key=lambda kv: kv[1][0]):
        got[s] = ok
        if decide_now(answers, got, unreachable):
            return w, set(got)
    return 0.0, set()  # no site
