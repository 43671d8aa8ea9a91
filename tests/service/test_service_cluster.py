"""Distribution: a real two-node Ray cluster on loopback (`ray start --head` + `ray start
--address`), an experiment submitted with `ccalib submit` or with `ray job submit -- ccalib
run`, jobs spread over both nodes.

The two nodes get their own loopback addresses (127.0.0.2 and 127.0.0.3): Ray would turn
127.0.0.1 into the host's routed address, and all traffic here stays on loopback."""

from __future__ import annotations

import contextlib
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import urllib.error
import urllib.request
import uuid
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
import yaml
from procs import cmdline, descendants, free_ports, tasks_under, wait_until
from tiny_spec import SMALL_SPEC, TINY_SPEC

from service.store.database import Store, sqlite_url
from service.store.user_sql import run_query

pytestmark = pytest.mark.integration  # a two-node Ray cluster of the test's own, experiments on it

ROOT = Path(__file__).resolve().parents[2]
RAY = str(Path(sys.executable).parent / "ray")
HEAD_IP, WORKER_IP = "127.0.0.2", "127.0.0.3"


AGENT_PORTS = ["dashboard-agent-listen-port", "dashboard-agent-grpc-port", "metrics-export-port",
               "runtime-env-agent-port"]  # fmt: skip


def _node_ports(ports: list[int]) -> list[str]:
    """A node's agents' ports (four of ``ports``), so nodes (and other local Rays) never
    collide."""
    return [f"--{name}={port}" for name, port in zip(AGENT_PORTS, ports, strict=True)]


def _stop(proc: subprocess.Popen[bytes]) -> None:
    """Stop a `ray start --block` and everything it started: its own process group, then any
    descendant that left the group (Ray gives workers and job drivers their own)."""
    started = {pid: cmdline(pid) for pid in descendants(proc.pid)}
    with contextlib.suppress(ProcessLookupError):
        os.killpg(proc.pid, signal.SIGTERM)
    try:
        proc.wait(timeout=20)
    except subprocess.TimeoutExpired:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(timeout=10)
    for pid, line in started.items():
        if line and cmdline(pid) == line:  # still the same process: a leftover of this node
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGKILL)


# GCS address, dashboard URL, worker node, and RAY_TMPDIR for a driver that should find it
Cluster = tuple[str, str, subprocess.Popen[bytes], Path]


@contextlib.contextmanager
def _two_node_cluster(logs: Path) -> Iterator[Cluster]:
    """A head (127.0.0.2, with the dashboard and job server) and a worker node (127.0.0.3),
    one CPU each, in a Ray temp dir of their own: their `ray_current_cluster` file stays out
    of /tmp/ray (other sessions' `ray.init()` never finds them) and a Ray job's RAY_ADDRESS
    names this cluster, whatever other Rays run on the host."""
    # a node with ccalib installed: the job's `ccalib run` entrypoint is on its PATH
    path = f"{Path(sys.executable).parent}{os.pathsep}{os.environ.get('PATH', '')}"
    # short: Ray's socket paths; Ray's temp dir is "<RAY_TMPDIR>/ray", so a driver given
    # RAY_TMPDIR=<base> finds this cluster's ray_current_cluster file and no other
    base = Path(tempfile.mkdtemp(prefix="ccalib-ray-", dir="/tmp"))
    temp = str(base / "ray")
    # no drain on SIGTERM: a node stops at once, not after the drain's 30 s
    env = {**os.environ, "RAY_USAGE_STATS_ENABLED": "0", "PATH": path,
           "RAY_GRACEFUL_SHUTDOWN_DRAIN_TIMEOUT_S": "0", "RAY_TMPDIR": str(base)}  # fmt: skip
    env.pop("RAY_ADDRESS", None)
    files = contextlib.ExitStack()
    common = {"env": env, "start_new_session": True, "stdin": subprocess.DEVNULL}
    procs: list[subprocess.Popen[bytes]] = []

    def start(name: str, args_for: Callable[[list[int]], list[str]], ready: Callable[..., Any]):
        """`ray start ARGS --block` on free ports; started again on other ports when it exits
        before it is up (a probed port taken meanwhile), up to three times."""
        for attempt in range(1, 4):
            ports = free_ports(7)
            log = logs / f"{name}.out"
            node = subprocess.Popen(
                [RAY, "start", *args_for(ports), f"--temp-dir={temp}", "--block"],
                stdout=files.enter_context(open(log, "wb")),  # noqa: SIM115
                stderr=subprocess.STDOUT, **common,
            )  # fmt: skip
            procs.append(node)
            try:
                return node, ports, ready(node, ports)
            except NodeExited:
                if attempt == 3:
                    raise AssertionError(f"ray start ({name}) exited:\n{log.read_text()}") from None
                _stop(node)

    def head_args(ports: list[int]) -> list[str]:
        gcs, dashboard, client, *agents = ports
        return ["--head", f"--port={gcs}", "--num-cpus=1", "--include-dashboard=true",
                "--dashboard-host=127.0.0.1", f"--dashboard-port={dashboard}",
                f"--ray-client-server-port={client}", f"--node-ip-address={HEAD_IP}",
                *_node_ports(agents)]  # fmt: skip

    try:
        head, ports, _ = start(
            "head", head_args, lambda node, p: _wait_for_dashboard(f"http://127.0.0.1:{p[1]}", node)
        )
        address = f"{HEAD_IP}:{ports[0]}"
        api = f"http://127.0.0.1:{ports[1]}"
        worker, _, _ = start(
            "worker",
            lambda p: [f"--address={address}", "--num-cpus=1", f"--node-ip-address={WORKER_IP}",
                       *_node_ports(p[:4])],
            lambda node, _: _wait_for_nodes(api, 2, node),
        )  # fmt: skip
        yield address, api, worker, base
    finally:
        for proc in reversed(procs):
            _stop(proc)
        files.close()
        shutil.rmtree(base, ignore_errors=True)


class NodeExited(Exception):
    """A `ray start --block` ended before its node was up."""


@pytest.fixture
def two_node_cluster(tmp_path: Path) -> Iterator[Cluster]:
    """A cluster of the test's own: the test may kill a node."""
    logs = tmp_path / "ray-logs"
    logs.mkdir()
    with _two_node_cluster(logs) as cluster:
        yield cluster


@pytest.fixture(scope="module")
def shared_cluster(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Cluster]:
    """One cluster for the tests that leave it whole (a cluster takes ~40 s to start)."""
    with _two_node_cluster(tmp_path_factory.mktemp("ray-logs")) as cluster:
        yield cluster


def _wait_for_dashboard(api: str, head: subprocess.Popen[bytes], timeout: float = 300) -> None:
    """Until the head's dashboard answers (NodeExited if the head ends first)."""

    def answers() -> bool:
        if head.poll() is not None:
            raise NodeExited
        try:
            with urllib.request.urlopen(f"{api}/api/version", timeout=2):
                return True
        except urllib.error.HTTPError:
            return True  # it answered (token authentication says 401 without a token)
        except OSError:
            return False

    wait_until(answers, timeout, "the Ray dashboard to come up", interval=0.5)


def _wait_for_nodes(
    api: str, n: int, node: subprocess.Popen[bytes] | None = None, timeout: float = 300
) -> set[str]:
    """The ids of the cluster's live nodes, once there are ``n`` (NodeExited if ``node``, the
    one being started, ends first)."""
    import json

    def alive() -> set[str] | None:
        if node is not None and node.poll() is not None:
            raise NodeExited
        proc = subprocess.run([RAY, "list", "nodes", "--address", api, "--format", "json"],
                              capture_output=True, text=True, timeout=60)  # fmt: skip
        with contextlib.suppress(ValueError):
            ids = {x["node_id"] for x in json.loads(proc.stdout) if x.get("state") == "ALIVE"}
            if len(ids) >= n:
                return ids
        return None

    return wait_until(alive, timeout, f"{n} Ray nodes to come up", interval=1)


def _submit(api: str, tmp_path: Path, name: str, total_timesteps: int | None = None) -> str:
    spec = {**TINY_SPEC, "name": name}
    if total_timesteps is not None:
        agents = spec["agents"]
        spec["agents"] = {**agents, "overrides": {**agents["overrides"],
                                                  "total_timesteps": total_timesteps}}  # fmt: skip
    spec_path = tmp_path / f"{name}.yaml"
    spec_path.write_text(yaml.safe_dump(spec))
    proc = subprocess.run(
        [sys.executable, "-m", "service.cli", "submit", str(spec_path), "--address", api,
         "--workspace", str(tmp_path / "ws"), "--working-dir", str(tmp_path)],
        capture_output=True, text=True, timeout=120, cwd=ROOT,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    return proc.stdout.split("submitted Ray job ")[1].split()[0]


def _wait_for_job(api: str, job_id: str, timeout: float = 400) -> tuple[object, str]:
    """The Ray job's final status and its logs, once it has ended."""
    from ray.job_submission import JobStatus, JobSubmissionClient

    client = JobSubmissionClient(api)
    ended = (JobStatus.SUCCEEDED, JobStatus.FAILED, JobStatus.STOPPED)
    status = wait_until(
        lambda: (st := client.get_job_status(job_id)) in ended and st,
        timeout, lambda: f"Ray job {job_id} to end:\n{client.get_job_logs(job_id)}", interval=1,
    )  # fmt: skip
    return status, client.get_job_logs(job_id)


def test_a_node_lost_mid_job_is_survived(two_node_cluster: Cluster, tmp_path: Path) -> None:
    """The worker node dies (all its processes SIGKILLed) while it trains an agent: Ray
    retries the job on the surviving node and the experiment completes."""
    from ray.job_submission import JobStatus

    _, api, worker, _ = two_node_cluster
    # long enough (a few seconds) that the node dies while the agent trains, not after
    job_id = _submit(api, tmp_path, "tiny-node-lost", total_timesteps=6000)
    db = tmp_path / "ws" / "results.db"

    def training_on_the_worker() -> bool:
        """A train job's row is `running` and a process of the worker node runs it (Ray
        titles a worker process after its task only while the task executes)."""
        if not tasks_under(worker.pid, "ray::run_train") or not db.exists():
            return False
        try:
            df = run_query(sqlite_url(db), "SELECT status FROM jobs WHERE kind = 'train'")
        except Exception:  # noqa: BLE001 — the schema may not exist yet
            return False
        return "running" in set(df["status"])

    wait_until(training_on_the_worker, 240, "a train job running on the worker node")
    node = [worker.pid, *descendants(worker.pid)]  # the whole node: raylet, agents, workers
    for pid in reversed(node):
        with contextlib.suppress(ProcessLookupError):
            os.kill(pid, signal.SIGKILL)
    worker.wait(timeout=30)
    status, logs = _wait_for_job(api, job_id)
    assert status == JobStatus.SUCCEEDED, logs
    with Store(sqlite_url(tmp_path / "ws" / "results.db")) as store:
        jobs = store.jobs()
    assert len(jobs) == 12 and {j.status for j in jobs} == {"done"}
    assert len({j.node_id for j in jobs if j.kind == "train"}) == 1  # all on the head in the end


def test_submit_to_a_two_node_cluster_uses_both_nodes(
    shared_cluster: Cluster, tmp_path: Path
) -> None:
    from ray.job_submission import JobStatus

    _, api, _, _ = shared_cluster
    spec = {**TINY_SPEC, "name": "tiny-cluster"}
    spec_path = tmp_path / "tiny-cluster.yaml"
    spec_path.write_text(yaml.safe_dump(spec))
    workspace = tmp_path / "ws"
    proc = subprocess.run(
        [sys.executable, "-m", "service.cli", "submit", str(spec_path), "--address", api,
         "--workspace", str(workspace), "--working-dir", str(tmp_path)],
        capture_output=True, text=True, timeout=120, cwd=ROOT,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    job_id = proc.stdout.split("submitted Ray job ")[1].split()[0]
    assert f"ray job logs --follow {job_id}" in proc.stdout
    status, logs = _wait_for_job(api, job_id)
    assert status == JobStatus.SUCCEEDED, logs
    assert "ran 12 jobs" in logs and "report:" in logs
    with Store(sqlite_url(workspace / "results.db")) as store:
        jobs = store.jobs()
    assert len(jobs) == 12 and {j.status for j in jobs} == {"done"}
    # the two concurrently trained agents ran on different nodes: both nodes did work
    assert len({j.node_id for j in jobs}) == 2
    assert len({j.node_id for j in jobs if j.kind == "train"}) == 2


def test_ray_job_submit_of_ccalib_run_joins_the_cluster(
    shared_cluster: Cluster, tmp_path: Path
) -> None:
    """`ray job submit --working-dir DIR -- ccalib run SPEC` (the README's other form of
    `ccalib submit`): the driver joins the cluster it runs in, through the RAY_ADDRESS Ray
    gives a job's driver, instead of starting a private Ray; every job runs on its nodes."""
    from ray.job_submission import JobStatus

    address, api, _, _ = shared_cluster
    work = tmp_path / "job"  # the uploaded working dir: the spec alone
    work.mkdir()
    (work / "tiny-ray-job.yaml").write_text(yaml.safe_dump({**SMALL_SPEC, "name": "tiny-ray-job"}))
    workspace = tmp_path / "ws"
    job_id = f"ccalib-test-{uuid.uuid4().hex[:12]}"
    env = {k: v for k, v in os.environ.items() if not k.startswith("RAY_")}  # no $RAY_ADDRESS
    env["RAY_USAGE_STATS_ENABLED"] = "0"
    proc = subprocess.run(
        [RAY, "job", "submit", "--address", api, "--submission-id", job_id, "--working-dir",
         str(work), "--", "ccalib", "run", "tiny-ray-job.yaml", "--workspace", str(workspace),
         "--no-progress"],
        capture_output=True, text=True, timeout=400, env=env, cwd=tmp_path,
    )  # fmt: skip
    status, logs = _wait_for_job(api, job_id, timeout=60)
    assert proc.returncode == 0 and status == JobStatus.SUCCEEDED, proc.stderr + logs
    joined = f"Ray: joined the cluster at {address} (RAY_ADDRESS, set by the Ray job this driver"
    assert joined in logs and "private local Ray" not in logs, logs
    assert "ran 4 jobs" in proc.stdout  # `ray job submit` follows the job's logs to the end
    with Store(sqlite_url(workspace / "results.db")) as store:
        experiment, jobs = store.experiment("tiny-ray-job"), store.jobs()
    assert experiment is not None and experiment.status == "done"
    assert len(jobs) == 4 and {j.status for j in jobs} == {"done"}
    assert {j.node_id for j in jobs} <= _wait_for_nodes(api, 2)  # this cluster's nodes


def test_a_driver_joins_the_ray_cluster_running_on_its_machine(
    shared_cluster: Cluster, tmp_path: Path
) -> None:
    """Many drivers on one machine share one `ray start` cluster instead of each starting a
    private Ray: a plain `ccalib run` (no address anywhere) finds the running cluster, says
    so, and runs every job on its nodes."""
    address, api, _, ray_tmpdir = shared_cluster
    assert (ray_tmpdir / "ray" / "ray_current_cluster").read_text().strip() == address
    spec_path = tmp_path / "tiny-local-cluster.yaml"
    spec_path.write_text(yaml.safe_dump({**SMALL_SPEC, "name": "tiny-local-cluster"}))
    workspace = tmp_path / "ws"
    env = {k: v for k, v in os.environ.items() if not k.startswith("RAY_")}  # no $RAY_ADDRESS
    env |= {"RAY_USAGE_STATS_ENABLED": "0", "RAY_TMPDIR": str(ray_tmpdir)}
    proc = subprocess.run(
        [sys.executable, "-m", "service.cli", "run", str(spec_path), "--workspace",
         str(workspace), "--no-progress"],
        capture_output=True, text=True, timeout=400, env=env, cwd=ROOT,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stdout + proc.stderr
    joined = f"Ray: joined the cluster at {address} (a Ray cluster running on this machine"
    assert joined in proc.stdout and "private local Ray" not in proc.stdout, proc.stdout
    with Store(sqlite_url(workspace / "results.db")) as store:
        experiment, jobs = store.experiment("tiny-local-cluster"), store.jobs()
    assert experiment is not None and experiment.status == "done"
    assert len(jobs) == 4 and {j.status for j in jobs} == {"done"}
    assert {j.node_id for j in jobs} <= _wait_for_nodes(api, 2)  # this cluster's nodes


def test_submit_refuses_a_bad_spec_before_contacting_the_cluster(tmp_path: Path) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_text(yaml.safe_dump({**TINY_SPEC, "env": "Pong-v5"}))
    proc = subprocess.run(
        [sys.executable, "-m", "service.cli", "submit", str(bad), "--address",
         "http://127.0.0.1:9", "--working-dir", str(tmp_path)],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert proc.returncode == 2 and "env" in proc.stderr
