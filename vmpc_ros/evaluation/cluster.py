"""Where the evaluation's runs execute: local worker processes or a Dask cluster.

A run (`runner.run_one`) is an independent, deterministic closed loop: its inputs (the
`RunSpec`, the vehicle, the plant factory, the sensing seed) fix its metrics, so any worker
(a local process or a `dask worker` on another machine with the same package installed) gives
the same metrics, timings aside. `executor` opens the place the runs go to: a
`ProcessPoolExecutor` of `workers` local processes (the default: nothing to start), or, with a
scheduler address (e.g. `tcp://127.0.0.1:8786`), the `concurrent.futures` executor of a
`dask.distributed` client connected to that scheduler. `run_on` submits every run to an executor
and yields the results in the order of the specs.
"""

from __future__ import annotations

import contextlib
from concurrent.futures import Executor, ProcessPoolExecutor
from typing import Callable, Iterator

from vmpc_ros.core.params import VehicleParams
from vmpc_ros.errors import VmpcError
from vmpc_ros.evaluation.runner import RunResult, RunSpec, run_one
from vmpc_ros.sim.closed_loop import Plant
from vmpc_ros.sim.sensed_loop import Sensing

CONNECT_TIMEOUT = 10.0  # s a scheduler has to answer before `executor` gives up


class ClusterError(VmpcError, RuntimeError):
    """A scheduler that cannot be reached or has no workers (one-line message)."""


@contextlib.contextmanager
def dask_client(address: str, timeout: float = CONNECT_TIMEOUT):
    """A `distributed.Client` of the scheduler at `address`; ClusterError when it does not
    answer within `timeout` s. The client is closed on exit; the cluster keeps running."""
    try:
        from distributed import Client
    except ImportError as exc:  # pragma: no cover - pinned in requirements.txt
        raise ClusterError(f"--scheduler needs the 'distributed' package ({exc})") from None
    try:
        client = Client(address, timeout=timeout, set_as_default=False)
    except (OSError, ValueError, TypeError) as exc:
        reason = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise ClusterError(f"scheduler {address} does not answer within {timeout:g} s "
                           f"({reason})") from None
    try:
        yield client
    finally:
        client.close()


@contextlib.contextmanager
def executor(workers: int = 1, scheduler: str | None = None,
             timeout: float = CONNECT_TIMEOUT) -> Iterator[Executor]:
    """`workers` local processes, or the Dask cluster behind `scheduler` (then `workers` is
    ignored: the cluster has its own)."""
    if scheduler is None:
        with ProcessPoolExecutor(max_workers=max(1, workers)) as pool:
            yield pool
        return
    with dask_client(scheduler, timeout) as client:
        with client.get_executor(pure=False) as pool:
            yield pool


def run_on(pool: Executor, specs: list[RunSpec], vehicle: VehicleParams,
           make_plant: Callable[..., Plant], sensing: Sensing | None = None,
           progress: Callable[[int, RunSpec, float], None] | None = None
           ) -> Iterator[RunResult]:
    """Every spec submitted to `pool` at once; the results in the order of `specs`
    (`make_plant` must be picklable, e.g. a plant class; progress only as each run starts
    being awaited, fraction 0)."""
    futures = [pool.submit(run_one, spec, vehicle, make_plant, None, sensing) for spec in specs]
    try:
        for i, (spec, fut) in enumerate(zip(specs, futures)):
            if progress is not None:
                progress(i, spec, 0.0)
            yield fut.result()
    finally:
        for fut in futures:
            fut.cancel()
