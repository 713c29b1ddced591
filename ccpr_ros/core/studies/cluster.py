# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""Design studies on a ``dask.distributed`` cluster: sweeps and workspace maps in batches.

``--dask local:N`` starts a LocalCluster of N worker processes on this machine (one thread each,
loopback only); ``--dask ADDRESS`` (``tcp://host:8786``) connects to a running scheduler whose
workers run the same ccpr_ros (doc/studies.md, "Sweeps on a cluster (Dask)"). Only small things
travel: the scenario and the rig once (scattered to every worker), then per task a batch of
variant values out and a batch of summary rows back.

What keeps a sweep going and its memory bounded:

* a worker that dies (killed, out of memory) is restarted by its nanny, and the scheduler runs
  the batches it held again on the workers that are left (``distributed.scheduler.
  allowed-failures``: a batch that kills three workers fails the sweep, naming it);
* at most two batches per worker thread are in flight (:func:`map_batches`), and each result
  is released on the cluster as soon as the client has it, so neither the workers nor the
  scheduler queue the whole sweep;
* a LocalCluster worker has a memory limit (``memory_limit``, default 2 GiB: its nanny
  restarts it above 95 %), far above what one batch of
  :data:`~ccpr_ros.core.studies.scenario.BATCH_SIZE` paper runs and a worker with the compiled
  kernels loaded hold (doc/studies.md, "Sweeps on a cluster (Dask)").
"""

from __future__ import annotations

import contextlib
import re
import uuid
from typing import Any, Callable, Iterable, Iterator, Sequence

from ccpr_ros.core.rig.errors import CcprError, ClusterError

DEFAULT_MEMORY_LIMIT = '2GiB'
CONNECT_TIMEOUT = 20.0  # [s] to reach a scheduler given by address
MAX_LOCAL_WORKERS = 256
_LOCAL = re.compile(r'local:(\d+)$')
_ADDRESS = re.compile(r'((tcp|tls|ucx|inproc)://)?[\w.\-\[\]:]+:\d+$')
FORMS = "'local:N' (N worker processes here) or a scheduler address such as tcp://host:8786"


def parse_dask(spec: str) -> int | str:
    """``local:N`` -> N; a scheduler address -> itself.

    :raises ClusterError: for anything else, with the forms that are valid.
    """
    match = _LOCAL.match(spec)
    if match:
        n = int(match.group(1))
        if not 1 <= n <= MAX_LOCAL_WORKERS:
            raise ClusterError(f'--dask {spec}: N must be in [1, {MAX_LOCAL_WORKERS}]')
        return n
    if _ADDRESS.match(spec):
        return spec
    raise ClusterError(f'--dask {spec!r}: expected {FORMS}')


@contextlib.contextmanager
def dask_client(spec: str, memory_limit: str = DEFAULT_MEMORY_LIMIT,
                timeout: float = CONNECT_TIMEOUT) -> Iterator[Any]:
    """A ``dask.distributed.Client`` for ``--dask SPEC``; closed (and a LocalCluster shut down)
    on exit.

    :raises ClusterError: dask is not installed, or the scheduler cannot be reached.
    """
    target = parse_dask(spec)
    try:
        from dask.distributed import Client, LocalCluster
    except ImportError as exc:
        raise ClusterError(f'--dask needs the dask and distributed packages ({exc}); install '
                           'them with: pip install -r requirements-cluster.txt') from None
    cluster = None
    try:
        if isinstance(target, int):
            # One thread per worker process: a batch is single-threaded compiled code there.
            cluster = LocalCluster(n_workers=target, threads_per_worker=1, processes=True,
                                   host='127.0.0.1', dashboard_address=None,
                                   memory_limit=memory_limit)
            client = Client(cluster)
        else:
            client = Client(target, timeout=timeout)
    except (OSError, ValueError) as exc:
        if cluster is not None:
            cluster.close()
        raise ClusterError(f'--dask {spec}: cannot reach a Dask scheduler ({exc}); start one '
                           'with `dask scheduler` and workers with `dask worker ADDRESS` '
                           '(doc/studies.md, "Sweeps on a cluster (Dask)")') from None
    try:
        yield client
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


def worker_threads(client: Any) -> int:
    """Worker threads of the cluster now (at least 1)."""
    return max(1, sum(client.nthreads().values()))


def map_batches(client: Any, fn: Callable[..., Any], shared: Sequence[Any],
                batches: Iterable[tuple[int, list[Any]]], extra: Sequence[Any] = (),
                in_flight_per_thread: int = 2) -> Iterator[tuple[list[Any], Any]]:
    """Run ``fn(*shared, first, batch, *extra)`` for every ``(first, batch)`` on the cluster;
    yield ``(batch, result)`` as each completes.

    ``shared`` is scattered to every worker once. Batches are generated only as places free up
    (``in_flight_per_thread`` per worker thread), so a sweep of millions is never queued whole.
    A batch whose worker dies is rescheduled by Dask; an exception raised by ``fn`` is raised
    here. Unfinished tasks are cancelled if the consumer stops early.
    """
    from dask.distributed import as_completed

    # hash=False: keys of their own for this call. Content-hashed keys repeat from one sweep to
    # the next (the same rig), and a scatter racing the release of the previous sweep's copy
    # of that key lost the batches' dependencies or never returned.
    shared_futures = client.scatter(list(shared), broadcast=True, hash=False) if shared else []
    token = uuid.uuid4().hex[:8]
    batches = iter(batches)
    pending: dict[str, list[Any]] = {}
    completed = as_completed(loop=client.loop)

    def submit_next() -> bool:
        item = next(batches, None)
        if item is None:
            return False
        first, batch = item
        key = f'ccpr-batch-{token}-{first}'
        future = client.submit(fn, *shared_futures, first, batch, *extra, key=key)
        pending[future.key] = batch
        completed.add(future)
        return True

    limit = in_flight_per_thread * worker_threads(client)
    for _ in range(limit):
        if not submit_next():
            break
    try:
        for future in completed:
            batch = pending.pop(future.key)
            try:
                result = future.result()
            except CcprError:
                raise
            except Exception as exc:  # a worker's error, or KilledWorker: name the batch
                raise ClusterError(f'the batch from variant {future.key.rsplit("-", 1)[1]} '
                                   f'failed on the cluster: {type(exc).__name__}: {exc}') from exc
            future.release()
            while len(pending) < in_flight_per_thread * worker_threads(client):
                if not submit_next():
                    break
            yield batch, result
    finally:
        for future in list(completed.futures):
            future.cancel()
