"""Vehicle model: configuration, hand-checked spot values, mass budget."""
import csv
import math
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

from tal_planner.vehicle import dynamics as dyn
from tal_planner.vehicle import (MassBudget, aero_ascent, aero_entry, environment as env,
                                 load_vehicle, loads, propulsion)

SHARED = Path(__file__).resolve().parent / "data" / "thesis"  # copied from ../shared/thesis (data/README.md)


@pytest.fixture(scope="module")
def veh():
    return load_vehicle()


# ---- configuration -------------------------------------------------------------------

def test_every_entry_has_source_or_decision_and_unit(veh):
    assert len(veh.meta) > 50
    for name, m in veh.meta.items():
        assert (m.source or m.decision), name
        assert m.unit, name


def test_si_conversions(veh):
    assert veh.Re == 6378e3
    assert veh.et_dry_mass == pytest.approx(66000 * 0.45359237)
    assert veh.a_max == pytest.approx(2.5 * 9.80665)
    assert veh.taem_h == pytest.approx(24384.0)
    assert veh.taem_gamma == pytest.approx(math.radians(-5.0))
    assert veh.bounds["w3"].hi == pytest.approx(math.radians(5.0))
    assert veh.oms_phase_h_min == 60e3
    assert veh.scale_time == pytest.approx(806.8, abs=0.1)          # SPEC §1
    assert veh.v_circ == pytest.approx(7905.4, abs=0.5)


def test_taem_box_half_width(veh):
    # 59 statute miles = 94 951.3 m of arc on Re = 6378 km -> 0.853 deg
    assert math.degrees(veh.taem_box_half_width) == pytest.approx(0.853, abs=5e-4)
    assert veh.taem_box_half_width == pytest.approx(59 * 1609.344 / 6378e3)


def test_thrust_bounds_with_floor(veh):
    lo, hi = propulsion.me_thrust_bounds(veh)
    assert hi == pytest.approx(2 * 2.0e6)
    assert lo == pytest.approx(0.67 * 2 * 2.0e6)
    assert propulsion.oms_thrust_bounds(veh) == pytest.approx((0.0, 2 * 26689.0))
    assert propulsion.mass_flow(2.0e6, 455.15, 9.80665) == pytest.approx(2.0e6 / 4463.5, rel=1e-4)


def test_bounds_sensible(veh):
    b = veh.bounds
    for name, bd in b.items():
        assert bd.lo <= bd.hi, name
    assert b["gamma_entry_max"].hi == 0.0
    assert b["alpha_entry"].lo > math.radians(7.2)      # CL(entry) > 0 over the range
    # state boxes contain all five thesis states and all sites
    from tal_planner.vehicle.thesis_cases import THESIS_PCTS, thesis_state
    from tal_planner.vehicle.sites import load_sites
    for p in THESIS_PCTS:
        s = thesis_state(p, veh)
        assert b["h"].contains(s["h"]) and b["v"].contains(s["v"]) and b["gamma"].contains(s["gamma"])
        assert b["lat"].contains(s["phi"]) and b["lon"].contains(s["theta"]) and b["chi"].contains(s["chi"])
    for site in load_sites().values():
        assert b["lat"].contains(site.lat) and b["lon"].contains(site.lon)
    assert b["v"].contains(veh.taem_v) and b["h"].contains(veh.taem_h)


def test_missing_source_rejected(tmp_path):
    src = (Path(__file__).resolve().parents[1] / "tal_planner" / "data" / "vehicle.toml").read_text()
    bad = src.replace('source = "SPEC §2: Isp2 = 313 s"', "")
    assert bad != src
    p = tmp_path / "v.toml"
    p.write_text(bad)
    with pytest.raises(ValueError, match="source"):
        load_vehicle(p)


def test_config_frozen(veh):
    with pytest.raises(Exception):
        veh.S = 1.0


# ---- environment ------------------------------------------------------------------------

def test_density_at_scale_height(veh):
    assert env.density(7000.0, veh.rho0, veh.H) == pytest.approx(1.225 / math.e, rel=1e-12)
    assert env.density(0.0, veh.rho0, veh.H) == 1.225


def test_gravity_at_re(veh):
    assert env.gravity(veh.Re, veh.mu) == pytest.approx(3.986004418e14 / 6378e3 ** 2)
    assert env.gravity(veh.Re, veh.mu) == pytest.approx(9.7987, abs=1e-3)
    assert env.altitude(veh.Re + 5.0, veh.Re) == pytest.approx(5.0)


def test_energy_and_circular_speed(veh):
    r = veh.Re + 200e3
    vc = env.circular_speed(r, veh.mu)
    assert env.energy(r, vc, veh.mu) == pytest.approx(-veh.mu / (2 * r))   # circular orbit


# ---- aerodynamics -----------------------------------------------------------------------

def test_ascent_coefficient_by_hand(veh):
    a, M = math.radians(10.0), 4.0  # inside the fits' Mach domain (0.6-5)
    s, c = math.sin(a), math.cos(a)
    # CL, App. A.1 polynomial evaluated term by term
    cl = (10.27573018 - 2.510577161 * 4 + 0.2693040532 * 16
          + (3.40756328 + 0.2358657940 * 4 + 0.04273683824 * 16) * s
          + (-10.66992871 + 2.562677918 * 4 - 0.2777210471 * 16) * c)
    cd = (5.843066454 + 2.712861119 * 4 - 0.06602454483 * 16
          + (-0.2431101587 + 0.1959055632 * 4 - 0.012459511135 * 16) * s
          + (-5.740226972 - 2.593918270 * 4 + 0.07108121429 * 16) * c)
    CL, CD = aero_ascent.coefficients(a, M, veh)
    assert CL == pytest.approx(cl, rel=1e-12) and CD == pytest.approx(cd, rel=1e-12)
    assert aero_ascent.mach(745.0, veh.a_sound) == pytest.approx(2.0)


def test_ascent_fits_sane_over_alpha_range(veh):
    b = veh.bounds["alpha_ascent"]
    A = np.linspace(b.lo, b.hi, 31)
    for M in np.linspace(1, 25, 49):
        cl = np.array([aero_ascent.coefficients(a, M, veh)[0] for a in A])
        cd = np.array([aero_ascent.coefficients(a, M, veh)[1] for a in A])
        assert (cd > (0.5 if M >= 4 else 0.2)).all(), M
        assert (np.diff(cl) > 0).all(), M


def test_entry_coefficients_by_hand(veh):
    a = math.radians(40.0)
    CL, CD = aero_entry.coefficients(a, veh)
    assert CL == pytest.approx(-0.2070 + 1.6756 * a)
    assert CD == pytest.approx(0.0785 - 0.3529 * a + 2.0400 * a * a)
    CL2, CD2 = aero_entry.coefficients(a, veh, cl_scale=1.1, cd_scale=0.9)
    assert CL2 == pytest.approx(1.1 * CL) and CD2 == pytest.approx(0.9 * CD)
    b = veh.bounds["alpha_entry"]
    for x in np.linspace(b.lo, b.hi, 20):
        cl, cd = aero_entry.coefficients(x, veh)
        assert cl > 0 and cd > 0


# ---- loads ------------------------------------------------------------------------------

def test_heating_at_reference(veh):
    assert loads.heating_rate(veh.rho0, veh.v_circ, veh) == pytest.approx(veh.k_therm, rel=1e-12)
    # scaling laws: x4 density -> x2 ; x2 speed -> x 2^3.15
    assert loads.heating_rate(4 * veh.rho0, veh.v_circ, veh) == pytest.approx(2 * veh.k_therm)
    assert loads.heating_rate(veh.rho0, 2 * veh.v_circ, veh) == pytest.approx(2 ** 3.15 * veh.k_therm)


def test_lift_drag_forms_agree(veh):
    h, v, m, CL, CD = 60e3, 6000.0, 1.1e5, 0.8, 0.9
    rho = env.density(h, veh.rho0, veh.H)
    L1, D1 = loads.lift_drag(rho, v, CL, CD, veh.S, m)
    L2, D2 = loads.lift_drag_from_altitude(h, v, CL, CD, m, veh)
    assert L1 == pytest.approx(L2) and D1 == pytest.approx(D2)
    assert D1 / L1 == pytest.approx(CD / CL)           # D uses CD (thesis typo)
    assert loads.dynamic_pressure(1.0, 10.0) == 50.0
    assert L1 == pytest.approx(loads.dynamic_pressure(rho, v) * veh.S * CL / m)


def test_casadi_returns_float(veh):
    assert isinstance(env.density(1e4, veh.rho0, veh.H), float)
    assert isinstance(loads.heating_rate(1e-4, 7000.0, veh), float)
    x = ca.SX.sym("x")
    assert isinstance(env.density(x, veh.rho0, veh.H), ca.SX)


# ---- mass budget ------------------------------------------------------------------------

def _shared_masses():
    p = SHARED / "initial_conditions_7_5_to_7_9.csv"
    with p.open() as f:
        return {int(r["abort_pct"]): float(r["m0_kg"]) for r in csv.DictReader(f)}


def test_m1_nonnegative_at_all_thesis_cases(veh):
    mb = veh.mass_budget()
    m1 = {p: mb.split_abort_mass(m0)[0] for p, m0 in _shared_masses().items()}
    assert set(m1) == {0, 25, 50, 75, 100}
    assert all(v >= 0 for v in m1.values())
    # decreasing along the ascent; 100 % is a small MECO residual (< 5 % of the 0 % load
    # and < 30 s of two-engine burn)
    assert [m1[p] for p in (0, 25, 50, 75, 100)] == sorted(m1.values(), reverse=True)
    assert m1[100] < 0.05 * m1[0]
    assert m1[100] / propulsion.me_mass_flow_max(veh) < 30.0
    # below the ET's usable propellant (~719 t at lift-off)
    assert m1[0] < 7.2e5


def test_mass_budget_relations(veh):
    mb = MassBudget(orbiter_inert=100.0, et_dry=30.0, oms_load=10.0)
    assert mb.split_abort_mass(200.0) == (60.0, 10.0)
    assert mb.total_ascent(60.0, 10.0) == 200.0
    assert mb.post_separation(5.0, 7.0) == 107.0
    assert mb.oms_end_window() == pytest.approx((100.0, 102.0))
    with pytest.raises(ValueError):
        mb.split_abort_mass(130.0)
    real = veh.mass_budget()
    assert real.m_veh == veh.orbiter_inert_mass
    # 80 % rule is achievable within the phase durations with two OMS engines
    burn = veh.oms_burn_fraction_min * veh.oms_load / propulsion.oms_mass_flow_max(veh)
    assert burn < veh.bounds["duration_ascent"].hi + veh.bounds["duration_oms"].hi
    assert burn < 11 * 60   # SPEC §7.1: phases 1+2 last ~11 min
    # phase-1 duration bound covers the 0 % load at the throttle floor
    m1_0 = real.split_abort_mass(676000.0)[0]
    assert m1_0 / (0.67 * propulsion.me_mass_flow_max(veh)) < veh.bounds["duration_ascent"].hi


def test_earth_phase2_floor_is_where_the_omitted_air_is_negligible():
    """Phase 2 has no air in the planning models, so the `earth` floor must sit where the
    orbiter's lift and drag are negligible: <= 1.6 % g at the top entry speed of the plans
    (7.4 km/s), the inert mass and the highest entry alpha (the most air any coast attitude
    feels). At the thesis's 60 km (kept for the study) it is 2 g: the artefact the floor removes."""
    earth = load_vehicle(model="earth")
    assert load_vehicle().phase2_h_min == load_vehicle().oms_phase_h_min == 60e3  # the thesis model: Eq. 4.1

    def omitted_g(h):
        x = dict(r=earth.Re + h, theta=0.0, phi=0.0, v=7400.0, gamma=0.0, chi=0.0,
                 m=earth.orbiter_inert_mass, alpha=earth.bounds["alpha_entry"].hi, sigma=0.0)
        a = dyn.entry_aero(x, earth)
        return math.hypot(float(a["L"]), float(a["D"])) / earth.g0

    assert omitted_g(earth.phase2_h_min) <= 0.016
    assert omitted_g(earth.oms_phase_h_min) > 1.0


# U.S. Standard Atmosphere 1976 (NOAA-S/T 76-1562), Table I: density [kg/m^3] at geometric altitude
US76_PUBLISHED = [(0.0, 1.2250), (10e3, 4.1351e-1), (20e3, 8.8910e-2), (30e3, 1.8410e-2), (50e3, 1.0269e-3),
                  (70e3, 8.2829e-5), (86e3, 6.958e-6), (100e3, 5.604e-7), (150e3, 2.076e-9), (300e3, 1.916e-11)]


@pytest.mark.parametrize("h,rho", US76_PUBLISHED)
def test_earth_model_air_is_the_published_us76_and_the_thesis_air_the_exponential(h, rho):
    earth, thesis = load_vehicle(model="earth"), load_vehicle()
    assert env.air_density(h, earth) == pytest.approx(rho, rel=5e-3)
    assert env.air_density(h, thesis) == pytest.approx(1.225 * math.exp(-h / 7000.0), rel=1e-12)
    assert float(dyn.entry_aero(dict(r=earth.Re + h, v=7000.0, m=1e5, alpha=0.7), earth)["rho"]) == \
        pytest.approx(rho, rel=5e-3)  # what the equations fly


def test_us76_beyond_its_table_keeps_falling_with_height():
    """Outside its grid a casadi B-spline reads 0 (rho = 1 kg/m^3 at 320 km): the density
    continues the end segments' exponentials instead, smooth enough for an integrator."""
    lo, hi, _ = env.US76_GRID_M
    r = [env.density_us76(h) for h in (lo - 20e3, lo - 1e3, lo, hi, hi + 20e3, hi + 700e3)]
    assert r[0] > r[1] > r[2] > r[3] > r[4] > r[5] > 0.0 and r[4] < 2e-11
    x = ca.SX.sym("h")
    d = ca.Function("d", [x], [ca.jacobian(ca.log(env.density_us76(x)), x)])
    assert float(d(hi + 1.0)) == pytest.approx(float(d(hi - 1.0)), rel=0.05)  # no kink at the end
