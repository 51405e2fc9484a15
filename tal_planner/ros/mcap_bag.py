"""MCAP bags the way rosbag2 writes them, without rosbag2 or a node (see `recorder` for the
format): `McapBagWriter` (one file, or a bag directory with metadata.yaml), `SplitBagWriter`
(split by duration or size, like `ros2 bag record --max-bag-duration/--max-bag-size`),
`write_bag` (reference bags), the offered-QoS metadata rosbag2 writes per channel.
"""
from __future__ import annotations

import re
from pathlib import Path
from typing import Iterable
import yaml
from mcap.writer import CompressionType, Writer as _McapWriter

from tal_planner.ros.interfaces import ROS_DISTRO, message_definition, split_type, type_hash, type_name_of

def _qos_dicts(qos) -> list[dict]:
    from tal_msgs_py import qos_to_rosbag2_dict
    if qos is None:
        return []
    if isinstance(qos, (list, tuple)):
        return [q if isinstance(q, dict) else qos_to_rosbag2_dict(q) for q in qos]
    return [qos if isinstance(qos, dict) else qos_to_rosbag2_dict(qos)]


def offered_qos_yaml(qos) -> str:
    """rosbag2's ``offered_qos_profiles`` YAML text for QoS profile(s) (rclpy, QosSpec or dict)."""
    dcts = _qos_dicts(qos)
    if not dcts:
        return ""
    return yaml.safe_dump(dcts, default_flow_style=False, sort_keys=False).strip()


def default_qos_for(topic: str):
    from tal_msgs_py import QOS, TOPIC_QOS, topic_key
    return QOS.get(TOPIC_QOS.get(topic_key(topic) or "", ""), None)


def _fq(topic: str) -> str:
    """A bag's topic name: fully qualified. A relative name given to a writer (no node, so no
    namespace) is taken in the root namespace (``abort/plan`` -> ``/abort/plan``)."""
    return topic if topic.startswith("/") else "/" + topic


class McapBagWriter:
    """Write ROS 2 messages to an MCAP file / rosbag2 directory exactly as rosbag2 lays them out.

    ``add_topic`` is optional: ``write`` registers a topic on its first message, with the
    message's type and the TAL QoS profile of the topic (see ``tal_msgs_py.TOPIC_QOS``).
    Topic names in a bag are fully qualified: a relative name (``tal_msgs_py``'s constants are)
    is written in the root namespace (``abort/plan`` -> ``/abort/plan``); ``counts`` is keyed so.
    Not thread-safe by itself (``BagRecorder`` serialises access).
    """

    def __init__(self, path, *, compression: str = "none", chunk_size: int = 1 << 16):
        path = Path(path)
        if path.suffix == ".mcap":
            self.bag_dir = None
            self.mcap_path = path
            path.parent.mkdir(parents=True, exist_ok=True)
        else:
            if path.exists() and any(path.iterdir()):
                raise FileExistsError(f"bag directory {path} exists and is not empty")
            path.mkdir(parents=True, exist_ok=True)
            self.bag_dir = path
            self.mcap_path = path / f"{path.name}_0.mcap"
        self.path = path
        comp = {"none": CompressionType.NONE, "zstd": CompressionType.ZSTD,
                "lz4": CompressionType.LZ4}[compression]
        self._file = open(self.mcap_path, "wb")
        self._writer = _McapWriter(self._file, chunk_size=chunk_size, compression=comp)
        self._writer.start(profile="ros2", library="tal_planner recorder (rosbag2-compatible)")
        self._schemas: dict[str, int] = {}
        self._topics: dict[str, dict] = {}            # topic -> {id, type, qos, hash}
        self._seq: dict[str, int] = {}
        self.counts: dict[str, int] = {}
        self._t_min: int | None = None
        self._t_max: int | None = None
        self.closed = False

    def flush(self) -> None:
        """Write the chunk in progress (if any) and flush the file: everything written so far
        survives a crash of this process (``bag_recover`` reads it back)."""
        if self.closed:
            return
        fl = getattr(self._writer, "flush", None)
        if fl is not None:
            fl()
        else:  # older mcap: finish the chunk by hand
            self._writer._Writer__finalize_chunk()
            self._writer._Writer__flush()
        self._file.flush()

    # -- registration
    def add_topic_raw(self, topic: str, type_name: str, schema_data: bytes, metadata: dict) -> int:
        """Register a topic with a given schema text and channel metadata (bag recovery)."""
        topic = _fq(topic)
        if topic in self._topics:
            return self._topics[topic]["id"]
        type_name = "/".join(split_type(type_name))
        if type_name not in self._schemas:
            self._schemas[type_name] = self._writer.register_schema(name=type_name, encoding="ros2msg",
                                                                    data=bytes(schema_data))
        cid = self._writer.register_channel(topic=topic, message_encoding="cdr",
                                            schema_id=self._schemas[type_name], metadata=dict(metadata))
        self._topics[topic] = {"id": cid, "type": type_name, "qos": metadata.get("offered_qos_profiles", ""),
                               "hash": metadata.get("topic_type_hash", "")}
        self._seq[topic] = 0
        self.counts[topic] = 0
        return cid

    def _schema_id(self, type_name: str) -> int:
        type_name = "/".join(split_type(type_name))
        if type_name not in self._schemas:
            self._schemas[type_name] = self._writer.register_schema(
                name=type_name, encoding="ros2msg",
                data=message_definition(type_name).encode())
        return self._schemas[type_name]

    def add_topic(self, topic: str, type_name: str, offered_qos=None) -> int:
        """Register a topic (idempotent). ``offered_qos``: rclpy QoSProfile(s), QosSpec(s) or dicts."""
        topic = _fq(topic)
        if topic in self._topics:
            return self._topics[topic]["id"]
        type_name = "/".join(split_type(type_name))
        if offered_qos is None:
            offered_qos = default_qos_for(topic)
        qos_text = offered_qos_yaml(offered_qos)
        digest = type_hash(type_name)
        meta = {"offered_qos_profiles": qos_text}
        if digest:
            meta["topic_type_hash"] = digest
        cid = self._writer.register_channel(
            topic=topic, message_encoding="cdr", schema_id=self._schema_id(type_name),
            metadata=meta)
        self._topics[topic] = {"id": cid, "type": type_name, "qos": qos_text, "hash": digest}
        self._seq[topic] = 0
        self.counts[topic] = 0
        return cid

    # -- messages
    def write_serialized(self, topic: str, data: bytes, log_time_ns: int,
                         publish_time_ns: int | None = None) -> None:
        """Write one CDR-serialised message of a registered topic."""
        if self.closed:
            raise RuntimeError("McapBagWriter is closed")
        topic = _fq(topic)
        info = self._topics[topic]
        log_time_ns = int(log_time_ns)
        pub = log_time_ns if publish_time_ns is None else int(publish_time_ns)
        self._writer.add_message(channel_id=info["id"], log_time=log_time_ns, data=bytes(data),
                                 publish_time=pub, sequence=self._seq[topic])
        self._seq[topic] += 1
        self.counts[topic] += 1
        self._t_min = log_time_ns if self._t_min is None else min(self._t_min, log_time_ns)
        self._t_max = log_time_ns if self._t_max is None else max(self._t_max, log_time_ns)

    def write(self, topic: str, msg, log_time_ns: int, publish_time_ns: int | None = None) -> None:
        """Serialise (rclpy.serialization.serialize_message) and write one message."""
        from rclpy.serialization import serialize_message
        topic = _fq(topic)
        if topic not in self._topics:
            self.add_topic(topic, type_name_of(msg))
        self.write_serialized(topic, serialize_message(msg), log_time_ns, publish_time_ns)

    # -- closing
    def file_info(self) -> dict:
        """This file's entry of rosbag2's ``files`` list (path, starting time, duration, count)."""
        start = self._t_min or 0
        duration = (self._t_max - self._t_min) if self._t_min is not None else 0
        return {"path": self.mcap_path.name, "starting_time": {"nanoseconds_since_epoch": start},
                "duration": {"nanoseconds": duration}, "message_count": sum(self.counts.values())}

    def _bag_info(self) -> dict:
        return _bag_info(self._topics, self.counts, [self.file_info()])

    def close(self) -> dict[str, int]:
        """Finish the file (summary, indexes, metadata.yaml). Returns counts per topic."""
        if self.closed:
            return dict(self.counts)
        info = self._bag_info()
        self._writer.add_metadata("rosbag2", {
            "serialized_metadata": yaml.safe_dump(info, sort_keys=False),
            "ros_distro": ROS_DISTRO,
        })
        self._writer.finish()
        self._file.close()
        if self.bag_dir is not None:
            _write_metadata(self.bag_dir, info)
        self.closed = True
        return dict(self.counts)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def _write_metadata(bag_dir, info: dict) -> None:
    """bag_dir/metadata.yaml (rosbag2 layout), replaced atomically."""
    tmp = bag_dir / "metadata.yaml.tmp"
    tmp.write_text(yaml.safe_dump({"rosbag2_bagfile_information": info}, sort_keys=False))
    tmp.replace(bag_dir / "metadata.yaml")


def _bag_info(topics: dict, counts: dict, files: list[dict]) -> dict:
    """rosbag2's ``rosbag2_bagfile_information`` (format version 9) of topics, counts per topic and
    ``files`` (``McapBagWriter.file_info`` entries, in order)."""
    starts = [f["starting_time"]["nanoseconds_since_epoch"] for f in files if f["message_count"]]
    ends = [f["starting_time"]["nanoseconds_since_epoch"] + f["duration"]["nanoseconds"]
            for f in files if f["message_count"]]
    start = min(starts) if starts else 0
    return {
        "version": 9,
        "storage_identifier": "mcap",
        "duration": {"nanoseconds": (max(ends) - start) if ends else 0},
        "starting_time": {"nanoseconds_since_epoch": start},
        "message_count": sum(counts.values()),
        "topics_with_message_count": [
            {
                "topic_metadata": {
                    "name": topic,
                    "type": info["type"],
                    "serialization_format": "cdr",
                    "offered_qos_profiles": yaml.safe_load(info["qos"]) if info["qos"] else [],
                    "type_description_hash": info["hash"],
                },
                "message_count": counts.get(topic, 0),
            }
            for topic, info in topics.items()
        ],
        "compression_format": "",
        "compression_mode": "",
        "relative_file_paths": [f["path"] for f in files],
        "files": files,
        "custom_data": {},
        "ros_distro": ROS_DISTRO,
    }


_SIZE_UNITS = {"": 1, "b": 1, "k": 10**3, "kb": 10**3, "m": 10**6, "mb": 10**6, "g": 10**9, "gb": 10**9,
               "kib": 2**10, "mib": 2**20, "gib": 2**30}


def parse_size(text) -> int:
    """Bytes of a size: a plain number is bytes (as rosbag2's --max-bag-size), or with a unit
    (k, M, G = 10^3, 10^6, 10^9; KiB, MiB, GiB; an optional B): '50M', '1.5GB', '64KiB'."""
    m = re.fullmatch(r"\s*([0-9]*\.?[0-9]+)\s*([a-zA-Z]*)\s*", str(text))
    unit = m.group(2).lower() if m else None
    if m is None or unit not in _SIZE_UNITS:
        raise ValueError(f"not a size: {text!r} (e.g. 50000000, 50M, 64KiB)")
    return int(float(m.group(1)) * _SIZE_UNITS[unit])


class SplitBagWriter:
    """``McapBagWriter`` over numbered files (rosbag2's ``--max-bag-duration`` / ``--max-bag-size``).

    A message whose log time is ``max_duration_s`` or more after the current file's first one, or
    that comes when the current file holds ``max_size_bytes`` or more (the bytes in the file: the
    chunk in progress, at most 64 KiB, is not counted), starts a new file; each file is a complete
    MCAP with every topic registered (also silent ones), readable alone. A directory path gives
    rosbag2's layout, ``<dir>/<dir>_0.mcap``, ``_1``, ... plus one ``metadata.yaml`` listing every
    file (rosbags, ``read_bag`` and ``tal-replay`` read them as one bag); ``NAME.mcap`` gives
    ``NAME_0.mcap``, ``NAME_1.mcap``, ... beside each other. Same interface as McapBagWriter.
    """

    def __init__(self, path, *, max_duration_s: float = 0.0, max_size_bytes: int = 0,
                 compression: str = "none", chunk_size: int = 1 << 16):
        path = Path(path)
        if path.suffix == ".mcap":
            self.bag_dir = None
            self._name = lambda k: path.parent / f"{path.stem}_{k}.mcap"
        else:
            if path.exists() and any(path.iterdir()):
                raise FileExistsError(f"bag directory {path} exists and is not empty")
            path.mkdir(parents=True, exist_ok=True)
            self.bag_dir = path
            self._name = lambda k: path / f"{path.name}_{k}.mcap"
        self.path = path
        self.max_duration_ns = int(float(max_duration_s) * 1e9)
        self.max_size_bytes = int(max_size_bytes)
        self._kw = {"compression": compression, "chunk_size": chunk_size}
        self._registered: list[tuple] = []   # add_topic arguments, replayed on every new file
        self._done: list[dict] = []          # file_info of the finished files
        self.counts: dict[str, int] = {}
        self.paths: list[Path] = []
        self.closed = False
        self._open()

    def _open(self) -> None:
        f = self._name(len(self.paths))
        if f.exists():
            raise FileExistsError(f"{f} exists")
        self._cur = McapBagWriter(f, **self._kw)
        self.paths.append(f)
        for args in self._registered:
            self._cur.add_topic(*args)

    def _roll_if_due(self, log_time_ns: int) -> None:
        cur = self._cur
        if not sum(cur.counts.values()):
            return
        if (self.max_duration_ns > 0 and log_time_ns - cur._t_min >= self.max_duration_ns) or \
                (self.max_size_bytes > 0 and cur._file.tell() >= self.max_size_bytes):
            cur.close()
            self._done.append(cur.file_info())
            self._open()

    @property
    def _topics(self) -> dict:
        return self._cur._topics

    def add_topic(self, topic: str, type_name: str, offered_qos=None) -> int:
        topic = _fq(topic)
        if topic not in self._cur._topics:
            if offered_qos is None:
                offered_qos = default_qos_for(topic)
            self._registered.append((topic, type_name, offered_qos))
            self.counts.setdefault(topic, 0)
        return self._cur.add_topic(topic, type_name, offered_qos)

    def write_serialized(self, topic: str, data: bytes, log_time_ns: int, publish_time_ns: int | None = None) -> None:
        if self.closed:
            raise RuntimeError("SplitBagWriter is closed")
        topic = _fq(topic)
        self._roll_if_due(int(log_time_ns))
        self._cur.write_serialized(topic, data, log_time_ns, publish_time_ns)
        self.counts[topic] = self.counts.get(topic, 0) + 1

    def write(self, topic: str, msg, log_time_ns: int, publish_time_ns: int | None = None) -> None:
        from rclpy.serialization import serialize_message
        topic = _fq(topic)
        if topic not in self._cur._topics:
            self.add_topic(topic, type_name_of(msg))
        self.write_serialized(topic, serialize_message(msg), log_time_ns, publish_time_ns)

    def flush(self) -> None:
        if not self.closed:
            self._cur.flush()

    def close(self) -> dict[str, int]:
        """Finish the last file (and the directory's metadata.yaml). Returns counts per topic."""
        if self.closed:
            return dict(self.counts)
        self._cur.close()
        files = self._done + [self._cur.file_info()]
        if self.bag_dir is not None:
            _write_metadata(self.bag_dir, _bag_info(self._cur._topics, self.counts, files))
        self.closed = True
        return dict(self.counts)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def write_bag(path, messages: Iterable[tuple], *, qos: dict | None = None,
              types: dict[str, str] | None = None, compression: str = "none") -> dict[str, int]:
    """Write ``(topic, msg, log_time_ns[, publish_time_ns])`` tuples to a bag without a node.

    ``qos``: optional topic -> offered QoS; ``types``: optional topic -> type name, to
    register topics that may have no message. Returns counts per topic (fully qualified names:
    a relative topic is written in the root namespace).
    """
    with McapBagWriter(path, compression=compression) as w:
        for topic, type_name in (types or {}).items():
            w.add_topic(topic, type_name, (qos or {}).get(topic))
        for item in messages:
            topic, msg, t_ns = item[0], item[1], item[2]
            if _fq(topic) not in w._topics:
                w.add_topic(topic, type_name_of(msg), (qos or {}).get(topic))
            w.write(topic, msg, t_ns, item[3] if len(item) > 3 else None)
        return dict(w.counts)
