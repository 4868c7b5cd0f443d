"""mcu_emulator: a stand-in for the chassis MCU on the CAN bus (thin adapter around
vmpc_ros.can.mcu_model and the codec), so the graph can run through CAN:
vmpc_controller -> can_bridge -> CAN -> mcu_emulator -> chassis_sim.

- Receives the DBC's command frames (a frame the codec refuses counts as a checksum error,
  exactly as the MCU model's docstring says); ignores the heartbeat and foreign frames.
- Every `feedback_period` s of steady time (0 = the DBC's GenMsgCycleTime) advances the MCU
  model (steering servo and drive) and sends the feedback frame.
- `plant: internal`: the model's own drive speed is the measured speed.
  `plant: chassis_sim`: publishes `actuator_command` (sensor_msgs/JointState, the command
  convention: servo angle and the MCU's speed setpoint) for a chassis_sim whose `command` is
  remapped to it, and reports the speed of `ground_truth` (nav_msgs/Odometry twist.linear.x).
- `faults` (string, live): comma-separated fault bits to report (e.g. "DriveFault"), for tests;
  a name the DBC's feedback message has no fault bit for is refused, at start (one line, exit
  code 1) as on a live set.
- `mute` (bool, live): stop sending feedback (the MCU falls silent), for tests.
- `manual_override` (bool, live): the driver takes over (McuMode manual_override, no enable
  reported, the host's frames not applied), for tests.
- `drop_enables` (string, live): "steer", "drive" or "steer,drive": the MCU drops those
  enables although the frames ask for them, for tests.
"""

from __future__ import annotations

import math
import threading
import time

from nav_msgs.msg import Odometry
from rclpy.node import Node
from sensor_msgs.msg import JointState

from vmpc_ros.can.codec import DbcError, FrameError, McuCodec
from vmpc_ros.can.link import BUS_PARAMS, CanLink
from vmpc_ros.can.mcu_model import McuModel, McuModelParams
from vmpc_ros.core.params import ConfigError, ParamSpec, config_file, load_vehicle
from vmpc_ros.ros import interfaces as ifc
from vmpc_ros.ros.main import run
from vmpc_ros.ros.parameters import declare_all, handle_changes

_D = McuModelParams()


def _names(text: str) -> set[str]:
    """The names of a comma-separated parameter value ("a, b" -> {"a", "b"})."""
    return {n.strip() for n in text.split(",") if n.strip()}


PARAMS = (
    *BUS_PARAMS,
    ParamSpec("feedback_period", 0.0, "feedback period; 0 = the DBC's GenMsgCycleTime", "s", 0.0,
              1.0, read_only=True),
    ParamSpec("vehicle_file", "vehicle_chassis.yaml", "vehicle YAML: the servo's angle and rate "
              "limits", read_only=True),
    ParamSpec("steer_time_constant", _D.steer_time_constant, "steering servo lag", "s", 0.0, 2.0,
              read_only=True),
    ParamSpec("steer_dead_time", _D.steer_dead_time,
              "dead time from a steering target to the servo", "s", 0.0, 2.0, read_only=True),
    ParamSpec("max_accel", _D.max_accel, "drive acceleration limit", "m/s^2", 0.01, 20.0,
              read_only=True),
    ParamSpec("stop_decel", _D.stop_decel, "deceleration of a stop", "m/s^2", 0.01, 20.0,
              read_only=True),
    ParamSpec("coast_decel", _D.coast_decel, "deceleration with the drive disabled", "m/s^2", 0.0,
              20.0, read_only=True),
    ParamSpec("command_timeout", _D.command_timeout, "no good command for this long: the MCU stops "
              "by itself", "s", 0.01, 5.0, read_only=True),
    ParamSpec("plant", "internal", "internal (the model's speed) or chassis_sim (actuator_command "
              "out, ground_truth speed in)", read_only=True),
    ParamSpec("faults", "", "fault bits to report, comma-separated (tests)"),
    ParamSpec("mute", False, "send no feedback (tests)"),
    ParamSpec("manual_override", False, "driver take-over: McuMode manual_override, the host's "
              "frames not applied (tests)"),
    ParamSpec("drop_enables", "", "enables the MCU drops although asked for: steer, drive, "
              "comma-separated (tests)"),
)


class McuEmulatorNode(Node):
    def __init__(self):
        super().__init__("mcu_emulator")
        p = declare_all(self, PARAMS)
        if p["plant"] not in ("internal", "chassis_sim"):
            raise ConfigError(f"plant = {p['plant']!r} is not internal or chassis_sim")
        try:
            self.codec = McuCodec(config_file(p["dbc_file"]), p["command_message"],
                                  p["heartbeat_message"], p["feedback_message"])
        except DbcError as exc:
            raise ConfigError(str(exc)) from None
        vehicle = load_vehicle(config_file(p["vehicle_file"]))
        self.model = McuModel(McuModelParams(
            max_steer=vehicle.max_steer_angle, max_steer_rate=vehicle.max_steer_rate,
            steer_time_constant=p["steer_time_constant"],
            steer_dead_time=p["steer_dead_time"], max_accel=p["max_accel"],
            stop_decel=p["stop_decel"], coast_decel=p["coast_decel"],
            command_timeout=p["command_timeout"]), self.codec.feedback.counter_modulo)
        self.period = self.codec.feedback.period(p["feedback_period"])
        self.link = CanLink(p["interface"], p["channel"], receive_own_messages=False)
        self._mute = p["mute"]
        reason = self._set_faults(p["faults"])
        if reason:  # a fault bit the DBC does not have: refused at start as on a live set
            raise ConfigError(f"faults = {p['faults']!r}: {reason}")
        self.model.set_manual_override(p["manual_override"])
        reason = self._set_dropped(p["drop_enables"])
        if reason:
            raise ConfigError(f"drop_enables = {p['drop_enables']!r}: {reason}")
        self._lock = threading.Lock()
        handle_changes(self, PARAMS, self._check, self._apply)
        self._stop = threading.Event()
        self._counter = 0
        self.to_plant = p["plant"] == "chassis_sim"
        if self.to_plant:
            self.pub_actuator = self.create_publisher(JointState, ifc.TOPIC_ACTUATOR_COMMAND,
                                                      ifc.QOS_DEFAULT)
            self.create_subscription(Odometry, ifc.TOPIC_GROUND_TRUTH, self._on_ground_truth,
                                     ifc.QOS_DEFAULT)
        self._threads = [threading.Thread(target=self._receive_loop, daemon=True),
                         threading.Thread(target=self._step_loop, daemon=True)]
        for t in self._threads:
            t.start()

    def _fault_problem(self, text: str) -> str | None:
        unknown = _names(text) - set(self.codec.fault_signals)
        if unknown:
            return f"unknown fault bit(s) {', '.join(sorted(unknown))} (the DBC has " \
                   f"{', '.join(self.codec.fault_signals)})"
        return None

    def _set_faults(self, text: str) -> str | None:
        reason = self._fault_problem(text)
        if reason:
            return reason
        names = _names(text)
        for name in self.codec.fault_signals:
            self.model.inject_fault(name, name in names)
        return None

    def _set_dropped(self, text: str) -> str | None:
        try:
            self.model.drop_enables(_names(text))
        except ValueError as exc:
            return str(exc)
        return None

    def _check(self, changes: dict) -> str | None:
        """on-set: fault bits the DBC has, enables the model knows (nothing changes)."""
        if "faults" in changes:
            reason = self._fault_problem(changes["faults"])
            if reason:
                return reason
        if "drop_enables" in changes:
            return McuModel.drop_enables_problem(_names(changes["drop_enables"]))
        return None

    def _apply(self, changes: dict) -> None:
        """post-set: the changes `_check` accepted."""
        with self._lock:
            if "faults" in changes:
                self._set_faults(changes["faults"])
            if "drop_enables" in changes:
                self._set_dropped(changes["drop_enables"])
            if "manual_override" in changes:
                self.model.set_manual_override(changes["manual_override"])
        if "mute" in changes:
            self._mute = changes["mute"]

    def _on_ground_truth(self, msg: Odometry) -> None:
        speed = float(msg.twist.twist.linear.x)
        if math.isfinite(speed):  # a broken plant state must not reach the feedback frame
            with self._lock:
                self.model.measure_speed(speed)

    def _receive_loop(self) -> None:
        command_id = self.codec.command.frame_id
        while not self._stop.is_set():
            msg = self.link.recv(0.05)
            if msg is None or msg.is_error_frame or msg.is_extended_id \
                    or msg.arbitration_id != command_id:
                continue
            try:
                request, counter = self.codec.decode_command(bytes(msg.data))
            except FrameError:
                with self._lock:
                    self.model.on_bad_command()
                continue
            with self._lock:
                self.model.on_command(request, counter)

    def _step_loop(self) -> None:
        next_t = last = time.monotonic()
        while not self._stop.wait(max(0.0, next_t - time.monotonic())):
            now = time.monotonic()
            with self._lock:
                self.model.step(now - last)
                feedback = self.model.feedback(self._counter)
                servo, drive = self.model.steer, self.model.speed
            last = now
            next_t = max(next_t + self.period, now)
            if not self._mute and self.link.send(self.codec.encode_feedback(feedback,
                                                                            self._counter)):
                self._counter += 1
            if self.to_plant:
                self.pub_actuator.publish(ifc.command_to_msg(ifc.Command(servo, drive),
                                                             self.get_clock().now().to_msg()))

    def destroy_node(self):
        self._stop.set()
        for t in self._threads:
            t.join(timeout=1.0)
        self.link.close()
        return super().destroy_node()


def main(args=None) -> int:
    # an unreadable DBC or vehicle file, a message missing, no period: one line, exit code 1
    return run(McuEmulatorNode, args, (ConfigError, DbcError), "mcu_emulator")


if __name__ == "__main__":
    raise SystemExit(main())
