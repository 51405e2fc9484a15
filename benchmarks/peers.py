"""The same published optimal-control problems in our engine (`tal_planner.ocp`) and in an
open-source peer (yapss, from PyPI), side by side in one run (issue 13).

Per problem and side: the optimum found vs its published value, NLP build time (everything up
to the first IPOPT iteration: the symbolic graph, the derivative functions and the solver
object; for the core Transcription(...) + prepare(), i.e. nlpsol included) and IPOPT solve
time (medians over --repeats fresh builds), IPOPT iterations, constraint-Jacobian nonzeros,
and the ratios core/peer. Both sides: the same meshes (same node count per phase, LGL,
segments of the same degree), the same initial guess, IPOPT with MUMPS, exact Hessian,
tol 1e-8.

The peer is installed into its own venv under --work (default out/peers/venv-yapss, created
with `python -m venv` + pip, never into the project's venv) and its side runs in a
subprocess of that venv: this same file with `--side yapss` (which imports nothing of
tal_planner). The core side runs in this process.

Usage:
  .venv/bin/python benchmarks/peers.py [--repeats 5] [--problems brachistochrone,goddard]
                                       [--write docs/peers] [--core KEY=VALUE ...]
  --core passes Transcription options for the core side (e.g. --core defects=differential),
  to measure an option against the peer in the same run.
Prints a table and ends with one JSON line.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
YAPSS_VERSION = "0.2.3"
IPOPT_COMMON = {"tol": 1e-8, "linear_solver": "mumps", "max_iter": 1000}

# ---------------------------------------------------------------------------------------------
# The problems: published optimum, meshes (segments, LGL degree N per segment; yapss counts
# N + 1 collocation points per segment), and the guess both sides start from.

G_BRACH = 32.174  # ft/s^2 (the yapss example's constant)
# Goddard rocket, Betts (2010) §4.14 constants (the yapss example's)
TM, G, SIGMA, C, H0, M0, MF = 193.044, 32.174, 5.49153484923381010e-05, 1580.9425279876559, 23800.0, 3.0, 1.0

PROBLEMS = {
    "brachistochrone": dict(
        # free final y, x(tf) = 1: the cycloid through the origin with a horizontal end,
        # tf = sqrt(pi x_f / g) (the classical cycloid; e.g. Bryson & Ho, Applied Optimal Control, 1975, ch. 2)
        published=math.sqrt(math.pi / G_BRACH), quantity="tf (s)", phases=1,
        meshes={"arc": (20, 9)}, source="analytic: sqrt(pi/g), g = 32.174 ft/s^2 (cycloid)",
    ),
    "goddard": dict(
        published=18550.872, quantity="h_f (ft)", phases=3,
        meshes={"boost": (10, 9), "singular": (10, 9), "coast": (10, 9)},
        source="Betts 2010, Practical Methods for Optimal Control, 2nd ed., §4.14",
    ),
}


def mesh_label(name: str) -> str:
    m = PROBLEMS[name]["meshes"]
    parts = [f"{s}x(N={n})" for s, n in m.values()]
    nodes = sum(s * n + 1 for s, n in m.values())
    return f"{' + '.join(parts)} LGL, {nodes} nodes"


def _median(xs):
    return float(statistics.median(xs))


# ---------------------------------------------------------------------------------------------
# Peer side: yapss (runs in the peer's venv; imports nothing of tal_planner)


def _yapss_problem(name: str):
    if name == "brachistochrone":
        from yapss.examples import brachistochrone as ex
        ocp = ex.setup(wall=False)  # the example's hand-written first and second derivatives
    elif name == "goddard":
        from yapss.examples import goddard_problem_3_phase as ex
        ocp = ex.setup()  # CasADi-generated derivatives ("auto"), the example's choice
    else:
        raise KeyError(name)
    for p, (segs, N) in enumerate(PROBLEMS[name]["meshes"].values()):
        ocp.mesh.phase[p].collocation_points = segs * [N + 1]
        ocp.mesh.phase[p].fraction = segs * [1.0 / segs]
    ocp.spectral_method = "lgl"
    ocp.ipopt_options.print_level = 0
    for k, v in IPOPT_COMMON.items():
        setattr(ocp.ipopt_options, k, v)
    return ocp


def _yapss_value(name: str, sol) -> float:
    if name == "brachistochrone":
        return float(sol.phase[0].final_time)
    return float(sol.phase[2].state[0][-1])


def serve_yapss() -> None:
    """The peer's side: one fresh build + solve per problem name read from stdin, one JSON
    line back per run (so that the driver can alternate peer and core run by run)."""
    import yapss
    from yapss._private import nlp as ynlp
    from yapss._private import solver as ysolver

    marks: dict = {}
    inner = ysolver._solve_ipopt_problem

    def timed_solve(*a, **k):  # the IPOPT call itself; everything before it is the build
        marks["t_ipopt0"], marks["c_ipopt0"] = time.perf_counter(), time.process_time()
        out = inner(*a, **k)
        marks["t_ipopt1"], marks["c_ipopt1"] = time.perf_counter(), time.process_time()
        return out

    ysolver._solve_ipopt_problem = timed_solve
    jac_struct = ynlp.NLP.jacobianstructure

    def counting_structure(self):
        rows, cols = jac_struct(self)
        marks["jac_nnz"] = len(rows)
        return rows, cols

    ynlp.NLP.jacobianstructure = counting_structure
    cb = yapss.Problem._intermediate_cb

    def counting_cb(self, alg_mod, iter_count, *rest):  # IPOPT's iteration callback
        marks["iter"] = max(marks["iter"], int(iter_count))
        return cb(self, alg_mod, iter_count, *rest)

    yapss.Problem._intermediate_cb = counting_cb
    print(json.dumps({"version": yapss.__version__}), flush=True)
    for line in sys.stdin:
        name = line.strip()
        if not name:
            break
        ocp = _yapss_problem(name)
        marks["iter"] = 0
        t0, c0 = time.perf_counter(), time.process_time()
        sol = ocp.solve()
        t1 = time.perf_counter()
        status = int(sol.nlp_info.ipopt_status)
        print(json.dumps(dict(value=_yapss_value(name, sol), iterations=marks["iter"], status=status,
                              success=status == 0, build_s=marks["t_ipopt0"] - t0,
                              solve_s=marks["t_ipopt1"] - marks["t_ipopt0"], total_s=t1 - t0,
                              build_cpu_s=marks["c_ipopt0"] - c0, solve_cpu_s=marks["c_ipopt1"] - marks["c_ipopt0"],
                              jac_nnz=marks["jac_nnz"])), flush=True)


# ---------------------------------------------------------------------------------------------
# Core side: tal_planner.ocp


def _core_problem(name: str):
    import casadi as ca
    import numpy as np
    from tal_planner.ocp import Event, Guess, Mesh, PathConstraint, Phase, Problem

    meshes = {p: Mesh.uniform(s, N) for p, (s, N) in PROBLEMS[name]["meshes"].items()}
    if name == "brachistochrone":
        ph = Phase("arc", ["x", "y", "v"], ["u"],
                   lambda n: {"x": n.x["v"] * ca.cos(n.u["u"]), "y": n.x["v"] * ca.sin(n.u["u"]),
                              "v": G_BRACH * ca.sin(n.u["u"])},
                   state_bounds={"x": (0.0, math.inf), "y": (0.0, math.inf), "v": (0.0, math.inf)},
                   control_bounds={"u": (-math.pi / 2, math.pi / 2)}, duration_bounds=(0.0, math.inf))
        events = [Event(f"x0.{s}", (lambda b, s=s: b.initial("arc")[s])) for s in ("x", "y", "v")]
        events.append(Event("xf", lambda b: b.final("arc")["x"], 1.0, 1.0))
        pr = Problem([ph], events, mayer={"tf": lambda b: b.tf("arc")})
        guess = Guess.from_arrays({"arc": (np.array([0.0, 1.0]), np.array([[0, 0, 0], [1.0, 1.0, 5.0]]),
                                         np.zeros((2, 1)))})
        return pr, meshes, guess, (lambda sol: sol.phases["arc"].tf)
    if name == "goddard":
        states = ["h", "v", "m"]

        def drag(x):
            return SIGMA * x["v"] ** 2 * ca.exp(-x["h"] / H0)

        def rocket(thrust):
            return lambda n: {"h": n.x["v"], "v": (thrust(n) - drag(n.x)) / n.x["m"] - G, "m": -thrust(n) / C}

        common = dict(states=states, state_bounds={"h": (0.0, 20000.0), "v": (0.0, 10000.0), "m": (MF, M0)},
                      scales={"h": 1e4, "v": 1e3, "m": 1.0, "T": 100.0}, duration_bounds=(0.0, 100.0))
        phases = [
            Phase("boost", controls=[], dynamics=rocket(lambda n: TM), **common),
            Phase("singular", controls=["T"], dynamics=rocket(lambda n: n.u["T"]), control_bounds={"T": (0.01 * TM, 0.99 * TM)},
                  path=[PathConstraint("switching", lambda n: n.x["m"] * G - (1 + n.x["v"] / C) * drag(n.x),
                                       0.0, 0.0, scale=100.0)], **common),
            Phase("coast", controls=[], dynamics=rocket(lambda n: 0.0), **common),
        ]
        sc = common["scales"]
        events = [Event(f"start.{s}", (lambda b, s=s: b.initial("boost")[s]), v, v, sc[s])
                  for s, v in (("h", 0.0), ("v", 0.0), ("m", M0))]
        for a, b in (("boost", "singular"), ("singular", "coast")):
            events += [Event(f"link.{a}.{b}.{s}", (lambda bd, a=a, b=b, s=s: bd.initial(b)[s] - bd.final(a)[s]),
                             0.0, 0.0, sc[s]) for s in states]
        events.append(Event("final.m", lambda b: b.final("coast")["m"], MF, MF))
        pr = Problem(phases, events, mayer={"altitude": lambda b: -b.final("coast")["h"] / 1e4}, time_unit=10.0)
        data = {}
        for k in range(3):
            t = np.array([15.0 * k, 15.0 * (k + 1)])
            X = np.array([[6000.0 * k, 500.0, 3 - 2 / 3 * k], [6000.0 * (k + 1), 500.0, 3 - 2 / 3 * (k + 1)]])
            data[["boost", "singular", "coast"][k]] = (t, X, np.full((2, 1), TM / 2) if k == 1 else None)
        return pr, meshes, Guess.from_arrays(data), (lambda sol: sol.phases["coast"].state("h")[-1])
    raise KeyError(name)


# Core configurations measured against the peer in the same run. "default" is the engine as the
# TAL planner uses it; the others are opt-in Transcription options (docs/transcription.md).
VARIANTS = {
    "default": {},
    "structured": {"graph": "structured"},
    "structured+bounds": {"graph": "structured", "event_bounds": True},
    "structured+sparse": {"graph": "structured", "defects": "integral-sparse", "event_bounds": True,
                          "ipopt": {"mumps_permuting_scaling": 0, "mumps_scaling": 0}},
    "structured+adaptive-mu": {"graph": "structured", "ipopt": {"mu_strategy": "adaptive"}},
}


def core_once(name: str, core_opts: dict) -> dict:
    """The core's side: one fresh Transcription + prepare() (the build, nlpsol included) and
    one solve."""
    import casadi as ca
    from tal_planner.ocp import Transcription

    core_opts = dict(core_opts)
    ipopt = dict(IPOPT_COMMON)
    ipopt.update(core_opts.pop("ipopt", {}))
    pr, meshes, guess, value = _core_problem(name)
    t0, c0 = time.perf_counter(), time.process_time()
    tr = Transcription(pr, meshes, **core_opts)
    t1 = time.perf_counter()
    tr.prepare(ipopt)
    t2, c2 = time.perf_counter(), time.process_time()
    sol = tr.solve(guess=guess, ipopt_options=ipopt)
    c3 = time.process_time()
    return dict(value=float(value(sol)), iterations=sol.iterations, status=sol.status, success=sol.success,
                max_violation=sol.max_violation, build_s=t2 - t0, graph_s=t1 - t0, nlpsol_s=t2 - t1,
                solve_s=sol.wall_time_s, build_cpu_s=c2 - c0, solve_cpu_s=c3 - c2, jac_nnz=int(ca.jacobian_sparsity(tr.g, tr.w).nnz()),
                n_variables=tr.n_variables, n_constraints=tr.n_constraints, casadi=ca.__version__)


def summarize(runs: list[dict]) -> dict:
    """Medians of the timings over the runs; the rest from the last run."""
    out = dict(runs[-1])
    for k in ("build_s", "solve_s", "graph_s", "nlpsol_s", "total_s", "build_cpu_s", "solve_cpu_s"):
        if k in out:
            out[k] = _median([r[k] for r in runs])
    out["builds"], out["solves"] = [r["build_s"] for r in runs], [r["solve_s"] for r in runs]
    return out


# ---------------------------------------------------------------------------------------------
# Driver


def ensure_peer_venv(work: Path) -> Path:
    """The peer's own venv (created once; pip from PyPI). Returns its python."""
    venv = work / "venv-yapss"
    py = venv / "bin" / "python"
    stamp = venv / f".yapss-{YAPSS_VERSION}"
    if not stamp.exists():
        if not py.exists():
            subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True)
        subprocess.run([str(py), "-m", "pip", "install", "-q", f"yapss=={YAPSS_VERSION}"], check=True)
        stamp.touch()
    return py


def _parse_core(items: list[str]) -> dict:
    opts: dict = {}
    for it in items:
        k, v = it.split("=", 1)
        try:
            v = json.loads(v)
        except json.JSONDecodeError:
            pass
        if k.startswith("ipopt."):
            opts.setdefault("ipopt", {})[k[6:]] = v
        else:
            opts[k] = v
    return opts


def main(argv=None) -> int:
    for k in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):  # both sides single-threaded
        os.environ.setdefault(k, "1")
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--side", choices=["yapss"], help=argparse.SUPPRESS)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--problems", default=",".join(PROBLEMS))
    ap.add_argument("--work", default=str(ROOT / "out" / "peers"))
    ap.add_argument("--write", default=None, help="folder for results.md / results.json (e.g. docs/peers)")
    ap.add_argument("--variants", default=",".join(VARIANTS), help=f"core configurations, of {list(VARIANTS)}")
    ap.add_argument("--core", nargs="*", default=[],
                    help="one more core configuration, 'custom': Transcription options KEY=VALUE (ipopt.KEY=VALUE)")
    args = ap.parse_args(argv)
    names = [n for n in args.problems.split(",") if n]
    if args.side == "yapss":
        serve_yapss()
        return 0

    py = ensure_peer_venv(Path(args.work))
    variants = {v: VARIANTS[v] for v in args.variants.split(",")}
    if args.core:
        variants["custom"] = _parse_core(args.core)
    env = dict(os.environ, PYTHONPATH="")  # nothing of this checkout on the peer's path
    server = subprocess.Popen([str(py), str(Path(__file__).resolve()), "--side", "yapss"], stdin=subprocess.PIPE,
                              stdout=subprocess.PIPE, text=True, env=env, cwd=str(args.work))

    def peer_once(name):
        server.stdin.write(name + "\n")
        server.stdin.flush()
        line = server.stdout.readline()
        if not line:
            raise SystemExit("peer side failed")
        return json.loads(line)

    peer = {"version": json.loads(server.stdout.readline())["version"], "problems": {}}
    core = {v: {"problems": {}} for v in variants}
    for name in names:  # run by run: peer, then each core configuration (the same machine load)
        runs = {"peer": [], **{v: [] for v in variants}}
        for r in range(args.repeats + 1):  # run 0 loads IPOPT and warms caches: dropped
            runs["peer"].append(peer_once(name))
            for v, opts in variants.items():
                runs[v].append(core_once(name, opts))
        peer["problems"][name] = summarize(runs["peer"][1:])
        for v in variants:
            core[v]["problems"][name] = summarize(runs[v][1:])
            core[v]["casadi"] = runs[v][-1]["casadi"]
    server.stdin.write("\n")
    server.stdin.flush()
    server.wait(timeout=60)

    rows = []
    hdr = (f"{'problem':<16} {'side':<22} {'value':>14} {'rel.err':>9} {'build s':>8} "
           f"{'solve s':>8} {'iter':>5} {'jac nnz':>8} {'build/peer':>10} {'solve/peer':>10} {'cpu: build':>10} "
           f"{'solve':>6}")
    print(hdr)
    for name in names:
        pub = PROBLEMS[name]["published"]
        p = peer["problems"][name]
        p["rel_err"] = abs(p["value"] - pub) / abs(pub)
        print(f"{name:<16} {'yapss ' + peer['version']:<22} {p['value']:>14.9g} {p['rel_err']:>9.1e} "
              f"{p['build_s']:>8.4f} {p['solve_s']:>8.4f} {p['iterations']:>5} {p['jac_nnz']:>8}")
        row = dict(problem=name, published=pub, quantity=PROBLEMS[name]["quantity"],
                   source=PROBLEMS[name]["source"], mesh=mesh_label(name),
                   yapss={k: v for k, v in p.items() if k not in ("builds", "solves")}, core={})
        for v in variants:
            c = core[v]["problems"][name]
            c["rel_err"] = abs(c["value"] - pub) / abs(pub)
            c["ratio_build"], c["ratio_solve"] = c["build_s"] / p["build_s"], c["solve_s"] / p["solve_s"]
            c["ratio_build_cpu"] = c["build_cpu_s"] / p["build_cpu_s"]
            c["ratio_solve_cpu"] = c["solve_cpu_s"] / p["solve_cpu_s"]
            print(f"{'':<16} {'core ' + v:<22} {c['value']:>14.9g} {c['rel_err']:>9.1e} {c['build_s']:>8.4f} "
                  f"{c['solve_s']:>8.4f} {c['iterations']:>5} {c['jac_nnz']:>8} {c['ratio_build']:>9.2f}x "
                  f"{c['ratio_solve']:>9.2f}x {c['ratio_build_cpu']:>9.2f}x {c['ratio_solve_cpu']:>5.2f}x")
            row["core"][v] = {k: x for k, x in c.items() if k not in ("builds", "solves")}
        print(f"{'':<16} mesh {mesh_label(name)}")
        rows.append(row)
    result = {"benchmark": "peers", "repeats": args.repeats, "variants": variants,
              "casadi_core": next(iter(core.values()))["casadi"], "peer": f"yapss {peer['version']}",
              "ipopt": IPOPT_COMMON, "rows": rows}
    if args.write:
        write_results(Path(args.write), result, argv if argv is not None else sys.argv[1:])
    print(json.dumps(result))
    return 0


def write_results(folder: Path, result: dict, argv: list[str]) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "results.json").write_text(json.dumps(result, indent=1) + "\n")
    cmd = ".venv/bin/python benchmarks/peers.py " + " ".join(argv)
    lines = ["# Core (`tal_planner.ocp`) vs yapss on published problems", "",
             f"Reproduce: `{cmd}` (2 cores, shared; the peer in its own venv, {result['peer']} from "
             f"PyPI, on its CasADi's IPOPT; the core on CasADi {result['casadi_core']}). Medians over "
             f"{result['repeats']} fresh builds each (after one dropped warm-up run), peer and core "
             "configurations alternating run by run, so that they share the machine's load. "
             "Build = graph + solver creation (nlpsol; the peer's derivative setup and IPOPT problem "
             "object), i.e. everything before IPOPT's first iteration; solve = the IPOPT call. IPOPT on "
             f"both sides: {result['ipopt']}, exact Hessian, the same initial guess and mesh.", "",
             "Core configurations: " + "; ".join(f"`{k}` = `{v or 'defaults'}`" for k, v in result["variants"].items()),
             "", "| problem | mesh (both sides) | side | optimum | published | rel. error | build s | solve s "
             "| IPOPT iter | Jacobian nnz | build core/peer | solve core/peer |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in result["rows"]:
        s = r["yapss"]
        lines.append(f"| {r['problem']} | {r['mesh']} | {result['peer']} | {s['value']:.9g} | {r['published']:.9g} "
                     f"| {s['rel_err']:.1e} | {s['build_s']:.4f} | {s['solve_s']:.4f} | {s['iterations']} "
                     f"| {s['jac_nnz']} | | |")
        for v, c in r["core"].items():
            lines.append(f"| | | core `{v}` | {c['value']:.9g} | | {c['rel_err']:.1e} | {c['build_s']:.4f} "
                         f"| {c['solve_s']:.4f} | {c['iterations']} | {c['jac_nnz']} | {c['ratio_build']:.2f}x "
                         f"| {c['ratio_solve']:.2f}x |")
    lines += ["", "Published values: " + "; ".join(f"{r['problem']} ({r['quantity']}): {r['published']:.9g}, "
                                                  f"{r['source']}" for r in result["rows"]), ""]
    (folder / "results.md").write_text("\n".join(lines))


if __name__ == "__main__":
    sys.exit(main())
