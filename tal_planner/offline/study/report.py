"""Collect the case files of a study into results.csv / results.json and write report.md
(our tables side by side with the thesis's, carried in ``tal_planner/data/thesis_reference.json``)."""
from __future__ import annotations

import csv
import io
import json
import math
import statistics
from pathlib import Path

from tal_planner.vehicle.thesis_cases import thesis_reference

from tal_planner.offline.study.robustness import compare, thesis_comparisons
from tal_planner.offline.study.sweep import case_key, perturb_key, wkey, write_json

CSV_COLUMNS = ["pct", "site", "k1", "k2", "k3", "perturbation"] + [f"term{i}" for i in range(1, 8)] + \
              ["total", "status", "reason", "solve_time_s", "iterations", "total_spline", "warm_from"]
SITE_NAMES = {"senegal": "Senegal", "spain": "Spain"}


# -- files ------------------------------------------------------------------------------------

def store_task_result(out: Path, res: dict) -> None:
    """Write what a finished task returned, where the worker could not (non-shared filesystem)."""
    cases = Path(out) / "cases"
    for name, data in res.get("blobs", {}).items():
        p = cases / name
        if not p.exists():
            p.write_bytes(data)
    for rec in res["records"]:
        p = cases / f"{case_key(rec['pct'], rec['site'], rec['k'])}.json"
        if not p.exists():
            write_json(p, rec)
    if res.get("perturb"):
        p = cases / f"{perturb_key(res['pct'], res['site'])}.json"
        if not p.exists():
            write_json(p, res["perturb"])


def append_run(out: Path, run: dict) -> None:
    p = Path(out) / "runs.json"
    runs = json.loads(p.read_text()) if p.exists() else []
    runs.append(run)
    write_json(p, runs)


def load_cases(out: Path, pcts, sites, weights):
    """(records {(pct, site, wkey): rec}, perturbations {(pct, site): rec})."""
    cases = Path(out) / "cases"
    recs, perts = {}, {}
    for p in pcts:
        for s in sites:
            for k in weights:
                f = cases / f"{case_key(p, s, k)}.json"
                if f.exists():
                    recs[(p, s, wkey(k))] = json.loads(f.read_text())
            f = cases / f"{perturb_key(p, s)}.json"
            if f.exists():
                perts[(p, s)] = json.loads(f.read_text())
    return recs, perts


def _row(rec, pert_pct, terms, total, status, reason):
    k = rec["k"]
    r = {"pct": rec["pct"], "site": rec["site"], "k1": k[0], "k2": k[1], "k3": k[2], "perturbation": pert_pct,
         "total": total, "status": status, "reason": reason,
         "solve_time_s": rec["solve_time_s"] if pert_pct == 0 else "",
         "iterations": rec["iterations"] if pert_pct == 0 else "",
         "total_spline": (rec.get("total_spline") if pert_pct == 0 and status == "solved" else ""),
         "warm_from": wkey(rec["warm_from"]) if (pert_pct == 0 and rec.get("warm_from")) else ""}
    for i in range(7):
        r[f"term{i + 1}"] = terms[i] if terms else ""
    return r


def results_rows(recs, perts) -> list[dict]:
    rows = []
    for key in sorted(recs, key=lambda c: (c[0], c[1])):
        rec = recs[key]
        rows.append(_row(rec, 0, rec["terms"], rec["total"] if rec["total"] is not None else "",
                         rec["status"], rec["reason"]))
        if tuple(rec["k"]) == (1.0, 1.0, 1.0) and (rec["pct"], rec["site"]) in perts:
            for pr in perts[(rec["pct"], rec["site"])]["rows"]:
                rows.append(_row(rec, pr["perturbation_pct"], pr["terms"],
                                 pr["total"] if pr["total"] is not None else "", pr["status"], pr["reason"]))
    return rows


def write_csv(path: Path, rows) -> None:
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=CSV_COLUMNS, lineterminator="\n")
    w.writeheader()
    for r in rows:
        w.writerow(r)
    path.write_text(buf.getvalue())


# -- analysis ---------------------------------------------------------------------------------

def analyse(recs, perts, pcts, sites, weights) -> dict:
    best, base, table = {}, {}, {}
    for p in pcts:
        for s in sites:
            cs = [recs[(p, s, wkey(k))] for k in weights if (p, s, wkey(k)) in recs]
            ok = [r for r in cs if r["status"] == "solved"]
            b = next((r for r in cs if tuple(r["k"]) == (1.0, 1.0, 1.0)), None)
            base[(p, s)] = b
            best[(p, s)] = min(ok, key=lambda r: r["total"]) if ok else None
            table[(p, s)] = cs
    best_site = {}
    for p in pcts:
        cands = [(best[(p, s)]["total"], s) for s in sites if best[(p, s)]]
        best_site[p] = min(cands)[1] if cands else None
    comps = {}
    for (p, s), pr in perts.items():
        b, bb = base.get((p, s)), best.get((p, s))
        if b is None or b["status"] != "solved" or bb is None:
            continue
        costs = {r["perturbation_pct"]: r["total"] for r in pr["rows"]}
        comps[(p, s)] = compare(b["total"], bb["total"], costs)
    return {"best": best, "base": base, "table": table, "best_site": best_site, "compare": comps}


def _f(v, nd=3):
    if v is None or v == "":
        return "—"
    if isinstance(v, float) and not math.isfinite(v):
        return "inf"
    return f"{v:.{nd}f}"


def _k(k):
    return "(" + ", ".join(f"{v:g}" for v in k) + ")" if k else "—"


def _thesis_cost(ref, p, s, k):
    for r in ref["cost_tables"]:
        if r["pct"] == p and r["site"] == s and [float(v) for v in r["k"]] == [float(v) for v in k]:
            return r
    return None


def _thesis_best(ref, p, s):
    return next((r for r in ref["best_weights"] if r["pct"] == p and r["site"] == s), None)


def render_report(out: Path, recs, perts, an, pcts, sites, weights, perturbations, runs, figs) -> str:
    ref = thesis_reference()
    L = []
    for part in (_header_lines(recs, pcts, sites, weights, perturbations, runs),
                 _best_site_lines(an, pcts, ref),
                 _best_weights_lines(an, pcts, sites, ref),
                 _infeasible_lines(recs, ref),
                 _geometry_lines(an, pcts, sites, ref),
                 _cost_table_lines(an, pcts, sites, ref),
                 _robustness_lines(perts, an, pcts, sites, ref),
                 _integration_lines(an, pcts, sites)):
        L += part
    L += _entry_loads(recs, pcts, sites)
    if figs:
        L += ["## Figures", ""] + [f"* `{f}`" for f in figs] + [""]

    L.append(DIFFERENCES)
    return "\n".join(L) + "\n"


def _header_lines(recs, pcts, sites, weights, perturbations, runs) -> list[str]:
    """The report's title and the runs: machine, revisions, wall and solve times, the cases."""
    L = []
    last = max(runs, key=lambda r: r.get("solves", 0)) if runs else {}  # the run that did the solving
    solved_times = [r["solve_time_s"] for r in recs.values() if not r.get("not_solved") and r["solve_time_s"] > 0]
    med = statistics.median(solved_times) if solved_times else float("nan")
    total_wall = sum(r["wall_time_s"] for r in runs)
    n_by = {s: sum(1 for r in recs.values() if r["status"] == s) for s in ("solved", "infeasible", "failed")}
    L += ["# TAL study (thesis Ch. 7): weights, robustness, geometry", "",
          f"* machine: {last.get('machine', '?')}, {last.get('cpu_count', '?')} cores, Python {last.get('python', '?')}; "
          f"load average at the start of that run {_f(last.get('load_avg_at_start'), 2)} (other jobs share the machine)",
          "* code revision per run: " + ", ".join(str(r.get("code_version", "not recorded")) for r in runs),
          "* wall time: " + "; ".join(
              f"run {i + 1} ({r.get('started', '?')}, {r.get('executor', '?')}) {r['wall_time_s']:.0f} s, "
              f"{r.get('solves', 0)} solve(s), {r.get('skipped', 0)} case(s) resumed from disk"
              for i, r in enumerate(runs)) + f"; total {total_wall:.0f} s",
          f"* per-solve wall time (one plan() call incl. retry ladder, {len(solved_times)} solves): median {med:.1f} s, "
          f"min {min(solved_times, default=float('nan')):.1f} s, max {max(solved_times, default=float('nan')):.1f} s; "
          f"IPOPT iterations median {statistics.median([r['iterations'] for r in recs.values() if not r.get('not_solved')] or [0]):.0f}",
          f"* cases: {len(recs)} of {len(pcts) * len(sites) * len(weights)} — solved {n_by['solved']}, "
          f"infeasible {n_by['infeasible']}, failed {n_by['failed']}; failure points {', '.join(map(str, pcts))} %; "
          f"sites {', '.join(sites)}; {len(weights)} weight combination(s); entry-aero perturbations "
          f"{', '.join(f'{d:+d} %' for d in perturbations) or 'none'}",
          "* costs are Eq. 7.1 (seven terms, summed), integration with the plan's own LGL interpolant "
          "(DOP853, rtol = atol = 1e-10) unless marked \"spline\" (cubic spline through the nodal controls, "
          "the thesis's choice); thesis figures from `tal_planner/data/thesis_reference.json`.", ""]
    return L


def _best_site_lines(an, pcts, ref) -> list[str]:
    """Best site per failure point, ours and the thesis's."""
    L = []
    L += ["## Best site per failure point", "",
          "| failure point | ours: best site | our best cost (k) | thesis: best site | thesis best cost (k) |",
          "|---|---|---|---|---|"]
    for p in pcts:
        s = an["best_site"][p]
        b = an["best"].get((p, s)) if s else None
        tb = [r for r in ref["best_weights"] if r["pct"] == p and r["cost"] is not None]
        tbest = min(tb, key=lambda r: r["cost"]) if tb else None
        L.append(f"| {p} % | {s or 'none'} | {_f(b['total']) if b else '—'} {_k(b['k']) if b else ''} | "
                 f"{tbest['site'] if tbest else '—'} | {_f(tbest['cost']) if tbest else '—'} "
                 f"{_k(tbest['k']) if tbest else ''} |")
    L.append("")
    return L


def _best_weights_lines(an, pcts, sites, ref) -> list[str]:
    """Best weights per case (thesis Tables 7.1-7.8 summary) and their tally."""
    L = []
    L += ["## Best weights per case (thesis Tables 7.1–7.8 summary)", "",
          "| case | status | ours: best k | our best cost | our (1,1,1) cost | thesis best k | thesis best cost | thesis (1,1,1) cost |",
          "|---|---|---|---|---|---|---|---|"]
    for p in pcts:
        for s in sites:
            b, b0 = an["best"].get((p, s)), an["base"].get((p, s))
            tb = _thesis_best(ref, p, s)
            t0 = _thesis_cost(ref, p, s, (1, 1, 1))
            st = b0["status"] if b0 else "not run"
            L.append(f"| {p} % {s} | {st} | {_k(b['k']) if b else '—'} | {_f(b['total']) if b else '—'} | "
                     f"{_f(b0['total']) if b0 else '—'} | {_k(tb['k']) if tb and tb['k'] else '—'} | "
                     f"{_f(tb['cost']) if tb else '—'} | {_f(t0['cost']) if t0 else '—'} |")
    cnt: dict = {}
    for b in an["best"].values():
        if b:
            cnt[_k(b["k"])] = cnt.get(_k(b["k"]), 0) + 1
    if cnt:
        L += ["", "Best-weights tally over the solved cases: " +
              ", ".join(f"{k} × {n}" for k, n in sorted(cnt.items(), key=lambda kv: -kv[1])) +
              " (thesis: (1, 1, 3) best overall)."]
    L.append("")
    return L


def _infeasible_lines(recs, ref) -> list[str]:
    """The infeasible and failed cases, and the thesis's."""
    L = []
    L += ["## Infeasible and failed cases", ""]
    bad = [r for r in recs.values() if r["status"] != "solved" and not r.get("not_solved")]
    if not bad:
        L.append("None: every case was solved and accepted.")
    else:
        L += ["| case | k | status | reason |", "|---|---|---|---|"]
        for r in sorted(bad, key=lambda r: (r["pct"], r["site"], r["k"])):
            L.append(f"| {r['pct']} % {r['site']} | {_k(r['k'])} | {r['status']} | {r['reason'].replace('|', '/')} |")
    n_ns = sum(1 for r in recs.values() if r.get("not_solved"))
    if n_ns:
        L += ["", f"{n_ns} weight combination(s) of infeasible cases were not re-solved: the hard problem's "
                  "constraints do not depend on k, so the (1,1,1) verdict holds for every k."]
    L += ["", "Thesis: " + "; ".join(f"{r['pct']} % {r['site']}: {r['finding']}" for r in ref["best_weights"]
                                     if r["finding"].startswith("infeasible")), ""]
    return L


def _geometry_lines(an, pcts, sites, ref) -> list[str]:
    """Inclination and downrange needed / reached (thesis Table 7.9)."""
    L = []
    L += ["## Geometry (thesis Table 7.9)", "",
          "Inclination of the plane through the Earth's centre, the failure point and the site; downrange "
          "(great circle, failure point → site) needed versus reached by the (1,1,1) plan (solved) or by the "
          "closest reachable elastic plan (infeasible). \"Reached\" is measured to the plan's TAEM point, which "
          "lies inside the ±0.853° TAEM box (usually on a corner short of the site, up to ≈ 134 km), so it is "
          "below \"needed\" for solved cases.", "",
          "| failure point | site | our inclination [deg] | thesis [deg] | downrange needed [km] | reached [km] | status |",
          "|---|---|---|---|---|---|---|"]
    inc = {r["pct"]: r for r in ref["inclinations_deg"]}
    for p in pcts:
        for s in sites:
            b0 = an["base"].get((p, s))
            if not b0:
                continue
            L.append(f"| {p} % | {s} | {_f(b0.get('inclination_deg'), 4)} | {_f(inc.get(p, {}).get(s), 4)} | "
                     f"{_f(b0.get('downrange_needed_km'), 0)} | {_f(b0.get('downrange_reached_km'), 0)} | {b0['status']} |")
    L.append("")
    return L


def _cost_table_lines(an, pcts, sites, ref) -> list[str]:
    """The cost terms per case, ours vs the thesis (Tables 7.1-7.8)."""
    L = []
    L += ["## Cost tables, ours vs thesis (Tables 7.1–7.8)", "",
          "Terms 1–7 ours; \"spline\" is our total with the thesis's integration method (cubic spline "
          "through the nodal controls).", "",
          "| case | k | status | t1 | t2 | t3 | t4 | t5 | t6 | t7 | ours | ours spline | thesis | thesis t5/t6/t7 |",
          "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for p in pcts:
        for s in sites:
            for r in an["table"][(p, s)]:
                if r.get("not_solved"):
                    continue
                tr = _thesis_cost(ref, p, s, r["k"])
                terms = " | ".join(_f(t) for t in r["terms"]) if r["terms"] else " | ".join(["—"] * 7)
                L.append(f"| {p} % {s} | {_k(r['k'])} | {r['status']} | {terms} | {_f(r['total'])} | "
                         f"{_f(r.get('total_spline'))} | {_f(tr['cost']) if tr else '—'} | "
                         f"{'/'.join(_f(t, 2) for t in tr['terms'][4:]) if tr else '—'} |")
    L.append("")
    return L


def _robustness_lines(perts, an, pcts, sites, ref) -> list[str]:
    """Robustness to entry aerodynamics (Tables 7.10-7.25) and whether the best weights beat it."""
    L = []
    tc = thesis_comparisons(ref)
    L += ["## Robustness to entry aerodynamics (thesis Tables 7.10–7.25)", "",
          "The (1,1,1) plan integrated with entry CL and CD both scaled by 1 + d; terms 1–4 are the plan's.", "",
          "| case | d | ours t5 | t6 | t7 | ours cost | Δ vs nominal | thesis cost | thesis Δ |", "|---|---|---|---|---|---|---|---|---|"]
    for (p, s), pr in sorted(perts.items()):
        b0 = an["base"].get((p, s))
        tr0 = _thesis_cost(ref, p, s, (1, 1, 1))
        for row in pr["rows"]:
            d = row["perturbation_pct"]
            tp = next((r for r in ref["perturbations"] if r["pct"] == p and r["site"] == s
                       and r["perturbation_pct"] == d), None)
            dd = (row["total"] - b0["total"]) if (row["total"] is not None and b0 and b0["total"] is not None) else None
            t5 = " | ".join(_f(t) for t in row["terms"][4:]) if row["terms"] else "— | — | —"
            L.append(f"| {p} % {s} | {d:+d} % | {t5} | {_f(row['total'])} | {_f(dd)} | "
                     f"{_f(tp['cost']) if tp else '—'} | {_f(tp['cost'] - tr0['cost']) if tp and tr0 else '—'} |")
    L += ["", "### Do the best weights beat the ±10 % perturbation?", "",
          "gain = cost(1,1,1) − best cost; effect = |cost(±10 %) − cost(1,1,1)|; *strict*: gain > max effect, "
          "*mean*: gain > mean of the two effects.", "",
          "| case | ours gain | ours max / mean effect | ours strict / mean | thesis gain | thesis max / mean effect | thesis strict / mean |",
          "|---|---|---|---|---|---|---|"]
    keys = sorted(set(an["compare"]) | set(k for k in tc if k[0] in pcts and k[1] in sites))
    yn = {True: "yes", False: "no", None: "—"}
    for c in keys:
        o, t = an["compare"].get(c, {}), tc.get(c, {})
        L.append(f"| {c[0]} % {c[1]} | {_f(o.get('gain'))} | {_f(o.get('effect_max'))} / {_f(o.get('effect_mean'))} | "
                 f"{yn[o.get('beats_strict')]} / {yn[o.get('beats_mean')]} | {_f(t.get('gain'))} | "
                 f"{_f(t.get('effect_max'))} / {_f(t.get('effect_mean'))} | {yn[t.get('beats_strict')]} / {yn[t.get('beats_mean')]} |")
    ours = [v for v in an["compare"].values() if v.get("beats_strict") is not None]
    th = [v for v in tc.values() if v.get("beats_strict") is not None]
    verdict = (f"**Ours:** the best weights beat the ±10 % effect in {sum(v['beats_strict'] for v in ours)} of "
               f"{len(ours)} cases (strict), {sum(v['beats_mean'] for v in ours)} of {len(ours)} (mean). "
               f"**Thesis tables:** {sum(v['beats_strict'] for v in th)} of {len(th)} (strict), "
               f"{sum(v['beats_mean'] for v in th)} of {len(th)} (mean); the thesis states 7 of 8.")
    L += ["", verdict, ""]
    return L


def _integration_lines(an, pcts, sites) -> list[str]:
    """The same plans scored with the plan interpolant and with a cubic spline."""
    L = []
    L += ["## Integration method: plan interpolant vs cubic spline", "",
          "Same plans, scored twice. The collocation assumed the plan's own LGL interpolant per segment; a cubic "
          "spline through all nodes (the thesis's method) is a different control history between nodes and "
          "across segment boundaries.", "",
          "| case | k | total (plan interpolant) | total (spline) | spline t5 / t6 / t7 |", "|---|---|---|---|---|"]
    for p in pcts:
        for s in sites:
            b0 = an["base"].get((p, s))
            if b0 and b0["status"] == "solved":
                ts = b0.get("terms_spline") or [None] * 7
                L.append(f"| {p} % {s} | (1, 1, 1) | {_f(b0['total'])} | {_f(b0.get('total_spline'))} | "
                         f"{' / '.join(_f(t) for t in ts[4:])} |")
    L.append("")
    return L

def _entry_loads(recs, pcts, sites) -> list[str]:
    """Markdown: per solved k = (1, 1, 1) case, the entry's peak sensed acceleration (from Eq. 7.1
    term 4 = max a^2 / a_max^2) and the phase-2 coast and entry durations: the entry loads are
    soft (normalisers, not limits), so this is where an optimiser's short, hard entry shows."""
    from tal_planner.vehicle.config import load_vehicle
    from tal_planner.offline.study.sweep import wkey
    veh = load_vehicle()
    L = ["## Entry loads (k = (1, 1, 1); soft in the thesis's problem)", "",
         "| case | entry peak sensed acceleration | Eq. 7.1 term 4 | phase 2 (OMS) | entry |", "|---|---|---|---|---|"]
    for p in pcts:
        for s in sites:
            r = recs.get((p, s, wkey((1.0, 1.0, 1.0))))
            if not r or r.get("status") != "solved" or not r.get("terms") or not r.get("phase_times"):
                continue
            g = math.sqrt(max(r["terms"][3], 0.0)) * veh.a_max / veh.g0
            pt = r["phase_times"]
            L.append(f"| {p} % {s} | {g:.2f} g | {r['terms'][3]:.3f} | {pt['oms'][1] - pt['oms'][0]:.0f} s | "
                     f"{pt['entry'][1] - pt['entry'][0]:.0f} s |")
    return L + [""]


DIFFERENCES = """## Where we differ from the thesis and why

Nothing here is tuned towards the thesis's numbers; the model decisions are in `docs/model.md`
and `tal_planner/data/vehicle.toml`.

* **Mass budget and the m1 split.** The thesis gives the total mass m0 at each failure point and
  the ET dry mass, not the orbiter inert mass or the OMS load. We use orbiter inert 110 000 kg and
  OMS propellant 10 830 kg (half the two-pod capacity, so that the ≥ 80 % OMS-dump rule can be met
  by the two OMS engines alone), and m1 = m0 − inert − ET dry − m_OMS. The available ME propellant,
  hence the reachable downrange, differs from the thesis's unknown budget: reachability verdicts
  (Spain at 0 % and 100 %) can differ, and we report ours rather than force theirs.
* **|e_nom|.** Eq. 5.1 divides the energy term by e_nom < 0, which flips its intent (maximising
  e(t1) collapses phase 2). We divide by |e_nom| and take e_nom as the energy of the 100 % state
  (the nominal end energy is not given). J1 therefore rewards a low-energy tank separation, the
  thesis's stated intent.
* **ME throttle floor.** T1 ≥ 67 % of maximum (SSME minimum power level). Without it the energy
  term makes the stack glide with the tank attached for ~1400 s (SPEC §7.1). The thesis has no
  floor; its phase-1 histories cannot be reproduced exactly.
* **Ascent aerodynamics inside their data; mated-stack limits.** The App. A fits are held at the
  edge of their Mach domain (0.6–5) and phase 1 keeps the nominal second stage's envelope
  (q ≤ 2.8 kPa, heating indicator ≤ 110 kW/m², q ≤ 100 Pa at tank separation). The thesis
  evaluates its quadratic Mach fits up to Mach 21; unclipped, an optimiser dives the tank back
  into the atmosphere and sheds energy through extrapolated drag (CD up to 5.4). Our phase 1 flies
  at 92–147 km past the 0 % start and drag removes 2–19 m/s.
* **Flights judged at the h_TAEM crossing, plans aimed 5 % inside the box.** Terms 5–7 compare the
  plan's end with the flight's h_TAEM crossing (not the state at the plan's end time); every plan
  aims at the TAEM box shrunk by 5 % of a half-width and is accepted only if its flight lands
  inside the real box (optimal plans end on the corner of the box they aim at). The sweep in
  docs/study was run with the acceptance wanting 2 % of a half-width (`planner.FLOWN_MARGIN`;
  a plan short of it is re-aimed against its flown drift). The thesis plans to the full box.
* **Entry loads are soft, as in the thesis.** a_max, Qdot_max and q_max appear only as
  normalisers of J3 and of Eq. 7.1, not as path constraints, and the integral J3 rewards a short
  entry: an optimiser may fly a short, hard entry (the table "Entry loads" above). The sweep of
  2026-12-16 reached, at 100 % → Senegal, a minimum with a ~590 s coast and a 200 s entry peaking
  near 8 g (term 4 ≈ 11); today's sweep reaches the 4.6 cost minimum, 4.2 g (SPEC §7.6: several
  local minima; which one a sweep reaches depends on the start). Hard entry load limits would
  rule the hard ones out; they change the thesis's problem and are not in this revision.
* **Peaks by maximisation; vanished phases.** Terms 1–4 are the interpolant's peaks found by
  maximisation; a phase of zero duration scores 0 (at 100 % phase 1 vanishes).
* **Rate-limited entry bank and smoothing.** Our entry bank angle is a state with a bounded rate
  (±5 °/s) pseudo-control, like the thesis's α. A free nodal bank angle chatters ±70° node to
  node and does not integrate (SPEC §7.2). This is the main reason our terms 5–7 are small: the
  plans are flyable as computed, whereas the thesis's own integrations miss the TAEM box by up to
  35 half-widths (its terms 6–7).
* **Integration method.** Our terms 5–7 integrate the plan with DOP853 (rtol = atol = 1e-10) and the
  plan's own LGL interpolant per segment, i.e. the control the collocation assumed. The thesis used
  variable-step RK4 with a cubic spline through the nodal controls; we report that too ("spline"
  columns). Controls are clipped at their bounds in every flight, as a vehicle would fly them.
* **Multi-segment mesh.** Each phase is a multi-segment LGL mesh (entry 12 segments of degree 8) with error-driven
  refinement when the integration misses, instead of one global polynomial per phase. Entry needs
  the resolution (SPEC §7.4).
* **IPOPT vs SNOPT.** We solve with IPOPT (interior point, exact Hessians from CasADi); the thesis
  used SNOPT (SQP). Local minima exist (SPEC §7.6); both solvers can land in different ones, and
  warm starts from neighbouring weights make our sweep follow one branch.
* **Elastic infeasibility verdict.** A case is *infeasible* only when an elastic version of the
  problem (TAEM box as penalised slacks) converges to a flyable point that still misses the real box
  (a miss of the 5 %-shrunk box is re-checked against the full box); the reason gives what the
  closest reachable point misses downrange (short/long, km) and crossrange (km). IPOPT's status string alone is never
  the verdict (SPEC §7.5). Infeasible cases are not re-solved for the other 12 weights (the
  constraints do not depend on k).
"""


def write_all(out: Path, pcts, sites, weights, perturbations, figures=True) -> dict:
    out = Path(out)
    recs, perts = load_cases(out, pcts, sites, weights)
    rows = results_rows(recs, perts)
    write_csv(out / "results.csv", rows)
    an = analyse(recs, perts, pcts, sites, weights)
    runs = json.loads((out / "runs.json").read_text()) if (out / "runs.json").exists() else []
    figs = []
    if figures:
        from tal_planner.offline.study.figures import make_figures
        try:
            figs = make_figures(out, recs, an, pcts, sites, weights)
        except Exception as exc:  # figures never cost the tables
            figs = [f"(figures failed: {type(exc).__name__}: {exc})"]
    write_json(out / "results.json", {
        "cases": list(recs.values()), "perturbations": list(perts.values()),
        "best": {f"{p}/{s}": (b["k"], b["total"]) if b else None for (p, s), b in an["best"].items()},
        "best_site": an["best_site"],
        "weights_vs_perturbation": {f"{p}/{s}": v for (p, s), v in an["compare"].items()},
        "runs": runs})
    (out / "report.md").write_text(render_report(out, recs, perts, an, pcts, sites, weights, perturbations,
                                                 runs, figs))
    counts = {s: sum(1 for r in recs.values() if r["status"] == s) for s in ("solved", "infeasible", "failed")}
    return {"counts": counts, "rows": len(rows), "figures": figs}
