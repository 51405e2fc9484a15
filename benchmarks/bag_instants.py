"""Count sim instants that appear more than once per topic in a bag (issue 12: one sample per sim
instant on /vehicle/state).

    python benchmarks/bag_instants.py BAG [BAG ...]

Per topic: messages, distinct sim times, instants with more than one message; for
/vehicle/state each repeated instant with its samples' flight phase, mass [kg] and tank flag.
Sim time: /clock's clock, VehicleState.t_s, else header.stamp; log time if none.
"""
from __future__ import annotations

import collections
import sys


def sim_time_s(topic: str, msg, log_ns: int) -> float:
    """The message's sim time [s]."""
    if topic == "/clock":
        return msg.clock.sec + msg.clock.nanosec * 1e-9
    if hasattr(msg, "t_s"):
        return round(float(msg.t_s), 9)
    h = getattr(msg, "header", None)
    if h is not None:
        return h.stamp.sec + h.stamp.nanosec * 1e-9
    return log_ns * 1e-9


def repeated_instants(path) -> dict:
    """topic -> {"messages", "instants", "repeated": {t: [msg, ...]}} for every topic of the bag."""
    from tal_planner.ros.replay import read_bag
    by = collections.defaultdict(lambda: collections.defaultdict(list))
    for topic, _type, msg, log_ns, _pub in read_bag(path):
        by[topic][sim_time_s(topic, msg, log_ns)].append(msg)
    out = {}
    for topic, times in sorted(by.items()):
        out[topic] = {"messages": sum(len(v) for v in times.values()), "instants": len(times),
                      "repeated": {t: v for t, v in sorted(times.items()) if len(v) > 1}}
    return out


def main(argv=None) -> int:
    paths = list(sys.argv[1:] if argv is None else argv)
    if not paths:
        print(__doc__, file=sys.stderr)
        return 2
    for path in paths:
        print(path)
        for topic, r in repeated_instants(path).items():
            print(f"  {topic:26s} {r['messages']:5d} messages, {r['instants']:5d} instants, "
                  f"{len(r['repeated']):3d} repeated")
            if topic == "/vehicle/state":
                for t, msgs in r["repeated"].items():
                    print(f"      t = {t:9.3f} s: " + "; ".join(
                        f"phase {m.flight_phase} m {m.mass_total_kg:.0f} tank {int(m.tank_attached)}" for m in msgs))
    return 0


if __name__ == "__main__":
    sys.exit(main())
