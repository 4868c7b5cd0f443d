"""Real-time scheduling of a node's threads: SCHED_FIFO at a priority (Linux; no rclpy).

A node's command follows its odometry by the tick's CPU time plus whatever keeps the tick from
running: under the normal policy (SCHED_OTHER) the threads of the other processes on the same
cores (localization, simulation, recorders, a build) share the CPU with the tick and preempt it.
A SCHED_FIFO thread of priority p (1..99) runs as soon as it is runnable, ahead of every normal
thread and every FIFO thread of a lower priority, until it blocks; the kernel's real-time
throttling (`/proc/sys/kernel/sched_rt_runtime_us`, 0.95 s of each second by default; -1 turns
it off) still leaves the normal threads some CPU should a FIFO thread never block.

`apply_fifo(p)` sets SCHED_FIFO at p for every thread the calling process has: the executor's,
which runs the tick, and those of the DDS middleware, which receive the messages and wake it.
With `reset_on_fork` (SCHED_RESET_ON_FORK): threads and processes created afterwards start with
the normal policy (a child process such as the controller's path intake does not inherit the
priority); without it they inherit their creator's (the CAN bridge's send and receive threads,
started by its lifecycle transitions). The caller needs CAP_SYS_NICE or an RLIMIT_RTPRIO of at
least p (`rtprio` in /etc/security/limits.conf); a refusal changes nothing and is returned with
its reason. `thread_priority_spec` is the nodes' parameter, `log_scheduling` their one line.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

from vmpc_ros.core.params import ParamSpec

MAX_PRIORITY = 99   # SCHED_FIFO's highest priority on Linux (sched_get_priority_max)
DEFAULT_PRIORITY = 50
TASKS = Path("/proc/self/task")


def thread_priority_spec(threads: str) -> ParamSpec:
    """The read-only `thread_priority` parameter of a node whose `threads` (what they do) should
    not wait behind normal processes."""
    return ParamSpec("thread_priority", DEFAULT_PRIORITY,
                     f"SCHED_FIFO priority of this process's threads ({threads}), so that no "
                     "normal process preempts them; 0: the normal policy. Needs CAP_SYS_NICE or "
                     "an rtprio limit of at least this (README Deployment); refused: a WARN, "
                     "the normal policy", "", 0, MAX_PRIORITY, read_only=True)


@dataclass(frozen=True)
class Scheduling:
    """What `apply_fifo` did: `priority` the SCHED_FIFO priority the threads run at (0: the
    normal policy), `threads` how many run at it, `refusal` why the priority was not applied
    ("" when it was, or when none was asked for; a refusal with `priority` > 0: some threads
    set before it could not be put back)."""
    priority: int
    threads: int
    refusal: str = ""


def apply_fifo(priority: int, tasks: Path = TASKS, reset_on_fork: bool = True,
               exclude: frozenset[int] = frozenset()) -> Scheduling:
    """SCHED_FIFO (with SCHED_RESET_ON_FORK if `reset_on_fork`) at `priority`
    (1..MAX_PRIORITY) for every thread of this process (`tasks`: its /proc task directory)
    but those whose thread ids are in `exclude` (background work: they keep their policy); 0
    changes nothing. A refusal (no permission, no such policy on this platform) puts the
    threads already set back and returns the reason; never raises for one. The way back keeps
    SCHED_RESET_ON_FORK set (the kernel lets only CAP_SYS_NICE clear it); a thread that still
    cannot go back is named in the refusal and counted in the result's `threads`, with the
    priority it stays at."""
    if not 0 <= priority <= MAX_PRIORITY:
        raise ValueError(f"priority {priority} is out of range [0, {MAX_PRIORITY}]")
    if priority == 0:
        return Scheduling(0, 0)
    fifo = getattr(os, "SCHED_FIFO", None)
    if fifo is None or not hasattr(os, "sched_setscheduler"):
        return Scheduling(0, 0, "SCHED_FIFO is not available on this platform")
    flag = getattr(os, "SCHED_RESET_ON_FORK", 0) if reset_on_fork else 0
    done: list[tuple[int, int, os.sched_param]] = []
    try:
        thread_ids = sorted(int(p.name) for p in tasks.iterdir())
    except OSError as exc:
        return Scheduling(0, 0, f"cannot list the threads in {tasks}: {exc.strerror}")
    for tid in thread_ids:
        if tid in exclude:
            continue
        try:
            before = os.sched_getscheduler(tid), os.sched_getparam(tid)
            os.sched_setscheduler(tid, fifo | flag, os.sched_param(priority))
        except ProcessLookupError:
            continue  # the thread ended meanwhile
        except OSError as exc:
            reason = f"SCHED_FIFO priority {priority} refused: {exc.strerror or exc}"
            stuck = []
            for t, old_policy, old_param in done:
                try:
                    os.sched_setscheduler(t, old_policy | flag, old_param)
                except ProcessLookupError:
                    pass  # ended meanwhile
                except OSError:
                    stuck.append(t)
            if stuck:
                return Scheduling(priority, len(stuck), f"{reason}; {len(stuck)} thread(s) "
                                  f"already set could not be put back and stay at SCHED_FIFO "
                                  f"{priority} (ids {', '.join(map(str, stuck))})")
            return Scheduling(0, 0, reason)
        done.append((tid, *before))
    return Scheduling(priority, len(done))


def log_scheduling(logger, scheduling: Scheduling, asked: int) -> None:
    """One line on `logger` (an rclpy logger): the refusal as a WARN, the priority applied as
    an INFO, nothing for 0 asked."""
    if scheduling.refusal:
        logger.warning(f"thread_priority {asked}: {scheduling.refusal}; the threads keep the "
                       "normal policy (a busy host then delays them; README Deployment: rtprio)")
    elif scheduling.priority:
        logger.info(f"SCHED_FIFO priority {scheduling.priority} for the {scheduling.threads} "
                    "threads of this process")


def thread_policies(pid: int | str = "self") -> dict[int, tuple[int, int]]:
    """{thread id: (policy, priority)} of the threads of process `pid` (the policy without
    the SCHED_RESET_ON_FORK flag)."""
    flag = getattr(os, "SCHED_RESET_ON_FORK", 0)
    out = {}
    for p in Path(f"/proc/{pid}/task").iterdir():
        tid = int(p.name)
        try:
            out[tid] = (os.sched_getscheduler(tid) & ~flag, os.sched_getparam(tid).sched_priority)
        except ProcessLookupError:
            continue
    return out
