"""One failure and its in-flight ascent re-plan S s later, in-process (ClosedLoop with the
planner port): each plan's wall time, iterations and attempts. How a slow sweep re-plan is looked
into.

    .venv/bin/python wip/replan_case.py T_FAIL SITES [--replan-at S]
"""
import argparse
import time

from tal_planner.closed_loop import ClosedLoop, Dispersion, InProcessPlanner
from tal_planner.planner import AbortPlanner

ap = argparse.ArgumentParser()
ap.add_argument("t_fail", type=float)
ap.add_argument("sites", help="comma list")
ap.add_argument("--replan-at", type=float, default=20.0)
a = ap.parse_args()
pl = AbortPlanner()
orig = pl.plan
log = []


def traced(state, site, *args, **kw):
    t = time.perf_counter()
    out = orig(state, site, *args, **kw)
    log.append((site.id, float(state.get("t0", 0.0)), kw.get("in_flight", False), time.perf_counter() - t, out))
    return out


pl.plan = traced
loop = ClosedLoop(pl.veh, InProcessPlanner(sites=a.sites.split(","), planner=pl), Dispersion(), latency="held",
                  replan_at_s=[a.replan_at], replan_period_s=0.0)
res = loop.run(a.t_fail)
for sid, t0, inflight, wall, out in log:
    print(f"{sid:10s} t0 {t0:7.2f} {'re-plan' if inflight else 'plan   '} {out.status:10s} {out.iterations:3d} it "
          f"{wall:.3f} s  " + ", ".join(f"{x['step']}:{x.get('iterations', '')}/{x.get('time_s', 0):.3f}"
                                         for x in out.attempts))
print(res.report.get("inside"), res.report.get("miss"))
