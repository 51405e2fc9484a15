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
import json
import math
import os
import sys
import time
from concurrent.futures import as_completed
from pathlib import Path

import numpy as np

from tal_planner.offline.montecarlo_report import (CSV_FIELDS, clopper_pearson_lower, miss_cause, sensitivity,
                                                   taem_use, wilson, write_outputs)
from tal_planner.offline.study.sweep import json_default

# the verdicts, bounds and outputs live in montecarlo_report; importable from here too
__all__ = ["sample_flight", "run_flight", "run_montecarlo", "wilson", "clopper_pearson_lower", "miss_cause",
           "taem_use", "sensitivity", "write_outputs", "CSV_FIELDS", "main"]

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
