"""vmpc-replay: publish the topics of a rosbag2 bag with their recorded timing (ros2 bag play).

Reads bags of vmpc-record and of `ros2 bag record` (rosbag2 version <= 9, mcap or sqlite3), and
bags whose recorder was killed (what is intact is played; what was lost is said on stderr).
Each message is published as the serialized bytes stored in the bag, at
`start + (log_time - first_log_time - start_offset) / rate` of wall time. Each topic's publisher
offers the QoS the original publishers offered (from the bag; rosbag2's
adapt_offer_to_recorded_offers): a latched /path stays TRANSIENT_LOCAL, so a node started
later still gets it. With --start-offset, each latched topic's last message before the offset
is published at the start (a graph replayed from the middle still gets its path; `ros2 bag
play` skips it). With --clock, rosgraph_msgs/Clock is published on /clock at the given rate
from the bag's time, for nodes run with use_sim_time (record with use_sim_time for bag times in
sim time).
"""

from __future__ import annotations

import argparse
import signal
import sys
import time
from pathlib import Path

from vmpc_ros.bags.topics import absolute
from vmpc_ros.conventions import TOPIC_CLOCK, seconds_to_ns, stamp_parts
from vmpc_ros.tools.cli import fail
from vmpc_ros.tools.record import message_class, split_ros_args

PROG = "vmpc-replay"


def parse_args(argv: list[str]) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog=PROG, description=__doc__.splitlines()[0],
                                     epilog="ROS arguments go after --ros-args")
    parser.add_argument("bag", type=Path, help="bag directory (or its .mcap / .db3 file)")
    parser.add_argument("--rate", "-r", type=float, default=1.0,
                        help="playback speed factor (default 1)")
    parser.add_argument("--start-offset", type=float, default=0.0,
                        help="skip this many seconds of bag time from its start (default 0)")
    parser.add_argument("--loop", "-l", action="store_true", help="play again when done")
    parser.add_argument("--topics", nargs="+", default=None, metavar="TOPIC",
                        help="play only these topics (default: all in the bag)")
    parser.add_argument("--remap", nargs="+", default=[], metavar="OLD:=NEW",
                        help="publish topic OLD as NEW, e.g. /odom:=/odom_recorded")
    parser.add_argument("--clock", nargs="?", type=float, const=100.0, default=0.0,
                        metavar="HZ", help="publish /clock from the bag time at HZ "
                                           "(default 100 when given)")
    parser.add_argument("--delay", type=float, default=1.0,
                        help="wall seconds between creating the publishers and the first "
                             "message, for discovery (default 1)")
    args = parser.parse_args(argv)
    if not 0.01 <= args.rate <= 100.0:
        fail(PROG, f"--rate {args.rate:g} is out of range [0.01, 100]")
    if args.start_offset < 0.0:
        fail(PROG, f"--start-offset {args.start_offset:g} must be >= 0 s")
    if args.clock and not 1.0 <= args.clock <= 1000.0:
        fail(PROG, f"--clock {args.clock:g} is out of range [1, 1000] Hz")
    if not 0.0 <= args.delay <= 60.0:
        fail(PROG, f"--delay {args.delay:g} is out of range [0, 60] s")
    remaps = {}
    for r in args.remap:
        old, sep, new = r.partition(":=")
        if not sep or not old.strip() or not new.strip():
            fail(PROG, f"--remap {r!r}: expected OLD:=NEW")
        remaps[absolute(old)] = absolute(new)
    args.remaps = remaps
    return args


def offered_qos(profiles_yaml: str):
    """The publisher QoS for a topic from its recorded offers: the first profile when all
    agree on reliability and durability, with a keep-last history of its depth (>= 1;
    rosbag2_storage/qos.cpp adapt_offer_to_recorded_offers), else rosbag2's default (reliable,
    volatile, depth 10)."""
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
    from rosbags.interfaces import QosDurability, QosReliability
    from rosbags.rosbag2.metadata import parse_qos
    try:
        offers = parse_qos(profiles_yaml) if profiles_yaml else []
    except Exception:  # noqa: BLE001 - unparsable QoS text: fall back to the default
        offers = []
    default = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                         reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.VOLATILE)
    if not offers or len({(o.reliability, o.durability) for o in offers}) != 1:
        return default
    o = offers[0]
    latched = o.durability == QosDurability.TRANSIENT_LOCAL
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=o.depth if o.depth > 0 else (1 if latched else 10),
        reliability=ReliabilityPolicy.BEST_EFFORT if o.reliability == QosReliability.BEST_EFFORT
        else ReliabilityPolicy.RELIABLE,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE)


def _open_bag(args):
    """The bag's reader, the topics to play that have messages and their message classes;
    exits 2 with one line for an unreadable bag, a missing topic, an unknown type, no messages
    or a start offset past the end."""
    from vmpc_ros.bags.reader import BagError, BagReader
    try:
        reader = BagReader(args.bag)
        topics = (sorted(reader.topics) if args.topics is None
                  else [absolute(t) for t in args.topics])
        reader.require(topics)
    except BagError as exc:
        fail(PROG, str(exc))
    if reader.recovered:
        print(f"{PROG}: warning: {args.bag} was not closed cleanly: {reader.lost}",
              file=sys.stderr, flush=True)
    classes = {}
    for t in topics:
        cls = message_class(reader.topics[t].msgtype)
        if cls is None:
            reader.close()
            fail(PROG, f"unknown message type {reader.topics[t].msgtype!r} on {t} (no Python "
                       "module for it; source the workspace that defines it, or leave the "
                       "topic out with --topics)")
        classes[t] = cls
    playable = [t for t in topics if reader.topics[t].count > 0]
    if not playable:
        reader.close()
        fail(PROG, f"{args.bag}: no messages on {', '.join(topics)}")
    duration = (reader.end_time - reader.start_time) * 1e-9
    if args.start_offset > duration:
        reader.close()
        fail(PROG, f"--start-offset {args.start_offset:g} s is past the end of {args.bag} "
                   f"({duration:.3f} s long)")
    return reader, playable, classes


class _Player:
    """One publisher per played topic (with the recorded offers' QoS), /clock with --clock;
    plays the bag's messages on the wall-clock schedule of the module docstring."""

    def __init__(self, node, reader, playable: list[str], classes: dict, args,
                 stop: list[str]):
        from rclpy.qos import DurabilityPolicy
        from rosgraph_msgs.msg import Clock
        self._clock_msg = Clock
        self.args, self.stop = args, stop
        self.publishers = {t: node.create_publisher(
            classes[t], args.remaps.get(t, t), offered_qos(reader.topics[t].offered_qos_profiles))
            for t in playable}
        self.clock_pub = node.create_publisher(Clock, TOPIC_CLOCK, 10) if args.clock else None
        self.counts = dict.fromkeys(playable, 0)
        self.latched = {t for t, p in self.publishers.items()
                        if p.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL}
        self.first = reader.start_time + seconds_to_ns(args.start_offset)
        self.rate = args.rate
        self.next_clock = 0.0

    def publish_clock(self, bag_ns: int) -> None:
        msg = self._clock_msg()
        msg.clock.sec, msg.clock.nanosec = stamp_parts(max(0, bag_ns))
        self.clock_pub.publish(msg)

    def wait_until(self, wall: float, wall0: float) -> None:
        """Sleep until the wall time `wall`, publishing /clock on the way."""
        while not self.stop:
            now = time.monotonic()
            if self.clock_pub is not None and now >= self.next_clock:
                self.publish_clock(self.first + int((now - wall0) * self.rate * 1e9))
                self.next_clock = max(self.next_clock + 1.0 / self.args.clock, now)
                continue
            target = min(wall, self.next_clock) if self.clock_pub is not None else wall
            if now >= wall:
                return
            time.sleep(min(max(target - now, 0.0), 0.05))

    def play_once(self, reader, playable: list[str]) -> None:
        """The bag from the start offset to its end (or a stop signal); each latched topic's
        last message before the offset first."""
        wall0 = time.monotonic()
        self.next_clock = wall0
        held = {}  # latched topics: their last message before the start offset
        for m in reader.messages(playable):
            if m.log_time < self.first:
                if m.topic in self.latched:
                    held[m.topic] = m
                continue
            for h in held.values():  # the latched state at the offset, at once
                self.publishers[h.topic].publish(h.data)
                self.counts[h.topic] += 1
            held = {}
            self.wait_until(wall0 + (m.log_time - self.first) / self.rate * 1e-9, wall0)
            if self.stop:
                break
            self.publishers[m.topic].publish(m.data)
            self.counts[m.topic] += 1


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    own, ros_args = split_ros_args(argv)
    args = parse_args(own)
    reader, playable, classes = _open_bag(args)

    import rclpy
    from rclpy.signals import SignalHandlerOptions

    from vmpc_ros.bags.reader import BagError

    stop: list[str] = []
    rclpy.init(args=["vmpc_replay", *ros_args], signal_handler_options=SignalHandlerOptions.NO)
    signal.signal(signal.SIGINT, lambda *_: stop.append("SIGINT"))
    signal.signal(signal.SIGTERM, lambda *_: stop.append("SIGTERM"))
    node = rclpy.create_node("vmpc_replay")
    player = _Player(node, reader, playable, classes, args, stop)
    print(f"{PROG}: playing {args.bag}: {', '.join(args.remaps.get(t, t) for t in playable)} "
          f"at {args.rate:g}x", file=sys.stderr, flush=True)
    time.sleep(args.delay)
    t_begin = time.monotonic()
    try:
        while not stop:
            player.play_once(reader, playable)
            if not args.loop:
                break
    except BagError as exc:
        print(f"{PROG}: error: {exc}", file=sys.stderr)
        return 2
    finally:
        reader.close()
        time.sleep(0.2)   # let reliable deliveries of the last messages finish
        node.destroy_node()
        rclpy.try_shutdown()
    wall = time.monotonic() - t_begin
    counts = player.counts
    print(f"{PROG}: published {sum(counts.values())} messages in {wall:.1f} s ("
          + ", ".join(f"{t} {n}" for t, n in counts.items()) + ")", file=sys.stderr, flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
