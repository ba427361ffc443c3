"""Dask preload for the LocalClusters this project starts: each worker process dies with its parent.

Named in `tracking.executor.local_cluster`'s `preload`; dask imports it in each worker process and calls
`dask_setup`. A LocalCluster's nannies run inside the process that started it, so that process is every
worker's parent, and a kill -9 of it takes the workers down.
"""

from __future__ import annotations

from tracking.executor import die_with_parent


def dask_setup(_worker_or_nanny) -> None:
    """Ask for SIGKILL when this process's parent dies."""
    die_with_parent()
