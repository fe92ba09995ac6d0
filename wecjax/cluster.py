"""A local Dask cluster for the study: one single-threaded worker process per core, each pinned
to its own CPU when the workers take every CPU (``wecjax run --workers N``).

Why pin. XLA's CPU runtime sizes its thread pool from the CPUs the process may run on when JAX
starts, and hands the fused solver's many small kernels to that pool. On the 2-core sandbox the
hand-offs cost more than the parallelism gives: a fused solve ran about twice as fast in a
process pinned to one CPU before JAX started as unpinned, and pinned Dask workers ran a study
faster with the same bore-wear peak to every digit (the decision record has the measurements).
So each worker
is pinned before its first task, which is before its JAX starts; by default only when the
cluster's workers take every CPU (:func:`should_pin`).

Pinning uses ``os.sched_setaffinity`` (Linux). Where that does not exist, or where a worker's
name is not the integer a ``LocalCluster`` gives it, the worker is left as it is. Workers of an
existing cluster (``--scheduler``) are not touched: how they are placed is the cluster's
business (e.g. ``taskset`` around ``dask worker --nthreads 1``).
"""

from __future__ import annotations

import os

from dask.distributed import Client, WorkerPlugin

__all__ = ["PinWorkers", "local_client", "pin_process", "should_pin"]


def pin_process(cpu: int) -> bool:
    """Pin every thread of this process to ``cpu`` (threads started later inherit it from
    their parent). Returns False where the OS has no ``sched_setaffinity``."""
    if not hasattr(os, "sched_setaffinity"):
        return False
    for tid in os.listdir("/proc/self/task"):
        try:
            os.sched_setaffinity(int(tid), {cpu})
        except (ProcessLookupError, PermissionError):  # a thread that ended meanwhile
            pass
    return True


class PinWorkers(WorkerPlugin):
    """Pin worker ``i`` of a ``LocalCluster`` (its name is ``i``) to the i-th CPU it may run on
    (modulo their number)."""

    name = "wecjax-pin-workers"

    def setup(self, worker):
        if not hasattr(os, "sched_getaffinity"):
            return
        try:
            index = int(worker.name)
        except (TypeError, ValueError):
            return
        cpus = sorted(os.sched_getaffinity(0))
        pin_process(cpus[index % len(cpus)])


def should_pin(n_workers: int, pin: bool | None = None) -> bool:
    """Whether a local cluster of ``n_workers`` pins them. ``pin=None`` (the default) pins only
    when the workers take every CPU this process may use: a cluster with fewer workers than
    CPUs would put worker 0 on the first CPU whatever else runs there, so two such studies at
    once (say two ``--workers 1``) would share one CPU and leave the others idle."""
    if pin is not None:
        return bool(pin)
    if not hasattr(os, "sched_getaffinity"):
        return False
    return n_workers >= len(os.sched_getaffinity(0))


def local_client(n_workers: int = 0, *, pin: bool | None = None) -> Client:
    """A ``dask.distributed.Client`` on a new ``LocalCluster`` of ``n_workers`` single-threaded
    worker processes (0: one per core), each pinned to its own CPU as :func:`should_pin` decides
    (``pin=None``: when they take every CPU; True or False to choose). The client owns the
    cluster: ``client.close()`` (or leaving ``with local_client(...) as client:``) shuts both."""
    n = (os.cpu_count() or 1) if n_workers == 0 else n_workers
    if n < 1:
        raise ValueError(f"n_workers must be >= 0 (0: one per core), got {n_workers}")
    client = Client(n_workers=n, threads_per_worker=1, processes=True, dashboard_address=None)  # starts its own LocalCluster
    if should_pin(n, pin):
        client.register_plugin(PinWorkers())
    return client
