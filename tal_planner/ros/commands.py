"""Console scripts that run one node each in its own process, the way ``ros2 run`` runs a node
(``--ros-args`` with ``--params-file``, ``-p name:=value``, remaps, ``__node:=``, ``__ns:=``):

    tal-planner-node  [--ros-args ...]     planner (lifecycle; tal_planner.ros.planner_node.main)
    tal-decision-node [--ros-args ...]     decision (lifecycle; tal_planner.ros.decision_node.main)
    (tal-sim-vehicle, the simulated vehicle, is sim_vehicle.cli)
    tal-record [-o OUT] (-a | --tal | TOPIC ...) [-d S] [-b SIZE] [--ros-args ...]   MCAP recorder (rosbag2
                                           layout; -d/-b split into numbered files)

SIGINT / SIGTERM end every one of them with exit status 0 (the recorder finishes its bag
first). See docs/ros.md ("Running the nodes as separate processes").
"""
from __future__ import annotations

import argparse
import sys
import time
from datetime import datetime
from pathlib import Path


# --------------------------------------------------------------------------- recorder

def _record_parser(exclude_default) -> argparse.ArgumentParser:
    """tal-record's argument parser (the behaviour: `record_main`)."""
    ap = argparse.ArgumentParser(
        prog="tal-record", description="Record ROS 2 topics into an MCAP bag (rosbag2 layout) until "
        "SIGINT/SIGTERM. Log times are the node's clock: sim time (/clock) with "
        "--ros-args -p use_sim_time:=true, else wall time.")
    ap.add_argument("topics", nargs="*", help="topics to record (type from tal_msgs_py or discovery)")
    ap.add_argument("-a", "--all", action="store_true", help="record every discovered topic "
                    f"(except {', '.join(exclude_default)} and hidden ones)")
    ap.add_argument("--tal", action="store_true", help="record the TAL topics (the set tal-demo records)")
    ap.add_argument("-o", "--output", default=None,
                    help="bag path: NAME.mcap (one file) or a directory (rosbag2 layout); "
                         "default bags/<timestamp>.mcap")
    ap.add_argument("--exclude", default="", help="with -a: comma-separated topics not to record")
    ap.add_argument("--compression", choices=("none", "zstd", "lz4"), default="none")
    ap.add_argument("--max-duration", type=float, default=0.0, help="stop after this many wall seconds (0: never)")
    ap.add_argument("-d", "--max-bag-duration", type=float, default=0.0, metavar="S",
                    help="split: a new numbered file after S seconds of log time (sim time with use_sim_time)")
    ap.add_argument("-b", "--max-bag-size", default="0", metavar="SIZE",
                    help="split: a new numbered file once a file holds SIZE (bytes, or 50M, 1G, 64KiB)")
    ap.epilog = ("Topic names are resolved in the recorder's namespace (--ros-args -r __ns:=/vehicle2 records "
                 "/vehicle2/vehicle/state for vehicle/state); the bag holds the resolved names.")
    return ap


def record_main(args=None) -> int:
    """``tal-record``: record topics into an MCAP bag (rosbag2 layout) until SIGINT/SIGTERM (or
    ``--max-duration``); the bag is finished (summary, index, metadata) before the exit (0)."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from tal_planner.ros.demo.system import record_topics
    from tal_planner.ros.recorder import DEFAULT_EXCLUDE, BagRecorder
    from tal_planner.ros.runner import Spinner, StopFlag, init_rclpy

    from rclpy.utilities import remove_ros_args
    # the options are parsed before rclpy.init: --help (and a bad option) answer without starting ROS
    argv = remove_ros_args(args=list(sys.argv if args is None else args))
    ap = _record_parser(DEFAULT_EXCLUDE)
    a = ap.parse_args(argv[1:])
    if not (a.topics or a.all or a.tal):
        ap.error("give topics, -a/--all or --tal")
    stop = StopFlag().install()
    init_rclpy(args)
    from tal_planner.ros.recorder import parse_size
    try:
        max_size = parse_size(a.max_bag_size)
    except ValueError as exc:
        ap.error(f"--max-bag-size: {exc}")
    if not (a.max_bag_duration >= 0 and a.max_bag_duration < float("inf")):
        ap.error(f"--max-bag-duration must be a finite number >= 0, got {a.max_bag_duration}")
    if a.all:
        topics = None
    else:
        topics = list(a.topics)
        if a.tal:
            topics += [t for t in record_topics() if t[0] not in a.topics]
    out = Path(a.output) if a.output else Path("bags") / (datetime.now().strftime("%Y%m%d-%H%M%S") + ".mcap")
    node = rclpy.create_node("tal_recorder")
    ex = SingleThreadedExecutor()
    ex.add_node(node)
    spinner = Spinner(ex, name="tal-recorder-executor", period_s=0.05)
    log = node.get_logger()
    rec = None
    status = 0
    try:
        exclude = tuple(DEFAULT_EXCLUDE) + tuple(t for t in a.exclude.split(",") if t)
        rec = BagRecorder(str(out), node, topics=topics, exclude=exclude, compression=a.compression,
                          max_bag_duration_s=a.max_bag_duration, max_bag_size_bytes=max_size)
        clock = "sim time (/clock)" if node.get_parameter("use_sim_time").value else "wall time"
        split = "".join([f", a new file every {a.max_bag_duration:g} s" if a.max_bag_duration > 0 else "",
                         f", a new file past {max_size} bytes" if max_size > 0 else ""])
        log.info(f"recording to {rec.path} ({'all topics' if topics is None else len(topics)} topics; "
                 f"log times: {clock}{split})")
        t_end = time.monotonic() + a.max_duration if a.max_duration > 0 else None
        while not stop.wait(0.2):
            if t_end is not None and time.monotonic() > t_end:
                break
            if not spinner.alive():
                break
    except (FileExistsError, OSError) as exc:
        log.error(f"cannot record: {exc}")
        status = 1
    except KeyboardInterrupt:
        pass
    finally:
        spinner.stop()
        if rec is not None:
            counts = rec.close()
            print(f"tal-record: {stop.name + ': ' if stop.name else ''}bag {rec.path} finished, "
                  f"{sum(counts.values())} messages", flush=True)
            if len(rec.paths) > 1 or rec.paths[0] != Path(rec.path):
                print(f"  {len(rec.paths)} file{'s' if len(rec.paths) > 1 else ''}: "
                      + ", ".join(p.name for p in rec.paths), flush=True)
            for t, n in sorted(counts.items()):
                print(f"  {t}: {n}", flush=True)
        try:
            node.destroy_node()
        except Exception:  # noqa: BLE001
            pass
        rclpy.try_shutdown()
    return status


if __name__ == "__main__":  # python -m tal_planner.ros.commands ...  (tal-record)
    sys.exit(record_main())
