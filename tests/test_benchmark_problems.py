"""Published benchmarks with known optima: the Goddard rocket with a singular arc (three phases),
the brachistochrone (the cycloid) and the Bryson-Denham problem (a state-constraint boundary arc)."""

import math

import casadi as ca
import numpy as np
import pytest

from tal_planner.ocp.mesh import Mesh, estimate_errors
from tal_planner.ocp import Event, PathConstraint, Phase, Problem
from tal_planner.ocp.transcription import Guess, Transcription

# Betts (2010) constants, English units: lbf, ft, s, slug.
TM = 193.044  # max thrust, lbf (= 2 m0 g)
G = 32.174  # ft/s^2
SIGMA = 5.49153484923381010e-05  # drag coefficient, lbf s^2/ft^2
C = 1580.9425279876559  # exhaust velocity, ft/s
H0 = 23800.0  # density scale height, ft
M0, MF = 3.0, 1.0  # slug
STATES = ["h", "v", "m"]


def _drag(x):
    return SIGMA * x["v"] ** 2 * ca.exp(-x["h"] / H0)


def _rocket(thrust):
    """Dynamics with thrust = callable(node) -> lbf."""
    def f(n):
        T = thrust(n)
        return {"h": n.x["v"], "v": (T - _drag(n.x)) / n.x["m"] - G, "m": -T / C}
    return f


def goddard_problem() -> Problem:
    common = dict(
        states=STATES,
        state_bounds={"h": (0.0, 20000.0), "v": (0.0, 10000.0), "m": (MF, M0)},
        scales={"h": 1e4, "v": 1e3, "m": 1.0, "T": 100.0},
        duration_bounds=(0.0, 100.0),
    )
    boost = Phase("boost", controls=[], dynamics=_rocket(lambda n: TM), **common)
    singular = Phase(
        "singular", controls=["T"], dynamics=_rocket(lambda n: n.u["T"]),
        control_bounds={"T": (0.0, TM)},
        path=[PathConstraint("switching", lambda n: n.x["m"] * G - (1 + n.x["v"] / C) * _drag(n.x),
                             0.0, 0.0, scale=100.0)],
        **common,
    )
    coast = Phase("coast", controls=[], dynamics=_rocket(lambda n: 0.0), **common)
    scale = common["scales"]
    events = [Event(f"start.{s}", (lambda b, s=s: b.initial("boost")[s]), v, v, scale[s])
              for s, v in (("h", 0.0), ("v", 0.0), ("m", M0))]
    for a, b in (("boost", "singular"), ("singular", "coast")):
        events += [Event(f"link.{a}.{b}.{s}", (lambda bd, a=a, b=b, s=s: bd.initial(b)[s] - bd.final(a)[s]),
                         0.0, 0.0, scale[s]) for s in STATES]
    events.append(Event("final.m", lambda b: b.final("coast")["m"], MF, MF))
    return Problem([boost, singular, coast], events,
                   mayer={"altitude": lambda b: -b.final("coast")["h"] / 1e4}, time_unit=10.0)


def goddard_guess() -> Guess:
    data = {}
    for k, name in enumerate(["boost", "singular", "coast"]):
        t = np.array([15.0 * k, 15.0 * (k + 1)])
        X = np.array([[6000.0 * k, 500.0, 3 - 2 / 3 * k], [6000.0 * (k + 1), 500.0, 3 - 2 / 3 * (k + 1)]])
        U = np.full((2, 1), TM / 2) if name == "singular" else None
        data[name] = (t, X, U)
    return Guess.from_arrays(data)


@pytest.fixture(scope="module")
def goddard():
    pr = goddard_problem()
    meshes = {"boost": Mesh.uniform(1, 10), "singular": Mesh.uniform(2, 10), "coast": Mesh.uniform(1, 10)}
    tr = Transcription(pr, meshes, defects="integral")
    return pr, tr, tr.solve(guess=goddard_guess())


def test_goddard_matches_betts(goddard):
    """Goddard rocket, bang-singular-bang in three phases.

    Published optimum h_f = 18550.872 ft: J. T. Betts, *Practical Methods for Optimal Control
    and Estimation Using Nonlinear Programming*, 2nd ed., SIAM 2010, §4.14 (Goddard rocket
    problem, singular arc imposed as a path constraint in the middle phase); the same
    formulation is reproduced by the YAPSS docs ("Objective Value: 18550.87").
    """
    _, _, sol = goddard
    assert sol.success, sol.status
    hf = sol.phases["coast"].state("h")[-1]
    assert hf == pytest.approx(18550.872, abs=0.01)
    assert sol.objective_terms["mayer.altitude"] == pytest.approx(-hf / 1e4)
    # structure of the optimum: the singular arc uses intermediate thrust, mass ends at mf
    T = sol.phases["singular"].control("T")
    assert 0.0 < T.min() and T.max() < TM
    assert sol.phases["coast"].state("m")[-1] == pytest.approx(MF, abs=1e-8)
    # phases are contiguous in time
    assert sol.phases["singular"].t0 == pytest.approx(sol.phases["boost"].tf)
    assert sol.max_violation < 1e-7


def test_goddard_errors_small_and_warm_start_across_meshes(goddard):
    pr, _, sol = goddard
    errs = estimate_errors(pr, sol)
    assert set(errs) == {"boost", "singular", "coast"}
    assert max(e.max() for e in errs.values()) < 1e-4
    finer = Transcription(pr, {"boost": Mesh.uniform(2, 8), "singular": Mesh.uniform(3, 8),
                               "coast": Mesh.uniform(2, 8)}, defects="integral")
    sol2 = finer.solve(guess=sol)  # interpolated onto a different mesh
    assert sol2.success
    assert sol2.phases["coast"].state("h")[-1] == pytest.approx(18550.872, abs=0.01)
    assert sol2.iterations < sol.iterations


# --- Brachistochrone, free final height --------------------------------------------------------
G_BRACH = 32.174  # ft/s^2
BRACH_TF = math.sqrt(math.pi * 1.0 / G_BRACH)  # 0.312480130709 s for x_f = 1 ft


def brachistochrone_problem() -> Problem:
    ph = Phase("slide", ["x", "y", "v"], ["u"],
               lambda n: {"x": n.x["v"] * ca.cos(n.u["u"]), "y": n.x["v"] * ca.sin(n.u["u"]),
                          "v": G_BRACH * ca.sin(n.u["u"])},
               state_bounds={"x": (0.0, 10.0), "y": (0.0, 10.0), "v": (0.0, 100.0)},
               control_bounds={"u": (-math.pi / 2, math.pi / 2)}, duration_bounds=(0.0, 10.0))
    events = [Event(f"start.{s}", (lambda b, s=s: b.initial("slide")[s])) for s in ("x", "y", "v")]
    events.append(Event("end.x", lambda b: b.final("slide")["x"], 1.0, 1.0))
    return Problem([ph], events, mayer={"time": lambda b: b.tf("slide")})


def test_brachistochrone_matches_the_cycloid():
    """Brachistochrone from rest at the origin to x_f = 1 ft, y (down) free, g = 32.174 ft/s^2:
    x' = v cos u, y' = v sin u, v' = g sin u, min t_f.

    Known optimum (Johann Bernoulli 1696; the free-end-height case as in Bryson & Ho, *Applied
    Optimal Control*, 1975, ch. 2): the cycloid x = R (phi - sin phi), y = R (1 - cos phi) with
    a horizontal end, phi = pi at x_f, so R = x_f / pi and t_f = pi sqrt(R / g) = sqrt(pi x_f / g)
    = 0.312480130709 s; the end height is y_f = 2 R = 2 / pi ft and the path angle falls
    linearly in time, u(t) = (pi / 2)(1 - t / t_f). (yapss 0.2.3's brachistochrone example, same
    constants, solves to 0.3124801307: benchmarks/peers.py.)
    """
    tr = Transcription(brachistochrone_problem(), {"slide": Mesh.uniform(4, 10)})
    guess = Guess.from_arrays({"slide": (np.array([0.0, 1.0]), np.array([[0.0, 0.0, 0.0], [1.0, 1.0, 5.0]]),
                                         np.zeros((2, 1)))})
    sol = tr.solve(guess=guess)
    assert sol.success, sol.status
    ps = sol.phases["slide"]
    assert ps.tf == pytest.approx(BRACH_TF, rel=1e-7)  # 0.31248013 (8 digits)
    assert sol.objective == pytest.approx(0.312480130709, rel=1e-7)
    assert ps.state("y")[-1] == pytest.approx(2.0 / math.pi, rel=1e-6)
    # u(0) is weakly determined (v = 0 there: x', y' do not depend on u), so the first segment's
    # nodes carry errors up to 2e-3 rad; past it, 3e-5
    err = np.abs(ps.control("u") - 0.5 * math.pi * (1.0 - ps.t / ps.tf))
    assert err.max() < 5e-3 and err[ps.t > ps.segment_bounds()[0][1] + 1e-12].max() < 1e-4
    assert ps.state("x")[-1] == pytest.approx(1.0, abs=1e-9) and sol.max_violation < 1e-8


# --- Linear tangent steering -------------------------------------------------------------------
LTS_A = 100.0  # thrust acceleration


def linear_tangent_problem() -> Problem:
    ph = Phase("climb", ["x1", "x2", "x3", "x4"], ["u"],
               lambda n: {"x1": n.x["x3"], "x2": n.x["x4"], "x3": LTS_A * ca.cos(n.u["u"]),
                          "x4": LTS_A * ca.sin(n.u["u"])},
               control_bounds={"u": (-math.pi / 2, math.pi / 2)}, duration_bounds=(0.0, 10.0))
    events = [Event(f"start.{s}", (lambda b, s=s: b.initial("climb")[s])) for s in ("x1", "x2", "x3", "x4")]
    events += [Event("end.x2", lambda b: b.final("climb")["x2"], 5.0, 5.0),
               Event("end.x3", lambda b: b.final("climb")["x3"], 45.0, 45.0),
               Event("end.x4", lambda b: b.final("climb")["x4"])]
    return Problem([ph], events, mayer={"time": lambda b: b.tf("climb")})


def test_linear_tangent_steering_matches_betts():
    """Linear tangent steering: from rest at the origin, x1' = x3, x2' = x4, x3' = a cos u,
    x4' = a sin u, a = 100, to x2 = 5, x3 = 45, x4 = 0 (x1 free) in minimum time.

    Published optimum t_f = 0.554570879 (J. T. Betts, *Practical Methods for Optimal Control and
    Estimation Using Nonlinear Programming*, 2nd ed., SIAM 2010, the linear tangent steering
    example; found here: 0.5545708783, the same to 8 digits). The optimal control obeys the linear
    tangent law, tan u(t) = tan u(0) - c t (Bryson & Ho, *Applied Optimal Control*, 1975, ch. 2).
    """
    guess = Guess.from_arrays({"climb": (np.array([0.0, 0.5]), np.array([[0, 0, 0, 0], [12.0, 5.0, 45.0, 0.0]]),
                                         np.zeros((2, 1)))})
    sol = Transcription(linear_tangent_problem(), {"climb": Mesh.uniform(2, 8)}).solve(guess=guess)
    assert sol.success, sol.status
    ps = sol.phases["climb"]
    assert ps.tf == pytest.approx(0.554570879, rel=1e-7)  # 0.5545709 (7 digits)
    assert sol.objective == pytest.approx(ps.tf)
    tan_u = np.tan(ps.control("u"))
    slope, icept = np.polyfit(ps.t, tan_u, 1)
    assert np.abs(icept + slope * ps.t - tan_u).max() < 1e-5  # linear tangent law (|tan u| <= 1.41)
    assert slope < 0 and ps.control("u")[0] > 0 > ps.control("u")[-1]  # climbs, then pitches down
    assert ps.state("x4")[-1] == pytest.approx(0.0, abs=1e-9) and sol.max_violation < 1e-8
