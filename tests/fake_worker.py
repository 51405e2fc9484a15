"""A planner worker stand-in for the fault tests (SiteWorkerPool(target=fake_worker_main)):
builds in no time, answers every request from the state dict itself, so worker deaths, hangs
and restarts can be tested without building NLPs. The state may carry test controls:
``sleep_s`` (solve time; ``sleep_s_<site>`` for one site), ``status_<site>`` (the answer's
status, default infeasible), ``edge_<site>`` (a ``boundary`` request at t_ahead is solved before
it, infeasible after), ``margin_<site>`` (a ``reach`` request is solved with this many km to
spare in each direction asked; failed without it), ``cost_<site>`` (a solved answer's cost), ``crash`` (os._exit in the solve), ``hang`` (never
answer). planner_kwargs: ``build_s`` (build time), ``table_loaded`` ({site: True}: its
"ready" says the warm-start table is loaded), ``readiness_status`` ({site: status} of its readiness
answers: for states that come over the wire, which carry no test controls). A readiness, boundary or reach solve stops when pre-empted, as the real one does at its
next IPOPT iteration."""
import os
import time

from tal_planner.ros.site_worker_process import CANCELLED_BEFORE_START, cancelled_before_start, watch_parent


def fake_worker_main(site_id, req_conn, res_conn, veh_path, planner_kwargs, preempt, parent_pid):
    from tal_planner.ros.convert import failed_result
    watch_parent(parent_pid)
    time.sleep(float((planner_kwargs or {}).get("build_s", 0.0)))
    # planner_kwargs "table_loaded": {site: True} says this site's planner loaded the warm-start table
    table = bool((planner_kwargs or {}).get("table_loaded", {}).get(site_id))
    res_conn.send(("ready", site_id, {"build_s": 0.01, "table": table}))
    while True:
        try:
            req = req_conn.recv()
        except (EOFError, OSError):
            break
        if req is None:
            break
        if req["kind"] == "reset":
            continue
        res_conn.send(("started", site_id, req["request_id"]))
        st = req["state"]
        if st.get("crash"):
            os._exit(7)
        if st.get("hang"):
            time.sleep(3600)
        if cancelled_before_start(preempt, req["kind"]):
            res_conn.send(("result", site_id, failed_result(site_id, CANCELLED_BEFORE_START, kind="failure",
                                                            failure_id=req["failure_id"], request_id=req["request_id"])))
            continue
        low = req["kind"] in ("readiness", "boundary", "reach")
        if not low and preempt is not None:
            preempt.value = 0
        if req["kind"] == "readiness" and preempt is not None and preempt.value == 3:
            preempt.value = 0  # YIELD: it stopped the background solve ahead of this one
        end, stopped = time.monotonic() + float(st.get(f"sleep_s_{site_id}", st.get("sleep_s", 0.0))), False
        while time.monotonic() < end and not stopped:  # a solve that honours a cancel, as the real one
            time.sleep(0.02)
            stopped = preempt is not None and (preempt.value == 2 if req["kind"] == "failure" else
                                               preempt.value != 0 if req["kind"] in ("reach", "boundary") else
                                               low and preempt.value not in (0, 3))
        t0 = float(req["t_ahead"]) if req["kind"] == "boundary" else float(st.get("t0", 0.0))
        res = failed_result(site_id, "pre-empted (fake worker)" if stopped else "fake worker", kind=req["kind"],
                            failure_id=req["failure_id"], request_id=req["request_id"], t0=t0)
        status = st.get(f"status_{site_id}", "infeasible")
        if req["kind"] == "readiness":  # planner_kwargs "readiness_status": {site: status} (a state over the wire has no controls)
            status = st.get(f"status_{site_id}", (planner_kwargs or {}).get("readiness_status", {}).get(site_id, status))
        if req["kind"] == "boundary" and f"edge_{site_id}" in st:
            status = "solved" if t0 < float(st[f"edge_{site_id}"]) else "infeasible"
        if req["kind"] == "reach":
            status = "solved" if f"margin_{site_id}" in st else "failed"
            res["margins"] = {d: float(st.get(f"margin_{site_id}", "nan"))
                              for d in req.get("directions") or ("long", "short", "left", "right")}
        res["status"] = "failed" if stopped else status
        if res["status"] == "solved" and f"cost_{site_id}" in st:
            res["score_total"] = float(st[f"cost_{site_id}"])
        res_conn.send(("result", site_id, res))
