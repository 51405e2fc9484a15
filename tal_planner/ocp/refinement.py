"""The mesh refinement loop: solve, estimate the errors between nodes, refine the mesh, re-solve
from the interpolated previous solution (`mesh.estimate_errors`, `mesh.refine_mesh`)."""

from __future__ import annotations

import time as _time

from .mesh import estimate_errors, refine_mesh
from .transcription import Guess, Transcription

_CACHE_ATTR = "_tal_transcription_cache"


def solve_with_refinement(problem, meshes, params=None, guess=None, tol: float = 1e-6,
                          max_passes: int = 5, ipopt_options=None, **transcription_kw):
    """Solve, estimate errors, refine, re-solve from the interpolated previous solution.

    Transcriptions are cached on the problem by mesh structure and transcription options
    (`defects`, `graph`, ...: another option is another NLP).
    Returns (Solution, history) with history entries
    {pass, nodes, max_error, iterations, time, success}.
    """
    cache = problem.__dict__.setdefault(_CACHE_ATTR, {})
    meshes = dict(meshes)
    history = []
    sol = None
    for k in range(max_passes):
        key = (tuple((name, meshes[name].key()) for name in sorted(meshes)),
               repr(sorted(transcription_kw.items())))
        if key not in cache:
            cache[key] = Transcription(problem, meshes, **transcription_kw)
        tr = cache[key]
        g = guess if sol is None else Guess.from_solution(sol)
        t_start = _time.perf_counter()
        sol = tr.solve(params=params, guess=g, ipopt_options=ipopt_options)
        errors = estimate_errors(problem, sol)
        max_err = max((float(e.max()) for e in errors.values() if e.size), default=0.0)
        history.append({"pass": k, "nodes": {n: m.n_nodes for n, m in meshes.items()},
                        "max_error": max_err, "iterations": sol.iterations,
                        "time": _time.perf_counter() - t_start, "success": sol.success})
        if max_err <= tol or not sol.success:
            break
        meshes = {n: refine_mesh(meshes[n], errors[n], tol) for n in meshes}
    return sol, history
