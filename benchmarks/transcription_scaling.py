"""Solve time vs node count: one dense LGL interval vs multi-segment, and SX vs MX graphs.

Problem: Van der Pol oscillator, x1' = (1 - x2^2) x1 - x2 + u, x2' = x1, |u| <= 1,
x(0) = (0, 1), min ∫_0^10 (x1^2 + x2^2 + u^2) dt. Not a test; prints a table and a JSON line.
Usage: .venv/bin/python benchmarks/transcription_scaling.py [--quick]
"""

from __future__ import annotations

import json
import sys
import time

from tal_planner.ocp.mesh import Mesh
from tal_planner.ocp import Event, Phase, Problem
from tal_planner.ocp.transcription import Transcription


def vdp_problem() -> Problem:
    ph = Phase("vdp", ["x1", "x2"], ["u"],
               lambda n: {"x1": (1 - n.x["x2"] ** 2) * n.x["x1"] - n.x["x2"] + n.u["u"], "x2": n.x["x1"]},
               control_bounds={"u": (-1.0, 1.0)}, duration_bounds=(10.0, 10.0),
               lagrange={"j": lambda n: n.x["x1"] ** 2 + n.x["x2"] ** 2 + n.u["u"] ** 2})
    ev = [Event("x1_0", lambda b: b.initial("vdp")["x1"], 0.0, 0.0),
          Event("x2_0", lambda b: b.initial("vdp")["x2"], 1.0, 1.0)]
    return Problem([ph], ev)


def run(mesh: Mesh, graph: str, defects: str = "integral", repeats: int = 3) -> dict:
    pr = vdp_problem()
    t = time.perf_counter()
    tr = Transcription(pr, {"vdp": mesh}, graph=graph, defects=defects)
    build = time.perf_counter() - t
    t = time.perf_counter()
    sol = tr.solve()  # first call also builds the nlpsol (derivatives, sparsity)
    first = time.perf_counter() - t
    best = min(tr.solve().wall_time_s for _ in range(repeats))
    return dict(nodes=mesh.n_nodes, segments=len(mesh.nodes), graph=graph, defects=defects,
                build_s=round(build, 4), first_solve_s=round(first, 4), nlp_vars=tr.n_variables, nlp_rows=tr.n_constraints, solve_s=round(best, 4),
                iterations=sol.iterations, objective=round(sol.objective, 8), status=sol.status)


def main(quick: bool = False) -> None:
    rows = []
    sizes = [20, 40, 80] if quick else [20, 40, 80, 160]
    print(f"{'nodes':>5} {'mesh':>14} {'graph':>9} {'build s':>8} {'setup+1st':>9} {'solve s':>8} {'iter':>5} objective")
    for total in sizes:
        meshes = {"dense": Mesh.uniform(1, total), "10-node segs": Mesh.uniform(total // 10, 10)}
        for label, mesh in meshes.items():
            for graph in ("sx", "mx", "mx-expand"):
                r = run(mesh, graph)
                r["mesh"] = label
                rows.append(r)
                print(f"{r['nodes']:>5} {label:>14} {graph:>9} {r['build_s']:>8.4f} {r['first_solve_s']:>9.4f} "
                      f"{r['solve_s']:>8.4f} {r['iterations']:>5} {r['objective']:.8f} {r['status']}")
    print(json.dumps({"benchmark": "transcription_scaling", "problem": "van_der_pol", "rows": rows}))


if __name__ == "__main__":
    main(quick="--quick" in sys.argv)
