"""The planner worker process of one landing site (the child side of `site_workers`): it builds its
`AbortPlanner` once, then answers requests from its pipe (readiness, boundary, reach, failure,
replan, reset) with its own warm-start memory, pre-empted through a shared flag (a failure or a
re-plan stops a background solve, a readiness request stops a bisection or reach solve, the
decision cancels a failure plan it no longer needs), and exits when its parent is gone.
Message kinds, memory and health: `site_workers`.
"""
from __future__ import annotations

import math
import os
import threading
import time
import traceback

KINDS = ("readiness", "boundary", "reach", "failure", "replan", "reset")


LOW_PRIORITY = ("readiness", "boundary", "reach")  # pre-empted by a failure or a re-plan


CANCEL = 2  # preempt flag value: stop the failure plan being solved (1: stop a readiness solve)


YIELD = 3   # preempt flag value: stop a background solve (YIELDING), a readiness solve is waiting


YIELDING = ("boundary", "reach")  # background solves that yield to a readiness solve


PARENT_POLL_S = 0.25


# One BLAS thread per worker: the sites are already planned in parallel, one process each, on
# shared cores. OpenBLAS's helper threads (CasADi's MUMPS, scipy) otherwise spin after every
# factorisation. Measured on a warm failure plan (13 IPOPT iterations), one process alone:
# IPOPT CPU 0.23 s (0.12 s of it system time) against 0.15 s single-threaded, at the same wall
# time; with six sites on two cores that CPU is what the other sites wait for. A value already
# set in the environment is kept.
SINGLE_THREADED = {"OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


def watch_parent(parent_pid: int) -> None:  # child: exit when the parent is gone
    """Runs in the child: exit when the parent is gone; ignore Ctrl-C (SIGINT goes to the whole
    process group; the parent stops its workers itself)."""
    import signal
    signal.signal(signal.SIGINT, signal.SIG_IGN)

    def run():
        while True:
            if os.getppid() != parent_pid:
                os._exit(3)
            time.sleep(PARENT_POLL_S)
    threading.Thread(target=run, name="parent-watch", daemon=True).start()


PREDICT_STEP_S = 5.0  # the boundary prediction is integrated in steps this long, pre-emptible between them


def predict_state(memory: dict, state: dict, t1: float, stop) -> dict:
    """The nominal state at t1 [s] from `state` on the nominal three-engine controls
    (`propagate.propagate_three_engine`), in PREDICT_STEP_S steps (~10 ms each) with `stop`
    checked between them (a failure must not wait for a 0.4-0.6 s integration), continued
    from the latest prediction of the same base state at or before t1 (kept in memory)."""
    from tal_planner.onboard.planner import PlanInterrupted
    from tal_planner.onboard.propagate import propagate_three_engine
    base = (float(state["t0"]), float(state["r"]), float(state["v"]))
    got = memory.get("predicted")
    if got is None or got[0] != base:
        got = memory["predicted"] = (base, [dict(state)])
    st = max((p for p in got[1] if p["t0"] <= t1 + 1e-9), key=lambda p: p["t0"])
    while st["t0"] < t1 - 1e-9:
        if stop():
            raise PlanInterrupted(f"at t={st['t0']:.1f} s of {t1:.1f} s")
        st = propagate_three_engine(st, min(t1, st["t0"] + PREDICT_STEP_S))
        got[1].append(st)
    return dict(st)


def reach_request(measure, site, memory: dict, req: dict, stop) -> dict:
    """A reach request's result (the worker's side): margins {direction: spare km} of a failure
    at req["state"], from memory["readiness"] (a solved plan) and memory["reach"] (the previous
    margin solves); failed (with why) on no plan, an invalid state, pre-emption or an error."""
    from tal_planner.ocp import Solution
    from tal_planner.onboard.planner import BOX_TOL, PlanInterrupted, box_miss
    from tal_planner.onboard.capability import DIRECTIONS
    from tal_planner.ros.convert import failed_result
    state, t0 = req["state"], float(req["state"].get("t0", math.nan))
    plan = memory.get("readiness")

    def failed(why):
        return failed_result(site.id, why, kind="reach", site_name=site.name, weights=req["weights"],
                             request_id=req["request_id"], t0=t0)
    if not isinstance(plan, Solution) or box_miss(plan) > BOX_TOL:  # none, or an elastic proof
        return failed("no readiness plan to start from (the site is not reachable)")
    w0 = time.perf_counter()
    directions = tuple(req.get("directions") or DIRECTIONS)
    try:
        got = measure.margins(state, site, plan, memory.get("reach"), req["weights"], should_stop=stop,
                              directions=directions)
    except PlanInterrupted as exc:
        if getattr(exc, "solution", None) is not None and len(directions) == 1:
            # resumed from where it stopped next time (a slow first solve is pre-empted by every
            # readiness solve otherwise, and never finishes)
            memory.setdefault("reach", {})[directions[0]] = exc.solution
        return failed(f"pre-empted: {exc}")
    except (ValueError, KeyError) as exc:
        return failed(f"invalid state: {exc}")
    except Exception as exc:  # noqa: BLE001 - the worker never dies on one request
        return failed(f"reach error: {type(exc).__name__}: {exc}; {traceback.format_exc(limit=3)[-300:]}")
    memory.setdefault("reach", {}).update({d: m.solution for d, m in got.items() if m.status == "solved"})
    res = failed("")
    res.update(status="solved" if all(m.status == "solved" for m in got.values()) else "failed",
               reason="; ".join(f"{d}: {m.reason}" for d, m in got.items() if m.reason),
               margins={d: m.spare_km for d, m in got.items()}, limits={d: m.limit for d, m in got.items()},
               solve_time_s=time.perf_counter() - w0, iterations=sum(m.iterations for m in got.values()))
    return res


CANCELLED_BEFORE_START = "pre-empted: cancelled before it started (the decision was taken without it)"


def cancelled_before_start(preempt, kind: str) -> bool:  # child
    """A failure plan cancelled while its request waited in the pipe (`SiteWorkerPool.cancel`
    after `submit`, which set the flag to 1): not to be solved. Clears the flag."""
    if preempt is None or kind != "failure" or preempt.value != CANCEL:
        return False
    preempt.value = 0
    return True


def _build(site_id: str, veh_path, planner_kwargs) -> tuple:
    """(site, planner, reach measure, has a warm-start table) of this worker, built once."""
    from tal_planner.onboard.planner import AbortPlanner
    from tal_planner.vehicle.sites import get_site
    from tal_planner.vehicle.config import load_vehicle
    kwargs = dict(planner_kwargs or {})
    sites_file = kwargs.pop("sites_file", None)  # the planner node's sites_file (checked at its configure)
    if sites_file:
        from tal_planner.ros.data_files import find_site, load_sites_file
        site = find_site(load_sites_file(sites_file), site_id)
    else:
        site = get_site(site_id)
    model = kwargs.pop("model", "thesis")  # the planning model (docs/model.md)
    planner = AbortPlanner(veh=load_vehicle(veh_path, model=model), **kwargs)
    # the reach-margin NLP too (~0.2 s): built at a first request it would hold up a failure
    # arriving meanwhile (measured: +0.3 s to a decision at 100 %)
    from tal_planner.onboard.reach import ReachMeasure
    return site, planner, ReachMeasure(planner), planner.table is not None


def _stop_for(kind: str, req: dict, preempt):
    """The should_stop of a request: a readiness solve stops for a failure or re-plan (not for
    the YIELD that stopped the background solve ahead of it), a bisection or reach solve for
    anything, a failure plan when the decision cancels it (CANCEL), a re-plan at its deadline."""
    if preempt is not None and kind == "readiness" and preempt.value == YIELD:
        preempt.value = 0  # (it stopped the background solve ahead of this one)
    if preempt is not None and kind == "readiness":
        return lambda: preempt.value not in (0, YIELD)
    if preempt is not None and kind in LOW_PRIORITY:
        return lambda: preempt.value != 0
    if preempt is not None and kind == "failure":
        return lambda: preempt.value == CANCEL
    if kind == "replan" and float(req.get("deadline_s", 0.0)) > 0:
        from tal_planner.onboard.planner import deadline
        return deadline(float(req["deadline_s"]))
    return None


def _solve(planner, site, memory: dict, req: dict, state: dict, stop) -> dict:
    """One planning request (readiness, boundary, failure, replan) solved: its result dict, with
    the warm start it had; the worker's memory keeps a solved plan (readiness or flight) and an
    infeasible readiness plan's elastic solution as the next warm starts."""
    from tal_planner.onboard.planner import PlanInterrupted
    from tal_planner.ros.convert import failed_result, outcome_to_result
    kind, rid, fid, weights = req["kind"], req["request_id"], req["failure_id"], req["weights"]
    t0 = float(state.get("t0", math.nan)) if isinstance(state, dict) else math.nan
    warm = None
    if req["use_warm"]:
        warm = memory.get("plan") if kind == "replan" else None
        warm = warm or memory.get("readiness")
    try:
        out = planner.plan(state, site, weights=weights, warm=warm, should_stop=stop,
                           spline_score=False, in_flight=kind == "replan" and warm is memory.get("plan"))
        res = outcome_to_result(out, kind=kind, request_id=rid, failure_id=fid, t0=t0)
        res["warm"] = warm is not None
        # where the first solve started: this flight's readiness / previous plan, the shipped
        # warm-start table (a nearer failure time), or the automatic guess
        res["warm_source"] = ("table" if out.attempts and out.attempts[0]["step"] == "table"
                              else ("plan" if kind == "replan" and warm is memory.get("plan") else "readiness")
                              if warm is not None else "none")
        if out.status == "infeasible" and out.elastic is not None and kind != "replan":
            # what the closest reachable plan misses (the capability's margin, km)
            from tal_planner.onboard.planner import classify, reach_miss
            miss = reach_miss(planner.veh, state, site, out.elastic)
            res["reach_miss"] = {k: miss[k] for k in ("downrange_km", "crossrange_km")}
            res["binding"] = classify(planner.veh, miss)
        if kind == "boundary":
            pass  # a prediction: the flight's warm starts stay its own plans
        elif out.status == "solved":
            memory["readiness" if kind == "readiness" else "plan"] = out.solution
        elif out.status == "infeasible" and kind == "readiness" and out.elastic is not None:
            memory["readiness"] = out.elastic  # lets the failure plan re-check infeasibility warm
        return res
    except PlanInterrupted as exc:
        why = (f"stopped at the {float(req['deadline_s']):g} s re-plan deadline: {exc}" if kind == "replan"
               else f"pre-empted: {exc}")
    except ValueError as exc:
        why = f"invalid state: {exc}"
    except Exception as exc:  # noqa: BLE001
        why = f"planner error: {type(exc).__name__}: {exc}; {traceback.format_exc(limit=3)[-300:]}"
    return failed_result(site.id, why, kind=kind, failure_id=fid, site_name=site.name, weights=weights,
                         request_id=rid, t0=t0)


def worker_main(site_id: str, req_conn, res_conn, veh_path, planner_kwargs=None, preempt=None,
                parent_pid=None) -> None:  # child
    """The worker process: build, say "ready" (or "error"), then answer each request from
    req_conn on res_conn ("started", then "result") until None, EOF or a broken pipe."""
    for k, v in SINGLE_THREADED.items():  # before the BLAS libraries load (at the NLP's build)
        os.environ.setdefault(k, v)
    watch_parent(parent_pid if parent_pid is not None else os.getppid())
    try:
        t = time.perf_counter()
        site, planner, reach_measure, has_table = _build(site_id, veh_path, planner_kwargs)
        # the warm-start table loaded (its NLP's structure checked here): the node may take its
        # entries as readiness verdicts (planner parameter readiness_from_table)
        res_conn.send(("ready", site_id, {"build_s": time.perf_counter() - t, "table": has_table}))
    except Exception as exc:  # noqa: BLE001
        res_conn.send(("error", site_id, f"{type(exc).__name__}: {exc}"))
        return
    from tal_planner.onboard.planner import PlanInterrupted
    from tal_planner.ros.convert import failed_result
    memory: dict = {}
    while True:
        try:
            req = req_conn.recv()
        except (EOFError, OSError):  # parent gone
            break
        if req is None:
            break
        if req["kind"] == "reset":  # a new flight: forget the warm starts
            memory.clear()
            continue
        kind, rid, fid, state, weights = req["kind"], req["request_id"], req["failure_id"], req["state"], req["weights"]
        res_conn.send(("started", site_id, rid))
        res = None
        if kind == "reach":  # stopped by anything: a failure, a re-plan, a readiness solve waiting (YIELD)
            res = reach_request(reach_measure, site, memory, req, lambda: preempt is not None and preempt.value != 0)
        elif kind == "boundary":  # a failure ahead of now on this ascent: its predicted state
            try:
                state = predict_state(memory, state, float(req["t_ahead"]),
                                      lambda: preempt is not None and preempt.value != 0)
            except (KeyError, TypeError, ValueError, PlanInterrupted) as exc:
                why = (f"pre-empted while predicting the state: {exc}" if isinstance(exc, PlanInterrupted)
                       else f"invalid state: no prediction to t={req.get('t_ahead')}: {exc}")
                res = failed_result(site_id, why, kind=kind, failure_id=fid, site_name=site.name, weights=weights,
                                    request_id=rid, t0=float(req.get("t_ahead", math.nan)))
        if res is None:
            # A real failure (or re-plan) pre-empts a readiness solve in progress: the parent sets
            # `preempt` (1) before sending it; the readiness solve stops at its next IPOPT iteration.
            # A failure plan stops the same way when the decision no longer needs it (CANCEL, 2).
            stop = _stop_for(kind, req, preempt)
            if cancelled_before_start(preempt, kind):
                t0 = float(state.get("t0", math.nan)) if isinstance(state, dict) else math.nan
                res = failed_result(site_id, CANCELLED_BEFORE_START, kind=kind, failure_id=fid,
                                    site_name=site.name, weights=weights, request_id=rid, t0=t0)
            else:
                if preempt is not None and kind not in LOW_PRIORITY:
                    preempt.value = 0
                res = _solve(planner, site, memory, req, state, stop)
        try:
            res_conn.send(("result", site_id, res))
        except (BrokenPipeError, OSError):
            break
