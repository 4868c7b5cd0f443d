"""Offline re-run of a recorded drive through the controller's per-tick logic (pure, no DDS).

A regression check of a change against a real drive: the recorded inputs of every tick of
`vmpc_controller` are fed to `CommandLoop` (the current code, with given parameters) in the
recorded order, and its commands are compared with the recorded ones.

The inputs of tick k come from the bag (the node records them in its diagnostics, which must
be published every tick while recording: `diagnostics_every: 1`):
- now: the header stamp of the k-th /command (the node stamps it with the tick's clock read;
  the tick's /diagnostics status carries the same `tick_ns`, which pairs the two);
- the odometry: the /odom message whose header stamp is the diagnostics' `odom_stamp_ns`
  (empty: none yet); where the bag holds that stamp several times, the one at the bag position
  `odom_index` (the node's receipt number) + offset, the offset (bag position - receipt
  number) learnt from the nearest ticks before and after whose stamp the bag holds once,
  and among those left the one whose x, y, v_x are the diagnostics' `odom_key`;
- the path: the /path + /path_profile pair whose stamp is `path_stamp_ns`, handed to
  `CommandLoop.set_path` when it changes (a republished path is no new path, as in the node);
- a command repeated right after itself with no diagnostics of its own is the node's re-sent
  lockstep answer to a repeated odometry (no tick): left out, and counted in the notes;
- the wall-clock odometry watchdog: not recorded; taken as not fired unless the recorded stop
  reason says it did;
- parameters: from --params-file (a ROS params file of the node, `/**: ros__parameters:`
  as config/vmpc_controller.yaml, plus NAME=VALUE overrides), else the controller's start-up
  values recorded on /parameter_events (else the node's defaults); live changes recorded on
  /parameter_events are applied before the first tick at or after their stamp.

Per field (steer in rad, speed in m/s): max |re-run - recorded| and RMS over the ticks
compared, and the first tick that differs by more than the tolerance. The controller's state
(QP warm start, latches, speed ramp) carries over from tick to tick, so a recording that starts
after the controller (first recorded tick > 1) cannot be reproduced exactly: the report says so.
"""

from __future__ import annotations

import math
from collections import defaultdict, deque
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import yaml

from vmpc_ros.bags import decode
from vmpc_ros.core.params import RETUNABLE
from vmpc_ros.errors import VmpcError
from vmpc_ros.loop.command_loop import (
    SETTINGS,
    STRUCTURAL_DEFAULTS,
    CommandLoop,
    PathRefused,
    loop_from_parameters,
    odom_key,
)
from vmpc_ros.loop.params_file import read_ros_parameters

NODE = "/vmpc_controller"
REQUIRED = ("/odom", "/path", "/path_profile", "/command", "/diagnostics")
TYPES = {"/odom": "nav_msgs/msg/Odometry", "/path": "nav_msgs/msg/Path",
         "/path_profile": "sensor_msgs/msg/PointCloud2", "/command": "sensor_msgs/msg/JointState",
         "/diagnostics": "diagnostic_msgs/msg/DiagnosticArray",
         "/parameter_events": "rcl_interfaces/msg/ParameterEvent"}
WATCHDOG_REASON = "no odometry received for"
_SETTING_NAMES = frozenset(s.name for s in SETTINGS)


class RerunError(VmpcError, ValueError):
    """The bag or the parameters cannot be re-run; one line naming the problem."""


@dataclass(frozen=True)
class FieldDifference:
    max_abs: float
    rms: float


@dataclass(frozen=True)
class FirstDifference:
    index: int             # 0-based among the ticks compared
    tick: int              # the node's tick number
    time_s: float          # since the first compared tick
    steer_recorded: float
    steer_rerun: float
    speed_recorded: float
    speed_rerun: float


@dataclass(frozen=True)
class RerunReport:
    ticks: int
    steer: FieldDifference
    speed: FieldDifference
    tolerance: float
    first_difference: FirstDifference | None
    first_tick: int
    parameters: str                  # where the parameters came from
    live_changes: int                # recorded parameter changes applied
    notes: tuple[str, ...] = field(default=())

    @property
    def differs(self) -> bool:
        return self.first_difference is not None

    def as_dict(self) -> dict:
        return asdict(self) | {"differs": self.differs}

    def lines(self) -> list[str]:
        out = [f"{self.ticks} ticks compared (first recorded tick {self.first_tick}); "
               f"parameters: {self.parameters}; {self.live_changes} live changes applied",
               f"steer: max |diff| {self.steer.max_abs:.3e} rad, rms {self.steer.rms:.3e} rad",
               f"speed: max |diff| {self.speed.max_abs:.3e} m/s, rms {self.speed.rms:.3e} m/s"]
        f = self.first_difference
        if f is None:
            out.append(f"no tick differs by more than {self.tolerance:g}")
        else:
            out.append(f"first tick beyond {self.tolerance:g}: tick {f.tick} (#{f.index}, "
                       f"t = {f.time_s:.3f} s): steer {f.steer_recorded:.6f} recorded, "
                       f"{f.steer_rerun:.6f} re-run; speed {f.speed_recorded:.4f} recorded, "
                       f"{f.speed_rerun:.4f} re-run")
        return out + [f"note: {n}" for n in self.notes]


# -- parameters --------------------------------------------------------------------------------

def read_params_file(path: Path) -> dict:
    """The vmpc_controller values of a ROS params file (sections `/**`, `vmpc_controller`,
    `/vmpc_controller`, in file order, each with `ros__parameters`)."""
    try:
        return read_ros_parameters(path, NODE.lstrip("/"))
    except ValueError as exc:
        raise RerunError(f"--params-file {exc}") from None


def parse_override(text: str) -> tuple[str, object]:
    """NAME=VALUE (VALUE read as YAML: 5000.0, true, vmpc_nc16)."""
    name, sep, value = text.partition("=")
    if not sep or not name.strip():
        raise RerunError(f"--param {text!r} is not NAME=VALUE")
    try:
        return name.strip(), yaml.safe_load(value)
    except yaml.YAMLError:
        raise RerunError(f"--param {text!r}: value is not valid YAML") from None


def build_loop(values: dict, where: str) -> CommandLoop:
    try:
        return loop_from_parameters(values)
    except ValueError as exc:  # ConfigError is a ValueError
        raise RerunError(f"{where}: {exc}") from None


def _apply_change(loop: CommandLoop, changed: dict, where: str) -> None:
    tuning = {k: float(v) for k, v in changed.items() if k in RETUNABLE}
    settings = {k: v for k, v in changed.items() if k in _SETTING_NAMES}
    try:
        if tuning:
            loop.controller.retune(**tuning)
        if settings:
            loop.update_settings(**settings)
    except ValueError as exc:
        raise RerunError(f"{where}: {exc}") from None


# -- the re-run --------------------------------------------------------------------------------

@dataclass
class _Recorded:
    odoms: list = field(default_factory=list)          # OdomSample | None, in recorded order
    odom_positions: dict = field(default_factory=lambda: defaultdict(list))  # stamp -> indices
    paths: dict = field(default_factory=dict)          # stamp ns -> Path message
    profiles: dict = field(default_factory=dict)       # stamp ns -> PointCloud2 message
    commands: list = field(default_factory=list)       # decode.Command, in recorded order
    ticks: dict = field(default_factory=lambda: defaultdict(deque))  # tick ns -> statuses
    startup: dict | None = None
    changes: list = field(default_factory=list)        # decode.ParameterChange (changed only)


def read_recording(reader) -> _Recorded:
    """The re-run's inputs from a BagReader (BagError / RerunError naming the problem)."""
    reader.require(REQUIRED)
    topics = list(REQUIRED) + (["/parameter_events"] if "/parameter_events" in reader.topics
                               else [])
    for t in topics:
        have = reader.topics[t].msgtype
        if have != TYPES[t]:
            raise RerunError(f"{reader.path}: {t} has type {have}, expected {TYPES[t]}")
    rec = _Recorded()
    for m in reader.messages(topics):
        msg = reader.deserialize(m)
        try:
            if m.topic == "/odom":
                rec.odom_positions[decode.header_ns(msg)].append(len(rec.odoms))
                rec.odoms.append(decode.odometry(msg))
            elif m.topic == "/path":
                rec.paths[decode.header_ns(msg)] = msg
            elif m.topic == "/path_profile":
                rec.profiles[decode.header_ns(msg)] = msg
            elif m.topic == "/command":
                rec.commands.append(decode.command(msg))
            elif m.topic == "/diagnostics":
                for st in decode.diagnostics(msg):
                    if st.name == "vmpc_controller" and "tick_ns" in st.values:
                        rec.ticks[int(st.values["tick_ns"])].append(st)
            else:
                ev = decode.parameter_event(msg)
                if ev.node == NODE:
                    if ev.new:  # one event per declared parameter at start-up
                        rec.startup = (rec.startup or {}) | ev.new
                    if ev.changed:
                        rec.changes.append(ev)
        except decode.DecodeError as exc:
            raise RerunError(f"{reader.path}: {m.topic} at log time {m.log_time} ns: {exc}") \
                from None
    if not rec.commands:
        raise RerunError(f"{reader.path}: no readable /command message")
    return rec


def _odom_offsets(rec: _Recorded, statuses) -> list[tuple[int | None, int | None]]:
    """Per tick, the offsets from the node's odometry receipt number `odom_index` to the bag's
    position of that odometry learnt from the ticks whose odometry stamp the bag holds once:
    that of the nearest such tick before it and after it. The offset changes where the node
    or the recorder missed an odometry (a full queue under load), so a tick between two such
    ticks has one of the two."""
    learnt: list[int | None] = []
    for st in statuses:
        v = st.values
        positions = rec.odom_positions.get(int(v["odom_stamp_ns"])) \
            if v.get("odom_stamp_ns") else None
        learnt.append(positions[0] - int(v["odom_index"])
                      if positions and len(positions) == 1 and v.get("odom_index") else None)
    before, last = [], None
    for o in learnt:
        last = o if o is not None else last
        before.append(last)
    after, nxt = [None] * len(learnt), None
    for i in range(len(learnt) - 1, -1, -1):
        nxt = learnt[i] if learnt[i] is not None else nxt
        after[i] = nxt
    return list(zip(before, after))


def _odometry_of(rec: _Recorded, values: dict, offsets: tuple[int | None, int | None], where):
    """The recorded odometry a tick used: by its stamp, and where the bag holds that stamp
    several times by the node's receipt number `odom_index` and the tick's `offsets` to the
    bag's order (_odom_offsets). -> (sample, unambiguous)."""
    stamp = int(values["odom_stamp_ns"])
    positions = rec.odom_positions.get(stamp)
    if not positions:
        raise RerunError(f"{where}: the odometry stamped {stamp} ns that tick "
                         f"{values.get('tick')} used is not in the bag (/odom)")
    if len(positions) == 1:
        return rec.odoms[positions[0]], True
    index = int(values["odom_index"]) if values.get("odom_index") else None
    candidates = positions
    if index is not None:
        fit = [p for p in positions if any(o is not None and index + o == p for o in offsets)]
        candidates = fit or positions
    key = values.get("odom_key")
    if key:
        same = [p for p in candidates
                if rec.odoms[p] is not None and odom_key(rec.odoms[p]) == key]
        candidates = same or candidates
    first = rec.odoms[candidates[0]]
    if all(rec.odoms[p] == first for p in candidates):
        return first, True  # one candidate, or the same odometry repeated: no choice to make
    return rec.odoms[candidates[-1]], False


def pair_commands(commands: list, ticks: dict) -> tuple[list, int]:
    """Each command with the diagnostics of its tick (None: none recorded), in bag order, and
    the number of re-sent answers left out: in lockstep the node answers a repeated odometry
    of the control instant it has answered with the same command again (same stamp and
    values, no tick and no diagnostics of its own), right after the first in the bag.
    `ticks`: the diagnostics per tick_ns, as deques; they are consumed."""
    paired, repeats = [], 0
    for c in commands:
        queue = ticks.get(c.stamp_ns)
        if queue:
            paired.append((c, queue.popleft()))
        elif paired and paired[-1][0] == c and paired[-1][1] is not None:
            repeats += 1
        else:
            paired.append((c, None))
    return paired, repeats


def _start_parameters(rec: _Recorded, params_values: dict | None, params_source: str,
                      overrides: dict | None, notes: list[str]) -> tuple[dict, str]:
    """The node's parameter values for the re-run and where they came from: `params_values`,
    else the recorded start-up values, else the node's defaults; `overrides` on top."""
    if params_values is None:
        if rec.startup is not None:
            params_values, params_source = dict(rec.startup), "recorded at the controller's start"
        else:
            params_values, params_source = {}, "the node's defaults (none recorded)"
            notes.append("no start-up parameters of /vmpc_controller on /parameter_events: "
                         "the node's defaults are used")
    values = dict(STRUCTURAL_DEFAULTS) | dict(params_values) | dict(overrides or {})
    if overrides:
        params_source += " + " + ", ".join(f"{k}={v}" for k, v in overrides.items())
    return values, params_source


def _paired_ticks(rec: _Recorded, where, notes: list[str]) -> list[tuple]:
    """(command, the tick's diagnostics status) of every recorded tick that can be re-run:
    commands without diagnostics at the edges of the recording and the first ticks whose
    odometry or path the recorder missed are left out (with a note); one inside is an error."""
    paired, repeats = pair_commands(rec.commands, rec.ticks)
    if repeats:
        notes.append(f"{repeats} re-sent answers (a lockstep command repeated for a repeated "
                     "odometry) left out")
    have = [i for i, (_, st) in enumerate(paired) if st is not None]
    if not have:
        raise RerunError(f"{where}: no /command has the tick's diagnostics (record with "
                         "the controller's diagnostics_every:=1)")
    # the recorder may have subscribed to /diagnostics a little after /command, or stopped
    # between the two: unpaired commands at the edges are left out, inside they are an error
    head, tail = have[0], len(paired) - 1 - have[-1]
    pairs = paired[have[0]:have[-1] + 1]
    missing = sum(st is None for _, st in pairs)
    if missing:
        raise RerunError(f"{where}: {missing} of {len(pairs)} commands have no "
                         "diagnostics with the tick's inputs (record with the controller's "
                         "diagnostics_every:=1)")
    if head:
        notes.append(f"{head} commands at the start without the tick's diagnostics left out")
    if tail:
        notes.append(f"{tail} commands at the end without the tick's diagnostics left out (the "
                     "recorder stopped between the two)")

    def inputs_recorded(status) -> bool:
        v = status.values
        return ((not v.get("odom_stamp_ns") or int(v["odom_stamp_ns"]) in rec.odom_positions) and
                (not v.get("path_stamp_ns") or (int(v["path_stamp_ns"]) in rec.paths and
                                                int(v["path_stamp_ns"]) in rec.profiles)))
    start = next((i for i, (_, st) in enumerate(pairs) if inputs_recorded(st)), len(pairs))
    if start == len(pairs):
        raise RerunError(f"{where}: no tick whose odometry and path are in the bag")
    if start:
        notes.append(f"{start} ticks at the start whose odometry or path the recorder missed "
                     "left out")
        pairs = pairs[start:]
    return pairs


def _take_path(loop: CommandLoop, rec: _Recorded, values: dict, refused: list[int],
               notes: list[str], where) -> None:
    """Give the loop the path the tick used, if it is a new one (a path the loop refuses now is
    noted and not offered again)."""
    path_ns = int(values["path_stamp_ns"]) if values.get("path_stamp_ns") else None
    if path_ns is None or path_ns == loop.path_stamp_ns or path_ns in refused:
        return
    if path_ns not in rec.paths or path_ns not in rec.profiles:
        raise RerunError(f"{where}: the path stamped {path_ns} ns that tick "
                         f"{values.get('tick')} used is not in the bag (/path and "
                         "/path_profile)")
    x, y = decode.path_points(rec.paths[path_ns])
    try:
        prof = decode.profile(rec.profiles[path_ns])
        loop.set_path(path_ns, rec.paths[path_ns].header.frame_id, x, y,
                      prof["curvature"], prof["speed"])
    except (PathRefused, decode.DecodeError) as exc:
        refused.append(path_ns)
        notes.append(f"the path stamped {path_ns} ns, taken by the recorded node, is "
                     f"refused now: {exc}")


@dataclass
class _Replayed:
    recorded: list = field(default_factory=list)   # (steer, speed) the node sent
    rerun: list = field(default_factory=list)      # (steer, speed) of the re-run
    tick_numbers: list = field(default_factory=list)
    times: list = field(default_factory=list)      # command stamps, ns
    applied: int = 0                               # live parameter changes applied


def _replay_ticks(loop: CommandLoop, rec: _Recorded, pairs: list[tuple], notes: list[str],
                  where) -> _Replayed:
    """Run the loop's tick on every recorded tick's inputs, in order, with the recorded live
    parameter changes applied before the first tick at or after their stamp."""
    changes = sorted(rec.changes, key=lambda e: e.stamp_ns)
    out = _Replayed()
    refused: list[int] = []
    offsets, ambiguous = _odom_offsets(rec, [st for _, st in pairs]), 0
    for (command, status), offset in zip(pairs, offsets):
        v = status.values
        while out.applied < len(changes) and changes[out.applied].stamp_ns <= command.stamp_ns:
            _apply_change(loop, changes[out.applied].changed,
                          f"/parameter_events at {changes[out.applied].stamp_ns} ns")
            out.applied += 1
        _take_path(loop, rec, v, refused, notes, where)
        odom = None
        if v.get("odom_stamp_ns"):
            odom, exact = _odometry_of(rec, v, offset, where)
            ambiguous += not exact
        age = math.inf if v.get("stop_reason", "").startswith(WATCHDOG_REASON) else 0.0
        result = loop.tick(command.stamp_ns, odom, age)
        out.recorded.append((command.steer, command.speed))
        out.rerun.append((result.steer, result.speed))
        out.tick_numbers.append(int(v.get("tick", "0")))
        out.times.append(command.stamp_ns)
    if ambiguous:
        notes.append(f"{ambiguous} ticks used an odometry stamp the bag holds several times and "
                     "the receipt number could not tell which: the last one was taken")
    if out.applied < len(changes):
        notes.append(f"{len(changes) - out.applied} parameter changes after the last tick "
                     "ignored")
    return out


def _compare(run: _Replayed, tolerance: float
             ) -> tuple[FieldDifference, FieldDifference, FirstDifference | None]:
    """Steer and speed differences (re-run - recorded) and the first tick beyond `tolerance`."""
    a, b = np.array(run.recorded), np.array(run.rerun)
    diff = b - a
    beyond = np.flatnonzero(np.any(np.abs(diff) > tolerance, axis=1))
    first = None
    if beyond.size:
        i = int(beyond[0])
        first = FirstDifference(i, run.tick_numbers[i], (run.times[i] - run.times[0]) * 1e-9,
                                float(a[i, 0]), float(b[i, 0]), float(a[i, 1]), float(b[i, 1]))

    def stats(col: int) -> FieldDifference:
        d = diff[:, col]
        return FieldDifference(float(np.max(np.abs(d))), float(np.sqrt(np.mean(d * d))))

    return stats(0), stats(1), first


def rerun(reader, params_values: dict | None = None, params_source: str = "",
          overrides: dict | None = None, tolerance: float = 1e-9) -> RerunReport:
    """Re-run the recorded ticks of `reader` (a BagReader). `params_values`: the node's
    parameters (a params file's values; None: the recorded start-up values, else defaults);
    `overrides` on top."""
    rec = read_recording(reader)
    notes: list[str] = []
    values, params_source = _start_parameters(rec, params_values, params_source, overrides,
                                              notes)
    loop = build_loop(values, params_source or "parameters")
    pairs = _paired_ticks(rec, reader.path, notes)
    first_tick = int(pairs[0][1].values.get("tick", "0"))
    if first_tick != 1:
        notes.append(f"the recording starts at the controller's tick {first_tick}, not 1: its "
                     "state before (warm start, latches, speed ramp) is unknown")
    run = _replay_ticks(loop, rec, pairs, notes, reader.path)
    steer, speed, first = _compare(run, tolerance)
    return RerunReport(ticks=len(pairs), steer=steer, speed=speed, tolerance=tolerance,
                       first_difference=first, first_tick=first_tick,
                       parameters=params_source, live_changes=run.applied, notes=tuple(notes))
