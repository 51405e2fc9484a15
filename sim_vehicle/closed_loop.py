"""The closed loop, once, without ROS: plant + onboard guidance + planner.

One flight = nominal ascent -> engine failure -> the abort plan (computed while the vehicle
flies on) -> ascent and OMS phases of the plan flown from the vehicle's state -> the entry
glide under closed-loop guidance (`guidance.EntryGuidance`, with entry re-plans every
`replan_period_s` adopted when they arrive) -> judged where the glide crosses h_TAEM
(`taem.judge`).

Who does what:
* the *plant* is the world the flight flies in (`FlightOptions.world`): "model" is `Plant`,
  the planner's own equations of motion (`integrate.integrate_phase`, i.e. `dynamics`, in the
  planning model of `veh`) with the flight's scale-factor dispersions (entry CL, CD, density);
  "truth" is `sim_vehicle.truth_plant.TruthPlant`, the independent truth world (docs/truth.md)
  with the flight's `truth.Dispersions` draw. It flies the controls it is given; it is not a
  planner;
* the *guidance* (on board) turns the current plan into attitude commands every cycle;
* the *planner* is a port (`PlannerPort`): `InProcessPlanner` calls `AbortPlanner` directly
  (the Monte Carlo, the tests); the simulated-vehicle node supplies one that talks ROS.

Time does not stop for planning (`latency`): a plan requested at t is adopted at
t + latency, the vehicle flying on meanwhile (two engines on the nominal steering after the
failure; the current plan under guidance in the glide). latency = "measured" uses the planner's
wall time as sim time (a real-time vehicle), a number is a fixed delay in sim seconds, and
"held" (0) is the held clock of deterministic tests.

Dispersions, world "model" (`Dispersion`): the density scale multiplies rho in the entry glide,
where it is flown as rho*CL and rho*CD (the entry equations see only those products); the mated
ascent and the OMS phase are flown undispersed (decision, docs/guidance.md). The navigation
error (white) is added to the state handed to the planner (not to the guidance's state).

World "truth": the truth's Gauss-Markov navigation error is in the state handed to the planner
AND to the guidance (its predictor and its aerodynamic estimate), the guidance's (L, D) are the
IMU's (bias, scale factor, noise); the navigator reports the position over the WGS-84 ellipsoid
(`nav_frame` "geodetic": Re + geodetic altitude, geodetic latitude). The judge sees the true
state: the flight ends where the true geodetic altitude crosses h_TAEM, and box, speed and
flight-path angle are the truth's (Earth-fixed geodetic position, Earth-relative velocity).

States in ``dynamics.*_STATES`` order, SI units.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import asdict, dataclass, field

import numpy as np

from tal_planner.vehicle import dynamics as dyn
from tal_planner.onboard import taem
from tal_planner.onboard.guidance import EntryGuidance, GuidanceConfig
from tal_planner.onboard.integrate import Arc
from tal_planner.ocp.solution import PhaseSolution
from sim_vehicle.model_plant import Dispersion, Plant
from sim_vehicle.planner_port import NO_SITE_REACHABLE, InProcessPlanner, PlannerPort, oms_replan_state

# The provisional plan (a fresh readiness plan the decision node publishes at the failure):
# the vehicle looks for it every PROVISIONAL_POLL_S of sim time for the first PROVISIONAL_WAIT_S
# after the failure (through the nodes it arrives within ~10 ms); the refined plan that replaces
# it is flown at its own times when the vehicle's state is within these of the refined plan's
PROVISIONAL_POLL_S, PROVISIONAL_WAIT_S = 0.1, 2.0
PROVISIONAL_HANDOVER_M, PROVISIONAL_HANDOVER_MPS = 5.0e3, 30.0

# Dispersion, Plant, PlannerPort, InProcessPlanner and NO_SITE_REACHABLE live in model_plant and
# planner_port; they stay importable from here, the closed loop's public face
__all__ = ["Dispersion", "Plant", "PlannerPort", "InProcessPlanner", "ClosedLoop", "FlightOptions", "FlightResult", "fly_flight",
           "oms_replan_state", "osculating_apsides", "WORLDS", "NO_SITE_REACHABLE"]

WORLDS = ("model", "truth")


@dataclass
class FlightResult:
    report: dict
    arcs: list            # flown Arcs in order (ascent law, plan phases, entry steps merged)
    plans: list           # [{t_request, t_adopted, kind, site_id, wall_s, adopted, phases}]
    guidance_log: list
    dispersion: dict
    events: list = field(default_factory=list)

    def entry_track(self):
        a = [x for x in self.arcs if x.phase == "entry"]
        return (np.concatenate([x.t for x in a]), np.vstack([x.x for x in a])) if a else (None, None)


def _entry_state_dict(t, x):
    return dict(zip(dyn.ENTRY_STATES, (float(v) for v in x)), t0=float(t), phase="entry")


def _ascent_state_dict(t, x):
    return dict(zip(dyn.ASCENT_STATES, (float(v) for v in x)), t0=float(t))


def _shift(ps: PhaseSolution, dt: float) -> PhaseSolution:
    return PhaseSolution.from_arrays(ps.name, ps.t + dt, ps.x, ps.u, ps.states, ps.controls, ps.seg_start)


@dataclass
class FlightOptions:
    """How one closed-loop flight is flown (`ClosedLoop(veh, planner, disp, options)`; each
    field can also be given to ClosedLoop as a keyword).

    latency: "measured" (adopt at request + the planner's wall time), "held" (adopt at the
      request time: the held clock), "arrival" (adopt when the port delivers it: the ROS port),
      or seconds (a fixed delay).
    replan_at_s: failure-relative times of full abort re-plans while in the abort ascent.
    replan_period_s: entry re-plan cadence from entry interface (0 = none; guidance alone).
    entry_replan_when: "always" (every replan_period_s) or "needed" (at those times only when the
      guidance is running out of room, `EntryGuidance.needs_replan`: a correction past half its
      limit or a predicted miss of a tolerance).
    entry_replan_max_failures: after this many entry re-plans in a row come back with no plan
      (infeasible, or stopped at the re-plan deadline) the glide asks for no more (None: never
      stop). The glide only gets shorter: a box the planner proved out of reach twice stays out of
      reach, and each hopeless re-plan cost up to its 15 s deadline of CPU (seed 2 of the truth
      Monte Carlo: the late Banjul flights spent 60-76 s planning, mostly on such re-plans).
    step_s: plant step of the glide (commands held over a step); ascent_step_s: of the ascent.
    on_state(t, x, phase, arc): called along the flight (the sim node publishes there), once per
      sim instant: at a phase switch (tank separation, OMS cut-off) only with the new phase's state.
    plan_timeout_s: sim seconds to fly on without an answer before giving up on a request.
    catchup_s: an ascent plan adopted more than this after its request (the first plan: flown
      from a state the vehicle no longer has, its clock shifted) is followed at once by a re-plan
      of the chosen site from the vehicle's state, at most `catchup_max` times in a row and only
      while more than `catchup_min_left_s` of the powered ascent is left (0 = never); one still
      late at tank separation is re-planned from the orbiter state in the OMS phase while more
      than `oms_replan_min_left_s` of it is left (`_fly_oms_entry`).
    plan_lead_s: the failure plan is asked for the state predicted this far ahead on the bridge
      (the vehicle's own nominal model; before depletion), so a plan that takes less is adopted
      on time at its own start. 0: planned from the failure state (the ROS planner node's way,
      which plans from its state stream; it answers from warm readiness plans in ~1 s).
    bridge_cutoff: the bridge stops the main engines at the nominal ascent's cut-off energy
      (False: only at depletion).
    bridge_cutoff_readiness: the bridge's cut-off energy is at most the highest cut-off energy
      of the fresh feasible readiness plans of the sites whose window surely holds the failure
      (`PlannerPort.readiness_cutoff`: the in-process port's emulated readiness; the ROS sim
      node's port knows none, and flies the provisional plan instead; none known: the nominal
      cut-off), so a late failure plan does not find the vehicle burnt past every site's reach.
    meco_on_energy: the main engines of a plan's ascent cut off where the vehicle reaches the
      plan's cut-off energy (v^2/2 - mu/r at the plan's ascent end), as burn-to-target guidance
      does, not at the plan's cut-off time: a plan adopted late (its clock shifted while the
      vehicle burned on) or a thrust dispersion would otherwise change the cut-off energy, and
      near orbital speed a few seconds of two-engine burn are hundreds of km of range. The burn
      goes on past the plan's time, attitude held, for at most meco_extend_max_s; the OMS phase
      and the glide start from the actual cut-off (False: cut-off at the plan's time).
    late_entry_replan_s: after a plan adopted late and not caught up in the ascent, the first
      entry re-plan this far into the glide instead of one period (None: off, the default;
      through the nodes it was not shown to help and entry re-plans were refused under load).
    replan_aero: an entry re-plan is planned with the guidance's measured lift and drag scales
      (state kl, kd; False: the nominal model).
    fly_provisional: fly the decision node's provisional plan (a fresh readiness plan) until the
      refined failure plan arrives; provisional_max_mismatch (m, m/s): the refined plan is flown
      on its own clock when the vehicle is within these of it.
    world: "model" (the planner's equations, `Plant`) or "truth" (`TruthPlant`);
    truth_dispersions: the flight's `sim_vehicle.truth.Dispersions` (world "truth"; None: all off);
    truth_config: the truth's `TruthConfig` (None: WGS-84, J2, rotation, US76);
    nav_frame: how the truth's navigator reads the position ("geodetic" | "geocentric",
      `truth.conversions.FRAMES`)."""
    latency: object = "measured"
    replan_at_s: tuple = ()
    replan_period_s: float = 150.0
    replan_min_left_s: float = 60.0
    entry_replan_max_failures: int | None = 2
    entry_replan_when: str = "always"
    step_s: float = 1.0
    ascent_step_s: float = 5.0
    gcfg: GuidanceConfig | None = None
    nominal: object = None
    on_state: object = None
    plan_timeout_s: float = 600.0
    should_stop: object = None
    catchup_s: float = 2.0
    catchup_max: int = 2
    catchup_min_left_s: float = 30.0
    plan_lead_s: float = 0.0
    bridge_cutoff: bool = True
    bridge_cutoff_readiness: bool = True
    meco_on_energy: bool = True
    meco_extend_max_s: float = 10.0
    late_entry_replan_s: float | None = None
    oms_replan_min_left_s: float = 30.0
    replan_aero: bool = True
    fly_provisional: bool = False
    provisional_max_mismatch: tuple = (PROVISIONAL_HANDOVER_M, PROVISIONAL_HANDOVER_MPS)
    world: str = "model"
    truth_dispersions: object = None
    truth_config: object = None
    nav_frame: str = "geodetic"

    def __post_init__(self):
        if self.world not in WORLDS:
            raise ValueError(f"world {self.world!r}: one of {WORLDS}")


class ClosedLoop:
    """One flight. `run(t_fail)` flies it and returns a FlightResult. How it is flown:
    `FlightOptions` (given as `options`, or field by field as keywords)."""



    def __init__(self, veh, planner: PlannerPort, disp: Dispersion | None = None,
                 options: FlightOptions | None = None, **kw):
        o = self.options = dataclasses.replace(options or FlightOptions(), **kw)
        self.veh, self.planner = veh, planner
        self.disp = disp or Dispersion()
        self.rng = np.random.default_rng(self.disp.seed)
        self.latency = o.latency
        self.replan_at_s = sorted(float(s) for s in o.replan_at_s)
        self.replan_period_s, self.replan_min_left_s = o.replan_period_s, o.replan_min_left_s
        self.entry_replan_max_failures = o.entry_replan_max_failures
        if o.entry_replan_when not in ("always", "needed"):
            raise ValueError(f"entry_replan_when {o.entry_replan_when!r}: 'always' or 'needed'")
        self.entry_replan_when = o.entry_replan_when
        self.step_s, self.ascent_step_s = o.step_s, o.ascent_step_s
        self.plan_timeout_s = o.plan_timeout_s
        self.catchup_s, self.catchup_max, self.catchup_min_left_s = o.catchup_s, o.catchup_max, o.catchup_min_left_s
        self.plan_lead_s = float(o.plan_lead_s)
        # the guidance carries the standard atmosphere of the air it flies in: the model world's
        # is the planner's exponential one, the truth world's the 1976 standard (its day's
        # perturbations are what the guidance measures)
        self.gcfg = o.gcfg or GuidanceConfig(atmosphere="us76" if o.world == "truth" else "planner")
        self.world = o.world
        if o.world == "truth":
            from sim_vehicle.truth_plant import TruthPlant
            self.plant = TruthPlant(veh, o.truth_dispersions, model=veh.model, config=o.truth_config,
                                    gcfg=self.gcfg, frame=o.nav_frame)
        else:
            self.plant = Plant(veh, self.disp, gcfg=self.gcfg)
        nominal = o.nominal
        if nominal is None:
            from tal_planner.onboard.propagate import nominal as _nom
            nominal = _nom(veh.model)
        self.nominal = nominal
        self.bridge_cutoff = o.bridge_cutoff
        self.meco_on_energy, self.meco_extend_max_s = o.meco_on_energy, o.meco_extend_max_s
        self.bridge_cutoff_readiness = o.bridge_cutoff_readiness
        self.late_entry_replan_s = o.late_entry_replan_s
        self.oms_replan_min_left_s = float(o.oms_replan_min_left_s)
        self.replan_aero = bool(o.replan_aero)
        self.fly_provisional = bool(o.fly_provisional)
        self.provisional_max_mismatch = tuple(float(v) for v in o.provisional_max_mismatch)
        self.provisional: dict | None = None  # the provisional plan flown: site, times, handover
        self.provisional_skipped: dict | None = None  # or why none was flown (the decision came first)
        self._plan_lag = 0.0
        self.on_state = o.on_state or (lambda t, x, phase, arc=None: None)
        self.should_stop = o.should_stop or (lambda: False)
        self.arcs: list[Arc] = []
        self.plans: list[dict] = []
        self.events: list[dict] = []
        self.pending: dict | None = None
        self.guidance: EntryGuidance | None = None
        self._cur = None
        self._t_emitted = -math.inf  # sim time of the last state given to on_state

    # -- planning while flying ---------------------------------------------------------------
    def _navigated(self, phase: str, t: float, x):
        """The state x (true, `phase`'s *_STATES) at t as the vehicle's navigation has it."""
        if self.world == "truth":
            return self.plant.navigated(x, t, phase)
        return self.disp.nav_error(self.rng, x)

    def _ask(self, kind, t, x_true, site_id=None, t_state=None, navigated=False):
        """Request a plan at sim time t from state x_true at t_state (default t; later: a
        predicted state, whose plan is not adopted before t_state). navigated: x_true is
        already the navigation's state (no error added again)."""
        ts = float(t if t_state is None else t_state)
        x_nav = (np.array(x_true, float) if navigated else
                 self._navigated({"abort": "ascent"}.get(kind, kind), t, x_true))
        if kind == "abort":
            st = _ascent_state_dict(ts, x_nav)
        elif kind == "oms":
            st = dict(zip(dyn.OMS_STATES, (float(v) for v in x_nav)), t0=ts)
        else:
            st = _clip_attitude(_entry_state_dict(ts, x_nav), self.veh)
            if self.replan_aero and self.guidance is not None:
                # plan the rest of the glide with the lift and drag the vehicle has measured
                from tal_planner.onboard.abort_problem import AERO_SCALE_RANGE
                lo, hi = AERO_SCALE_RANGE
                st.update(kl=min(max(float(self.guidance.kl), lo), hi), kd=min(max(float(self.guidance.kd), lo), hi))
        rec = {"kind": kind, "t_request": float(t), "t_state": ts, "site_id": site_id, "adopted": False,
               "t_ready": None}
        self._cur = (float(t), np.array(x_true, float), self.arcs[-1] if self.arcs else None)
        self.plans.append(rec)
        self.pending = rec
        self.planner.request(kind, st, t, site_id)
        return rec

    def _poll(self, t, block=False):
        """The pending request's answer once it is due at sim time t, else None."""
        rec = self.pending
        if rec is None:
            return None
        if rec["t_ready"] is None:
            res = self.planner.result(block=block or self.latency == "held")
            if res is None:
                if t - rec["t_request"] > self.plan_timeout_s:
                    rec.update(reason="no answer within plan_timeout_s", timed_out=True)
                    self.pending = None
                return None
            lat = self.latency
            if lat == "measured":
                t_ready = rec["t_request"] + float(res["wall_s"])
            elif lat == "held":
                t_ready = rec["t_request"]
            elif lat == "arrival":
                t_ready = t
            else:
                t_ready = rec["t_request"] + float(lat)
            t_ready = max(t_ready, rec.get("t_state", t_ready))  # a plan from a predicted state starts there
            rec.update(wall_s=float(res["wall_s"]), site_id=res["site_id"] or rec["site_id"],
                       reason=res.get("reason", ""), phases=res["phases"], t_ready=t_ready)
        if t + 1e-9 < rec["t_ready"]:
            return None
        self.pending = None
        return rec

    def _emit(self, arc: Arc, skip_first=True, skip_last=False):
        """Keep the arc and hand its states to on_state. skip_last: the arc ends a phase whose
        successor starts at the same instant (tank separation, OMS cut-off): that instant's state
        is the successor's, emitted by it (one state per sim instant)."""
        self.arcs.append(arc)
        n = len(arc.t)
        for i, (tk, xk) in enumerate(zip(arc.t, arc.x)):
            if (i or not skip_first) and not (skip_last and i == n - 1):
                self._state(float(tk), xk, arc.phase, arc)

    def _state(self, t, x, phase, arc):
        """on_state, once per sim instant: a state at or before the last one emitted is dropped."""
        if t <= self._t_emitted + 1e-9:
            return
        self._t_emitted = t
        self.on_state(t, x, phase, arc)

    def _next_stop(self, t, *cands):
        c = [v for v in cands if v is not None and v > t + 1e-9]
        return min(c) if c else None

    # -- the flight --------------------------------------------------------------------------
    def run(self, t_fail: float) -> FlightResult:
        """Fly from an engine failure at t_fail on the nominal ascent."""
        x = np.array([self.nominal.state_at(t_fail)[k] for k in dyn.ASCENT_STATES], float)
        return self.run_from(t_fail, x)

    def current_state(self):
        """The vehicle's (true) state now, *_STATES order of its phase."""
        return None if self._cur is None else self._cur[1]

    def current_arc(self):
        return None if self._cur is None else self._cur[2]

    def run_from(self, t_fail: float, x) -> FlightResult:
        """Fly from an engine failure at t_fail in the ascent state x (ASCENT_STATES)."""
        x = np.array(x, float)
        self.t_fail = t = float(t_fail)
        self.events.append({"what": "failure", "t_s": t})
        self._t_emitted = -math.inf
        self._state(t, x, "failure", None)
        law = self._bridge_law(float(x[4]))
        self.e_cutoff = self.e_cutoff_nominal = None
        if self.bridge_cutoff:
            # the bridge never burns past the nominal ascent's cut-off energy (beyond it the vehicle
            # heads for orbit, and no plan from the failure state expected that energy)
            xf = self.nominal.state_at(float(self.nominal.law.t_nodes[-1]))
            self.e_cutoff = self.e_cutoff_nominal = 0.5 * xf["v"] ** 2 - self.veh.mu / xf["r"]
            if self.bridge_cutoff_readiness:
                self._readiness_cap(t, x)
        if self.world == "truth":  # the prediction is the vehicle's, from what it navigates
            x_plan, t_plan = self._predicted_state(t, self._navigated("ascent", t, x), law)
            self._ask("abort", t, x_plan, t_state=t_plan, navigated=True)
        else:
            x_plan, t_plan = self._predicted_state(t, x, law)
            self._ask("abort", t, x_plan, t_state=t_plan)
        # the vehicle flies on while the plan is computed: two engines on the nominal steering,
        # the thrust angle raised to hold the flight-path angle of the failure (with a third
        # less thrust the nominal steering alone sinks: measured gamma -0.76 deg 15 s after a
        # 50 % failure, a dive into the atmosphere after 76 s)
        rec, prov = None, None  # prov: the provisional plan's ascent phase, once flown
        while rec is None:
            if self.should_stop():
                return self._result({"inside": False, "stopped": True, "miss": "stopped"})
            rec = self._poll(t)
            if rec is not None and self.fly_provisional and prov is None:
                # the decision's plan came before any provisional plan was taken: nothing to fly
                # in between (a warm decision in ~0.1 s wall), and the report says so
                self.provisional_skipped = {"flown": False, "t_plan_s": float(t - self.t_fail),
                                            "handover": "not flown: the decision's plan came first"}
            if rec is not None or self.pending is None:
                break
            if self.fly_provisional and prov is None and len(x) == len(dyn.ASCENT_STATES):
                got = self.planner.provisional()
                if got is not None:
                    prov = self._take_provisional(got, t, x)
            t, x = self._wait_step(t, x, law, prov)
        if rec is None or rec.get("phases") is None:
            rep = {"inside": False, "inside_box": False, "no_plan": True, "reached": False,
                   "miss": "no abort plan: " + (rec or {}).get("reason", "no answer")}
            if (rec or {}).get("reason") == NO_SITE_REACHABLE:
                rep["press_to_meco"] = self._press_to_meco(t, x, law)
            return self._result(rep)
        try:
            return self._fly_abort(rec, t, x, first=True)
        except RuntimeError as exc:  # an integration the plant cannot continue: a lost flight
            return self._result({"inside": False, "inside_box": False, "reached": False,
                                 "miss": f"flight failed: {exc}", "error": str(exc)})

    def _wait_step(self, t: float, x, law, prov):
        """One step of the flight while the failure plan is computed: the provisional plan's
        ascent to its cut-off energy and its OMS burn if one is flown, else the bridge to its
        cut-off energy (or depletion), then the orbiter's coast. Returns (t, x)."""
        t1 = t + self.ascent_step_s if self.pending["t_ready"] is None else max(self.pending["t_ready"], t + 1e-3)
        t1 = min(t1, t + self.ascent_step_s)
        if self.fly_provisional and prov is None and t - self.t_fail < PROVISIONAL_WAIT_S:
            t1 = min(t1, t + PROVISIONAL_POLL_S)  # the provisional plan is due within milliseconds
        if len(x) == len(dyn.ASCENT_STATES):
            if prov is not None:  # the provisional plan's ascent, then its cut-off
                pa = prov["ascent"]
                # (on its cut-off energy, as any plan: it was planned age_s before the failure
                # and its clock shifted, so a cut-off on its clock would over-burn)
                e_p = self._meco_energy(pa)
                if e_p is not None and self._energy(x) >= e_p:  # past it already
                    x = self._separate(x, t, "provisional plan cut-off")
                    return t, x
                arc = self.plant.fly_plan_phase(pa, x, t, min(t1, max(pa.tf, t)), e_cutoff=e_p)
                ended = arc.event in ("depletion", "cutoff") or float(arc.t[-1]) >= pa.tf - 1e-9
                ev = "depletion" if arc.event == "depletion" else "provisional plan cut-off" if ended else None
            elif self._past_cutoff(x):  # already at the bridge's cut-off energy: MECO now
                x = self._separate(x, t, "cutoff")
                return t, x
            else:
                arc = self.plant.fly_ascent_law(x, t, t1, law, self.e_cutoff)
                ev = arc.event if arc.event in ("depletion", "cutoff") else None
            arc.phase = "ascent"
            self._emit(arc)
            x, t = arc.final, float(arc.t[-1])
            if ev is not None:  # tank dry, the nominal cut-off energy or the plan's cut-off: the tank goes
                x = self._separate(x, t, ev)
        elif prov is not None and t < prov["oms"].tf - 1e-9:  # the provisional plan's OMS burn
            arc = self.plant.fly_plan_phase(prov["oms"], x, t, min(t1, prov["oms"].tf))
            self._emit(arc)
            x, t = arc.final, float(arc.t[-1])
        else:
            arc = self.plant.fly_coast(x, t, t1)
            self._emit(arc)
            x, t = arc.final, float(arc.t[-1])
        return t, x

    def _energy(self, x) -> float:
        """Specific energy v^2/2 - mu/r [J/kg] of a state (r and v first and fourth, any phase):
        what every cut-off rule here compares."""
        return float(0.5 * x[3] * x[3] - self.veh.mu / x[0])

    def _past_cutoff(self, x) -> bool:
        """Is the mated state x at or past the bridge's cut-off energy (an energy event from
        there would never fire)?"""
        return self.e_cutoff is not None and self._energy(x) >= self.e_cutoff

    def _readiness_cap(self, t: float, x) -> None:
        """The bridge's cut-off energy lowered to the highest cut-off energy of the fresh feasible
        readiness plans (`PlannerPort.readiness_cutoff`), as pre-computed cut-off targets are
        flown at once after a failure: late in the TAL windows the abort's cut-off is below the
        nominal one, and a failure plan slower than the plan lead (measured: 13-31 s at 367-368
        s) otherwise finds the bridge burnt past what any site can take."""
        # (the true state: the freshness test is a distance within 150 km, far above navigation error;
        # a port without readiness_cutoff, e.g. an integrator's own, knows none)
        ask = getattr(self.planner, "readiness_cutoff", None)
        e_r = ask(_ascent_state_dict(t, x), t) if ask is not None else None
        if e_r is not None and e_r < self.e_cutoff:
            self.events.append({"what": "bridge cut-off from readiness", "t_s": float(t),
                                "below_nominal_mj_per_kg": float((self.e_cutoff - e_r) / 1e6)})
            self.e_cutoff = float(e_r)

    def _take_provisional(self, got: dict, t: float, x) -> dict:
        """Fly the provisional plan from now: its phases with the clock shifted to start at t (it
        was planned from a nominal state `age_s` before the failure), alpha taken from it (free at
        a plan's start). Returns those phases."""
        ph = {n: _shift(ps, t - got["phases"]["ascent"].t0) for n, ps in got["phases"].items()}
        x[8] = ph["ascent"].x[0, 8]
        self.provisional = {"site_id": got["site_id"], "t_adopted": float(t), "t_state": float(got["t_state"]),
                            "age_s": float(got.get("age_s", t - got["t_state"])),
                            "distance_m": float(got.get("distance_m", math.nan)),
                            "x_adopted": np.array(x, float)}
        self.events.append({"what": "provisional plan", "t_s": float(t), "site_id": got["site_id"]})
        return ph

    def _handover(self, ph: dict, t: float, x) -> bool:
        """The refined failure plan `ph` arrives at t while the provisional plan is flown: record
        how far the vehicle got on it and how far its state is from the refined plan's at t (in
        the refined plan's ascent or OMS phase, whichever the vehicle is in); True if within
        provisional_max_mismatch (m, m/s), so the refined plan is flown at its own times (the
        provisional plan kept the vehicle on it), else its clock is shifted as after the bridge."""
        from tal_planner.onboard.decision_rule import position_distance_m
        pv = self.provisional

        def pos(v):
            return dict(zip(("r", "theta", "phi"), (float(c) for c in v[:3])))
        pv.update(t_handover=float(t), flown_s=float(t - pv["t_adopted"]),
                  flown_m=float(position_distance_m(pos(pv.pop("x_adopted")), pos(x))))
        name = "ascent" if len(x) == len(dyn.ASCENT_STATES) else "oms"
        p = ph[name]
        if p.t0 - 1e-9 <= t <= p.tf + 1e-9:
            xp = p.interpolate(t)[0][0]
            pv.update(mismatch_m=float(position_distance_m(pos(xp), pos(x))), mismatch_mps=float(abs(xp[3] - x[3])))
            ok = pv["mismatch_m"] <= self.provisional_max_mismatch[0] and pv["mismatch_mps"] <= self.provisional_max_mismatch[1]
        else:  # the refined plan is not in that phase now
            pv.update(mismatch_m=math.nan, mismatch_mps=math.nan)
            ok = False
        pv["handover"] = "on the refined plan's clock" if ok else "refined plan shifted"
        return ok

    SKIP_AFTER_S, SKIP_ABOVE_M = 1200.0, 90e3  # a glide still this high this long after the OMS phase is not entering
    BRIDGE_GAIN = 25.0  # rad of thrust angle per rad of flight-path-angle error

    def _bridge_law(self, gamma_hold: float):
        law = self.nominal.law
        lo, hi = float(law.t_nodes[0]), float(law.t_nodes[-1])
        b = self.veh.bounds["beta"]
        ib = dyn.ASCENT_CONTROLS.index("beta")

        def u(t, x=None):
            uu = np.array(law(min(max(t, lo), hi)), float)
            if x is not None:
                uu[ib] = min(max(uu[ib] + self.BRIDGE_GAIN * (gamma_hold - x[4]), b.lo), b.hi)
            return uu
        return u

    def _predicted_state(self, t, x, law):
        """(x, None) to plan from the failure state, or (x_pred, t_pred): the state the vehicle's
        nominal model predicts plan_lead_s ahead on the bridge, at most up to 1 s before the
        main-engine propellant runs out (the planner needs a mated state)."""
        if self.plan_lead_s <= 0 or self._past_cutoff(x):  # (past it: the bridge cuts off at once)
            return x, None
        pred = Plant(self.veh, Dispersion(), rtol=self.plant.rtol)
        arc = pred.fly_ascent_law(x, t, t + self.plan_lead_s, law, self.e_cutoff)
        if arc.event in ("depletion", "cutoff"):
            t_end = float(arc.t[-1]) - 1.0
            if t_end <= t:
                return x, None
            arc = pred.fly_ascent_law(x, t, t_end, law, self.e_cutoff)
        return arc.final, float(arc.t[-1])

    def _separate(self, x, t, why="depletion"):
        """Main-engine cut-off in ascent state x (at depletion, or at the nominal cut-off energy
        with propellant left, which goes with the tank): the OMS-phase state after separation."""
        x = np.array(x, float)
        if why == "depletion":
            x[6] = 0.0
        self.events.append({"what": why, "t_s": float(t)})
        self.x_cut = x.copy()  # the stack at cut-off
        xa = dict(zip(dyn.ASCENT_STATES, x))
        return np.concatenate([x[:6], [float(dyn.separation_mass(xa, self.veh))]])

    def _adopt(self, rec, t):
        rec["adopted"], rec["t_adopted"] = True, float(t)
        ph = rec.pop("phases")
        rec["plan"] = ph
        self.events.append({"what": "plan", "t_s": float(t), "kind": rec["kind"], "site_id": rec["site_id"]})
        return ph

    def _fly_abort(self, rec, t, x, first=False) -> FlightResult:
        """Fly a full abort plan (ascent, OMS, entry) from (t, x) in the abort ascent, adopting
        ascent re-plans on the way. The first plan (planned from the failure state, adopted
        after the vehicle flew on meanwhile on the nominal steering) is flown from its start at
        the adoption time (its clock shifted by the wait) — unless the vehicle flew the
        provisional plan meanwhile and is within provisional_max_mismatch of the first plan's
        state (`_handover`): then, like a re-plan (planned from the state at its request, the
        vehicle flying the previous plan meanwhile), at its own times, with no catch-up."""
        ph = self._adopt(rec, t)
        self._plan_lag = t - rec["t_state"]  # how late the plan being flown was adopted
        on_clock = False
        if first and self.provisional is not None:
            self.provisional["refined_site_id"] = rec["site_id"]
            on_clock = self._handover(ph, t, x)
            if on_clock:
                self._plan_lag = 0.0  # the vehicle is where the plan expects it now
        if first and not on_clock and t - ph["ascent"].t0 > 1e-9:
            ph = {n: _shift(ps, t - ph["ascent"].t0) for n, ps in ph.items()}
            rec["plan"], rec["clock_shift_s"] = ph, float(t - rec["t_state"])
        site_id = rec["site_id"]
        asks = [self.t_fail + s for s in self.replan_at_s if self.t_fail + s > t + 1e-6]
        asc = ph["ascent"]
        if len(x) == len(dyn.OMS_STATES):  # the tank went while the plan was computed
            return self._fly_oms_entry(ph, t, x, site_id)
        if t <= asc.t0 + 1e-9:
            x[8] = asc.x[0, 8]  # alpha is free at the plan start: take the plan's
        catchups = 0

        def stale(r):  # adopted this late after its state's time, with powered flight left to correct it
            return (self.catchup_s > 0 and t - r["t_state"] > self.catchup_s and catchups < self.catchup_max
                    and asc.tf - t > self.catchup_min_left_s)
        catch_up = stale(rec) and not on_clock
        e_meco = self._meco_energy(asc)
        while t < asc.tf + (self.meco_extend_max_s if e_meco is not None else 0.0) - 1e-9:
            if self.should_stop():
                return self._result({"inside": False, "stopped": True, "miss": "stopped"})
            got = self._poll(t)
            if got is not None and got.get("phases") is not None:
                ph = self._adopt(got, t)
                site_id, asc = got["site_id"], ph["ascent"]
                e_meco = self._meco_energy(asc)
                catch_up = stale(got)
                self._plan_lag = t - got["t_state"]
                continue
            if self.pending is None and catch_up:
                catch_up, catchups = False, catchups + 1
                self.events.append({"what": "catch-up re-plan", "t_s": float(t)})
                self._ask("abort", t, x, site_id)
                continue
            if self.pending is None and asks and t >= asks[0] - 1e-9:
                asks.pop(0)
                self._ask("abort", t, x, site_id)
                continue
            if e_meco is not None and self._energy(x) >= e_meco:
                break  # already at the plan's cut-off energy (a plan adopted late): MECO now
            t_end = asc.tf if e_meco is None else asc.tf + self.meco_extend_max_s
            t1 = min(t + self.ascent_step_s, t_end)
            nxt = self._next_stop(t, asks[0] if asks and self.pending is None else None,
                                  self.pending["t_ready"] if self.pending and self.pending["t_ready"] else None)
            if nxt is not None:
                t1 = min(t1, nxt)
            arc = self.plant.fly_plan_phase(asc, x, t, t1, e_cutoff=e_meco)
            ended = arc.event in ("depletion", "cutoff") or float(arc.t[-1]) >= t_end - 1e-9
            # the separation instant is the orbiter's (emitted by _fly_oms_entry), not the stack's
            self._emit(arc, skip_last=ended)
            x, t = arc.final, float(arc.t[-1])
            if arc.event == "depletion":  # the propellant ran out before the plan's cut-off
                x = self._separate(x, t)
                break
            if arc.event == "cutoff":  # the plan's cut-off energy reached: MECO now
                break
        ph, x = self._main_engine_cut_off(ph, asc, t, x, e_meco)
        return self._fly_oms_entry(ph, t, x, site_id)

    def _main_engine_cut_off(self, ph: dict, asc: PhaseSolution, t: float, x, e_meco):
        """The end of a plan's powered ascent at t: the OMS phase and glide moved to a cut-off on
        energy away from the plan's time (also when the tank ran dry in the extension), an ascent
        re-plan still out dropped, the tank separated. Returns (phases, orbiter state)."""
        late_dry = len(x) != len(dyn.ASCENT_STATES) and t > asc.tf + 1e-9  # (ran dry in the extension)
        if e_meco is not None and abs(t - asc.tf) > 1e-9 and (len(x) == len(dyn.ASCENT_STATES) or late_dry):
            # MECO on energy away from the plan's cut-off time: the OMS burn and the glide start
            # from the actual cut-off, as planned relative to it
            if abs(t - asc.tf) > 0.01:
                self.events.append({"what": "MECO on energy", "t_s": float(t), "dt_s": float(t - asc.tf)})
            ph = dict(ph, oms=_shift(ph["oms"], t - asc.tf), entry=_shift(ph["entry"], t - asc.tf))
        if self.pending is not None:  # an ascent re-plan still out at tank separation: too late
            self.pending.update(reason="arrived after tank separation")
            self.pending = None
        if len(x) == len(dyn.ASCENT_STATES):  # cut-off at the plan's time
            xa = dict(zip(dyn.ASCENT_STATES, x))
            x = np.concatenate([x[:6], [float(dyn.separation_mass(xa, self.veh))]])
        return ph, x

    def _press_to_meco(self, t, x, law, max_s: float = 600.0) -> dict:
        """No TAL site reachable (every site's plan a verdict of infeasibility): the two engines
        press on along the bridge to the nominal ascent's cut-off energy, where the nominal
        mission (or an abort to orbit) takes over; that is not this planner's. Whether the
        energy was reached before the propellant ran out, and the cut-off state."""
        t_end = t + max_s
        self.e_cutoff = self.e_cutoff_nominal  # (not a readiness plan's: no TAL site is reachable)
        while len(x) == len(dyn.ASCENT_STATES) and t < t_end:
            if self._past_cutoff(x):
                x = self._separate(x, t, "cutoff")
                break
            arc = self.plant.fly_ascent_law(x, t, t_end, law, self.e_cutoff)
            arc.phase = "ascent"
            self._emit(arc)
            x, t = arc.final, float(arc.t[-1])
            if arc.event in ("depletion", "cutoff"):
                x = self._separate(x, t, arc.event)
        cut = next((e for e in reversed(self.events)
                    if e["what"] in ("depletion", "cutoff", "provisional plan cut-off")), None)
        x = self.x_cut if cut is not None else x
        e = self._energy(x)
        apo, peri = osculating_apsides(x, self.veh)
        short = (self.e_cutoff_nominal - e) / 1e6 if self.e_cutoff_nominal is not None else math.nan
        return {"meco": cut["what"] if cut else "none", "t_s": float(cut["t_s"] if cut else t),
                # (a bridge cut at a readiness plan's energy while the plans were computed is short of it)
                "reached": bool(cut is not None and cut["what"] == "cutoff" and short <= 1e-6),
                "energy_short_mj_per_kg": max(0.0, short) if math.isfinite(short) else math.nan,
                "h_m": float(x[0] - self.veh.Re), "v_mps": float(x[3]), "gamma_deg": math.degrees(x[4]),
                "apogee_m": apo, "perigee_m": peri}

    def _meco_energy(self, asc: PhaseSolution) -> float | None:
        """The plan's cut-off specific energy v^2/2 - mu/r [J/kg] at its ascent's end (None: MECO
        at the plan's time, meco_on_energy off)."""
        if not self.meco_on_energy:
            return None
        xf = asc.x[-1]
        if not xf[0] > 0:  # no state to aim at (a stand-in plan): the plan's time
            return None
        return self._energy(xf)

    def _fly_oms_entry(self, ph, t, x2, site_id) -> FlightResult:
        """The plan's OMS phase from the orbiter state x2 (OMS_STATES) at t, then the glide.

        A plan adopted more than catchup_s late and not caught up in the ascent (its clock
        shifted, or the tank gone while it was computed) is re-planned here, from the orbiter
        state (kind "oms"), while more than oms_replan_min_left_s of the OMS phase is left: the
        vehicle flies the late plan meanwhile, and a re-plan itself adopted late is followed by
        another, up to catchup_max in all."""
        x = np.array(x2, float)
        oms = ph["oms"]
        # the orbiter's first state (none if the OMS phase has no length: the glide's is then first)
        self._emit(Arc("oms", np.array([t]), x[None, :], oms.u[:1].copy()), skip_first=False,
                   skip_last=oms.tf <= t + 1e-9)
        replans = 0

        def late():
            return (self.catchup_s > 0 and self._plan_lag > self.catchup_s and replans < self.catchup_max
                    and oms.tf - t > self.oms_replan_min_left_s)
        want = late()
        while t < oms.tf - 1e-9:
            if self.should_stop():
                return self._result({"inside": False, "stopped": True, "miss": "stopped"})
            got = self._poll(t)
            if got is not None and got.get("phases") is not None:
                ph = self._adopt(got, t)
                site_id, oms = got["site_id"], ph["oms"]
                self._plan_lag = t - got["t_state"]
                want = late()
                continue
            if self.pending is None and want:
                want, replans = False, replans + 1
                self.events.append({"what": "OMS-phase re-plan", "t_s": float(t)})
                self._ask("oms", t, x, site_id)
                continue
            t1 = min(t + self.ascent_step_s, oms.tf)
            if self.pending is not None and self.pending["t_ready"] is not None:
                t1 = min(t1, max(self.pending["t_ready"], t + 1e-3))
            arc = self.plant.fly_plan_phase(oms, x, t, t1)
            self._emit(arc, skip_last=float(arc.t[-1]) >= oms.tf - 1e-9)  # the cut-off instant: the glide's
            x, t = arc.final, float(arc.t[-1])
        if self.pending is not None:
            self.pending.update(reason="arrived after the OMS phase")
            self.pending = None
        ent = ph["entry"]
        x3 = np.concatenate([x, ent.x[0, 7:9]])
        return self._glide(x3, t, ent, site_id)

    def glide(self, t: float, x, entry_plan: PhaseSolution, site_id: str) -> FlightResult:
        """Fly only the entry glide from (t, x) (ENTRY_STATES) with `entry_plan` as the first
        baseline (entry re-plans as configured)."""
        self.t_fail = float(t)
        self._t_emitted = -math.inf
        return self._glide(np.array(x, float), float(t), entry_plan, site_id)

    def _glide(self, x, t, entry_plan: PhaseSolution, site_id) -> FlightResult:
        from tal_planner.vehicle.sites import get_site
        veh, site = self.veh, get_site(site_id)
        g = self.guidance = EntryGuidance(veh, site, self.gcfg)
        g.set_plan(entry_plan)
        t_entry = t
        next_replan = t_entry + self.replan_period_s if self.replan_period_s > 0 else math.inf
        if (self.late_entry_replan_s is not None and self.replan_period_s > 0
                and getattr(self, "_plan_lag", 0.0) > self.catchup_s):
            # the plan was adopted late and not caught up in the ascent: re-plan the glide soon
            # (not at the phase switch itself: the planner node may still hold the OMS state
            # of that instant and refuses an entry re-plan from it, measured in tal-demo)
            next_replan = t_entry + self.late_entry_replan_s
        pieces = [Arc("entry", np.array([t]), x[None, :], np.zeros((1, 2)))]
        self._state(t, x, "entry", pieces[0])
        cross = None
        skipped = False
        failed_in_row = 0  # entry re-plans in a row that came back without a plan
        self.entry_replans_stopped = False
        while cross is None:
            if t > t_entry + 4000.0 or self.should_stop():
                break
            if t > t_entry + self.SKIP_AFTER_S and x[0] - veh.Re > self.SKIP_ABOVE_M:
                skipped = True  # not entering (a glide reaches the TAEM altitude in 450-900 s)
                break
            if self.pending is None and t >= next_replan - 1e-9:
                next_replan += self.replan_period_s
                cap = self.entry_replan_max_failures
                if cap is not None and failed_in_row >= cap:
                    self.entry_replans_stopped = True
                elif g.tgo > self.replan_min_left_s and (self.entry_replan_when == "always" or g.needs_replan()):
                    self._ask("entry", t, x, site_id)
            got = self._poll(t)
            if got is not None and got["kind"] == "entry":
                failed_in_row = 0 if got.get("phases") is not None else failed_in_row + 1
            xg = self._navigated("entry", t, x) if self.world == "truth" else x  # what the guidance sees
            if got is not None and got.get("phases") is not None:
                if g.offer_plan(got["phases"]["entry"], xg):  # guidance keeps the better baseline
                    self._adopt(got, t)
                else:
                    got["reason"] = "declined: predicted to miss more than the current plan under guidance"
                    got["declined"] = True
                    got.pop("phases")
            a_cmd, s_cmd = g.update(t, xg, self.plant.sensed(x))
            arc = self.plant.fly_entry(x, t, t + self.step_s, a_cmd, s_cmd)
            piece = Arc("entry", arc.t[1:], arc.x[1:], arc.u[1:])
            pieces.append(piece)
            for tk, xk in zip(arc.t[1:], arc.x[1:]):
                self._state(float(tk), xk, "entry", arc)
            x, t = arc.final, float(arc.t[-1])
            if arc.event == "taem":
                cross = (t, x)
            elif x[3] < 100.0:
                break
        if self.pending is not None:
            self.pending.update(reason="still pending at the h_TAEM crossing")
            self.pending = None
        ent = Arc("entry", np.concatenate([p.t for p in pieces]), np.vstack([p.x for p in pieces]),
                  np.vstack([p.u for p in pieces]), "taem" if cross else None)
        self.arcs.append(ent)
        rep = taem.judge(veh, site, self._judged_state(x), t, reached=cross is not None)
        rep["world"] = self.world
        if skipped:
            rep["miss"] = (f"not entering: {(x[0] - veh.Re) / 1e3:.0f} km up {t - t_entry:.0f} s after the OMS phase "
                           f"(v {x[3]:.0f} m/s); " + rep.get("miss", ""))
        entry_recs = [p for p in self.plans if p["kind"] == "entry"]
        rep.update(cl_scale=self.disp.cl_scale, cd_scale=self.disp.cd_scale, rho_scale=self.disp.rho_scale,
                   replans=sum(1 for p in self.plans[1:]), replans_adopted=sum(1 for p in self.plans[1:] if p["adopted"]),
                   entry_replans=sum(1 for p in entry_recs if p["adopted"]), kl_est=g.kl, kd_est=g.kd,
                   entry_replans_stopped=self.entry_replans_stopped)
        self._guid_log = g.log
        return self._result(rep)

    def _judged_state(self, x):
        """The state the judge sees at the end of the glide: x itself in the model world; in the
        truth world the TRUE state read over the ellipsoid (Re + geodetic altitude, Earth-fixed
        longitude, geodetic latitude, Earth-relative speed, flight-path angle and heading)."""
        if self.world != "truth":
            return x
        ts = self.plant.taem_state()
        xj = np.array(x, float)
        xj[:6] = [self.veh.Re + ts["h"], ts["lon"], ts["lat"], ts["v"], ts["gamma"], ts["chi"]]
        return xj

    def _result(self, rep):
        if self.provisional is None and self.provisional_skipped:
            rep = dict(rep, provisional=dict(self.provisional_skipped))
        if self.provisional is not None:
            pv = {k: v for k, v in self.provisional.items() if k != "x_adopted"}
            if "t_handover" not in pv:  # no refined plan adopted: flown until the flight ended
                pv["handover"] = "none (no refined plan adopted)"
            rep = dict(rep, provisional=pv)
        disp = asdict(self.disp)
        if self.world == "truth":
            disp["truth"] = self.plant.disp.summary()
        return FlightResult(rep, self.arcs, self.plans, getattr(self, "_guid_log", []), disp, self.events)


def osculating_apsides(x, veh) -> tuple[float, float]:
    """Apogee and perigee altitudes [m] above the sphere of radius Re of the osculating Kepler
    orbit of the planner state x (r, theta, phi, v, gamma, chi first; v Earth-relative, chi from
    east: the Earth's rotation omega r cos(phi) is added to the east component)."""
    r, _, phi, v, gamma, chi = (float(a) for a in x[:6])
    ve = v * math.cos(gamma) * math.cos(chi) + veh.omega * r * math.cos(phi)
    vn = v * math.cos(gamma) * math.sin(chi)
    vu = v * math.sin(gamma)
    energy = 0.5 * (ve * ve + vn * vn + vu * vu) - veh.mu / r
    h_ang = r * math.hypot(ve, vn)                      # specific angular momentum
    p = h_ang * h_ang / veh.mu                          # semi-latus rectum
    ecc = math.sqrt(max(0.0, 1.0 + 2.0 * energy * p / veh.mu))
    apo = p / (1.0 - ecc) - veh.Re if ecc < 1.0 else math.inf
    return apo, p / (1.0 + ecc) - veh.Re


def _clip_attitude(st: dict, veh) -> dict:
    for name in ("alpha", "sigma"):
        b = veh.bounds[f"{name}_entry"]
        st[name] = min(max(st[name], b.lo), b.hi)
    return st


def fly_flight(t_fail: float, disp: Dispersion | None = None, planner: PlannerPort | None = None,
               veh=None, **kw) -> FlightResult:
    """Convenience: one closed-loop flight from an engine failure at t_fail [s]."""
    from tal_planner.vehicle.config import load_vehicle
    veh = veh or load_vehicle()
    planner = planner or InProcessPlanner(veh=veh)
    return ClosedLoop(veh, planner, disp, **kw).run(t_fail)
