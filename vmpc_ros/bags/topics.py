"""The topics vmpc-record records by default, as absolute names.

They are the graph's topics (vmpc_ros/conventions.py) that an offline analysis or an offline
re-run of the controller needs: the controller's inputs (/odom, /path, /path_profile), its
output (/command), every node's /diagnostics, the localization's inputs (/lidar_pose, /imu) and
the simulator's /ground_truth (recorded when some node publishes it, i.e. in simulation) and
the CAN bridge's /actuator_feedback (the steering angle and speed the MCU measured; on the
vehicle, or with the MCU emulator).

/parameter_events is recorded too: every node publishes a rcl_interfaces/ParameterEvent there
when a parameter is set, so a live re-tune during a drive (`ros2 param set /vmpc_controller
...`) is in the bag with its time, and an offline re-run can apply it at the same moment. It is
small (a message per parameter change, plus one per node at start-up) and latched by nobody.
Left out: /predicted_path (10 Hz, 25 poses: a by-product the re-run recomputes),
/actuator_command (the MCU emulator's internal drive of the simulated chassis) and /clock
(vmpc-replay --clock re-creates it from the bag's own time).
"""

from __future__ import annotations

from collections.abc import Iterable

from vmpc_ros import conventions as conv

PARAMETER_EVENTS = "/parameter_events"


def absolute(topic: str) -> str:
    """'odom' -> '/odom' (names in a bag are absolute; a relative name is taken from the root
    namespace, as the graph's nodes run there)."""
    topic = topic.strip()
    return topic if topic.startswith("/") else "/" + topic


def absolute_all(topics: Iterable[str]) -> list[str]:
    """Absolute names, in order, without duplicates."""
    out: list[str] = []
    for t in topics:
        a = absolute(t)
        if a not in out:
            out.append(a)
    return out


DEFAULT_TOPICS: tuple[str, ...] = tuple(absolute_all((
    conv.TOPIC_LIDAR_POSE, conv.TOPIC_IMU, conv.TOPIC_ODOM, conv.TOPIC_PATH,
    conv.TOPIC_PATH_PROFILE, conv.TOPIC_COMMAND, conv.TOPIC_DIAGNOSTICS, conv.TOPIC_GROUND_TRUTH,
    conv.TOPIC_ACTUATOR_FEEDBACK, PARAMETER_EVENTS)))

# Recorded when present: a bag without them is complete (a real drive has no simulator truth,
# a simulation without the CAN bridge no actuator feedback).
OPTIONAL_TOPICS: frozenset[str] = frozenset(absolute_all((
    conv.TOPIC_GROUND_TRUTH, conv.TOPIC_ACTUATOR_FEEDBACK, PARAMETER_EVENTS)))
