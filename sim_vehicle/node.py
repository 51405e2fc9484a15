"""Simulated vehicle node.

* Publishes /clock (it owns sim time; every other node runs with use_sim_time), a
  VehicleState and a NavSatFix every ``state_period_s`` along the nominal ascent
  (``tal_planner.onboard.nominal_ascent.load_nominal_ascent()``; if that module is missing, a
  synthetic ascent through the five thesis states — the source used is logged).
* Fails engine ``failed_engine`` at ``failure_time_s`` (or at ``failure_pct`` of the
  ascent: the thesis case time): publishes the state at the failure, then the EngineFailure.
* With ``fly_provisional`` (default) flies the provisional plan (/abort/provisional_plan, a
  fresh readiness plan the decision node publishes at the failure instant) until the chosen
  plan arrives (`closed_loop.ClosedLoop`: handed over on the chosen plan's clock when the state
  is within 5 km / 30 m/s of it); without one, the bridge (two engines, nominal steering).
* Holds sim time (``hold_for_plan``) until the chosen plan arrives on /abort/plan (or the
  decision says no site is feasible), then flies it with ``fly_plan`` (tank drop and phase
  switches included; entry CL/CD scaled by ``cl_scale``/``cd_scale``), publishing states
  along the integrated arcs. At each ``replan_at_s`` (after the failure, while in the abort
  ascent) and every ``entry_replan_period_s`` of the entry glide (from entry interface; none
  in the last ENTRY_REPLAN_MIN_LEFT_S) it requests a re-plan on /abort/replan_request, holds,
  and continues from its current state with the new plan (a full abort plan in the ascent,
  an entry-only plan in the glide), or along the old one if the re-plan fails or times out.
* One VehicleState (with its /clock and NavSatFix) per sim instant: at a phase switch only the
  new phase's state (tank separation: the orbiter, tank_attached false; OMS cut-off: the glide;
  the h_TAEM crossing: TAEM); a re-plan request's state is published only if that instant is
  not out yet (the planner then has exactly one state of the request time, in its phase).
* Where the glide crosses h_TAEM (an integration event, not the plan's end time) it reports
  that state against the TAEM interface (`tal_planner.onboard.taem.judge`: lon/lat offsets in box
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
from sim_vehicle.planner_port import PlannerPort

PHASE_CODES = {"ascent": 1, "oms": 2, "entry": 3, "taem": 4}  # VehicleState.flight_phase
# no entry re-plan in the last this much of the planned glide (little control authority left,
# and the re-plan would only re-aim the last few kilometres)
ENTRY_REPLAN_MIN_LEFT_S = 60.0
# The loop's ascent step here: it looks for an answer between steps (ClosedLoop default 5 s)
SIM_ASCENT_STEP_S = 1.0

SIM_EXTRA = [Param("abort_rate", 0.0, "sim-time / wall-time factor while flying the abort (0 = as fast as "
                   "possible)", 0.0, 1000.0),
             # the standalone command (tal-sim-vehicle, tal_planner.ros.commands) only:
             Param("wait_for_subscribers", 0, "tal-sim-vehicle: start the flight only when /vehicle/state and "
                   "/clock each have at least this many subscribers (e.g. 3: planner, decision, recorder); "
                   "volatile samples published before a reader matched are lost to it (0 = no wait)", 0, 64, 1),
             Param("wait_for_subscribers_timeout_s", 120.0, "tal-sim-vehicle: start anyway (with a warning) "
                   "after this much wall time without the subscribers", 0.0, 3600.0),
             Param("match_settle_s", 1.0, "tal-sim-vehicle: wall time between the subscribers matching and "
                   "the first sample (the other side's discovery finishing too)", 0.0, 60.0),
             Param("linger_s", 2.0, "tal-sim-vehicle: stay up this long after the flight (late readers get "
                   "the last samples) before exiting", 0.0, 600.0)]


class _SyntheticAscent:
    """Nominal ascent through the five thesis states (PCHIP in time); alpha = 0."""

    source = "synthetic (thesis states 0-100 %, PCHIP)"

    def __init__(self):
        from scipy.interpolate import PchipInterpolator
        from tal_planner.vehicle.thesis_cases import THESIS_PCTS, thesis_state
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
        rows = [m for topic, _t, m, _l, _p in read_bag(path) if T.relative_name(topic) == T.VEHICLE_STATE
                and m.flight_phase == 0]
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


def load_ascent(bag: str = "", log=print, veh=None):
    """The nominal ascent: bag (if given) > tal_planner.onboard.nominal_ascent (of `veh`'s planning
    model) > synthetic. Logs the source."""
    if bag:
        a = _BagAscent(bag)
    else:
        try:
            from tal_planner.onboard.nominal_ascent import load_nominal_ascent
            a = load_nominal_ascent(veh=veh)
            if not hasattr(a, "source"):
                try:
                    a.source = "tal_planner.onboard.nominal_ascent"
                except AttributeError:
                    pass
        except ImportError as exc:
            log(f"nominal ascent: tal_planner.onboard.nominal_ascent unavailable ({exc}); using a synthetic ascent")
            a = _SyntheticAscent()
    log(f"nominal ascent source: {getattr(a, 'source', type(a).__name__)}, "
        f"t = {float(a.t[0]):.1f} .. {float(a.t[-1]):.1f} s")
    return a


def taem_report(veh, site, x_final, t_final: float, reached: bool = True) -> dict:
    """The flight's state where it crossed h_TAEM (ENTRY_STATES order) judged against the TAEM
    interface (`tal_planner.onboard.taem.judge`: box, |dv| <= 15 m/s, |dgamma| <= 1 deg)."""
    from tal_planner.onboard import taem
    return taem.judge(veh, site, x_final, t_final, reached=reached)


def _shift_phases(phases: dict, dt: float) -> dict:
    from tal_planner.ocp.solution import PhaseSolution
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
        from tal_msgs.msg import AbortDecision, AbortPlan, EngineFailure, ReplanRequest, VehicleState
        from tal_planner.vehicle.config import load_vehicle
        self._cls = {"state": VehicleState, "fix": NavSatFix, "clock": Clock, "fail": EngineFailure, "replan": ReplanRequest,
                     "str": String}
        self.veh = load_vehicle(model=self.get_parameter("model").value)
        self.pub_clock = self.create_publisher(Clock, T.CLOCK, T.qos_for_topic(T.CLOCK))
        self.pub_state = self.create_publisher(VehicleState, T.VEHICLE_STATE, T.qos_for_topic(T.VEHICLE_STATE))
        self.pub_fix = self.create_publisher(NavSatFix, T.NAVSAT, T.qos_for_topic(T.NAVSAT))
        self.pub_fail = self.create_publisher(EngineFailure, T.ENGINE_FAILURE, T.qos_for_topic(T.ENGINE_FAILURE))
        self.pub_replan = self.create_publisher(ReplanRequest, C.REPLAN_REQUEST, T.qos_profile("events"))
        self.pub_report = self.create_publisher(String, C.TAEM_REPORT, T.qos_profile("decisions"))
        self.create_subscription(AbortPlan, T.ABORT_PLAN, self._on_plan, T.qos_for_topic(T.ABORT_PLAN))
        self.create_subscription(AbortPlan, T.ABORT_CANDIDATES, self._on_candidate, T.qos_for_topic(T.ABORT_CANDIDATES))
        self.create_subscription(AbortPlan, C.PROVISIONAL_PLAN, self._on_provisional, T.qos_for_topic(T.ABORT_PLAN))
        self.create_subscription(AbortDecision, T.ABORT_DECISION, self._on_decision, T.qos_for_topic(T.ABORT_DECISION))
        self._cv = threading.Condition()
        self._plans: list = []          # AbortPlan messages for our failure, in arrival order
        self._replan_failed: list = []  # non-solved re-plan answers (stamp ns)
        self._decision = None
        self._provisional = None        # the provisional AbortPlan of our failure (the first valid one)
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self.done = threading.Event()
        self.report: dict = {}
        self.events: list[dict] = []    # timeline for the demo summary
        self.clock_offset = 0.0
        self.t = 0.0
        self.published: dict[str, int] = {}
        self._last_sample = (-math.inf, -1)  # (t [s], flight_phase) of the last VehicleState published
        self._published_states: list = []  # every VehicleState published (tests: time never goes back)

    # ------------------------------------------------------------------ subscriptions
    def _on_plan(self, msg):
        with self._cv:
            if msg.failure_id == self.p_failure_id() and msg.status == msg.SOLVED:
                self._plans.append(msg)
                self._cv.notify_all()

    def _on_provisional(self, msg):
        """The decision node's provisional plan of our failure: kept if it converts to phases
        with an ascent and an OMS phase (else logged and ignored); the first one only."""
        if msg.failure_id != self.p_failure_id() or msg.status != msg.SOLVED:
            return
        try:
            ph = C.plan_msg_to_phases(msg)
            if not {"ascent", "oms"} <= set(ph):
                raise ValueError(f"phases {sorted(ph)}, need ascent and oms")
        except Exception as exc:  # noqa: BLE001 - a malformed message must not stop the vehicle
            self.get_logger().warning(f"provisional plan of failure {msg.failure_id} ignored: {exc}")
            return
        with self._cv:
            if self._provisional is None:
                self._provisional = {"phases": ph, "site_id": msg.site_id, "t_state": float(ph["ascent"].t0)}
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
        self._last_sample = (t, phase)
        clk = self._cls["clock"]()
        clk.clock = self._stamp(t)
        self.pub_clock.publish(clk)
        self._count(T.CLOCK)
        m = C.fill_state_msg(self._cls["state"](), t, x, phase=phase, engines=engines, tank=tank,
                             mass_total=mass, sigma=sigma)
        m.header.stamp, m.header.frame_id = self._stamp(t), "earth"
        self.pub_state.publish(m)
        self._count(T.VEHICLE_STATE)
        self._published_states.append(m)
        f = self._cls["fix"]()
        f.header.stamp, f.header.frame_id = m.header.stamp, "earth"
        f.latitude, f.longitude = math.degrees(x["phi"]), math.degrees(x["theta"])
        f.altitude = float(x["r"] - self.veh.Re)
        f.status.status = 0
        f.position_covariance_type = 0
        self.pub_fix.publish(f)
        self._count(T.NAVSAT)

    def _pace(self, dt_sim: float, rate: float, until=None):
        """Sleep dt_sim / rate [wall s] (rate 0: as fast as possible); with ``until``, wake as soon
        as it is true (checked at every plan/decision arrival, under the node's condition)."""
        if rate <= 0:
            time.sleep(0.0005)  # as fast as possible, but let the executor threads run
            return
        if until is None:
            time.sleep(dt_sim / rate)
            return
        t_end = time.monotonic() + dt_sim / rate
        with self._cv:
            while not until() and not self._stop.is_set():
                left = t_end - time.monotonic()
                if left <= 0:
                    break
                self._cv.wait(left)

    def _answer_ready(self) -> bool:
        """The pending request's answer has arrived (call under self._cv)."""
        port = getattr(getattr(self, "loop", None), "planner", None)
        rq = getattr(port, "_req", None)
        return rq is not None and port._answer(rq) is not None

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
        from tal_planner.vehicle import dynamics as dyn
        from tal_planner.vehicle.thesis_cases import thesis_state
        p = values(self, SIM_PARAMS + SIM_EXTRA)
        log = self.get_logger()
        asc = load_ascent(p["nominal_bag"], log=log.info, veh=self.veh)
        t_first, t_last = float(asc.t[0]), float(asc.t[-1])
        if p["failure_time_s"] >= 0:
            t_fail = p["failure_time_s"]
        else:  # thesis case times (0/25/50/75/100 %), linear in between
            from tal_planner.vehicle.thesis_cases import THESIS_PCTS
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
        self._fly_closed_loop(t_fail, np.array([x_fail[k] for k in dyn.ASCENT_STATES], float), p)

    # ------------------------------------------------------------------ the abort: the closed loop
    def _fly_closed_loop(self, t_fail, x_fail, p):
        """Fly the abort through `sim_vehicle.closed_loop.ClosedLoop` (the same loop the Monte
        Carlo and the tests run in-process), with the planner on the other side of ROS
        (`_RosPlannerPort`). Time does not stop for planning unless hold_for_plan is set: the
        vehicle flies on (two engines on the nominal steering, then its plan under guidance)
        while a plan is computed, and adopts it when it arrives."""
        from sim_vehicle.closed_loop import ClosedLoop, Dispersion
        log = self.get_logger()
        port = _RosPlannerPort(self, p)
        self._last_pub, self._last_pace = -math.inf, None
        self._p = p
        truth = {}
        if p["world"] == "truth":
            from sim_vehicle.truth.dispersions import Dispersions
            seed = int(p["truth_seed"])
            truth = {"world": "truth",
                     "truth_dispersions": Dispersions.draw(seed) if seed >= 0 else Dispersions.nominal()}
            log.info(f"flying the truth world (dispersions: {'seed %d' % seed if seed >= 0 else 'all off'})")
        loop = ClosedLoop(self.veh, port, Dispersion(cl_scale=p["cl_scale"], cd_scale=p["cd_scale"]), **truth,
                          latency="held" if p["hold_for_plan"] else "arrival",
                          replan_at_s=p["replan_at_s"], replan_period_s=p["entry_replan_period_s"],
                          replan_min_left_s=ENTRY_REPLAN_MIN_LEFT_S, on_state=self._on_loop_state,
                          plan_timeout_s=math.inf, should_stop=self._stop.is_set,
                          ascent_step_s=SIM_ASCENT_STEP_S, fly_provisional=p["fly_provisional"])
        self.loop = loop
        port.loop = loop
        res = loop.run_from(t_fail, x_fail)
        self.flight = res
        for rec in res.plans[1:]:
            self._event("replan", adopted=bool(rec["adopted"]),
                        phase={"abort": "ascent", "oms": "oms"}.get(rec["kind"], "entry"),
                        latency_wall_s=float(rec.get("wall_s", math.nan)), site=rec.get("site_id") or "",
                        t_request=rec["t_request"], declined=bool(rec.get("declined")),
                        t_adopted=rec.get("t_adopted"))
            self.events[-1]["t_s"] = rec["t_request"]
        if res.plans and res.plans[0].get("adopted"):
            first = res.plans[0]
            self.events.insert(1, {"what": "plan", "site": first["site_id"], "latency_wall_s": first.get("wall_s"),
                                   "t_s": first.get("t_adopted"), "wall": 0.0})
        if self._stop.is_set():
            return
        rep = dict(res.report)
        if rep.get("no_plan"):
            d = self._decision
            rep.setdefault("reason", d.summary if d is not None else "no decision within decision_timeout_s")
            self.report = rep
            log.error(f"no abort plan: {self.report['reason']}")
            self._publish_report()
            return
        rep.update(cl_scale=p["cl_scale"], cd_scale=p["cd_scale"])
        self.report = rep
        if "h_err_m" not in rep:  # the flight was lost before the glide (e.g. the plant failed)
            log.error(f"abort flight lost: {rep.get('miss')}")
            self._publish_report()
            return
        ent = res.arcs[-1]
        self._publish_abort(float(ent.t[-1]), ent.final, PHASE_CODES["taem"], ent, None)
        self._event("taem", **self.report)
        taem_msg = ("TAEM: " + ("INSIDE" if rep["inside"] else f"NOT inside ({rep['miss']})")
                    + f"; h err {rep['h_err_m']:.0f} m, v err {rep['v_err_mps']:.1f} m/s, "
                      f"gamma err {rep['gamma_err_deg']:.2f} deg, lon/lat "
                      f"{rep['lon_err_half_widths']:+.3f}/{rep['lat_err_half_widths']:+.3f} half-widths")
        if rep["inside"]:  # one severity per call site (rclpy refuses to change it between calls)
            log.info(taem_msg)
        else:
            log.warning(taem_msg)
        self._publish_report()

    def _on_loop_state(self, t, x, phase, arc):
        """The loop's states (one per sim instant): published every abort_state_period_s (and at phase changes), paced
        by abort_rate; while a plan is pending, at least at real time (sim time is never held, and
        planning costs the vehicle its wall time)."""
        p = self._p
        if phase == "failure":
            self._last_pub, self._last_phase, self._last_pace = t, "failure", t
            return
        code = {"ascent": 1, "oms": 2, "entry": 3}[phase]
        rate = p["abort_rate"]
        pending = getattr(self, "loop", None) is not None and self.loop.pending is not None and not p["hold_for_plan"]
        if pending:
            rate = rate if rate > 0 else 1.0
        if rate > 0:
            # paced state by state, not only at the published samples: the loop looks for an
            # answer between its steps (1 s of sim), so an answer is adopted within a step of its
            # arrival, in sim time as in wall time; while pending the wait ends as soon as the
            # answer is in. Paced at the samples only, the vehicle waited out abort_state_period_s
            # (5 s) at real time before looking: every re-plan through the nodes took ~5.1 s and
            # each ascent re-plan looked late enough for a catch-up (measured in make demo).
            if self._last_pace is not None and t > self._last_pace:
                self._pace(t - self._last_pace, rate, until=self._answer_ready if pending else None)
            self._last_pace = t if self._last_pace is None else max(t, self._last_pace)
        if t <= self._last_sample[0] + 1e-9:
            return  # one sample per sim instant (the loop emits each instant once; a request may have published it)
        if arc is not None and arc.event == "taem" and abs(t - float(arc.t[-1])) < 1e-9:
            return  # the h_TAEM crossing: published once, as the TAEM-phase sample, after the flight
        if t - self._last_pub < p["abort_state_period_s"] - 1e-9 and phase == self._last_phase:
            return
        self._publish_abort(t, x, code, arc, None)
        if rate <= 0:
            self._pace(0.0, rate)  # as fast as possible: let the executor threads run
        self._last_pub, self._last_phase = t, phase

    def _publish_abort(self, t, xk, phase, arc, _unused=None):
        from tal_planner.vehicle import dynamics as dyn
        if phase == 1:
            x = dict(zip(dyn.ASCENT_STATES, xk))
            sigma = float(np.interp(t, arc.t, arc.u[:, dyn.ASCENT_CONTROLS.index("sigma")])) if arc is not None else 0.0
            self._publish(t, x, phase=1, engines=2, tank=True, mass=float(dyn.ascent_mass(x, self.veh)), sigma=sigma)
        elif phase == 2:
            x = dict(zip(dyn.OMS_STATES, xk))
            x.update(m1=0.0, m2=float(xk[6] - self.veh.orbiter_inert_mass), alpha=0.0)
            self._publish(t, x, phase=2, engines=0, tank=False, mass=float(xk[6]))
        else:
            x = dict(zip(dyn.ENTRY_STATES, xk))
            x.update(m1=0.0, m2=max(0.0, float(xk[6] - self.veh.orbiter_inert_mass)))
            self._publish(t, x, phase=phase, engines=0, tank=False, mass=float(xk[6]), sigma=float(xk[8]))

    def _publish_report(self):
        """/vehicle/taem_report: the report, plus the re-plans as flown (``replan_events``: t_s,
        phase, adopted, declined, latency_wall_s) and the vehicle's message counts per topic
        (``published``, this report included): what tal-demo --processes summarises."""
        s = self._cls["str"]()
        rep = dict(self.report)
        rep["replan_events"] = [{k: e.get(k) for k in ("t_s", "phase", "adopted", "declined", "latency_wall_s")}
                                for e in self.events if e["what"] == "replan"]
        rep["published"] = dict(self.published, **{C.TAEM_REPORT: self.published.get(C.TAEM_REPORT, 0) + 1})
        s.data = json.dumps(rep, sort_keys=True, default=float)
        self.pub_report.publish(s)
        self._count(C.TAEM_REPORT)


class _RosPlannerPort(PlannerPort):
    """`closed_loop.PlannerPort` over ROS: the failure is the EngineFailure already published
    (the planner node plans from its own state stream), a re-plan is a request on
    /abort/replan_request after the current state; answers are the AbortPlan of our failure on
    /abort/plan, or a non-solved candidate / infeasible decision (no plan)."""

    def __init__(self, node: SimVehicleNode, p):
        self.node, self.p = node, p
        self.loop = None
        self._req = None
        self._provisional_taken = False

    def request(self, kind, state, t, site_id=None):
        n = self.node
        with n._cv:
            first = self._req is None and not getattr(self, "_asked", False)
            self._asked = True
            # the first request is the EngineFailure already published: its plan may be in before
            # this call (plans of this failure only: none before it), so count from zero
            self._req = {"kind": kind, "n_before": 0 if first else len(n._plans),
                         "wall": n.failure_wall if first else time.perf_counter(), "stamp": None,
                         "timeout": self.p["decision_timeout_s"] if first else self.p["replan_timeout_s"],
                         "first": first}
        if first:
            return
        rq = n._cls["replan"]()
        rq.header.stamp = n._stamp(t)
        rq.t_request_s, rq.failure_id = float(t), int(self.p["failure_id"])
        rq.lift_scale, rq.drag_scale = float(state.get("kl", 0.0)), float(state.get("kd", 0.0))
        # the planner plans from its latest state: make it this one
        from tal_planner.vehicle import dynamics as dyn
        names, code = {"abort": (dyn.ASCENT_STATES, 1), "oms": (dyn.OMS_STATES, 2)}.get(kind, (dyn.ENTRY_STATES, 3))
        x = np.array([state[k] for k in names], float)
        x_true = self.loop.current_state() if self.loop is not None else None
        last_t, last_code = n._last_sample
        if abs(last_t - t) > 1e-9 or last_code != code:  # one sample per sim instant: not published yet
            n._publish_abort(t, x if x_true is None else x_true, code,
                             self.loop.current_arc() if self.loop is not None else None)
        n._last_pub = t
        self._req["stamp"] = T.time_to_ns(rq.header.stamp)
        n.pub_replan.publish(rq)
        n._count(C.REPLAN_REQUEST)
        n.get_logger().info(f"re-plan requested at t={t:.1f} s ({ {'abort': 'ascent', 'oms': 'oms'}.get(kind, 'entry')})")

    def provisional(self):
        """The provisional plan of our failure once it is in (once), its age from the failure."""
        n = self.node
        with n._cv:
            got = n._provisional
            if got is None or self._provisional_taken:
                return None
            self._provisional_taken = True
        t_fail = self.loop.t_fail if self.loop is not None else got["t_state"]
        return dict(got, age_s=t_fail - got["t_state"])

    def result(self, block=False):
        n, rq = self.node, self._req
        if rq is None:
            return None
        with n._cv:
            deadline = time.perf_counter() + (rq["timeout"] if block else 0.0)
            while True:
                ans = self._answer(rq)
                if ans is not None or not block or n._stop.is_set():
                    break
                left = deadline - time.perf_counter()
                if left <= 0:
                    ans = {"phases": None, "site_id": None, "reason": "no answer within the time-out"}
                    break
                n._cv.wait(min(left, 0.1))
        if ans is None:
            if time.perf_counter() - rq["wall"] > rq["timeout"]:
                ans = {"phases": None, "site_id": None, "reason": "no answer within the time-out"}
            else:
                return None
        ans["wall_s"] = time.perf_counter() - rq["wall"]
        self._req = None
        return ans

    def _answer(self, rq):
        n = self.node
        if len(n._plans) > rq["n_before"]:
            msg = n._plans[-1]
            return {"phases": C.plan_msg_to_phases(msg), "site_id": msg.site_id, "reason": "solved"}
        if rq["stamp"] is not None and any(s >= rq["stamp"] for s in n._replan_failed):
            return {"phases": None, "site_id": None, "reason": "re-plan not solved"}
        if rq["first"] and n._decision is not None and not n._decision.feasible:
            return {"phases": None, "site_id": None, "reason": n._decision.summary}
        return None
