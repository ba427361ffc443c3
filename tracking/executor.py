"""One executor interface for per-stream tasks: in-process, a local process pool, or a Dask cluster.

`run(fn, tasks, on_result)` calls `fn(task)` for every task (plain dicts of paths and settings) and hands
each outcome to `on_result(task, result, error)` in the submitting process as it arrives, so only the
submitter writes the store and a worker that dies loses only its own task. `make_executor(workers,
scheduler)` picks the backend: a scheduler address (tcp://host:8786) uses dask.distributed, and "local" (or
"local:N") starts a dask LocalCluster of N worker processes for this run.

Workers this process starts die with it, kill -9 included: pool workers and the LocalCluster's worker
processes (their nannies live in this process) ask Linux for SIGKILL when their parent dies
(`die_with_parent`).
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor, as_completed
from multiprocessing import get_context
from typing import Any

from capture.processes import die_with_parent

Task = dict[str, Any]
OnResult = Callable[[Task, Any, BaseException | None], None]


def _worker_start(parent_pid: int, initializer: Callable[..., None] | None, initargs: tuple) -> None:
    """Pool-worker initializer: die with the parent, then the caller's own initializer."""
    die_with_parent(parent_pid)
    if initializer is not None:
        initializer(*initargs)


class SerialExecutor:
    """Runs tasks one after another in this process (workers=1: simplest, easiest to debug)."""

    name = "serial"

    def run(self, fn: Callable[[Task], Any], tasks: list[Task], on_result: OnResult,
            check: Callable[[], None] | None = None) -> None:
        """Run each task, reporting results (or the exception) as they finish."""
        for task in tasks:
            if check:
                check()
            try:
                result = fn(task)
            except Exception as e:  # noqa: BLE001 - reported per task, the batch goes on
                on_result(task, None, e)
            else:
                on_result(task, result, None)


class ProcessExecutor:
    """A local pool of `workers` processes (spawned, so no state leaks from the parent); `initializer(*initargs)`
    runs once in each worker as it starts (the place for process-wide settings, never a task)."""

    name = "processes"

    def __init__(self, workers: int, initializer: Callable[..., None] | None = None,
                 initargs: tuple = ()) -> None:
        self.workers = workers
        self.initializer, self.initargs = initializer, initargs

    def run(self, fn: Callable[[Task], Any], tasks: list[Task], on_result: OnResult,
            check: Callable[[], None] | None = None) -> None:
        """Submit all tasks; hand each result over as it completes."""
        with ProcessPoolExecutor(max_workers=self.workers, mp_context=get_context("spawn"),
                                 initializer=_worker_start,
                                 initargs=(os.getpid(), self.initializer, self.initargs)) as pool:
            futures = {pool.submit(fn, t): t for t in tasks}
            try:
                for fut in as_completed(futures):
                    if check:
                        check()
                    err = fut.exception()
                    on_result(futures[fut], None if err else fut.result(), err)
            except BaseException:
                for f in futures:
                    f.cancel()
                raise


class DaskExecutor:
    """Tasks on a dask.distributed cluster at `address` (one task per stream; results come back here); address
    "local" / "local:N" starts a LocalCluster of N single-threaded worker processes (default `workers`) for the
    run, whose worker processes die with this process."""

    name = "dask"

    def __init__(self, address: str, workers: int = 1, initializer: Callable[..., None] | None = None) -> None:
        self.address = address
        self.workers = workers
        self.initializer = initializer

    def run(self, fn: Callable[[Task], Any], tasks: list[Task], on_result: OnResult,
            check: Callable[[], None] | None = None, on_ready: Callable[[], None] | None = None) -> None:
        """Submit all tasks to the cluster; hand each result over as it completes (`on_ready()` is called once
        the client is connected and every worker initialised, just before the first submit: a benchmark's
        start of steady-state time)."""
        from dask.distributed import as_completed as dask_completed

        with self.client() as client:
            if self.initializer is not None:
                client.run(self.initializer)
            if on_ready is not None:
                on_ready()
            futures = [client.submit(fn, t, pure=False, key=f"track-{t.get('take')}-{t.get('camera')}-{i}")
                       for i, t in enumerate(tasks)]
            index = {f.key: t for f, t in zip(futures, tasks, strict=True)}
            for fut in dask_completed(futures):
                if check:
                    check()
                err = fut.exception()
                on_result(index[fut.key], None if err else fut.result(), err)

    @contextlib.contextmanager
    def client(self):
        """A connected dask Client (and, for "local", its LocalCluster), closed on the way out."""
        from dask.distributed import Client

        from geometry.errors import InputError

        if self.address.split(":")[0] == "local":
            with local_cluster(int(self.address.split(":")[1]) if ":" in self.address else self.workers) as cl, \
                    Client(cl) as client:
                yield client
            return
        try:
            client = Client(self.address, timeout=20)
        except (OSError, TimeoutError) as e:
            raise InputError(f"cannot reach the Dask scheduler at {self.address} ({e})",
                             hint="start one with `dask scheduler` and workers with `dask worker ADDRESS`, "
                                  "or use --scheduler local:N") from None
        try:
            yield client
        finally:
            client.close()


def local_cluster(n_workers: int, **kwargs):
    """A dask LocalCluster of `n_workers` single-threaded worker processes that die with this process (the
    nannies run here; each worker's preload `tracking.dask_preload` asks Linux for SIGKILL when it dies)."""
    from dask.distributed import LocalCluster

    preload = ["tracking.dask_preload"]
    return LocalCluster(n_workers=max(1, n_workers), threads_per_worker=1, processes=True, dashboard_address=None,
                        preload=preload, **kwargs)


def make_executor(workers: int = 1, scheduler: str | None = None,
                  initializer: Callable[..., None] | None = None, initargs: tuple = ()):
    """The executor for these settings: Dask when a scheduler is given ("local[:N]": a LocalCluster for the run),
    else processes (each started with `initializer(*initargs)`) or serial."""
    if scheduler:
        return DaskExecutor(scheduler, workers or 1, initializer if not initargs else None)
    if workers and workers > 1:
        return ProcessExecutor(workers, initializer, initargs)
    return SerialExecutor()
