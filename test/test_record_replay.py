"""vmpc-record and vmpc-replay across real processes over real DDS (test/ros_graph.py helpers).

The test process publishes (a deterministic /odom at 50 or 100 Hz and a latched /path), the
recorder runs as its own process and writes a real rosbag2 bag, vmpc-replay (another process)
plays it back to a subscriber in the test process. Checked: identical bytes, the recorded
QoS (a latched /path still reaches a late subscriber), the timing, a SIGKILLed recorder, and the
CLIs' bad-input exits.
"""

from __future__ import annotations

import signal
import subprocess
import time

import numpy as np
import pytest
from nav_msgs.msg import Odometry, Path
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message, serialize_message
from std_msgs.msg import String

from ros_graph import BIN, graph_env, new_domain_id, test_node, wait_for
from vmpc_ros.bags.reader import BagReader
from vmpc_ros.bags.recorder import BagWriter, QosFields

RELIABLE = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)

# Timing. Both the recorder (receive time = log time) and the replay (an absolute schedule:
# message i at start + (t_i - t_0) / rate) are checked by the schedule error of every message,
# e_i = (t_i - ref_i) - median(t - ref) (ref = publish times for the recorder, bag times / rate for
# the replay; the median removes the constant latency). Measured here on 2 cores (a 2 s run at 50
# Hz, mcap and sqlite3 runs): median |e| 0.1-0.5 ms on an idle machine; with two qemu VMs of
# another job loading both cores, single messages came 50-150 ms late (a 50 Hz rclpy timer's p99
# measured 27 ms on this 2-core machine with both cores loaded; in a full test run beside other
# jobs at load 3-7 one mcap run's p90 was 47 ms). Hence: median |e| < 5 ms (the rhythm is kept),
# 90 % of the messages within 75 ms, none later than 250 ms (what a loaded machine gives, not a
# lost rhythm: a replay that lost it is off by its whole period ratio, seconds over 2 s of play).
MEDIAN_TOLERANCE_S = 0.005
P90_TOLERANCE_S = 0.075
MAX_TOLERANCE_S = 0.250


def schedule_errors(t: np.ndarray, ref: np.ndarray) -> np.ndarray:
    d = t - ref
    return np.abs(d - np.median(d))


def check_timing(label: str, t, ref) -> None:
    e = schedule_errors(np.asarray(t, float), np.asarray(ref, float))
    print(f"{label}: schedule error median {1e3 * np.median(e):.2f} ms, "
          f"p90 {1e3 * np.percentile(e, 90):.2f} ms, max {1e3 * e.max():.2f} ms")
    assert np.median(e) < MEDIAN_TOLERANCE_S
    assert np.percentile(e, 90) < P90_TOLERANCE_S
    assert e.max() < MAX_TOLERANCE_S


RATE = 0.5  # replay at half speed: 4 s of play leave the late /path subscriber time to match


def odom(i: int) -> Odometry:
    m = Odometry()
    m.header.stamp.sec, m.header.stamp.nanosec = i // 50, (i % 50) * 20_000_000
    m.header.frame_id = "map"
    m.child_frame_id = "base_link"
    m.pose.pose.position.x = 0.5 * i
    m.pose.pose.orientation.w = 1.0
    m.twist.twist.linear.x = 27.0 + 0.01 * i
    return m


def latched_path() -> Path:
    p = Path()
    p.header.frame_id = "map"
    p.header.stamp.sec = 7
    return p


def start_recorder(domain: int, tmp_path, storage: str, flush: float = 0.5):
    log = (tmp_path / f"record-{storage}.log").open("w")
    bag = tmp_path / f"bag_{storage}"
    proc = subprocess.Popen([str(BIN / "vmpc-record"), "--topics", "/odom", "/path", "--out",
                             str(bag), "--storage", storage, "--flush-interval", str(flush)],
                            env=graph_env(domain), stdout=log, stderr=subprocess.STDOUT,
                            stdin=subprocess.DEVNULL)
    return proc, bag, log


def publish_odom(pub, n: int, period: float, stop_after=None) -> list[float]:
    """Publish odom(0..n-1) every `period` s (absolute schedule); the publish times."""
    times = []
    t0 = time.monotonic()
    for i in range(n):
        while time.monotonic() < t0 + i * period:
            time.sleep(0.0005)
        pub.publish(odom(i))
        times.append(time.monotonic())
        if stop_after is not None and stop_after(i):
            break
    return times


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_record_then_replay_gives_the_same_bytes_and_timing(tmp_path, storage):
    domain = new_domain_id()
    n = 100
    with test_node(domain, "publisher_probe") as node:
        odom_pub = node.create_publisher(Odometry, "/odom", RELIABLE)
        path_pub = node.create_publisher(Path, "/path", LATCHED)
        path_pub.publish(latched_path())
        recorder, bag, log = start_recorder(domain, tmp_path, storage)
        try:
            assert wait_for(lambda: odom_pub.get_subscription_count() >= 1
                            and path_pub.get_subscription_count() >= 1, 20.0), \
                (tmp_path / f"record-{storage}.log").read_text()
            time.sleep(0.3)
            published = publish_odom(odom_pub, n, 0.02)
            time.sleep(0.5)
        finally:
            recorder.send_signal(signal.SIGINT)
            rc = recorder.wait(15)
            log.close()
    assert rc == 0 and (bag / "metadata.yaml").is_file()

    with BagReader(bag) as r:
        assert not r.recovered and r.storage == storage
        assert r.topics["/odom"].count == n and r.topics["/path"].count == 1
        assert "transient_local" in r.topics["/path"].offered_qos_profiles
        assert r.topics["/odom"].type_description_hash.startswith("RIHS01_")
        recorded = list(r.messages(["/odom"]))
        # contents, not bytes: the CDR padding bytes Fast DDS sends are not
        # rclpy.serialization's zeros
        assert [deserialize_message(m.data, Odometry) for m in recorded] == \
            [odom(i) for i in range(n)]
        assert deserialize_message(next(r.messages(["/path"])).data, Path) == latched_path()
        bag_t = np.array([m.log_time for m in recorded]) * 1e-9
    # receive times (log times) against publish times: recording adds no rhythm of its own
    check_timing(f"record ({storage})", bag_t, published)

    received: list[tuple[float, bytes]] = []
    late_path: list[bytes] = []
    with test_node(domain, "subscriber_probe") as node:
        node.create_subscription(Odometry, "/odom",
                                 lambda d: received.append((time.monotonic(), d)), RELIABLE,
                                 raw=True)
        replay_log = (tmp_path / "replay.log").open("w")
        # --delay: time for the replay's publisher to match this subscriber (2.5 s lost the
        # first 6 messages once on an idle host)
        replay = subprocess.Popen([str(BIN / "vmpc-replay"), str(bag), "--delay", "5.0",
                                   "--rate", str(RATE)],
                                  env=graph_env(domain), stdout=replay_log,
                                  stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)
        try:
            assert wait_for(lambda: len(received) >= n // 2, 20.0)
            # a subscriber that joins after /path was published still gets it (latched)
            node.create_subscription(Path, "/path", lambda d: late_path.append(d), LATCHED,
                                     raw=True)
            assert wait_for(lambda: late_path, 10.0), "the replayed /path is not latched"
            assert replay.wait(20) == 0, (tmp_path / "replay.log").read_text()
            assert wait_for(lambda: len(received) >= n, 5.0), (
                len(received), (tmp_path / "replay.log").read_text())
        finally:
            if replay.poll() is None:
                replay.kill()
            replay_log.close()
    assert [d for _, d in received] == [m.data for m in recorded]  # byte for byte
    assert [deserialize_message(d, Path) for d in late_path] == [latched_path()]
    check_timing(f"replay ({storage}, rate {RATE})", [t for t, _ in received], bag_t / RATE)


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_killed_recorder_loses_at_most_its_last_flush_interval(tmp_path, storage):
    """SIGKILL mid-recording: the bag has no metadata.yaml; what it holds is the first
    messages exactly, and the loss is at most one flush interval of messages."""
    domain = new_domain_id()
    rate, flush = 100.0, 0.5
    kill_at = 180   # after 1.8 s of publishing
    with test_node(domain, "publisher_probe") as node:
        odom_pub = node.create_publisher(Odometry, "/odom", RELIABLE)
        path_pub = node.create_publisher(Path, "/path", LATCHED)
        path_pub.publish(latched_path())
        recorder, bag, log = start_recorder(domain, tmp_path, storage, flush)
        try:
            assert wait_for(lambda: odom_pub.get_subscription_count() >= 1, 20.0)
            time.sleep(0.3)

            def kill(i):
                if i + 1 == kill_at:
                    recorder.send_signal(signal.SIGKILL)
                    recorder.wait(5)
                return i + 1 >= kill_at + 20
            publish_odom(odom_pub, 400, 1.0 / rate, stop_after=kill)
        finally:
            if recorder.poll() is None:
                recorder.kill()
            log.close()
    assert not (bag / "metadata.yaml").exists()
    with BagReader(bag) as r:
        assert r.recovered and r.lost and "\n" not in r.lost
        got = [m.data for m in r.messages(["/odom"])]
        assert r.topics["/path"].count == 1
    lost = kill_at - len(got)
    print(f"SIGKILL ({storage}, flush {flush} s, {rate:g} Hz): {len(got)} of {kill_at} kept, "
          f"{lost} lost; {r.lost}")
    assert [deserialize_message(d, Odometry) for d in got] == [odom(i) for i in range(len(got))]
    # a flush interval of messages, plus one flush period of the recorder's loop (20 ms)
    assert 0 <= lost <= rate * flush + 2
    proc = subprocess.run([str(BIN / "vmpc-replay"), str(bag), "--delay", "0", "--rate", "20"],
                          env=graph_env(domain), capture_output=True, text=True, timeout=30)
    assert proc.returncode == 0, proc.stderr
    warnings = [line for line in proc.stderr.splitlines() if "not closed cleanly" in line]
    assert len(warnings) == 1 and "no metadata.yaml" in warnings[0]
    assert f"/odom {len(got)}" in proc.stderr


# -- bad input -------------------------------------------------------------------------------------

def run_tool(tool: str, *args: str):
    return subprocess.run([str(BIN / tool), *args], capture_output=True, text=True, timeout=30,
                          env=graph_env(new_domain_id()))


def one_line_error(proc, words: str) -> None:
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and words in lines[0], proc.stderr


def small_bag(path, msgtype="std_msgs/msg/String", data=b"\x00\x01\x00\x00\x02\x00\x00\x00a\x00"):
    with BagWriter(path, "mcap") as w:
        w.add_topic("/x", msgtype, "RIHS01_" + "11" * 32, [QosFields()])
        w.write("/x", 1, data)
    return path


def test_replay_bad_input_exits_2_with_one_line(tmp_path):
    one_line_error(run_tool("vmpc-replay", str(tmp_path / "missing")), "bag not found")
    bag = small_bag(tmp_path / "bag")
    one_line_error(run_tool("vmpc-replay", str(bag), "--topics", "/odom", "/x"),
                   "topic not in the bag: /odom")
    meta = bag / "metadata.yaml"
    good = meta.read_text()
    meta.write_text(good[: len(good) // 2] + "\n  - [\n")
    one_line_error(run_tool("vmpc-replay", str(bag)), "corrupt metadata")
    meta.write_text(good)
    one_line_error(run_tool("vmpc-replay", str(bag), "--rate", "0"), "--rate 0 is out of range")
    # one message: the bag is 0 s long (with --loop this used to spin forever, publishing nothing)
    one_line_error(run_tool("vmpc-replay", str(bag), "--start-offset", "1", "--loop"),
                   "--start-offset 1 s is past the end")
    other = small_bag(tmp_path / "other", "my_pkg/msg/Thing")
    one_line_error(run_tool("vmpc-replay", str(other)), "unknown message type 'my_pkg/msg/Thing'")
    (tmp_path / "not_a_bag").mkdir()
    one_line_error(run_tool("vmpc-replay", str(tmp_path / "not_a_bag")), "not a rosbag2 bag")


def test_record_bad_input_exits_2_with_one_line(tmp_path):
    one_line_error(run_tool("vmpc-record", "--out", str(tmp_path)), "exists already")
    one_line_error(run_tool("vmpc-record", "--out", str(tmp_path / "b"), "--flush-interval", "0"),
                   "--flush-interval 0 is out of range")


def test_replay_from_an_offset_keeps_the_latched_path(tmp_path):
    """--start-offset 0.5 on a bag with /path (latched, at 0 s) and /x every 0.1 s: /x from
    0.5 s on only, and /path published at the start, also to a subscriber that joins late."""
    bag = tmp_path / "bag"
    with BagWriter(bag, "mcap") as w:
        w.add_topic("/path", "nav_msgs/msg/Path", "RIHS01_" + "22" * 32,
                    [QosFields(depth=1, durability="transient_local")])
        w.add_topic("/x", "std_msgs/msg/String", "RIHS01_" + "11" * 32, [QosFields()])
        w.write("/path", 10**9, serialize_message(latched_path()))
        for i in range(10):
            w.write("/x", 10**9 + (i + 1) * 10**8, serialize_message(String(data=str(i))))
    domain = new_domain_id()
    got, paths = [], []
    with test_node(domain) as node:
        node.create_subscription(String, "/x", lambda m: got.append(m.data), RELIABLE)
        # rate 0.2: the 0.5 s of the bag after the offset last 2.5 s, time for a late joiner
        replay = subprocess.Popen([str(BIN / "vmpc-replay"), str(bag), "--start-offset", "0.5",
                                   "--delay", "5.0", "--rate", "0.2"], env=graph_env(domain),
                                  stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        try:
            assert wait_for(lambda: got, 20.0)
            node.create_subscription(Path, "/path", lambda m: paths.append(m), LATCHED)
            assert wait_for(lambda: paths, 2.0), "no latched /path after the start offset"
            assert replay.wait(30) == 0, replay.stderr.read()
        finally:
            if replay.poll() is None:
                replay.kill()
    # bag times 1.1 ... 2.0 s; the offset 0.5 s from the first message (1.0 s) keeps >= 1.5 s
    assert got == ["4", "5", "6", "7", "8", "9"]
    assert paths == [latched_path()]


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
@pytest.mark.parametrize("lie, words", [
    (("name: /x", "name: /odom"), "it names /odom (std_msgs/msg/String), which the storage does "
                                  "not hold (stored: /x std_msgs/msg/String x3)"),
    (("type: std_msgs/msg/String", "type: nav_msgs/msg/Odometry"),
     "it says /x is nav_msgs/msg/Odometry, the storage holds std_msgs/msg/String"),
    (("message_count: 3", "message_count: 501"),
     "it says /x has 501 messages, the storage holds 3"),
])
def test_replay_refuses_a_metadata_file_that_lies_about_the_storage(tmp_path, storage, lie,
                                                                      words):
    """A metadata.yaml naming other topics, types or counts than the storage holds played
    "/odom 0 of 501" and exited 0."""
    bag = tmp_path / "bag"
    with BagWriter(bag, storage) as w:
        w.add_topic("/x", "std_msgs/msg/String", "RIHS01_" + "11" * 32, [QosFields()])
        for i in range(3):
            w.write("/x", 1 + i, serialize_message(String(data=str(i))))
    meta = bag / "metadata.yaml"
    text = meta.read_text()
    assert lie[0] in text
    meta.write_text(text.replace(lie[0], lie[1]))
    proc = run_tool("vmpc-replay", str(bag), "--delay", "0")
    one_line_error(proc, "metadata does not match the storage: " + words)
