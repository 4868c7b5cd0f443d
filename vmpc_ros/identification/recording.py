"""The actuator's command and measurement from a recorded drive (a rosbag2 bag as vmpc-record
writes it; pure, no rclpy).

Both topics are sensor_msgs/JointState in the command convention of vmpc_ros/ros/interfaces.py
(decoded by vmpc_ros.bags.decode.command): `/command` carries the commanded front wheel angle
(position of `front_wheel_angle`, rad) and speed (velocity of `drive`, m/s);
`/actuator_feedback` (the CAN bridge) the angle and speed the MCU measured. Each sample is
timed by its header stamp (the command's: when the controller issued it; the feedback's: when
the bridge received it), as seconds since the first command's stamp. A message the decoder
refuses is skipped and counted.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from vmpc_ros.bags import decode
from vmpc_ros.bags.reader import BagError, BagReader
from vmpc_ros.bags.topics import absolute
from vmpc_ros.identification.actuator import IdentificationError, Series

COMMAND_TOPIC = "/command"
FEEDBACK_TOPIC = "/actuator_feedback"
JOINT_STATE = "sensor_msgs/msg/JointState"


@dataclass(frozen=True)
class ActuatorRecording:
    steer_command: Series     # rad
    steer_measured: Series    # rad
    speed_command: Series     # m/s
    speed_measured: Series    # m/s
    skipped: int              # messages the decoder refused
    start_ns: int             # stamp of the first command (t = 0)


def read_actuator_recording(path: str | Path, command_topic: str = COMMAND_TOPIC,
                            feedback_topic: str = FEEDBACK_TOPIC) -> ActuatorRecording:
    """BagError for an unreadable bag or a missing topic, IdentificationError for a bag with
    no usable samples."""
    command_topic, feedback_topic = absolute(command_topic), absolute(feedback_topic)
    samples: dict[str, list[decode.Command]] = {command_topic: [], feedback_topic: []}
    skipped = 0
    with BagReader(path) as bag:
        bag.require([command_topic, feedback_topic])
        for topic in (command_topic, feedback_topic):
            if bag.topics[topic].msgtype != JOINT_STATE:
                raise BagError(f"{path}: {topic} is a {bag.topics[topic].msgtype}, "
                               f"not a {JOINT_STATE}")
        for message in bag.messages([command_topic, feedback_topic]):
            try:
                samples[message.topic].append(decode.command(bag.deserialize(message)))
            except decode.DecodeError:
                skipped += 1
    for topic, rows in samples.items():
        if len(rows) < 2:
            raise IdentificationError(f"{path}: {len(rows)} usable message(s) on {topic}")
    start = min(c.stamp_ns for c in samples[command_topic])

    def series(rows: list[decode.Command], field: str, what: str) -> Series:
        return Series.of([(c.stamp_ns - start) * 1e-9 for c in rows],
                         [getattr(c, field) for c in rows], what)

    cmd, fb = samples[command_topic], samples[feedback_topic]
    return ActuatorRecording(series(cmd, "steer", f"{command_topic} steering"),
                             series(fb, "steer", f"{feedback_topic} steering"),
                             series(cmd, "speed", f"{command_topic} speed"),
                             series(fb, "speed", f"{feedback_topic} speed"),
                             skipped, start)
