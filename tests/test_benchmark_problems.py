"""Published multi-phase benchmark: Goddard rocket with a singular arc (three phases)."""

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
