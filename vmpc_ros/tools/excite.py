"""vmpc-excite: drive the actuators with an identification profile (in place of the controller).

Publishes `command` (sensor_msgs/JointState, the vmpc_ros/ros/interfaces.py convention) every
--period s of steady time, stamped with the node clock, following
vmpc_ros.identification.excitation (steering trapezoids, speed steps; --seed, --seconds,
--amplitude, --ramp-rate, --speed ...), then exits 0. The k-th command is the profile at
k * --period s: a late tick (a busy machine) stretches the profile in time but never makes the
command jump (each command differs from the last by at most --ramp-rate * --period), so what
the bridge forwards is what was recorded. Before the profile starts it waits until
--wait-subscribers subscriptions are matched on `command` (e.g. 2: the CAN bridge and
vmpc-record; at most --wait-timeout s, then exit 1). ROS arguments after --ros-args.

On the vehicle: a clear, flat area; the command goes to the CAN bridge as the controller's
would, so the bridge's limits and timeouts apply. Ctrl-C stops publishing (the bridge then
stops the vehicle after its command timeout).
"""

from __future__ import annotations

import argparse
import math
import sys
import time

from vmpc_ros.tools.cli import fail

PROG = "vmpc-excite"


def parse(argv: list[str] | None):
    from vmpc_ros.identification.excitation import ExcitationSpec
    d = ExcitationSpec()
    parser = argparse.ArgumentParser(prog=PROG, description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=d.seconds, help="profile length, s")
    parser.add_argument("--seed", type=int, default=d.seed)
    parser.add_argument("--amplitude", type=float, default=d.amplitude,
                        help="largest |front wheel angle|, rad")
    parser.add_argument("--ramp-rate", type=float, default=d.ramp_rate,
                        help="steering ramp rate, rad/s (below the vehicle's max_steer_rate)")
    parser.add_argument("--speed", type=float, default=d.speed, help="mean speed, m/s")
    parser.add_argument("--speed-step", type=float, default=d.speed_step,
                        help="speed steps within +- this, m/s")
    parser.add_argument("--lead-in", type=float, default=d.lead_in,
                        help="s of straight steering at --speed first")
    parser.add_argument("--period", type=float, default=0.02, help="command period, s")
    parser.add_argument("--wait-subscribers", type=int, default=1)
    parser.add_argument("--wait-timeout", type=float, default=30.0, help="s")
    argv = sys.argv[1:] if argv is None else argv
    ros_args: list[str] = []
    if "--ros-args" in argv:
        i = argv.index("--ros-args")
        argv, ros_args = argv[:i], argv[i:]
    args = parser.parse_args(argv)
    checks = {"--seconds": (args.seconds, 1.0, 3600.0),
              "--amplitude": (args.amplitude, 0.01, 1.0),
              "--ramp-rate": (args.ramp_rate, 0.01, 10.0),
              "--speed": (args.speed, 0.1, 40.0),
              "--speed-step": (args.speed_step, 0.0, 10.0),
              "--lead-in": (args.lead_in, 0.0, 60.0),
              "--period": (args.period, 0.005, 1.0),
              "--wait-timeout": (args.wait_timeout, 0.0, 600.0)}
    for name, (value, low, high) in checks.items():
        if not (math.isfinite(value) and low <= value <= high):
            fail(PROG, f"{name} {value:g} is out of range [{low:g}, {high:g}]")
    if args.speed_step >= args.speed:
        fail(PROG, f"--speed-step {args.speed_step:g} must be below --speed {args.speed:g} m/s")
    spec = ExcitationSpec(seconds=args.seconds, seed=args.seed, amplitude=args.amplitude,
                          min_move=min(d.min_move, args.amplitude), ramp_rate=args.ramp_rate,
                          speed=args.speed, speed_step=args.speed_step, lead_in=args.lead_in)
    return args, spec, ros_args


def main(argv: list[str] | None = None) -> int:
    args, spec, ros_args = parse(argv)
    from vmpc_ros.identification.excitation import make_profile
    profile = make_profile(spec)

    import rclpy
    from rclpy.executors import ExternalShutdownException
    from sensor_msgs.msg import JointState

    from vmpc_ros.ros import interfaces as ifc
    rclpy.init(args=["excite", *ros_args])
    node = rclpy.create_node("vmpc_excite")
    pub = node.create_publisher(JointState, ifc.TOPIC_COMMAND, ifc.QOS_DEFAULT)
    code = 0
    try:
        deadline = time.monotonic() + args.wait_timeout
        while pub.get_subscription_count() < args.wait_subscribers:
            if time.monotonic() > deadline:
                node.get_logger().error(f"{pub.get_subscription_count()} of "
                                        f"{args.wait_subscribers} subscribers after "
                                        f"{args.wait_timeout:g} s")
                return 1
            rclpy.spin_once(node, timeout_sec=0.05)
        node.get_logger().info(f"profile of {profile.end:.1f} s: {len(profile.steer_knots)} "
                               f"steering knots, {len(profile.speed_t)} speed levels")
        next_t = time.monotonic()
        for k in range(int(profile.end / args.period) + 1):
            now = time.monotonic()
            steer, speed = profile.at(k * args.period)
            pub.publish(ifc.command_to_msg(ifc.Command(steer, speed),
                                           node.get_clock().now().to_msg()))
            next_t += args.period
            if next_t < now:        # late (a busy machine): skip the missed periods
                next_t = now + args.period
            rclpy.spin_once(node, timeout_sec=0.0)
            time.sleep(max(0.0, next_t - time.monotonic()))
    except (KeyboardInterrupt, ExternalShutdownException):
        code = 0
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return code


if __name__ == "__main__":
    sys.exit(main())
