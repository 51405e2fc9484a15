"""The NOMINAL second-stage ascent (0 % -> 100 %, t = 0 .. 387 s), flown by the vehicle's own
three-engine dynamics, passing close to the thesis's five failure states (Eqs. 7.5-7.9).

How it is made (docs/nominal_ascent.md):
1. A 4-phase OCP on the project's generic LGL transcription: one "ascent"-type phase
   (states r, theta, phi, v, gamma, chi, m1, m2, alpha; controls T1, T2, w1, sigma, beta;
   `dynamics.ascent_rates`) between each pair of consecutive thesis times, durations fixed,
   all nine states continuous across the phase joins, the 0 % state fixed (alpha free),
   T1 in [0.67, 1] x 3 x 2.0e6 N (three engines), T2 = 0 (OMS not used on the nominal ascent).
   Objective: weighted squared deviations from the thesis states at 25/50/75/100 % (each
   quantity divided by a tolerance) plus small control smoothing.
2. The solution's controls (per-segment Lagrange interpolant, clipped to the bounds) are
   flown by scipy (DOP853, rtol = atol = 1e-11) from the 0 % state. The shipped trajectory is
   that integration, i.e. a true solution of the dynamics.

t is measured from the 0 % point (the thesis's t0 convention, `thesis_cases`), not lift-off.
"""
from __future__ import annotations

import argparse
import math
import sys
import time as _time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from . import dynamics as dyn
from .integrate import integrate_phase
from .ocp.lgl import barycentric_interpolate, lgl_barycentric_weights, lgl_nodes
from .thesis_cases import THESIS_PCTS, thesis_state
from .vehicle.config import VehicleConfig, load_vehicle

__all__ = ["NominalAscent", "generate", "load_nominal_ascent", "write_bag", "main",
           "DATA_PATH", "BAG_PATH", "TOLERANCES", "mass_flow_check", "ControlLaw"]

DATA_PATH = Path(__file__).resolve().parent / "data" / "nominal_ascent.npz"
BAG_PATH = Path(__file__).resolve().parents[1] / "bags" / "nominal_ascent.mcap"

STATES = list(dyn.ASCENT_STATES)
CONTROLS = list(dyn.ASCENT_CONTROLS)
PHASE_NAMES = ("q1", "q2", "q3", "q4")  # 0-25, 25-50, 50-75, 75-100 %

# Mayer-term tolerances: deviation / tolerance is squared and summed at 25/50/75/100 %.
# The mass tolerance is loose on purpose: the thesis's mass flow over 0-75 % needs
# ~104.6 % of the engine data (see mass_flow_check), which three engines at <= 100 % cannot give.
TOLERANCES = {"h": 500.0, "theta": math.radians(0.02), "phi": math.radians(0.02), "v": 5.0,
              "gamma": math.radians(0.2), "chi": math.radians(0.2), "mass": 500.0}
SMOOTHING = {"sigma": 1e-2, "beta": 1e-2, "T1": 1e-3, "w1": 1e-3}
MESH = (4, 10)         # segments x LGL degree per phase
# DECISION (docs/nominal_ascent.md): the nominal ascent flies the SSMEs up to 104.5 % of the
# rated 2.0e6 N (the Shuttle's normal flight power level). The thesis's own mass flow over
# 0-75 % is 104.58 % of three engines at 2.0e6 N / 455.15 s; capped at 100 % the vehicle falls
# 241 m/s and 8.8 km short of the 75 % state. `max_throttle=1.0` reproduces the capped variant.
NOMINAL_MAX_THROTTLE = 1.045
OUTPUT_DT = 0.1        # s, dense output of the integrated trajectory
INT_TOL = 1e-11


# ---------------------------------------------------------------------------------- helpers

def three_engine_thrust_max(veh: VehicleConfig) -> float:
    return veh.me_engines_nominal * veh.me_thrust_per_engine


def control_bounds(veh: VehicleConfig, max_throttle: float | None = None) -> dict[str, tuple[float, float]]:
    """T1 in [floor, max_throttle] x 3 x T_engine (floor from vehicle.toml, default max 104.5 %);
    T2 = 0 (no OMS on the nominal ascent); w1, sigma, beta from the ascent bounds."""
    b = veh.bounds
    tmax = three_engine_thrust_max(veh)
    hi = NOMINAL_MAX_THROTTLE if max_throttle is None else float(max_throttle)
    return {"T1": (b["me_throttle"].lo * tmax, hi * tmax), "T2": (0.0, 0.0),
            "w1": tuple(b["w1"]), "sigma": tuple(b["sigma_ascent"]), "beta": tuple(b["beta"])}


def total_mass(x, veh) -> np.ndarray:
    """Total mass [kg] of ascent state rows x (n, 9) or one row."""
    x = np.asarray(x, dtype=float)
    return veh.orbiter_inert_mass + veh.et_dry_mass + x[..., STATES.index("m1")] + x[..., STATES.index("m2")]


def mass_flow_check(veh: VehicleConfig | None = None) -> dict:
    """Thesis nominal mass flow (from m0 at the five points) vs three engines at full thrust."""
    veh = veh or load_vehicle()
    pts = [thesis_state(p, veh) for p in THESIS_PCTS]
    full = three_engine_thrust_max(veh) / (veh.me_isp * veh.g0)
    out = {"engine_full_kg_s": full, "segments": []}
    for a, b in zip(pts, pts[1:]):
        rate = (a["m0"] - b["m0"]) / (b["t0"] - a["t0"])
        out["segments"].append(dict(pct=(a["pct"], b["pct"]), kg_s=rate, throttle=rate / full))
    avg = (pts[0]["m0"] - pts[-1]["m0"]) / (pts[-1]["t0"] - pts[0]["t0"])
    avg75 = (pts[0]["m0"] - pts[3]["m0"]) / (pts[3]["t0"] - pts[0]["t0"])
    out.update(average_kg_s=avg, average_throttle=avg / full, first75_kg_s=avg75,
               first75_throttle=avg75 / full,
               implied_thrust_per_engine_first75_N=avg75 * veh.me_isp * veh.g0 / veh.me_engines_nominal)
    return out


class ControlLaw:
    """Per-phase, per-segment Lagrange interpolant of the OCP's nodal controls, clipped to the
    control bounds. Built from node arrays, so it is exactly reproducible from the data file."""

    def __init__(self, t_nodes, u_nodes, seg_start, phase_of_node, lo, hi):
        self.t_nodes = np.asarray(t_nodes, float)
        self.u_nodes = np.asarray(u_nodes, float)
        self.seg_start = np.asarray(seg_start, int)      # global node index of each segment start
        self.phase_of_node = np.asarray(phase_of_node, int)
        self.lo, self.hi = np.asarray(lo, float), np.asarray(hi, float)
        # segments: (phase, first node, last node); a phase's last segment ends at the phase's last node
        segs = []
        for k, a in enumerate(self.seg_start):
            ph = self.phase_of_node[a]
            nxt = self.seg_start[k + 1] if k + 1 < len(self.seg_start) else len(self.t_nodes)
            b = nxt if (nxt < len(self.t_nodes) and self.phase_of_node[nxt] == ph) else nxt - 1
            segs.append((int(ph), int(a), int(b)))
        self.segments = segs

    def segment_times(self) -> list[tuple[float, float]]:
        return [(self.t_nodes[a], self.t_nodes[b]) for _, a, b in self.segments]

    def segment_index(self, t: float) -> int:
        ends = np.array([self.t_nodes[b] for _, _, b in self.segments])
        return int(min(np.searchsorted(ends, t, side="left"), len(ends) - 1))

    def eval_segment(self, s: int, t) -> np.ndarray:
        _, a, b = self.segments[s]
        N = b - a
        tau, lam = lgl_nodes(N), lgl_barycentric_weights(N)
        ta, tb = self.t_nodes[a], self.t_nodes[b]
        t = np.atleast_1d(np.asarray(t, float))
        u = barycentric_interpolate(tau, self.u_nodes[a:b + 1], 2.0 * (t - ta) / (tb - ta) - 1.0, lam)
        return np.clip(u, self.lo, self.hi)

    def __call__(self, t: float) -> np.ndarray:
        return self.eval_segment(self.segment_index(float(t)), t)[0]


def _fly(veh, x0, law: ControlLaw, t_out: np.ndarray, rtol=INT_TOL, atol=INT_TOL):
    """Integrate the ascent dynamics from x0 at the first node time with `law`, segment by
    segment; returns states at t_out (sorted, within the span) and the controls there."""
    X = np.empty((len(t_out), len(STATES)))
    x = np.asarray(x0, float)
    for s, (ta, tb) in enumerate(law.segment_times()):
        inside = (t_out >= ta) & (t_out <= tb)
        te = np.unique(np.concatenate([[ta], t_out[inside], [tb]]))
        # three engines: the law clips to its own bounds, not to the two-engine abort's (actuated=False)
        arc = integrate_phase(veh, "ascent", x, ta, tb, lambda t, _x, s=s: law.eval_segment(s, t)[0],
                              rtol=rtol, atol=atol, t_eval=te, actuated=False)
        for i in np.nonzero(inside)[0]:
            X[i] = arc.x[np.searchsorted(arc.t, t_out[i])]
        x = arc.x[-1]
    U = np.array([law(t) for t in t_out])
    return X, U


# ---------------------------------------------------------------------------------- result

@dataclass
class NominalAscent:
    """Integrated nominal ascent. t (n,) s from the 0 % point; x (n, 9) in ASCENT_STATES order;
    u (n, 5) in ASCENT_CONTROLS order (SI). `law` is the control law that was flown."""

    t: np.ndarray
    x: np.ndarray
    u: np.ndarray
    law: ControlLaw
    veh: VehicleConfig = field(repr=False)
    info: dict = field(default_factory=dict)

    states = STATES
    controls = CONTROLS

    @property
    def mass(self) -> np.ndarray:
        return total_mass(self.x, self.veh)

    def state_at(self, t: float) -> dict:
        """State dict {t0, r, theta, phi, v, gamma, chi, m1, m2, alpha} (SI) at time t, exact:
        a stored sample, or integrated from the previous sample with the flown controls."""
        t = float(t)
        if t < self.t[0] - 1e-9 or t > self.t[-1] + 1e-9:
            raise ValueError(f"t = {t} s outside the nominal ascent [{self.t[0]}, {self.t[-1]}] s")
        i = int(np.clip(np.searchsorted(self.t, t, side="right") - 1, 0, len(self.t) - 1))
        if abs(self.t[i] - t) < 1e-9:
            xt = self.x[i]
        else:
            s = self.law.segment_index(0.5 * (self.t[i] + t))
            arc = integrate_phase(self.veh, "ascent", self.x[i], self.t[i], t,
                                  lambda tt, _x: self.law.eval_segment(s, tt)[0],
                                  rtol=INT_TOL, atol=INT_TOL, actuated=False)  # three engines
            xt = arc.x[-1]
        out = {"t0": t}
        out.update({k: float(v) for k, v in zip(STATES, xt)})
        return out

    def deviations(self) -> list[dict]:
        """Deviation (this - thesis) at the five thesis points: h km, lon/lat deg, v m/s,
        gamma/chi deg, total mass kg (thesis m0)."""
        rows = []
        for p in THESIS_PCTS:
            th = thesis_state(p, self.veh)
            s = self.state_at(min(th["t0"], self.t[-1]))
            m = float(total_mass(np.array([s[k] for k in STATES]), self.veh))
            rows.append(dict(
                pct=p, t_s=th["t0"],
                dh_km=(s["r"] - th["r"]) / 1e3,
                dlon_deg=math.degrees(s["theta"] - th["theta"]),
                dlat_deg=math.degrees(s["phi"] - th["phi"]),
                dv_mps=s["v"] - th["v"],
                dgamma_deg=math.degrees(s["gamma"] - th["gamma"]),
                dchi_deg=math.degrees(s["chi"] - th["chi"]),
                dmass_kg=m - th["m0"], mass_kg=m))
        return rows

    def deviation_table(self) -> str:
        head = "| pct | t [s] | Δh [km] | Δlon [deg] | Δlat [deg] | Δv [m/s] | Δγ [deg] | Δχ [deg] | Δm [kg] |"
        lines = [head, "|" + "---|" * 9]
        for d in self.deviations():
            lines.append(f"| {d['pct']} | {d['t_s']:.3f} | {d['dh_km']:+.3f} | {d['dlon_deg']:+.4f} | "
                         f"{d['dlat_deg']:+.4f} | {d['dv_mps']:+.2f} | {d['dgamma_deg']:+.3f} | "
                         f"{d['dchi_deg']:+.3f} | {d['dmass_kg']:+.0f} |")
        return "\n".join(lines)

    # -- persistence
    def save(self, path=DATA_PATH) -> Path:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        L = self.law
        info = {k: v for k, v in self.info.items() if isinstance(v, (int, float, str))}
        np.savez_compressed(
            path, t=self.t, x=self.x.astype(np.float64), u=self.u.astype(np.float64),
            node_t=L.t_nodes, node_u=L.u_nodes, node_seg_start=L.seg_start,
            node_phase=L.phase_of_node, u_lo=L.lo, u_hi=L.hi,
            states=np.array(STATES), controls=np.array(CONTROLS),
            info_keys=np.array(list(info)), info_values=np.array([str(v) for v in info.values()]))
        return path


def load_nominal_ascent(path=DATA_PATH, veh: VehicleConfig | None = None) -> NominalAscent:
    """The shipped nominal ascent (no solving, no integration)."""
    veh = veh or load_vehicle()
    with np.load(Path(path), allow_pickle=False) as d:
        if list(d["states"]) != STATES or list(d["controls"]) != CONTROLS:
            raise ValueError(f"{path}: unexpected state/control layout")
        law = ControlLaw(d["node_t"], d["node_u"], d["node_seg_start"], d["node_phase"],
                         d["u_lo"], d["u_hi"])
        info = dict(zip([str(k) for k in d["info_keys"]], [str(v) for v in d["info_values"]]))
        return NominalAscent(d["t"].copy(), d["x"].copy(), d["u"].copy(), law, veh, info)


# ---------------------------------------------------------------------------------- the OCP

def build_problem(veh: VehicleConfig, tolerances: dict | None = None, smoothing: dict | None = None,
                  max_throttle: float | None = None):
    from .abort_problem import _kin_bounds, scales
    from .ocp import Event, Phase, Problem

    tol = dict(TOLERANCES, **(tolerances or {}))
    pts = [thesis_state(p, veh) for p in THESIS_PCTS]
    b, sc = veh.bounds, scales(veh)
    cb = control_bounds(veh, max_throttle)
    state_bounds = {**_kin_bounds(veh), "m1": (0.0, 1e6), "m2": (0.0, veh.oms_load),
                    "alpha": tuple(b["alpha_ascent"])}
    phases = []
    for k, name in enumerate(PHASE_NAMES):
        d = pts[k + 1]["t0"] - pts[k]["t0"]
        phases.append(Phase(name, STATES, CONTROLS, dynamics=lambda n: dyn.ascent_rates(n.x, n.u, veh),
                            state_bounds=state_bounds, control_bounds=cb, scales=sc,
                            duration_bounds=(d, d), control_smoothing=dict(smoothing or SMOOTHING)))
    x0 = pts[0]
    events = [Event(f"initial.{s}", (lambda bd, s=s: bd.initial("q1")[s] - x0[s]), scale=sc[s])
              for s in STATES if s != "alpha"]
    for a, c in zip(PHASE_NAMES, PHASE_NAMES[1:]):
        events += [Event(f"link.{a}.{s}", (lambda bd, s=s, a=a, c=c: bd.initial(c)[s] - bd.final(a)[s]),
                         scale=sc[s]) for s in STATES]

    def mayer(k):
        th = pts[k + 1]

        def f(bd):
            x = bd.final(PHASE_NAMES[k])
            m = dyn.ascent_mass(x, veh)
            return (((x["r"] - th["r"]) / tol["h"]) ** 2 + ((x["theta"] - th["theta"]) / tol["theta"]) ** 2
                    + ((x["phi"] - th["phi"]) / tol["phi"]) ** 2 + ((x["v"] - th["v"]) / tol["v"]) ** 2
                    + ((x["gamma"] - th["gamma"]) / tol["gamma"]) ** 2
                    + ((x["chi"] - th["chi"]) / tol["chi"]) ** 2 + ((m - th["m0"]) / tol["mass"]) ** 2)
        return f

    return Problem(phases, events, mayer={f"track{THESIS_PCTS[k + 1]}": mayer(k) for k in range(4)},
                   t0=0.0, time_unit=veh.scale_time), pts


def _guess(veh, pts):
    from .ocp.transcription import Guess
    tmax = three_engine_thrust_max(veh)
    full = tmax / (veh.me_isp * veh.g0)
    data = {}
    for k, name in enumerate(PHASE_NAMES):
        a, c = pts[k], pts[k + 1]
        t = np.linspace(a["t0"], c["t0"], 11)
        f = (t - a["t0"]) / (c["t0"] - a["t0"])
        X = np.zeros((len(t), len(STATES)))
        for j, s in enumerate(("r", "theta", "phi", "v", "gamma", "chi")):
            X[:, j] = a[s] + f * (c[s] - a[s])
        X[:, 6] = np.maximum(pts[0]["m1"] - full * t, 1.0)
        X[:, 7] = pts[0]["m2"]
        U = np.tile([tmax, 0.0, 0.0, 0.0, 0.0], (len(t), 1))
        data[name] = (t, X, U)
    return Guess.from_arrays(data)


def generate(veh: VehicleConfig | None = None, verbose: bool = True, tolerances: dict | None = None,
             mesh: tuple[int, int] = MESH, max_throttle: float | None = None) -> NominalAscent:
    """Solve the tracking OCP, then fly its controls with scipy from the 0 % state."""
    from .ocp.mesh import Mesh
    from .ocp.transcription import Transcription
    veh = veh or load_vehicle()
    say = print if verbose else (lambda *a, **k: None)
    problem, pts = build_problem(veh, tolerances, max_throttle=max_throttle)
    tr = Transcription(problem, {n: Mesh.uniform(*mesh) for n in PHASE_NAMES})
    say(f"[nominal-ascent] NLP: {tr.n_variables} variables, {tr.n_constraints} constraints "
        f"(4 phases x {mesh[0]} x N={mesh[1]})")
    t_start = _time.perf_counter()
    sol = tr.solve(guess=_guess(veh, pts), ipopt_options={"max_iter": 3000, "tol": 1e-9})
    say(f"[nominal-ascent] IPOPT: {sol.status} in {sol.iterations} it, {sol.wall_time_s:.1f} s, "
        f"J = {sol.objective:.4g}, max violation {sol.max_violation:.2e}")
    for k, v in sol.objective_terms.items():
        say(f"    {k:28s} {v:.4g}")

    # node arrays of the four phases, shared phase joins kept (controls may jump there)
    tn, un, starts, ph_of = [], [], [], []
    off = 0
    for k, name in enumerate(PHASE_NAMES):
        ps = sol.phases[name]
        tn.append(ps.t)
        un.append(ps.u)
        starts += [off + a for a in ps.seg_start]
        ph_of += [k] * len(ps.t)
        off += len(ps.t)
    cb = control_bounds(veh, max_throttle)
    law = ControlLaw(np.concatenate(tn), np.concatenate(un), starts, ph_of,
                     [cb[c][0] for c in CONTROLS], [cb[c][1] for c in CONTROLS])

    t_end = pts[-1]["t0"]
    grid = np.arange(0.0, t_end, OUTPUT_DT)
    t_out = np.unique(np.concatenate([np.round(grid, 9), [p["t0"] for p in pts]]))
    x0 = sol.phases["q1"].x[0].copy()
    for s in ("r", "theta", "phi", "v", "gamma", "chi", "m1", "m2"):
        x0[STATES.index(s)] = pts[0][s]
    X, U = _fly(veh, x0, law, t_out)
    say(f"[nominal-ascent] integrated {len(t_out)} samples (DOP853, tol {INT_TOL:g}); total "
        f"{_time.perf_counter() - t_start:.1f} s")
    info = dict(ipopt_status=sol.status, ipopt_iterations=int(sol.iterations), objective=float(sol.objective),
                max_violation=float(sol.max_violation), mesh=f"4x{mesh[0]}xN{mesh[1]}",
                max_throttle=float(cb["T1"][1] / three_engine_thrust_max(veh)),
                generated=_time.strftime("%Y-%m-%d %H:%M:%S"))
    # collocation vs integration at the thesis points (consistency of the transcription)
    for k, name in enumerate(PHASE_NAMES):
        xe = sol.phases[name].x[-1]
        i = int(np.argmin(abs(t_out - pts[k + 1]["t0"])))
        info[f"ocp_vs_int_{THESIS_PCTS[k + 1]}_dv_mps"] = float(X[i, 3] - xe[3])
        info[f"ocp_vs_int_{THESIS_PCTS[k + 1]}_dh_m"] = float(X[i, 0] - xe[0])
    nom = NominalAscent(t_out, X, U, law, veh, info)
    say(nom.deviation_table())
    return nom


# ---------------------------------------------------------------------------------- the bag

def write_bag(nominal: NominalAscent, path=BAG_PATH, rate_hz: float = 10.0) -> dict[str, int]:
    """MCAP (rosbag2 layout) with /clock, /vehicle/state and /vehicle/navsat at rate_hz.
    Stamps are sim time = t from the 0 % point. Returns message counts per topic."""
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import NavSatFix, NavSatStatus
    from tal_msgs.msg import VehicleState
    from tal_msgs_py import CLOCK, NAVSAT, QOS, TOPIC_QOS, VEHICLE_STATE, seconds_to_time

    from .ros.recorder import write_bag as _write

    veh = nominal.veh
    n = int(math.floor((nominal.t[-1] - nominal.t[0]) * rate_hz + 1e-9)) + 1
    times = nominal.t[0] + np.arange(n) / rate_hz
    # samples on the stored grid where they coincide (10 Hz), else exact integration
    rows = []
    for t in times:
        j = int(np.argmin(abs(nominal.t - t)))
        if abs(nominal.t[j] - t) < 1e-6:
            rows.append((nominal.x[j], nominal.u[j]))
        else:
            s = nominal.state_at(t)
            rows.append((np.array([s[k] for k in STATES]), nominal.law(t)))
    types = {CLOCK: "rosgraph_msgs/msg/Clock", VEHICLE_STATE: "tal_msgs/msg/VehicleState",
             NAVSAT: "sensor_msgs/msg/NavSatFix"}
    qos = {tp: QOS[TOPIC_QOS[tp]] for tp in types}

    def messages():
        for t, (x, u) in zip(times, rows):
            ns = int(round(t * 1e9))
            stamp = seconds_to_time(t)
            c = Clock()
            c.clock = stamp
            yield CLOCK, c, ns
            m = VehicleState()
            m.header.stamp = seconds_to_time(t)
            m.header.frame_id = "earth"
            m.t_s = float(t)
            m.r_m, m.theta_rad, m.phi_rad, m.v_mps, m.gamma_rad, m.chi_rad = (float(v) for v in x[:6])
            m.me_propellant_kg, m.oms_propellant_kg, m.alpha_rad = float(x[6]), float(x[7]), float(x[8])
            m.mass_total_kg = float(total_mass(x, veh))
            m.sigma_rad = float(u[CONTROLS.index("sigma")])
            m.flight_phase = VehicleState.NOMINAL_ASCENT
            m.engines_running = 3
            m.tank_attached = True
            yield VEHICLE_STATE, m, ns
            f = NavSatFix()
            f.header.stamp = seconds_to_time(t)
            f.header.frame_id = "earth"
            f.status.status = NavSatStatus.STATUS_FIX
            f.status.service = NavSatStatus.SERVICE_GPS
            f.latitude = math.degrees(float(x[2]))
            f.longitude = math.degrees(float(x[1]))
            f.altitude = float(x[0]) - veh.Re
            f.position_covariance_type = NavSatFix.COVARIANCE_TYPE_UNKNOWN
            yield NAVSAT, f, ns

    return _write(path, messages(), qos=qos, types=types)


# ---------------------------------------------------------------------------------- CLI

def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="tal-nominal-ascent", description=__doc__.split("\n")[0])
    ap.add_argument("--out", default=str(BAG_PATH), help="MCAP bag to write")
    ap.add_argument("--data", default=str(DATA_PATH), help="npz data file to write")
    ap.add_argument("--rate", type=float, default=10.0, help="bag rate [Hz]")
    ap.add_argument("--max-throttle", type=float, default=None,
                    help=f"T1 ceiling as a fraction of 3 x 2.0e6 N (default {NOMINAL_MAX_THROTTLE})")
    ap.add_argument("--from-data", action="store_true",
                    help="do not solve: load --data and only rewrite the bag")
    a = ap.parse_args(argv)
    if a.from_data:
        nom = load_nominal_ascent(a.data)
        print(nom.deviation_table())
    else:
        nom = generate(max_throttle=a.max_throttle)
        print(f"[nominal-ascent] data -> {nom.save(a.data)}")
    mf = mass_flow_check(nom.veh)
    print(f"[nominal-ascent] mass flow: engines at 100 % {mf['engine_full_kg_s']:.1f} kg/s; thesis average "
          f"{mf['average_kg_s']:.1f} kg/s ({100 * mf['average_throttle']:.1f} %), 0-75 % "
          f"{mf['first75_kg_s']:.1f} kg/s ({100 * mf['first75_throttle']:.1f} %)")
    Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    if Path(a.out).exists():
        Path(a.out).unlink()
    counts = write_bag(nom, a.out, a.rate)
    print(f"[nominal-ascent] bag -> {a.out} {counts}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
