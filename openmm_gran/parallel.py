"""The Dask layer shared by the studies (``protocols.study``) and the dynamic stress probes
(``probes.stress_probes --workers``).

Cores: one task = one engine run, on one Dask worker *process* with one Dask thread
(``threads_per_worker=1``), and inside the task the engine and the linear algebra get
``threads`` threads (default 1):

* the Numba backend's contact pass: ``OPENMM_GRAN_THREADS`` (read by the backend when a
  Simulation is made) and ``numba.set_num_threads``;
* BLAS/OpenMP pools (NumPy, SciPy, used by the probes): ``OMP_NUM_THREADS``,
  ``OPENBLAS_NUM_THREADS``, ``MKL_NUM_THREADS`` in the environment of the worker processes
  of a LocalCluster, and ``threadpoolctl`` inside every task (which also covers workers of
  an existing cluster started elsewhere, whose environment this code does not control).

So a LocalCluster with W workers uses W x threads cores; by default
W = cores // threads (cores = ``os.sched_getaffinity``). On an external cluster
(``--scheduler``), start the workers with ``--nthreads 1`` (dask-jobqueue: ``processes =
cores``, one thread each), and the tasks limit themselves to ``threads`` as above. Numba's
pool cannot grow beyond ``NUMBA_NUM_THREADS`` (fixed when Numba starts): ``threads`` larger
than that is capped, and :func:`thread_report` says what a task really ran with.
"""

from __future__ import annotations

import contextlib
import logging
import os
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # the annotations only
    from collections.abc import Callable, Iterable, Iterator
    from typing import Any

    from distributed import Client, Worker

#: environment of the worker processes of a LocalCluster (thread pools of one thread each,
#: raised to ``threads`` by :func:`limit_threads` inside the tasks)
BLAS_ENV = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")


class ParallelError(RuntimeError):
    """The Dask cluster could not be started or reached (the message says which)."""


class _NoComputeFailed(logging.Filter):
    """Drops two records of the workers of our own LocalCluster:

    * "Compute Failed" (the exception and a repr-escaped traceback): the callers report a
      failed task themselves (protocols.study: one line, and the readable traceback under
      DIR/failures/);
    * "Failed to communicate with scheduler during heartbeat" (with a traceback): the
      scheduler of a LocalCluster lives in the driver and only goes away when the driver
      closes it (Ctrl-C, SIGTERM, the end of the run), while a worker busy in a task may
      still send a heartbeat; the driver says itself that it was interrupted.
    """

    DROPPED = ("Compute Failed", "Failed to communicate with scheduler during heartbeat")

    def filter(self, record) -> bool:
        return not str(record.msg).startswith(self.DROPPED)


def quiet_worker_logs(dask_worker: Worker | None = None) -> None:
    """In a worker process: drop the records of :class:`_NoComputeFailed` (idempotent)."""
    lg = logging.getLogger("distributed.worker")
    if not any(isinstance(f, _NoComputeFailed) for f in lg.filters):
        lg.addFilter(_NoComputeFailed())


try:
    from distributed.diagnostics.plugin import WorkerPlugin as _WorkerPlugin
except ImportError:  # pragma: no cover - a dependency
    _WorkerPlugin = object


class QuietWorkerLogs(_WorkerPlugin):
    """Worker plugin applying :func:`quiet_worker_logs` on every worker of a cluster,
    those restarted after a crash included (the scheduler gives them its plugins)."""

    name = "openmm-gran-quiet-worker-logs"

    def setup(self, worker: Worker) -> None:
        quiet_worker_logs()


def available_cores() -> int:
    """Cores this process may run on (CPU affinity, else os.cpu_count())."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return max(1, os.cpu_count() or 1)


def default_workers(threads: int = 1) -> int:
    """Worker processes of a LocalCluster so that workers x threads <= cores."""
    return max(1, available_cores() // max(1, int(threads)))


def worker_env(threads: int = 1) -> dict:
    """Environment of the worker processes (strings)."""
    t = str(max(1, int(threads)))
    env = {k: t for k in BLAS_ENV}
    env["OPENMM_GRAN_THREADS"] = t
    return env


def limit_threads(threads: int = 1) -> dict:
    """Inside a task: give the engine and BLAS ``threads`` threads (module doc); returns
    :func:`thread_report`. Safe to call repeatedly."""
    t = max(1, int(threads))
    os.environ["OPENMM_GRAN_THREADS"] = str(t)
    for k in BLAS_ENV:
        os.environ[k] = str(t)
    try:
        import numba

        numba.set_num_threads(min(t, numba.config.NUMBA_NUM_THREADS))
    except ImportError:  # pragma: no cover - numba is a dependency
        pass
    try:
        import threadpoolctl

        threadpoolctl.threadpool_limits(t)
    except ImportError:  # pragma: no cover - threadpoolctl is a dependency
        pass
    return thread_report()


def thread_report() -> dict:
    """Threads this process runs with now: ``engine`` (OPENMM_GRAN_THREADS), ``numba``
    (numba.get_num_threads of this thread), ``blas`` (largest threadpoolctl pool, 0 when
    none is loaded), ``dask_worker_threads`` (nthreads of the Dask worker, None outside one),
    ``pid``."""
    out = {"engine": int(os.environ.get("OPENMM_GRAN_THREADS", "1") or 1), "pid": os.getpid()}
    try:
        import numba

        out["numba"] = int(numba.get_num_threads())
    except ImportError:  # pragma: no cover
        out["numba"] = None
    try:
        import threadpoolctl

        pools = threadpoolctl.threadpool_info()
        out["blas"] = max((int(p.get("num_threads", 0)) for p in pools), default=0)
    except ImportError:  # pragma: no cover
        out["blas"] = None
    try:
        from distributed import get_worker

        w = get_worker()
        out["dask_worker_threads"] = int(getattr(w.state, "nthreads", None) or w.nthreads)
    except (ImportError, ValueError, AttributeError):
        out["dask_worker_threads"] = None
    return out


@contextlib.contextmanager
def dask_client(
    workers: int | None = None, scheduler: str | None = None, threads: int = 1, quiet: bool = True
) -> Iterator[Client]:
    """A ``distributed.Client``: connected to ``scheduler`` (an address such as
    tcp://HOST:8786, or a scheduler file path ending in .json) when given, otherwise to a
    new LocalCluster of ``workers`` processes (default :func:`default_workers`) with one
    Dask thread each and the worker environment of :func:`worker_env`. The cluster is
    closed on exit (an external one is left running). The workers of the LocalCluster do not
    log the tasks that fail ("Compute Failed" with an escaped traceback,
    :class:`QuietWorkerLogs`): the caller reports them."""
    try:
        from distributed import Client, LocalCluster
    except ImportError as exc:  # pragma: no cover - a dependency
        raise ParallelError(
            "dask.distributed is not installed: pip install 'dask[distributed]'"
        ) from exc
    if scheduler:
        try:
            if str(scheduler).endswith(".json"):
                client = Client(scheduler_file=str(scheduler), timeout="30s")
            else:
                client = Client(str(scheduler), timeout="30s")
        except (OSError, TimeoutError) as exc:
            raise ParallelError(
                f"--scheduler {scheduler}: cannot connect to the Dask scheduler ({exc})"
            ) from None
        try:
            yield client
        finally:
            client.close()
        return
    n = int(workers) if workers else default_workers(threads)
    if n < 1:
        raise ParallelError(f"--workers must be >= 1, got {workers}")
    # dashboard on a free port (":8787" warns when taken, e.g. by another study)
    cluster = LocalCluster(
        n_workers=n,
        threads_per_worker=1,
        processes=True,
        dashboard_address=":0",
        silence_logs=logging.ERROR if quiet else logging.WARNING,
        env=worker_env(threads),
    )
    client = Client(cluster)
    # the workers are ours: their failures are reported by the caller, not as escaped
    # tracebacks on the terminal
    client.register_plugin(QuietWorkerLogs(), name=QuietWorkerLogs.name)
    try:
        yield client
    finally:
        client.close()
        cluster.close()


def map_tasks(
    func: Callable[[Any], Any],
    items: Iterable[Any],
    workers: int | None = None,
    scheduler: str | None = None,
    threads: int = 1,
    client: Client | None = None,
) -> list:
    """[func(item) for item in items] on Dask workers (order kept): the helper of commands
    that spread independent runs (probes.stress_probes --workers). ``func`` must be
    importable by the workers; it should call :func:`limit_threads` itself. The first
    exception of an item is raised here."""
    items = list(items)
    ctx = (
        contextlib.nullcontext(client)
        if client is not None
        else dask_client(workers, scheduler, threads)
    )
    with ctx as cl:
        futs = cl.map(func, items, pure=False)
        return [f.result() for f in futs]
