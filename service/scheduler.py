"""The driver loop: claim ready jobs from the durable queue, run them on Ray, record results.

The queue lives in SQL, not in Ray: at most one job per worker CPU is in flight, the rest wait
in the ``jobs`` table, so a driver killed at any moment loses only in-flight work, and a new
driver (``ccalib resume``, or the same spec run again) picks up where it stopped. Results
stream back with ``ray.wait`` and are recorded as they arrive.
"""

from __future__ import annotations

import functools
import logging
import os
import socket
import time
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import ray

from service import ray_auth, stopping
from service.planner.chunks import chunk_widths
from service.planner.plan import plan
from service.spec.experiment import ExperimentSpec
from service.store.artefacts import ArtefactStore
from service.store.database import BLOCKED, DONE, FAILED, PENDING, RUNNING, Store, driver_id
from service.store.leases import SharedJobs
from service.store.reads import agent_rows, calibrator_input, kept_agent_keys, model_input
from service.store.records import record, refresh_ratios
from service.store.retry import Retrier
from service.store.tables import Job
from workers.remote import remote_functions
from workers.tasks import grid_chunks

log = logging.getLogger("ccalib.scheduler")

# Ray errors that say nothing about the job itself: the job is retried
TRANSIENT_ERRORS: tuple[type[BaseException], ...] = (
    ray.exceptions.WorkerCrashedError,
    ray.exceptions.NodeDiedError,
    ray.exceptions.ObjectLostError,
    ray.exceptions.OwnerDiedError,
    ray.exceptions.RaySystemError,
    ray.exceptions.LocalRayletDiedError,
    ray.exceptions.OutOfMemoryError,
    ray.exceptions.TaskUnschedulableError,
    ray.exceptions.ActorDiedError,
)
KIND_ORDER = {"train": 0, "calibrate": 1, "evaluate": 2}


def _retried(method: Callable[..., Any]) -> Callable[..., Any]:
    """A driver method re-run by the driver's :class:`~service.store.retry.Retrier` when the results
    database goes away under it (the method must be safe to re-run from the start)."""

    @functools.wraps(method)
    def wrapper(self: Driver, *args: Any, **kw: Any) -> Any:
        return self.retry.call(method, self, *args, what=method.__name__.strip("_"), **kw)

    return wrapper


@dataclass
class RunSummary:
    experiment_id: int
    counts: dict[tuple[str, str], int]
    executed: dict[str, int] = field(default_factory=dict)
    failed: list[tuple[str, str]] = field(default_factory=list)
    seconds: float = 0.0
    waiting_seconds: float = 0.0  # in ray.wait: the rest of `seconds` is the driver's own work

    @property
    def driver_seconds(self) -> float:
        return self.seconds - self.waiting_seconds

    @property
    def complete(self) -> bool:
        return not any(st in (PENDING, "running") for (_, st) in self.counts)

    @property
    def ok(self) -> bool:
        return self.complete and not any(st in (FAILED, BLOCKED) for (_, st) in self.counts)


# A private local Ray binds to loopback only. Ray turns 127.0.0.1 into the host's routed
# address, so another loopback address is named: all of 127.0.0.0/8 stays on this host.
LOCAL_NODE_IP = "127.0.0.2"
# set by Ray in the environment of a Ray job's driver (`ray job submit`, `ccalib submit`)
JOB_ENV_VAR = "RAY_JOB_CONFIG_JSON_ENV_VAR"


LOCAL_CLUSTER = "a Ray cluster running on this machine (ray start)"


def running_local_cluster() -> str | None:
    """The GCS address of a cluster that ``ray start`` started on this machine, if it still
    answers; None otherwise (no cluster, or a stale ``ray_current_cluster`` file left by a
    cluster that is gone). Ray keeps the file in its temp dir: ``$RAY_TMPDIR/ray``, else
    ``$TMPDIR/ray``, else ``/tmp/ray``; a driver's private ``ray.init`` writes none."""
    base = os.environ.get("RAY_TMPDIR") or os.environ.get("TMPDIR") or "/tmp"
    try:
        address = (Path(base) / "ray" / "ray_current_cluster").read_text().strip()
        host, _, port = address.rpartition(":")
        with socket.create_connection((host, int(port)), timeout=1.0):
            return address
    except (OSError, ValueError):
        return None


def ray_target(address: str | None = None) -> tuple[str | None, str]:
    """The cluster address a driver joins (None: start a private local Ray) and why.

    An explicit ``address`` wins (``local`` forces the private Ray); else ``$RAY_ADDRESS``,
    which Ray sets to its cluster's address in a Ray job's driver; else a cluster started with
    ``ray start`` on this machine that still answers (:func:`running_local_cluster`), so many
    drivers on one machine share its CPUs instead of each starting a Ray; else a private Ray. A
    dashboard URL (``http://HEAD:8265``, what ``ray job`` reads from ``$RAY_ADDRESS``) is
    refused with ``ValueError``: a driver joins by the cluster's address, ``HEAD:6379``."""
    env = os.environ.get("RAY_ADDRESS") or None
    address = address or env
    if address == "local":
        return None, "address 'local'"
    if address is None:
        running = running_local_cluster()
        if running is not None:
            return running, LOCAL_CLUSTER
        return None, "no cluster address given"
    if address.startswith(("http://", "https://")):
        raise ValueError(
            f"Ray address {address} is a dashboard (Ray Jobs) address: a driver joins a "
            "cluster by its address HEAD:6379 (or ray://HEAD:10001); to run on the cluster "
            "through its dashboard, use `ccalib submit --address URL`"
        )
    if address != env:
        return address, "the address given"
    if os.environ.get(JOB_ENV_VAR):
        return address, "RAY_ADDRESS, set by the Ray job this driver runs in"
    return address, "RAY_ADDRESS"


def init_ray(address: str | None = None, num_cpus: int | None = None) -> str:
    """Join the cluster :func:`ray_target` names, or start a private local Ray; returns one
    plain line saying which (for the driver's output)."""
    if ray.is_initialized():
        return "Ray: already initialised in this process"
    target, why = ray_target(address)
    log = logging.getLogger("ccalib.ray")  # ccalib's own warnings reach stderr (service.cli.logs)
    if (unreadable := ray_auth.token_file_warning()) is not None:
        log.warning(unreadable)
    if target is not None:
        ray_auth.check_client_token(target)  # RayAuthError: one line, before any connection
        # a cluster on this machine: the driver is one of its nodes' hosts, by its address
        local = {"_node_ip_address": target.rpartition(":")[0]} if why == LOCAL_CLUSTER else {}
        try:
            ray.init(address=target, log_to_driver=False, **local)
        except Exception as exc:
            if ray_auth.is_auth_error(exc):  # a token the cluster refuses: one line
                raise ray_auth.refused(target, exc) from None
            raise
        if (open_to_all := ray_auth.disabled_warning(f"the cluster at {target}")) is not None:
            log.warning(open_to_all)
        nodes = sum(1 for n in ray.nodes() if n.get("Alive"))
        return (
            f"Ray: joined the cluster at {target} ({why}): {nodes} node(s), {cluster_cpus()} CPUs"
        )
    # Ray says so only in the log file; any user of this machine can reach 127.0.0.2
    if (open_to_all := ray_auth.disabled_warning(f"the local Ray on {LOCAL_NODE_IP}")) is not None:
        log.warning(open_to_all)
    # "local" never joins a stale cluster left in /tmp/ray by an earlier session
    ray.init(
        address="local",
        num_cpus=num_cpus,
        include_dashboard=False,
        log_to_driver=False,
        _node_ip_address=LOCAL_NODE_IP,
    )
    return f"Ray: started a private local Ray on {LOCAL_NODE_IP} ({why}): {cluster_cpus()} CPUs"


def cluster_cpus() -> int:
    return max(1, int(ray.cluster_resources().get("CPU", 1)))


class RunStopped(KeyboardInterrupt):
    """A driver stopped by Ctrl-C or SIGTERM. ``handed_back``: whether its jobs went back to
    the queue; if not (the database was away), they stay claimed until a driver on this host
    starts (the owner is a dead process) or their leases lapse after ``lease_s`` seconds."""

    def __init__(self, handed_back: bool, lease_s: float) -> None:
        super().__init__(handed_back, lease_s)
        self.handed_back, self.lease_s = handed_back, lease_s


class Driver:
    """Runs experiments: plan → enqueue → dispatch → record → ratios."""

    def __init__(
        self,
        store: Store,
        artefacts: ArtefactStore,
        tracker: Any | None = None,
        max_attempts: int = 3,
        lease_s: float = 120.0,
        max_in_flight: int | None = None,
        on_progress: Callable[[RunSummary, dict[str, int]], None] | None = None,
        retrier: Retrier | None = None,
    ) -> None:
        self.store = store
        self.art = artefacts
        self.tracker = tracker
        self.max_attempts = max_attempts
        self.lease_s = lease_s
        self.max_in_flight = max_in_flight
        self.on_progress = on_progress
        self.owner = driver_id()
        # every store operation of the driver rides out a database that goes away for a while
        self.retry = retrier or Retrier()
        self._remote: dict[str, Any] | None = None
        self._objects: OrderedDict[str, Any] = OrderedDict()  # key -> ObjectRef (LRU)
        self._imports: dict[str, bytes] = {}  # sha256 -> a model-provided agent's zip
        self._parts: dict[Any, list[Any]] = {}  # merge ref -> its chunks' refs

    # ---- inputs through the object store ----

    def _put(self, key: str, make: Callable[[], Any]) -> Any:
        if key in self._objects:
            self._objects.move_to_end(key)
            return self._objects[key]
        ref = ray.put(make())
        self._objects[key] = ref
        while len(self._objects) > 64:
            self._objects.popitem(last=False)
        return ref

    def _model_input(self, agent_key: str) -> Any:
        return self._put(f"model:{agent_key}", lambda: model_input(self.store, self.art, agent_key))

    def _calibrator_input(self, cal_key: str) -> Any:
        return self._put(f"cal:{cal_key}", lambda: calibrator_input(self.store, self.art, cal_key))

    @_retried  # inputs are read from the store before the task is submitted
    def _submit(self, job: Job, chunks: int = 1) -> Any:
        """The job's Ray task; an evaluation job in ``chunks`` > 1 tasks along its shift grid,
        joined by a ``merge`` task whose result is the whole job's (service/planner/chunks.py)."""
        assert self._remote is not None
        fn = self._remote[job.kind]
        p = job.payload
        if job.kind == "train" and "model" in p:  # a model-provided agent: its bytes go along
            sha = p["model"]["sha256"]
            return fn.remote(p, self._put(f"import:{sha}", lambda: self._imports[sha]))
        if job.kind == "train":
            return fn.remote(p)
        model = self._model_input(p["agent"])
        if job.kind == "calibrate":
            return fn.remote(p, model)
        cal = self._calibrator_input(p["calibrator"]) if p["calibrator"] else None
        if chunks == 1:
            return fn.remote(p, model, cal)
        parts = [fn.remote(p, model, cal, i) for i in grid_chunks(len(p["values"]), chunks)]
        ref = self._remote["merge"].remote(*parts)
        self._parts[ref] = parts
        return ref

    # ---- the store, retried (docs/architecture.md#when-the-database-goes-away) ----

    def _db(self, fn: Callable[..., Any], *args: Any, **kw: Any) -> Any:
        """``fn(*args, **kw)``, one store transaction, retried while the database is away."""
        return self.retry.call(fn, *args, **kw)

    def _claim(self, job: Job) -> bool:
        if self._db(self.store.claim, job.key, self.owner, self.lease_s):
            return True
        # a claim committed just before the connection was lost is ours all the same
        return self.retry.retried and self._db(self._holds, job.key, RUNNING)

    def _record(self, job: Job, result: Any) -> bool:
        """Record a result Ray returned; the result stays in memory while the store is away."""
        what = f"recording {job.kind} job {job.key[:12]}"
        if self._db(record, self.store, self.art, job, result, owner=self.owner, what=what):
            return True
        # a record committed just before the connection was lost is recorded all the same
        return self.retry.retried and self._db(self._holds, job.key, DONE)

    def _holds(self, key: str, status: str) -> bool:
        """Whether job ``key`` has ``status`` (for ``running``: under this driver's lease)."""
        job = self.store.job(key)
        if job is None or job.status != status:
            return False
        return status != RUNNING or job.lease_owner == self.owner

    # ---- the loop ----

    def run(self, spec: ExperimentSpec) -> RunSummary:
        start = time.monotonic()
        # the bytes of model-provided agents, read when the spec was (by their sha256)
        self._imports = {m.sha256: m.blob for m in spec.imported_models()}
        exp_id = self._db(
            self.store.register_experiment,
            spec.name,
            spec.model_dump(mode="json"),
            spec.spec_hash(),
        )
        self._db(self.store.add_jobs, exp_id, plan(spec))
        self._db(self.store.set_experiment_status, exp_id, "running")
        released = self._db(self.store.release_stale)
        if released:
            log.info("released %d jobs left running by a driver that is gone", released)
        summary = RunSummary(exp_id, {})
        self._catch_up(spec, exp_id)
        # jobs other drivers may run for us too (never releasing our own, whose leases may
        # lapse while the database is away: the heartbeat renews them once it is back)
        shared = SharedJobs(self.store, exp_id, owner=self.owner)
        self._db(shared.newly_done)
        if self._remote is None:
            self._remote = remote_functions()
        in_flight: dict[Any, Job] = {}
        width: dict[Any, int] = {}  # Ray tasks (CPUs) of each in-flight job
        capacity = self.max_in_flight or cluster_cpus()
        last_beat = time.monotonic()
        try:
            while True:
                stopping.check()  # a stop asked for by Ctrl-C or SIGTERM: here, between jobs
                self._take_in(spec, exp_id, shared)
                free = capacity - sum(width.values())
                if free > 0:
                    ready = self._ready(exp_id, free, in_flight.values())
                    shape = [(j.kind, len(j.payload.get("values", ()))) for j in ready]
                    widths = chunk_widths(shape, free, spec.evaluation.chunks)
                    for job, n in zip(ready, widths, strict=True):
                        if self._claim(job):
                            ref = self._submit(job, n)
                            in_flight[ref], width[ref] = job, n
                self._progress(summary, exp_id, in_flight)
                if not in_flight:
                    if not self._db(shared.held_elsewhere):
                        break  # nothing needed is running anywhere: nothing left to wait for
                    stopping.sleep(shared.poll_s)  # another live driver runs what is needed
                    continue
                waited = time.monotonic()
                refs = list(in_flight)
                done = stopping.wait(
                    lambda t, refs=refs: ray.wait(refs, num_returns=1, timeout=t)[0],
                    min(5.0, self.lease_s / 4),
                )
                summary.waiting_seconds += time.monotonic() - waited
                for ref in done:
                    job = in_flight.pop(ref)
                    width.pop(ref)
                    self._parts.pop(ref, None)
                    self._collect(spec, exp_id, job, ref, summary)
                    shared.recorded(job.key)
                if time.monotonic() - last_beat > self.lease_s / 4:
                    self._db(
                        self.store.heartbeat,
                        [j.key for j in in_flight.values()],
                        self.owner,
                        self.lease_s,
                    )
                    last_beat = time.monotonic()
        except KeyboardInterrupt as stop:  # Ctrl-C, or SIGTERM from `ray job stop` / kill
            raise RunStopped(self._stopped(exp_id), self.lease_s) from stop
        finally:
            for ref in in_flight:
                for task in (ref, *self._parts.pop(ref, ())):
                    ray.cancel(task, force=False)
        summary.counts = self._db(self.store.status_counts, exp_id)
        summary.seconds = time.monotonic() - start
        status = "done" if summary.ok else ("failed" if summary.complete else "incomplete")
        self._db(self.store.set_experiment_status, exp_id, status)
        self._progress(summary, exp_id, {})
        return summary

    def _stopped(self, exp_id: int) -> bool:
        """A stopped run hands every job it holds back to the queue and is marked incomplete;
        without the database (or on any error) the leases lapse as after a crash. Returns
        whether the jobs went back."""
        try:
            back = self.store.hand_back(self.owner)
            self.store.set_experiment_status(exp_id, "incomplete")
            log.info("stopped: %d jobs went back to the queue", back)
            return True
        except Exception:  # noqa: BLE001 — stopping must not fail; release_stale covers it
            log.warning("stopped: could not hand back this driver's jobs", exc_info=True)
            return False

    def _take_in(self, spec: ExperimentSpec, exp_id: int, shared: SharedJobs) -> None:
        """Jobs of other drivers: release those whose driver is gone (to be claimed again) and
        take in those they finished, as if recorded here."""
        released = self._db(shared.release_due)
        if released:
            log.info("released %d jobs of a driver that is gone", released)
        new = self._db(shared.newly_done)
        if new:
            self._catch_up(spec, exp_id, set(new))

    @_retried
    def _ready(self, exp_id: int, limit: int, running: Any) -> list[Job]:
        """Pending, needed jobs whose parents are all done; downstream kinds first, so an
        agent's calibrations and evaluations finish (and report) before more agents train."""
        taken = {j.key for j in running}
        links = self.store.links(exp_id)
        pending = [
            j
            for j in self.store.jobs(exp_id)
            if j.status == PENDING and not links[j.key].skipped and j.key not in taken
        ]
        if not pending:
            return []
        parents = self.store.parents([j.key for j in pending])
        all_parents = sorted({p for ps in parents.values() for p in ps})
        status = self.store.statuses(all_parents)
        ready = [j for j in pending if all(status.get(p) == DONE for p in parents[j.key])]
        ready.sort(key=lambda j: (-KIND_ORDER[j.kind], j.created_at, j.key))
        return ready[:limit]

    def _collect(
        self, spec: ExperimentSpec, exp_id: int, job: Job, ref: Any, summary: RunSummary
    ) -> None:
        try:
            result = ray.get(ref)
        except TRANSIENT_ERRORS as exc:
            retry = job.attempts < self.max_attempts
            log.warning(
                "job %s %s lost (%s); retry=%s", job.kind, job.key[:12], type(exc).__name__, retry
            )
            self._db(self.store.mark_failed, job.key, f"{type(exc).__name__}: {exc}", retry=retry)
            if not retry:
                self._failed(job, str(exc), summary)
            return
        except ray.exceptions.RayTaskError as exc:
            cause = exc.cause if exc.cause is not None else exc
            message = f"{type(cause).__name__}: {cause}"
            self._db(self.store.mark_failed, job.key, message, retry=False)
            self._failed(job, message, summary)
            return
        if not self._record(job, result):
            return
        summary.executed[job.kind] = summary.executed.get(job.kind, 0) + 1
        if job.kind == "train":
            self._apply_seed_filter(spec, exp_id, [job.key])
        if job.kind == "evaluate":  # the ratios of its agent are the ones it can change
            self._db(self._refresh_ratios, spec, exp_id, job.payload["agent"])
        if self.tracker is not None:  # its tracking_runs rows live in the results database
            self._db(self.tracker.log_job, exp_id, spec, job.key)

    def _failed(self, job: Job, message: str, summary: RunSummary) -> None:
        log.error("job %s %s failed: %s", job.kind, job.key[:12], message)
        summary.failed.append((job.key, message))
        self._db(self.store.block_dependants, job.key)

    def _refresh_ratios(self, spec: ExperimentSpec, exp_id: int, agent: str | None = None) -> None:
        """The experiment's ratios; with ``agent``, only that agent's."""
        nominal = spec.filter_nominal()
        kept = None
        if nominal is not None:
            kept = kept_agent_keys(self.store, exp_id, spec.threshold(), nominal)
        refresh_ratios(self.store, exp_id, spec.r_min(), kept, agent=agent)

    @_retried
    def _apply_seed_filter(self, spec: ExperimentSpec, exp_id: int, train_keys: list[str]) -> None:
        """Dependants of an agent below the threshold are not needed by this experiment."""
        jobs = self.store.jobs(exp_id)
        parents = self.store.parents([j.key for j in jobs if j.kind != "train"])
        agents = agent_rows(self.store, train_keys)
        for key, agent in agents.items():
            # every calibrate and evaluate job of an agent has its train job as a parent
            deps = sorted(k for k, ps in parents.items() if key in ps)
            self.store.set_skipped(exp_id, deps, spec.drops_agent(agent.nominal_return))

    @_retried
    def _catch_up(self, spec: ExperimentSpec, exp_id: int, only: Any = None) -> None:
        """Apply the seed filter to agents already trained, refresh ratios, and log to MLflow
        every done job this experiment has not tracked yet (e.g. the driver died in between);
        with ``only`` (a set of keys), just those jobs (done by another driver meanwhile)."""
        done = [
            j
            for j in self.store.jobs(exp_id)
            if j.status == DONE and (only is None or j.key in only)
        ]
        self._apply_seed_filter(spec, exp_id, [j.key for j in done if j.kind == "train"])
        self._refresh_ratios(spec, exp_id)
        if self.tracker is not None:
            for job in sorted(done, key=lambda j: KIND_ORDER[j.kind]):
                self.tracker.log_job(exp_id, spec, job.key)

    def _progress(self, summary: RunSummary, exp_id: int, in_flight: dict[Any, Job]) -> None:
        if self.on_progress is None:
            return
        summary.counts = self._db(self.store.status_counts, exp_id)
        running: dict[str, int] = {}
        for job in in_flight.values():
            running[job.kind] = running.get(job.kind, 0) + 1
        self.on_progress(summary, running)
