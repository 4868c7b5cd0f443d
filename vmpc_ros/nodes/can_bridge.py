"""can_bridge: the controller's command to the chassis MCU over CAN, and the MCU's feedback back
(thin adapter around vmpc_ros.can: codec, supervisor, monitor, link).

Executable `vmpc_can_bridge` (python-can owns the console script name `can_bridge`), node name
`can_bridge`: `ros2 run vmpc_ros vmpc_can_bridge --ros-args --params-file config/can_bridge.yaml`.

A managed (lifecycle) node, rclpy.lifecycle (services `~/change_state`, `~/get_state`, ...;
`ros2 lifecycle set /can_bridge <transition>`):
- configure: reads the DBC and the vehicle file and opens the bus, checking it (python-can
  opens it; on socketcan the interface must exist and be up). A problem fails the transition,
  with one line naming the file, the key or the bus (logged, in the diagnostics'
  `last_transition_error`); the node stays unconfigured. The receiving thread starts: the
  supervisor follows the MCU's feedback from here on (`actuator_feedback` is published only
  while active).
- activate: the sending thread starts; commands reach the MCU. The supervisor forgets any
  earlier command and steering target (the first frames hold the measured angle, "no command
  yet", until a command arrives); the engagement is kept (a take-over still needs ~/engage).
- deactivate: the sending thread ends, then the two stop frames of a leaving bridge go out
  (stop request, speed 0, steering held, both enabled; nothing enabled while disengaged), and
  from then on no frame at all: the MCU stops by its own command timeout, as after a bridge
  that left. Commands received while not active are dropped, never framed later.
- cleanup: receiving ends, the bus is closed. shutdown, from any state, and the node's
  destruction (Ctrl-C, SIGTERM): the stop frames if active, then the bus closed.
`autostart` (default true) makes the node configure and activate itself at start-up, for
`ros2 run` and launch files without a lifecycle manager: there a file problem (DBC, vehicle
file) ends the node with its one-line reason and exit code 1, and a bus problem (no such interface,
interface down) is retried, configure after configure, with the reconnect backoff, ERROR "CAN
bus down: ..." in the diagnostics meanwhile (a USB adapter plugged in late, an interface brought
up after the node). With `autostart: false` a manager (vmpc-bringup --can,
launch/vmpc_chassis.launch.py's lifecycle events, nav2_lifecycle_manager, `ros2 lifecycle set`)
drives the transitions. The diagnostics are published in every state (`lifecycle_state`; WARN
while unconfigured or inactive).

While active:
- Subscribes `command` (sensor_msgs/JointState, vmpc_ros.ros.interfaces convention: position of
  `front_wheel_angle` [rad], velocity of `drive` [m/s]).
- Sends the DBC's command frame every `command_period` (0 = the DBC's GenMsgCycleTime; 20 ms in
  config/mcu_chassis.dbc) from a sending thread on the monotonic clock; with `send_on_command`
  a fresh command goes out at once (no sooner than half a period after the previous frame)
  and the period restarts from there, so the frame rate stays the command rate and the
  command waits for no tick. The heartbeat frame goes every `heartbeat_period` (0 = DBC).
  What each frame asks for is vmpc_ros.can.supervisor's decision: the command clamped to the
  DBC range and the vehicle limits (max_steer_angle and max_steer_rate of `vehicle_file`,
  `max_speed`), or a stop request (speed 0, steering held) when the command is older than
  `command_timeout`, or the drive disabled when the MCU's feedback is older than
  `feedback_timeout`, or nothing enabled while disengaged.
- Driver take-over (vmpc_ros.can.supervisor): an MCU in manual override, or an enable the
  bridge asked for that the MCU reports off after `enable_timeout`, disengages the bridge: its
  frames enable nothing (StopRequest 1, speed 0) until a deliberate re-engage, the service
  `~/engage` (std_srvs/Trigger; refused, with the reason, while not active, while the MCU is
  in manual override or silent). `~/disengage` (std_srvs/Trigger) disengages on request.
  `~/engaged` (std_msgs/Bool, latched) says which, on every change. `engage_at_start`
  (default true): the configure is the engage.
- A receiving thread decodes the feedback frame and publishes `actuator_feedback`
  (sensor_msgs/JointState: position of `front_wheel_angle` = measured angle [rad], velocity of
  `drive` = measured speed [m/s], stamped at receipt with the node clock).
- `diagnostics` (diagnostic_msgs/DiagnosticArray, status `can_bridge`) every
  `diagnostics_period` s of steady time: ERROR while the MCU is silent or reports a stopping
  fault, or the bus is down, or an enable was lost; WARN while stopping or disengaged by a
  take-over or a request; OK while tracking. Values: link state, opens
  and failures (reconnects), frames sent, received / feedback / unknown / malformed frames,
  counter errors, error frames, the last problem, MCU mode and fault bits, feedback and
  command age, refused commands, command-to-frame latency (median and max since the last
  report).
- Foreign traffic: on socketcan the bus has a kernel filter, so only the feedback id reaches
  the receiving thread, and a raw socket drained every 50 ms counts the other frames
  (vmpc_ros/can/foreign.py): 1 kHz of foreign frames cost it no per-frame work in Python.
- Bus faults never end the node: vmpc_ros.can.link reopens the bus with exponential backoff
  (`reconnect_backoff_initial` .. `reconnect_backoff_max`).
"""

from __future__ import annotations

import statistics
import threading
import time

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.clock import Clock, ClockType
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool
from std_srvs.srv import Trigger

from vmpc_ros.can.codec import DbcError, McuCodec
from vmpc_ros.can.foreign import ForeignFrameCounter
from vmpc_ros.can.link import BUS_PARAMS, CanLink
from vmpc_ros.can.monitor import ReceiveMonitor
from vmpc_ros.can.supervisor import CommandSupervisor, SafetyLimits
from vmpc_ros.core.params import ConfigError, ParamSpec, config_file, load_vehicle
from vmpc_ros.ros import interfaces as ifc
from vmpc_ros.ros.main import run
from vmpc_ros.ros.parameters import declare_all
from vmpc_ros.ros.realtime import Scheduling, thread_priority_spec

PARAMS = (
    *BUS_PARAMS,
    ParamSpec("vehicle_file", "vehicle_chassis.yaml", "vehicle YAML whose max_steer_angle and "
              "max_steer_rate bound the steering target", read_only=True),
    ParamSpec("max_speed", 10.0, "speed target bound (also bounded by the DBC range)", "m/s",
              0.1, 100.0, read_only=True),
    ParamSpec("command_period", 0.0, "command frame period; 0 = the DBC's GenMsgCycleTime", "s",
              0.0, 1.0, read_only=True),
    ParamSpec("heartbeat_period", 0.0, "heartbeat frame period; 0 = the DBC's GenMsgCycleTime", "s",
              0.0, 10.0, read_only=True),
    ParamSpec("send_on_command", True, "send a fresh command at once and restart the period",
              read_only=True),
    ParamSpec("command_timeout", 0.2, "a command older than this: stop request", "s", 0.01, 5.0,
              read_only=True),
    ParamSpec("feedback_timeout", 0.1, "MCU feedback older than this: drive disabled, ERROR", "s",
              0.01, 5.0, read_only=True),
    ParamSpec("enable_timeout", 0.5, "an enable asked for this long and reported off by the MCU "
              "disengages", "s", 0.05, 5.0, read_only=True),
    ParamSpec("engage_at_start", True, "engaged from the start (else only after ~/engage)",
              read_only=True),
    ParamSpec("reconnect_backoff_initial", 0.1, "first wait before reopening a failed bus", "s",
              0.01, 10.0, read_only=True),
    ParamSpec("reconnect_backoff_max", 2.0, "longest wait between reopen attempts", "s", 0.01, 60.0,
              read_only=True),
    ParamSpec("autostart", True, "configure and activate at start-up (false: wait for the "
              "lifecycle transitions of a manager: vmpc-bringup, the launch file)",
              read_only=True),
    ParamSpec("diagnostics_period", 0.5, "period of the diagnostics status (steady time)", "s",
              0.05, 60.0, read_only=True),
    thread_priority_spec("the executor's, which takes the commands, the CAN send and receive "
                         "threads, and the DDS threads; the send and receive threads that the "
                         "transitions start later inherit it"),
)


# HostState of the heartbeat per supervisor state: a disengaged host is not in control ("init")
HEARTBEAT_STATES = {"disengaged": "init"}


class CanBridgeNode(LifecycleNode):
    # its transitions start threads that must run at the node's priority (ros.main.run)
    new_threads_inherit_priority = True

    def __init__(self, **node_options):
        super().__init__("can_bridge", **node_options)
        self.p = p = declare_all(self, PARAMS)
        self._lock = threading.Lock()
        self._wake = threading.Event()
        self._stop_send = threading.Event()
        self._stop_receive = threading.Event()
        self._sender: threading.Thread | None = None
        self._receiver: threading.Thread | None = None
        # the configured resources (None while unconfigured)
        self.codec = self.supervisor = self.monitor = self.link = self.foreign = None
        self._active = False
        self._transition_error = ""        # the last failed transition's reason
        self._bus_failures = 0             # bus checks of configure that failed
        self._bus_error = ""
        self._bus_problem = False          # the last configure failed on the bus, not a file
        self._autostarting = False
        self._retry_timer = None           # autostart's next configure after a bus failure
        self._retry_backoff = p["reconnect_backoff_initial"]
        self._counter = self._hb_counter = 0  # AliveCounters: they run on across transitions
        # the thread_priority in force: ros.main.run sets it once the node is built, for every
        # thread there is then (after an autostart the send and receive threads too); the send
        # and receive threads that later transitions start inherit it from the executor's
        self.scheduling = Scheduling(0, 0)
        self._reset_bookkeeping()

        self.pub_feedback = self.create_lifecycle_publisher(
            JointState, ifc.TOPIC_ACTUATOR_FEEDBACK, ifc.QOS_DEFAULT)
        self.pub_diag = self.create_publisher(DiagnosticArray, ifc.TOPIC_DIAGNOSTICS,
                                              ifc.QOS_DEFAULT)
        self.create_subscription(JointState, ifc.TOPIC_COMMAND, self._on_command,
                                 ifc.QOS_DEFAULT)
        self.pub_engaged = self.create_publisher(Bool, "~/engaged", ifc.QOS_LATCHED)
        self.create_service(Trigger, "~/engage", self._on_engage)
        self.create_service(Trigger, "~/disengage", self._on_disengage)
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)  # timers that sim time must
        #                                                          not stop
        self.create_timer(p["diagnostics_period"], self._publish_diagnostics, clock=self._steady)
        # rclpy 7.1's ~/change_state raises RCLError out of the executor (and ends the node)
        # for a transition id that is not valid in the current state (activate while
        # unconfigured): answer it with success false instead, as rcl does for a label
        change_state = self._service_change_state.callback

        def refuse_invalid(request, response):
            try:
                return change_state(request, response)
            except _rclpy.RCLError:
                response.success = False
                return response

        self._service_change_state.callback = refuse_invalid
        if p["autostart"]:
            self._autostart()

    def _reset_bookkeeping(self) -> None:
        self._fresh_since: float | None = None  # receipt time of a command not yet framed
        self._latencies: list[float] = []
        self._refused = 0
        self._last_refusal = ""
        self._decision = None
        self._feedback = None
        self._thread_errors = 0
        self._last_thread_error = ""
        self._last_frame_sent = -float("inf")
        self._engaged_published: bool | None = None

    # -- lifecycle --------------------------------------------------------------------------

    def _autostart(self) -> None:
        """configure + activate (module docstring): a file problem ends the node with its
        reason, a bus problem is retried with the reconnect backoff."""
        if self._retry_timer is not None:
            self._retry_timer.cancel()
            self.destroy_timer(self._retry_timer)
            self._retry_timer = None
        if self.codec is not None:  # configured meanwhile by a lifecycle manager
            return
        self._autostarting = True
        try:
            configured = self.trigger_configure() == TransitionCallbackReturn.SUCCESS
            if configured:
                if self.trigger_activate() != TransitionCallbackReturn.SUCCESS:
                    raise ConfigError(self._transition_error)
                return
        finally:
            self._autostarting = False
        if not self._bus_problem:  # a file does not mend itself: end the node
            raise ConfigError(self._transition_error.removeprefix("configure failed: "))
        if self._bus_failures == 1:
            self.get_logger().error(f"{self._transition_error}; configure retried with backoff "
                                    f"up to {self.p['reconnect_backoff_max']:g} s (autostart)")
        delay, self._retry_backoff = self._retry_backoff, min(
            2.0 * self._retry_backoff, self.p["reconnect_backoff_max"])
        self._retry_timer = self.create_timer(delay, self._autostart, clock=self._steady)

    def _failed(self, transition: str, reason: str) -> TransitionCallbackReturn:
        self._transition_error = f"{transition} failed: {reason}"
        if not self._autostarting:
            self.get_logger().error(self._transition_error)
        return TransitionCallbackReturn.FAILURE

    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Read the DBC and the vehicle file, open and check the bus, start receiving."""
        p = self.p
        try:
            codec = McuCodec(config_file(p["dbc_file"]), p["command_message"],
                             p["heartbeat_message"], p["feedback_message"])
            vehicle = load_vehicle(config_file(p["vehicle_file"]))
            low, high = codec.steer_range
            limits = SafetyLimits(
                max_steer=min(vehicle.max_steer_angle, -low, high),
                max_steer_rate=vehicle.max_steer_rate,
                max_speed=min(p["max_speed"], codec.speed_range[1]),
                command_timeout=p["command_timeout"], feedback_timeout=p["feedback_timeout"],
                enable_timeout=p["enable_timeout"])
            period = codec.command.period(p["command_period"])
            heartbeat_period = codec.heartbeat.period(p["heartbeat_period"])
        except (DbcError, ConfigError, ValueError) as exc:
            self._bus_problem = False
            return self._failed("configure", str(exc))
        bus_options = {"receive_own_messages": False}
        foreign = None
        if p["interface"] == "socketcan":
            # only the feedback frame reaches the bus in Python; the rest of the traffic is
            # counted in batches by a raw socket of its own (vmpc_ros/can/foreign.py)
            bus_options["can_filters"] = [{"can_id": codec.feedback.frame_id,
                                           "can_mask": 0x7FF, "extended": False}]
            foreign = ForeignFrameCounter(p["channel"], {
                codec.command.frame_id, codec.heartbeat.frame_id, codec.feedback.frame_id})
        link = CanLink(p["interface"], p["channel"], p["reconnect_backoff_initial"],
                       p["reconnect_backoff_max"], **bus_options)
        problem = link.open_checked()
        if problem is not None:
            self._bus_failures += 1
            self._bus_error, self._bus_problem = problem, True
            return self._failed("configure", problem)
        with self._lock:
            self.codec, self.link, self.foreign = codec, link, foreign
            self.limits, self.period, self.heartbeat_period = limits, period, heartbeat_period
            self.send_on_command = p["send_on_command"]
            self.supervisor = CommandSupervisor(limits, engaged=p["engage_at_start"])
            self.monitor = ReceiveMonitor(codec)
            self._reset_bookkeeping()
            self._transition_error = self._bus_error = ""
            self._bus_failures = 0
        self._retry_backoff = p["reconnect_backoff_initial"]
        self._stop_receive.clear()
        self._receiver = threading.Thread(target=self._receive_loop, name="can_recv",
                                          daemon=True)
        self._receiver.start()
        self._publish_engaged()
        self.get_logger().info(
            f"configured: {p['interface']}:{p['channel']}, {codec.path.name}: command 0x"
            f"{codec.command.frame_id:X} every {period * 1e3:g} ms, feedback 0x"
            f"{codec.feedback.frame_id:X}; |steer| <= {limits.max_steer:g} rad, "
            f"speed <= {limits.max_speed:g} m/s")
        return super().on_configure(state)

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Start sending: commands reach the MCU from the next frame on."""
        with self._lock:
            self.supervisor.restart_commanding()
            self._fresh_since, self._decision = None, None
            self._active = True
        self._stop_send.clear()
        self._wake.clear()
        self._sender = threading.Thread(target=self._send_loop, name="can_send", daemon=True)
        self._sender.start()
        self.get_logger().info("active: commanding the MCU")
        return super().on_activate(state)

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        """The stop frames, then no frame at all (the MCU stops by its own timeout)."""
        self._stop_commanding()
        self.get_logger().info("inactive: stop frames sent, commanding nothing")
        return super().on_deactivate(state)

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Close the bus."""
        self._release()
        return super().on_cleanup(state)

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        """From any state: the stop frames if active, the bus closed if open."""
        self._release()
        return super().on_shutdown(state)

    def on_error(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._release()
        return super().on_error(state)

    def _stop_commanding(self) -> None:
        """End the sending thread, then send the leaving bridge's two stop frames."""
        sender, self._sender = self._sender, None
        if sender is None:
            return
        with self._lock:
            self._active = False
        self._stop_send.set()
        self._wake.set()
        sender.join(timeout=5.0)
        # a last stop request (steering held) rather than the MCU's own timeout
        with self._lock:
            held = self.supervisor.stop_request()
            self._decision = None
        for _ in range(2):
            if self.link.send(self.codec.encode_command(held, self._counter)):
                self._counter += 1

    def _release(self) -> None:
        """Back to unconfigured: commanding stopped, receiving ended, the bus closed."""
        self._stop_commanding()
        receiver, self._receiver = self._receiver, None
        if receiver is not None:
            self._stop_receive.set()
            receiver.join(timeout=5.0)
        with self._lock:
            link, foreign = self.link, self.foreign
            self.codec = self.supervisor = self.monitor = self.link = self.foreign = None
        if link is not None:
            link.close()
        if foreign is not None:
            foreign.close()

    # -- ROS side ---------------------------------------------------------------------------

    def _on_command(self, msg: JointState) -> None:
        if not self._active:  # an inactive bridge takes no command (none is framed later)
            return
        now = time.monotonic()
        try:
            cmd = ifc.command_from_msg(msg)
        except ifc.MessageError as exc:
            with self._lock:
                self._refused += 1
                self._last_refusal = str(exc)
            return
        with self._lock:
            if not self._active:
                return
            self.supervisor.on_command(cmd.steer, cmd.speed, now)
            if self._fresh_since is None:
                self._fresh_since = now
        if self.send_on_command:
            self._wake.set()

    def _on_engage(self, request, response):
        with self._lock:
            if not self._active:
                refused = f"not active (lifecycle state {self._lifecycle_state()})"
            else:
                refused = self.supervisor.engage(time.monotonic())
        response.success = refused is None
        response.message = f"engage refused: {refused}" if refused else "engaged"
        self.get_logger().info(response.message)
        self._publish_engaged()
        return response

    def _on_disengage(self, request, response):
        with self._lock:
            if self.supervisor is None:
                response.success, response.message = False, "not configured"
                return response
            self.supervisor.disengage(time.monotonic())
        response.success, response.message = True, "disengaged"
        self.get_logger().info("disengaged on request")
        self._publish_engaged()
        return response

    def _publish_engaged(self) -> None:
        with self._lock:
            if self.supervisor is None:
                return
            engaged = self.supervisor.engaged
            changed = engaged != self._engaged_published
            self._engaged_published = engaged
            why = self.supervisor.disengagement
        if changed:
            self.pub_engaged.publish(Bool(data=engaged))
            if why is not None and why.cause != "request":
                self.get_logger().warn(f"disengaged: {why.reason}")

    # -- CAN side ---------------------------------------------------------------------------

    def _send_frame(self, now: float) -> None:
        with self._lock:
            decision = self.supervisor.decide(now)
            fresh, self._fresh_since = self._fresh_since, None
            self._decision = decision
        frame = self.codec.encode_command(decision.request, self._counter)
        sent = self.link.send(frame)
        self._last_frame = time.monotonic()  # the end of the send: the spacing rule's origin
        if sent:
            self._counter += 1
            self._last_frame_sent = self._last_frame
            if fresh is not None and decision.state == "tracking":
                latency = self._last_frame - fresh
                with self._lock:
                    self._latencies.append(latency)
                    del self._latencies[:-10000]

    def _guarded(self, loop_name: str, iteration, stop: threading.Event) -> None:
        """Run `iteration` until `stop`; an unexpected exception is counted and reported in
        the diagnostics (the loop goes on after a short pause) instead of ending the thread."""
        while not stop.is_set():
            try:
                iteration()
            except Exception as exc:  # noqa: BLE001 - a thread must not die silently
                with self._lock:
                    self._thread_errors += 1
                    self._last_thread_error = f"{loop_name}: {type(exc).__name__}: {exc}"
                time.sleep(0.05)

    def _send_loop(self) -> None:
        self._next_frame = self._next_heartbeat = time.monotonic()
        self._last_frame = -float("inf")
        self._guarded("send", self._send_iteration, self._stop_send)

    def _send_iteration(self) -> None:
        clock = time.monotonic
        woke = self._wake.wait(max(0.0, min(self._next_frame, self._next_heartbeat) - clock()))
        now = clock()
        if self._stop_send.is_set():  # deactivating: the stop frames are the last ones
            return
        if woke:
            self._wake.clear()
            if now - self._last_frame >= 0.5 * self.period:
                self._next_frame = now  # send the fresh command now, restart the period
            else:  # no two frames closer than half a period
                self._next_frame = min(self._next_frame, self._last_frame + 0.5 * self.period)
        if now >= self._next_frame:
            self._send_frame(now)
            self._next_frame += self.period
            if self._next_frame <= now:  # late by more than a period: do not burst
                self._next_frame = now + self.period
            # on the wire no two frames closer than half a period, however late this ran
            self._next_frame = max(self._next_frame, self._last_frame + 0.5 * self.period)
        if now >= self._next_heartbeat:
            with self._lock:
                state = self._decision.state if self._decision else "init"
            state = HEARTBEAT_STATES.get(state, state)
            if self.link.send(self.codec.encode_heartbeat(state, self._hb_counter)):
                self._hb_counter += 1
            self._next_heartbeat = max(self._next_heartbeat + self.heartbeat_period, now)

    def _receive_loop(self) -> None:
        self._next_drain = 0.0
        self._guarded("receive", self._receive_iteration, self._stop_receive)

    def _receive_iteration(self) -> None:
        msg = self.link.recv(0.05)
        now = time.monotonic()
        if self.foreign is not None and now >= self._next_drain:
            self.foreign.drain()
            self._next_drain = now + 0.05
        if msg is None:
            return
        # the frame's arrival on the monotonic clock: python-can's timestamp is the kernel's
        # receive time (SO_TIMESTAMP, CLOCK_REALTIME), so a frame that waited in the socket
        # while this thread was not scheduled is not taken for a newer one
        queued = time.time() - msg.timestamp
        received = now - queued if 0.0 <= queued <= 1.0 else now
        with self._lock:
            feedback = self.monitor.on_frame(msg.arbitration_id, bytes(msg.data),
                                             msg.is_extended_id, msg.is_error_frame)
            if feedback is not None:
                self.supervisor.on_feedback(feedback, received)
                self._feedback = feedback
        if feedback is not None:
            self._publish_engaged()
        if feedback is not None and self.pub_feedback.is_activated:
            out = JointState()
            out.header.stamp = self.get_clock().now().to_msg()
            out.header.frame_id = ifc.BASE_FRAME
            out.name = [ifc.STEER_JOINT, ifc.DRIVE_JOINT]
            out.position = [feedback.steer, 0.0]
            out.velocity = [0.0, feedback.speed]
            self.pub_feedback.publish(out)

    # -- diagnostics ------------------------------------------------------------------------

    def _lifecycle_state(self) -> str:
        if self._active:
            return "active"
        return "inactive" if self.codec is not None else "unconfigured"

    def _publish_diagnostics(self) -> None:
        if self.codec is None:
            level, message, values = self._unconfigured_status()
            hardware = f"{self.p['interface']}:{self.p['channel']}"
        else:
            level, message, values = self._configured_status()
            hardware = values["bus"]
        arr = DiagnosticArray()
        arr.header.stamp = self.get_clock().now().to_msg()
        status = DiagnosticStatus(level=level, name="can_bridge", message=message,
                                  hardware_id=hardware)
        values["thread_priority"] = str(self.scheduling.priority)
        status.values = [KeyValue(key=k, value=v) for k, v in values.items()]
        arr.status = [status]
        self.pub_diag.publish(arr)

    def _unconfigured_status(self) -> tuple[bytes, str, dict[str, str]]:
        if self._retry_timer is not None:
            level, message = DiagnosticStatus.ERROR, f"CAN bus down: {self._bus_error}"
        elif self._transition_error:
            level, message = DiagnosticStatus.ERROR, self._transition_error
        else:
            level, message = DiagnosticStatus.WARN, \
                "unconfigured: no bus open, no frames sent (lifecycle: configure, activate)"
        return level, message, {
            "lifecycle_state": "unconfigured",
            "bus": f"{self.p['interface']}:{self.p['channel']}", "link_up": "False",
            "link_failures": str(self._bus_failures), "last_link_error": self._bus_error,
            "frames_sent": "0", "last_transition_error": self._transition_error}

    def _configured_status(self) -> tuple[bytes, str, dict[str, str]]:
        now = time.monotonic()
        link = self.link.status()
        with self._lock:
            active = self._active
            decision, fb = self._decision, self._feedback
            counters = self.monitor.counters()
            latencies, self._latencies = self._latencies, []
            command_age = self.supervisor.command_age(now)
            feedback_age = self.supervisor.feedback_age(now)
            refused, refusal = self._refused, self._last_refusal
            disengagement = self.supervisor.disengagement
        state = decision.state if decision else "init"
        reason = decision.reason if decision else "starting"
        frame_age = now - self._last_frame_sent
        threads = [t for t in (self._sender, self._receiver) if t is not None]
        if not all(t.is_alive() for t in threads) or (active and self._sender is None):
            level, message = DiagnosticStatus.ERROR, "a CAN thread has ended"
        elif not link.up:
            level, message = DiagnosticStatus.ERROR, f"CAN bus down: {link.last_error}"
        elif not active:
            level, message = DiagnosticStatus.WARN, \
                "inactive: no frames sent (lifecycle: activate to command the MCU)"
        elif frame_age > 3.0 * self.period + 0.1 and decision is not None:
            level, message = DiagnosticStatus.ERROR, \
                f"no command frame sent for {frame_age:.3f} s ({self._last_thread_error})"
        elif state == "error":
            level, message = DiagnosticStatus.ERROR, reason
        elif state == "tracking":
            level, message = DiagnosticStatus.OK, "tracking"
        elif state == "disengaged":
            # an enable lost without a take-over is the MCU's unexplained act: ERROR; a
            # driver take-over or a requested disengage is a state of the vehicle: WARN
            level = DiagnosticStatus.ERROR if disengagement and \
                disengagement.cause == "enable_lost" else DiagnosticStatus.WARN
            message = f"disengaged: {reason}; call ~/engage to resume"
        else:
            level, message = DiagnosticStatus.WARN, f"stopping: {reason}"
        values = {
            "lifecycle_state": "active" if active else "inactive",
            "bus": f"{link.interface}:{link.channel}", "link_up": str(link.up),
            "link_opens": str(link.opens), "link_failures": str(link.failures),
            "last_link_error": link.last_error, "frames_sent": str(link.frames_sent),
            "state": state, "reason": reason,
            "engaged": str(disengagement is None),
            "disengage_cause": disengagement.cause if disengagement else "",
            "frames_received": str(counters.frames), "feedback_frames": str(counters.feedback),
            "unknown_frames": str(counters.unknown + (self.foreign.count if self.foreign else 0)),
            "malformed_frames": str(counters.malformed),
            "counter_errors": str(counters.counter_errors),
            "error_frames": str(counters.error_frames), "last_problem": counters.last_problem,
            "mcu_mode": fb.mode if fb else "", "mcu_faults": ",".join(fb.faults) if fb else "",
            "measured_steer_rad": f"{fb.steer:.4f}" if fb else "nan",
            "measured_speed_m_s": f"{fb.speed:.2f}" if fb else "nan",
            "feedback_age_s": f"{feedback_age:.3f}", "command_age_s": f"{command_age:.3f}",
            "commands_refused": str(refused), "last_refusal": refusal,
            "thread_errors": str(self._thread_errors), "last_thread_error": self._last_thread_error,
            "foreign_counter_failures": str(self.foreign.failures if self.foreign else 0),
            "command_to_frame_median_s":
                f"{statistics.median(latencies):.6f}" if latencies else "nan",
            "command_to_frame_max_s": f"{max(latencies):.6f}" if latencies else "nan",
            "last_transition_error": self._transition_error,
        }
        return level, message, values

    def destroy_node(self):
        # the shutdown transition from whatever state the node is in; if the context is gone
        # already (Ctrl-C, SIGTERM) the transition cannot be announced, and _release still
        # sends the stop frames of an active bridge and closes the bus
        try:
            self.trigger_shutdown()
        except Exception:  # noqa: BLE001 - leaving: the release below must run
            pass
        self._release()
        return super().destroy_node()


def main(args=None) -> int:
    # an unreadable DBC or vehicle file, a message missing, no period: one line, exit code 1
    return run(CanBridgeNode, args, (ConfigError, DbcError), "can_bridge")


if __name__ == "__main__":
    raise SystemExit(main())
