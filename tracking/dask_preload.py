"""Dask preload for the LocalClusters this project starts: the nanny and the worker die with their parent.

Named in `tracking.executor.local_cluster`'s `preload` and `preload_nanny`; dask imports it in each nanny and
worker process and calls `dask_setup`. The nanny's parent is the process that started the cluster and the
worker's is its nanny, so a kill -9 of that process takes the nannies and, through them, the workers down.
"""

from __future__ import annotations

from tracking.executor import die_with_parent


def dask_setup(_worker_or_nanny) -> None:
    """Ask for SIGKILL when this process's parent dies."""
    die_with_parent()
