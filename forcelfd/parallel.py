"""Independent jobs in parallel, with seeds that do not depend on the workers.

:func:`run_parallel` maps a module-level function over items on local joblib (loky)
processes, Ray tasks or Dask futures (``backend``; local runtimes, or a cluster's ``address``)
and returns the results in the items' order (docs/cluster.md).  :func:`trial_seed` gives
every job its seed from ``(seed, experiment, index)`` through a numpy ``SeedSequence`` spawn
key, never from worker order, so the results are the same for any number of workers.
"""

from __future__ import annotations

import sys
import zlib

import numpy as np

from .errors import ConfigError

BACKENDS = ("loky", "ray", "dask")


def trial_seed(seed: int, experiment: str, index: int) -> int:
    """A 31-bit seed for trial ``index`` of ``experiment`` (stable across runs and machines)."""
    key = (zlib.crc32(experiment.encode()), int(index))
    return int(np.random.SeedSequence(int(seed), spawn_key=key).generate_state(1)[0] >> 1)


def run_parallel(run, items: list, n_jobs: int = 2, backend: str = "loky", progress: bool = True,
                 label: str = "trials", address: str | None = None) -> list:
    """``[run(item) for item in items]`` on ``n_jobs`` workers; results in the order of ``items``.

    ``run``: a module-level function (the workers receive it pickled), e.g.
    :func:`forcelfd.app.replay.run_trial`.  ``backend``: "loky" (joblib's local processes),
    "ray" or "dask" (installed with the ``ray`` / ``dask`` extras).  ``address``: a running
    Ray cluster's (``ray://host:10001`` or ``host:6379``) or Dask scheduler's
    (``tcp://host:8786``); its workers then run the items and ``n_jobs`` does not limit them.
    Without one, Ray and Dask start a local runtime of ``n_jobs`` workers for the call (an
    already initialised Ray runtime of the caller's is used as it is).  ``progress``: a rich
    bar on stderr (only when stderr is a terminal; else a line every twentieth of the items).
    """
    if not isinstance(n_jobs, int) or n_jobs < 1:
        raise ConfigError(f"--jobs must be a positive integer, got {n_jobs!r}")
    check_backend(backend, address)
    if not items:
        return []
    if backend == "ray":
        return list(_with_bar(_ray_pairs(run, items, n_jobs, address), len(items), progress, label))
    if backend == "dask":
        return list(_with_bar(_dask_pairs(run, items, n_jobs, address), len(items), progress, label))
    if n_jobs == 1:
        return list(_with_bar(((i, run(s)) for i, s in enumerate(items)), len(items), progress, label))
    import joblib

    par = joblib.Parallel(n_jobs=n_jobs, backend="loky", return_as="generator_unordered")
    done = par(joblib.delayed(_indexed)(run, i, s) for i, s in enumerate(items))
    return list(_with_bar(done, len(items), progress, label))


def check_backend(backend: str, address: str | None = None) -> None:
    """ConfigError unless ``backend`` is one of :data:`BACKENDS` and an ``address`` comes with
    Ray or Dask."""
    if backend not in BACKENDS:
        raise ConfigError(f"--backend must be one of {', '.join(BACKENDS)}, got {backend!r}")
    if address is not None and backend == "loky":
        raise ConfigError("--address names a Ray or Dask cluster: add --backend ray or --backend dask")


def _indexed(run, i: int, item) -> tuple:
    return i, run(item)


def _ray_pairs(run, items: list, n_jobs: int, address: str | None):
    """``(index, result)`` as Ray tasks finish.  Ray's own task API, not joblib's Ray backend:
    that one is a multiprocessing pool and cannot hand results back as they come."""
    try:
        import ray
    except ImportError:
        raise ConfigError("--backend ray needs Ray: pip install 'forcelfd[ray]'") from None
    import logging

    if address:
        _check_reachable(address, "Ray cluster")
    ours = not ray.is_initialized()
    if ours:
        # "local": a new runtime of n_jobs CPUs, whatever RAY_ADDRESS says
        local = {} if address else {"num_cpus": n_jobs, "include_dashboard": False}
        try:
            ray.init(address=address or "local", logging_level=logging.WARNING, **local)
        except (ConnectionError, ValueError, RuntimeError) as err:
            raise ConfigError(f"cannot connect to the Ray cluster at {address}: {err}") from None
    try:
        task = ray.remote(num_cpus=1, max_retries=0)(_indexed)
        pending = [task.remote(run, i, s) for i, s in enumerate(items)]
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            yield ray.get(done[0])
    finally:
        if ours:
            ray.shutdown()


def _dask_pairs(run, items: list, n_jobs: int, address: str | None):
    """``(index, result)`` as Dask futures finish (``pure=False``: every item runs)."""
    try:
        from dask.distributed import Client, LocalCluster, as_completed
    except ImportError:
        raise ConfigError("--backend dask needs Dask: pip install 'forcelfd[dask]'") from None
    if address is not None:
        _check_reachable(address, "Dask scheduler")
    cluster = None
    try:
        if address is None:
            # ":0": its HTTP server on a free port (None still tries 8787, which another run may hold)
            cluster = LocalCluster(n_workers=n_jobs, threads_per_worker=1, processes=True, dashboard_address=":0")
        client = Client(cluster if address is None else address, set_as_default=False)
    except OSError as err:
        if cluster is not None:
            cluster.close()
        raise ConfigError(f"cannot connect to the Dask scheduler at {address}: {err}") from None
    try:
        futures = [client.submit(_indexed, run, i, s, pure=False) for i, s in enumerate(items)]
        for f in as_completed(futures, loop=client.loop):
            yield f.result()
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


def _check_reachable(address: str, what: str, timeout_s: float = 5.0) -> None:
    """ConfigError unless ``[scheme://]host:port`` accepts a TCP connection within
    ``timeout_s`` (Ray retries a wrong address for minutes before it gives up).  An address
    without a port (Ray's "auto") is left to the library."""
    import socket

    host, _, port = address.split("://")[-1].rpartition(":")
    if not (host and port.isdigit()):
        return
    try:
        socket.create_connection((host, int(port)), timeout=timeout_s).close()
    except OSError as err:
        raise ConfigError(f"cannot reach the {what} at {address}: {err.strerror or err}; is it running?") from None


def _with_bar(pairs, total: int, progress: bool, label: str):
    """Collect ``(index, result)`` pairs in index order, ticking a progress bar."""
    out: list = [None] * total
    if not (progress and sys.stderr.isatty()):
        every = max(1, total // 20)
        for n, (i, r) in enumerate(pairs, 1):
            out[i] = r
            if progress and (n % every == 0 or n == total):
                print(f"{label}: {n}/{total} done", file=sys.stderr, flush=True)
        return out
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

    with Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                  TimeRemainingColumn(), console=Console(stderr=True), transient=True) as bar:
        job = bar.add_task(label, total=total)
        for i, r in pairs:
            out[i] = r
            bar.advance(job)
    return out
