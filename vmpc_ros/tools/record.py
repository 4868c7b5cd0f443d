"""vmpc-record: record topics of the running graph into a rosbag2 bag (mcap or sqlite3).

The bag is what `ros2 bag record` writes (rosbag2 version 9; `ros2 bag play` and vmpc-replay
read it). Each chosen topic is subscribed as soon as a publisher of it appears in the graph (its
type from get_topic_names_and_types), with a QoS adapted to the publishers' offers as rosbag2
does (rosbag2_storage/qos.cpp, adapt_request_to_offers: reliable only if every publisher is,
transient local only if every publisher is, so a latched /path is received); messages are
stored serialized, exactly as received, with the receive time of this node's clock as log time
(sim time with `--ros-args -p use_sim_time:=true`), and each topic's offered QoS profiles and
type hash (from get_publishers_info_by_topic) go into the bag.

Ctrl-C / SIGTERM close the bag (metadata.yaml written, exit 0). The bag is flushed every
--flush-interval seconds (vmpc_ros/bags/recorder.py), so a killed recorder loses at most the
messages of its last interval; vmpc-replay and vmpc_ros.bags.reader read such a bag.
"""

from __future__ import annotations

import argparse
import importlib
import signal
import sys
import time
from datetime import datetime
from pathlib import Path

from vmpc_ros.bags.topics import DEFAULT_TOPICS, OPTIONAL_TOPICS, absolute_all
from vmpc_ros.tools.cli import fail

PROG = "vmpc-record"
DISCOVERY_PERIOD_S = 0.25


def split_ros_args(argv: list[str]) -> tuple[list[str], list[str]]:
    """(this program's arguments, the ROS arguments from `--ros-args` on). Not rclpy's
    remove_ros_args: that also takes `old:=new` words, which --remap uses."""
    if "--ros-args" in argv:
        i = argv.index("--ros-args")
        return argv[:i], argv[i:]
    return argv, []


def message_class(msgtype: str):
    """`pkg/msg/Name` -> the Python class from `pkg.msg`; None if it cannot be imported."""
    parts = msgtype.split("/")
    if len(parts) != 3:
        return None
    try:
        return getattr(importlib.import_module(f"{parts[0]}.{parts[1]}"), parts[2])
    except (ImportError, AttributeError):
        return None


def type_hash_text(h) -> str:
    """rclpy's TypeHash of an endpoint as rosbag2 stores it: RIHS01_<64 hex>; "" if unset."""
    version = getattr(h, "version", 0)
    value = bytes(getattr(h, "value", b"") or b"")
    if version != 1 or not any(value):
        return ""
    return "RIHS01_" + value.hex()


def qos_fields(profile):
    """An rclpy QoSProfile as the pure QosFields of vmpc_ros.bags.recorder."""
    from vmpc_ros.bags.recorder import QosFields

    def name(policy) -> str:
        return getattr(policy, "name", str(policy)).lower()

    return QosFields(history=name(profile.history), depth=int(profile.depth),
                     reliability=name(profile.reliability), durability=name(profile.durability),
                     deadline_ns=profile.deadline.nanoseconds,
                     lifespan_ns=profile.lifespan.nanoseconds,
                     liveliness=name(profile.liveliness),
                     liveliness_lease_duration_ns=profile.liveliness_lease_duration.nanoseconds,
                     avoid_ros_namespace_conventions=bool(profile.avoid_ros_namespace_conventions))


def request_qos(offers):
    """The subscription QoS for a topic's publishers (rosbag2's adapt_request_to_offers), with
    a deep history so that bursts are not dropped."""
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
    reliable = all(o.reliability == ReliabilityPolicy.RELIABLE for o in offers)
    latched = all(o.durability == DurabilityPolicy.TRANSIENT_LOCAL for o in offers)
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                      reliability=ReliabilityPolicy.RELIABLE if reliable
                      else ReliabilityPolicy.BEST_EFFORT,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL if latched
                      else DurabilityPolicy.VOLATILE)


def parse_args(argv: list[str]) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog=PROG, description=__doc__.splitlines()[0],
                                     epilog="ROS arguments go after --ros-args, e.g. "
                                            "--ros-args -p use_sim_time:=true")
    parser.add_argument("--topics", nargs="+", default=None, metavar="TOPIC",
                        help="topics to record (default: " + " ".join(DEFAULT_TOPICS) + ")")
    parser.add_argument("--all", action="store_true", help="record every topic that appears")
    parser.add_argument("--out", "-o", type=Path, default=None,
                        help="bag directory to create (default: rosbag2_<date>-<time>)")
    parser.add_argument("--storage", "-s", choices=("mcap", "sqlite3"), default="mcap",
                        help="storage plugin (default mcap)")
    parser.add_argument("--flush-interval", type=float, default=1.0,
                        help="seconds between flushes: a killed recorder loses at most this "
                             "much (default 1)")
    parser.add_argument("--duration", type=float, default=0.0,
                        help="stop after this many wall seconds (default 0: until Ctrl-C)")
    args = parser.parse_args(argv)
    if args.all and args.topics:
        fail(PROG, "--all and --topics exclude each other")
    if not 0.05 <= args.flush_interval <= 60.0:
        fail(PROG, f"--flush-interval {args.flush_interval:g} is out of range [0.05, 60] s")
    if args.duration < 0.0:
        fail(PROG, f"--duration {args.duration:g} must be >= 0")
    if args.out is None:
        args.out = Path(datetime.now().strftime("rosbag2_%Y_%m_%d-%H_%M_%S"))
    if args.out.exists():
        fail(PROG, f"--out {args.out} exists already (a bag is never overwritten)")
    return args


class _Recorder:
    """Subscribes each wanted topic once a publisher of it appears and writes what arrives to
    the bag, with this node's clock as log time (messages that arrive before the first sim time
    are held and written with it)."""

    def __init__(self, node, writer, wanted: list[str] | None):
        self.node, self.writer, self.wanted = node, writer, wanted
        self.clock = node.get_clock()
        self.sim_time = node.get_parameter("use_sim_time").value
        self.subscriptions: dict[str, object] = {}
        self.skipped: set[str] = set()
        self.pending: list[tuple[str, bytes]] = []   # sim time not yet received: held until it is

    def on_message(self, topic: str):
        def callback(data: bytes) -> None:
            t = self.clock.now().nanoseconds
            if self.sim_time and t == 0:
                self.pending.append((topic, data))
                return
            if self.pending:
                for p_topic, p_data in self.pending:
                    self.writer.write(p_topic, t, p_data)
                self.pending.clear()
            self.writer.write(topic, t, data)
        return callback

    def discover(self) -> None:
        """Subscribe the wanted topics that have publishers now and are not subscribed yet."""
        for topic, types in self.node.get_topic_names_and_types():
            if topic in self.subscriptions or topic in self.skipped:
                continue
            if self.wanted is not None and topic not in self.wanted:
                continue
            if self.wanted is None and topic == "/rosout":
                continue
            self._subscribe(topic, types[0])

    def _subscribe(self, topic: str, msgtype: str) -> None:
        from vmpc_ros.bags.reader import BagError
        infos = self.node.get_publishers_info_by_topic(topic)
        if not infos:
            return
        cls = message_class(msgtype)
        if cls is None:
            print(f"{PROG}: warning: {topic}: type {msgtype} cannot be imported; not "
                  "recorded", file=sys.stderr, flush=True)
            self.skipped.add(topic)
            return
        offers = [i.qos_profile for i in infos]
        type_hash = next(
            (h for h in (type_hash_text(i.topic_type_hash) for i in infos) if h), "")
        try:
            self.writer.add_topic(topic, msgtype, type_hash, [qos_fields(o) for o in offers])
        except BagError as exc:  # e.g. a type without a known hash: the rest goes on
            print(f"{PROG}: warning: {topic}: {exc}; not recorded", file=sys.stderr,
                  flush=True)
            self.skipped.add(topic)
            return
        self.subscriptions[topic] = self.node.create_subscription(
            cls, topic, self.on_message(topic), request_qos(offers), raw=True)
        print(f"{PROG}: recording {topic} ({msgtype}, {len(infos)} publisher"
              f"{'s' if len(infos) > 1 else ''})", file=sys.stderr, flush=True)

    def run(self, args, stop: list[str]) -> None:
        """Discover every DISCOVERY_PERIOD_S, flush every --flush-interval, spin, until a stop
        signal or --duration."""
        import rclpy
        t_start = time.monotonic()
        next_discovery = next_flush = t_start
        while not stop:
            now = time.monotonic()
            if args.duration and now - t_start >= args.duration:
                break
            if now >= next_discovery:
                self.discover()
                next_discovery = now + DISCOVERY_PERIOD_S
            if now >= next_flush:
                self.writer.flush()
                next_flush = now + args.flush_interval
            rclpy.spin_once(self.node, timeout_sec=0.02)

    def close(self) -> None:
        for sub in self.subscriptions.values():
            self.node.destroy_subscription(sub)
        self.writer.close()


def _report(args, recorder: _Recorder, wall: float, cpu: float) -> None:
    """The closing lines: messages per topic, CPU, and the wanted topics that never had a
    publisher."""
    writer, wanted = recorder.writer, recorder.wanted
    total = sum(writer.counts.values())
    per_topic = ", ".join(f"{t} {n}" for t, n in writer.counts.items())
    print(f"{PROG}: closed {args.out}: {total} messages ({per_topic or 'no topics'}); "
          f"CPU {cpu:.1f} s in {wall:.1f} s ({100 * cpu / max(wall, 1e-9):.0f} % of a core)",
          file=sys.stderr, flush=True)
    if wanted is not None:
        never = [t for t in wanted if t not in recorder.subscriptions and t not in OPTIONAL_TOPICS]
        if never:
            print(f"{PROG}: warning: no publisher appeared for {', '.join(never)}",
                  file=sys.stderr, flush=True)


def main(argv: list[str] | None = None) -> int:
    import rclpy
    from rclpy.signals import SignalHandlerOptions
    argv = list(sys.argv[1:] if argv is None else argv)
    own, ros_args = split_ros_args(argv)
    args = parse_args(own)
    wanted = None if args.all else absolute_all(args.topics or DEFAULT_TOPICS)

    from vmpc_ros.bags.reader import BagError
    from vmpc_ros.bags.recorder import BagWriter
    try:
        writer = BagWriter(args.out, args.storage)
    except BagError as exc:
        fail(PROG, str(exc))

    stop: list[str] = []
    rclpy.init(args=["vmpc_record", *ros_args], signal_handler_options=SignalHandlerOptions.NO)
    signal.signal(signal.SIGINT, lambda *_: stop.append("SIGINT"))
    signal.signal(signal.SIGTERM, lambda *_: stop.append("SIGTERM"))
    node = rclpy.create_node("vmpc_record")
    recorder = _Recorder(node, writer, wanted)
    print(f"{PROG}: writing {args.out} ({args.storage}, flush every {args.flush_interval:g} s)",
          file=sys.stderr, flush=True)
    t_start, cpu_start = time.monotonic(), time.process_time()
    try:
        recorder.run(args, stop)
    finally:
        recorder.close()
        node.destroy_node()
        rclpy.try_shutdown()
    _report(args, recorder, time.monotonic() - t_start, time.process_time() - cpu_start)
    return 0


if __name__ == "__main__":
    sys.exit(main())
