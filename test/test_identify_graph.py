"""vmpc-identify on a drive recorded from the simulated chassis through CAN, in real processes
over DDS (vmpc-identify-bench: vmpc-excite -> can_bridge -> python-can's udp_multicast bus on
this namespace's loopback -> mcu_emulator -> chassis_sim, and back as actuator_feedback, with
vmpc-record writing the bag): the emulator's known steering lag and dead time are recovered
within 10 % from a 60 s drive (the target of the identification issue).

Values differ from the bench's defaults (0.2 s, 0.1 s) on purpose. Measured on a loaded 2-core
machine (load average 8-18): lag within 0.1-1 %, dead time within 0.6-1.5 % of the true values
over 60 s drives. The speed loop's time constant (1 / speed_gain of chassis_sim) is checked
within 25 %: chassis_sim runs the plant on its own simulated time, which a busy machine
advances in catch-up bursts against the MCU's wall clock (measured 0.509-0.528 s for 0.5 s).
"""

from __future__ import annotations

import json
import subprocess

from ros_graph import BIN, graph_env, new_domain_id

TAU, DEAD, SPEED_GAIN = 0.15, 0.08, 2.5


def test_identify_recovers_the_emulated_actuator_within_10_percent(tmp_path):
    out = tmp_path / "bench"
    r = subprocess.run([str(BIN / "vmpc-identify-bench"), "--out", str(out), "--seconds", "60",
                        "--seed", "7", "--steer-time-constant", str(TAU),
                        "--steer-dead-time", str(DEAD), "--speed-gain", str(SPEED_GAIN)],
                       env=graph_env(new_domain_id()), capture_output=True, text=True,
                       timeout=280, stdin=subprocess.DEVNULL)
    logs = {p.name: p.read_text()[-1500:] for p in (out / "logs").glob("*.log")}
    assert r.returncode == 0, (r.stdout[-2000:], r.stderr[-2000:], logs)
    print(r.stdout)
    bench = json.loads((out / "bench.json").read_text())
    steer, speed = bench["identify"]["steer"], bench["identify"]["speed"]
    assert steer["duration_s"] > 60.0 and steer["moves"] >= 20
    assert abs(steer["time_constant_s"] - TAU) < 0.10 * TAU, steer
    assert abs(steer["dead_time_s"] - DEAD) < 0.10 * DEAD, steer
    assert 0.0 < steer["time_constant_std_s"] < 0.05 * TAU
    assert speed is not None, bench["identify"]["speed_reason"]
    assert abs(speed["time_constant_s"] - 1.0 / SPEED_GAIN) < 0.25 / SPEED_GAIN, speed
    assert speed["dead_time_s"] < 0.1, speed
    assert bench["chassis_sim"].get("dropped_steps") == "0", bench["chassis_sim"]
    # the written vehicle YAML loads as a vehicle with the identified steering values (to the
    # 4 digits written); the speed loop is no key of it
    from vmpc_ros.core.params import load_vehicle
    vehicle = load_vehicle(out / "vehicle_identified.yaml")
    assert abs(vehicle.steer_time_constant - steer["time_constant_s"]) < 1e-3
    assert abs(vehicle.steer_dead_time - steer["dead_time_s"]) < 1e-3
