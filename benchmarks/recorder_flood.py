"""Recorder under a VehicleState flood: the highest publish rate it records without losing a
message.

A publisher node floods /vehicle/state (state QoS: reliable, keep_last 10) at each rate for
--seconds; a BagRecorder (its own node and executor thread, as in tal-demo) records it to an
MCAP file; after the flood the recorder gets --drain seconds to catch up, then the bag is closed
and read back. A rate is lossless when the bag holds every message published; the sustained
rate is the highest rate up to which every rate tried was lossless. Prints one line per flood.

    .venv/bin/python benchmarks/recorder_flood.py [--rates 500,1000,1250,1500,2000] [--seconds 10]
        [--executor single|multi] [--repeat 1] [--depth N] [--pub-depth N]
"""
from __future__ import annotations

import argparse
import os
import sys
import tempfile
import threading
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


DEFAULT_DEPTH = 1000


def flood(rate_hz: float, seconds: float, drain_s: float, executor: str, domain: int, depth: int,
          pub_depth: int | None = None) -> dict:
    import rclpy
    from rclpy.executors import MultiThreadedExecutor, SingleThreadedExecutor
    import tal_msgs_py as T
    from tal_msgs.msg import VehicleState
    from tal_planner.ros.recorder import BagRecorder
    from tal_planner.ros.replay import read_bag
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=domain)
    rec_node = rclpy.create_node("flood_rec", context=ctx)
    pub_node = rclpy.create_node("flood_pub", context=ctx)
    ex = (MultiThreadedExecutor(num_threads=4, context=ctx) if executor == "multi"
          else SingleThreadedExecutor(context=ctx))
    ex.add_node(rec_node)
    stop = threading.Event()

    def spin():
        while not stop.is_set():
            ex.spin_once(timeout_sec=0.05)

    th = threading.Thread(target=spin, daemon=True)
    th.start()
    out = Path(tempfile.mkdtemp(prefix="flood_")) / "flood.mcap"
    rec = BagRecorder(str(out), rec_node, topics=[T.VEHICLE_STATE], depth=depth)
    qos = T.qos_for_topic(T.VEHICLE_STATE)
    if pub_depth:
        qos.depth = pub_depth
    pub = pub_node.create_publisher(VehicleState, T.VEHICLE_STATE, qos)
    time.sleep(0.5)
    n = int(round(rate_hz * seconds))
    t0 = time.perf_counter()
    for i in range(n):
        m = VehicleState()
        m.t_s = float(i)
        pub.publish(m)
        wait = t0 + (i + 1) / rate_hz - time.perf_counter()
        if wait > 0:
            time.sleep(wait)
    pub_wall = time.perf_counter() - t0
    rec.wait_for({T.VEHICLE_STATE: n}, drain_s)
    counts = rec.close()
    stop.set()
    th.join(2.0)
    got = sum(1 for _ in read_bag(out, deserialize=False))
    size = out.stat().st_size
    out.unlink()
    out.parent.rmdir()
    ex.shutdown()
    for nd in (rec_node, pub_node):
        nd.destroy_node()
    rclpy.shutdown(context=ctx)
    return {"rate_hz": rate_hz, "published": n, "recorded": counts.get(T.VEHICLE_STATE, 0), "in_bag": got,
            "achieved_hz": n / pub_wall, "bytes": size}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--rates", default="500,1000,1250,1500,2000")
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--drain", type=float, default=5.0)
    ap.add_argument("--executor", choices=("single", "multi"), default="single",
                    help="executor the recorder node spins on (tal-demo: its own single-threaded one)")
    ap.add_argument("--repeat", type=int, default=1)
    ap.add_argument("--pub-depth", type=int, default=None, help="publisher history depth (default: state QoS)")
    ap.add_argument("--depth", type=int, default=None, help="recorder subscription depth (default: BagRecorder's)")
    a = ap.parse_args(argv)
    global DEFAULT_DEPTH
    import inspect
    from tal_planner.ros.recorder import BagRecorder
    DEFAULT_DEPTH = inspect.signature(BagRecorder).parameters["depth"].default
    best, failed = 0.0, False
    domain = 100 + (os.getpid() + 91) % 100
    for rate in [float(r) for r in a.rates.split(",")]:
        ok = True
        for k in range(a.repeat):
            r = flood(rate, a.seconds, a.drain, a.executor, domain, a.depth or DEFAULT_DEPTH, a.pub_depth)
            lost = r["published"] - r["in_bag"]
            ok = ok and lost == 0
            print(f"rate {rate:7.0f} Hz (achieved {r['achieved_hz']:7.0f}): published {r['published']:6d}, "
                  f"in bag {r['in_bag']:6d}, lost {lost:6d} ({100.0 * lost / r['published']:.1f} %), "
                  f"{r['bytes'] / 1e6:.1f} MB", flush=True)
        if ok and not failed:
            best = rate
        failed = failed or not ok
    print(f"sustained without loss (every rate up to it lossless): {best:.0f} Hz ({a.executor}-threaded executor, "
          f"{a.seconds:.0f} s floods, depth {a.depth or DEFAULT_DEPTH})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
