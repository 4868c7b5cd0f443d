r"""vmpc-bringup: start the vmpc_ros graph as separate processes (ros2 launch is not available).

Nodes: path_server, localization_bridge, vmpc_controller and, unless --no-sim, chassis_sim
(the simulated chassis). With the simulator the graph runs in lockstep by default: chassis_sim
is the time source (/clock, every node with use_sim_time), starts simulated time once the graph
is connected and the controller has answered, and advances one control period only when the
command answering its sensor data has come (chassis_sim `lockstep`, localization_bridge
`odom_trigger: imu`, vmpc_controller `lockstep`); --real-time-factor is then an upper bound
(0: as fast as the graph answers) and a run's outcome does not depend on the host's load.
--free-running runs the simulation against the wall clock instead (with --real-time-factor R
as the time source at R x real time; 0: wall-clock time, no /clock). With --can CHANNEL the command
goes through CAN: vmpc_controller -> can_bridge (executable vmpc_can_bridge) -> CHANNEL ->
mcu_emulator -> `actuator_command` -> chassis_sim (its `command` remapped), the MCU's feedback back
through the bridge (`actuator_feedback`); on the chassis (--no-sim) only the bridge is added; a
graph through CAN is free-running (the MCU emulator answers in its own time). Each node gets its
params file from config/ (or --params-dir) plus the overrides below. The graph stops cleanly on
Ctrl-C / SIGTERM (exit 0), or as soon as one node exits (exit 1, naming it). can_bridge is a
lifecycle node: vmpc-bringup has no lifecycle manager, so it starts it with `autostart: true`
(configure and activate at start-up), and its SIGINT at the end is the bridge's shutdown
transition (the stop frames, then the bus closed).

Equivalent lines on a real install (one terminal each; the lockstep simulation as
vmpc-bringup starts it, every node also with `-p use_sim_time:=true`):

    ros2 run vmpc_ros path_server --ros-args \
        --params-file <share>/config/path_server.yaml -p road:=highway
    ros2 run vmpc_ros localization_bridge --ros-args \
        --params-file <share>/config/localization_bridge.yaml -p odom_trigger:=imu
    ros2 run vmpc_ros vmpc_controller --ros-args \
        --params-file <share>/config/vmpc_controller.yaml -p lockstep:=true
    # simulation only:
    ros2 run vmpc_ros chassis_sim --ros-args --params-file <share>/config/chassis_sim.yaml \
        -p publish_clock:=true -p lockstep:=true -p real_time_factor:=100.0
    # with --can:
    ros2 run vmpc_ros vmpc_can_bridge --ros-args --params-file <share>/config/can_bridge.yaml
"""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from vmpc_ros.core.params import config_dir

PROG = "vmpc-bringup"
NODES = ("path_server", "localization_bridge", "vmpc_controller", "chassis_sim")
CAN_NODES = ("can_bridge", "mcu_emulator")  # with GraphSpec.can_channel
EXECUTABLES = {"can_bridge": "vmpc_can_bridge"}  # python-can owns the name can_bridge
LOCKSTEP_UNBOUNDED = 100.0  # chassis_sim's real_time_factor bound for "as fast as it answers"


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
    """The running processes of one graph; `stop()` ends them all (SIGINT, then SIGKILL)."""

    def __init__(self, spec: GraphSpec, env: dict[str, str] | None = None,
                 log_dir: Path | None = None):
        self.spec = spec
        self.procs: dict[str, subprocess.Popen] = {}
        self.env = dict(os.environ if env is None else env)
        self.log_dir = log_dir
        self._logs = []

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
        if node in CAN_NODES:
            args += ["-p", f"channel:={s.can_channel}", "-p", f"vehicle_file:={s.vehicle_file}"]
            if node == "can_bridge":
                # a lifecycle node: with no lifecycle manager here it configures and
                # activates itself; the graph's stop (SIGINT) is its shutdown transition,
                # whose last frames are the stop frames
                args += ["-p", f"max_speed:={max(s.speed * 1.2, 1.0)}",
                         "-p", "autostart:=true"]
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

    def start(self) -> None:
        """Start every node; if any cannot be started, stop those already running and raise."""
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
                self.procs[node] = subprocess.Popen(
                    cmd, env=self.env, stdin=subprocess.DEVNULL, stdout=out,
                    stderr=subprocess.STDOUT if out else None)
        except BaseException:
            self.stop()
            raise

    def dead(self) -> tuple[str, int] | None:
        for name, p in self.procs.items():
            if p.poll() is not None:
                return name, p.returncode
        return None

    def stop(self, timeout: float = 10.0) -> None:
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
                     command_latency=args.command_latency, commands=commands)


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
    graph = Graph(spec_from_args(args, not args.no_sim, args.real_time_factor))
    stopping = []
    # Ctrl-C and SIGTERM stop the graph; SIGINT handled here, not left to Python's default:
    # a process started in the background of a non-interactive shell inherits SIGINT ignored
    # (and Python then never raises KeyboardInterrupt), which left a whole graph running
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda signum, _frame: stopping.append(signal.Signals(signum).name))
    graph.start()
    print(f"{PROG}: started {', '.join(f'{n} (pid {p.pid})' for n, p in graph.procs.items())}",
          file=sys.stderr, flush=True)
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
