r"""vmpc-bringup: start the vmpc_ros graph as separate processes (ros2 launch is not available).

Nodes: path_server, localization_bridge, vmpc_controller and, unless --no-sim, chassis_sim
(the simulated chassis). With the simulator the graph runs in lockstep by default: chassis_sim
is the time source (/clock, every node with use_sim_time), starts simulated time once the graph
is connected and the controller has answered, and advances one control period only when the
command answering its sensor data has come (chassis_sim `lockstep`, localization_bridge
`odom_trigger: imu`, vmpc_controller `lockstep`); --real-time-factor is then an upper bound
(0: as fast as the graph answers) and a run's outcome does not depend on the host's load; the
nodes' `thread_priority` is then 0 (no deadline to keep; a real-time priority would take the CPU
from the graph's recorders and probes).
--free-running runs the simulation against the wall clock instead (with --real-time-factor R
as the time source at R x real time; 0: wall-clock time, no /clock). With --can CHANNEL the command
goes through CAN: vmpc_controller -> can_bridge (executable vmpc_can_bridge) -> CHANNEL ->
mcu_emulator -> `actuator_command` -> chassis_sim (its `command` remapped), the MCU's feedback back
through the bridge (`actuator_feedback`); on the chassis (--no-sim) only the bridge is added; a
graph through CAN is free-running (the MCU emulator answers in its own time). Each node gets its
params file from config/ (or --params-dir) plus the overrides below. The graph stops cleanly on
Ctrl-C / SIGTERM (exit 0), or as soon as one node exits (exit 1, naming it).

can_bridge is a managed (lifecycle) node and vmpc-bringup is its lifecycle manager
(vmpc_ros/ros/lifecycle_client.py, the node's lifecycle_msgs services): it starts the bridge with
`autostart: false`, together with the other nodes (none of them waits for it), then requests
configure (the bus opened and checked) and activate (commands reach the MCU) as soon as the
bridge's services are up (within --lifecycle-timeout, default 60 s, each answer within 10 s).
Until it is active the bridge sends nothing and drops the controller's commands. A transition
that fails or is not answered ends vmpc-bringup with one line naming it (and the bridge's
reason) and exit 1, the graph stopped as on a dead node. At the end (Ctrl-C, SIGTERM, a node
exiting) it requests deactivate (the bridge's two stop frames, then silence) and shutdown (the
bus closed) before it signals the processes; a bridge that does not answer within 10 s gets the
signal anyway (its SIGINT is its shutdown: the stop frames too if it was still active). The
nodes run in process groups of their own, so that a terminal's Ctrl-C reaches vmpc-bringup
only and the bridge is deactivated before any node is signalled.

Equivalent lines on a real install (one terminal each; the lockstep simulation as
vmpc-bringup starts it, every node also with `-p use_sim_time:=true`):

    ros2 run vmpc_ros path_server --ros-args \
        --params-file <share>/config/path_server.yaml -p road:=highway
    ros2 run vmpc_ros localization_bridge --ros-args \
        --params-file <share>/config/localization_bridge.yaml -p odom_trigger:=imu \
        -p thread_priority:=0
    ros2 run vmpc_ros vmpc_controller --ros-args \
        --params-file <share>/config/vmpc_controller.yaml -p lockstep:=true \
        -p thread_priority:=0
    # simulation only:
    ros2 run vmpc_ros chassis_sim --ros-args --params-file <share>/config/chassis_sim.yaml \
        -p publish_clock:=true -p lockstep:=true -p real_time_factor:=100.0
    # with --can: the bridge waits unconfigured; then, from another terminal,
    ros2 run vmpc_ros vmpc_can_bridge --ros-args --params-file <share>/config/can_bridge.yaml \
        -p autostart:=false
    ros2 lifecycle set /can_bridge configure
    ros2 lifecycle set /can_bridge activate
    # and at the end, before Ctrl-C in the other terminals:
    ros2 lifecycle set /can_bridge deactivate
    ros2 lifecycle set /can_bridge shutdown
"""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from vmpc_ros.core.params import config_dir
from vmpc_ros.errors import VmpcError

PROG = "vmpc-bringup"
NODES = ("path_server", "localization_bridge", "vmpc_controller", "chassis_sim")
CAN_NODES = ("can_bridge", "mcu_emulator")  # with GraphSpec.can_channel
EXECUTABLES = {"can_bridge": "vmpc_can_bridge"}  # python-can owns the name can_bridge
LOCKSTEP_UNBOUNDED = 100.0  # chassis_sim's real_time_factor bound for "as fast as it answers"
BRIDGE = "can_bridge"      # the managed node vmpc-bringup drives (module docstring)
# the nodes with a thread_priority that lockstep sets to 0 (can_bridge has one too, but a graph
# through CAN is never in lockstep)
PRIORITY_NODES = ("localization_bridge", "vmpc_controller")


class GraphError(VmpcError, RuntimeError):
    """The graph could not be brought up: a node exited meanwhile, or a lifecycle transition of
    the bridge failed (the message names it, in one line)."""


@dataclass(frozen=True)
class TransitionRecord:
    """One lifecycle transition the graph requested of the bridge (monotonic times)."""
    transition: str
    requested: float
    answered: float
    error: str = ""     # empty: done


def executable(name: str) -> str:
    """The node's executable: next to this interpreter (a venv), else the colcon prefix's
    lib/vmpc_ros (where `ros2 run` finds it), else on PATH."""
    here = Path(sys.executable).parent / name
    if here.exists():
        return str(here)
    prefix = Path(sys.prefix) / "lib" / "vmpc_ros" / name
    return str(prefix) if prefix.exists() else name


@dataclass
class GraphSpec:
    road: str = "highway"
    speed: float = 100 / 3.6            # m/s
    sim: bool = True
    plant: str = "mb"
    real_time_factor: float = 0.0       # 0: wall-clock time, no /clock
    schedule: str | None = None
    params_dir: Path | None = None
    extra: dict[str, list[str]] = field(default_factory=dict)  # node -> more ros args
    can_channel: str | None = None      # the command through CAN on this SocketCAN channel
    vehicle_file: str = "vehicle_sedan.yaml"  # the CAN nodes' steering limits (as the controller)
    lockstep: bool = False              # simulation only, not through CAN (module docstring;
                                        # the command line's default is lockstep)
    command_latency: float = 0.0        # s, chassis_sim's modelled command delay
    gate_subscribers: int = 0           # lockstep: ground_truth subscribers the start waits for
    commands: dict[str, list[str]] = field(default_factory=dict)  # node -> its command line
                                        # instead of the installed executable (e.g. a stand-in)
    lifecycle_timeout: float = 60.0     # s: the bridge's lifecycle services appear (its start)
    transition_timeout: float = 10.0    # s: the answer to one lifecycle transition

    @property
    def in_lockstep(self) -> bool:
        return self.sim and self.lockstep and not self.can_channel

    @property
    def sim_time(self) -> bool:
        return self.sim and (self.real_time_factor > 0.0 or self.in_lockstep)

    def nodes(self) -> list[str]:
        nodes = [n for n in NODES if self.sim or n != "chassis_sim"]
        if self.can_channel:
            nodes += [n for n in CAN_NODES if self.sim or n != "mcu_emulator"]
        return nodes


class Graph:
    """The running processes of one graph. `start()` starts them and brings the bridge (if any)
    to active; `stop()` deactivates and shuts the bridge down, then ends every process (SIGINT,
    then SIGKILL). `log` gets vmpc-bringup's progress lines (without its name)."""

    def __init__(self, spec: GraphSpec, env: dict[str, str] | None = None,
                 log_dir: Path | None = None, log: Callable[[str], None] | None = None):
        self.spec = spec
        self.procs: dict[str, subprocess.Popen] = {}
        self.env = dict(os.environ if env is None else env)
        self.log_dir = log_dir
        self.log = log or (lambda _line: None)
        self.transitions: list[TransitionRecord] = []
        self._logs = []
        self._lifecycle = None          # the bridge's LifecycleClient while the graph runs
        self._bridge_active = False

    def ros_args(self, node: str) -> list[str]:
        s = self.spec
        pdir = s.params_dir or config_dir()
        args = ["--ros-args", "--params-file", str(pdir / f"{node}.yaml")]
        sim_time, lockstep = s.sim_time, s.in_lockstep
        if sim_time:
            args += ["-p", "use_sim_time:=true"]
        if node == "path_server":
            args += ["-p", f"road:={s.road}", "-p", f"speed:={s.speed}"]
        if node == "vmpc_controller" and s.schedule:
            args += ["-p", f"schedule:={s.schedule}"]
        if node == "vmpc_controller" and lockstep:
            args += ["-p", "lockstep:=true"]
        if node == "localization_bridge" and lockstep:
            args += ["-p", "odom_trigger:=imu"]  # odometry after every IMU message
        if node in PRIORITY_NODES and lockstep:
            # simulated time waits for the loop: a real-time priority keeps no deadline there
            # and would only take the CPU from the recorders and probes of the graph
            args += ["-p", "thread_priority:=0"]
        if node in CAN_NODES:
            args += ["-p", f"channel:={s.can_channel}", "-p", f"vehicle_file:={s.vehicle_file}"]
            if node == BRIDGE:
                # a managed node: this graph drives its transitions (module docstring)
                args += ["-p", f"max_speed:={max(s.speed * 1.2, 1.0)}",
                         "-p", "autostart:=false"]
            else:
                args += ["-p", "plant:=chassis_sim"]
        if node == "chassis_sim" and s.can_channel:
            # the emulated MCU's servo is the steering lag now; the plant's own is near zero
            args += ["-r", "command:=actuator_command", "-p", "steer_time_constant:=0.005"]
        if node == "chassis_sim":
            sc = load_road(s.road)
            args += ["-p", f"plant:={s.plant}",
                     "-p", f"initial_x:={float(sc.path.x[0])}",
                     "-p", f"initial_y:={float(sc.path.y[0])}",
                     "-p", f"initial_yaw:={float(sc.path.heading[0])}",
                     "-p", f"initial_speed:={s.speed}",
                     "-p", f"publish_clock:={'true' if sim_time else 'false'}",
                     "-p", "start_gate:=true",
                     "-p", f"command_latency:={float(s.command_latency)}"]
            if lockstep:
                rtf = s.real_time_factor if s.real_time_factor > 0.0 else LOCKSTEP_UNBOUNDED
                args += ["-p", "lockstep:=true", "-p", f"real_time_factor:={float(rtf)}",
                         "-p", f"start_ground_truth_subscribers:={s.gate_subscribers}"]
            elif sim_time:
                args += ["-p", f"real_time_factor:={s.real_time_factor}"]
        return args + s.extra.get(node, [])

    def start(self, stop_requested: Callable[[], bool] | None = None) -> None:
        """Start every node at once, then bring the bridge (if any) to active; returns early if
        `stop_requested()` turns true meanwhile. If a node cannot be started, exits before the
        bridge is active (GraphError naming it) or a transition fails (GraphError), stop the
        graph and raise."""
        commands = {node: [*self.spec.commands.get(node, [executable(EXECUTABLES.get(node, node))]),
                           *self.ros_args(node)]
                    for node in self.spec.nodes()}
        try:
            for node, cmd in commands.items():
                out = None
                if self.log_dir is not None:
                    self.log_dir.mkdir(parents=True, exist_ok=True)
                    out = (self.log_dir / f"{node}.log").open("w")
                    self._logs.append(out)
                # a process group of its own: a terminal's Ctrl-C reaches vmpc-bringup only,
                # which deactivates the bridge before it signals the nodes
                self.procs[node] = subprocess.Popen(
                    cmd, env=self.env, stdin=subprocess.DEVNULL, stdout=out,
                    stderr=subprocess.STDOUT if out else None, process_group=0)
            self.log(f"started {', '.join(f'{n} (pid {p.pid})' for n, p in self.procs.items())}")
            if BRIDGE in self.procs:
                self._bring_up_bridge(stop_requested)
        except BaseException:
            self.stop()
            raise

    def _bring_up_bridge(self, stop_requested: Callable[[], bool] | None) -> None:
        """configure, then activate the bridge as soon as its services are up."""
        from vmpc_ros.ros.lifecycle_client import Interrupted, LifecycleClient, LifecycleError
        domain = self.env.get("ROS_DOMAIN_ID", "")
        self._lifecycle = client = LifecycleClient(
            BRIDGE, int(domain) if domain.isdigit() else None, node_name="vmpc_bringup")

        def abort() -> bool:
            return self.dead() is not None or (stop_requested is not None and stop_requested())

        try:
            t0 = time.monotonic()
            client.wait_for_service(self.spec.lifecycle_timeout, "configure", abort)
            self.log(f"{BRIDGE}: lifecycle services up after {time.monotonic() - t0:.1f} s")
            self._transition("configure", abort)
            self._transition("activate", abort)
            self._bridge_active = True
        except Interrupted:
            dead = self.dead()
            if dead is not None:
                raise GraphError(f"{dead[0]} exited with code {dead[1]}") from None
        except LifecycleError as exc:
            raise GraphError(str(exc)) from None

    def _transition(self, transition: str, abort: Callable[[], bool]) -> None:
        """Request one transition of the bridge (bounded: spec.transition_timeout); recorded in
        self.transitions, logged, LifecycleError if it failed."""
        from vmpc_ros.ros.lifecycle_client import LifecycleError
        t0 = time.monotonic()
        try:
            self._lifecycle.change_state(transition, self.spec.transition_timeout, abort)
        except LifecycleError as exc:
            self.transitions.append(TransitionRecord(transition, t0, time.monotonic(), str(exc)))
            raise
        t1 = time.monotonic()
        self.transitions.append(TransitionRecord(transition, t0, t1))
        self.log(f"{BRIDGE}: {transition} done in {t1 - t0:.2f} s")

    def _bring_down_bridge(self) -> None:
        """deactivate (the stop frames) and shutdown (the bus closed), each bounded; a bridge
        that does not answer is left to the signal that follows."""
        client = self._lifecycle
        if client is None:
            return
        from vmpc_ros.ros.lifecycle_client import Interrupted, LifecycleError
        bridge = self.procs.get(BRIDGE)
        try:
            if not client.service_seen or bridge is None or bridge.poll() is not None:
                return
            gone = lambda: bridge.poll() is not None  # noqa: E731
            for transition in ("deactivate", "shutdown") if self._bridge_active else \
                    ("shutdown",):
                try:
                    self._transition(transition, gone)
                except LifecycleError as exc:
                    if exc.answered and transition == "deactivate":
                        continue  # refused (deactivated meanwhile): shutdown still applies
                    self.log(f"{exc}; signalling it")
                    return
                except Interrupted:
                    self.log(f"{BRIDGE} exited during its {transition}")
                    return
                except Exception as exc:  # noqa: BLE001 - the signal below must still come
                    self.log(f"{BRIDGE}: {transition} not requested ({type(exc).__name__}: "
                             f"{exc}); signalling it")
                    return
                if transition == "deactivate":
                    self._bridge_active = False
        finally:
            self._lifecycle = None
            client.close()

    def dead(self) -> tuple[str, int] | None:
        for name, p in self.procs.items():
            if p.poll() is not None:
                return name, p.returncode
        return None

    def stop(self, timeout: float = 10.0) -> None:
        self._bring_down_bridge()
        for p in self.procs.values():
            if p.poll() is None:
                p.send_signal(signal.SIGINT)
        deadline = time.monotonic() + timeout
        for p in self.procs.values():
            try:
                p.wait(max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait(5)
        for f in self._logs:
            f.close()


def load_road(road: str):
    """A road as path_server reads it: an existing file is a CSV road, else a built-in name."""
    from vmpc_ros.sim.scenarios import built_in, from_csv
    return from_csv(road) if Path(road).is_file() else built_in(road)


def add_graph_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--road", default="highway",
                        help="built-in road (double_lane, highway) or a CSV file")
    parser.add_argument("--speed-kmh", type=float, default=100.0, help="reference speed (km/h)")
    parser.add_argument("--plant", default="mb", choices=("mb", "st"), help="chassis_sim plant")
    parser.add_argument("--schedule", default=None,
                        help="controller schedule (default: the params file's)")
    parser.add_argument("--params-dir", type=Path, default=None,
                        help="directory with <node>.yaml params files (default: config/)")
    parser.add_argument("--can", metavar="CHANNEL", default=None,
                        help="send the command through CAN on this SocketCAN channel (e.g. "
                             "vcan0): can_bridge, plus mcu_emulator in simulation (free-running)")
    parser.add_argument("--free-running", action="store_true",
                        help="simulation against the wall clock instead of in lockstep")
    parser.add_argument("--node-command", action="append", default=[], metavar="NODE=COMMAND",
                        help="run NODE from COMMAND (split at spaces) instead of its installed "
                             "executable, e.g. a development build; repeatable")
    parser.add_argument("--lifecycle-timeout", type=float, default=60.0, metavar="SECONDS",
                        help="--can: how long the bridge's lifecycle services may take to "
                             "appear (its start) before its configure counts as failed")
    parser.add_argument("--command-latency", type=float, default=0.0, metavar="SECONDS",
                        help="simulation: modelled delay from a command's stamp to the "
                             "actuators (chassis_sim command_latency, 0..1 s)")


def spec_from_args(args, sim: bool, real_time_factor: float) -> GraphSpec:
    from vmpc_ros.sim.scenarios import ScenarioError
    try:
        load_road(args.road)
    except ScenarioError as exc:
        raise SystemExit(f"{PROG}: error: --road: {exc}") from None
    if not 1.0 <= args.speed_kmh <= 160.0:
        raise SystemExit(f"{PROG}: error: --speed-kmh {args.speed_kmh:g} is out of range [1, 160]")
    if args.params_dir is not None:
        needed = NODES + (CAN_NODES if args.can else ())
        missing = [n for n in needed if not (args.params_dir / f"{n}.yaml").is_file()]
        if missing:
            raise SystemExit(f"{PROG}: error: --params-dir {args.params_dir} lacks "
                             f"{', '.join(m + '.yaml' for m in missing)}")
    if not 0.0 <= args.command_latency <= 1.0:
        raise SystemExit(f"{PROG}: error: --command-latency {args.command_latency:g} is out of "
                         "range [0, 1] s")
    if not 1.0 <= args.lifecycle_timeout <= 3600.0:
        raise SystemExit(f"{PROG}: error: --lifecycle-timeout {args.lifecycle_timeout:g} is out "
                         "of range [1, 3600] s")
    commands = {}
    for item in args.node_command:
        node, sep, command = item.partition("=")
        if not sep or node not in NODES + CAN_NODES or not command.split():
            raise SystemExit(f"{PROG}: error: --node-command {item!r}: expected NODE=COMMAND "
                             f"with NODE one of {', '.join(NODES + CAN_NODES)}")
        commands[node] = command.split()
    lockstep = sim and not args.free_running and not args.can
    return GraphSpec(road=args.road, speed=args.speed_kmh / 3.6, sim=sim, plant=args.plant,
                     real_time_factor=real_time_factor, schedule=args.schedule,
                     params_dir=args.params_dir, can_channel=args.can, lockstep=lockstep,
                     command_latency=args.command_latency, commands=commands,
                     lifecycle_timeout=args.lifecycle_timeout)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog=PROG, description=__doc__.splitlines()[0])
    add_graph_arguments(parser)
    parser.add_argument("--no-sim", action="store_true",
                        help="the real vehicle: do not start chassis_sim")
    parser.add_argument("--real-time-factor", type=float, default=0.0,
                        help="simulation only: lockstep: at most this many times faster than "
                             "wall time (0 = as fast as the graph answers); --free-running: "
                             "sim time this many times faster than wall time (chassis_sim "
                             "publishes /clock), 0 = wall-clock time")
    args = parser.parse_args(argv)
    if args.no_sim and args.real_time_factor:
        raise SystemExit(f"{PROG}: error: --real-time-factor needs the simulator (drop --no-sim)")
    if not (args.real_time_factor == 0.0 or 0.1 <= args.real_time_factor <= 50.0):
        raise SystemExit(f"{PROG}: error: --real-time-factor {args.real_time_factor:g} must be "
                         "0 (wall-clock time) or in [0.1, 50]")
    graph = Graph(spec_from_args(args, not args.no_sim, args.real_time_factor),
                  log=lambda line: print(f"{PROG}: {line}", file=sys.stderr, flush=True))
    stopping = []
    # Ctrl-C and SIGTERM stop the graph; SIGINT handled here, not left to Python's default:
    # a process started in the background of a non-interactive shell inherits SIGINT ignored
    # (and Python then never raises KeyboardInterrupt), which left a whole graph running
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda signum, _frame: stopping.append(signal.Signals(signum).name))
    try:
        graph.start(stop_requested=lambda: bool(stopping))
    except GraphError as exc:  # the graph is stopped already
        print(f"{PROG}: error: {exc}; graph stopped", file=sys.stderr)
        return 1
    try:
        while not stopping:
            dead = graph.dead()
            if dead is not None:
                name, code = dead
                print(f"{PROG}: error: {name} exited with code {code}; stopping the graph",
                      file=sys.stderr)
                graph.stop()
                return 1
            time.sleep(0.1)
    except KeyboardInterrupt:
        pass
    graph.stop()
    print(f"{PROG}: stopped", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
