"""Actuator identification (vmpc_ros/identification, vmpc-identify) on synthetic signals with
known values, and the chain's dead time reference of vmpc-identify-bench on drives through the
MCU model (pure: no rclpy, no DDS; the MCU emulator's servo is test/test_mcu_model.py).

Reference values: closed-form first-order step responses (y = A (1 - exp(-(t - d) / tau)));
a rate-limited step solved independently with scipy's solve_ivp; fits on signals simulated
with known (tau, d), noise-free (recovered to 1e-3) and with white noise (within 4 sigma of the
reported uncertainty, and the reported sigma within a factor 3 of the spread over noise seeds).
The vehicle YAML vmpc-identify writes loads with the vehicle schema, and a controller built from
it models the identified actuator.
"""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest
import yaml
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore
from scipy.integrate import solve_ivp

from vmpc_ros.can.codec import ActuatorRequest
from vmpc_ros.can.mcu_model import McuModel, McuModelParams
from vmpc_ros.core.controller import PathTrackingController
from vmpc_ros.core.params import config_dir, load_controller, load_vehicle, vehicle_from_mapping
from vmpc_ros.identification.actuator import (
    ExcitationError,
    ExcitationLimits,
    FitOptions,
    IdentificationError,
    Series,
    count_moves,
    fit_first_order,
    simulate,
)
from vmpc_ros.identification.chain import chain_delays
from vmpc_ros.identification.excitation import ExcitationSpec, make_profile
from vmpc_ros.identification.vehicle_yaml import MARK, KeyValue, with_actuator_keys
from vmpc_ros.loop.command_loop import CommandLoop
from vmpc_ros.tools import identify as identify_cli

LIMITS = ExcitationLimits(min_move=0.02)
TS = get_typestore(Stores.ROS2_JAZZY)
NS = 1_000_000_000


def profile_signals(seconds=40.0, seed=3, period=0.02):
    """Commands of the excitation profile every `period` s (as vmpc-excite publishes them)."""
    p = make_profile(ExcitationSpec(seconds=seconds, seed=seed))
    t = np.arange(0.0, p.end, period)
    steer, speed = np.array([p.at(k * period) for k in range(len(t))]).T
    return t, steer, speed


def jittered_times(end, period=0.02, jitter=0.004, seed=0):
    rng = np.random.default_rng(seed)
    t = np.arange(0.011, end, period) + rng.uniform(-jitter, jitter, int(np.ceil((end - 0.011)
                                                                               / period)))
    return np.sort(t)


# -- the model ------------------------------------------------------------------------------

def test_step_response_is_the_closed_form_with_any_dead_time():
    tau, d, a, t0 = 0.137, 0.0371, 0.3, 0.013   # d is no multiple of any period here
    cmd = Series.of([0.0, t0, 5.0], [0.0, a, a], "step")
    t = np.linspace(0.0, 1.5, 301)
    y = simulate(cmd, t, tau, d, 0.0)
    expected = np.where(t >= t0 + d, a * (1.0 - np.exp(-(t - t0 - d) / tau)), 0.0)
    assert np.max(np.abs(y - expected)) < 1e-12


def test_rate_limited_step_matches_numerical_integration():
    tau, d, rate, a = 0.2, 0.05, 0.8, 0.5
    cmd = Series.of([0.0, 3.0], [a, a], "step")
    t = np.linspace(0.0, 2.0, 201)
    y = simulate(cmd, t, tau, d, 0.0, rate_limit=rate)

    def rhs(tt, x):
        u = a if tt >= d else 0.0
        return [min(max((u - x[0]) / tau, -rate), rate)]
    ref = solve_ivp(rhs, (0.0, 2.0), [0.0], t_eval=t, max_step=1e-3, rtol=1e-10, atol=1e-12)
    assert np.max(np.abs(y - ref.y[0])) < 2e-4
    # closed form too: a ramp at the rate until |u - y| = rate tau, then the exponential
    ramp_end = d + (a - rate * tau) / rate
    i = np.searchsorted(t, ramp_end) - 1
    assert y[i] == pytest.approx(rate * (t[i] - d), abs=1e-12)
    assert y[-1] == pytest.approx(a - rate * tau * math.exp(-(2.0 - ramp_end) / tau), abs=1e-12)


def test_count_moves_ignores_noise_below_the_move_size():
    rng = np.random.default_rng(0)
    assert count_moves(rng.normal(0.0, 0.003, 2000), 0.02) == 0
    zigzag = np.repeat([0.0, 0.1, -0.1, 0.1, 0.05, 0.2], 50) + rng.normal(0.0, 0.003, 300)
    assert count_moves(zigzag, 0.02) == 5


# -- the fit --------------------------------------------------------------------------------

@pytest.mark.parametrize("tau, d", [(0.2, 0.1), (0.08, 0.03), (0.35, 0.25)])
def test_fit_recovers_known_values_without_noise(tau, d):
    t, steer, _ = profile_signals()
    cmd = Series.of(t, steer, "command")
    to = jittered_times(t[-1])
    y = Series.of(to, simulate(cmd, to, tau, d, 0.0, 0.8, 0.45), "measured")
    fit = fit_first_order(cmd, y, FitOptions(rate_limit=0.8, output_limit=0.45), LIMITS)
    assert fit.time_constant == pytest.approx(tau, rel=1e-3)
    assert fit.dead_time == pytest.approx(d, rel=1e-3)
    assert fit.fit_percent > 99.9


def test_fit_with_noise_is_within_its_uncertainty():
    tau, d, sigma = 0.2, 0.1, 0.005        # rad of white noise (50 x the DBC's resolution)
    t, steer, _ = profile_signals(seconds=30.0)
    cmd = Series.of(t, steer, "command")
    to = jittered_times(t[-1])
    clean = simulate(cmd, to, tau, d, 0.0, 0.8, 0.45)
    fits = []
    for seed in range(6):
        noisy = clean + np.random.default_rng(100 + seed).normal(0.0, sigma, len(to))
        fits.append(fit_first_order(cmd, Series.of(to, noisy, "measured"),
                                    FitOptions(rate_limit=0.8, output_limit=0.45), LIMITS))
    for f in fits:
        assert abs(f.time_constant - tau) < 4 * f.time_constant_std
        assert abs(f.dead_time - d) < 4 * f.dead_time_std
        assert f.rms_residual == pytest.approx(sigma, rel=0.1)
    spread_tau = np.std([f.time_constant for f in fits], ddof=1)
    spread_d = np.std([f.dead_time for f in fits], ddof=1)
    mean_std_tau = np.mean([f.time_constant_std for f in fits])
    mean_std_d = np.mean([f.dead_time_std for f in fits])
    assert spread_tau / 3 < mean_std_tau < 3 * spread_tau
    assert spread_d / 3 < mean_std_d < 3 * spread_d
    assert np.mean([abs(f.time_constant - tau) for f in fits]) < 0.02 * tau


def test_speed_loop_fit_without_rate_limit():
    tau, d = 0.5, 0.03
    t, _, speed = profile_signals(seconds=60.0)
    cmd = Series.of(t, speed, "speed command")
    to = jittered_times(t[-1])
    y = simulate(cmd, to, tau, d, 3.0) + np.random.default_rng(1).normal(0.0, 0.005, len(to))
    fit = fit_first_order(cmd, Series.of(to, y, "speed"), FitOptions(),
                          ExcitationLimits(min_move=0.1))
    assert fit.time_constant == pytest.approx(tau, rel=0.05)
    assert fit.dead_time == pytest.approx(d, abs=0.01)


def test_too_little_excitation_is_refused():
    t = np.arange(0.0, 60.0, 0.02)
    to = jittered_times(60.0)
    straight = Series.of(t, np.zeros_like(t), "command")
    with pytest.raises(ExcitationError, match="too little excitation.*0 command move"):
        fit_first_order(straight, Series.of(to, np.zeros_like(to), "m"), FitOptions(), LIMITS)
    # two small moves of 0.03 rad in a minute: below the 4 moves needed
    two = Series.of(t, np.where((t > 10) & (t < 20), 0.03, 0.0), "command")
    y = Series.of(to, simulate(two, to, 0.2, 0.1, 0.0), "m")
    with pytest.raises(ExcitationError, match="2 command move"):
        fit_first_order(two, y, FitOptions(), LIMITS)
    # the command moves, the "measurement" does not: the wrong signal
    _, steer, _ = profile_signals(seconds=20.0)
    moving = Series.of(np.arange(len(steer)) * 0.02, steer, "command")
    with pytest.raises(ExcitationError, match="hardly moves"):
        fit_first_order(moving, Series.of(to[to < 20.0], np.zeros(np.sum(to < 20.0)), "m"),
                        FitOptions(), LIMITS)


def test_excitation_profile_stays_within_the_rate_and_amplitude():
    spec = ExcitationSpec(seconds=60.0, seed=5)
    p = make_profile(spec)
    t = np.arange(0.0, p.end, 0.001)
    steer = np.interp(t, p.steer_knots_t, p.steer_knots)
    assert np.max(np.abs(np.diff(steer))) / 0.001 <= spec.ramp_rate * (1 + 1e-9)
    assert np.max(np.abs(steer)) <= spec.amplitude
    assert np.all(steer[t < spec.lead_in] == 0.0)
    assert count_moves(steer, 0.02) >= 30       # about one move per 1.9 s (ramp + hold)
    speeds = np.array([p.at(x)[1] for x in np.arange(0.0, p.end, 0.1)])
    assert np.all(np.abs(speeds - spec.speed) <= spec.speed_step)
    again = make_profile(spec)
    assert np.array_equal(again.steer_knots, p.steer_knots)


@pytest.mark.parametrize("argv, word", [(["--seconds", "0"], "--seconds"),
                                        (["--speed-step", "5", "--speed", "3"], "--speed-step"),
                                        (["--ramp-rate", "nan"], "--ramp-rate")])
def test_excite_bad_arguments_exit_2(argv, word, capsys):
    from vmpc_ros.tools import excite
    with pytest.raises(SystemExit) as exc:
        excite.parse(argv)
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and word in err


def test_a_dead_time_beyond_the_search_is_refused():
    t, steer, _ = profile_signals(seconds=30.0)
    cmd = Series.of(t, steer, "command")
    to = jittered_times(t[-1])
    y = Series.of(to, simulate(cmd, to, 0.2, 0.8, 0.0, 0.8, 0.45), "measured")
    with pytest.raises(IdentificationError, match="dead time 0.3 s is at the search bound"):
        fit_first_order(cmd, y, FitOptions(rate_limit=0.8, output_limit=0.45,
                                           max_dead_time=0.3), LIMITS)


# -- the vehicle YAML -----------------------------------------------------------------------

STEER_VALUES = [KeyValue("steer_time_constant", 0.20123, 0.004, "s"),
                KeyValue("steer_dead_time", 0.0987, 0.003, "s")]


def test_vehicle_yaml_replaces_the_keys_in_place_and_keeps_the_file():
    path = config_dir() / "vehicle_chassis.yaml"
    src = path.read_text()
    lines = src.splitlines()
    at = next(i for i, x in enumerate(lines) if x.startswith("steer_time_constant:"))
    assert lines[at + 1].startswith("steer_dead_time:")      # the file's layout, as tested
    once = with_actuator_keys(src, STEER_VALUES, f"{MARK}: first run\nspeed loop: a comment")
    out = once.splitlines()
    # every other line and comment kept, in order; the header and keys where the keys were
    assert out[:at] == lines[:at] and out[at + 4:] == lines[at + 2:]
    assert out[at:at + 2] == [f"# {MARK}: first run", "# speed loop: a comment"]
    assert out[at + 2].startswith("steer_time_constant: 0.2012 ") and "+- 0.004" in out[at + 2]
    assert out[at + 3].startswith("steer_dead_time: 0.0987 ")
    # loads with the vehicle schema: the file's vehicle with the new values (4 digits)
    got = vehicle_from_mapping(yaml.safe_load(once))
    assert got == dataclasses.replace(load_vehicle(path), steer_time_constant=0.2012,
                                      steer_dead_time=0.0987)
    # a second run replaces the first one's header and the keys it sets (here one of them)
    twice = with_actuator_keys(once, [KeyValue("steer_time_constant", 0.31, 0.01, "s")],
                               f"{MARK}: second run")
    assert "first run" not in twice and "speed loop" not in twice
    assert twice.splitlines()[:at] == lines[:at] and twice.count("steer_time_constant:") == 1
    got = vehicle_from_mapping(yaml.safe_load(twice))
    assert got.steer_time_constant == 0.31 and got.steer_dead_time == 0.0987


def test_vehicle_yaml_without_the_keys_gets_them_at_the_end():
    src = "".join(line for line in (config_dir() / "vehicle_sedan.yaml").read_text()
                  .splitlines(keepends=True) if not line.startswith("steer_"))
    small = [KeyValue("steer_time_constant", 0.05, 0.001, "s"),
             KeyValue("steer_dead_time", 1.234e-5, 1e-6, "s")]   # YAML 1.1 needs "1.234e-05"
    text = with_actuator_keys(src, small, MARK)                    # to read as a float
    assert text.startswith(src) and text.splitlines()[-3] == f"# {MARK}"
    got = vehicle_from_mapping(yaml.safe_load(text))
    assert got.steer_time_constant == 0.05 and got.steer_dead_time == 1.234e-5
    with pytest.raises(ValueError, match="must name"):
        with_actuator_keys(src, small, "no mark")


# -- the command line -----------------------------------------------------------------------

def joint_state(t_ns: int, steer: float, speed: float):
    return TS.types["sensor_msgs/msg/JointState"](
        header=TS.types["std_msgs/msg/Header"](
            stamp=TS.types["builtin_interfaces/msg/Time"](sec=t_ns // NS, nanosec=t_ns % NS),
            frame_id="base_link"),
        name=["front_wheel_angle", "drive"], position=np.array([steer, 0.0]),
        velocity=np.array([0.0, speed]), effort=np.zeros(0))


def write_drive(path, steer_cmd, speed_cmd, t_cmd, t_fb, steer_fb, speed_fb,
                storage=StoragePlugin.MCAP, feedback=True):
    with Writer(path, version=9, storage_plugin=storage) as w:
        c = w.add_connection("/command", "sensor_msgs/msg/JointState", typestore=TS)
        f = w.add_connection("/actuator_feedback", "sensor_msgs/msg/JointState",
                             typestore=TS) if feedback else None
        rows = [(t, c, s, v) for t, s, v in zip(t_cmd, steer_cmd, speed_cmd)]
        if feedback:
            rows += [(t, f, s, v) for t, s, v in zip(t_fb, steer_fb, speed_fb)]
        t0 = 1_700_000_000 * NS
        for t, conn, s, v in sorted(rows, key=lambda r: r[0]):
            t_ns = t0 + int(round(t * 1e9))
            w.write(conn, t_ns, TS.serialize_cdr(joint_state(t_ns, float(s), float(v)),
                                                 "sensor_msgs/msg/JointState"))
    return path


def simulated_drive(tmp_path, storage=StoragePlugin.MCAP, tau=0.2, dead=0.1):
    """A bag of the excitation drive through a steering lag (tau, dead), rate 0.8 rad/s and
    angle 0.45 rad (the chassis's limits), and a speed loop of 0.5 s and 0.02 s."""
    t, steer, speed = profile_signals(seconds=40.0)
    to = jittered_times(t[-1])
    steer_fb = simulate(Series.of(t, steer, "c"), to, tau, dead, 0.0, 0.8, 0.45)
    speed_fb = simulate(Series.of(t, speed, "c"), to, 0.5, 0.02, 3.0)
    return write_drive(tmp_path / "drive", steer, speed, t, to, steer_fb, speed_fb, storage)


@pytest.mark.parametrize("storage", [StoragePlugin.MCAP, StoragePlugin.SQLITE3])
def test_cli_identifies_a_recorded_drive_into_the_vehicle_yaml(tmp_path, storage, capsys):
    bag = simulated_drive(tmp_path, storage)
    out = tmp_path / "identified" / "vehicle.yaml"
    assert identify_cli.main([str(bag), "--vehicle", "chassis", "--out", str(out),
                              "--json", str(tmp_path / "id.json")]) == 0
    printed = capsys.readouterr().out
    assert "steering: time constant 0.2000 +- " in printed
    assert "speed loop: time constant 0.5000 +- " in printed
    tree = yaml.safe_load(out.read_text())
    assert tree["steer_time_constant"] == pytest.approx(0.2, rel=1e-3)
    assert tree["steer_dead_time"] == pytest.approx(0.1, rel=1e-3)
    # the speed loop is no vehicle key: a comment line of the header, and in the JSON
    assert not [k for k in tree if k.startswith("speed") or k == "actuator"]
    speed_lines = [x for x in out.read_text().splitlines() if "time constant 0.5" in x]
    assert len(speed_lines) == 1 and speed_lines[0].startswith("# Speed loop")
    speed = json.loads((tmp_path / "id.json").read_text())["speed"]
    assert speed["time_constant_s"] == pytest.approx(0.5, rel=1e-3)
    assert speed["dead_time_s"] == pytest.approx(0.02, rel=1e-2)
    # identifying again from its own output replaces the values and the header in place
    first = out.read_text()
    assert identify_cli.main([str(bag), "--vehicle", str(out), "--out", str(out),
                              "--no-speed"]) == 0
    again = out.read_text()
    assert again.count(MARK) == 1 and "Speed loop not identified: not asked for." in again
    assert len(again.splitlines()) == len(first.splitlines()) - 1   # one speed line fewer
    assert yaml.safe_load(again) == tree


def test_identified_yaml_loads_and_the_controller_models_its_actuator(tmp_path, capsys):
    # reference values: the lag (0.3 s) and dead time (0.15 s) simulated into the bag, unlike
    # the chassis file's (0.1 s, 0.02 s); the fit recovers noise-free values to 1e-3
    bag = simulated_drive(tmp_path, tau=0.3, dead=0.15)
    out = tmp_path / "vehicle_identified.yaml"
    assert identify_cli.main([str(bag), "--vehicle", "chassis", "--out", str(out)]) == 0
    vehicle = load_vehicle(out)
    chassis = load_vehicle(config_dir() / "vehicle_chassis.yaml")
    assert vehicle.steer_time_constant == pytest.approx(0.3, rel=1e-3)
    assert vehicle.steer_dead_time == pytest.approx(0.15, rel=1e-3)
    assert vehicle == dataclasses.replace(chassis, steer_time_constant=vehicle.steer_time_constant,
                                          steer_dead_time=vehicle.steer_dead_time)
    params = load_controller(config_dir() / "controller.yaml")
    for ctl in (PathTrackingController(vehicle, params), CommandLoop(vehicle, params).controller):
        # the wheel angle is the model's fifth state, its lag the identified one, and the
        # prediction starts after the identified dead time
        assert ctl.models_actuator and ctl.num_states == 5
        assert ctl.history.time_constant == vehicle.steer_time_constant
        assert ctl.dead_time == vehicle.steer_dead_time
        n = ctl.schedule.num_steps
        r = ctl.step(np.zeros(4), 4.0, np.full(n, 0.02), 0.0)  # a left bend ahead at 4 m/s
        assert r.used_solution and r.steer > 0.0


def test_identified_values_outside_the_schema_are_refused(tmp_path, capsys):
    # a dead time of 0.8 s fits with --max-dead-time 1, but the vehicle schema allows 0.5 s
    bag = simulated_drive(tmp_path, dead=0.8)
    out = tmp_path / "v.yaml"
    err = error_line(capsys, [str(bag), "--out", str(out), "--max-dead-time", "1"])
    assert "outside the vehicle schema" in err and "steer_dead_time" in err and "0.5" in err
    assert not out.exists()


def error_line(capsys, argv) -> str:
    with pytest.raises(SystemExit) as exc:
        identify_cli.main(argv)
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith("vmpc-identify: error: ")
    return err


def test_cli_bad_input_is_one_line_and_exit_2(tmp_path, capsys):
    out = str(tmp_path / "v.yaml")
    assert "bag not found" in error_line(capsys, [str(tmp_path / "nope"), "--out", out])
    t = np.arange(0.0, 30.0, 0.02)
    flat = write_drive(tmp_path / "flat", 0 * t, 0 * t + 3.0, t, t + 0.011, 0 * t, 0 * t + 3.0)
    assert "too little excitation" in error_line(capsys, [str(flat), "--out", out])
    no_fb = write_drive(tmp_path / "nofb", 0 * t, 0 * t, t, t, 0 * t, 0 * t, feedback=False)
    assert "/actuator_feedback" in error_line(capsys, [str(no_fb), "--out", out])
    bad_vehicle = tmp_path / "bad.yaml"
    bad_vehicle.write_text("name: x\nmass: -1\n")
    assert "mass" in error_line(capsys, [str(flat), "--vehicle", str(bad_vehicle), "--out", out])
    assert "--max-dead-time" in error_line(capsys, [str(flat), "--out", out,
                                                    "--max-dead-time", "nan"])
    assert not (tmp_path / "v.yaml").exists()


# -- the chain's dead time (vmpc_ros/identification/chain.py) --------------------------------

def emulated_chain(period: float, phase: float, delay: float, stamp_delay: float,
                   jitter: float, seed: int = 1):
    """A drive through the MCU model without processes: commands of the excitation every
    `period` s, the emulator's steps every 20 ms from `phase` (+- `jitter` s uniform), each
    taking the latest command stamped `delay` s before its end, its feedback stamped
    `stamp_delay` s after it: (commands, servo at the steps, feedback stamps)."""
    params = McuModelParams(max_steer=0.45, max_steer_rate=0.8, steer_time_constant=0.15,
                            steer_dead_time=0.08, command_timeout=math.inf)
    profile = make_profile(ExcitationSpec(seconds=20.0, seed=seed, lead_in=1.0))
    tc = np.arange(0.0, profile.end, period)
    uc = np.array([profile.at(t)[0] for t in tc])
    rng = np.random.default_rng(seed)
    n = int(profile.end / 0.02) - 1
    ts = phase + 0.02 * np.arange(1, n + 1) + rng.uniform(-jitter, jitter, n)
    m = McuModel(params)
    servo = []
    for j, t in enumerate(ts.tolist()):
        i = int(np.searchsorted(tc, t - delay, side="right")) - 1
        m.on_command(ActuatorRequest(float(uc[max(i, 0)]), 0.0, True, True, False), j)
        m.step(t - (ts[j - 1] if j else 0.0))
        servo.append(m.steer)
    return Series.of(tc, uc, "command"), Series.of(ts, servo, "servo"), ts + stamp_delay


@pytest.mark.parametrize("period, phase, jitter", [(0.017, 0.0, 0.001),   # phases spread
                                                   (0.02, 0.005, 0.0),    # one fixed phase
                                                   (0.02, 0.017, 0.0)])
def test_chain_delays_predict_the_fitted_dead_time(period, phase, jitter):
    """The chain's delay measured on the emulator's servo with its true lag (c) plus the
    feedback's stamp delay (f) is the dead time vmpc-identify fits on the feedback: a command
    that reaches the emulator `delay` after its stamp waits for the next 20 ms step, at a
    random phase W = 10 ms on average, at one fixed phase that phase."""
    delay, stamp_delay = 0.003, 0.0005
    command, servo, feedback_t = emulated_chain(period, phase, delay, stamp_delay, jitter)
    chain = chain_delays(command, servo, feedback_t, 0.08, 0.15, 0.8, 0.45, start=0.5)
    assert chain.feedback_delay == pytest.approx(stamp_delay, abs=1e-9)
    if period == 0.017:
        assert chain.step_wait == pytest.approx(0.01, abs=2e-4)
        assert chain.command_delay == pytest.approx(chain.step_wait + delay, abs=5e-4)
    else:  # the age of the command each step takes, (phase - delay) mod 20 ms, plus delay
        assert chain.command_delay == pytest.approx((phase - delay) % period + delay,
                                                    abs=1e-4)
    fit = fit_first_order(command, Series.of(feedback_t, servo.value, "feedback"),
                          FitOptions(rate_limit=0.8, output_limit=0.45), LIMITS)
    assert fit.time_constant == pytest.approx(0.15, abs=1e-3)
    assert fit.dead_time == pytest.approx(0.08 + chain.added_dead_time, abs=5e-4)
