"""tal-montecarlo: dispersions per flight independent of N, outputs (results.csv with
`inside`, report.md's first line and misses by cause), resume after an interruption, the Dask
executor, and one real closed-loop flight through the Monte Carlo's flight task.

The plumbing tests use a stand-in flight task (module-level: it pickles into the process pool
and the Dask worker) that writes a record in milliseconds; the real flight is one."""
from __future__ import annotations

import csv
import json
import os
from pathlib import Path

import numpy as np
import pytest

from tal_planner.offline import montecarlo as MC


def fake_flight(spec, out_dir, sites, replan_period_s, latency, figure, plan_lead_s, readiness_period_s,
                ascent_replan_period_s, entry_replan_when):
    """Stand-in for run_flight: inside when CL x CD > 1; appends its key to calls.txt."""
    with open(Path(out_dir) / "calls.txt", "a") as fh:
        fh.write(spec["key"] + "\n")
    inside = spec["cl_scale"] * spec["cd_scale"] > 1.0
    rep = {"site_id": "senegal", "inside": inside, "inside_box": inside, "reached": True,
           "v_err_mps": 1.0 if inside else 30.0, "gamma_err_deg": 0.1, "lon_err_half_widths": 0.2,
           "lat_err_half_widths": -0.1, "box_margin_half_widths": 0.8 if inside else -0.2,
           "miss": "" if inside else "outside the box"}
    rec = {"spec": spec, "report": rep, "status": "inside" if inside else "miss", "cause": MC.miss_cause(rep),
           "wall_s": 0.01, "cpu_s": 1.0 + spec["i"] * 0.1, "plan_cpu_s": 0.5, "readiness_cpu_s": 0.0,
           "pid": os.getpid(), "plans": [], "track": [[-20.0, 10.0], [-17.4, 14.7]],
           "dispersions": {"cl_scale": spec["cl_scale"], "cd_scale": spec["cd_scale"]}}
    return rec


def _rows(out):
    with open(out / "results.csv") as fh:
        return list(csv.DictReader(fh))


def test_sampling_is_per_flight_and_in_range():
    a = [MC.sample_flight(1, i) for i in range(5)]
    b = [MC.sample_flight(1, i) for i in range(3)]
    assert a[:3] == b  # flight i does not depend on N
    assert MC.sample_flight(2, 0) != a[0]
    many = [MC.sample_flight(1, i) for i in range(300)]
    for k, lo, hi in (("t_fail", 0, 387), ("cl_scale", 0.9, 1.1), ("cd_scale", 0.9, 1.1), ("rho_scale", 0.85, 1.15)):
        v = [s[k] for s in many]
        assert lo <= min(v) and max(v) <= hi and max(v) - min(v) > 0.8 * (hi - lo), k
    assert {s["engine"] for s in many} == {1, 2, 3}


def test_clopper_pearson_lower_bounds():
    """Known answers: 0 misses in n gives (1 - c)^(1/n); the issue's 3-sigma counts at 90 %:
    852 flights none out, 1440 with one, 1970 with two all reach 99.73 %."""
    assert MC.clopper_pearson_lower(100, 100, 0.95) == pytest.approx(0.05 ** (1 / 100), rel=1e-9)
    assert MC.clopper_pearson_lower(10, 10, 0.90) == pytest.approx(0.1 ** (1 / 10), rel=1e-9)
    for n, miss in ((852, 0), (1440, 1), (1970, 2)):
        assert MC.clopper_pearson_lower(n - miss, n, 0.90) >= 0.9973 - 2e-5, (n, miss)
    assert MC.clopper_pearson_lower(1960, 1970, 0.90) < 0.9973
    assert MC.clopper_pearson_lower(99, 100, 0.95) == pytest.approx(0.95344, abs=1e-4)
    assert MC.clopper_pearson_lower(0, 5, 0.9) == 0.0


def test_wilson_interval():
    lo, hi = MC.wilson(198, 200)
    assert lo == pytest.approx(0.9643, abs=1e-3) and hi == pytest.approx(0.9973, abs=1e-3)
    assert MC.wilson(0, 10)[0] == 0.0 and MC.wilson(10, 10)[1] == pytest.approx(1.0)


def test_outputs_and_resume(tmp_path):
    out = tmp_path / "mc"
    s = MC.run_montecarlo(out, 12, seed=4, workers=2, quiet=True, figures=True, flight_fn=fake_flight)
    rows = _rows(out)
    assert len(rows) == 12 and {"inside", "cause", "t_fail", "cpu_s", "d_cl_scale"} <= set(rows[0])
    k = sum(r["inside"] == "True" for r in rows)
    rep = (out / "report.md").read_text()
    first = rep.splitlines()[0]
    lo90 = MC.clopper_pearson_lower(k, 12, 0.90)
    assert first.startswith(f"inside {k}/12 (") and f"{100 * lo90:.2f} % (90 %)" in first, first
    assert 0 < k < 12  # the stand-in misses some: misses by cause are listed
    assert "outside the box" in rep.splitlines()[1]
    cpu = sorted(1.0 + i * 0.1 for i in range(12))
    assert s["cpu_median_s"] == pytest.approx(float(np.median(cpu)))
    assert f"| whole flight [s] | {np.median(cpu):.2f} |" in rep
    # the stand-in's verdict is CL x CD > 1: both inputs rank with the misses, CL first or CD first
    sens = {d["input"]: d for d in s["sensitivity"]}
    assert sens["d_cl_scale"]["spearman"] < 0 and sens["d_cd_scale"]["spearman"] < 0
    for f in ("miss_histogram.png", "taem_scatter.png", "ground_tracks.png", "sensitivity.png"):
        assert (out / "figures" / f).stat().st_size > 1000
    # an interrupted run: two flights never finished (their rows gone, the last one cut short);
    # the resume flies those two only
    lines = (out / "flights.jsonl").read_text().splitlines()
    keep = [ln for ln in lines if json.loads(ln)["spec"]["key"] not in ("f00003", "f00007")]
    cut = next(ln for ln in lines if json.loads(ln)["spec"]["key"] == "f00007")
    (out / "flights.jsonl").write_text("\n".join(keep) + "\n" + cut[: len(cut) // 2])
    (out / "calls.txt").unlink()
    s = MC.run_montecarlo(out, 12, seed=4, workers=2, quiet=True, figures=False, flight_fn=fake_flight)
    assert sorted((out / "calls.txt").read_text().split()) == ["f00003", "f00007"]
    assert s["resumed"] == 10 and len(_rows(out)) == 12


def test_dask_executor(tmp_path):
    from dask import distributed
    out = tmp_path / "mc_dask"
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=False, protocol="tcp",
                                  dashboard_address=None) as cluster:
        addr = cluster.scheduler_address.replace("tcp://", "")
        s = MC.run_montecarlo(out, 3, seed=1, executor=f"dask://{addr}", quiet=True, figures=False,
                              flight_fn=fake_flight)
    assert not s["errors"] and len(_rows(out)) == 3
    rec = json.loads((out / "flights.jsonl").read_text().splitlines()[0])
    assert rec["pid"] == os.getpid()  # flown by the in-process Dask worker, not a local pool


def test_one_real_flight(tmp_path):
    """The real flight task: a dispersed flight (sample 0 of seed 1: failure at 270.5 s, CL x1.029,
    CD x0.964, density x0.879, navigation error) through the closed loop, with its figure; the
    record carries the dispersions, the verdict at the crossing and the plans. (~60-200 s: one
    AbortPlanner build, one cold plan, one guided glide.)"""
    spec = MC.sample_flight(1, 0)
    rec = MC.run_flight(spec, str(tmp_path), sites=("senegal",), replan_period_s=0.0, latency="held", figure=True)
    rep = rec["report"]
    assert "error" not in rep, rep
    assert rep["reached"] and rec["status"] in ("inside", "miss") and rec["plans"][0]["adopted"]
    assert rep["inside"], rep
    assert (tmp_path / "flights" / "f00000.png").stat().st_size > 1000
    assert rec["cpu_s"] > 0 and rec["plan_cpu_s"] > 0
    # the powered ascent is re-planned every ASCENT_REPLAN_PERIOD_S from the failure
    asc = [p for p in rec["plans"] if p["kind"] == "abort"]
    assert len(asc) >= 2, asc
    assert asc[1]["t_request"] - spec["t_fail"] == pytest.approx(MC.ASCENT_REPLAN_PERIOD_S, abs=1e-6)


def test_ascent_replan_times():
    t = MC.ascent_replan_times(60.0)
    assert t[:3] == (60.0, 120.0, 180.0) and t[-1] < MC.ASCENT_REPLAN_MAX_S <= t[-1] + 60.0
    assert MC.ascent_replan_times(0.0) == ()


def test_cli_refuses_a_bad_ascent_replan_period(capsys):
    with pytest.raises(SystemExit) as e:
        MC.main(["--ascent-replan-period", "5", "--n", "1"])
    assert e.value.code == 2 and "--ascent-replan-period" in capsys.readouterr().err


def test_report_says_what_the_no_tal_flights_press_to(tmp_path):
    """Flights with no TAL site reachable carry the press to the nominal cut-off
    (closed_loop._press_to_meco): results.csv says reached or not and the cut-off apsides, the
    report counts them and gives the apsides' range, never as a success."""
    from sim_vehicle.closed_loop import NO_SITE_REACHABLE
    recs = []
    for i, press in enumerate([None, {"reached": True, "apogee_m": 120e3, "perigee_m": -250e3},
                               {"reached": True, "apogee_m": 95e3, "perigee_m": -310e3},
                               {"reached": False, "apogee_m": 60e3, "perigee_m": -2000e3}]):
        spec = MC.sample_flight(7, i, "truth", "earth")
        rep = ({"site_id": "banjul", "inside": True, "inside_box": True, "reached": True, "lon_err_half_widths": 0.1,
                "lat_err_half_widths": 0.1, "v_err_mps": 1.0, "gamma_err_deg": 0.1, "box_margin_half_widths": 0.9}
               if press is None else
               {"inside": False, "no_plan": True, "miss": "no abort plan: " + NO_SITE_REACHABLE,
                "press_to_meco": dict(press, meco="cutoff" if press["reached"] else "depletion")})
        recs.append({"spec": spec, "report": rep, "status": "inside" if press is None else "miss",
                     "cause": MC.miss_cause(rep), "wall_s": 1.0, "cpu_s": 1.0, "plan_cpu_s": 0.5, "readiness_cpu_s": 0.0})
    run = {"command": "test", "code_version": "x", "executor": "local", "started": "now", "wall_time_s": 1.0,
           "resumed": 0, "sites": ["banjul"]}
    s = MC.write_outputs(tmp_path, recs, run, figures=False)
    rows = _rows(tmp_path)
    assert [r["press_to_meco"] for r in rows] == ["", "True", "True", "False"]
    assert [r["press_apogee_km"] for r in rows][1:] == ["120.0", "95.0", "60.0"]
    rep = (tmp_path / "report.md").read_text()
    assert "no TAL site reachable: 3 flight(s); pressed on two engines to the nominal cut-off energy: 2 reached it" in rep
    assert "apogee 95-120 km, perigee -310--250 km" in rep
    assert s["inside"] == 1 and s["n_tal"] == 1  # the press is no success
