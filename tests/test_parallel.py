"""The thread policy of the Dask layer (openmm_gran/parallel.py): workers x threads never
exceeds the cores, and inside a task the engine and BLAS run with the threads asked for,
whatever the environment the worker was started with."""

from __future__ import annotations

import json
import os
import subprocess
import sys

from openmm_gran.parallel import available_cores, default_workers, worker_env


def test_default_workers_do_not_oversubscribe():
    for t in (1, 2, 3, 64):
        w = default_workers(t)
        assert w >= 1
        assert w * t <= max(available_cores(), t)
    assert default_workers(1) == available_cores()
    env = worker_env(2)
    assert env["OPENMM_GRAN_THREADS"] == "2" and env["OMP_NUM_THREADS"] == "2"


def test_limit_threads_overrides_an_oversubscribing_environment():
    # a worker started elsewhere with many threads: the task limits itself to 1, and the
    # engine made afterwards runs its contact pass on that many threads
    code = (
        "import json, numpy\n"
        "from openmm_gran.parallel import limit_threads\n"
        "from helpers import dense_500\n"
        "from openmm_gran.engine.simulation import Simulation\n"
        "rep = limit_threads(1)\n"
        "sim = Simulation(dense_500(), platform='Numba')\n"
        "rep['backend'] = sim.backend.threads\n"
        "print(json.dumps(rep))\n"
    )
    env = dict(
        os.environ,
        OPENMM_GRAN_THREADS="8",
        OMP_NUM_THREADS="8",
        OPENBLAS_NUM_THREADS="8",
        NUMBA_NUM_THREADS="2",
    )
    env["PYTHONPATH"] = os.pathsep.join([os.path.dirname(__file__), env.get("PYTHONPATH", "")])
    r = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=120
    )
    assert r.returncode == 0, r.stderr[-2000:]
    rep = json.loads(r.stdout.strip().splitlines()[-1])
    assert rep["engine"] == 1 and rep["numba"] == 1 and rep["backend"] == 1, rep
    assert rep["blas"] <= 1, rep
    assert rep["dask_worker_threads"] is None  # not in a Dask worker


def test_worker_logs_drop_the_records_the_driver_reports_itself():
    """The workers of our own LocalCluster drop "Compute Failed" (the study reports the
    failure in one line) and the heartbeat error of a worker still busy when the driver,
    interrupted, closes the scheduler (the driver says it was interrupted); other worker
    records pass."""
    import logging

    from openmm_gran.parallel import _NoComputeFailed, quiet_worker_logs

    lg = logging.getLogger("distributed.worker")
    before = list(lg.filters)
    try:
        quiet_worker_logs()
        quiet_worker_logs()  # idempotent
        ours = [f for f in lg.filters if isinstance(f, _NoComputeFailed)]
        assert len(ours) == 1

        def rec(msg):
            return logging.LogRecord(
                "distributed.worker", logging.ERROR, __file__, 1, msg, None, None
            )

        assert not ours[0].filter(rec("Compute Failed\nKey: x\nFunction: f"))
        assert not ours[0].filter(rec("Failed to communicate with scheduler during heartbeat."))
        assert ours[0].filter(rec("Worker stream died during communication"))
        assert ours[0].filter(rec("Unexpected exception during heartbeat. Closing worker."))
    finally:
        lg.filters[:] = before
