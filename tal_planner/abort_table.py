"""Shipped warm starts for failure plans: solved abort plans along the nominal ascent, per site
(`tal-abort-table`; data/abort_table.npz).

A failure plan solved cold (automatic guess, coarse mesh, then the planning mesh) takes 3-9 s;
warm-started primal-dual from a neighbouring plan it takes well under 1 s. Abort readiness gives
such a neighbour only once its first round for that site has finished; this table gives one at
any failure time on the nominal ascent: the plan (or, for an unreachable site, the elastic
solution: the closest reachable plan) of the nearest grid time. The planner uses it when it has
no warm start nearer in time (`AbortPlanner(warm_table=...)`, `nearer_warm_start`).

Grid: failure times 5, 15, ..., 385 s of the second stage (`GRID_S`), midway between readiness
times and off the thesis's five failure points, so a benchmark point never finds its own answer
in the table (the nearest entry is 1.5-5 s away from each). Each site's plans are chained in time
(each warm from its neighbour, as `tal-boundaries` does) and also solved from the automatic
guess; the better of the two is kept (solved before infeasible, then the lower NLP objective: a
chain can drift into a worse local minimum). Onboard planner, weights (1, 1, 1).

Each entry is also the planner's verdict for that state (solved with its Eq. 7.1 cost, or
infeasible): a readiness verdict that needs no solve while the vehicle flies the ascent the table
was planned on (`verdict_for`; the planner node's `readiness_from_table`: at rate 0 the vehicle
crosses a readiness period in a fraction of a round's wall time).

Stored per site and grid time: the raw (scaled) decision vector in float32 and the multipliers
in float16 scaled by their largest magnitude (a warm start, not a plan: the planner re-solves and
re-checks it; measured at 50 % -> Senegal: 13-14 IPOPT iterations from float64, float32 or
float16 multipliers alike, 44 from the decision vector alone), the NLP parameters, the verdict,
and the failure state: about 10 KiB an entry compressed. The file carries the NLP's structure digest (variables, rows,
meshes); a table built for another structure is not loaded (the planner says why and plans
without it): rebuild it with `tal-abort-table` after any change to the problem or its meshes.
"""
from __future__ import annotations

import argparse
import datetime as _dt
import hashlib
import json
import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

__all__ = ["AbortTable", "TableIncompatible", "NO_TABLE", "table_path", "GRID_S", "DEFAULT_PATH", "structure_digest", "build_site",
           "build_table", "on_entry_ascent", "main"]

FORMAT = 2  # 2: the verdict's cost per entry
DEFAULT_PATH = Path(__file__).resolve().parent / "data" / "abort_table.npz"
GRID_S = tuple(5.0 + 10.0 * k for k in range(39))  # 5 ... 385 s
# A table entry is used only for a failure state this close to the entry's (the nominal ascent
# moves ~7 km/s at the end of the second stage: half a grid step is ~35 km; a replayed ascent
# that is not the nominal one is farther and plans without the table).
MAX_DT_S = 10.0
MAX_DISTANCE_M = 150e3
MAX_DV_MPS = 300.0
STATUS = ("solved", "infeasible", "failed")
# An entry is the verdict for a state (`verdict_for`) when that state is the entry's own failure
# state moved on by at most VERDICT_MAX_DT_S of flight: within VERDICT_MAX_DISTANCE_M of where the
# entry's velocity takes it and VERDICT_MAX_DV_MPS of its speed (a nominal-ascent replay matches to
# interpolation round-off; a dispersed ascent does not, and waits for its own readiness plan).
# 5 s, not less: at rate 0 the planner node processes the newest state and drops the rest
# (measured in a rate-0 sweep: the first state it took after the 105 s entry was 1.4 s after it,
# so a 1 s bound missed that entry); the constant-velocity extrapolation is off the nominal ascent
# by at most 14 m after 1 s and 335 m after 5 s (speed 28 / 133 m/s: the stack accelerates at up
# to ~3 g), inside the bounds.
VERDICT_MAX_DT_S = 5.0
VERDICT_MAX_DISTANCE_M = 2000.0
VERDICT_MAX_DV_MPS = 5.0 + 40.0 * VERDICT_MAX_DT_S
STATE_KEYS = ("t0", "r", "theta", "phi", "v", "gamma", "chi", "m1", "m2")
F16_TOP = 3.0e4  # the largest stored |multiplier| maps here (float16 tops out at 65504)
_FIELDS = ("t", "status", "x", "lam_x", "lam_g", "lam_scale", "p", "s0", "cost")


NO_TABLE = ("", "none")  # warm_table values (node parameter) that mean no table


def table_path(spec) -> Path | None:
    """The file a warm_table spec names: "shipped" -> DEFAULT_PATH, "" / "none" / None -> None,
    anything else is a path."""
    if spec is None or spec in NO_TABLE:
        return None
    return DEFAULT_PATH if spec == "shipped" else Path(spec)


class TableIncompatible(ValueError):
    """The table was built for another NLP (other variables, rows or meshes)."""


def structure_digest(tr) -> str:
    """Digest of a transcription's structure (problem signature, meshes, defect form, names)."""
    return hashlib.sha1(repr(tr.structure_key).encode()).hexdigest()


@dataclass
class _SiteEntries:
    t: np.ndarray        # (n,) failure times [s]
    status: np.ndarray   # (n,) index into STATUS
    x: np.ndarray        # (n, nw) float32 raw decision vectors
    lam_x: np.ndarray    # (n, nw) float16, times lam_scale
    lam_g: np.ndarray    # (n, ng) float16, times lam_scale
    lam_scale: np.ndarray  # (n,) multiplier scale (largest |multiplier| / F16_TOP)
    p: np.ndarray        # (n, np) NLP parameter vectors
    s0: np.ndarray       # (n, len(STATE_KEYS)) failure states (SI)
    cost: np.ndarray     # (n,) Eq. 7.1 total of the accepted plan (NaN: infeasible)


class AbortTable:
    """Per-site plans over failure time for one NLP structure (`digest`)."""

    def __init__(self, sites: dict[str, _SiteEntries], meta: dict):
        self.sites, self.meta = sites, meta

    @property
    def digest(self) -> str:
        return self.meta["structure_digest"]

    def __repr__(self) -> str:
        n = sum(len(e.t) for e in self.sites.values())
        return f"AbortTable({len(self.sites)} sites, {n} entries, built {self.meta.get('built', '?')})"

    # -- lookup ---------------------------------------------------------------------------------

    def nearest(self, site_id: str, state: dict) -> tuple[int, float] | None:
        """(index, entry time) of the entry for `site_id` nearest in time to the failure state
        {t0, r, theta, phi, v, ...}, or None when there is none close enough (MAX_DT_S in time,
        MAX_DISTANCE_M in position, MAX_DV_MPS in speed)."""
        from .geometry import central_angle
        e = self.sites.get(site_id)
        if e is None or not len(e.t):
            return None
        t0 = float(state["t0"])
        i = int(np.argmin(np.abs(e.t - t0)))
        s = dict(zip(STATE_KEYS, e.s0[i]))
        dist = float(state["r"]) * central_angle(float(state["theta"]), float(state["phi"]), s["theta"], s["phi"])
        if abs(e.t[i] - t0) > MAX_DT_S or dist > MAX_DISTANCE_M or abs(float(state["v"]) - s["v"]) > MAX_DV_MPS:
            return None
        return i, float(e.t[i])

    def verdict_for(self, site_id: str, state: dict) -> tuple[float, bool, float] | None:
        """(entry time, reachable?, Eq. 7.1 cost or NaN) of the newest entry for `site_id` at or
        before state["t0"] whose failure state this state is, moved on by at most
        VERDICT_MAX_DT_S (`on_entry_ascent`); None when there is none."""
        e = self.sites.get(site_id)
        if e is None or not len(e.t):
            return None
        t0 = float(state["t0"])
        back = np.flatnonzero((e.t <= t0 + 1e-9) & (e.t >= t0 - VERDICT_MAX_DT_S))
        if not len(back):
            return None
        i = int(back[np.argmax(e.t[back])])
        if not on_entry_ascent(state, dict(zip(STATE_KEYS, e.s0[i]))):
            return None
        ok = STATUS[int(e.status[i])] == "solved"
        return float(e.t[i]), ok, float(e.cost[i]) if ok else math.nan

    def solution(self, site_id: str, index: int, tr):
        """The stored entry as a Solution of transcription `tr` (TableIncompatible if `tr` is
        another NLP than the table's)."""
        if structure_digest(tr) != self.digest:
            raise TableIncompatible("abort table built for another NLP structure; rebuild it with tal-abort-table")
        e = self.sites[site_id]
        k = float(e.lam_scale[index])
        return tr.solution_from_vectors(e.x[index], np.asarray(e.p[index], dtype=float),
                                        e.lam_x[index].astype(float) * k, e.lam_g[index].astype(float) * k,
                                        status=f"table {STATUS[int(e.status[index])]}")

    # -- file -----------------------------------------------------------------------------------

    def save(self, path) -> Path:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        arrays = {"meta": np.array(json.dumps(self.meta))}
        for sid, e in self.sites.items():
            for k in _FIELDS:
                arrays[f"{sid}/{k}"] = getattr(e, k)
        tmp = path.with_name(path.name + ".part.npz")
        np.savez_compressed(tmp, **arrays)
        tmp.replace(path)
        return path

    @classmethod
    def load(cls, path=DEFAULT_PATH, tr=None) -> "AbortTable":
        """Read a table; with `tr`, TableIncompatible unless it was built for that NLP."""
        with np.load(Path(path), allow_pickle=False) as z:
            meta = json.loads(str(z["meta"]))
            if meta.get("format") != FORMAT:
                raise TableIncompatible(f"abort table format {meta.get('format')}, this code reads {FORMAT}")
            sites = {sid: _SiteEntries(*(z[f"{sid}/{k}"] for k in _FIELDS))
                     for sid in meta["sites"]}
        if tr is not None and structure_digest(tr) != meta["structure_digest"]:
            raise TableIncompatible(f"{path}: abort table built for another NLP structure (built {meta.get('built')}); "
                                    "rebuild it with tal-abort-table")
        return cls(sites, meta)


# -- building ------------------------------------------------------------------------------------

def build_site(site_id: str, times=GRID_S, planner=None, log=None) -> dict:
    """Plan a failure at every time in `times` to `site_id` on the nominal ascent, each warm from
    its neighbour (`boundaries.verdict_at`). Returns {"site_id", "arrays": {...}, "verdicts",
    "skipped", "digest", "wall_s"}. A plan accepted on a refined mesh is stored as re-solved on
    the planning mesh (`_on_planning_mesh`); a failed plan is left out (its neighbours cover
    its time)."""
    from .boundaries import verdict_at
    from .planner import AbortPlanner
    from .propagate import nominal
    from .sites import get_site
    w0 = time.perf_counter()
    planner = planner or AbortPlanner(warm_table=None)
    tr = planner.transcription(planner.meshes, "abort")
    nom, site = nominal(), get_site(site_id)
    say = log or (lambda s: None)
    rows, verdicts, skipped, warm = [], [], [], None
    for t in sorted(times):
        v, sol = verdict_at(planner, nom, t, site, (1.0, 1.0, 1.0), warm)
        note = ""
        if warm is not None:
            # also from the automatic guess: a chain can drift into a worse local minimum
            # (measured: 193.5 s -> Senegal, J 0.472 chained from 5 s against 0.452 cold)
            vc, solc = verdict_at(planner, nom, t, site, (1.0, 1.0, 1.0), None)
            if _better(vc, solc, v, sol):
                note = f"  (cold better: J {solc.objective:.4f} against {sol.objective if sol else math.nan:.4f})"
                v, sol = vc, solc
        verdicts.append(v.status)
        warm = sol if sol is not None else warm
        if sol is not None and v.status in ("solved", "infeasible") and sol.structure_key != tr.structure_key:
            sol, note = _on_planning_mesh(tr, sol, v.status), note + "  (re-solved on the planning mesh from its refined plan)"
        ok = sol is not None and v.status in ("solved", "infeasible")
        say(f"{site_id} t={t:6.1f} s {v.status:<10} {v.iterations:4d} it {v.solve_s:5.1f} s{note}"
            f"{'' if ok else '  (not stored: no solution)'}")
        if not ok:
            skipped.append(float(t))
            continue
        st = nom.state_at(t)
        k = max(float(np.max(np.abs(sol.lam_x))), float(np.max(np.abs(sol.lam_g))), 1e-300) / F16_TOP
        rows.append((float(t), STATUS.index(v.status), sol.x_raw, sol.lam_x / k, sol.lam_g / k, k,
                     tr.param_vector(sol.params), [float(st[key]) for key in STATE_KEYS],
                     float(v.cost) if v.status == "solved" else math.nan))
    cols = list(zip(*rows)) if rows else [[]] * len(_FIELDS)
    nw, ng = tr.w.numel(), len(tr.lbg)
    arrays = {"t": np.array(cols[0], dtype=float), "status": np.array(cols[1], dtype=np.int8),
              "x": np.array(cols[2], dtype=np.float32).reshape(-1, nw),
              "lam_x": np.array(cols[3], dtype=np.float16).reshape(-1, nw),
              "lam_g": np.array(cols[4], dtype=np.float16).reshape(-1, ng),
              "lam_scale": np.array(cols[5], dtype=float),
              "p": np.array(cols[6], dtype=float).reshape(len(rows), -1),
              "s0": np.array(cols[7], dtype=float).reshape(-1, len(STATE_KEYS)),
              "cost": np.array(cols[8], dtype=float)}
    return {"site_id": site_id, "arrays": arrays, "verdicts": verdicts, "skipped": skipped,
            "digest": structure_digest(tr), "wall_s": time.perf_counter() - w0}


def on_entry_ascent(state: dict, s0: dict) -> bool:
    """Is `state` {t0, r, theta, phi, v, ...} the state s0 (an entry's failure state) moved on along
    its velocity for dt = state t0 - s0 t0 in [0, VERDICT_MAX_DT_S]: within VERDICT_MAX_DISTANCE_M of
    that point (great-circle along the heading, straight up; over <= 40 km) and VERDICT_MAX_DV_MPS in
    speed?"""
    from .geometry import central_angle, point_along
    dt = float(state["t0"]) - float(s0["t0"])
    if not -1e-9 <= dt <= VERDICT_MAX_DT_S + 1e-9:
        return False
    if abs(float(state["v"]) - float(s0["v"])) > VERDICT_MAX_DV_MPS:
        return False
    r0, v0, gamma0 = float(s0["r"]), float(s0["v"]), float(s0["gamma"])
    # where s0's velocity takes it in dt: along its heading chi (east = 0, north = pi/2), and up
    lon, lat = point_along(float(s0["theta"]), float(s0["phi"]), float(s0["chi"]), v0 * math.cos(gamma0) * dt / r0)
    off_h = r0 * float(central_angle(lon, lat, float(state["theta"]), float(state["phi"])))
    off_r = float(state["r"]) - r0 - v0 * math.sin(gamma0) * dt
    return math.hypot(off_h, off_r) <= VERDICT_MAX_DISTANCE_M


def _better(va, sa, vb, sb) -> bool:
    """Is outcome a (verdict, solution) better than b: solved beats anything else, then the lower
    NLP objective (for two infeasible verdicts: the elastic objective, the smaller miss)."""
    rank = {"solved": 0, "infeasible": 1}
    ra, rb = rank.get(va.status, 2) if sa is not None else 3, rank.get(vb.status, 2) if sb is not None else 3
    if ra != rb:
        return ra < rb
    return sa is not None and sa.objective < sb.objective - 1e-9 * max(1.0, abs(sb.objective))


def _on_planning_mesh(tr, sol, status: str):
    """A plan accepted only on a refined mesh, re-solved on the planning mesh `tr` from itself
    (the hard problem, or the elastic one for an infeasible site): the warm start a failure plan
    on the planning mesh needs (refined again by the planner if its flight asks for it). None if
    that solve does not converge."""
    from .abort_problem import SLACKS
    from .planner import ACCEPT_VIOLATION, IPOPT_FAST
    from .ocp.transcription import Guess
    hard = None if status == "infeasible" else {s: (0.0, 0.0) for s in SLACKS}
    out = tr.solve(sol.params, Guess.from_solution(sol), IPOPT_FAST, variable_bounds=hard)
    return out if out.max_violation <= ACCEPT_VIOLATION else None


def _site_task(site_id, times):
    return build_site(site_id, times, log=lambda s: (sys.stderr.write(s + "\n"), sys.stderr.flush()))


def build_table(sites, times=GRID_S, executor="local", workers=None, log=print) -> AbortTable:
    """One task per site on the study's executors; the table of all of them."""
    from concurrent.futures import as_completed
    from .study.executor import make_executor
    results = {}
    with make_executor(executor, workers) as (ex, desc):
        log(f"tal-abort-table: {len(sites)} site(s) x {len(times)} failure times; {desc}")
        futs = {ex.submit(_site_task, s, tuple(times)): s for s in sites}
        for k, f in enumerate(as_completed(futs), 1):
            r = results[futs[f]] = f.result()
            log(f"[{k}/{len(sites)}] {r['site_id']}: {len(r['arrays']['t'])} entries "
                f"({r['verdicts'].count('solved')} solved, {r['verdicts'].count('infeasible')} infeasible, "
                f"{len(r['skipped'])} not stored) in {r['wall_s']:.0f} s")
    digests = {r["digest"] for r in results.values()}
    if len(digests) != 1:
        raise RuntimeError(f"site tasks built different NLPs ({len(digests)} structures): mixed code revisions?")
    meta = {"format": FORMAT, "structure_digest": digests.pop(), "sites": list(sites), "times_s": list(times),
            "weights": [1.0, 1.0, 1.0], "built": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
            "skipped": {s: results[s]["skipped"] for s in sites}}
    return AbortTable({s: _SiteEntries(**results[s]["arrays"]) for s in sites}, meta)


def main(argv=None) -> int:
    from .boundaries import SITE_SETS
    ap = argparse.ArgumentParser(prog="tal-abort-table", description=__doc__.splitlines()[0])
    ap.add_argument("--sites", default="thesis,six",
                    help="comma list of site ids or site sets (thesis, six); default: the eight sites")
    ap.add_argument("--out", default=str(DEFAULT_PATH), help="output .npz (default: the shipped table)")
    ap.add_argument("--executor", default="local", help="local (process pool) or dask://HOST:PORT")
    ap.add_argument("--workers", type=int, default=None)
    a = ap.parse_args(argv)
    sites = []
    for s in a.sites.split(","):
        for sid in SITE_SETS.get(s.strip(), [s.strip()]):
            if sid and sid not in sites:
                sites.append(sid)
    from .sites import get_site
    for sid in sites:
        get_site(sid)  # unknown ids fail here, before any solve
    w0 = time.perf_counter()
    table = build_table(sites, GRID_S, a.executor, a.workers)
    path = table.save(a.out)
    mb = path.stat().st_size / 2**20
    print(f"tal-abort-table: {table!r} -> {path} ({mb:.1f} MiB) in {time.perf_counter() - w0:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
