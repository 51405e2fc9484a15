"""Mutation check: plant each bug of mutations.py in a scratch copy of the repository and run
the tests that must catch it.

    .venv/bin/python tests/mutations/run.py [--only NAME ...] [--baseline] [--keep]

For each mutation: copy the working tree (without .git, .venv, caches) to a temporary
directory, apply the substitution there (the working tree is never touched), run pytest on
the mutation's tests with the scratch copy first on the import path (checked), and report

  caught   the tests failed (pytest exit status 1)
  MISSED   the tests passed with the bug in
  stale    the old text is not found exactly once: the entry needs updating
  error    pytest could not run (exit status >= 2, or time-out)

--baseline also runs each selection on an unmutated copy first (it must pass, otherwise the
verdict means nothing). Ends with "N/M caught"; exit status 0 only if every mutation was caught.
Run it before resolving an issue that touches the model, the scoring or the nodes.
"""
from __future__ import annotations

import argparse
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
REPO = HERE.parents[1]
sys.path.insert(0, str(HERE))
from mutations import MUTATIONS  # noqa: E402

IGNORE = shutil.ignore_patterns(".git", ".venv", "__pycache__", "*.egg-info", ".pytest_cache", "build")
TIMEOUT_S = 900


def scratch_copy(dst: Path) -> Path:
    shutil.copytree(REPO, dst, ignore=IGNORE, symlinks=True)
    return dst


def _env(root: Path) -> dict:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(root) + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    env["PYTHONDONTWRITEBYTECODE"] = "1"
    return env


def _check_imports_from(root: Path) -> None:
    out = subprocess.run([sys.executable, "-c", "import tal_planner, sim_vehicle; print(tal_planner.__file__); "
                          "print(sim_vehicle.__file__)"], cwd=root, env=_env(root), capture_output=True,
                         text=True, check=True).stdout.split()
    for f in out:
        if not Path(f).resolve().is_relative_to(root.resolve()):
            raise SystemExit(f"scratch copy {root} does not shadow the installed package ({f}); refusing to run")


def run_tests(root: Path, args: list[str]) -> tuple[int, str, float]:
    t = time.monotonic()
    cmd = [sys.executable, "-m", "pytest", "-x", "-q", "-rf", "-p", "no:cacheprovider", *args]
    try:
        p = subprocess.run(cmd, cwd=root, env=_env(root), capture_output=True, text=True, timeout=TIMEOUT_S)
        rc, out = p.returncode, p.stdout + p.stderr
    except subprocess.TimeoutExpired as exc:
        rc, out = -1, f"time-out after {TIMEOUT_S} s\n{exc.stdout or ''}"
    return rc, out, time.monotonic() - t


def apply(root: Path, m: dict) -> bool:
    """Apply the first (old, new) pair of the mutation whose old text occurs exactly once."""
    path = root / m["file"]
    text = path.read_text()
    for old, new in [(m["old"], m["new"]), *m.get("variants", [])]:
        if text.count(old) == 1:
            path.write_text(text.replace(old, new))
            return True
    return False


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--only", nargs="*", default=None, help="mutation names to run")
    ap.add_argument("--baseline", action="store_true", help="run each selection unmutated first (must pass)")
    ap.add_argument("--keep", action="store_true", help="keep the scratch copies")
    a = ap.parse_args(argv)
    todo = [m for m in MUTATIONS if not a.only or m["name"] in a.only]
    results = []
    for m in todo:
        tmp = Path(tempfile.mkdtemp(prefix=f"tal-mut-{m['name']}-"))
        root = scratch_copy(tmp / "repo")
        try:
            _check_imports_from(root)
            if a.baseline:
                rc, out, dt = run_tests(root, m["tests"])
                if rc != 0:
                    results.append((m, "error", f"baseline fails (rc {rc}, {dt:.0f} s):\n{out[-1500:]}"))
                    print(f"[error ] {m['name']}: baseline fails", flush=True)
                    continue
            if not apply(root, m):
                results.append((m, "stale", f"old text not found exactly once in {m['file']}"))
                print(f"[stale ] {m['name']}: old text not found exactly once in {m['file']}", flush=True)
                continue
            rc, out, dt = run_tests(root, m["tests"])
            verdict = {0: "MISSED", 1: "caught"}.get(rc, "error")
            lines = [ln for ln in out.splitlines() if ln.startswith(("FAILED", "ERROR"))
                     or re.match(r"^=* ?\d+ (passed|failed)", ln)]
            results.append((m, verdict, "\n".join(lines[-6:]) or out[-800:]))
            print(f"[{verdict:6s}] {m['name']} ({m['what']}): {' '.join(m['tests'])}: rc {rc}, {dt:.0f} s", flush=True)
            for ln in lines[-4:]:
                print(f"           {ln}", flush=True)
        finally:
            if not a.keep:
                shutil.rmtree(tmp, ignore_errors=True)
    n = sum(v == "caught" for _, v, _ in results)
    for m, v, detail in results:
        if v != "caught":
            print(f"--- {m['name']}: {v}\n{detail}")
    print(f"{n}/{len(todo)} caught")
    return 0 if n == len(todo) else 1


if __name__ == "__main__":
    sys.exit(main())
