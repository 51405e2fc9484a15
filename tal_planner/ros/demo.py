"""`tal-demo`: the whole TAL system in one process.

Planner (lifecycle, one worker process per site), decision (lifecycle), simulated vehicle
and an MCAP recorder, all on one MultiThreadedExecutor spun in a thread, on sim time
(/clock from the simulated vehicle). Replays the nominal ascent, fails an engine
(default at 50 %), plans to every site, decides, flies the plan with an in-flight re-plan,
entry-only re-plans during the glide, records every topic incl. /clock to bags/<timestamp>.mcap and prints a summary.

    tal-demo [--failure-pct 50] [--out bags/] [--rate 5] [--sites senegal,spain]
             [--config config/demo.yaml] [--cl-scale 1] [--cd-scale 1] [--lead 60]
             [--entry-replan-period 60] [--failure-time T] [--nominal-bag BAG] [--domain-id D]
             [--processes]

--processes: the same loop with every node its own OS process over DDS (demo_processes.py).
"""
from __future__ import annotations

import argparse
import math
import os
import sys
import threading
import time
from datetime import datetime
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
DEFAULT_CONFIG = REPO / "config" / "demo.yaml"


class System:
    """Planner + decision + sim vehicle (+ optional recorder) nodes in one rclpy context."""

    def __init__(self, context=None, *, planner_overrides=(), decision_overrides=(), config=None,
                 num_threads: int = 4):
        import rclpy
        from rclpy.executors import MultiThreadedExecutor
        from rclpy.parameter import Parameter
        from tal_planner.ros.decision_node import DecisionNode
        from tal_planner.ros.params import load_yaml_overrides
        from tal_planner.ros.planner_node import PlannerNode
        self.ctx = context
        self.config = config
        sim_time = [Parameter("use_sim_time", value=True)]
        cfg = (lambda name: load_yaml_overrides(config, name)) if config else (lambda name: [])
        self.planner = PlannerNode(context=context, parameter_overrides=cfg("tal_planner") + sim_time
                                   + list(planner_overrides))
        self.decision = DecisionNode(context=context, parameter_overrides=cfg("tal_decision") + sim_time
                                     + list(decision_overrides))
        self.executor = MultiThreadedExecutor(num_threads=num_threads, context=context)
        self.executor.add_node(self.planner)
        self.executor.add_node(self.decision)
        self.sims = []
        self._stop = threading.Event()
        self._spin = threading.Thread(target=self._spin_loop, name="tal-executor", daemon=True)
        self._spin.start()
        self._rclpy = rclpy

    def _spin_loop(self):
        while not self._stop.is_set():
            try:
                self.executor.spin_once(timeout_sec=0.05)
            except Exception as exc:  # noqa: BLE001 - shutdown races
                if self._stop.is_set():
                    break
                print(f"executor: {exc!r}", file=sys.stderr)

    def configure(self):
        from rclpy.lifecycle import TransitionCallbackReturn
        t = time.perf_counter()
        for n in (self.planner, self.decision):
            r = n.trigger_configure()
            if r != TransitionCallbackReturn.SUCCESS:
                raise RuntimeError(f"{n.get_name()}: configure returned {r}")
        return time.perf_counter() - t

    def activate(self):
        for n in (self.planner, self.decision):
            n.trigger_activate()

    def deactivate(self):
        for n in (self.planner, self.decision):
            n.trigger_deactivate()

    def add_node(self, node):
        self.executor.add_node(node)
        return node

    def make_sim(self, overrides=(), name="sim_vehicle"):
        from sim_vehicle.node import SimVehicleNode
        from tal_planner.ros.params import load_yaml_overrides
        cfg = load_yaml_overrides(self.config, "sim_vehicle") if self.config else []
        sim = SimVehicleNode(name, context=self.ctx, parameter_overrides=cfg + list(overrides))
        self.add_node(sim)
        self.sims.append(sim)
        return sim

    def remove_node(self, node):
        self.executor.remove_node(node)
        node.destroy_node()

    def shutdown(self):
        for s in self.sims:
            s.stop()
        self.planner._stop_pool()
        self._stop.set()
        self._spin.join(2.0)
        for n in [*self.sims, self.planner, self.decision]:
            try:
                self.executor.remove_node(n)
                n.destroy_node()
            except Exception:  # noqa: BLE001
                pass
        self.executor.shutdown()


def record_topics():
    import tal_msgs_py as T
    from tal_planner.ros import convert as C
    topics = [(t, T.TOPIC_TYPES[t]) for t in T.TOPICS.values()]
    return topics + [(C.REPLAN_REQUEST, "tal_msgs/msg/ReplanRequest"), (C.TAEM_REPORT, "std_msgs/msg/String"),
                     (C.PROVISIONAL_PLAN, "tal_msgs/msg/AbortPlan"), (C.CALLOUTS, "std_msgs/msg/String")]


def summary_data(sys_: System, sim, fid=1) -> dict:
    """What the summary reports, from the in-process nodes: failure, readiness rounds, decision,
    failure-plan solve times, re-plans as flown, the vehicle's report."""
    fail = next((e for e in sim.events if e["what"] == "failure"), None)
    return {"failure": {"engine": fail["engine"], "t_s": fail["t_s"]} if fail else None,
            "readiness": [dict(r) for r in sys_.planner.readiness_log],
            "callouts": [f"{c['text']} (t={c['t_s']:.1f} s)" for c in sys_.planner.callouts],
            "capability": (_capability_rows(sys_.planner.capability.snapshot(fail["t_s"]), fail["t_s"])
                           if fail and sys_.planner.capability is not None else None),
            "decision": sys_.decision.decided.get(fid),
            "solves": {r["site_id"]: {"solve_time_s": r["solve_time_s"], "warm": r.get("warm"),
                                      "warm_source": r.get("warm_source")}
                       for r in sys_.planner.results if r["kind"] == "failure" and r["failure_id"] == fid},
            "replans": [e for e in sim.events if e["what"] == "replan"],
            "report": dict(sim.report)}


def summary_data_from_bag(bag, fid=1) -> dict:
    """``summary_data`` from a recorded bag (tal-demo --processes): the events, readiness, decision
    and candidate topics, and the vehicle's /vehicle/taem_report (its report, re-plans and counts).
    Not on the wire: the readiness rounds' wall times and the warm-start mark of the solves."""
    import json
    import tal_msgs_py as T
    from tal_planner.ros import convert as C
    from tal_planner.ros.replay import read_bag
    data = {"failure": None, "readiness": [], "callouts": [], "decision": None, "solves": {}, "replans": [], "report": {},
            "capability": None}
    last_cap = None
    for topic, _type, m, _log, _pub in read_bag(bag):
        if topic == T.ENGINE_FAILURE and m.failure_id == fid and data["failure"] is None:
            data["failure"] = {"engine": int(m.engine), "t_s": float(m.t_failure_s)}
        elif topic == T.ABORT_READINESS:
            data["readiness"].append({"t": float(m.t_s), "wall_s": None, "sites": {
                s: (bool(ok), float(c)) for s, ok, c in zip(m.site_ids, m.reachable, m.cost)}})
        elif topic == T.ABORT_DECISION and m.failure_id == fid:
            data["decision"] = m
        elif topic == T.ABORT_CANDIDATES and m.failure_id == fid:  # the first per site: the failure plan
            data["solves"].setdefault(m.site_id, {"solve_time_s": float(m.solve_time_s), "warm": None})
        elif topic == C.TAEM_REPORT:
            data["report"] = json.loads(m.data)
        elif topic == C.CALLOUTS:
            data["callouts"].append(m.data)
        elif topic == T.ABORT_CAPABILITY and data["failure"] is None:  # the latest before the failure
            last_cap = m
    if last_cap is not None:
        data["capability"] = _capability_rows(capability_rows_from_msg(last_cap), float(last_cap.t_s))
    data["replans"] = data["report"].pop("replan_events", [])
    data["report"].pop("published", None)
    return data


def capability_rows_from_msg(m) -> list[dict]:
    """tal_msgs/AbortCapability as snapshot rows (`CapabilityTracker.snapshot`'s keys)."""
    from tal_planner.capability import SNAPSHOT_FIELDS
    return [{"site_id": s, "reachable_now": bool(m.reachable_now[i]), "binding": m.binding[i],
             "margin_limits": m.margin_limits[i], **{f: float(getattr(m, f)[i]) for f in SNAPSHOT_FIELDS}}
            for i, s in enumerate(m.site_ids)]


def _margin_text(r) -> str:
    """'; km to spare at t=X s: downrange +L / -S, crossrange L left / R right' ('' if none)."""
    if math.isnan(r.get("margin_t_s", math.nan)):  # none
        return ""
    txt = (f"; km to spare at t={r['margin_t_s']:.1f} s: downrange +{r['downrange_spare_long_km']:.0f} / "
           f"-{r['downrange_spare_short_km']:.0f}, crossrange {r['crossrange_spare_left_km']:.0f} left / "
           f"{r['crossrange_spare_right_km']:.0f} right")
    return txt + (f" (at least: {r['margin_limits']})" if r.get("margin_limits") else "")


def _capability_rows(rows, t_s: float) -> dict:
    """{"t_s", "sites": [text per site]} for the summary from capability snapshot rows."""
    out = []
    for r in rows:
        lo, hi, dhi = r["window_open_s"], r["window_close_s"], r.get("window_close_uncertainty_s", 0.0)
        if lo != lo:  # NaN: no window left
            out.append(f"{r['site_id']} no TAL window left")
        elif hi >= 386.9:
            out.append(f"{r['site_id']} {'reachable' if r['reachable_now'] else 'not reachable now'}, open to the end"
                       + _margin_text(r))
        else:
            out.append(f"{r['site_id']} {'reachable' if r['reachable_now'] else 'not reachable now'}, window "
                       f"{lo:.1f}-{hi:.1f} s (close +- {dhi:.1f} s)" + _margin_text(r))
    return {"t_s": float(t_s), "sites": out}


_WARM_NOTE = {"readiness": " (warm from readiness)", "plan": " (warm from the previous plan)",
              "table": " (warm from the shipped table)", "none": " (cold)"}


def format_summary(data: dict, rec_counts=None, bag=None) -> str:
    """The demo summary (``summary_data`` / ``summary_data_from_bag``)."""
    import tal_msgs_py as T
    lines = ["", "=" * 78, "TAL demo summary", "=" * 78]
    fail = data["failure"]
    if fail:
        lines.append(f"engine failure      : engine {fail['engine']} at t = {fail['t_s']:.2f} s (sim)")
    rl = data["readiness"]
    lines.append(f"readiness rounds    : {len(rl)} before the failure" + "".join(
        f"\n   t={r['t']:7.1f} s" + (f" ({r['wall_s']:.1f} s wall)" if r.get("wall_s") is not None else "") + ": "
        + ", ".join(f"{s} {'%.3f' % c if ok else 'unreachable'}" for s, (ok, c) in r["sites"].items()) for r in rl))
    for c in data.get("callouts", []):
        lines.append(f"call-out            : {c}")
    cap = data.get("capability")
    if cap:
        lines.append(f"abort capability    : at t = {cap['t_s']:.1f} s" + "".join(f"\n   {x}" for x in cap["sites"]))
    d = data["decision"]
    if d is not None:
        lines.append("candidates          :")
        for c in d.candidates:
            st = T.PLAN_STATUS_NAMES.get(c.status, str(c.status))
            r = data["solves"].get(c.site_id)
            # where the solve started; unknown from a bag (the warm start is not on the wire)
            src = r.get("warm_source") or {True: "readiness", False: "none"}.get(r.get("warm")) if r else None
            extra = f", solve {r['solve_time_s']:.1f} s{_WARM_NOTE.get(src, '')}" if r else ""
            lines.append(f"   {c.site_id:10s} {st:10s} cost {c.cost:8.4f}{extra}" + (f"  [{c.reason[:120]}]" if c.reason else ""))
        lines.append(f"chosen site         : {d.chosen_site_id or 'NONE'} (feasible={d.feasible})")
        lines.append(f"failure -> decision : {d.decision_latency_s:.2f} s wall")
        lines.append(f"decision summary    : {d.summary}")
    pv = data["report"].get("provisional")
    if pv:
        how = (f"handover {pv['mismatch_m']:.0f} m / {pv['mismatch_mps']:.2f} m/s from the decision's plan, "
               f"{pv['handover']}" if math.isfinite(pv.get("mismatch_m", math.nan)) else pv.get("handover", ""))
        lines.append(f"provisional plan    : flew {pv['site_id']} (readiness plan {pv['age_s']:.1f} s old) for "
                     + (f"{pv['flown_s']:.1f} s ({pv['flown_m'] / 1e3:.1f} km); " if "flown_s" in pv else "")
                     + how)
    for e in data["replans"]:
        lines.append(f"in-flight re-plan   : t = {e['t_s']:.1f} s ({e.get('phase') or 'ascent'}), "
                     f"{'adopted' if e['adopted'] else 'declined by guidance' if e.get('declined') else 'NOT adopted'}, "
                     f"{e['latency_wall_s']:.2f} s wall")
    r = data["report"]
    if r.get("no_plan"):
        lines.append(f"final state         : no abort flown ({r.get('reason')})")
    elif "h_err_m" in r:
        lines.append(f"final state (TAEM)  : t = {r['t_s']:.1f} s, {'INSIDE the TAEM interface (box, dv, dgamma) at the h_TAEM crossing' if r['inside'] else 'NOT inside: ' + r['miss']}")
        lines.append(f"   h {r['h_m']:.0f} m (err {r['h_err_m']:+.1f} m), v {r['v_mps']:.1f} m/s (err {r['v_err_mps']:+.2f}), "
                     f"gamma {r['gamma_deg']:.3f} deg (err {r['gamma_err_deg']:+.3f})")
        lines.append(f"   lon/lat offset from {r['site_id']}: {r['lon_err_half_widths']:+.4f} / {r['lat_err_half_widths']:+.4f} "
                     f"box half-widths (entry aero CL x{r['cl_scale']}, CD x{r['cd_scale']})")
    elif r:
        lines.append(f"final state         : {r}")
    if bag:
        lines.append(f"bag                 : {bag}")
    if rec_counts:
        lines.append("recorded            : " + ", ".join(f"{k} {v}" for k, v in sorted(rec_counts.items())))
    lines.append("=" * 78)
    return "\n".join(lines)


def sim_overrides(a) -> tuple[float, list]:
    """(failure time, the vehicle's parameter overrides) from tal-demo's arguments."""
    import numpy as np
    from rclpy.parameter import Parameter
    from tal_planner.thesis_cases import THESIS_PCTS, thesis_state
    t_fail = float(np.interp(a.failure_pct, THESIS_PCTS, [thesis_state(q)["t0"] for q in THESIS_PCTS]))
    sim_over = [Parameter("failure_pct", value=float(a.failure_pct))]
    if a.failure_time is not None:
        t_fail = float(a.failure_time)
        sim_over.append(Parameter("failure_time_s", value=t_fail))
    if a.nominal_bag:
        sim_over.append(Parameter("nominal_bag", value=str(Path(a.nominal_bag).resolve())))
    if a.rate is not None:
        sim_over.append(Parameter("rate", value=float(a.rate)))
    if a.abort_rate is not None:
        sim_over.append(Parameter("abort_rate", value=float(a.abort_rate)))
    if a.cl_scale is not None:
        sim_over.append(Parameter("cl_scale", value=float(a.cl_scale)))
    if a.cd_scale is not None:
        sim_over.append(Parameter("cd_scale", value=float(a.cd_scale)))
    if a.entry_replan_period is not None:
        sim_over.append(Parameter("entry_replan_period_s", value=float(a.entry_replan_period)))
    if a.lead is not None:
        sim_over.append(Parameter("start_time_s", value=max(0.0, t_fail - a.lead)))
    return t_fail, sim_over


def parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="tal-demo", description=__doc__.split("\n\n")[0])
    ap.add_argument("--failure-pct", type=float, default=50.0)
    ap.add_argument("--out", default=str(REPO / "bags"), help="directory for <timestamp>.mcap")
    ap.add_argument("--rate", type=float, default=None, help="sim/wall factor before the failure (0 = AFAP)")
    ap.add_argument("--abort-rate", type=float, default=None, help="sim/wall factor of the abort flight (0 = AFAP)")
    ap.add_argument("--sites", default=None, help="comma-separated site ids (default: config / senegal,spain)")
    ap.add_argument("--config", default=str(DEFAULT_CONFIG) if DEFAULT_CONFIG.exists() else None)
    ap.add_argument("--lead", type=float, default=None, help="start the ascent replay this many sim s before the failure")
    ap.add_argument("--failure-time", type=float, default=None, metavar="T",
                    help="engine failure at this flight time [s] (instead of --failure-pct)")
    ap.add_argument("--nominal-bag", default=None, metavar="BAG",
                    help="replay the nominal ascent's /vehicle/state from this bag (e.g. bags/nominal_ascent.mcap)")
    ap.add_argument("--cl-scale", type=float, default=None)
    ap.add_argument("--cd-scale", type=float, default=None)
    ap.add_argument("--entry-replan-period", type=float, default=None,
                    help="sim s between entry-only re-plans in the glide (0 = off; default: config)")
    ap.add_argument("--domain-id", type=int, default=None,
                    help="DDS domain id (default: ROS_DOMAIN_ID, else a free id 1..99 locked for this run)")
    ap.add_argument("--no-figure", action="store_true", help="do not write the flight's figure beside the bag")
    ap.add_argument("--processes", action="store_true",
                    help="every node its own OS process (tal-record, tal-planner-node, tal-decision-node, "
                         "tal-sim-vehicle) over DDS; default: all nodes in this process")
    ap.add_argument("--wait-timeout", type=float, default=600.0, metavar="S",
                    help="--processes: wall s the vehicle waits for its three subscribers before it starts anyway")
    ap.add_argument("--stop-timeout", type=float, default=20.0, metavar="S",
                    help="--processes: wall s a process gets to exit after SIGINT before its group is killed")
    return ap


def run(argv=None) -> dict:
    a = parser().parse_args(argv)
    if a.processes:
        from tal_planner.ros.demo_processes import run_processes
        Path(a.out).mkdir(parents=True, exist_ok=True)
        bag = Path(a.out) / (datetime.now().strftime("%Y%m%d-%H%M%S") + ".mcap")
        return run_processes(a, bag, time.perf_counter())

    import rclpy
    from rclpy.parameter import Parameter
    from tal_planner.ros.recorder import BagRecorder

    from rclpy.signals import SignalHandlerOptions
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=demo_domain_id(a.domain_id),
               signal_handler_options=SignalHandlerOptions.NO)
    stop = _stop_on_signals()
    site_over = []
    if a.sites:
        ids = [s.strip() for s in a.sites.split(",") if s.strip()]
        site_over = [Parameter("sites", value=ids)]
    sysm = System(ctx, planner_overrides=site_over, decision_overrides=site_over, config=a.config)
    t_wall0 = time.perf_counter()
    print("configuring (building one NLP per site in worker processes) ...", flush=True)
    print(f"configured in {sysm.configure():.1f} s", flush=True)
    sysm.activate()
    t_fail, sim_over = sim_overrides(a)
    sim = sysm.make_sim(sim_over)
    Path(a.out).mkdir(parents=True, exist_ok=True)
    bag = Path(a.out) / (datetime.now().strftime("%Y%m%d-%H%M%S") + ".mcap")
    # the recorder spins on its own single-threaded executor: rclpy's multi-threaded one costs
    # more per message and is shared with the planner (benchmarks/recorder_flood.py)
    # on sim time: the bag's log times follow /clock (config/demo.yaml says so too)
    rec_node = rclpy.create_node("tal_recorder", context=ctx,
                                 parameter_overrides=[Parameter("use_sim_time", value=True)])
    rec_spin = _spin_alone(rec_node, ctx)
    rec = BagRecorder(str(bag), rec_node, topics=record_topics())
    time.sleep(0.5)  # let the recorder's subscriptions match
    sim.start()
    while not sim.done.wait(0.1) and not stop.is_set():
        pass
    if stop.is_set():  # SIGINT/SIGTERM: finish the bag, clean up, exit 0
        print(f"tal-demo: {stop.signal_name}: stopping, finishing the bag {bag}", flush=True)
        sim.stop()
    else:
        time.sleep(1.0)
        rec.wait_for({k: v for k, v in sim.published.items()}, timeout_s=10)
    counts = rec.close()
    fig = None
    if not a.no_figure and getattr(sim, "flight", None) is not None:
        from tal_planner.flight_figure import flight_figure
        try:
            fig = flight_figure(sim.veh, sim.flight, bag.with_suffix(".png"),
                                title=(f"tal-demo: failure at {a.failure_pct:g} %" if a.failure_time is None
                                       else f"tal-demo: failure at t = {a.failure_time:g} s")
                                      + f", entry CL x{sim.report.get('cl_scale', 1)}, "
                                      f"CD x{sim.report.get('cd_scale', 1)}")
        except Exception as exc:  # noqa: BLE001 - the figure never costs the flight its summary
            print(f"tal-demo: figure not written: {exc!r}", file=sys.stderr)
    summary = format_summary(summary_data(sysm, sim), counts, bag)
    if fig is not None:
        summary += f"\nfigure              : {fig}"
    print(summary, flush=True)
    print(f"total wall time {time.perf_counter() - t_wall0:.1f} s", flush=True)
    d = sysm.decision.decided.get(1)
    out = {"report": dict(sim.report), "bag": str(bag), "counts": counts, "figure": str(fig) if fig else "",
           "latency_s": d.decision_latency_s if d is not None else math.nan,
           "chosen": d.chosen_site_id if d is not None else "", "interrupted": stop.signal_name}
    sysm.shutdown()
    rec_spin()
    rec_node.destroy_node()
    rclpy.shutdown(context=ctx)
    return out


def demo_domain_id(arg=None, environ=None) -> int:
    """The demo's DDS domain: --domain-id, else ROS_DOMAIN_ID (the standard variable, as every
    ROS node reads it), else a free id in 1..99 locked for this process (``domains.claim_domain_id``:
    a lock file per id under the temp dir, shared with the tests, plus a port probe). Domains are
    host-wide: concurrent runs on one host need different ids."""
    environ = os.environ if environ is None else environ
    if arg is not None:
        if not 0 <= int(arg) <= 232:
            raise SystemExit(f"tal-demo: --domain-id {arg} outside 0..232")
        return int(arg)
    env = environ.get("ROS_DOMAIN_ID", "").strip()
    if env:
        try:
            d = int(env)
        except ValueError:
            raise SystemExit(f"tal-demo: ROS_DOMAIN_ID={env!r} is not an integer") from None
        if not 0 <= d <= 232:
            raise SystemExit(f"tal-demo: ROS_DOMAIN_ID={d} outside 0..232")
        return d
    from tal_planner.ros.domains import claim_domain_id
    return claim_domain_id()


def _spin_alone(node, ctx):
    """Spin `node` on its own SingleThreadedExecutor in a thread; returns the stop function."""
    from rclpy.executors import SingleThreadedExecutor
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    stop = threading.Event()

    def spin():
        while not stop.is_set():
            try:
                ex.spin_once(timeout_sec=0.05)
            except Exception as exc:  # noqa: BLE001 - shutdown races
                if stop.is_set():
                    break
                print(f"recorder executor: {exc!r}", file=sys.stderr)

    th = threading.Thread(target=spin, name="tal-recorder-executor", daemon=True)
    th.start()

    def halt():
        stop.set()
        th.join(2.0)
        ex.remove_node(node)
        ex.shutdown()
    return halt


def _stop_on_signals() -> threading.Event:
    """An Event set by SIGINT/SIGTERM (instead of KeyboardInterrupt in the middle of rclpy):
    the demo then stops the flight, closes the bag and exits 0."""
    import signal
    ev = threading.Event()
    ev.signal_name = ""

    def handler(signum, _frame):
        ev.signal_name = signal.Signals(signum).name
        ev.set()

    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, handler)
    return ev


def main(argv=None) -> int:
    """0 iff the vehicle reached the TAEM box (--processes: and every process exited 0 with the
    bag complete), or on SIGINT/SIGTERM."""
    out = run(argv)
    if "exit_codes" in out and (any(c != 0 for c in out["exit_codes"].values()) or out["missing"]):
        return 1
    if out.get("interrupted"):
        return 0
    return 0 if out["report"].get("inside") else 1


if __name__ == "__main__":
    sys.exit(main())
