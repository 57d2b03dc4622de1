"""A real Dask cluster on this machine, :class:`distributed.LocalCluster`: a scheduler on
127.0.0.1 in this process and worker processes beside it, for the tests and ``hil bench`` to
run :class:`hil.app.workers.Workers` against what a team's cluster is, over TCP, not an
in-process imitation of one.
"""

from __future__ import annotations

import contextlib
import logging
import tempfile
from collections.abc import Iterator

from hil.errors import HilError

HOST = "127.0.0.1"  # the scheduler, the nannies and the workers: nothing on 0.0.0.0
# Each worker up within this (it imports Dask and the project: ~2 s, more on busy cores); and a
# worker whose scheduler is gone ends itself after it.
WORKER_TIMEOUT_S = 60
STOP_TIMEOUT_S = 10.0  # the workers and the scheduler closed, the processes ended


@contextlib.contextmanager
def local_dask_cluster(n_workers: int, *, nthreads: int = 1) -> Iterator[str]:
    """A scheduler and ``n_workers`` worker processes of ``nthreads`` threads each, spawned
    from this interpreter with its environment (NUMBA_CACHE_DIR, HIL_NO_JIT and the rest) and
    its ``sys.path`` (so from a checkout they run the code the caller runs); yields the
    scheduler's address once every worker has joined. On exit the workers are ended and their
    scratch folder removed."""
    import distributed  # in-function, for start-up time

    with tempfile.TemporaryDirectory(prefix="hil-dask-") as scratch:
        try:
            cluster = distributed.LocalCluster(
                n_workers=n_workers,
                threads_per_worker=nthreads,
                processes=True,  # a Nanny and its worker process each
                host=HOST,
                scheduler_port=0,
                # No dashboard; the scheduler's HTTP routes (health, metrics) on a port of its
                # own on HOST, not on Dask's default 8787, which another cluster may hold.
                scheduler_kwargs={"dashboard": False, "dashboard_address": f"{HOST}:0"},
                worker_dashboard_address=None,  # the workers': on HOST, a port of their own
                silence_logs=logging.ERROR,  # their start and stop are not the caller's output
                local_directory=scratch,
                death_timeout=WORKER_TIMEOUT_S,
            )
        except (OSError, TimeoutError, RuntimeError) as exc:
            raise HilError(f"a local Dask cluster did not start ({type(exc).__name__}: {exc})") from None
        try:
            yield cluster.scheduler_address
        finally:
            cluster.close(timeout=STOP_TIMEOUT_S)
