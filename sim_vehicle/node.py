"""Simulated vehicle node.

* Publishes /clock (it owns sim time; every other node runs with use_sim_time), a
  VehicleState and a NavSatFix every ``state_period_s`` along the nominal ascent
  (``tal_planner.nominal_ascent.load_nominal_ascent()``; if that module is missing, a
  synthetic ascent through the five thesis states — the source used is logged).
* Fails engine ``failed_engine`` at ``failure_time_s`` (or at ``failure_pct`` of the
  ascent: the thesis case time): publishes the state at the failure, then the EngineFailure.
* Holds sim time (``hold_for_plan``) until the chosen plan arrives on /abort/plan (or the
  decision says no site is feasible), then flies it with ``fly_plan`` (tank drop and phase
  switches included; entry CL/CD scaled by ``cl_scale``/``cd_scale``), publishing states
  along the integrated arcs. At each ``replan_at_s`` (after the failure, while in the abort
  ascent) and every ``entry_replan_period_s`` of the entry glide (from entry interface; none
  in the last ENTRY_REPLAN_MIN_LEFT_S) it requests a re-plan on /abort/replan_request, holds,
  and continues from its current state with the new plan (a full abort plan in the ascent,
  an entry-only plan in the glide), or along the old one if the re-plan fails or times out.
* Where the glide crosses h_TAEM (an integration event, not the plan's end time) it reports
  that state against the TAEM interface (`tal_planner.taem.judge`: lon/lat offsets in box
  half-widths, v and gamma errors, inside = in the box and |dv| <= 15 m/s, |dgamma| <= 1 deg)
  on /vehicle/taem_report (std_msgs/String, JSON) and in ``self.report``.

Runs in its own thread (``start()``), paced by ``rate`` (sim s per wall s, 0 = as fast as
possible) before the failure and ``abort_rate`` after it.
"""
from __future__ import annotations

import json
import math
import threading
import time

import numpy as np
from rclpy.node import Node

import tal_msgs_py as T
from tal_planner.ros import convert as C
from tal_planner.ros.params import Param, SIM_PARAMS, declare_all, values

PHASE_CODES = {"ascent": 1, "oms": 2, "entry": 3, "taem": 4}  # VehicleState.flight_phase
# no entry re-plan in the last this much of the planned glide (little control authority left,
# and the re-plan would only re-aim the last few kilometres)
ENTRY_REPLAN_MIN_LEFT_S = 60.0

SIM_EXTRA = [Param("abort_rate", 0.0, "sim-time / wall-time factor while flying the abort (0 = as fast as "
                   "possible)", 0.0, 1000.0)]


class _SyntheticAscent:
    """Nominal ascent through the five thesis states (PCHIP in time); alpha = 0."""

    source = "synthetic (thesis states 0-100 %, PCHIP)"

    def __init__(self):
        from scipy.interpolate import PchipInterpolator
        from tal_planner.thesis_cases import THESIS_PCTS, thesis_state
        sts = [thesis_state(p) for p in THESIS_PCTS]
        self.t = np.array([s["t0"] for s in sts])
        self._keys = ("r", "theta", "phi", "v", "gamma", "chi", "m1", "m2")
        self._f = {k: PchipInterpolator(self.t, [s[k] for s in sts]) for k in self._keys}

    def state_at(self, t: float) -> dict:
        t = float(np.clip(t, self.t[0], self.t[-1]))
        d = {k: float(self._f[k](t)) for k in self._keys}
        d.update(t0=t, alpha=0.0)
        return d


class _BagAscent:
    """Nominal ascent from a bag's /vehicle/state (linear interpolation)."""

    def __init__(self, path):
        from tal_planner.ros.replay import read_bag
        rows = [m for topic, _t, m, _l, _p in read_bag(path) if topic == T.VEHICLE_STATE and m.flight_phase == 0]
        if len(rows) < 2:
            raise ValueError(f"{path}: fewer than 2 nominal VehicleState samples")
        self.source = f"bag {path}"
        self.t = np.array([m.t_s for m in rows])
        self._x = {k: np.array([getattr(m, f) for m in rows]) for k, f in
                   (("r", "r_m"), ("theta", "theta_rad"), ("phi", "phi_rad"), ("v", "v_mps"),
                    ("gamma", "gamma_rad"), ("chi", "chi_rad"), ("m1", "me_propellant_kg"),
                    ("m2", "oms_propellant_kg"), ("alpha", "alpha_rad"))}

    def state_at(self, t: float) -> dict:
        d = {k: float(np.interp(t, self.t, v)) for k, v in self._x.items()}
        d["t0"] = float(t)
        return d


def load_ascent(bag: str = "", log=print):
    """The nominal ascent: bag (if given) > tal_planner.nominal_ascent > synthetic. Logs the source."""
    if bag:
        a = _BagAscent(bag)
    else:
        try:
            from tal_planner.nominal_ascent import load_nominal_ascent
            a = load_nominal_ascent()
            if not hasattr(a, "source"):
                try:
                    a.source = "tal_planner.nominal_ascent"
                except AttributeError:
                    pass
        except ImportError as exc:
            log(f"nominal ascent: tal_planner.nominal_ascent unavailable ({exc}); using a synthetic ascent")
            a = _SyntheticAscent()
    log(f"nominal ascent source: {getattr(a, 'source', type(a).__name__)}, "
        f"t = {float(a.t[0]):.1f} .. {float(a.t[-1]):.1f} s")
    return a


def taem_report(veh, site, x_final, t_final: float, reached: bool = True) -> dict:
    """The flight's state where it crossed h_TAEM (ENTRY_STATES order) judged against the TAEM
    interface (`tal_planner.taem.judge`: box, |dv| <= 15 m/s, |dgamma| <= 1 deg)."""
    from tal_planner import taem
    return taem.judge(veh, site, x_final, t_final, reached=reached)


def _shift_phases(phases: dict, dt: float) -> dict:
    from tal_planner.solution import PhaseSolution
    if abs(dt) < 1e-9:
        return phases
    return {n: PhaseSolution.from_arrays(n, p.t + dt, p.x, p.u, p.states, p.controls, p.seg_start)
            for n, p in phases.items()}


class SimVehicleNode(Node):
    def __init__(self, node_name: str = "sim_vehicle", **kw):
        super().__init__(node_name, **kw)
        declare_all(self, SIM_PARAMS + SIM_EXTRA)
        from rosgraph_msgs.msg import Clock
        from sensor_msgs.msg import NavSatFix
        from std_msgs.msg import String
        from tal_msgs.msg import AbortDecision, AbortPlan, EngineFailure, VehicleState
        from tal_planner.vehicle.config import load_vehicle
        self._cls = {"state": VehicleState, "fix": NavSatFix, "clock": Clock, "fail": EngineFailure,
                     "str": String}
        self.veh = load_vehicle()
        self.pub_clock = self.create_publisher(Clock, T.CLOCK, T.qos_for_topic(T.CLOCK))
        self.pub_state = self.create_publisher(VehicleState, T.VEHICLE_STATE, T.qos_for_topic(T.VEHICLE_STATE))
        self.pub_fix = self.create_publisher(NavSatFix, T.NAVSAT, T.qos_for_topic(T.NAVSAT))
        self.pub_fail = self.create_publisher(EngineFailure, T.ENGINE_FAILURE, T.qos_for_topic(T.ENGINE_FAILURE))
        self.pub_replan = self.create_publisher(EngineFailure, C.REPLAN_REQUEST, T.qos_profile("events"))
        self.pub_report = self.create_publisher(String, C.TAEM_REPORT, T.qos_profile("decisions"))
        self.create_subscription(AbortPlan, T.ABORT_PLAN, self._on_plan, T.qos_for_topic(T.ABORT_PLAN))
        self.create_subscription(AbortPlan, T.ABORT_CANDIDATES, self._on_candidate, T.qos_for_topic(T.ABORT_CANDIDATES))
        self.create_subscription(AbortDecision, T.ABORT_DECISION, self._on_decision, T.qos_for_topic(T.ABORT_DECISION))
        self._cv = threading.Condition()
        self._plans: list = []          # AbortPlan messages for our failure, in arrival order
        self._replan_failed: list = []  # non-solved re-plan answers (stamp ns)
        self._decision = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self.done = threading.Event()
        self.report: dict = {}
        self.events: list[dict] = []    # timeline for the demo summary
        self.clock_offset = 0.0
        self.t = 0.0
        self.published: dict[str, int] = {}

    # ------------------------------------------------------------------ subscriptions
    def _on_plan(self, msg):
        with self._cv:
            if msg.failure_id == self.p_failure_id() and msg.status == msg.SOLVED:
                self._plans.append(msg)
                self._cv.notify_all()

    def _on_candidate(self, msg):
        with self._cv:
            if msg.failure_id == self.p_failure_id() and msg.status != msg.SOLVED and self._decision is not None:
                self._replan_failed.append(T.time_to_ns(msg.header.stamp))
                self._cv.notify_all()

    def _on_decision(self, msg):
        with self._cv:
            if msg.failure_id == self.p_failure_id():
                self._decision = msg
                self._cv.notify_all()

    def p_failure_id(self) -> int:
        return int(self.get_parameter("failure_id").value)

    # ------------------------------------------------------------------ publishing
    def _count(self, topic: str):
        self.published[topic] = self.published.get(topic, 0) + 1

    def _stamp(self, t: float):
        return T.seconds_to_time(t + self.clock_offset)

    def _publish(self, t: float, x: dict, *, phase: int, engines: int, tank: bool, mass: float, sigma=0.0):
        self.t = t
        clk = self._cls["clock"]()
        clk.clock = self._stamp(t)
        self.pub_clock.publish(clk)
        self._count(T.CLOCK)
        m = C.fill_state_msg(self._cls["state"](), t, x, phase=phase, engines=engines, tank=tank,
                             mass_total=mass, sigma=sigma)
        m.header.stamp, m.header.frame_id = self._stamp(t), "earth"
        self.pub_state.publish(m)
        self._count(T.VEHICLE_STATE)
        f = self._cls["fix"]()
        f.header.stamp, f.header.frame_id = m.header.stamp, "earth"
        f.latitude, f.longitude = math.degrees(x["phi"]), math.degrees(x["theta"])
        f.altitude = float(x["r"] - self.veh.Re)
        f.status.status = 0
        f.position_covariance_type = 0
        self.pub_fix.publish(f)
        self._count(T.NAVSAT)

    def _pace(self, dt_sim: float, rate: float):
        if rate > 0:
            time.sleep(dt_sim / rate)
        else:
            time.sleep(0.0005)  # as fast as possible, but let the executor threads run

    # ------------------------------------------------------------------ main loop
    def start(self):
        self._thread = threading.Thread(target=self._run_safe, name="sim-vehicle", daemon=True)
        self._thread.start()
        return self

    def stop(self):
        self._stop.set()
        with self._cv:
            self._cv.notify_all()
        if self._thread is not None:
            self._thread.join(5.0)

    def _run_safe(self):
        try:
            self.run()
        except Exception as exc:  # noqa: BLE001
            import traceback
            self.get_logger().error(f"simulation failed: {exc!r}\n{traceback.format_exc()}")
            self.report = {"error": repr(exc)}
        finally:
            self.done.set()

    def _event(self, what: str, **kw):
        kw.update(what=what, t_s=self.t, wall=time.perf_counter())
        self.events.append(kw)

    def run(self):
        from tal_planner import dynamics as dyn
        from tal_planner.thesis_cases import thesis_state
        p = values(self, SIM_PARAMS + SIM_EXTRA)
        log = self.get_logger()
        asc = load_ascent(p["nominal_bag"], log=log.info)
        t_first, t_last = float(asc.t[0]), float(asc.t[-1])
        if p["failure_time_s"] >= 0:
            t_fail = p["failure_time_s"]
        else:  # thesis case times (0/25/50/75/100 %), linear in between
            from tal_planner.thesis_cases import THESIS_PCTS
            t_fail = float(np.interp(p["failure_pct"], THESIS_PCTS, [thesis_state(q)["t0"] for q in THESIS_PCTS]))
        t_fail = float(min(max(t_fail, t_first), t_last))
        t = p["start_time_s"] if p["start_time_s"] >= 0 else t_first
        t = float(min(max(t, t_first), t_fail))
        self.clock_offset = max(0.0, 1.0 - t_first)
        dt = p["state_period_s"]
        log.info(f"nominal ascent from t={t:.1f} s, engine {p['failed_engine']} fails at t={t_fail:.2f} s, "
                 f"rate {p['rate'] or 'as fast as possible'}")
        # ---- nominal ascent
        while not self._stop.is_set():
            x = asc.state_at(t)
            self._publish(t, x, phase=0, engines=3, tank=True, mass=float(dyn.ascent_mass(x, self.veh)))
            if t >= t_fail - 1e-9:
                break
            step = min(dt, t_fail - t)
            self._pace(step, p["rate"])
            t += step
        if self._stop.is_set():
            return
        x_fail = asc.state_at(t_fail)
        fm = self._cls["fail"]()
        fm.header.stamp = self._stamp(t_fail)
        fm.t_failure_s, fm.engine, fm.failure_id = t_fail, int(p["failed_engine"]), int(p["failure_id"])
        self.pub_fail.publish(fm)
        self._count(T.ENGINE_FAILURE)
        self.failure_wall = time.perf_counter()
        self._event("failure", engine=fm.engine)
        log.warning(f"engine {fm.engine} failed at t={t_fail:.2f} s (failure_id {fm.failure_id})")
        # ---- wait for the decision / plan
        plan = self._wait_plan(0, p["decision_timeout_s"], p, t_fail, x_fail)
        if plan is None:
            d = self._decision
            self.report = {"inside": False, "inside_box": False, "no_plan": True,
                           "reason": d.summary if d is not None else "no decision within decision_timeout_s"}
            log.error(f"no abort plan: {self.report['reason']}")
            self._publish_report()
            return
        self._event("plan", site=plan.site_id, latency_wall_s=time.perf_counter() - self.failure_wall)
        # ---- fly
        x_asc = np.array([x_fail[k] for k in dyn.ASCENT_STATES], float)
        self._fly(plan, x_asc, t_fail, p)

    def _wait_plan(self, n_before: int, timeout_s: float, p, t, x, replan_stamp_ns=None):
        """Wait for plan number n_before+1 (or, for a re-plan, a failed answer). Returns the plan or None."""
        deadline = time.perf_counter() + timeout_s
        from tal_planner import dynamics as dyn
        with self._cv:
            while not self._stop.is_set():
                if len(self._plans) > n_before:
                    return self._plans[-1]
                if replan_stamp_ns is not None and any(s >= replan_stamp_ns for s in self._replan_failed):
                    return None
                if replan_stamp_ns is None and self._decision is not None and not self._decision.feasible:
                    return None
                left = deadline - time.perf_counter()
                if left <= 0:
                    return None
                if p["hold_for_plan"] or replan_stamp_ns is not None:
                    self._cv.wait(min(left, 0.1))
                else:  # sim time runs on; the vehicle is held on its state (no model of the wait)
                    self._cv.release()
                    try:
                        step = p["state_period_s"]
                        self._pace(step, p["rate"])
                        t += step
                        self._publish(t, x, phase=0, engines=2, tank=True,
                                      mass=float(dyn.ascent_mass(x, self.veh)))
                    finally:
                        self._cv.acquire()
        return None

    def _fly(self, plan, x_start, t_start, p):
        """Fly `plan` from (t_start, x_start), re-planning on the way: at each `replan_at_s` in the
        abort ascent (a full abort plan from the current ascent state) and every
        `entry_replan_period_s` in the entry glide (an entry-only plan from the current glide state).
        An adopted re-plan is flown from the state of its request time; after a failed one the
        vehicle flies on along the current arcs."""
        from tal_planner import dynamics as dyn
        from tal_planner.sites import get_site
        log = self.get_logger()
        ascent_req = sorted(t_start + float(s) for s in p["replan_at_s"])
        t, t_entry = t_start, None
        arcs, fresh = self._fly_arcs(plan, t_start, x_start, p), True
        while True:
            if arcs[0].phase != "entry":  # a full plan: its entry interface anchors the entry re-plans
                t_entry = float(arcs[-1].t[0])
            t_req = self._next_request(arcs, t, t_entry, ascent_req, p)
            stop = self._fly_until(arcs, t, t_req, p, dyn, include_start=fresh)
            if stop is None:
                return
            if t_req is None:
                break
            xk, phase = stop
            ascent_req = [r for r in ascent_req if r > t_req + 1e-6]
            new = self._request_replan(t_req, xk, p, phase)
            t, fresh = t_req, new is not None
            if new is not None:
                plan, arcs = new, self._fly_arcs(new, t_req, xk, p)
        xf, tf = arcs[-1].final, float(arcs[-1].t[-1])
        site = get_site(plan.site_id)
        adopted = [e for e in self.events if e["what"] == "replan" and e.get("adopted")]
        self.report = taem_report(self.veh, site, xf, tf, reached=arcs[-1].event == "taem")
        self.report.update(cl_scale=p["cl_scale"], cd_scale=p["cd_scale"], replans=len(adopted),
                           entry_replans=sum(1 for e in adopted if e.get("phase") == "entry"))
        self._publish_abort(tf, xf, PHASE_CODES["taem"], arcs[-1], dyn)
        self._event("taem", **self.report)
        taem_msg = ("TAEM: " + ("INSIDE" if self.report["inside"] else f"NOT inside ({self.report['miss']})")
                    + f"; h err {self.report['h_err_m']:.0f} m, v err {self.report['v_err_mps']:.1f} m/s, "
                      f"gamma err {self.report['gamma_err_deg']:.2f} deg, lon/lat "
                      f"{self.report['lon_err_half_widths']:+.3f}/{self.report['lat_err_half_widths']:+.3f} half-widths")
        if self.report["inside"]:  # one severity per call site (rclpy refuses to change it between calls)
            log.info(taem_msg)
        else:
            log.warning(taem_msg)
        self._publish_report()

    def _fly_arcs(self, plan, t, x, p) -> list:
        """Integrate `plan` (full abort or entry-only, shifted to start at t) from the state x
        (ASCENT_STATES for a full plan, ENTRY_STATES for an entry-only one)."""
        from tal_planner.scoring import fly_plan
        phases = _shift_phases(C.plan_msg_to_phases(plan), t - plan.phase_boundary_times_s[0])
        x0 = np.array(x, float)
        if "ascent" in phases:
            x0[8] = phases["ascent"].x[0, 8]  # alpha is free at the plan start: take the plan's
        tw = time.perf_counter()
        arcs = fly_plan(self.veh, phases, control="plan", cl_scale=p["cl_scale"], cd_scale=p["cd_scale"], x0=x0)
        self.get_logger().info(
            f"flying {'/'.join(a.phase for a in arcs)} plan to {plan.site_id} from t={t:.1f} s (integration "
            f"{time.perf_counter() - tw:.1f} s; phases end at {', '.join(f'{a.t[-1]:.0f}' for a in arcs)} s)")
        return arcs

    @staticmethod
    def _next_request(arcs, t, t_entry, ascent_req, p):
        """Sim time of the next re-plan request along `arcs` after t, or None: the next pending
        `replan_at_s` time inside the abort ascent, or the next multiple of `entry_replan_period_s`
        after the entry interface t_entry that leaves at least ENTRY_REPLAN_MIN_LEFT_S of glide."""
        cand = []
        if arcs[0].phase == "ascent":
            cand += [r for r in ascent_req if t + 1e-6 < r < arcs[0].t[-1] - 1.0][:1]
        period = p["entry_replan_period_s"]
        if period > 0 and t_entry is not None:
            k = max(1, math.floor((t - t_entry) / period + 1e-9) + 1)
            r = t_entry + k * period
            if r < arcs[-1].t[-1] - ENTRY_REPLAN_MIN_LEFT_S:
                cand.append(r)
        return min(cand) if cand else None

    def _fly_until(self, arcs, t, t_stop, p, dyn, include_start=True):
        """Publish the states along `arcs` from t to t_stop (None: to the end), paced by abort_rate.
        Returns (state at t_stop, its phase name), (final state, phase) at the end, None if stopped."""
        prev, last = t, None
        for arc in arcs:
            if arc.t[-1] <= t + 1e-9 and arc is not arcs[-1]:
                continue
            end = arc.t[-1] if t_stop is None else min(arc.t[-1], t_stop)
            grid = np.append(np.arange(max(t, arc.t[0]), end, p["abort_state_period_s"]), end)
            if not include_start:
                grid = grid[grid > t + 1e-9]
            for tk in grid:
                if self._stop.is_set():
                    return None
                xk = np.array([np.interp(tk, arc.t, arc.x[:, j]) for j in range(arc.x.shape[1])])
                self._publish_abort(tk, xk, PHASE_CODES[arc.phase], arc, dyn)
                self._pace(max(tk - prev, 0.0), p["abort_rate"])
                prev, last = tk, (xk, arc.phase)
            if t_stop is not None and t_stop <= arc.t[-1]:
                break
        return last

    def _publish_abort(self, t, xk, phase, arc, dyn):
        if phase == 1:
            x = dict(zip(dyn.ASCENT_STATES, xk))
            sigma = float(np.interp(t, arc.t, arc.u[:, dyn.ASCENT_CONTROLS.index("sigma")]))
            self._publish(t, x, phase=1, engines=2, tank=True, mass=float(dyn.ascent_mass(x, self.veh)), sigma=sigma)
        elif phase == 2:
            x = dict(zip(dyn.OMS_STATES, xk))
            x.update(m1=0.0, m2=float(xk[6] - self.veh.orbiter_inert_mass), alpha=0.0)
            self._publish(t, x, phase=2, engines=0, tank=False, mass=float(xk[6]))
        else:
            x = dict(zip(dyn.ENTRY_STATES, xk))
            x.update(m1=0.0, m2=max(0.0, float(xk[6] - self.veh.orbiter_inert_mass)))
            self._publish(t, x, phase=phase, engines=0, tank=False, mass=float(xk[6]), sigma=float(xk[8]))

    def _request_replan(self, t_req, xk, p, phase="ascent"):
        n = len(self._plans)
        rq = self._cls["fail"]()
        rq.header.stamp = self._stamp(t_req)
        rq.t_failure_s, rq.engine, rq.failure_id = float(t_req), int(p["failed_engine"]), int(p["failure_id"])
        w = time.perf_counter()
        self.pub_replan.publish(rq)
        self._count(C.REPLAN_REQUEST)
        self.get_logger().info(f"re-plan requested at t={t_req:.1f} s ({phase})")
        new = self._wait_plan(n, p["replan_timeout_s"], p, t_req, None,
                              replan_stamp_ns=T.time_to_ns(rq.header.stamp))
        self._event("replan", adopted=new is not None, phase=phase, latency_wall_s=time.perf_counter() - w,
                    site=new.site_id if new is not None else "")
        if new is None:
            self.get_logger().warning("re-plan failed or timed out: continuing with the current plan")
        return new

    def _publish_report(self):
        s = self._cls["str"]()
        s.data = json.dumps(self.report, sort_keys=True)
        self.pub_report.publish(s)
        self._count(C.TAEM_REPORT)
