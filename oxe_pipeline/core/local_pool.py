"""Processes of this machine for ``--workers N`` (``oxe convert``, ``oxe qa``): forked from the
launching process, so each starts with its imports in milliseconds (a spawned or Dask worker
imports Beam and the converter afresh: measured in docs/storage_and_workers.md)."""

from __future__ import annotations

import concurrent.futures
import multiprocessing


def forked_pool(
    workers: int, initializer=None, initargs: tuple = ()
) -> concurrent.futures.ProcessPoolExecutor:
    """A pool of ``workers`` processes forked from this one (``initializer(*initargs)`` runs
    once in each)."""
    return concurrent.futures.ProcessPoolExecutor(
        workers,
        mp_context=multiprocessing.get_context("fork"),
        initializer=initializer,
        initargs=initargs,
    )
