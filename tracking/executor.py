"""One executor interface for per-stream tasks: in-process, a local process pool, or a Dask cluster.

`run(fn, tasks, on_result)` calls `fn(task)` for every task (plain dicts of paths and settings) and hands
each outcome to `on_result(task, result, error)` in the submitting process as it arrives, so only the
submitter writes the store and a worker that dies loses only its own task. `make_executor(workers,
scheduler)` picks the backend: a scheduler address (tcp://host:8786) uses dask.distributed.
"""

from __future__ import annotations

from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor, as_completed
from multiprocessing import get_context
from typing import Any

Task = dict[str, Any]
OnResult = Callable[[Task, Any, BaseException | None], None]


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
                                 initializer=self.initializer, initargs=self.initargs) as pool:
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
    """Tasks on a dask.distributed cluster at `address` (one task per stream; results come back here)."""

    name = "dask"

    def __init__(self, address: str) -> None:
        self.address = address

    def run(self, fn: Callable[[Task], Any], tasks: list[Task], on_result: OnResult,
            check: Callable[[], None] | None = None) -> None:
        """Submit all tasks to the cluster; hand each result over as it completes."""
        from dask.distributed import Client
        from dask.distributed import as_completed as dask_completed

        from geometry.errors import InputError

        try:
            client = Client(self.address, timeout=20)
        except (OSError, TimeoutError) as e:
            raise InputError(f"cannot reach the Dask scheduler at {self.address} ({e})",
                             hint="start one with `dask scheduler` and workers with `dask worker ADDRESS`") from None
        try:
            futures = [client.submit(fn, t, pure=False, key=f"track-{t.get('take')}-{t.get('camera')}-{i}")
                       for i, t in enumerate(tasks)]
            index = {f.key: t for f, t in zip(futures, tasks, strict=True)}
            for fut in dask_completed(futures):
                if check:
                    check()
                err = fut.exception()
                on_result(index[fut.key], None if err else fut.result(), err)
        finally:
            client.close()


def make_executor(workers: int = 1, scheduler: str | None = None,
                  initializer: Callable[..., None] | None = None, initargs: tuple = ()):
    """The executor for these settings: Dask when a scheduler is given, else processes (each started with
    `initializer(*initargs)`) or serial."""
    if scheduler:
        return DaskExecutor(scheduler)
    if workers and workers > 1:
        return ProcessExecutor(workers, initializer, initargs)
    return SerialExecutor()
