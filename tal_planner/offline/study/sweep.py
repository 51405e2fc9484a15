"""The weight sweep of thesis Ch. 7: cases, tasks, and the worker that solves one task.

A *case* is one (failure pct, site, weights k = (k1, k2, k3)). A *task* is all the weights of
one (pct, site), solved in ONE process so each solve can be warm-started from the nearest
already-solved weights of the same (pct, site): (1,1,1) first, then each single weight raised
1.5 -> 2 -> 2.5 -> 3, each warm from its predecessor in that chain.

Every finished case is written at once to ``OUT/cases/<key>.json`` (+ ``<key>.pkl`` with the
Solution and its integrated arcs, for warm starts and figures); the JSON is written last and
is the "done" marker, so an interrupted run resumes by skipping the cases whose JSON exists.
The (1,1,1) plan's entry-aero perturbations are written to ``<pct>_<site>_perturb.json``.
"""
from __future__ import annotations

import json
import math
import os
import pickle
import socket
from pathlib import Path

import numpy as np

WEIGHTS_ALL: tuple[tuple[float, float, float], ...] = ((1.0, 1.0, 1.0),) + tuple(
    tuple(v if j == i else 1.0 for j in range(3)) for i in range(3) for v in (1.5, 2.0, 2.5, 3.0))
PCTS_ALL = (0, 25, 50, 75, 100)
QUICK_PCTS = (50, 75)
QUICK_WEIGHTS = ((1.0, 1.0, 1.0), (1.0, 1.0, 2.0), (1.0, 1.0, 3.0))

_PLANNER = None  # one AbortPlanner per worker process (the NLP is built once)


# case blobs written before the engine became tal_planner.ocp (e1a9a42) name the old modules
_MOVED_MODULES = {"tal_planner.solution": "tal_planner.ocp.solution", "tal_planner.mesh": "tal_planner.ocp.mesh",
                  "tal_planner.transcription": "tal_planner.ocp.transcription"}


class _Unpickler(pickle.Unpickler):
    def find_class(self, module, name):
        return super().find_class(_MOVED_MODULES.get(module, module), name)


def load_blob(data: bytes):
    """A case blob (`cases/*.pkl`), also one written before the engine moved to tal_planner.ocp."""
    import io
    return _Unpickler(io.BytesIO(data)).load()


def planner():
    global _PLANNER
    if _PLANNER is None:
        from tal_planner.onboard.planner import AbortPlanner
        _PLANNER = AbortPlanner(warm_table=None)  # the thesis re-run: every case cold, from the automatic guess
    return _PLANNER


def wkey(k) -> str:
    return "-".join(f"{float(v):g}" for v in k)


def case_key(pct: int, site: str, k) -> str:
    return f"p{int(pct):03d}_{site}_k{wkey(k)}"


def perturb_key(pct: int, site: str) -> str:
    return f"p{int(pct):03d}_{site}_perturb"


def order_weights(weights) -> list[tuple[float, float, float]]:
    """(1,1,1) first, then each raised weight in ascending order (the warm-start chains)."""
    ws = [tuple(float(v) for v in k) for k in weights]
    return sorted(ws, key=lambda k: (k != (1.0, 1.0, 1.0), [i for i, v in enumerate(k) if v != 1.0][:1],
                                     max(k)))


def nearest_solved(k, solved: dict):
    """Already-solved weights nearest to k (L1 in weight space), or None."""
    if not solved:
        return None
    return min(solved, key=lambda s: (sum(abs(a - b) for a, b in zip(k, s)), s))


def make_tasks(pcts, sites, weights) -> list[dict]:
    return [{"pct": int(p), "site": s, "weights": order_weights(weights)} for p in pcts for s in sites]


def _write_atomic(path: Path, data: bytes) -> None:
    tmp = path.with_name(path.name + f".tmp{os.getpid()}")
    tmp.write_bytes(data)
    os.replace(tmp, path)


def write_json(path: Path, obj) -> None:
    _write_atomic(path, json.dumps(obj, indent=1, default=json_default).encode())


def json_default(o):
    """json.dumps `default`: numpy scalars and arrays as Python numbers and lists, anything else as str."""
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    return str(o)


def _finite(v):
    return float(v) if v is not None and math.isfinite(float(v)) else None


def _thin(arc, n=1500):
    """Integrated arc, thinned for storage (figures only; the score used the full arc)."""
    idx = np.unique(np.linspace(0, len(arc.t) - 1, min(n, len(arc.t))).astype(int))
    return {"phase": arc.phase, "t": arc.t[idx], "x": arc.x[idx], "u": arc.u[idx]}


def case_record(pct, site, k, out, state, warm_from, retried, veh) -> dict:
    """JSON record of one solved/infeasible/failed case."""
    from tal_planner.vehicle.geometry import central_angle, inclination
    rec = {"pct": int(pct), "site": site.id, "k": list(k), "status": out.status, "reason": out.reason,
           "solve_time_s": out.solve_time_s, "iterations": out.iterations, "warm_from": warm_from,
           "retried": retried, "host": socket.gethostname(), "pid": os.getpid(),
           "terms": None, "total": None, "terms_spline": None, "total_spline": None}
    if out.score is not None and out.status == "solved":
        rec["terms"] = [float(t) for t in out.score.terms]
        rec["total"] = float(out.score.total)
    if out.score_spline is not None:
        rec["terms_spline"] = [float(t) for t in out.score_spline.terms]
        rec["total_spline"] = float(out.score_spline.total)
    re_km = veh.Re / 1e3
    rec["downrange_needed_km"] = float(central_angle(state["theta"], state["phi"], site.lon, site.lat) * re_km)
    rec["inclination_deg"] = math.degrees(inclination(state["theta"], state["phi"], site.lon, site.lat))
    final = out.solution if out.solution is not None else out.elastic
    if final is not None:
        xf = final.phases["entry"].x[-1]
        rec["downrange_reached_km"] = float(central_angle(state["theta"], state["phi"], xf[1], xf[2]) * re_km)
        rec["final_lon_deg"], rec["final_lat_deg"] = math.degrees(xf[1]), math.degrees(xf[2])
    j = out.to_json()
    for f in ("objective", "phase_times", "nodes", "final_state", "attempts", "max_violation"):
        rec[f] = j.get(f)
    return rec


def _load_case(jpath: Path, ppath: Path) -> tuple[dict, object]:
    """(record, its solution or None) of a case already on disk (a resumed run); a damaged blob
    only costs the warm start."""
    rec = json.loads(jpath.read_text())
    sol = None
    if rec["status"] == "solved" and ppath.exists():
        try:
            sol = load_blob(ppath.read_bytes())["solution"]
        except Exception:  # noqa: BLE001
            sol = None
    return rec, sol


def _not_resolved_record(pct, site_id: str, k) -> dict:
    """The record of a weight combination of an infeasible case, not re-solved."""
    return {"pct": pct, "site": site_id, "k": list(k), "status": "infeasible",
            "reason": "not re-solved: the constraints do not depend on the weights; verdict of k=(1,1,1)",
            "solve_time_s": 0.0, "iterations": 0, "warm_from": None, "retried": False,
            "terms": None, "total": None, "terms_spline": None, "total_spline": None,
            "not_solved": True}


def run_task(task: dict, out_dir: str, perturbations=(-10, -5, 5, 10), max_solves: int | None = None) -> dict:
    """Solve all weights of one (pct, site) in this process, writing each case as it finishes.

    Returns {"pct", "site", "records": [...], "perturb": record|None, "blobs": {name: bytes},
    "solves": n plan() calls made, "skipped": n cases already on disk}. max_solves stops the
    task early (tests, budgets)."""
    from tal_planner.vehicle.sites import get_site
    from tal_planner.vehicle.thesis_cases import thesis_state
    from tal_planner.offline.study.robustness import perturbation_record

    cases = Path(out_dir) / "cases"
    cases.mkdir(parents=True, exist_ok=True)
    pct, site = task["pct"], get_site(task["site"])
    res = {"pct": pct, "site": site.id, "records": [], "perturb": None, "blobs": {}, "solves": 0, "skipped": 0}
    solved: dict = {}  # weights -> Solution (warm-start sources)
    base_status = None
    pl = None
    state = None
    for k in task["weights"]:
        key = case_key(pct, site.id, k)
        jpath, ppath = cases / f"{key}.json", cases / f"{key}.pkl"
        if jpath.exists():
            rec, sol = _load_case(jpath, ppath)
            res["skipped"] += 1
            res["records"].append(rec)
            if k == (1.0, 1.0, 1.0):
                base_status = rec["status"]
            if sol is not None:
                solved[k] = sol
            continue
        if max_solves is not None and res["solves"] >= max_solves:
            break
        pl = pl or planner()
        state = state or thesis_state(pct, pl.veh)
        if base_status == "infeasible" and k != (1.0, 1.0, 1.0):
            # The hard problem's constraints do not depend on k: an infeasible case stays
            # infeasible for every weight. Record the verdict without re-solving.
            rec = _not_resolved_record(pct, site.id, k)
            write_json(jpath, rec)
            res["records"].append(rec)
            continue
        src = nearest_solved(k, solved)
        out = pl.plan(state, site, weights=k, warm=solved.get(src))
        res["solves"] += 1
        retried = False
        if out.status == "failed" and src is not None:  # the ladder started warm: retry cold
            out2 = pl.plan(state, site, weights=k, warm=None)
            res["solves"] += 1
            out2.solve_time_s += out.solve_time_s
            out2.iterations += out.iterations
            out, retried = out2, True
        rec = case_record(pct, site, k, out, state, list(src) if src else None, retried, pl.veh)
        blob = {"solution": out.solution, "elastic": out.elastic, "state": state,
                "arcs": [_thin(a) for a in out.score.arcs] if out.score else None,
                "arcs_spline": [_thin(a) for a in out.score_spline.arcs] if out.score_spline else None}
        data = pickle.dumps(blob)
        _write_atomic(ppath, data)
        write_json(jpath, rec)  # last: the done marker
        res["records"].append(rec)
        res["blobs"][ppath.name] = data
        if out.status == "solved":
            solved[k] = out.solution
        if k == (1.0, 1.0, 1.0):
            base_status = out.status
    # robustness of the (1,1,1) plan
    base = (1.0, 1.0, 1.0)
    ppath = cases / f"{perturb_key(pct, site.id)}.json"
    have_base = any(tuple(r["k"]) == base for r in res["records"])
    if perturbations and have_base:
        if ppath.exists():
            res["perturb"] = json.loads(ppath.read_text())
        else:
            pl = pl or planner()
            brec = next(r for r in res["records"] if tuple(r["k"]) == base)
            sol = solved.get(base)
            res["perturb"] = perturbation_record(pl.veh, brec, sol, perturbations)
            write_json(ppath, res["perturb"])
    return res
