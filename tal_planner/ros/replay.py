"""Replay of MCAP bags (as written by ``tal_planner.ros.recorder`` or rosbag2) on sim time.

``BagReplayer(path, node, rate=1.0)`` republishes every recorded topic with the installed
message types (``rclpy.serialization.deserialize_message`` on the CDR bytes, the class from
``rosidl_runtime_py.utilities.get_message`` when available, else ``importlib``), paced by
the recorded ``log_time`` divided by ``rate`` (``rate=None`` / ``"as_fast_as_possible"`` /
``math.inf``: no pacing). It drives sim time: the recorded ``/clock`` messages are
republished as they are; a bag without ``/clock`` gets ``/clock`` synthesised from the
log times (one Clock before each message whose time advanced). Consumers run with
``use_sim_time:=true``.

Publishers use the first recorded ``offered_qos_profiles`` entry of each topic, with the
history deepened to at least ``depth`` so that fast replay does not overwrite samples
before reliable delivery.

Names: a bag holds resolved (fully qualified) names, ``/vehicle/state`` for a recording in the
root namespace (every bag before the names became relative, and the committed ones under
``bags/``), ``/vehicle2/vehicle/state`` for one in ``/vehicle2``. The replayer publishes each
recorded name made relative to ``bag_namespace`` again (``tal_msgs_py.relative_name``:
``/vehicle/state`` -> ``vehicle/state``), so it resolves in the replaying node's namespace and
remaps: ``tal-replay BAG --ros-args -r __ns:=/vehicle2`` drives a stack in ``/vehicle2`` from a
root-namespace bag, ``--bag-namespace /vehicle2`` takes a ``/vehicle2`` recording back to the
root (or to any other namespace). ``/clock``, ``/diagnostics``, ``/rosout`` stay absolute.
``counts`` and ``publishers`` are keyed by the recorded names.
"""
from __future__ import annotations

import math
import threading
import time
from pathlib import Path
from typing import Iterator, Sequence

import yaml
from mcap.reader import make_reader

from tal_planner.ros.recorder import get_message_class

__all__ = ["BagReplayer", "read_bag", "bag_files", "AS_FAST_AS_POSSIBLE"]

AS_FAST_AS_POSSIBLE = "as_fast_as_possible"
CLOCK_TOPIC = "/clock"


def bag_files(path) -> list[Path]:
    """The .mcap file(s) of a bag: the file itself, or a rosbag2 directory's files."""
    path = Path(path)
    if path.is_file():
        return [path]
    meta = path / "metadata.yaml"
    if meta.is_file():
        info = yaml.safe_load(meta.read_text())["rosbag2_bagfile_information"]
        return [path / p for p in info.get("relative_file_paths", [])]
    return sorted(path.glob("*.mcap"))


def _iter_raw(path) -> Iterator[tuple]:
    """(channel, schema, message) in log-time order over all files of the bag."""
    from tal_planner.ros.bag_recover import is_complete, iter_salvaged
    for f in bag_files(path):
        if not is_complete(f):  # a killed recorder's file: what was flushed (bag_recover)
            yield from iter_salvaged(f)
            continue
        with open(f, "rb") as fh:
            reader = make_reader(fh)
            for schema, channel, message in reader.iter_messages(log_time_order=True):
                yield channel, schema, message


def read_bag(path, *, deserialize: bool = True) -> Iterator[tuple]:
    """Yield ``(topic, type_name, msg, log_time_ns, publish_time_ns)`` in log-time order.

    ``msg`` is the installed message type (``deserialize=True``) or the CDR bytes.
    """
    from rclpy.serialization import deserialize_message
    classes: dict[str, type] = {}
    for channel, schema, message in _iter_raw(path):
        type_name = schema.name if schema is not None else ""
        data = message.data
        if deserialize:
            cls = classes.get(type_name) or classes.setdefault(type_name, get_message_class(type_name))
            data = deserialize_message(data, cls)
        yield channel.topic, type_name, data, message.log_time, message.publish_time


def _qos_from_metadata(text: str, depth: int):
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
    prof = {}
    try:
        items = yaml.safe_load(text) if text else None
        if isinstance(items, list) and items:
            prof = items[0]
    except yaml.YAMLError:
        prof = {}

    def pick(value, enum, default, ints):
        if isinstance(value, int):
            return ints.get(value, default)
        if isinstance(value, str) and value.upper() in enum.__members__:
            v = enum.__members__[value.upper()]
            return default if v.name in ("SYSTEM_DEFAULT", "UNKNOWN", "BEST_AVAILABLE") else v
        return default

    rel = pick(prof.get("reliability"), ReliabilityPolicy, ReliabilityPolicy.RELIABLE,
               {1: ReliabilityPolicy.RELIABLE, 2: ReliabilityPolicy.BEST_EFFORT})
    dur = pick(prof.get("durability"), DurabilityPolicy, DurabilityPolicy.VOLATILE,
               {1: DurabilityPolicy.TRANSIENT_LOCAL, 2: DurabilityPolicy.VOLATILE})
    return QoSProfile(history=HistoryPolicy.KEEP_LAST,
                      depth=max(int(prof.get("depth", 0) or 0), int(depth)),
                      reliability=rel, durability=dur)


class BagReplayer:
    """Republish a recorded bag on sim time.

    ``play()`` blocks until the bag is replayed (or ``stop()``); ``start()`` runs it in a
    background thread (``join()`` waits). The node must be spun by an executor if anything
    in it needs callbacks; publishing itself does not.

    Args:
        path: .mcap file or rosbag2 bag directory.
        node: rclpy node that owns the publishers.
        rate: playback speed factor; ``None``, ``"as_fast_as_possible"`` or ``math.inf``
            publish without pacing.
        topics: only these topics (default all).
        publish_clock: synthesise /clock from log times when the bag has none.
        wait_for_subscribers_s: before playing, wait up to this long until every
            publisher has at least ``min_subscribers`` matched subscriptions (then
            ``settle_s`` more, for the readers' side of the discovery).
        depth: minimum publisher history depth.
        start_s, end_s: replay only messages with log times in [start_s, end_s] (seconds on the
            bag's time axis: sim time for bags recorded on sim time).
        bag_namespace: the namespace the bag was recorded in (default the root): recorded names
            are published relative to it (see the module's docstring).
        inject_failure: ``(t_failure_s, engine, failure_id)``: publish an EngineFailure on
            vehicle/engine_failure right before the first replayed /vehicle/state whose t_s
            is past t_failure_s (the vehicle's order: its state at the failure, then the event);
            ``injected`` is then True.
    """

    def __init__(self, path, node, rate=1.0, *, topics: Sequence[str] | None = None,
                 publish_clock: bool = True, wait_for_subscribers_s: float = 0.0,
                 depth: int = 1000, deserialize: bool = True, min_subscribers: int = 1,
                 settle_s: float = 0.0, start_s: float | None = None, end_s: float | None = None,
                 inject_failure: tuple | None = None, bag_namespace: str = "/"):
        import tal_msgs_py as T
        self.path = Path(path)
        self.bag_namespace = bag_namespace
        self.node = node
        if rate in (None, AS_FAST_AS_POSSIBLE) or (isinstance(rate, float) and math.isinf(rate)):
            self.rate = math.inf
        else:
            self.rate = float(rate)
            if self.rate <= 0:
                raise ValueError("rate must be > 0 (or None / 'as_fast_as_possible')")
        self.topics = set(topics) if topics is not None else None
        self.wait_for_subscribers_s = float(wait_for_subscribers_s)
        self.min_subscribers = int(min_subscribers)
        self.settle_s = float(settle_s)
        self.matched: bool | None = None  # after the wait: every publisher had its subscribers
        self.start_ns = None if start_s is None else int(round(start_s * 1e9))
        self.end_ns = None if end_s is None else int(round(end_s * 1e9))
        self.inject_failure = tuple(inject_failure) if inject_failure else None
        self.injected = False
        self.deserialize = deserialize
        self.counts: dict[str, int] = {}
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.done = threading.Event()

        # channels: topic -> (type, qos) from the bag summary
        self._channels: dict[str, tuple[str, str]] = {}
        for f in bag_files(self.path):
            with open(f, "rb") as fh:
                summary = make_reader(fh).get_summary()
            if summary is None:
                continue
            for ch in summary.channels.values():
                if self.topics is not None and ch.topic not in self.topics \
                        and T.relative_name(ch.topic, bag_namespace) not in self.topics:
                    continue
                schema = summary.schemas.get(ch.schema_id)
                self._channels.setdefault(
                    ch.topic, (schema.name if schema else "", ch.metadata.get("offered_qos_profiles", "")))
        self._classes = {t: get_message_class(typ) for t, (typ, _) in self._channels.items()}
        # recorded name -> the relative name it is published under
        self._names = {t: T.relative_name(t, bag_namespace) for t in self._channels}
        self._pubs = {t: node.create_publisher(self._classes[t], self._names[t], _qos_from_metadata(q, depth))
                      for t, (typ, q) in self._channels.items()}
        self._fail_pub = None
        self._fail_topic = node.resolve_topic_name(T.ENGINE_FAILURE)
        if self.inject_failure:
            from tal_msgs.msg import EngineFailure
            self._fail_cls = EngineFailure
            recorded = [t for t, rel in self._names.items() if rel == T.ENGINE_FAILURE]
            if recorded:
                self._fail_topic = recorded[0]
            self._fail_pub = self._pubs[recorded[0]] if recorded else node.create_publisher(
                EngineFailure, T.ENGINE_FAILURE, T.qos_for_topic(T.ENGINE_FAILURE))
        self._state_topics = {t for t, rel in self._names.items() if rel == T.VEHICLE_STATE}
        self.synthesise_clock = publish_clock and CLOCK_TOPIC not in self._channels
        self._clock_pub = None
        if self.synthesise_clock:
            from rosgraph_msgs.msg import Clock
            from tal_msgs_py import qos_profile
            self._clock_cls = Clock
            self._clock_pub = node.create_publisher(Clock, CLOCK_TOPIC, qos_profile("clock"))

    @property
    def publishers(self) -> dict:
        return dict(self._pubs)

    def _wait_for_subscribers(self) -> None:
        if self.wait_for_subscribers_s <= 0:
            return
        deadline = time.monotonic() + self.wait_for_subscribers_s
        self.matched = False
        while time.monotonic() < deadline and not self._stop.is_set():
            if all(p.get_subscription_count() >= self.min_subscribers for p in self._pubs.values()):
                self.matched = True
                self._stop.wait(self.settle_s)
                return
            time.sleep(0.01)

    def _publish_clock(self, t_ns: int) -> None:
        msg = self._clock_cls()
        msg.clock.sec, msg.clock.nanosec = divmod(int(t_ns), 1_000_000_000)
        self._clock_pub.publish(msg)

    def play(self) -> dict[str, int]:
        """Replay the bag in this thread; returns the counts published per topic."""
        from rclpy.serialization import deserialize_message
        self._wait_for_subscribers()
        t0_bag = None
        t0_wall = time.monotonic()
        last_clock = None
        try:
            for channel, _schema, message in _iter_raw(self.path):
                if self._stop.is_set():
                    break
                topic = channel.topic
                if topic not in self._pubs:
                    continue
                if self.start_ns is not None and message.log_time < self.start_ns:
                    continue
                if self.end_ns is not None and message.log_time > self.end_ns:
                    break
                if t0_bag is None:
                    t0_bag = message.log_time
                if math.isfinite(self.rate):
                    due = t0_wall + (message.log_time - t0_bag) * 1e-9 / self.rate
                    while not self._stop.is_set():
                        dt = due - time.monotonic()
                        if dt <= 0:
                            break
                        self._stop.wait(min(dt, 0.05))
                if self._clock_pub is not None and (last_clock is None or message.log_time > last_clock):
                    self._publish_clock(message.log_time)
                    last_clock = message.log_time
                data = message.data
                msg = deserialize_message(data, self._classes[topic]) if self.deserialize else data
                if self.inject_failure and not self.injected and topic in self._state_topics:
                    st = msg if self.deserialize else deserialize_message(data, self._classes[topic])
                    if st.t_s > self.inject_failure[0] + 1e-9:
                        self._inject(message.log_time)
                self._pubs[topic].publish(msg)
                self.counts[topic] = self.counts.get(topic, 0) + 1
        finally:
            self.done.set()
        return dict(self.counts)

    def _inject(self, log_time_ns: int) -> None:
        t, engine, fid = self.inject_failure
        m = self._fail_cls()
        m.header.stamp.sec, m.header.stamp.nanosec = divmod(int(log_time_ns), 1_000_000_000)
        m.t_failure_s, m.engine, m.failure_id = float(t), int(engine), int(fid)
        self._fail_pub.publish(m)
        self.injected = True
        self.counts[self._fail_topic] = self.counts.get(self._fail_topic, 0) + 1

    def start(self) -> "BagReplayer":
        """Replay in a background thread."""
        self._thread = threading.Thread(target=self.play, name="bag-replay", daemon=True)
        self._thread.start()
        return self

    def join(self, timeout: float | None = None) -> dict[str, int]:
        if self._thread is not None:
            self._thread.join(timeout)
        return dict(self.counts)

    def stop(self) -> None:
        self._stop.set()
        self.join()

    def wait_for_acked(self, timeout_s: float = 5.0) -> bool:
        """Wait until reliable subscribers acknowledged everything published."""
        from rclpy.duration import Duration
        ok = True
        for p in self._pubs.values():
            try:
                ok = p.wait_for_all_acked(Duration(seconds=timeout_s)) and ok
            except Exception:  # noqa: BLE001 - best-effort publishers
                pass
        return ok

    def destroy(self) -> None:
        """Remove the publishers from the node."""
        self.stop()
        extra = [p for p in (self._clock_pub, self._fail_pub) if p is not None and p not in self._pubs.values()]
        for p in list(self._pubs.values()) + extra:
            self.node.destroy_publisher(p)
        self._pubs.clear()
        self._clock_pub = None


def _parser():
    """tal-replay's argument parser (its options: `main`)."""
    import argparse
    ap = argparse.ArgumentParser(prog="tal-replay", description=main.__doc__.split("\n")[0])
    ap.add_argument("bag", help="MCAP file or rosbag2 directory")
    ap.add_argument("--rate", type=float, default=1.0, help="playback speed factor (default 1)")
    ap.add_argument("--fast", action="store_true", help="as fast as possible")
    ap.add_argument("--topics", help="comma-separated topics to replay (default: all)")
    ap.add_argument("--wait-for-subscribers", nargs="?", type=int, const=1, default=0, metavar="N",
                    help="before playing, wait until every replayed topic has at least N subscribers "
                         "(default 1): volatile samples published before a reader matched are lost to it")
    ap.add_argument("--start", type=float, default=None, metavar="S",
                    help="replay from this log time [s] (the bag's time axis: sim time)")
    ap.add_argument("--end", type=float, default=None, metavar="S", help="replay up to this log time [s]")
    ap.add_argument("--inject-failure", default=None, metavar="T[:ENGINE]",
                    help="publish an EngineFailure (engine ENGINE, default 1) at flight time T [s]: right "
                         "before the first replayed /vehicle/state with t_s > T")
    ap.add_argument("--bag-namespace", default="/", metavar="NS",
                    help="namespace the bag was recorded in (default /): its names are published relative "
                         "to it, so they resolve in this node's namespace (--ros-args -r __ns:=/vehicle2)")
    ap.add_argument("--failure-id", type=int, default=1, help="failure_id of the injected failure (default 1)")
    ap.add_argument("--wait-timeout", type=float, default=60.0,
                    help="with --wait-for-subscribers: play anyway after this many wall seconds (default 60)")
    return ap


def _checked(args) -> tuple:
    """(the failure to inject or None, '' or why the arguments are refused): the bag exists and is
    MCAP, the rate, the injected failure, the time range, the subscriber count."""
    if not bag_files(args.bag):
        return None, f"no MCAP bag at {args.bag!r}"
    from tal_planner.ros.bag_recover import MAGIC
    for f in bag_files(args.bag):
        try:
            with open(f, "rb") as fh:
                ok = fh.read(len(MAGIC)) == MAGIC
        except OSError as exc:
            return None, f"cannot read {f}: {exc}"
        if not ok:
            return None, f"{f} is not an MCAP file"
    if not args.fast and not (args.rate > 0 and math.isfinite(args.rate)):
        return None, f"--rate must be a positive number, got {args.rate}"
    inject = None
    if args.inject_failure:
        try:
            t_s, _, eng = args.inject_failure.partition(":")
            inject = (float(t_s), int(eng or 1), int(args.failure_id))
        except ValueError:
            inject = None
        if inject is None or not math.isfinite(inject[0]) or not 1 <= inject[1] <= 3 or inject[2] < 1:
            return None, (f"--inject-failure T[:ENGINE] (engine 1..3, --failure-id >= 1), "
                          f"got {args.inject_failure!r}")
    if args.start is not None and args.end is not None and args.end < args.start:
        return None, "--end before --start"
    if args.wait_for_subscribers < 0:
        return None, "--wait-for-subscribers must be >= 0"
    return inject, ""


def main(argv=None) -> int:
    """`tal-replay BAG [--rate R | --fast] [--topics a,b] [--wait-for-subscribers [N]]
    [--start S] [--end S] [--inject-failure T[:ENGINE]] [--bag-namespace NS] [--ros-args ...]`: republish a recorded bag (on sim time: /clock from the recording) into
    the live ROS graph, e.g. to drive a planner node from a recorded ascent. Exit 2 on a bad
    argument or a missing bag; 0 when played (or stopped by SIGINT/SIGTERM)."""
    import sys

    from tal_planner.ros.runner import StopFlag, init_rclpy

    argv = list(sys.argv if argv is None else ["tal-replay", *argv])
    from rclpy.utilities import remove_ros_args
    args = _parser().parse_args(remove_ros_args(args=argv)[1:])
    inject, why = _checked(args)
    if why:
        sys.stderr.write(f"tal-replay: error: {why}\n")
        return 2
    import rclpy
    stop = StopFlag().install()
    init_rclpy(argv)
    node = rclpy.create_node("tal_replay")
    topics = [t.strip() for t in args.topics.split(",")] if args.topics else None
    n = args.wait_for_subscribers
    rep = BagReplayer(args.bag, node, None if args.fast else args.rate, topics=topics,
                      wait_for_subscribers_s=args.wait_timeout if n > 0 else 0.0, min_subscribers=max(n, 1),
                      settle_s=0.5, start_s=args.start, end_s=args.end, inject_failure=inject,
                      bag_namespace=args.bag_namespace)
    try:
        if n > 0:
            print(f"tal-replay: waiting for {n} subscriber(s) on each of {len(rep.publishers)} topics", flush=True)
        rep.start()
        while not rep.done.wait(0.1):
            if stop.is_set():
                break
        rep.stop()
        if rep.matched is False:
            print(f"tal-replay: warning: not every topic had {n} subscriber(s) after {args.wait_timeout:g} s; "
                  "played anyway", flush=True)
        if inject is not None and not rep.injected:
            print(f"tal-replay: warning: no replayed /vehicle/state after t = {inject[0]:g} s: "
                  "the failure was not injected", flush=True)
        counts = dict(rep.counts)
        print(f"tal-replay: {stop.name + ': stopped; ' if stop.name else ''}republished "
              f"{sum(counts.values())} messages from {args.bag}: "
              + ", ".join(f"{t} {c}" for t, c in sorted(counts.items())), flush=True)
        rep.wait_for_acked(2.0)
    finally:
        rep.destroy()
        node.destroy_node()
        rclpy.try_shutdown()
        stop.uninstall()
    return 0


if __name__ == "__main__":
    import sys as _sys
    _sys.exit(main())
