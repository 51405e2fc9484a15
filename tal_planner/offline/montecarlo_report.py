"""The Monte Carlo's verdicts and outputs (`tal-montecarlo`, `offline.montecarlo`): one cause
per flight (`miss_cause`), how much of the TAEM tolerance a crossing used (`taem_use`), the
binomial bounds (one-sided Clopper-Pearson lower bounds, the Wilson interval), and what a run
writes: results.csv (one row per flight), report.md (K/N inside with the bounds, misses by cause,
CPU per flight, the crossings, a table by failure time, the misses, sensitivity per dispersion)
and the figures.
"""
from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np

__all__ = ["miss_cause", "taem_use", "wilson", "clopper_pearson_lower", "CSV_FIELDS", "sensitivity", "write_outputs"]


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


def taem_use(rep: dict) -> float:
    """How much of the TAEM tolerance a crossing used: the largest of |lon|, |lat| (box
    half-widths), |dv| / 15 m/s and |dgamma| / 1 deg (> 1: outside; inf: no crossing)."""
    from tal_planner.onboard.taem import GAMMA_TOL, V_TOL
    if not rep.get("reached", False) or "v_err_mps" not in rep:
        return math.inf
    return max(abs(rep["lon_err_half_widths"]), abs(rep["lat_err_half_widths"]), abs(rep["v_err_mps"]) / V_TOL,
               abs(math.radians(rep["gamma_err_deg"])) / GAMMA_TOL)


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
    """results.csv, report.md and (figures) the figures of a run's flight records; returns the
    summary (K/N inside, the bounds, causes, CPU, sensitivity)."""
    rows = _rows(recs)
    fields = CSV_FIELDS + sorted({k for r in rows for k in r if k.startswith("d_")})
    with open(out / "results.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=fields, extrasaction="ignore")
        w.writeheader()
        w.writerows(rows)
    summary = summarize(rows)
    lines = _head_lines(rows, summary, run) + _cpu_lines(rows)
    summary["sensitivity"] = sensitivity(rows) if len(rows) >= 3 else []
    if rows:
        lines += _crossing_lines(rows) + _table_lines(rows) + _miss_lines(rows) + _sensitivity_lines(summary["sensitivity"])
    if figures and rows:
        lines += _figures(out, recs, rows, summary["sensitivity"]), ""
    (out / "report.md").write_text("\n".join(lines) + "\n")
    return summary


def _arr(rows, key, f=float) -> np.ndarray:
    """The finite values of a numeric column."""
    return np.array([v for v in (f(r[key]) for r in rows if r[key] != "") if np.isfinite(v)])


def summarize(rows) -> dict:
    """K/N inside with the one-sided 90 %/95 % Clopper-Pearson lower bounds, over all flights and
    over those given a TAL plan, misses by cause, the Wilson interval, CPU per flight and the
    median distance from the box centre."""
    n, k = len(rows), sum(r["inside"] for r in rows)
    causes: dict[str, int] = {}
    for r in rows:
        if not r["inside"]:
            causes[r["cause"]] = causes.get(r["cause"], 0) + 1
    cpu, cd = _arr(rows, "cpu_s"), _arr(rows, "centre_dist_half_widths")
    # the product's claim when it offers a TAL: flights whose every site was a verdict of
    # infeasibility (no TAL exists from that state) are not TAL flights
    n_tal = n - causes.get("no TAL site reachable", 0)
    return {"n": n, "inside": k, "lower90": clopper_pearson_lower(k, n, 0.90),
            "lower95": clopper_pearson_lower(k, n, 0.95), "causes": causes,
            "n_tal": n_tal, "tal_lower90": clopper_pearson_lower(k, n_tal, 0.90),
            "tal_lower95": clopper_pearson_lower(k, n_tal, 0.95), "ci": wilson(k, n),
            "cpu_median_s": float(np.median(cpu)) if cpu.size else math.nan,
            "cpu_p95_s": float(np.percentile(cpu, 95)) if cpu.size else math.nan,
            "cpu_max_s": float(cpu.max()) if cpu.size else math.nan,
            "centre_dist_median": float(np.median(cd)) if cd.size else math.nan}


def _head_lines(rows, s: dict, run: dict) -> list[str]:
    """The first lines (K/N and the bounds, causes, given a TAL plan, the press) and the run."""
    n, k, causes, n_tal = s["n"], s["inside"], s["causes"], s["n_tal"]
    worlds = sorted({r["world"] for r in rows}) or ["?"]
    models = sorted({r["model"] for r in rows}) or ["?"]
    lines = [f"inside {k}/{n} ({100.0 * k / max(n, 1):.1f} %); one-sided lower confidence bounds (Clopper-Pearson): "
             f"{100 * s['lower90']:.2f} % (90 %), {100 * s['lower95']:.2f} % (95 %)",
             "misses by cause: " + (", ".join(f"{c} {v}" for c, v in sorted(causes.items(), key=lambda t: -t[1]))
                                    or "none"),
             f"given a TAL plan (flights with no TAL site reachable left out): inside {k}/{n_tal}; lower bounds "
             f"{100 * s['tal_lower90']:.2f} % (90 %), {100 * s['tal_lower95']:.2f} % (95 %)", *_press_lines(rows), "",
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
    return lines


def _cpu_lines(rows) -> list[str]:
    """CPU per flight, planning included, with its parts."""
    cpu, plan, ready = _arr(rows, "cpu_s"), _arr(rows, "plan_cpu_s"), _arr(rows, "readiness_cpu_s")
    lines: list[str] = []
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
    return lines


def _crossing_lines(rows) -> list[str]:
    """|dv|, |dgamma|, the distance from the box centre and the box margin at the crossings."""
    cd = _arr(rows, "centre_dist_half_widths")
    dv = np.array([abs(float(r["v_err_mps"])) for r in rows if r["v_err_mps"] != ""])
    dg = np.array([abs(float(r["gamma_err_deg"])) for r in rows if r["gamma_err_deg"] != ""])
    mg = np.array([float(r["box_margin_half_widths"]) for r in rows if r["box_margin_half_widths"] != ""])
    if not dv.size:
        return []
    return ["## At the crossing", "", "| quantity | median | 95th pct | worst |", "|---|---|---|---|",
            f"| abs dv [m/s] | {np.median(dv):.2f} | {np.percentile(dv, 95):.2f} | {dv.max():.2f} |",
          f"| abs dgamma [deg] | {np.median(dg):.3f} | {np.percentile(dg, 95):.3f} | {dg.max():.3f} |",
          f"| distance from the box centre [half-widths] | {np.median(cd):.3f} | {np.percentile(cd, 95):.3f} | "
          f"{cd.max():.3f} |",
          f"| box margin [half-widths] | {np.median(mg):.3f} | {np.percentile(mg, 5):.3f} (5th) | "
          f"{mg.min():.3f} |", ""]


def _table_lines(rows) -> list[str]:
    """Flights, inside and no-TAL refusals by failure time (finer at the end of the TAL windows),
    and by the site chosen."""
    edges = [0.0, 100.0, 200.0, 300.0, 340.0, 360.0, 365.0, 370.0, 375.0, 380.0, 390.0]
    lines = ["| failure time [s] | flights | inside | no TAL site reachable |", "|---|---|---|---|"]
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
    return lines


def _miss_lines(rows) -> list[str]:
    """One table row per miss."""
    bad = [r for r in rows if not r["inside"]]
    if not bad:
        return []
    return (["## Misses", "", "| flight | t_fail [s] | site | cause | taem_use | detail |", "|---|---|---|---|---|---|"]
            + [f"| {r['key']} | {r['t_fail']:.1f} | {r['site_id']} | {r['cause']} | {_fmt(r['taem_use'], 2)} | "
               f"{str(r['miss']).replace('|', chr(92) + '|')} |" for r in bad] + [""])


def _sensitivity_lines(sens: list[dict]) -> list[str]:
    """The sensitivity table (`sensitivity`)."""
    if not sens:
        return []
    lines = ["## Sensitivity per dispersion", "",
              "Spearman rank correlation of each input with taem_use (the largest of |lon|, |lat| in half-widths, "
              "|dv|/15 m/s, |dgamma|/1 deg; > 1 = miss) over all flights, and where each miss's input lies among "
              "all flights (percentile; misses sharing an input cluster near 0 or 100).", "",
              "| input | Spearman rho | p-value | misses' percentiles |", "|---|---|---|---|"]
    lines += [f"| {d['input']} | {d['spearman']:+.3f} | {d['p_value']:.3g} | "
              f"{', '.join(f'{p:.0f}' for p in d['miss_percentiles']) or '-'} |" for d in sens]
    lines.append("")
    return lines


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
