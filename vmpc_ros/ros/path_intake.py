"""The controller's path input, off the control thread: pairing, size bound, checks.

`path` (nav_msgs/Path) and `path_profile` (sensor_msgs/PointCloud2) arrive serialized (raw
subscriptions: the executor thread only copies bytes and reads their header stamps). A worker
thread refuses a path of more than `max_poses` poses from its pose count alone (without
waiting for its profile), pairs the latest of each by header stamp, decodes the pair with numpy
(`vmpc_ros.ros.cdr`), and runs the loop's checks and geometry (`CommandLoop.prepare_path`); the
result (a prepared path or the reason of its refusal) waits in `take()` and `deliver()` tells the
control thread, which installs it between two ticks. A pair whose stamp was already processed (a
periodic republish) is skipped. So the control tick never waits for a path, whatever its size or
rate.

A path and a profile whose stamps have differed (or one of them missing) for longer than
`pair_timeout` make `pairing_problem` say so; the node reports it as a WARN.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

from vmpc_ros.loop.prepared_path import PathRefused, PreparedPath
from vmpc_ros.ros import cdr
from vmpc_ros.ros.interfaces import MessageError, profile_from_msg

MAX_PATH_POSES = 50_000   # a longer path is refused (25 km at 0.5 m spacing; 3.6 MB)
PAIR_TIMEOUT = 1.0        # s of wall time: path and profile stamps differing longer -> WARN


@dataclass(frozen=True)
class IntakeResult:
    stamp_ns: int
    prepared: PreparedPath | None    # None: refused
    reason: str                      # why it was refused ("" when prepared)
    poses: int


@dataclass
class _Latest:
    data: bytes | None = None
    stamp_ns: int | None = None      # None: no message, or a header that cannot be read
    received: float = 0.0            # time.monotonic() at receipt


@dataclass(frozen=True)
class Pairing:
    """Whether the latest path and profile pair: since when they have not (monotonic s, None
    while they do), which of them arrived, and their stamps (None: unreadable)."""
    mismatch_since: float | None
    have_path: bool
    have_profile: bool
    path_stamp_ns: int | None
    profile_stamp_ns: int | None


def pairing_problem(state: Pairing, timeout: float, now: float | None = None) -> str | None:
    """Why no pair has formed for longer than `timeout` s at `now` (default: the monotonic
    clock), or None."""
    now = time.monotonic() if now is None else now
    since = state.mismatch_since
    if since is None or now - since <= timeout:
        return None
    if not (state.have_path and state.have_profile):
        missing = "path" if not state.have_path else "path_profile"
        return f"{missing} missing for {now - since:.1f} s: no path/profile pair"
    return (f"path and path_profile stamps differ for {now - since:.1f} s (path "
            f"{_fmt(state.path_stamp_ns)}, profile {_fmt(state.profile_stamp_ns)}): no pair "
            "to use")


def _fmt(ns: int | None) -> str:
    return "none" if ns is None else f"{ns / 1e9:.9f} s"


class PathIntake:
    # a thread intake is never gone nor restarted (PathIntakeProcess's attributes)
    failure: str | None = None
    restarts: int = 0

    @staticmethod
    def restarted(now: float | None = None) -> str | None:
        return None

    def __init__(self, prepare: Callable[..., PreparedPath], deliver: Callable[[], None],
                 max_poses: int = MAX_PATH_POSES, pair_timeout: float = PAIR_TIMEOUT):
        self._prepare, self._deliver = prepare, deliver
        self.max_poses, self.pair_timeout = int(max_poses), float(pair_timeout)
        self._cond = threading.Condition()
        self._path, self._profile = _Latest(), _Latest()
        self._pending = False        # a new message since the last processing
        self._busy = False
        self._done_stamp: int | None = None
        self._mismatch_since: float | None = None
        self._ready: IntakeResult | None = None
        self._stop = False
        self._thread: threading.Thread | None = None
        self.processed = 0           # pairs decoded and checked (accepted or refused)

    # -- the executor thread ------------------------------------------------------------------

    def offer_path(self, data: bytes) -> None:
        self._offer(self._path, data, "path")

    def offer_profile(self, data: bytes) -> None:
        self._offer(self._profile, data, "path_profile")

    def _offer(self, slot: _Latest, data: bytes, what: str) -> None:
        try:
            stamp = cdr.stamp_of(data, what)
        except cdr.CdrError:
            stamp = None
        now = time.monotonic()
        with self._cond:
            slot.data, slot.stamp_ns, slot.received = data, stamp, now
            matched = self._path.stamp_ns is not None and \
                self._path.stamp_ns == self._profile.stamp_ns
            if matched:
                self._mismatch_since = None
            elif self._mismatch_since is None:
                self._mismatch_since = now
            self._pending = True
            self._cond.notify()

    def take(self) -> IntakeResult | None:
        """The latest result not taken yet (the control thread installs it)."""
        with self._cond:
            result, self._ready = self._ready, None
            return result

    def pairing(self) -> Pairing:
        """The pairing state now (what `pairing_problem` reads)."""
        with self._cond:
            p, q = self._path, self._profile
            return Pairing(self._mismatch_since, p.data is not None, q.data is not None,
                           p.stamp_ns, q.stamp_ns)

    def pairing_problem(self, now: float | None = None) -> str | None:
        """Why no pair has formed for longer than pair_timeout, or None."""
        return pairing_problem(self.pairing(), self.pair_timeout, now)

    # -- the worker thread --------------------------------------------------------------------

    def start(self) -> None:
        self._thread = threading.Thread(target=self._run, name="path_intake", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        with self._cond:
            self._stop = True
            self._cond.notify()
        if self._thread is not None:
            self._thread.join(5.0)

    def wait_idle(self, timeout: float) -> bool:
        """Wait until every message offered so far is processed (for tests)."""
        deadline = time.monotonic() + timeout
        with self._cond:
            while self._pending or self._busy:
                left = deadline - time.monotonic()
                if left <= 0.0:
                    return False
                self._cond.wait(left)
        return True

    def _run(self) -> None:
        while True:
            with self._cond:
                while not (self._pending or self._stop):
                    self._cond.wait()
                if self._stop:
                    return
                self._pending, self._busy = False, True
                path, profile = self._path.data, self._profile.data
                stamps = (self._path.stamp_ns, self._profile.stamp_ns)
            try:
                result = self.process(path, profile, stamps)
            except Exception as exc:  # noqa: BLE001 - the worker must survive any input
                result = IntakeResult(stamps[0] or 0, None, f"path intake error: "
                                      f"{type(exc).__name__}: {exc}", 0)
            with self._cond:
                self._busy = False
                if result is not None:
                    self._ready = result
                self._cond.notify_all()
            if result is not None:
                self._deliver()

    def process(self, path: bytes | None, profile: bytes | None,
                stamps: tuple[int | None, int | None]) -> IntakeResult | None:
        """One pair: None when there is nothing new to use (no pair, or the pair already
        processed), else the prepared path or the refusal."""
        if path is None:
            return None
        if stamps[0] is None:
            return self._done(IntakeResult(0, None, _header_problem(path, "path"), 0), False)
        if stamps[0] != self._done_stamp:      # an oversized path: refused without its profile
            try:
                poses = cdr.path_head(path).poses
            except cdr.CdrError as exc:
                return self._done(IntakeResult(stamps[0], None, str(exc), 0))
            if poses > self.max_poses:
                return self._done(IntakeResult(
                    stamps[0], None, f"path has {poses} poses, more than the maximum "
                                     f"{self.max_poses}", poses))
        if profile is None:
            return None
        if stamps[1] is None:
            return self._done(IntakeResult(stamps[0], None,
                                           _header_problem(profile, "path_profile"), 0), False)
        if stamps[0] != stamps[1] or stamps[0] == self._done_stamp:
            return None
        stamp = stamps[0]
        try:
            head, x, y = cdr.path_points(path)
            fields = profile_from_msg(cdr.profile_cloud(profile))
            prepared = self._prepare(stamp, head.frame_id, x, y, fields["curvature"],
                                     fields["speed"])
        except (cdr.CdrError, MessageError, PathRefused) as exc:
            return self._done(IntakeResult(stamp, None, str(exc), 0))
        return self._done(IntakeResult(stamp, prepared, "", head.poses))

    def _done(self, result: IntakeResult, remember: bool = True) -> IntakeResult:
        """Count a processed pair; `remember` its stamp (a header that cannot be read has
        none: a good pair of any stamp is processed after it)."""
        if remember:
            self._done_stamp = result.stamp_ns
        self.processed += 1
        return result


def _header_problem(data: bytes, what: str) -> str:
    try:
        cdr.stamp_of(data, what)
    except cdr.CdrError as exc:
        return str(exc)
    return f"{what}: unreadable header"
