"""`tal-montecarlo`: N closed-loop flights (`closed_loop.ClosedLoop`, in-process planner) in the
truth world (default) or the planner's own model, on the study's executors (local process pool
by default, `--executor dask://HOST:PORT`), with progress, ETA and resume.

  tal-montecarlo --n 100 --seed 1 --out out/mc_truth_s1               # truth world, earth model
  tal-montecarlo --world model --model thesis --n 200 --seed 1 --out out/mc
  tal-montecarlo --n 2000 --seed 7 --executor dask://10.0.0.5:8786 --out out/mc_truth

A Dask cluster (the `study` extra): on the scheduler host `dask scheduler --port 8786`, on each
worker host `dask worker tcp://SCHEDULER:8786 --nworkers 2 --nthreads 1` (one flight per
process; each needs this checkout installed). Rows come back to the client, which writes them.

Flight i of a run (its own generator: numpy SeedSequence(seed).spawn, so flight i is the same
flight whatever N, the executor or the order they run in): failure time U(0, 387 s) across the
whole second stage, failed engine U{1, 2, 3}; then
  world "truth": a `sim_vehicle.truth.Dispersions` draw from the flight's own seed (density and
    temperature profiles, winds, aerodynamics, propulsion, masses, navigation, IMU: docs/truth.md);
  world "model": entry CL and CD scales each U(0.9, 1.1), density scale U(0.85, 1.15), white
    navigation error N(0, 100 m) / N(0, 1 m/s) per axis on the state handed to the planner.
Each flight plans to the sites (`--sites`, default the six real sites; cheapest feasible wins,
warm from the emulated abort readiness), flies with abort-ascent re-plans every
`--ascent-replan-period` s from the failure and entry re-plans every `--replan-period` s, and
is judged where it crosses h_TAEM (truth: the true geodetic altitude; box, speed, flight-path
angle of the true state).

OUT/flights.jsonl gets one row per flight as it finishes (flushed: the resume record; a resumed
run skips the flights in it). At the end OUT/results.csv (one row per flight, `inside`),
OUT/report.md (first line `inside K/N`, the one-sided 90 % and 95 % Clopper-Pearson lower
bounds, misses by cause, CPU per flight, sensitivity per dispersion) and OUT/figures/*.png.
Exit status 0 when every flight ran (inside or not), 1 if any crashed, 2 for bad arguments.
"""
from __future__ import annotations

import argparse
import csv
import json
import math
import os
import sys
import time
from concurrent.futures import as_completed
from pathlib import Path

import numpy as np

from tal_planner.offline.study.sweep import json_default

__all__ = ["sample_flight", "run_flight", "run_montecarlo", "wilson", "clopper_pearson_lower", "miss_cause", "main"]

SECOND_STAGE_S = (0.0, 387.0)
# The failure plan is asked for the bridge state this far ahead (closed_loop.ClosedLoop
# plan_lead_s): above the cold two-site latency measured in-process on the 2-core host
# (README Performance: 3.9-8.9 s), so most failure plans are adopted on time, unshifted.
PLAN_LEAD_S = 10.0
# Abort readiness as the planner node runs it (config/demo.yaml readiness_period_s): the
# failure plan is warm-started from the latest readiness plan (closed_loop.InProcessPlanner).
# 10 s, not 20: late in the ascent a warm start goes stale fast. Seed 1 flight 54 (failure at
# 374.6 s, planned from 384.6 s): warm from readiness at 350 / 360 / 365 s 309-892 iterations,
# 20-26 s; from 370 / 374 s 94 / 74 iterations, 3.3 / 2.9 s.
READINESS_PERIOD_S = 10.0
# Entry re-plans (with the measured lift and drag scales) every this many s of the glide: the
# first at 60 s, once the estimates have settled; at 150 s the late high-L/D flights were past
# saving (seed 1 flight 53: L/D + 14 %, re-plan at 150 s infeasible, 0.32 half-widths long;
# every 60 s: inside by 0.41).
REPLAN_PERIOD_S = 60.0
# Abort-ascent re-plans of the chosen site every this many s from the failure (failure-relative
# times; only while the stack is still in its powered ascent). Between them the plan's controls
# are flown open loop; a two-engine ascent from early in the second stage lasts ~680 s, and in
# the truth world its dispersions took seed 2 flight 38 (failure at 10.4 s) off its plan until the
# stack fell back to 27 km with the tank on; with a re-plan every 60 s it lands inside.
ASCENT_REPLAN_PERIOD_S = 60.0
ASCENT_REPLAN_MAX_S = 900.0  # longer than any abort ascent (two engines from 0 s: ~690 s)
# Entry re-plans at the re-plan times only when the guidance is running out of room
# (closed_loop.FlightOptions.entry_replan_when, guidance.EntryGuidance.needs_replan): asked every
# period, ~10 of a glide's 12 came back declined by the guidance (seed 3, 115 flights at 3ae0105),
# most of the flights' planning CPU; paired on seed 3 flights 0-26, "needed" asked 1-5 and landed
# all 27 inside (docs/montecarlo.md).
ENTRY_REPLAN_WHEN = "needed"
STATUSES = ("inside", "miss", "error")
# the six real sites (boundaries.SITE_SETS["six"])
SIX_SITES = ("dakar", "banjul", "ben_guerir", "moron", "zaragoza", "istres")
WORLDS, MODELS = ("truth", "model"), ("earth", "thesis")
_PLANNERS: dict = {}


def sample_flight(seed: int, i: int, world: str = "model", model: str = "thesis") -> dict:
    """Dispersions of flight i of the run with `seed` (independent of N and order). The model
    world's scale factors are drawn in every world (so its flights do not depend on the world
    argument); the truth world's draw is made from `truth_seed`, the next number."""
    rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(i,)))  # = SeedSequence(seed).spawn(n)[i]
    sp = {"i": i, "key": f"f{i:05d}", "seed": seed,
          "t_fail": float(rng.uniform(*SECOND_STAGE_S)), "engine": int(rng.integers(1, 4)),
          "cl_scale": float(rng.uniform(0.9, 1.1)), "cd_scale": float(rng.uniform(0.9, 1.1)),
          "rho_scale": float(rng.uniform(0.85, 1.15)), "nav_pos_sigma_m": 100.0, "nav_vel_sigma_mps": 1.0,
          "nav_seed": int(rng.integers(0, 2**31 - 1))}
    if world != "model" or model != "thesis":
        sp.update(world=world, model=model, truth_seed=int(rng.integers(0, 2**31 - 1)))
    return sp


def miss_cause(rep: dict) -> str:
    """One cause per flight: inside, no TAL site reachable (every site's failure plan infeasible),
    no plan (any other reason), not reached, box, dv, dgamma (first that applies)."""
    if rep.get("error"):
        return "error"
    if rep.get("inside"):
        return "inside"
    if rep.get("no_plan"):
        from sim_vehicle.closed_loop import NO_SITE_REACHABLE  # (sim_vehicle loads casadi: not at CLI start)
        return "no TAL site reachable" if NO_SITE_REACHABLE in rep.get("miss", "") else "no plan"
    if not rep.get("reached", True):
        return "h_TAEM not reached"
    if not rep.get("inside_box", True):
        return "outside the box"
    from tal_planner.onboard.taem import GAMMA_TOL, V_TOL
    if abs(rep.get("v_err_mps", 0.0)) > V_TOL:
        return "|dv| > 15 m/s"
    if abs(math.radians(rep.get("gamma_err_deg", 0.0))) > GAMMA_TOL:
        return "|dgamma| > 1 deg"
    return "other"


def _planner(model: str = "thesis"):
    """One AbortPlanner per planning model and process (its NLPs are built once)."""
    if model not in _PLANNERS:
        import warnings
        from tal_planner.onboard.planner import AbortPlanner
        from tal_planner.vehicle.config import load_vehicle
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # a missing table is said in the report, not per process
            _PLANNERS[model] = AbortPlanner(load_vehicle(model=model))
    return _PLANNERS[model]


def taem_use(rep: dict) -> float:
    """How much of the TAEM tolerance a crossing used: the largest of |lon|, |lat| (box
    half-widths), |dv| / 15 m/s and |dgamma| / 1 deg (> 1: outside; inf: no crossing)."""
    from tal_planner.onboard.taem import GAMMA_TOL, V_TOL
    if not rep.get("reached", False) or "v_err_mps" not in rep:
        return math.inf
    return max(abs(rep["lon_err_half_widths"]), abs(rep["lat_err_half_widths"]), abs(rep["v_err_mps"]) / V_TOL,
               abs(math.radians(rep["gamma_err_deg"])) / GAMMA_TOL)


def run_flight(spec: dict, out_dir: str, sites=SIX_SITES, replan_period_s: float = REPLAN_PERIOD_S,
               latency="measured", figure: bool = False, plan_lead_s: float = PLAN_LEAD_S,
               readiness_period_s: float = READINESS_PERIOD_S,
               ascent_replan_period_s: float = ASCENT_REPLAN_PERIOD_S,
               entry_replan_when: str = ENTRY_REPLAN_WHEN) -> dict:
    """One Monte Carlo flight (a worker task): the record (the caller writes it). spec["world"]
    and spec["model"] (default "model" / "thesis") say where it flies and what the planner plans
    in. CPU: this process's CPU time for the flight (planning included), of which the requests
    answered (`plan_cpu_s`) and the readiness plans first solved for it (`readiness_cpu_s`: once
    per process and failure time, shared by later flights)."""
    from sim_vehicle.closed_loop import ClosedLoop, Dispersion, InProcessPlanner
    world, model = spec.get("world", "model"), spec.get("model", "thesis")
    fdir = Path(out_dir) / "flights"
    w, c0 = time.perf_counter(), time.process_time()
    pl = _planner(model)
    disp = Dispersion(cl_scale=spec["cl_scale"], cd_scale=spec["cd_scale"], rho_scale=spec["rho_scale"],
                      nav_pos_sigma_m=spec["nav_pos_sigma_m"], nav_vel_sigma_mps=spec["nav_vel_sigma_mps"],
                      seed=spec["nav_seed"])
    kw = {}
    if world == "truth":
        from sim_vehicle.truth import Dispersions
        kw["truth_dispersions"] = Dispersions.draw(spec["truth_seed"])
        disp = Dispersion(seed=spec["nav_seed"])  # the truth's own navigation error, not the model world's
    port = None
    try:
        port = InProcessPlanner(sites=sites, planner=pl, readiness_period_s=readiness_period_s)
        loop = ClosedLoop(pl.veh, port, disp, latency=latency, replan_period_s=replan_period_s,
                          plan_lead_s=plan_lead_s, world=world,
                          replan_at_s=ascent_replan_times(ascent_replan_period_s),
                          entry_replan_when=entry_replan_when, **kw)
        res = loop.run(spec["t_fail"])
        rep = dict(res.report)
    except Exception as exc:  # noqa: BLE001 - one crashed flight is a result, the run goes on
        res, rep = None, {"inside": False, "error": f"{type(exc).__name__}: {exc}", "miss": "crashed"}
    cause = miss_cause(rep)
    rec = {"spec": spec, "report": rep, "status": "error" if cause == "error" else ("inside" if rep.get("inside") else "miss"),
           "cause": cause, "wall_s": time.perf_counter() - w, "cpu_s": time.process_time() - c0,
           "plan_cpu_s": port.cpu_s if port else math.nan, "readiness_cpu_s": port.readiness_cpu_s if port else math.nan,
           "pid": os.getpid(), "taem_use": taem_use(rep),
           "dispersions": (kw["truth_dispersions"].summary() if "truth_dispersions" in kw else
                           {k: spec[k] for k in ("cl_scale", "cd_scale", "rho_scale")}),
           "plans": [{k: v for k, v in p.items() if k != "plan"} for p in (res.plans if res else [])],
           "track": _track(res) if res else None,
           "readiness_t_r": dict(port.readiness_used) if res else {},
           # the failure decision's sites (decision_rule: an unreachable one may not be waited for)
           "decision_waited_for": sorted(port.waited_for) if res else [],
           "readiness_unreachable": sorted(port.readiness_unreachable) if res else [],
           "window_closed": sorted(port.window_closed_for) if res else []}
    if figure and res is not None:
        from tal_planner.offline.flight_figure import flight_figure
        fdir.mkdir(parents=True, exist_ok=True)
        try:
            flight_figure(pl.veh, res, fdir / f"{spec['key']}.png",
                          title=f"{spec['key']}: {world} world, failure t={spec['t_fail']:.0f} s")
        except Exception as exc:  # noqa: BLE001 - a figure never loses a flight
            rec["figure_error"] = repr(exc)
    return rec


def ascent_replan_times(period_s: float) -> tuple:
    """Failure-relative times of the abort-ascent re-plans: every period_s (0: none)."""
    if period_s <= 0:
        return ()
    return tuple(float(t) for t in np.arange(period_s, ASCENT_REPLAN_MAX_S, period_s))


def _track(res, n=300):
    """Thinned lon/lat [deg] of the flown flight (for the ground-track figure)."""
    X = np.vstack([a.x[:, 1:3] for a in res.arcs if len(a.t)]) if res.arcs else np.zeros((0, 2))
    idx = np.unique(np.linspace(0, len(X) - 1, min(n, len(X))).astype(int)) if len(X) else []
    return np.degrees(X[idx]).round(5).tolist() if len(X) else []


def wilson(k: int, n: int, z: float = 1.959964) -> tuple[float, float]:
    """95 % Wilson score interval of a proportion k/n."""
    if n == 0:
        return 0.0, 1.0
    p = k / n
    d = 1 + z * z / n
    c = (p + z * z / (2 * n)) / d
    h = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / d
    return max(0.0, c - h), min(1.0, c + h)


def clopper_pearson_lower(k: int, n: int, confidence: float) -> float:
    """One-sided Clopper-Pearson lower confidence bound of a proportion with k successes in n:
    the p with P(X >= k | p) = 1 - confidence, i.e. Beta(1 - confidence; k, n - k + 1)."""
    from scipy.stats import beta
    if n <= 0 or k <= 0:
        return 0.0
    return float(beta.ppf(1.0 - confidence, k, n - k + 1))


CSV_FIELDS = ["key", "i", "seed", "world", "model", "t_fail", "engine", "site_id", "inside", "cause", "taem_use",
              "centre_dist_half_widths", "v_err_mps", "gamma_err_deg", "lon_err_half_widths", "lat_err_half_widths",
              "box_margin_half_widths", "replans", "replans_adopted", "kl_est", "kd_est", "cpu_s", "plan_cpu_s",
              "readiness_cpu_s", "wall_s", "miss", "press_to_meco", "press_apogee_km", "press_perigee_km"]


def _centre_dist(rep):
    if "lon_err_half_widths" not in rep:
        return math.nan
    return math.hypot(rep["lon_err_half_widths"], rep["lat_err_half_widths"])


def _press_columns(press: dict | None) -> dict:
    """A no-TAL flight's press to the nominal cut-off (closed_loop.ClosedLoop._press_to_meco):
    reached or not, and the cut-off's osculating apsides [km]; empty for the other flights."""
    if not press:
        return {"press_to_meco": "", "press_apogee_km": "", "press_perigee_km": ""}
    return {"press_to_meco": bool(press["reached"]), "press_apogee_km": press["apogee_m"] / 1e3,
            "press_perigee_km": press["perigee_m"] / 1e3}


def _rows(recs):
    rows = []
    for r in sorted(recs, key=lambda r: r["spec"]["i"]):
        s, rep = r["spec"], r["report"]
        row = {"key": s["key"], "i": s["i"], "seed": s["seed"], "world": s.get("world", "model"),
               "model": s.get("model", "thesis"), "t_fail": s["t_fail"], "engine": s["engine"],
               **{k: rep.get(k, "") for k in ("site_id", "v_err_mps", "gamma_err_deg", "lon_err_half_widths",
                                              "lat_err_half_widths", "box_margin_half_widths", "replans",
                                              "replans_adopted", "kl_est", "kd_est", "miss")},
               "inside": bool(rep.get("inside")), "cause": r["cause"],
               "taem_use": r.get("taem_use", taem_use(rep)), "centre_dist_half_widths": _centre_dist(rep),
               "cpu_s": r.get("cpu_s", math.nan), "plan_cpu_s": r.get("plan_cpu_s", math.nan),
               "readiness_cpu_s": r.get("readiness_cpu_s", math.nan), "wall_s": r["wall_s"],
               **_press_columns(rep.get("press_to_meco"))}
        disp = r.get("dispersions") or {k: s[k] for k in ("cl_scale", "cd_scale", "rho_scale") if k in s}
        row.update({f"d_{k}": v for k, v in disp.items() if k != "seed" and isinstance(v, (int, float))})
        rows.append(row)
    return rows


def _press_lines(rows) -> list[str]:
    """What the two engines do in the flights with no TAL site reachable (pressed on to the
    nominal cut-off energy: reached, and the apsides of the cut-off orbit). Not a success count:
    whether the orbiter makes orbit from there (OMS burns, an abort to orbit) is not modelled."""
    pr = [r for r in rows if r.get("press_to_meco", "") != ""]
    if not pr:
        return []
    ok = [r for r in pr if r["press_to_meco"]]
    line = (f"no TAL site reachable: {len(pr)} flight(s); pressed on two engines to the nominal cut-off energy: "
            f"{len(ok)} reached it")
    if ok:
        apo = np.array([float(r["press_apogee_km"]) for r in ok])
        peri = np.array([float(r["press_perigee_km"]) for r in ok])
        line += (f" (cut-off apogee {apo.min():.0f}-{apo.max():.0f} km, perigee {peri.min():.0f}-{peri.max():.0f} km; "
                 "whether the orbiter then makes orbit is not modelled)")
    return [line]


def _fmt(v, nd=3):
    return "" if v == "" or v is None else (f"{v:.{nd}f}" if isinstance(v, float) else str(v))


def sensitivity(rows) -> list[dict]:
    """Per dispersion input (d_* columns, the failure time and engine): the Spearman rank
    correlation of the input with taem_use over all flights (which inputs move the crossing),
    and each miss's percentile of the input among all flights (which inputs the misses share)."""
    from scipy.stats import spearmanr
    keys = ["t_fail", "engine"] + sorted({k for r in rows for k in r if k.startswith("d_")})
    use = np.array([min(float(r["taem_use"]), 10.0) for r in rows])
    bad = [i for i, r in enumerate(rows) if not r["inside"]]
    out = []
    for k in keys:
        x = np.array([float(r.get(k, math.nan)) for r in rows])
        ok = np.isfinite(x) & np.isfinite(use)
        if ok.sum() < 3 or np.ptp(x[ok]) == 0:
            continue
        rho, pval = spearmanr(x[ok], use[ok])
        pct = [float(100.0 * np.mean(x[ok] <= x[i])) for i in bad if np.isfinite(x[i])]
        out.append({"input": k, "spearman": float(rho), "p_value": float(pval), "miss_percentiles": pct})
    return sorted(out, key=lambda d: -abs(d["spearman"]) if np.isfinite(d["spearman"]) else 0.0)


def write_outputs(out: Path, recs: list[dict], run: dict, figures: bool = True) -> dict:
    rows = _rows(recs)
    fields = CSV_FIELDS + sorted({k for r in rows for k in r if k.startswith("d_")})
    with open(out / "results.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=fields, extrasaction="ignore")
        w.writeheader()
        w.writerows(rows)
    n, k = len(rows), sum(r["inside"] for r in rows)
    lo90, lo95 = clopper_pearson_lower(k, n, 0.90), clopper_pearson_lower(k, n, 0.95)
    causes: dict[str, int] = {}
    for r in rows:
        if not r["inside"]:
            causes[r["cause"]] = causes.get(r["cause"], 0) + 1
    cpu = np.array([float(r["cpu_s"]) for r in rows if np.isfinite(float(r["cpu_s"]))])
    plan = np.array([float(r["plan_cpu_s"]) for r in rows if np.isfinite(float(r["plan_cpu_s"]))])
    ready = np.array([float(r["readiness_cpu_s"]) for r in rows if np.isfinite(float(r["readiness_cpu_s"]))])
    cd = np.array([r["centre_dist_half_widths"] for r in rows if np.isfinite(r["centre_dist_half_widths"])])
    worlds = sorted({r["world"] for r in rows}) or ["?"]
    models = sorted({r["model"] for r in rows}) or ["?"]
    # the product's claim when it offers a TAL: flights whose every site was a verdict of
    # infeasibility (no TAL exists from that state) are not TAL flights
    n_tal = n - causes.get("no TAL site reachable", 0)
    tal90, tal95 = clopper_pearson_lower(k, n_tal, 0.90), clopper_pearson_lower(k, n_tal, 0.95)
    summary = {"n": n, "inside": k, "lower90": lo90, "lower95": lo95, "causes": causes,
               "n_tal": n_tal, "tal_lower90": tal90, "tal_lower95": tal95,
               "ci": wilson(k, n),
               "cpu_median_s": float(np.median(cpu)) if cpu.size else math.nan,
               "cpu_p95_s": float(np.percentile(cpu, 95)) if cpu.size else math.nan,
               "cpu_max_s": float(cpu.max()) if cpu.size else math.nan,
               "centre_dist_median": float(np.median(cd)) if cd.size else math.nan}
    lines = [f"inside {k}/{n} ({100.0 * k / max(n, 1):.1f} %); one-sided lower confidence bounds (Clopper-Pearson): "
             f"{100 * lo90:.2f} % (90 %), {100 * lo95:.2f} % (95 %)",
             "misses by cause: " + (", ".join(f"{c} {v}" for c, v in sorted(causes.items(), key=lambda t: -t[1]))
                                    or "none"),
             f"given a TAL plan (flights with no TAL site reachable left out): inside {k}/{n_tal}; lower bounds "
             f"{100 * tal90:.2f} % (90 %), {100 * tal95:.2f} % (95 %)", *_press_lines(rows), "",
             "# Monte Carlo of the closed loop (tal-montecarlo)", "",
             f"Command: `{run['command']}`  ", f"Code: {run['code_version']}, {run['executor']}, started "
             f"{run['started']}, wall {run['wall_time_s']:.0f} s this run ({run['resumed']} flight(s) resumed).  ",
             f"World: {', '.join(worlds)}; planning model: {', '.join(models)}; sites: {', '.join(run.get('sites', []))}.",
             ""]
    if "truth" in worlds:
        lines += ["Dispersions per flight: failure time U(0, 387 s), engine U{1,2,3}, and one draw of the truth world's "
                  "dispersions (docs/truth.md: density and temperature profiles, winds, entry and ascent aerodynamics, "
                  "main-engine and OMS propulsion, failed-engine tail-off, masses, Gauss-Markov navigation error, IMU). "
                  "Judged at the true geodetic h_TAEM crossing: inside = lon/lat within the box, |dv| <= 15 m/s, "
                  "|dgamma| <= 1 deg.", ""]
    else:
        lines += ["Dispersions per flight: failure time U(0, 387 s), engine U{1,2,3}, entry CL and CD scales U(0.9, 1.1), "
                  "density scale U(0.85, 1.15), navigation error on the planner's state 100 m / 1 m/s (1 sigma per axis). "
                  "TAEM judged where the glide crosses h_TAEM: inside = lon/lat within the box, |dv| <= 15 m/s, "
                  "|dgamma| <= 1 deg.", ""]
    if cpu.size:
        lines += ["## CPU per flight (process CPU, planning included)", "",
                  "| | median | 95th pct | max |", "|---|---|---|---|",
                  f"| whole flight [s] | {np.median(cpu):.2f} | {np.percentile(cpu, 95):.2f} | {cpu.max():.2f} |"]
        if plan.size:
            lines.append(f"| of it: plans answered (failure plan, re-plans) [s] | {np.median(plan):.2f} | "
                         f"{np.percentile(plan, 95):.2f} | {plan.max():.2f} |")
        if ready.size:
            lines.append(f"| of it: readiness plans first solved in this flight's process [s] | {np.median(ready):.2f} | "
                         f"{np.percentile(ready, 95):.2f} | {ready.max():.2f} |")
        if plan.size and ready.size and cpu.size == plan.size == ready.size:
            rest = cpu - plan - ready
            lines.append(f"| of it: the rest (plant, guidance, set-up) [s] | {np.median(rest):.2f} | "
                         f"{np.percentile(rest, 95):.2f} | {rest.max():.2f} |")
        lines.append("")
    if rows:
        dv = np.array([abs(float(r["v_err_mps"])) for r in rows if r["v_err_mps"] != ""])
        dg = np.array([abs(float(r["gamma_err_deg"])) for r in rows if r["gamma_err_deg"] != ""])
        mg = np.array([float(r["box_margin_half_widths"]) for r in rows if r["box_margin_half_widths"] != ""])
        if dv.size:
            lines += ["## At the crossing", "", "| quantity | median | 95th pct | worst |", "|---|---|---|---|",
                      f"| abs dv [m/s] | {np.median(dv):.2f} | {np.percentile(dv, 95):.2f} | {dv.max():.2f} |",
                      f"| abs dgamma [deg] | {np.median(dg):.3f} | {np.percentile(dg, 95):.3f} | {dg.max():.3f} |",
                      f"| distance from the box centre [half-widths] | {np.median(cd):.3f} | {np.percentile(cd, 95):.3f} | "
                      f"{cd.max():.3f} |",
                      f"| box margin [half-widths] | {np.median(mg):.3f} | {np.percentile(mg, 5):.3f} (5th) | "
                      f"{mg.min():.3f} |", ""]
        edges = [0.0, 100.0, 200.0, 300.0, 350.0, 370.0, 380.0, 390.0]
        lines += ["| failure time [s] | flights | inside | no TAL site reachable |", "|---|---|---|---|"]
        for lo, hi in zip(edges, edges[1:]):
            sl = [r for r in rows if lo <= float(r["t_fail"]) < hi]
            lines.append(f"| {lo:.0f}-{hi:.0f} | {len(sl)} | {sum(r['inside'] for r in sl)} | "
                         f"{sum(r['cause'] == 'no TAL site reachable' for r in sl)} |")
        lines.append("")
        by_site: dict = {}
        for r in rows:
            by_site.setdefault(r["site_id"] or "(none)", []).append(r["inside"])
        lines += ["| site chosen | flights | inside |", "|---|---|---|"]
        lines += [f"| {sid} | {len(v)} | {sum(v)} |" for sid, v in sorted(by_site.items())]
        lines.append("")
        bad = [r for r in rows if not r["inside"]]
        if bad:
            lines += ["## Misses", "", "| flight | t_fail [s] | site | cause | taem_use | detail |", "|---|---|---|---|---|---|"]
            lines += [f"| {r['key']} | {r['t_fail']:.1f} | {r['site_id']} | {r['cause']} | {_fmt(r['taem_use'], 2)} | "
                      f"{str(r['miss']).replace('|', chr(92) + '|')} |" for r in bad]
            lines.append("")
        sens = sensitivity(rows) if n >= 3 else []
        summary["sensitivity"] = sens
        if sens:
            lines += ["## Sensitivity per dispersion", "",
                      "Spearman rank correlation of each input with taem_use (the largest of |lon|, |lat| in half-widths, "
                      "|dv|/15 m/s, |dgamma|/1 deg; > 1 = miss) over all flights, and where each miss's input lies among "
                      "all flights (percentile; misses sharing an input cluster near 0 or 100).", "",
                      "| input | Spearman rho | p-value | misses' percentiles |", "|---|---|---|---|"]
            lines += [f"| {d['input']} | {d['spearman']:+.3f} | {d['p_value']:.3g} | "
                      f"{', '.join(f'{p:.0f}' for p in d['miss_percentiles']) or '-'} |" for d in sens]
            lines.append("")
    if figures and rows:
        lines += _figures(out, recs, rows, summary.get("sensitivity", [])), ""
    (out / "report.md").write_text("\n".join(lines) + "\n")
    return summary


def _figures(out: Path, recs, rows, sens) -> str:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from tal_planner.vehicle.sites import get_site
    from tal_planner.vehicle.config import load_vehicle
    veh = load_vehicle()
    fd = out / "figures"
    fd.mkdir(exist_ok=True)
    reps = [r["report"] for r in recs]
    ok = [r for r in reps if "v_err_mps" in r]
    fig, axs = plt.subplots(1, 3, figsize=(14, 4))
    for ax, key, lim, lab in ((axs[0], "v_err_mps", 15.0, "dv at h_TAEM [m/s]"),
                              (axs[1], "gamma_err_deg", 1.0, "dgamma at h_TAEM [deg]"),
                              (axs[2], "box_margin_half_widths", 0.0, "box margin [half-widths]")):
        vals = [r[key] for r in ok]
        ax.hist(vals, bins=30, color="tab:blue")
        for v in ((-lim, lim) if lim else (0.0,)):
            ax.axvline(v, color="r", lw=1)
        ax.set_xlabel(lab)
    axs[0].set_ylabel("flights")
    fig.tight_layout()
    fig.savefig(fd / "miss_histogram.png", dpi=90)
    plt.close(fig)
    fig, ax = plt.subplots(figsize=(6, 6))
    for r in ok:
        ax.plot(r["lon_err_half_widths"], r["lat_err_half_widths"], "o" if r["inside"] else "x",
                color="tab:blue" if r["inside"] else "tab:red", ms=4)
    ax.plot([-1, 1, 1, -1, -1], [-1, -1, 1, 1, -1], "k-")
    lim = 2.5  # the box and its surroundings; farther misses are counted in the title
    far = sum(1 for r in ok if max(abs(r["lon_err_half_widths"]), abs(r["lat_err_half_widths"])) > lim)
    ax.set_xlim(-lim, lim), ax.set_ylim(-lim, lim)
    ax.set_xlabel("longitude offset [box half-widths]"), ax.set_ylabel("latitude offset [box half-widths]")
    ax.set_title("TAEM crossings (x = miss)" + (f"; {far} beyond {lim} half-widths not shown" if far else ""))
    ax.set_aspect("equal"), ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(fd / "taem_scatter.png", dpi=90)
    plt.close(fig)
    fig, ax = plt.subplots(figsize=(10, 6))
    for r in recs:
        tr = np.asarray(r.get("track") or [])
        if len(tr):
            ax.plot(tr[:, 0], tr[:, 1], lw=0.6, color="tab:blue" if r["report"].get("inside") else "tab:red")
    e = math.degrees(veh.taem_box_half_width)
    for sid in sorted({r["report"].get("site_id") for r in recs if r["report"].get("site_id")}):
        s = get_site(sid)
        lo, la = math.degrees(s.lon), math.degrees(s.lat)
        ax.plot([lo - e, lo + e, lo + e, lo - e, lo - e], [la - e, la - e, la + e, la + e, la - e], "k-")
    ax.set_xlabel("longitude [deg]"), ax.set_ylabel("latitude [deg]"), ax.set_title("ground tracks (red = miss)")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(fd / "ground_tracks.png", dpi=90)
    plt.close(fig)
    md = ("![miss histogram](figures/miss_histogram.png)\n![TAEM scatter](figures/taem_scatter.png)\n"
          "![ground tracks](figures/ground_tracks.png)")
    top = [d["input"] for d in sens[:6]]
    if top:
        fig, axs = plt.subplots(2, 3, figsize=(14, 7))
        use = np.array([min(float(r["taem_use"]), 3.0) for r in rows])
        bad = np.array([not r["inside"] for r in rows])
        for ax, k in zip(axs.ravel(), top):
            x = np.array([float(r.get(k, math.nan)) for r in rows])
            ax.plot(x[~bad], use[~bad], "o", ms=3, color="tab:blue")
            ax.plot(x[bad], use[bad], "x", ms=6, color="tab:red")
            ax.axhline(1.0, color="r", lw=1)
            rho = next(d["spearman"] for d in sens if d["input"] == k)
            ax.set_xlabel(k), ax.set_ylabel("taem_use"), ax.set_title(f"Spearman {rho:+.2f}")
        for ax in axs.ravel()[len(top):]:
            ax.axis("off")
        fig.tight_layout()
        fig.savefig(fd / "sensitivity.png", dpi=90)
        plt.close(fig)
        md += "\n![sensitivity](figures/sensitivity.png)"
    return md


def _read_rows(path: Path) -> dict:
    """key -> record of the finished flights in flights.jsonl (a line cut short by an
    interruption is ignored: that flight is flown again)."""
    done = {}
    if path.exists():
        for line in path.read_text().splitlines():
            try:
                rec = json.loads(line)
                done[rec["spec"]["key"]] = rec
            except (ValueError, KeyError, TypeError):
                continue
    return done


def _eta(s: float) -> str:
    if not math.isfinite(s):
        return "?"
    h, m = divmod(int(s + 0.5) // 60, 60)
    return f"{h}h{m:02d}m" if h else f"{m}m{int(s) % 60:02d}s"


def run_montecarlo(out, n: int, seed: int = 1, executor: str = "local", workers: int | None = None,
                   sites=SIX_SITES, replan_period_s: float = REPLAN_PERIOD_S, latency="measured",
                   flight_figures: bool = False, figures: bool = True, quiet: bool = False, command: str = "",
                   flight_fn=None, plan_lead_s: float = PLAN_LEAD_S,
                   readiness_period_s: float = READINESS_PERIOD_S, world: str = "model",
                   model: str = "thesis", ascent_replan_period_s: float = ASCENT_REPLAN_PERIOD_S,
                   entry_replan_when: str = ENTRY_REPLAN_WHEN) -> dict:
    """Run (or resume) N flights and write the outputs; flight_fn (default run_flight, same
    signature, a module-level function) is the per-flight task."""
    from tal_planner.offline.study.cli import code_version
    from tal_planner.offline.study.executor import default_workers, make_executor
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    jl = out / "flights.jsonl"
    specs = [sample_flight(seed, i, world, model) for i in range(n)]
    stream = open(os.devnull, "w") if quiet else sys.stderr
    t0, started, version = time.perf_counter(), time.strftime("%Y-%m-%d %H:%M:%S"), code_version()
    done = _read_rows(jl)  # resume: a flight with a row is not flown again
    recs = [dict(done[sp["key"]], resumed=True) for sp in specs if sp["key"] in done]
    todo = [sp for sp in specs if sp["key"] not in done]
    errors = []
    counts = {s: sum(1 for r in recs if r["status"] == s) for s in STATUSES}
    cpus = [r["cpu_s"] for r in recs if "cpu_s" in r]
    with make_executor(executor, workers) as (ex, desc), open(jl, "a") as fh:
        stream.write(f"tal-montecarlo: {n} flight(s) ({len(recs)} done, {len(todo)} to fly), {world} world, "
                     f"{model} model, seed {seed} on {desc}; out {out}\n")
        futs = {ex.submit(flight_fn or run_flight, s, str(out.resolve()), tuple(sites), replan_period_s, latency,
                          flight_figures, plan_lead_s, readiness_period_s, ascent_replan_period_s,
                          entry_replan_when): s for s in todo}
        finished = 0
        for f in as_completed(futs):
            try:
                rec = f.result()
            except Exception as exc:  # noqa: BLE001 - a lost worker loses one flight, not the run
                errors.append(f"{futs[f]['key']}: {type(exc).__name__}: {exc}")
                continue
            fh.write(json.dumps(rec, default=json_default) + "\n")
            fh.flush()
            os.fsync(fh.fileno())
            recs.append(rec)
            finished += 1
            counts[rec["status"]] = counts.get(rec["status"], 0) + 1
            if "cpu_s" in rec:
                cpus.append(rec["cpu_s"])
            el = time.perf_counter() - t0
            eta = el / finished * (len(todo) - finished)
            stream.write(f"[{len(recs)}/{n}] " + " ".join(f"{s} {counts.get(s, 0)}" for s in STATUSES)
                         + (f"; CPU/flight median {np.median(cpus):.2f} s" if cpus else "")
                         + f"; elapsed {_eta(el)}, ETA {_eta(eta)}\n")
            stream.flush()
    run = {"command": command or f"tal-montecarlo --world {world} --model {model} --n {n} --seed {seed}",
           "code_version": version, "executor": desc, "started": started, "wall_time_s": time.perf_counter() - t0,
           "resumed": sum(1 for r in recs if r.get("resumed")), "workers": workers or default_workers(),
           "sites": list(sites)}
    summary = write_outputs(out, recs, run, figures=figures)
    summary.update(errors=errors, resumed=run["resumed"], wall_time_s=run["wall_time_s"])
    if not quiet:
        stream.write((out / "report.md").read_text().split("\n\n")[0] + "\n")
        stream.write(f"CPU per flight: median {summary['cpu_median_s']:.2f} s, p95 {summary['cpu_p95_s']:.2f} s, "
                     f"max {summary['cpu_max_s']:.2f} s; median distance from the box centre "
                     f"{summary['centre_dist_median']:.3f} half-widths\n")
    return summary


class _Parser(argparse.ArgumentParser):
    def error(self, message):
        sys.stderr.write(f"tal-montecarlo: error: {message}\n")
        sys.exit(2)


def main(argv=None) -> int:
    ap = _Parser(prog="tal-montecarlo", description=__doc__.split("\n")[0])
    ap.add_argument("--world", default="truth", choices=WORLDS, help="where the flights fly (default truth)")
    ap.add_argument("--model", default="earth", choices=MODELS, help="the planner's model (default earth)")
    ap.add_argument("--n", type=int, default=200, help="number of flights")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--out", default="out/montecarlo")
    ap.add_argument("--executor", default="local", help="local | dask://HOST:PORT")
    ap.add_argument("--workers", type=int, default=None, help="local pool size (default: cores, at most 10)")
    ap.add_argument("--sites", default="six", help="comma-separated site ids, or 'six' / 'thesis' (boundaries.SITE_SETS)")
    ap.add_argument("--replan-period", type=float, default=REPLAN_PERIOD_S, help="entry re-plan period [s] (0 = none)")
    ap.add_argument("--ascent-replan-period", type=float, default=ASCENT_REPLAN_PERIOD_S,
                    help="abort-ascent re-plan period from the failure [s] (0 = none)")
    ap.add_argument("--entry-replan-when", default=ENTRY_REPLAN_WHEN, choices=("always", "needed"),
                    help="entry re-plans at every period, or only when the guidance runs out of room (default needed)")
    ap.add_argument("--latency", default="measured", help="measured | held | SECONDS (sim delay of each plan)")
    ap.add_argument("--plan-lead", type=float, default=PLAN_LEAD_S,
                    help="plan the failure from the bridge state this many s ahead (0 = from the failure state)")
    ap.add_argument("--readiness-period", type=float, default=READINESS_PERIOD_S,
                    help="warm-start the failure plan from abort readiness every this many s of the "
                         "nominal ascent, as the planner node does (0 = cold failure plans)")
    ap.add_argument("--flight-figures", action="store_true", help="a figure per flight in OUT/flights/")
    ap.add_argument("--no-figures", action="store_true")
    a = ap.parse_args(argv)
    from tal_planner.offline.boundaries import SITE_SETS
    from tal_planner.offline.study.executor import parse_spec
    from tal_planner.vehicle.sites import get_site
    if a.n < 1:
        ap.error(f"--n must be >= 1, got {a.n}")
    if not (a.ascent_replan_period == 0.0 or 10.0 <= a.ascent_replan_period <= 600.0):
        ap.error(f"--ascent-replan-period must be 0 (off) or in [10, 600] s, got {a.ascent_replan_period}")
    if not (0.0 <= a.plan_lead < 60.0):
        ap.error(f"--plan-lead must be in [0, 60) s, got {a.plan_lead}")
    if not (a.readiness_period == 0.0 or 1.0 <= a.readiness_period <= 387.0):
        ap.error(f"--readiness-period must be 0 (off) or in [1, 387] s, got {a.readiness_period}")
    try:
        parse_spec(a.executor)
        sites = []
        for tok in (t.strip() for t in a.sites.split(",") if t.strip()):
            for sid in SITE_SETS.get(tok, [tok]):
                if get_site(sid).id not in sites:
                    sites.append(get_site(sid).id)
        latency = a.latency if a.latency in ("measured", "held") else float(a.latency)
    except (ValueError, KeyError) as exc:
        ap.error(str(exc))
    summary = run_montecarlo(a.out, a.n, a.seed, a.executor, a.workers, sites, a.replan_period, latency,
                             a.flight_figures, not a.no_figures, plan_lead_s=a.plan_lead,
                             readiness_period_s=a.readiness_period, world=a.world, model=a.model,
                             ascent_replan_period_s=a.ascent_replan_period, entry_replan_when=a.entry_replan_when,
                             command="tal-montecarlo " + " ".join(argv if argv is not None else sys.argv[1:]))
    for e in summary["errors"]:
        sys.stderr.write(f"tal-montecarlo: flight crashed: {e}\n")
    return 1 if summary["errors"] else 0


if __name__ == "__main__":
    sys.exit(main())
