"""The 45-flight matrix of issue 15 through the ROS nodes: one `tal-demo` process per flight.

Same cases as `guidance_matrix.py` (9 feasible thesis cases x entry CL x 0.9/1.0/1.1 at CD 1 and
CD x 0.9/1.1 at CL 1), each flown by the real nodes (planner, decision, simulated vehicle,
recorder) with sim time never held, judged by the simulated vehicle at its h_TAEM crossing.

    .venv/bin/python benchmarks/guidance_matrix_ros.py [--afap] [--only 50:senegal] [--aero 1.0:1.1]
        [--out out/guidance_matrix_ros.csv]

--afap flies `--rate 0 --abort-rate 0` (as fast as possible, planning still costs its wall time);
without it the demo's default rates. Flights run one after another (each demo uses every core).
Prints one line per flight and `inside K/N`; exit 0 when all are inside.
"""
from __future__ import annotations

import argparse
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from guidance_matrix import AERO, CASES, write_rows  # noqa: E402

BIN = Path(sys.executable).parent
TAEM = re.compile(r"^final state \(TAEM\)  : t = ([\d.]+) s, (INSIDE|NOT inside: (.*))", re.M)  # INSIDE the ...
ERRS = re.compile(r"v [\d.]+ m/s \(err ([-+\d.]+)\), .*?gamma .*?\(err ([-+\d.]+)", re.S)
OFFS = re.compile(r"lon/lat offset from \w+: ([-+\d.]+) / ([-+\d.]+)")
LAT = re.compile(r"^failure -> decision : ([\d.]+) s wall", re.M)


def fly(pct, site, cl, cd, afap, out_dir):
    # no --domain-id: tal-demo claims a free DDS domain under the host-wide lock (ros.domains),
    # as the tests do, so a test run beside the matrix never shares a domain with a flight
    cmd = [str(BIN / "tal-demo"), "--failure-pct", str(pct), "--sites", site, "--cl-scale", str(cl),
           "--cd-scale", str(cd), "--out", out_dir, "--no-figure"]
    if afap:
        cmd += ["--rate", "0", "--abort-rate", "0"]
    w = time.perf_counter()
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=1800)
    text = p.stdout
    m, e, o, lat = TAEM.search(text), ERRS.search(text), OFFS.search(text), LAT.search(text)
    return dict(pct=pct, site=site, cl=cl, cd=cd, afap=afap, rc=p.returncode,
                inside=bool(m and m.group(2) == "INSIDE"), miss=(m.group(3) or "") if m else "no TAEM report",
                v_err_mps=float(e.group(1)) if e else "", gamma_err_deg=float(e.group(2)) if e else "",
                lon_hw=float(o.group(1)) if o else "", lat_hw=float(o.group(2)) if o else "",
                decision_s=float(lat.group(1)) if lat else "", wall_s=round(time.perf_counter() - w, 1),
                tail="" if m else (text[-400:] + p.stderr[-400:]).replace("\n", " | "))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--afap", action="store_true", help="--rate 0 --abort-rate 0")
    ap.add_argument("--only", default="", help="comma list of PCT:SITE cases")
    ap.add_argument("--aero", default="", help="comma list of CL:CD scale pairs (default: the five of the matrix)")
    ap.add_argument("--out", default="out/guidance_matrix_ros.csv")
    a = ap.parse_args(argv)
    cases = CASES
    if a.only:
        want = {(int(c.split(":")[0]), c.split(":")[1]) for c in a.only.split(",")}
        cases = [c for c in CASES if c in want]
    aero = [tuple(float(v) for v in s.split(":")) for s in a.aero.split(",")] if a.aero else AERO
    rows = []
    with tempfile.TemporaryDirectory(prefix="tal-matrix-") as bags:
        for pct, site in cases:
            for cl, cd in aero:
                row = fly(pct, site, cl, cd, a.afap, bags)
                rows.append(row)
                print(f"{pct:3d}% {site:8s} CL x{cl} CD x{cd}: {'INSIDE' if row['inside'] else 'miss  '} "
                      f"dv {row['v_err_mps']} m/s dgamma {row['gamma_err_deg']} deg lon/lat {row['lon_hw']}/"
                      f"{row['lat_hw']} decision {row['decision_s']} s ({row['wall_s']} s wall, rc {row['rc']}) "
                      f"{row['miss']}{row['tail']}", flush=True)
    return write_rows(rows, a.out)


if __name__ == "__main__":
    sys.exit(main())
