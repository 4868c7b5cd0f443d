"""vmpc_ros.bags.reader (and the writer of vmpc_ros.bags.recorder) on real rosbag2 files.

Pure tests, no DDS. Bags are written with rosbags' own Writer (which writes rosbag2 version 9,
the Jazzy format), with BagWriter, and by hand in the layout `ros2 bag
record` on Jazzy writes. Sources of that layout (ros2/rosbag2 repository):
- metadata.yaml: rosbag2_storage/include/rosbag2_storage/yaml.hpp (convert<BagMetadata>::encode:
  version, storage_identifier, duration, starting_time, message_count,
  topics_with_message_count, compression_format, compression_mode, relative_file_paths, files,
  custom_data, ros_distro; for version >= 9 offered_qos_profiles is a YAML sequence, not a
  string) and rosbag2_storage/src/rosbag2_storage/qos.cpp (convert<rclcpp::QoS>::encode:
  policies as rmw's *_to_str names for version 9, durations as sec/nsec);
- sqlite3: rosbag2_storage_sqlite3/src/rosbag2_storage_sqlite3/sqlite_storage.cpp
  (initialize(): tables schema, metadata, topics with offered_qos_profiles and
  type_description_hash, message_definitions, messages, index timestamp_idx; schema_version 4
  with ROS_DISTRO; topics.offered_qos_profiles = serialize_rclcpp_qos_vector(), a YAML text;
  messages inserted as (timestamp, topic_id, data));
- mcap: rosbag2_storage_mcap/src/mcap_storage.cpp (channel metadata keys offered_qos_profiles
  and topic_type_hash) and foxglove/mcap docs/specification/profiles/ros2.md.
"""

from __future__ import annotations

import os
import sqlite3
from pathlib import Path

import pytest
import yaml
from rosbags.rosbag2 import CompressionFormat, CompressionMode, StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

from vmpc_ros.bags.reader import BagError, BagReader
from vmpc_ros.bags.recorder import BagWriter, QosFields
from vmpc_ros.bags.topics import DEFAULT_TOPICS, absolute

STORE = get_typestore(Stores.ROS2_JAZZY)
ODOM = "nav_msgs/msg/Odometry"
STRING = "std_msgs/msg/String"
ODOM_HASH = STORE.hash_rihs01(ODOM)
T0 = 1_700_000_000_000_000_000  # ns, an epoch time like a recorder's receive time


def odom_bytes(i: int) -> bytes:
    """A distinct Odometry per index i (x = i, stamp = i * 20 ms)."""
    m = STORE.types[ODOM]
    h = STORE.types["std_msgs/msg/Header"]
    t = STORE.types["builtin_interfaces/msg/Time"]
    g = STORE.types
    pose = g["geometry_msgs/msg/PoseWithCovariance"](
        pose=g["geometry_msgs/msg/Pose"](
            position=g["geometry_msgs/msg/Point"](x=float(i), y=2.0, z=0.0),
            orientation=g["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0)),
        covariance=__import__("numpy").zeros(36))
    twist = g["geometry_msgs/msg/TwistWithCovariance"](
        twist=g["geometry_msgs/msg/Twist"](
            linear=g["geometry_msgs/msg/Vector3"](x=27.0, y=0.0, z=0.0),
            angular=g["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.01)),
        covariance=__import__("numpy").zeros(36))
    msg = m(header=h(stamp=t(sec=i // 50, nanosec=(i % 50) * 20_000_000), frame_id="map"),
            child_frame_id="base_link", pose=pose, twist=twist)
    return bytes(STORE.serialize_cdr(msg, ODOM))


def string_bytes(text: str) -> bytes:
    return bytes(STORE.serialize_cdr(STORE.types[STRING](data=text), STRING))


def latched_qos():
    return [QosFields(depth=1, durability="transient_local").to_rosbags()]


def write_with_rosbags(path: Path, storage: str, n_odom: int = 5, compress: bool = False) -> Path:
    plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
    w = Writer(path, version=9, storage_plugin=plugin)
    if compress:
        w.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
    with w:
        odom = w.add_connection("/odom", ODOM, typestore=STORE,
                                offered_qos_profiles=[QosFields().to_rosbags()])
        path_c = w.add_connection("/path_note", STRING, typestore=STORE,
                                  offered_qos_profiles=latched_qos())
        w.write(path_c, T0 + 5_000_000, string_bytes("latched"))
        for i in range(n_odom):
            w.write(odom, T0 + i * 20_000_000, odom_bytes(i))
    return path


# -- clean bags -------------------------------------------------------------------------------

@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_rosbags_bag_reads_back_exactly(tmp_path, storage):
    bag = write_with_rosbags(tmp_path / "bag", storage)
    with BagReader(bag) as r:
        assert r.storage == storage and not r.recovered and r.lost == ""
        assert set(r.topics) == {"/odom", "/path_note"}
        odom = r.topics["/odom"]
        assert (odom.msgtype, odom.count) == (ODOM, 5)
        assert "durability: volatile" in odom.offered_qos_profiles
        assert "durability: transient_local" in r.topics["/path_note"].offered_qos_profiles
        if storage == "sqlite3":  # rosbags 0.11 stores the hash in the sqlite topics table
            assert odom.type_description_hash == ODOM_HASH
        assert (r.start_time, r.end_time) == (T0, T0 + 80_000_000)
        msgs = list(r.messages())
        assert [m.log_time for m in msgs] == sorted(m.log_time for m in msgs)
        assert [m.topic for m in msgs][:3] == ["/odom", "/path_note", "/odom"]
        assert [m.data for m in msgs if m.topic == "/odom"] == [odom_bytes(i) for i in range(5)]
        only = list(r.messages(["odom"]))  # relative names are normalized
        assert len(only) == 5 and all(m.msgtype == ODOM for m in only)
        o = r.deserialize(only[3])
        assert o.pose.pose.position.x == 3.0 and o.header.stamp.nanosec == 60_000_000
        assert o.header.frame_id == "map"
        r.require(["odom", "/path_note"])
        with pytest.raises(BagError, match="not in the bag: /imu, /command"):
            r.require(["/imu", "odom", "command"])


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_bag_writer_stores_hash_and_qos_as_rosbag2_does(tmp_path, storage):
    with BagWriter(tmp_path / "bag", storage) as w:
        w.add_topic("odom", ODOM, "", [QosFields(depth=10)])
        w.add_topic("/path_note", STRING, "RIHS01_" + "ab" * 32,
                    [QosFields(depth=1, durability="transient_local")])
        w.write("/odom", T0, odom_bytes(0))
        w.write("/path_note", T0 + 1, string_bytes("x"))
    with BagReader(tmp_path / "bag") as r:
        assert not r.recovered
        assert r.topics["/odom"].type_description_hash == ODOM_HASH
        assert r.topics["/path_note"].type_description_hash == "RIHS01_" + "ab" * 32
        assert "depth: 1" in r.topics["/path_note"].offered_qos_profiles
        assert [m.data for m in r.messages()] == [odom_bytes(0), string_bytes("x")]
    info = yaml.safe_load((tmp_path / "bag" / "metadata.yaml").read_text())
    info = info["rosbag2_bagfile_information"]
    assert info["version"] == 9 and info["storage_identifier"] == storage
    odom = next(t["topic_metadata"] for t in info["topics_with_message_count"]
                if t["topic_metadata"]["name"] == "/odom")
    assert odom["type_description_hash"] == ODOM_HASH
    assert odom["offered_qos_profiles"][0]["reliability"] == "reliable"
    # rosbags itself writes "rosbags" there
    assert info["ros_distro"] == os.environ.get("ROS_DISTRO", "jazzy")
    # a closed sqlite3 bag is a single .db3, as rosbag2 leaves it (no WAL files next to it)
    assert sorted(p.name for p in (tmp_path / "bag").iterdir()) == \
        sorted(["metadata.yaml", f"bag.{'mcap' if storage == 'mcap' else 'db3'}"])
    if storage == "mcap":  # the channel metadata key rosbag2_storage_mcap reads
        raw = (tmp_path / "bag" / "bag.mcap").read_bytes()
        assert b"topic_type_hash" in raw and ODOM_HASH.encode() in raw


# -- the layout `ros2 bag record` (Jazzy) writes ------------------------------------------------

QOS_V9_TEXT = """- history: keep_last
  depth: {depth}
  reliability: reliable
  durability: {durability}
  deadline:
    sec: 9223372036
    nsec: 854775807
  lifespan:
    sec: 9223372036
    nsec: 854775807
  liveliness: automatic
  liveliness_lease_duration:
    sec: 9223372036
    nsec: 854775807
  avoid_ros_namespace_conventions: false"""


def indented(text: str, n: int) -> str:
    return "\n".join(" " * n + line for line in text.splitlines())


def rosbag2_metadata_yaml(storage_file: str, storage: str, n_odom: int) -> str:
    """metadata.yaml as rosbag2's yaml.hpp emits it for version 9 (key order of encode())."""
    odom_qos = indented(QOS_V9_TEXT.format(depth=10, durability="volatile"), 10)
    note_qos = indented(QOS_V9_TEXT.format(depth=1, durability="transient_local"), 10)
    n = n_odom + 1
    return f"""rosbag2_bagfile_information:
  version: 9
  storage_identifier: {storage}
  duration:
    nanoseconds: {(n_odom - 1) * 20_000_000}
  starting_time:
    nanoseconds_since_epoch: {T0}
  message_count: {n}
  topics_with_message_count:
    - topic_metadata:
        name: /odom
        type: {ODOM}
        serialization_format: cdr
        offered_qos_profiles:
{odom_qos}
        type_description_hash: {ODOM_HASH}
      message_count: {n_odom}
    - topic_metadata:
        name: /path_note
        type: {STRING}
        serialization_format: cdr
        offered_qos_profiles:
{note_qos}
        type_description_hash: {STORE.hash_rihs01(STRING)}
      message_count: 1
  compression_format: ""
  compression_mode: ""
  relative_file_paths:
    - {storage_file}
  files:
    - path: {storage_file}
      starting_time:
        nanoseconds_since_epoch: {T0}
      duration:
        nanoseconds: {(n_odom - 1) * 20_000_000}
      message_count: {n}
  custom_data: ~
  ros_distro: jazzy
"""


def make_rosbag2_sqlite_bag(bag: Path, n_odom: int = 4, metadata: bool = True) -> Path:
    """A bag as rosbag2_storage_sqlite3 (Jazzy) writes it, table by table."""
    bag.mkdir()
    name = "rosbag2_2025_01_01-12_00_00_0.db3"
    con = sqlite3.connect(bag / name)
    con.executescript("""
        CREATE TABLE schema(schema_version INTEGER PRIMARY KEY,ros_distro TEXT NOT NULL);
        CREATE TABLE metadata(id INTEGER PRIMARY KEY,metadata_version INTEGER NOT NULL,
            metadata TEXT NOT NULL);
        CREATE TABLE topics(id INTEGER PRIMARY KEY,name TEXT NOT NULL,type TEXT NOT NULL,
            serialization_format TEXT NOT NULL,offered_qos_profiles TEXT NOT NULL,
            type_description_hash TEXT NOT NULL);
        CREATE TABLE message_definitions(id INTEGER PRIMARY KEY,topic_type TEXT NOT NULL,
            encoding TEXT NOT NULL,encoded_message_definition TEXT NOT NULL,
            type_description_hash TEXT NOT NULL);
        CREATE TABLE messages(id INTEGER PRIMARY KEY,topic_id INTEGER NOT NULL,
            timestamp INTEGER NOT NULL, data BLOB NOT NULL);
        CREATE INDEX timestamp_idx ON messages (timestamp ASC);
        INSERT INTO schema (schema_version, ros_distro) VALUES (4, 'jazzy');
    """)
    for tid, (topic, msgtype, depth, dur) in enumerate(
            [("/odom", ODOM, 10, "volatile"), ("/path_note", STRING, 1, "transient_local")], 1):
        con.execute("INSERT INTO topics(id, name, type, serialization_format, "
                    "offered_qos_profiles, type_description_hash) VALUES (?, ?, ?, ?, ?, ?)",
                    (tid, topic, msgtype, "cdr",
                     QOS_V9_TEXT.format(depth=depth, durability=dur) + "\n",
                     STORE.hash_rihs01(msgtype)))
        msgdef, _ = STORE.generate_msgdef(msgtype, ros_version=2)
        con.execute("INSERT INTO message_definitions (topic_type, encoding, "
                    "encoded_message_definition, type_description_hash) VALUES (?, ?, ?, ?)",
                    (msgtype, "ros2msg", msgdef, STORE.hash_rihs01(msgtype)))
    con.execute("INSERT INTO messages (timestamp, topic_id, data) VALUES (?, ?, ?)",
                (T0 + 5_000_000, 2, string_bytes("latched")))
    for i in range(n_odom):
        con.execute("INSERT INTO messages (timestamp, topic_id, data) VALUES (?, ?, ?)",
                    (T0 + i * 20_000_000, 1, odom_bytes(i)))
    text = rosbag2_metadata_yaml(name, "sqlite3", n_odom)
    con.execute("INSERT INTO metadata (metadata_version, metadata) VALUES (?, ?)", (9, text))
    con.commit()
    con.close()
    if metadata:
        (bag / "metadata.yaml").write_text(text)
    return bag


def test_rosbag2_jazzy_sqlite_bag_is_read(tmp_path):
    bag = make_rosbag2_sqlite_bag(tmp_path / "rosbag2_2025_01_01-12_00_00")
    with BagReader(bag) as r:
        assert not r.recovered and r.storage == "sqlite3"
        assert {t: i.count for t, i in r.topics.items()} == {"/odom": 4, "/path_note": 1}
        assert r.topics["/odom"].type_description_hash == ODOM_HASH
        assert "durability: transient_local" in r.topics["/path_note"].offered_qos_profiles
        assert "depth: 1" in r.topics["/path_note"].offered_qos_profiles
        assert [m.data for m in r.messages(["/odom"])] == [odom_bytes(i) for i in range(4)]
        assert r.deserialize(next(r.messages(["/path_note"]))).data == "latched"


def test_rosbag2_jazzy_mcap_metadata_is_read(tmp_path):
    """An mcap bag whose metadata.yaml is the text rosbag2 writes (not rosbags')."""
    bag = tmp_path / "bag"
    with BagWriter(bag, "mcap") as w:
        w.add_topic("/odom", ODOM, ODOM_HASH, [QosFields()])
        w.add_topic("/path_note", STRING, "", [QosFields(depth=1, durability="transient_local")])
        w.write("/path_note", T0 + 5_000_000, string_bytes("latched"))
        for i in range(3):
            w.write("/odom", T0 + i * 20_000_000, odom_bytes(i))
    (bag / "metadata.yaml").write_text(rosbag2_metadata_yaml("bag.mcap", "mcap", 3))
    with BagReader(bag) as r:
        assert not r.recovered
        assert r.topics["/odom"].count == 3 and r.topics["/odom"].type_description_hash == ODOM_HASH
        assert "durability: transient_local" in r.topics["/path_note"].offered_qos_profiles
        assert [m.data for m in r.messages(["odom"])] == [odom_bytes(i) for i in range(3)]


# -- recovery -----------------------------------------------------------------------------------

@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_unclosed_bag_keeps_every_flushed_message(tmp_path, storage):
    """A writer that never closes (what SIGKILL leaves): no metadata.yaml; the flushed messages
    are read, the 3 written after the last flush are not."""
    bag = tmp_path / "bag"
    w = BagWriter(bag, storage)
    w.add_topic("/odom", ODOM, ODOM_HASH, [QosFields()])
    w.add_topic("/path_note", STRING, "", [QosFields(depth=1, durability="transient_local")])
    w.write("/path_note", T0, string_bytes("latched"))
    for i in range(10):
        w.write("/odom", T0 + i * 20_000_000, odom_bytes(i))
        if i in (4, 6):
            w.flush()
    assert not (bag / "metadata.yaml").exists()
    with BagReader(bag) as r:
        assert r.recovered and r.storage == storage
        assert r.topics["/odom"].count == 7 and r.topics["/path_note"].count == 1
        assert r.topics["/odom"].type_description_hash == ODOM_HASH
        assert "transient_local" in r.topics["/path_note"].offered_qos_profiles
        assert [m.data for m in r.messages(["/odom"])] == [odom_bytes(i) for i in range(7)]
        assert r.end_time == T0 + 6 * 20_000_000
        assert "no metadata.yaml" in r.lost and "\n" not in r.lost
        assert r.deserialize(next(r.messages(["/odom"]))).child_frame_id == "base_link"
    w.close()


def test_mcap_cut_inside_a_chunk_reads_the_complete_chunks(tmp_path):
    bag = tmp_path / "bag"
    w = BagWriter(bag, "mcap")
    w.add_topic("/odom", ODOM, ODOM_HASH, [QosFields()])
    for i in range(6):
        w.write("/odom", T0 + i, odom_bytes(i))
        if i % 2 == 1:
            w.flush()   # chunks of 2 messages
    file = bag / "bag.mcap"
    size = file.stat().st_size
    w.close()
    data = file.read_bytes()
    (bag / "metadata.yaml").unlink()
    file.write_bytes(data[:size - 40])  # the last chunk's message index cut short
    with BagReader(bag) as r:
        assert r.recovered and r.topics["/odom"].count == 6
    # cut inside the third chunk's record
    second = data.index(b"\x06", data.rindex(odom_bytes(3)))  # the third chunk's opcode
    file.write_bytes(data[:second + 30])
    with BagReader(bag) as r:
        assert r.topics["/odom"].count == 4
        assert f"truncated at byte {second}" in r.lost and "last complete chunk" in r.lost
        assert [m.data for m in r.messages()] == [odom_bytes(i) for i in range(4)]


def test_zstd_mcap_without_footer_is_recovered(tmp_path):
    """Compressed chunks (rosbag2's mcap writer can use zstd) are read by recovery too."""
    bag = write_with_rosbags(tmp_path / "bag", "mcap", n_odom=50, compress=True)
    file = bag / "bag.mcap"
    data = file.read_bytes()
    with BagReader(bag) as r:
        clean = [m.data for m in r.messages()]
    (bag / "metadata.yaml").unlink()
    file.write_bytes(data[:data.rindex(b"\x0f")])  # everything from the Data End record on
    with BagReader(bag) as r:
        assert r.recovered and r.topics["/odom"].count == 50
        assert [m.data for m in r.messages()] == clean


def test_rosbag2_sqlite_bag_without_metadata_is_recovered(tmp_path):
    bag = make_rosbag2_sqlite_bag(tmp_path / "b", n_odom=3, metadata=False)
    with BagReader(bag) as r:
        assert r.recovered and "read the 4 committed messages" in r.lost
        assert r.topics["/odom"].count == 3 and r.topics["/odom"].type_description_hash == ODOM_HASH


# -- bad input ------------------------------------------------------------------------------------

def test_bad_bags_raise_one_line_errors(tmp_path):
    def error(path) -> str:
        with pytest.raises(BagError) as exc:
            BagReader(path)
        assert "\n" not in str(exc.value)
        return str(exc.value)

    assert "bag not found" in error(tmp_path / "nope")
    (tmp_path / "empty").mkdir()
    assert "no metadata.yaml and no .mcap or .db3 file" in error(tmp_path / "empty")
    bag = write_with_rosbags(tmp_path / "bag", "mcap")
    meta = bag / "metadata.yaml"
    good = meta.read_text()
    meta.write_text("rosbag2_bagfile_information: [unclosed\n")
    assert "corrupt metadata: not valid YAML" in error(bag)
    meta.write_text("something_else: 1\n")
    assert "no rosbag2_bagfile_information" in error(bag)
    meta.write_text(good.replace("storage_identifier: mcap", "storage_identifier: rosbag_v1"))
    assert "unknown storage id 'rosbag_v1'" in error(bag)
    meta.write_text(good.replace("version: 9", "version: 12"))
    assert "unsupported rosbag2 version 12" in error(bag)
    meta.write_text(good.replace("- bag.mcap", "- other.mcap", 1))
    assert "storage file missing" in error(bag)
    (tmp_path / "junk").mkdir()
    (tmp_path / "junk" / "x.mcap").write_bytes(b"not an mcap file at all")
    assert "not an mcap file" in error(tmp_path / "junk")
    (tmp_path / "junk2").mkdir()
    (tmp_path / "junk2" / "x.db3").write_bytes(b"SQLite format 3\x00" + b"\xff" * 200)
    assert "unreadable sqlite3 storage" in error(tmp_path / "junk2")


def test_unknown_message_type_is_a_bag_error(tmp_path):
    bag = tmp_path / "bag"
    with BagWriter(bag, "mcap") as w:
        w.add_topic("/x", "my_pkg/msg/Thing", "RIHS01_" + "00" * 32, [QosFields()])
        w.write("/x", T0, b"\x00\x01\x00\x00")
    with BagReader(bag) as r:
        (m,) = list(r.messages())
        assert m.msgtype == "my_pkg/msg/Thing"
        with pytest.raises(BagError, match="unknown message type 'my_pkg/msg/Thing' on /x"):
            r.deserialize(m)


def test_default_topics_are_the_graph_topics():
    from vmpc_ros import conventions
    graph = {absolute(getattr(conventions, n)) for n in dir(conventions) if n.startswith("TOPIC_")}
    # left out on purpose (vmpc_ros/bags/topics.py says why); a new graph topic fails here
    # until someone decides whether it is recorded
    assert set(DEFAULT_TOPICS) - {"/parameter_events"} == graph - {"/predicted_path",
                                                                   "/actuator_command",
                                                                   "/clock"}
