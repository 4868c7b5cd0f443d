"""vmpc-identify-bench: record an identification drive of the simulated chassis through CAN with
known actuator values, identify it with vmpc-identify, print true vs identified.

Real processes over DDS: vmpc-excite -> `command` -> can_bridge (vmpc_can_bridge) -> CAN ->
mcu_emulator (its servo: --steer-time-constant, --steer-dead-time) -> `actuator_command` ->
chassis_sim (single-track plant of the chassis; proportional speed loop --speed-gain) ->
`ground_truth` -> mcu_emulator -> CAN -> can_bridge -> `actuator_feedback`; vmpc-record records
/command, /actuator_feedback, /actuator_command and /diagnostics into DIR/bag; vmpc-identify
writes DIR/vehicle_identified.yaml and DIR/identify.json; DIR/bench.json holds true and
identified values and the chain's delays.

CAN bus (--can-interface): `udp_multicast` (python-can's bus between processes on one host, as
UDP multicast on the loopback device; this machine's kernel has no CAN): the tool must then
run in a network namespace of its own (scripts/run-isolated), where it enables multicast on
`lo` and routes 224.0.0.0/4 to it; it refuses to touch a namespace that has any device but lo.
`socketcan` with --can-channel vcan0: a real (v)can interface (make test-vcan's VM, or a
kernel with CAN).

True values: the steering lag is the emulator's. Its dead time d is the emulator's; what
vmpc-identify fits is the whole chain's from the command's stamp to the feedback's stamp,
d + c + f (vmpc_ros/identification/chain.py): c from the command's stamp to the emulator's
servo target (the wait for the emulator's next 20 ms step, 10 ms on average, and the transport
over DDS, the bridge and the CAN bus), measured on the servo angle the emulator publishes on
/actuator_command (recorded too) with its true lag; f from the emulator's step to the
feedback's stamp; both printed, the chain's dead time as a second reference. The excitation's
command period is 17 ms (EXCITE_PERIOD), which puts the commands at 20 phases 1 ms apart of
the bridge's and the MCU's 20 ms cycles: with 20 ms the bridge's frame timer, restarted at
each frame, falls due as the next command arrives and sometimes sends first (the command then
waits half a period), and the emulator samples the commands at one phase that jitter moves by
a step now and then; a 30 s fit came out bimodal then (0.096 s or 0.105 s over its
jackknife blocks). The speed
loop's time constant is 1 / speed_gain (a = k (v_ref - v)); its dead time is only the loop's
sampling (the MCU's 20 ms feedback cycle, the plant's 10 ms step), reported as measured. The
emulator's acceleration limits are set to 20 m/s^2 so that its ramp does not hide the speed
loop, both command timeouts to COMMAND_TIMEOUT, and chassis_sim catches up every step it is
late (on a busy machine it would otherwise drop steps, and the plant's time, hence its speed
loop, would run slower than the wall clock the MCU's servo runs on); the last diagnostics of
chassis_sim (dropped steps, real-time factor) are printed. Exit 0 when the
drive was recorded and identified (whatever the errors; the figures say how close), 1 when a
process failed, 2 on bad arguments or when the namespace cannot be prepared.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from vmpc_ros.tools.bringup import executable
from vmpc_ros.tools.cli import fail

PROG = "vmpc-identify-bench"
VEHICLE = "vehicle_chassis.yaml"
MULTICAST_GROUP = "239.74.163.2"   # python-can's udp_multicast default IPv4 group
# s: the bridge's and the emulated MCU's command timeout (0.2 s and 0.1 s by default). On a
# busy 2-core host the excitation's publisher sometimes stalls 0.1-0.3 s; with the defaults
# the bridge would then ask for a stop (steering held, speed 0) and the recorded command
# would no longer be what the MCU followed.
COMMAND_TIMEOUT = 1.0
# s of constant command before the profile: until the excitation's first command the bridge
# asks for a stop and the emulated MCU brakes the rolling chassis; the lead-in lets the speed
# loop settle back (5 time constants at the default speed gain) before the profile starts.
LEAD_IN = 3.0
# s: the excitation's command period, on purpose not the 20 ms of the bridge's and the MCU's
# cycles (see the module docstring)
EXCITE_PERIOD = 0.017


def prepare_loopback_multicast() -> str | None:
    """Multicast on lo in this network namespace; the reason when it must not or cannot."""
    try:  # /proc/net/dev lists this network namespace's devices (/sys/class/net may not)
        with open("/proc/net/dev") as f:
            devices = sorted(line.split(":")[0].strip() for line in f.readlines()[2:])
    except OSError as exc:
        return f"cannot list the network devices: {exc}"
    if devices != ["lo"]:
        return (f"this network namespace has {', '.join(devices)}: run under "
                "scripts/run-isolated (a namespace with only lo)")
    env = dict(os.environ, PATH=os.environ.get("PATH", "") + ":/usr/sbin:/sbin")
    for cmd in (["ip", "link", "set", "lo", "multicast", "on"],
                ["ip", "route", "replace", "224.0.0.0/4", "dev", "lo"]):
        try:
            r = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=10)
        except (OSError, subprocess.TimeoutExpired) as exc:
            return f"{' '.join(cmd)}: {exc}"
        if r.returncode != 0:
            return f"{' '.join(cmd)}: {r.stderr.strip() or r.returncode}"
    return None


def last_status(bag: Path, name: str) -> dict[str, str]:
    """The values of the last diagnostics status `name` recorded in the bag ({} if none)."""
    from vmpc_ros.bags import decode
    from vmpc_ros.bags.reader import BagError, BagReader
    values: dict[str, str] = {}
    try:
        with BagReader(bag) as reader:
            for m in reader.messages(["/diagnostics"]):
                for st in decode.diagnostics(reader.deserialize(m)):
                    if st.name == name:
                        values = st.values
    except BagError:
        return {}
    return values


def measure_chain(args, bag: Path):
    """The chain's delays (vmpc_ros.identification.chain) from the bag's /command,
    /actuator_command (the emulator's steps) and /actuator_feedback, and the median of the
    bridge's command-to-frame latency medians in its diagnostics (s, nan if none)."""
    from vmpc_ros.bags import decode
    from vmpc_ros.bags.reader import BagReader
    from vmpc_ros.core.params import config_file, load_vehicle
    from vmpc_ros.identification.actuator import Series
    from vmpc_ros.identification.chain import chain_delays
    rows: dict[str, list] = {"/command": [], "/actuator_command": [], "/actuator_feedback": []}
    bridge: list[float] = []
    with BagReader(bag) as reader:
        for m in reader.messages([*rows, "/diagnostics"]):
            msg = reader.deserialize(m)
            if m.topic == "/diagnostics":
                for st in decode.diagnostics(msg):
                    value = float(st.values.get("command_to_frame_median_s", "nan"))
                    if st.name == "can_bridge" and math.isfinite(value):
                        bridge.append(value)
                continue
            try:
                c = decode.command(msg)
            except decode.DecodeError:
                continue
            rows[m.topic].append((c.stamp_ns, c.steer))
    cmd, steps, fb = (np.array(sorted(rows[t]), dtype=float).reshape(-1, 2) for t in rows)
    if len(cmd) < 2 or len(steps) < 2:
        raise ValueError(f"{len(cmd)} commands, {len(steps)} emulator steps in the bag")
    t0 = cmd[0, 0]
    vehicle = load_vehicle(config_file(VEHICLE))
    delays = chain_delays(
        Series.of((cmd[:, 0] - t0) * 1e-9, cmd[:, 1], "/command"),
        Series.of((steps[:, 0] - t0) * 1e-9, steps[:, 1], "/actuator_command"),
        (fb[:, 0] - t0) * 1e-9, args.steer_dead_time, args.steer_time_constant,
        vehicle.max_steer_rate, vehicle.max_steer_angle, start=LEAD_IN - 0.5)
    return delays, float(np.median(bridge)) if bridge else math.nan


def node_commands(args, channel: str, bag: Path) -> dict[str, list[str]]:
    """The graph's processes but the excitation: name -> command line."""
    vehicle = VEHICLE
    can = ["-p", f"interface:={args.can_interface}", "-p", f"channel:={channel}",
           "-p", f"vehicle_file:={vehicle}"]
    return {
        "chassis_sim": [executable("chassis_sim"), "--ros-args", "-r",
                        "command:=actuator_command", "-p", "plant:=st",
                        "-p", f"vehicle_file:={vehicle}", "-p", "steer_time_constant:=0.005",
                        "-p", f"speed_gain:={args.speed_gain}",
                        "-p", f"initial_speed:={args.speed}",
                        "-p", "max_catchup_steps:=10000"],
        "mcu_emulator": [executable("mcu_emulator"), "--ros-args", *can,
                         "-p", "plant:=chassis_sim",
                         "-p", f"steer_time_constant:={args.steer_time_constant}",
                         "-p", f"steer_dead_time:={args.steer_dead_time}",
                         "-p", "max_accel:=20.0", "-p", "stop_decel:=20.0",
                         "-p", f"command_timeout:={COMMAND_TIMEOUT}"],
        "can_bridge": [executable("vmpc_can_bridge"), "--ros-args", *can,
                       "-p", "max_speed:=10.0", "-p", f"command_timeout:={COMMAND_TIMEOUT}"],
        "record": [executable("vmpc-record"), "--out", str(bag), "--storage", args.storage,
                   "--topics", "/command", "/actuator_feedback", "/actuator_command",
                   "/diagnostics"],
    }


def record_drive(args, nodes: dict[str, list[str]], logs: Path) -> str:
    """Start the graph, run vmpc-excite to its end, close the bag, stop everything; "" or what
    failed."""
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    procs: dict[str, subprocess.Popen] = {}
    files = []

    def start(name: str, cmd: list[str]) -> subprocess.Popen:
        f = (logs / f"{name}.log").open("w")
        files.append(f)
        procs[name] = subprocess.Popen(cmd, env=env, stdin=subprocess.DEVNULL, stdout=f,
                                       stderr=subprocess.STDOUT)
        return procs[name]

    def stop(name: str, timeout: float = 15.0) -> None:
        p = procs[name]
        if p.poll() is None:
            p.send_signal(signal.SIGINT)
            try:
                p.wait(timeout)
            except subprocess.TimeoutExpired:
                p.kill()
                try:
                    p.wait(30)
                except subprocess.TimeoutExpired:  # a very slow VM: left to the OS
                    pass

    failed = ""
    try:
        for name, cmd in nodes.items():
            start(name, cmd)
        excite = start("excite", [executable("vmpc-excite"), "--seconds", str(args.seconds),
                                  "--seed", str(args.seed), "--speed", str(args.speed),
                                  "--lead-in", str(LEAD_IN), "--period", str(EXCITE_PERIOD),
                                  "--wait-subscribers", "2",
                                  "--wait-timeout", "60"])
        limit = time.monotonic() + 2.0 * args.seconds + 180.0  # a slow VM starts nodes slowly
        while excite.poll() is None and time.monotonic() < limit:
            dead = [n for n, p in procs.items() if n != "excite" and p.poll() is not None]
            if dead:
                failed = f"{dead[0]} exited with code {procs[dead[0]].returncode}"
                break
            time.sleep(0.2)
        if not failed and excite.poll() != 0:
            failed = f"vmpc-excite ended with {excite.poll()} (log {logs / 'excite.log'})"
        stop("record", 60.0)  # closing writes the bag's summary (a killed one is recovered)
    finally:
        for name in reversed(list(procs)):
            stop(name)
        for f in files:
            f.close()
    return failed


def compare(args, found: dict, chain_dead_time: float) -> list[dict]:
    """Rows of true vs identified values, printed as a table."""
    steer = found["steer"]
    rows = [("steering time constant", args.steer_time_constant,
             steer["time_constant_s"], steer["time_constant_std_s"]),
            ("steering dead time (emulator)", args.steer_dead_time, steer["dead_time_s"],
             steer["dead_time_std_s"]),
            ("steering dead time (chain)", chain_dead_time, steer["dead_time_s"],
             steer["dead_time_std_s"])]
    if found["speed"]:
        rows += [("speed time constant (1/k)", 1.0 / args.speed_gain,
                  found["speed"]["time_constant_s"], found["speed"]["time_constant_std_s"]),
                 ("speed dead time (sampling)", None, found["speed"]["dead_time_s"],
                  found["speed"]["dead_time_std_s"])]
    print(f"{'':30s} {'true':>8s} {'identified':>11s} {'1 sigma':>8s} {'error':>8s}")
    table = []
    for name, t, v, s in rows:
        err = None if not t else 100.0 * (v - t) / t
        print(f"{name:30s} {('%.4f' % t) if t is not None else '-':>8s} {v:11.4f} {s:8.4f} "
              f"{('%+.1f %%' % err) if err is not None else '-':>8s}")
        table.append({"name": name, "true": t, "identified": v, "std": s,
                      "error_percent": err})
    return table


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog=PROG, description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, required=True, help="output directory")
    parser.add_argument("--seconds", type=float, default=60.0, help="excitation length, s")
    parser.add_argument("--seed", type=int, default=0, help="excitation profile seed")
    parser.add_argument("--steer-time-constant", type=float, default=0.2, help="true lag, s")
    parser.add_argument("--steer-dead-time", type=float, default=0.1, help="true dead time, s")
    parser.add_argument("--speed-gain", type=float, default=2.0,
                        help="chassis_sim's speed loop gain, 1/s (time constant 1/k)")
    parser.add_argument("--speed", type=float, default=3.0, help="mean speed, m/s")
    parser.add_argument("--can-interface", default="udp_multicast",
                        choices=("udp_multicast", "socketcan"))
    parser.add_argument("--can-channel", default=None,
                        help=f"default {MULTICAST_GROUP} (udp_multicast), vcan0 (socketcan)")
    parser.add_argument("--storage", default="mcap", choices=("mcap", "sqlite3"))
    args = parser.parse_args(argv)
    for name, value, low, high in (("--seconds", args.seconds, 5.0, 600.0),
                                   ("--steer-time-constant", args.steer_time_constant, 0.01, 2.0),
                                   ("--steer-dead-time", args.steer_dead_time, 0.0, 0.45),
                                   ("--speed-gain", args.speed_gain, 0.2, 20.0),
                                   ("--speed", args.speed, 1.0, 8.0)):
        if not (math.isfinite(value) and low <= value <= high):
            fail(PROG, f"{name} {value:g} is out of range [{low:g}, {high:g}]")
    channel = args.can_channel or (MULTICAST_GROUP if args.can_interface == "udp_multicast"
                                   else "vcan0")
    bag, logs = args.out / "bag", args.out / "logs"
    if bag.exists():
        fail(PROG, f"{bag} exists (choose a new --out)")
    if args.can_interface == "udp_multicast":
        reason = prepare_loopback_multicast()
        if reason:
            fail(PROG, reason)
    logs.mkdir(parents=True, exist_ok=True)

    started = time.monotonic()
    failed = record_drive(args, node_commands(args, channel, bag), logs)
    wall = time.monotonic() - started
    if failed:
        for log in sorted(logs.glob("*.log")):  # the logs may not outlive a VM: show their ends
            tail = log.read_text(errors="replace").splitlines()[-5:]
            print(f"--- {log.name}:\n" + "\n".join(tail), file=sys.stderr)
        print(f"{PROG}: error: {failed}; logs in {logs}", file=sys.stderr)
        return 1

    from vmpc_ros.tools import identify
    out = args.out
    code = identify.main([str(bag), "--vehicle", "chassis", "--out",
                          str(out / "vehicle_identified.yaml"), "--json",
                          str(out / "identify.json")])
    if code != 0:
        return code
    found = json.loads((out / "identify.json").read_text())
    sim = last_status(bag, "chassis_sim: simulation")
    from vmpc_ros.bags.reader import BagError
    try:
        delays, bridge = measure_chain(args, bag)
    except (ValueError, BagError) as exc:
        print(f"{PROG}: error: cannot time the chain: {exc}", file=sys.stderr)
        return 1
    chain = dict(delays.summary(), bridge_command_to_frame_median_s=bridge)
    print(f"{PROG}: {args.seconds:g} s drive through CAN ({args.can_interface} {channel}), "
          f"{wall:.0f} s wall")
    print(f"{PROG}: chain: command stamp -> the emulator's servo target "
          f"{1e3 * delays.command_delay:.2f} ms (the mean wait for the emulator's step from a "
          f"random time {1e3 * delays.step_wait:.2f} ms, steps of "
          f"{1e3 * delays.step_period:.1f} ms; the "
          f"bridge's command -> frame median {1e3 * bridge:.2f} ms), step -> feedback stamp "
          f"{1e3 * delays.feedback_delay:.2f} ms (median; p95 "
          f"{1e3 * delays.feedback_delay_p95:.2f} ms): +{1e3 * delays.added_dead_time:.1f} ms")
    chain_dead_time = args.steer_dead_time + delays.added_dead_time
    table = compare(args, found, chain_dead_time)
    true = {"steer_time_constant_s": args.steer_time_constant,
            "steer_dead_time_s": args.steer_dead_time,
            "steer_chain_dead_time_s": chain_dead_time,
            "speed_time_constant_s": 1.0 / args.speed_gain}
    (out / "bench.json").write_text(json.dumps(
        {"seconds": args.seconds, "seed": args.seed, "wall_s": wall,
         "can_interface": args.can_interface, "true": true, "identify": found,
         "chassis_sim": sim, "chain": chain, "rows": table}, indent=2) + "\n")
    print(f"{PROG}: chassis_sim: {sim.get('steps', '?')} steps, "
          f"{sim.get('dropped_steps', '?')} dropped, real-time factor "
          f"{sim.get('real_time_factor', '?')}")
    print(f"{PROG}: wrote {out / 'bench.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
