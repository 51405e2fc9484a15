"""MCAP recording (rosbag2 layout) and replay: read back with rosbags, schemas, QoS, counts."""
import threading
import time

import numpy as np
import pytest
import yaml

import rclpy  # noqa: E402  (a missing ROS install is an error, not a skip)
from mcap.reader import make_reader  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rosbags.highlevel import AnyReader  # noqa: E402
from rosgraph_msgs.msg import Clock  # noqa: E402
from sensor_msgs.msg import NavSatFix  # noqa: E402

import tal_msgs_py as T  # noqa: E402
from tal_msgs.msg import AbortDecision, AbortPlan, EngineFailure, VehicleState  # noqa: E402
from tal_planner.ros.recorder import (  # noqa: E402
    BagRecorder, McapBagWriter, SplitBagWriter, message_definition, parse_size, write_bag,
)
from tal_planner.ros.replay import BagReplayer, bag_files, read_bag  # noqa: E402
from tal_planner.ros.runner import wait_for  # noqa: E402

from test_msgs import sample_decision, sample_plan, sample_state  # noqa: E402

B = T.fully_qualified  # a topic constant (relative) as a bag holds it: resolved in the root namespace


@pytest.fixture(scope="module")
def ros(domain_id):
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=domain_id)
    ex = SingleThreadedExecutor(context=ctx)
    stop = threading.Event()

    def spin():
        while ctx.ok() and not stop.is_set():
            ex.spin_once(timeout_sec=0.02)

    th = threading.Thread(target=spin, daemon=True)
    th.start()
    nodes = []

    def make_node(name, **kw):
        n = rclpy.create_node(name, context=ctx, **kw)
        ex.add_node(n)
        nodes.append(n)
        return n

    yield make_node
    stop.set()
    th.join(2)
    for n in nodes:
        ex.remove_node(n)
        n.destroy_node()
    ex.shutdown()
    rclpy.shutdown(context=ctx)


def rosbags_counts(path):
    """Counts per topic and the deserialised messages, read with the rosbags library only."""
    with AnyReader([path]) as reader:
        counts, msgs = {}, {}
        for conn, _t, raw in reader.messages():
            msg = reader.deserialize(raw, conn.msgtype)
            counts[conn.topic] = counts.get(conn.topic, 0) + 1
            msgs.setdefault(conn.topic, []).append(msg)
        declared = {c.topic: c.msgcount for c in reader.connections}
        qos = {c.topic: c.ext.offered_qos_profiles for c in reader.connections}
        types = {c.topic: c.msgtype for c in reader.connections}
    return counts, declared, msgs, qos, types


N_STATE, N_PLAN = 25, 3


def publish_scenario(node):
    """Publish a small TAL scenario on the real topics; returns counts published."""
    pubs = {
        B(T.VEHICLE_STATE): node.create_publisher(VehicleState, T.VEHICLE_STATE, T.qos_for_topic(T.VEHICLE_STATE)),
        B(T.ENGINE_FAILURE): node.create_publisher(EngineFailure, T.ENGINE_FAILURE, T.qos_for_topic(T.ENGINE_FAILURE)),
        B(T.NAVSAT): node.create_publisher(NavSatFix, T.NAVSAT, T.qos_for_topic(T.NAVSAT)),
        B(T.ABORT_PLAN): node.create_publisher(AbortPlan, T.ABORT_PLAN, T.qos_for_topic(T.ABORT_PLAN)),
        B(T.ABORT_DECISION): node.create_publisher(AbortDecision, T.ABORT_DECISION, T.qos_for_topic(T.ABORT_DECISION)),
        B(T.CLOCK): node.create_publisher(Clock, T.CLOCK, T.qos_for_topic(T.CLOCK)),
    }
    return pubs


def send_scenario(pubs):
    sent = {t: 0 for t in pubs}
    for i in range(N_STATE):
        c = Clock()
        c.clock = T.seconds_to_time(100.0 + 0.1 * i)
        pubs[B(T.CLOCK)].publish(c)
        pubs[B(T.VEHICLE_STATE)].publish(sample_state(100.0 + 0.1 * i))
        pubs[B(T.NAVSAT)].publish(NavSatFix(latitude=28.5, longitude=-80.6 + 0.01 * i, altitude=1e5))
        sent[B(T.CLOCK)] += 1
        sent[B(T.VEHICLE_STATE)] += 1
        sent[B(T.NAVSAT)] += 1
    pubs[B(T.ENGINE_FAILURE)].publish(EngineFailure(t_failure_s=101.0, engine=2, failure_id=7))
    sent[B(T.ENGINE_FAILURE)] += 1
    for k in range(N_PLAN):
        pubs[B(T.ABORT_PLAN)].publish(sample_plan(failure_id=7, site=f"S{k}"))
        sent[B(T.ABORT_PLAN)] += 1
    pubs[B(T.ABORT_DECISION)].publish(sample_decision())
    sent[B(T.ABORT_DECISION)] += 1
    return sent


# --------------------------------------------------------------------------- schemas

def test_schema_has_nested_definitions():
    text = message_definition("tal_msgs/msg/AbortPlan")
    sep = "=" * 80
    assert text.startswith("# A solved (or failed)")
    for dep in ("tal_msgs/PhaseTrajectory", "std_msgs/Header", "builtin_interfaces/Time"):
        assert f"{sep}\nMSG: {dep}\n" in text
    assert text.count("MSG: ") == 3                  # each dependency once
    assert "uint32[] segment_starts" in text
    dec = message_definition("tal_msgs/msg/AbortDecision")
    assert f"{sep}\nMSG: tal_msgs/AbortCandidate\n" in dec


def test_write_bag_without_node_single_file(tmp_path):
    path = tmp_path / "ref.mcap"
    msgs = [(T.VEHICLE_STATE, sample_state(1.0 + i), int((1.0 + i) * 1e9)) for i in range(5)]
    msgs += [(T.ABORT_PLAN, sample_plan(site=f"S{i}"), int(7e9) + i) for i in range(2)]
    counts = write_bag(path, msgs)
    assert counts == {B(T.VEHICLE_STATE): 5, B(T.ABORT_PLAN): 2}

    with open(path, "rb") as f:
        reader = make_reader(f)
        header = reader.get_header()
        summary = reader.get_summary()
        assert header.profile == "ros2"
        schemas = {s.name: s for s in summary.schemas.values()}
        assert set(schemas) == {"tal_msgs/msg/VehicleState", "tal_msgs/msg/AbortPlan"}
        assert all(s.encoding == "ros2msg" for s in schemas.values())
        assert b"MSG: tal_msgs/PhaseTrajectory" in schemas["tal_msgs/msg/AbortPlan"].data
        for ch in summary.channels.values():
            assert ch.message_encoding == "cdr"
            qos = yaml.safe_load(ch.metadata["offered_qos_profiles"])
            assert qos[0]["reliability"] == "reliable" and qos[0]["depth"] == 10
            assert ch.metadata["topic_type_hash"].startswith("RIHS01_")
        by_topic = {ch.topic: ch for ch in summary.channels.values()}
        plan_qos = yaml.safe_load(by_topic[B(T.ABORT_PLAN)].metadata["offered_qos_profiles"])
        assert plan_qos[0]["durability"] == "transient_local"
        logs = [m.log_time for _s, _c, m in reader.iter_messages()]
        assert logs[:5] == [int((1.0 + i) * 1e9) for i in range(5)]
        assert "rosbag2" in {m.name for m in reader.iter_metadata()}

    counts_rb, declared, got, qos, types = rosbags_counts(path)
    assert counts_rb == counts == declared
    assert types[B(T.ABORT_PLAN)] == "tal_msgs/msg/AbortPlan"
    plan = got[B(T.ABORT_PLAN)][1]
    assert plan.site_id == "S1" and len(plan.phases) == 3
    ref = T.unpack_phase(sample_plan().phases[2])
    np.testing.assert_array_equal(np.asarray(plan.phases[2].states).reshape(ref.states.shape), ref.states)
    assert list(plan.phases[2].segment_starts) == [0, 3]
    assert qos[B(T.ABORT_PLAN)][0].durability.name == "TRANSIENT_LOCAL"


def test_bag_directory_layout(tmp_path):
    bag = tmp_path / "refbag"
    with McapBagWriter(bag) as w:
        w.add_topic(T.ABORT_READINESS, "tal_msgs/msg/SiteReachability")   # silent topic kept
        for i in range(4):
            w.write(T.ENGINE_FAILURE, EngineFailure(failure_id=i, engine=1), 10 + i)
    meta = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert meta["storage_identifier"] == "mcap" and meta["message_count"] == 4
    assert meta["relative_file_paths"] == ["refbag_0.mcap"]
    assert bag_files(bag) == [bag / "refbag_0.mcap"]
    counts, declared, got, _qos, _types = rosbags_counts(bag)
    assert counts == {B(T.ENGINE_FAILURE): 4}
    assert declared == {B(T.ENGINE_FAILURE): 4, B(T.ABORT_READINESS): 0}
    assert [m.failure_id for m in got[B(T.ENGINE_FAILURE)]] == [0, 1, 2, 3]


def bag_messages(path) -> list[tuple]:
    """(topic, log_time_ns, message) of every message, sorted by topic and time; the bag is also
    read (and every message deserialised) by rosbags. Messages are compared deserialised (rclpy
    types): serialize_message leaves CDR padding bytes undefined."""
    with AnyReader([path]) as r:
        n = sum(1 for c, _ts, raw in r.messages() if r.deserialize(raw, c.msgtype) is not None)
    out = sorted(((tp, ts, m) for tp, _type, m, ts, _pub in read_bag(path)), key=lambda m: m[:2])
    assert len(out) == n
    return out


@pytest.mark.parametrize("layout", ["dir", "file"])
@pytest.mark.parametrize("split", [{"max_duration_s": 60.0}, {"max_size_bytes": 150_000}])
def test_split_bag_files_together_equal_the_unsplit_bag(tmp_path, layout, split):
    """SplitBagWriter (tal-record -d/-b): several numbered files, each a complete MCAP readable
    alone with every topic (a silent one too), together the unsplit bag's messages exactly; the
    directory layout's metadata.yaml lists the files and reads as one bag."""
    msgs = []
    for i in range(1500):  # 300 s of a 5 Hz state stream with its /clock (~420 kB)
        t = 100.0 + 0.2 * i
        c = Clock()
        c.clock = T.seconds_to_time(t)
        msgs += [(T.CLOCK, c, int(t * 1e9)), (T.VEHICLE_STATE, sample_state(t), int(t * 1e9))]
    ref = tmp_path / "ref.mcap"
    write_bag(ref, msgs, types={T.ABORT_READINESS: "tal_msgs/msg/SiteReachability"})
    out = tmp_path / ("split" if layout == "dir" else "split.mcap")
    refused = []  # a write the writer cannot take is a message lost: said, not a crash
    with SplitBagWriter(out, **split) as w:
        w.add_topic(T.ABORT_READINESS, "tal_msgs/msg/SiteReachability")  # silent
        for topic, m, ts in msgs:
            try:
                w.write(topic, m, ts)
            except KeyError as exc:
                refused.append((topic, ts, repr(exc)))
    assert not refused, f"{len(refused)} messages refused after a file split, first {refused[0]}"
    files = w.paths
    assert len(files) >= 3, files
    stem = "split"
    assert [f.name for f in files] == [f"{stem}_{k}.mcap" for k in range(len(files))]
    parts = []
    for f in files:
        with AnyReader([f]) as r:
            assert {c.topic for c in r.connections} == {T.CLOCK, B(T.VEHICLE_STATE), B(T.ABORT_READINESS)}
        got = bag_messages(f)
        assert got
        span = (max(ts for _, ts, _ in got) - min(ts for _, ts, _ in got)) / 1e9
        if "max_duration_s" in split:
            assert span < split["max_duration_s"], (f, span)
        parts += got
    assert sorted(parts, key=lambda m: m[:2]) == bag_messages(ref)
    if layout == "dir":
        meta = yaml.safe_load((out / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
        assert meta["relative_file_paths"] == [f.name for f in files]
        assert meta["message_count"] == len(msgs) == sum(f["message_count"] for f in meta["files"])
        assert bag_messages(out) == bag_messages(ref)       # rosbags: the directory is one bag
        assert bag_files(out) == files
        assert [(tp, ts) for tp, _t, _m, ts, _p in read_bag(out)] == [(B(tp), ts) for tp, _m, ts in msgs]


def test_parse_size():
    assert parse_size("50000000") == parse_size("50M") == parse_size("50 MB") == 50_000_000
    assert parse_size("64KiB") == 65536 and parse_size("1.5G") == 1_500_000_000
    for bad in ("", "x", "5 parsecs", "-1"):
        with pytest.raises(ValueError):
            parse_size(bad)


# --------------------------------------------------------------------------- recorder

@pytest.mark.parametrize("mode", ["discover", "explicit"])
def test_recorder_counts_match_rosbags(ros, tmp_path, mode):
    pub_node = ros(f"scenario_{mode}")
    rec_node = ros(f"recorder_{mode}")
    pubs = publish_scenario(pub_node)
    path = tmp_path / f"rec_{mode}"
    if mode == "discover":
        rec = BagRecorder(path, rec_node)
    else:
        rec = BagRecorder(path, rec_node, topics=[(t, T.TOPIC_TYPES[T.topic_key(t)]) for t in pubs])
    # wait until every publisher is matched by the recorder, then publish
    assert wait_for(lambda: set(rec.topics) >= set(pubs), 10.0), rec.topics
    assert wait_for(lambda: all(p.get_subscription_count() >= 1 for p in pubs.values()), 10.0)
    sent = send_scenario(pubs)
    assert rec.wait_for(sent, timeout_s=15), (rec.counts, sent)
    counts = rec.close()
    assert {t: counts.get(t, 0) for t in sent} == sent
    assert set(counts) == set(sent)                  # nothing else recorded (own DDS domain)

    counts_rb, declared, got, qos, types = rosbags_counts(path)
    assert counts_rb == sent
    assert declared == sent
    assert types[B(T.CLOCK)] == "rosgraph_msgs/msg/Clock"
    assert types[B(T.NAVSAT)] == "sensor_msgs/msg/NavSatFix"
    assert [m.site_id for m in got[B(T.ABORT_PLAN)]] == [f"S{k}" for k in range(N_PLAN)]
    assert len(got[B(T.ABORT_PLAN)][0].phases) == 3
    assert got[B(T.ABORT_DECISION)][0].candidates[1].site_id == "ZZA"
    for topic in sent:                               # offered QoS = the publishers' QoS
        assert qos[topic], topic
        assert qos[topic][0].reliability.name == "RELIABLE"
    assert qos[B(T.ABORT_PLAN)][0].durability.name == "TRANSIENT_LOCAL"
    assert qos[B(T.VEHICLE_STATE)][0].durability.name == "VOLATILE"

    for p in pubs.values():
        pub_node.destroy_publisher(p)


def test_recorder_gets_latched_messages(ros, tmp_path):
    """transient_local plans published before the recorder starts are recorded too."""
    pub_node = ros("latched_pub")
    rec_node = ros("latched_rec")
    pub = pub_node.create_publisher(AbortPlan, T.ABORT_PLAN, T.qos_for_topic(T.ABORT_PLAN))
    pub.publish(sample_plan(site="EARLY"))
    rec = BagRecorder(tmp_path / "latched.mcap", rec_node)
    assert rec.wait_for({T.ABORT_PLAN: 1}, timeout_s=10), rec.counts
    counts = rec.close()
    assert counts[B(T.ABORT_PLAN)] == 1
    _c, _d, got, _q, _t = rosbags_counts(tmp_path / "latched.mcap")
    assert got[B(T.ABORT_PLAN)][0].site_id == "EARLY"
    pub_node.destroy_publisher(pub)


# --------------------------------------------------------------------------- replay

def reference_bag(path, n_state=40, dt=0.01, with_clock=True):
    msgs = []
    t0 = 50.0
    for i in range(n_state):
        t = t0 + dt * i
        if with_clock:
            c = Clock()
            c.clock = T.seconds_to_time(t)
            msgs.append((T.CLOCK, c, int(round(t * 1e9))))
        msgs.append((T.VEHICLE_STATE, sample_state(t), int(round(t * 1e9))))
    msgs.append((T.ABORT_PLAN, sample_plan(), int(round((t0 + dt * n_state) * 1e9))))
    return write_bag(path, msgs)


def test_replay_republishes_everything(ros, tmp_path):
    src = tmp_path / "src.mcap"
    written = reference_bag(src)
    play_node = ros("player")
    rec_node = ros("replay_recorder")
    rec = BagRecorder(tmp_path / "replayed", rec_node,
                      topics=[(T.CLOCK, "rosgraph_msgs/msg/Clock"),
                              (T.VEHICLE_STATE, "tal_msgs/msg/VehicleState"),
                              (T.ABORT_PLAN, "tal_msgs/msg/AbortPlan")])
    player = BagReplayer(src, play_node, rate="as_fast_as_possible", wait_for_subscribers_s=10)
    assert not player.synthesise_clock               # the bag's own /clock is replayed
    published = player.play()
    assert published == written
    assert rec.wait_for(written, timeout_s=15), (rec.counts, written)
    assert rec.close() == written
    counts_rb, _d, got, _q, _t = rosbags_counts(tmp_path / "replayed")
    assert counts_rb == written
    assert [round(m.t_s, 6) for m in got[B(T.VEHICLE_STATE)]] == [round(50.0 + 0.01 * i, 6) for i in range(40)]
    # read_bag (installed types) agrees with the source
    src_msgs = [m for topic, _ty, m, _l, _p in read_bag(src) if topic == B(T.ABORT_PLAN)]
    assert src_msgs[0] == sample_plan()
    player.destroy()


def test_replay_drives_sim_time_and_rate(ros, tmp_path):
    from rclpy.parameter import Parameter
    src = tmp_path / "noclock.mcap"
    written = reference_bag(src, n_state=11, dt=0.05, with_clock=False)   # 0.5 s of bag time
    play_node = ros("player_rate")
    sim_node = ros("sim_listener", parameter_overrides=[Parameter("use_sim_time", Parameter.Type.BOOL, True)])
    got = []
    sim_node.create_subscription(VehicleState, T.VEHICLE_STATE, got.append, T.qos_for_topic(T.VEHICLE_STATE))
    player = BagReplayer(src, play_node, rate=2.0)
    assert player.synthesise_clock
    assert wait_for(lambda: player._clock_pub.get_subscription_count() >= 1, 10.0)
    assert wait_for(lambda: player.publishers[B(T.VEHICLE_STATE)].get_subscription_count() >= 1, 10.0)
    t_start = time.monotonic()
    published = player.play()
    elapsed = time.monotonic() - t_start
    assert published == written
    assert 0.2 <= elapsed < 2.0, elapsed               # 0.5 s of bag at rate 2 -> ~0.25 s
    assert wait_for(lambda: len(got) == written[B(T.VEHICLE_STATE)], 10.0)
    last_ns = int(round((50.0 + 0.05 * 11) * 1e9))     # the plan's log time, the last /clock
    assert wait_for(lambda: sim_node.get_clock().now().nanoseconds == last_ns, 10.0), \
        sim_node.get_clock().now().nanoseconds
    player.destroy()
