"""vmpc-identify on a drive recorded from the simulated chassis through CAN, in real processes
over DDS (vmpc-identify-bench: vmpc-excite -> can_bridge -> python-can's udp_multicast bus on
this namespace's loopback -> mcu_emulator -> chassis_sim, and back as actuator_feedback, with
vmpc-record writing the bag), 30 s of excitation.

What the identification must recover:
- the steering lag: the emulator's time constant (the chain adds no lag), within 10 %;
- the steering dead time of the whole chain from the command's stamp to the feedback's stamp,
  which is what a controller sees: the emulator's dead time d plus what the chain adds,
  measured by the bench from the same bag without the CAN feedback path and without fitting
  the lag (vmpc_ros/identification/chain.py: the delay c that, with the emulator's true lag,
  explains the servo angle the emulator publishes at each step, plus the feedback's stamp
  delay f). Measured: the chain adds 15-21 ms (about 10 ms of waiting for the emulator's 20 ms
  step, 4-10 ms from the command's stamp to the emulator, 0.3-0.5 ms back), and the fit is
  within 2 % of d + c + f idle, loaded and with a busy process; the tolerance is 5 % (about
  5 ms, a quarter of the emulator's step);
- the speed loop's time constant (1 / speed_gain of chassis_sim) within 25 %: chassis_sim runs
  the plant on its own simulated time, which a busy machine advances in catch-up bursts
  against the MCU's wall clock.
"""

from __future__ import annotations

import json
import subprocess

from ros_graph import BIN, graph_env, new_domain_id

TAU, DEAD, SPEED_GAIN, SECONDS = 0.15, 0.08, 2.5, 30


def test_identify_recovers_the_emulated_actuator_and_the_chain_dead_time(tmp_path):
    out = tmp_path / "bench"
    r = subprocess.run([str(BIN / "vmpc-identify-bench"), "--out", str(out), "--seconds",
                        str(SECONDS), "--seed", "12", "--steer-time-constant", str(TAU),
                        "--steer-dead-time", str(DEAD), "--speed-gain", str(SPEED_GAIN)],
                       env=graph_env(new_domain_id()), capture_output=True, text=True,
                       timeout=240, stdin=subprocess.DEVNULL)
    logs = {p.name: p.read_text()[-1500:] for p in (out / "logs").glob("*.log")}
    assert r.returncode == 0, (r.stdout[-2000:], r.stderr[-2000:], logs)
    print(r.stdout)
    bench = json.loads((out / "bench.json").read_text())
    steer, speed, chain = bench["identify"]["steer"], bench["identify"]["speed"], bench["chain"]
    assert steer["duration_s"] > SECONDS and steer["moves"] >= 15
    assert abs(steer["time_constant_s"] - TAU) < 0.10 * TAU, steer
    assert 0.0 < steer["time_constant_std_s"] < 0.05 * TAU
    # the reference: the chain adds about the mean wait for a 20 ms step (10 ms) and the
    # transport, less than 40 ms even on a busy machine
    assert 0.008 < chain["added_dead_time_s"] < 0.04, chain
    reference = bench["true"]["steer_chain_dead_time_s"]
    assert abs(reference - (DEAD + chain["added_dead_time_s"])) < 1e-12
    assert abs(steer["dead_time_s"] - reference) < 0.05 * reference, (steer, chain)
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
