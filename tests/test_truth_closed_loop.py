"""The truth world in the closed loop (sim_vehicle/closed_loop.py, world="truth").

Cross-check of the two worlds through the whole loop: with every dispersion off, no J2, no
winds, the planner's sphere and atmosphere (`TruthConfig.planner_equivalent`: the thesis's
exponential; US76 for the earth model, from the truth's own table), a
closed-loop flight (failure at 200 s, the failure plan to Senegal, bridge, ascent and OMS phases
on the plan, the glide under guidance to h_TAEM) flown in the truth world crosses h_TAEM at
the same state as the same flight in the planner's own model ("model" world): in the thesis
model with omega = 0, and in the earth model with the truth's Earth rotating at omega. The plan
is the same one in both worlds (a port that answers with it), so what is compared is the plant,
the state conversions, the navigator's reading and the judge.

Tolerance: 0.01 s, 5 m (earth: 3 km, TOL_POS_EARTH_M says why), 0.01 m/s, 0.001 deg at the
crossing. The model world integrates the glide to rtol 1e-7 and the
guidance re-computes its commands from each world's state every cycle, so the two flights
drift apart by the planner plant's tolerance amplified by the loop, not by round-off.

Then `tal-montecarlo --world truth` end to end on four flights (one site, held latency, no
re-plans, so it is small), with its report and rows.
"""
from __future__ import annotations

import json
import math

import numpy as np
import pytest

from sim_vehicle.closed_loop import ClosedLoop, Dispersion, PlannerPort
from sim_vehicle.truth import OMEGA_EARTH, Dispersions, TruthConfig
from sim_vehicle.truth.atmosphere import AtmosphereChoice
from tal_planner.onboard.guidance import GuidanceConfig
from tal_planner.vehicle.config import load_vehicle

T_FAIL = 200.0
TOL = {"t_s": 0.01, "pos_m": 5.0, "v_mps": 0.01, "gamma_deg": 0.001}
# the earth model's air is US76 in both worlds, from two tables (the planner's pyatmos B-spline,
# the truth's ambiance below 81 km) that differ by up to 1.1e-4; over the 1400 s from the
# failure to TAEM that moves the crossing along the track (measured 1.7 km, 0.02 box
# half-widths) while its time, speed and angle still agree to the thesis tolerances
TOL_POS_EARTH_M = 3000.0


class _Fixed(PlannerPort):
    """Answers every request with the same plan."""

    def __init__(self, phases):
        self.phases, self.res = phases, None

    def request(self, kind, state, t, site_id=None):
        self.res = {"phases": self.phases, "site_id": "senegal", "wall_s": 0.0, "reason": "fixed"}

    def result(self, block=False):
        r, self.res = self.res, None
        return r


_PLANS = {}


def _plan(model):
    if model not in _PLANS:
        from tal_planner.onboard.planner import AbortPlanner
        from tal_planner.onboard.propagate import nominal
        from tal_planner.vehicle.sites import get_site
        pl = AbortPlanner(load_vehicle(model=model))
        o = pl.plan(nominal(model).state_at(T_FAIL), get_site("senegal"), spline_score=False)
        assert o.feasible, o.reason
        _PLANS[model] = (pl.veh, dict(o.solution.phases))
    return _PLANS[model]


def _fly(veh, phases, world, omega):
    kw = {}
    if world == "truth":
        air = AtmosphereChoice("us76") if veh.model == "earth" else None  # the earth model's air is US76
        kw = dict(truth_dispersions=Dispersions.nominal(),
                  truth_config=TruthConfig.planner_equivalent(omega=omega, atmosphere=air))
    loop = ClosedLoop(veh, _Fixed(phases), Dispersion(), latency="held", replan_period_s=0.0,
                      gcfg=GuidanceConfig(), world=world, **kw)
    res = loop.run(T_FAIL)
    assert res.report["reached"], res.report
    t, x = res.entry_track()
    return float(t[-1]), x[-1], res.report


def _compare(model, omega):
    veh, phases = _plan(model)
    tm, xm, rm = _fly(veh, phases, "model", omega)
    tt, xt, rt = _fly(veh, phases, "truth", omega)
    d = {"t_s": abs(tt - tm),
         "pos_m": veh.Re * math.hypot((xt[1] - xm[1]) * math.cos(xm[2]), xt[2] - xm[2]),
         "v_mps": abs(xt[3] - xm[3]), "gamma_deg": math.degrees(abs(xt[4] - xm[4]))}
    assert rt["world"] == "truth" and rm["world"] == "model"
    # the judge's numbers agree as well (truth: read from the true state over the sphere)
    assert rt["v_err_mps"] == pytest.approx(rm["v_err_mps"], abs=TOL["v_mps"])
    assert rt["lon_err_half_widths"] == pytest.approx(rm["lon_err_half_widths"], abs=0.01)
    return d


@pytest.mark.parametrize("model,omega", [("thesis", 0.0), ("earth", OMEGA_EARTH)])
def test_truth_and_model_worlds_land_at_the_same_taem_state(model, omega):
    veh = load_vehicle(model=model)
    assert veh.omega == omega  # the truth's Earth turns as the planner's does
    d = _compare(model, omega)
    for k, tol in dict(TOL, **({"pos_m": TOL_POS_EARTH_M} if model == "earth" else {})).items():
        assert d[k] <= tol, (model, d)


def test_cross_check_sees_a_rotation_mismatch():
    """The comparison can fail: the earth-model plan's OMS phase flown in a truth world that does
    not rotate ends tens of km from where the rotating one takes it (Coriolis ~ 1 m/s^2 at
    7 km/s over the phase's minutes). Flown on the plan's own controls over its own duration:
    a whole closed-loop flight in the wrong world never finds its way to h_TAEM."""
    from sim_vehicle.truth_plant import TruthPlant
    veh, phases = _plan("earth")
    oms = phases["oms"]
    assert oms.tf - oms.t0 > 120.0
    ends = []
    for omega in (OMEGA_EARTH, 0.0):
        plant = TruthPlant(veh, Dispersions.nominal(), model="earth",
                           config=TruthConfig.planner_equivalent(omega=omega))
        arc = plant.fly_plan_phase(oms, oms.x[0], oms.t0, oms.tf)
        ends.append(arc.x[-1])
    a, b = ends
    assert veh.Re * math.hypot((a[1] - b[1]) * math.cos(a[2]), a[2] - b[2]) > 10e3


def test_montecarlo_truth_world_end_to_end(tmp_path, capsys):
    from tal_planner.offline import montecarlo as MC
    out = tmp_path / "mc"
    rc = MC.main(["--world", "truth", "--model", "earth", "--n", "4", "--seed", "3", "--sites", "dakar",
                  "--latency", "held", "--replan-period", "0", "--readiness-period", "0", "--workers", "2",
                  "--out", str(out)])
    assert rc == 0
    err = capsys.readouterr().err
    assert "[4/4]" in err and "ETA" in err and "CPU per flight: median" in err
    rows = [json.loads(ln) for ln in (out / "flights.jsonl").read_text().splitlines()]
    assert len(rows) == 4 and all(r["spec"]["world"] == "truth" for r in rows)
    assert all(r["report"].get("world") == "truth" and "error" not in r["report"] for r in rows), rows
    assert len({r["dispersions"]["drho_mean_40_70km"] for r in rows}) == 4  # a draw per flight
    rep = (out / "report.md").read_text()
    k = sum(r["status"] == "inside" for r in rows)
    assert rep.startswith(f"inside {k}/4 (")
    assert "Clopper-Pearson" in rep and "## CPU per flight" in rep and "## Sensitivity per dispersion" in rep
    assert np.isfinite(json.loads(json.dumps(rows[0]["cpu_s"])))
