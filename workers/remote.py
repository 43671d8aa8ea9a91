"""The job functions as Ray remote functions, with resource requests per job kind."""

from __future__ import annotations

import os
from typing import Any

import ray

from workers.tasks import merge_chunks, run_calibrate, run_evaluate, run_train

# one CPU per job and torch one thread per job: the scheduler keeps one job per core
RESOURCES: dict[str, dict[str, Any]] = {
    "train": {"num_cpus": 1},
    "calibrate": {"num_cpus": 1},
    "evaluate": {"num_cpus": 1},
}
FUNCTIONS = {"train": run_train, "calibrate": run_calibrate, "evaluate": run_evaluate}


def _traced(fn: Any) -> Any:
    """Run ``fn`` and add where it ran (Ray node id, worker pid) to its result."""

    def run(*args: Any) -> dict[str, Any]:
        result = fn(*args)
        result["_node_id"] = ray.get_runtime_context().get_node_id()
        result["_worker_pid"] = os.getpid()
        return result

    run.__name__ = run.__qualname__ = fn.__name__  # Ray names the task (and process) after it
    return run


def remote_functions(max_retries: int = 3) -> dict[str, Any]:
    """Ray retries a job whose worker process died (a system failure) up to ``max_retries``
    times; an exception raised by the job itself is deterministic and is not retried.

    No per-task ``runtime_env``: tasks inherit the job's (a submitted job's working dir), and
    Ray sets ``OMP_NUM_THREADS`` to the task's CPUs; each job also pins torch to one thread.
    ``merge`` (no CPU) joins the chunks of an evaluation job run split along its shift grid."""
    return {
        kind: ray.remote(
            max_retries=max_retries,
            retry_exceptions=False,
            **RESOURCES[kind],
        )(_traced(fn))
        for kind, fn in FUNCTIONS.items()
    } | {"merge": ray.remote(num_cpus=0, max_retries=max_retries)(merge_chunks)}
