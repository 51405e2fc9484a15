"""MCAP recording the way rosbag2 does it, without rosbag2.

rosbag2 (``ros2 bag``) is not available as PyPI wheels; this module writes the same
files with the ``mcap`` library:

* MCAP header profile ``ros2``, library ``tal_planner recorder (rosbag2-compatible)``;
* one schema per message type, name ``pkg/msg/Name``, encoding ``ros2msg``, data = the
  top-level ``.msg`` text followed, for every (transitive) dependency, by
  ``"\\n" + "=" * 80 + "\\nMSG: pkg/Name\\n" + <its .msg text>`` (the rosbag2 form),
  with the ``.msg`` files read from ``<prefix>/share/<pkg>/msg/``;
* channels with message encoding ``cdr`` and metadata ``offered_qos_profiles`` (the
  YAML list rosbag2 writes) and ``topic_type_hash`` (RIHS01) when known;
* messages with ``log_time`` / ``publish_time`` in integer nanoseconds;
* a ``rosbag2`` metadata record (``serialized_metadata``, ``ros_distro``) and, for the
  directory layout, a ``metadata.yaml`` (rosbag2 format version 9) beside the file.

A path ending in ``.mcap`` gives a single file; any other path gives a rosbag2 bag
directory ``<path>/metadata.yaml`` + ``<path>/<name>_0.mcap``. Both are read by
``rosbags`` (``AnyReader([path])``) and by ``mcap-ros2-support``.

``McapBagWriter`` / ``write_bag`` write messages without a node (reference bags);
``BagRecorder`` subscribes with an rclpy node and records what it receives.

Crash safety: the writer uses small chunks (64 KiB) and ``BagRecorder`` flushes the chunk in
progress to the file every ``flush_period_s`` (0.5 s, a wall-clock thread, so a held sim
clock does not stop it). A recorder killed at any moment leaves a file holding every message
received up to the last flush; its summary and footer are missing, which ``rosbags`` refuses,
so ``tal-bag-recover`` (``bag_recover.recover``) rewrites the readable records into a complete
bag, and ``replay.read_bag`` salvages such a file by itself.
"""
from __future__ import annotations

import collections
import threading
import time
from pathlib import Path
from typing import Sequence


# the message types and the bag writers live in interfaces and mcap_bag; importable from here too
from tal_planner.ros.interfaces import (find_interface_file, get_message_class, installed_ros_distro,  # noqa: F401
                                        message_definition, split_type, type_hash, type_name_of)
from tal_planner.ros.mcap_bag import (McapBagWriter, SplitBagWriter, default_qos_for, offered_qos_yaml,  # noqa: F401
                                      parse_size, write_bag)

__all__ = [
    "McapBagWriter", "SplitBagWriter", "write_bag", "BagRecorder", "parse_size",
    "message_definition", "type_name_of", "get_message_class", "find_interface_file",
    "type_hash", "offered_qos_yaml",
]

#: topics BagRecorder does not record when it discovers topics (like rosbag2's defaults)
DEFAULT_EXCLUDE = ("/rosout", "/parameter_events")



# --------------------------------------------------------------------------- recorder

class BagRecorder:
    """Record topics of a running ROS graph into an MCAP bag (rosbag2 layout).

    ``BagRecorder(path, node)`` records every topic it discovers (checked every
    ``discovery_period_s`` on the node's executor, minus ``exclude``);
    ``BagRecorder(path, node, topics=[(topic, type), ...])`` records just those (a bare
    topic name has its type looked up in ``tal_msgs_py.TOPIC_TYPES`` or discovered). Names are
    resolved in the node's namespace (and its remaps), like any subscription's: a recorder in
    ``/vehicle2`` given ``vehicle/state`` records ``/vehicle2/vehicle/state``; the bag, ``counts``,
    ``topics`` and ``close()`` hold the resolved names, and ``wait_for`` resolves its keys.

    Subscriptions take the serialised CDR bytes (``raw=True``) and keep a deep
    keep-last history (``depth``). Their QoS is adapted to the publishers (like
    rosbag2): reliable unless a publisher is best-effort, transient_local when every
    publisher is (so latched plans and decisions published before the recorder started
    are recorded too). log_time is the node's clock at reception (sim time when the
    node has ``use_sim_time``; with /clock recorded, the time of the latest /clock recorded,
    so a /clock message is logged at its own time), publish_time the publisher's source
    timestamp.

    The node must be spun by an executor (in any thread). ``close()`` stops recording,
    flushes and returns the counts per topic. ``max_bag_duration_s`` [s of log time] /
    ``max_bag_size_bytes`` > 0 split the bag into numbered files (``SplitBagWriter``; ``paths``).
    """

    def __init__(self, path, node, topics: Sequence | None = None, *, depth: int = 5000,
                 discovery_period_s: float = 0.1, exclude: Sequence[str] = DEFAULT_EXCLUDE,
                 compression: str = "none", flush_period_s: float = 0.5, max_bag_duration_s: float = 0.0,
                 max_bag_size_bytes: int = 0):
        self.node = node
        self.flush_period_s = float(flush_period_s)
        self._queue: collections.deque = collections.deque()   # before any subscription exists
        self._received: dict[str, int] = {}
        self._last_clock_ns = 0                # sim time of the latest /clock recorded
        self._count_lock = threading.Lock()
        self.depth = int(depth)
        self.exclude = {node.resolve_topic_name(t) for t in exclude}  # as discovered: resolved
        self._lock = threading.RLock()
        if max_bag_duration_s > 0 or max_bag_size_bytes > 0:  # numbered files (SplitBagWriter)
            self._writer = SplitBagWriter(path, max_duration_s=max_bag_duration_s,
                                          max_size_bytes=max_bag_size_bytes, compression=compression)
        else:
            self._writer = McapBagWriter(path, compression=compression)
        self.path = self._writer.path
        self._subs: dict[str, object] = {}
        self._types: dict[str, str] = {}
        self._pending: dict[str, str | None] = {}
        self._timer = None
        self._closed = False
        self.all_topics = topics is None
        if topics is not None:
            from tal_msgs_py import TOPIC_TYPES, topic_key
            items = [(item, TOPIC_TYPES.get(topic_key(item) or item)) if isinstance(item, str) else tuple(item)
                     for item in topics]
            items = [(node.resolve_topic_name(t), typ) for t, typ in items]
            # /clock subscribed first: the executor serves ready subscriptions in creation order,
            # so a /clock and the state published after it in the same wake-up are taken in that
            # order (sim-time log times: the state is logged at its own /clock, not the one before)
            for topic, typ in sorted(items, key=lambda it: it[0] != "/clock"):
                if typ is not None:
                    self._subscribe(topic, typ)
                else:
                    self._pending[topic] = None
        if self.all_topics or self._pending:
            self._discover()
            self._timer = node.create_timer(discovery_period_s, self._discover)
        self._flush_stop = threading.Event()
        self._flusher = threading.Thread(target=self._write_loop, name="bag-writer", daemon=True)
        self._flusher.start()

    def _write_loop(self) -> None:
        """Writer thread: moves received messages from the queue into the file (the executor's
        callback only stamps and queues them) and flushes every ``flush_period_s``."""
        last_flush = time.monotonic()
        while not self._flush_stop.wait(0.02):
            try:
                self._drain()
                if self.flush_period_s > 0 and time.monotonic() - last_flush >= self.flush_period_s:
                    last_flush = time.monotonic()
                    self.flush()
            except Exception as exc:  # noqa: BLE001 - keep recording
                self.node.get_logger().error(f"recorder: write/flush failed: {exc!r}")

    def _drain(self) -> None:
        with self._lock:
            q = self._queue
            while q:
                topic, data, log_ns, pub_ns = q.popleft()
                if not self._closed:
                    self._writer.write_serialized(topic, data, log_ns, pub_ns)

    def flush(self) -> None:
        """Write everything received so far to the file (see McapBagWriter.flush)."""
        self._drain()
        with self._lock:
            if not self._closed:
                self._writer.flush()

    # -- subscriptions
    def _qos_for(self, topic: str):
        from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
        pubs = self.node.get_publishers_info_by_topic(topic)
        if pubs:
            best_effort = any(p.qos_profile.reliability == ReliabilityPolicy.BEST_EFFORT for p in pubs)
            latched = all(p.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL for p in pubs)
        else:
            spec = default_qos_for(topic)
            best_effort = bool(spec and spec.reliability == "best_effort")
            latched = bool(spec and spec.durability == "transient_local")
        return QoSProfile(
            history=HistoryPolicy.KEEP_LAST, depth=self.depth,
            reliability=ReliabilityPolicy.BEST_EFFORT if best_effort else ReliabilityPolicy.RELIABLE,
            durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE)

    def _subscribe(self, topic: str, type_name: str) -> bool:
        with self._lock:
            if self._closed or topic in self._subs:
                return False
            try:
                cls = get_message_class(type_name)
            except (ImportError, AttributeError, ValueError) as exc:
                self.node.get_logger().warning(f"recorder: cannot record {topic} [{type_name}]: {exc}")
                return False
            self._types[topic] = "/".join(split_type(type_name))
            qos = self._qos_for(topic)

            def callback(data, info, _topic=topic):
                self._on_message(_topic, data, info)

            self._subs[topic] = self.node.create_subscription(cls, topic, callback, qos, raw=True)
            # like rosbag2, the channel exists from subscription on (also if it stays silent)
            offered = [p.qos_profile for p in self.node.get_publishers_info_by_topic(topic)]
            self._writer.add_topic(topic, self._types[topic], offered or [qos])
            return True

    def _discover(self) -> None:
        if self._closed:
            return
        for topic, types in sorted(self.node.get_topic_names_and_types(), key=lambda tt: tt[0] != "/clock"):
            if not types:
                continue
            if self.all_topics:
                if topic in self.exclude or topic in self._subs:
                    continue
                if any(part.startswith("_") for part in topic.split("/") if part):
                    continue                            # hidden topics
                self._subscribe(topic, types[0])
            elif topic in self._pending:
                if self._subscribe(topic, types[0]):
                    del self._pending[topic]

    def _on_message(self, topic: str, data: bytes, info) -> None:
        # log time = the node's clock at reception; without sim time that is the system clock,
        # read directly (25 us less per message than rclpy's clock call). With sim time and /clock
        # recorded, the log times follow the recorded /clock: a /clock message is logged at its
        # own time and any other message at the latest /clock recorded. (The node's own clock
        # comes from rclpy's keep-last /clock subscription, which runs ahead of a backlog of
        # recorded messages: seen 6 s of sim time ahead with the vehicle at rate 0.)
        clock = self.node.get_clock()
        if clock.ros_time_is_active:
            if topic == "/clock":
                c = self._clock_ns(data)
                if c is not None:
                    self._last_clock_ns = c
            log_ns = self._last_clock_ns or clock.now().nanoseconds
        else:
            log_ns = time.time_ns()
        pub_ns = None
        if isinstance(info, dict):
            pub_ns = info.get("source_timestamp") or None
        if self._closed:
            return
        self._queue.append((topic, data, log_ns, pub_ns))
        with self._count_lock:
            self._received[topic] = self._received.get(topic, 0) + 1

    @staticmethod
    def _clock_ns(data: bytes) -> int | None:
        from rclpy.serialization import deserialize_message
        from rosgraph_msgs.msg import Clock
        try:
            c = deserialize_message(data, Clock).clock
        except Exception:  # noqa: BLE001 - not a Clock after all: the node clock then
            return None
        return int(c.sec) * 1_000_000_000 + int(c.nanosec)

    # -- reporting / closing
    @property
    def counts(self) -> dict[str, int]:
        """Messages recorded so far per topic (subscribed topics with none show 0): received,
        whether already in the file or still queued for the writer thread."""
        with self._count_lock:
            out = {t: 0 for t in list(self._subs)}
            out.update(self._received)
            return out

    @property
    def paths(self) -> list[Path]:
        """The bag's .mcap files (one unless split)."""
        w = self._writer
        return list(w.paths) if isinstance(w, SplitBagWriter) else [w.mcap_path]

    @property
    def topics(self) -> dict[str, str]:
        """Subscribed topic -> type."""
        return dict(self._types)

    def wait_for(self, expected: dict[str, int], timeout_s: float = 10.0) -> bool:
        """Block until at least ``expected[topic]`` messages were recorded on each topic (names
        resolved in the node's namespace: ``{"abort/plan": 1}`` waits for ``/<ns>/abort/plan``)."""
        from tal_planner.ros.runner import wait_for
        expected = {self.node.resolve_topic_name(t): n for t, n in expected.items()}
        return bool(wait_for(lambda: all(self.counts.get(t, 0) >= n for t, n in expected.items()), timeout_s))

    def close(self) -> dict[str, int]:
        """Stop recording, finish the bag, return the counts per topic."""
        self._flush_stop.set()
        if self._flusher is not None and self._flusher is not threading.current_thread():
            self._flusher.join(5.0)
        with self._lock:
            if self._closed:
                return self.counts
            if self._timer is not None:
                self.node.destroy_timer(self._timer)
            for sub in self._subs.values():
                self.node.destroy_subscription(sub)
            self._drain()
            self._closed = True
            return self._writer.close()

    def summary(self) -> str:
        return "\n".join(f"{t}: {n}" for t, n in sorted(self.counts.items()))

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
