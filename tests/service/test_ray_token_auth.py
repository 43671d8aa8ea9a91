"""Ray's token authentication, end to end: a real head node on loopback started with
``RAY_AUTH_MODE=token`` and a token file of the test's own (``RAY_AUTH_TOKEN_PATH``). Its Jobs
API refuses an HTTP request without the token; ``ccalib submit`` with the token runs the tiny
experiment; without it, or with a wrong one, ``ccalib submit`` and ``ccalib run --ray-address``
say so in one line and exit 1. A driver's local Ray without token authentication, and a token
file others can read, are warned about on stderr. And the cluster config in deploy/ is valid
for this Ray and keeps token authentication on."""

from __future__ import annotations

import json
import os
import secrets
import subprocess
import sys
import tempfile
import urllib.error
import urllib.request
from collections.abc import Iterator
from pathlib import Path

import pytest
import yaml
from procs import free_ports, wait_until
from test_service_cluster import RAY, NodeExited, _node_ports, _stop, _wait_for_dashboard
from tiny_spec import SMALL_SPEC, TINY_SPEC

from service.store.database import Store, sqlite_url

ROOT = Path(__file__).resolve().parents[2]
HEAD_IP = "127.0.0.2"


def test_the_deploy_cluster_config_keeps_token_authentication_on() -> None:
    """deploy/ray-cluster.yaml is valid for the installed Ray's schema, asks `ray up` for
    token authentication, and binds the dashboard to the head's address, not every interface."""
    import jsonschema
    import ray.autoscaler

    config = yaml.safe_load((ROOT / "deploy" / "ray-cluster.yaml").read_text())
    schema = json.loads((Path(ray.autoscaler.__file__).parent / "ray-schema.json").read_text())
    jsonschema.validate(config, schema)
    assert config["auth_mode"] == "token"
    starts = config["head_start_ray_commands"] + config["worker_start_ray_commands"]
    assert all("RAY_AUTH_MODE=token" in c for c in starts if "ray start" in c)
    head = next(c for c in config["head_start_ray_commands"] if "--head" in c)
    assert "--dashboard-host=HEAD_HOST" in head and "0.0.0.0" not in head


@pytest.fixture(scope="module")
def token_head(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[str, str, Path]]:
    """A token-authenticated head node (2 CPUs, dashboard and Jobs API on 127.0.0.1) in a Ray
    temp dir of its own: its GCS address, dashboard URL and token file (mode 0600)."""
    folder = tmp_path_factory.mktemp("token-head")
    token = folder / "auth_token"
    token.write_text(secrets.token_hex(32))
    token.chmod(0o600)
    base = Path(tempfile.mkdtemp(prefix="ccalib-ray-", dir="/tmp"))  # short socket paths
    path = f"{Path(sys.executable).parent}{os.pathsep}{os.environ.get('PATH', '')}"
    env = {**os.environ, "RAY_USAGE_STATS_ENABLED": "0", "PATH": path, "RAY_TMPDIR": str(base),
           "RAY_GRACEFUL_SHUTDOWN_DRAIN_TIMEOUT_S": "0", "RAY_AUTH_MODE": "token",
           "RAY_AUTH_TOKEN_PATH": str(token)}  # fmt: skip
    env.pop("RAY_AUTH_TOKEN", None)
    env.pop("RAY_ADDRESS", None)
    head = None
    try:
        for attempt in range(1, 4):  # a probed port taken meanwhile: again on other ports
            gcs, dashboard, client, *agents = free_ports(7)
            log = folder / f"head-{attempt}.out"
            with open(log, "wb") as out:
                head = subprocess.Popen(
                    [RAY, "start", "--head", f"--port={gcs}", "--num-cpus=2",
                     "--include-dashboard=true", "--dashboard-host=127.0.0.1",
                     f"--dashboard-port={dashboard}", f"--ray-client-server-port={client}",
                     f"--node-ip-address={HEAD_IP}", *_node_ports(agents),
                     f"--temp-dir={base / 'ray'}", "--block"],
                    stdout=out, stderr=subprocess.STDOUT, env=env, start_new_session=True,
                    stdin=subprocess.DEVNULL,
                )  # fmt: skip
            api = f"http://127.0.0.1:{dashboard}"
            try:
                _wait_for_dashboard(api, head)
                break
            except NodeExited:
                _stop(head)
                head = None
                if attempt == 3:
                    raise AssertionError(f"ray start exited:\n{log.read_text()}") from None
        yield f"{HEAD_IP}:{gcs}", api, token
    finally:
        if head is not None:
            _stop(head)
        import shutil

        shutil.rmtree(base, ignore_errors=True)


def _status(url: str, token: str | None = None) -> int:
    request = urllib.request.Request(url)
    if token is not None:
        request.add_header("Authorization", f"Bearer {token}")
    try:
        with urllib.request.urlopen(request, timeout=10) as response:
            return int(response.status)
    except urllib.error.HTTPError as exc:
        return int(exc.code)


def _ccalib(args: list[str], env: dict[str, str]) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "service.cli", *args], capture_output=True,
                          text=True, timeout=300, cwd=ROOT, env=env)  # fmt: skip


def _client_env(**extra: str) -> dict[str, str]:
    """A client's environment without any token source of this machine's user."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("RAY_AUTH")}
    env.pop("RAY_ADDRESS", None)
    return {**env, "RAY_USAGE_STATS_ENABLED": "0", **extra}


@pytest.mark.integration
def test_token_auth_cluster_refuses_strangers_and_runs_a_submitted_experiment(
    token_head: tuple[str, str, Path], tmp_path: Path
) -> None:
    gcs, api, token_file = token_head
    token = token_file.read_text()
    # the Jobs API (which runs any entrypoint it is sent) without the token, and with a wrong one
    assert _status(f"{api}/api/jobs/") == 401
    assert _status(f"{api}/api/jobs/", token="not-the-token") == 403
    assert _status(f"{api}/api/jobs/", token=token) == 200

    spec = tmp_path / "tiny-token.yaml"
    spec.write_text(yaml.safe_dump({**SMALL_SPEC, "name": "tiny-token"}))
    workspace = tmp_path / "ws"
    submit = ["submit", str(spec), "--address", api, "--workspace", str(workspace),
              "--working-dir", str(tmp_path)]  # fmt: skip
    wrong = tmp_path / "wrong_token"
    wrong.write_text("not-the-token")
    wrong.chmod(0o600)
    home = tmp_path / "home"  # no ~/.ray/auth_token there
    home.mkdir()
    no_token, wrong_token = _client_env(HOME=str(home)), _client_env(RAY_AUTH_TOKEN_PATH=str(wrong))
    for env, says in ((no_token, "no Ray authentication token"), (wrong_token, "refused")):
        for args in (submit, ["run", str(spec), "--ray-address", gcs, "--workspace",
                              str(tmp_path / "refused"), "--no-progress"]):  # fmt: skip
            proc = _ccalib(args, env)
            lines = proc.stderr.strip().splitlines()
            assert proc.returncode == 1 and len(lines) == 1, proc.stdout + proc.stderr
            assert lines[0].startswith("error: Ray cluster") and says in lines[0], lines
            assert "Traceback" not in proc.stderr and "submitted" not in proc.stdout
    assert not workspace.exists()

    proc = _ccalib(submit, _client_env(RAY_AUTH_TOKEN_PATH=str(token_file)))
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert token not in proc.stdout + proc.stderr  # the token itself is never shown
    job_id = proc.stdout.split("submitted Ray job ")[1].split()[0]

    from ray.job_submission import JobStatus, JobSubmissionClient

    client = JobSubmissionClient(api, headers={"Authorization": f"Bearer {token}"})
    ended = (JobStatus.SUCCEEDED, JobStatus.FAILED, JobStatus.STOPPED)
    status = wait_until(lambda: (st := client.get_job_status(job_id)) in ended and st, 600,
                        "the Ray job to end", interval=2)  # fmt: skip
    logs = client.get_job_logs(job_id)
    assert status == JobStatus.SUCCEEDED, logs
    assert f"Ray: joined the cluster at {gcs}" in logs and "ran 4 jobs" in logs, logs
    with Store(sqlite_url(workspace / "results.db")) as store:
        jobs = store.jobs()
    assert len(jobs) == 4 and {j.status for j in jobs} == {"done"}


@pytest.mark.integration
def test_ray_without_token_authentication_is_said_on_stderr(tmp_path: Path) -> None:
    """With RAY_AUTH_MODE=disabled, the private local Ray a driver starts is open to every
    user of the machine: ccalib says so on stderr (Ray's own warning goes to the log file)."""
    spec = {**SMALL_SPEC, "name": "tiny-no-token"}
    path = tmp_path / "tiny-no-token.yaml"
    path.write_text(yaml.safe_dump(spec))
    proc = _ccalib(["run", str(path), "-w", str(tmp_path / "ws"), "--num-cpus", "1",
                    "--no-progress"], _client_env(RAY_AUTH_MODE="disabled"))  # fmt: skip
    assert proc.returncode == 0, proc.stdout + proc.stderr
    warning = ("warning: Ray token authentication is disabled (RAY_AUTH_MODE=disabled) for "
               f"the local Ray on {HEAD_IP}: anyone who can reach its ports")  # fmt: skip
    assert warning in proc.stderr, proc.stderr


def test_a_token_file_others_can_read_is_warned_about(tmp_path: Path) -> None:
    token = tmp_path / "auth_token"
    token.write_text("some-token")
    token.chmod(0o644)
    proc = _ccalib(["submit", str(ROOT / "experiments" / "thesis" / "cartpole-dqn.yaml"),
                    "--address", "http://127.0.0.1:9", "--working-dir", str(ROOT)],
                   _client_env(RAY_AUTH_TOKEN_PATH=str(token)))  # fmt: skip
    assert proc.returncode == 1
    assert (
        f"warning: the Ray authentication token file {token} can be read by other users "
        "(mode 0644)" in proc.stderr
    ), proc.stderr


def test_an_unknown_ray_auth_mode_is_invalid_input(tmp_path: Path) -> None:
    spec = tmp_path / "tiny.yaml"
    spec.write_text(yaml.safe_dump(TINY_SPEC))
    for args in (["submit", str(spec), "--address", "http://127.0.0.1:9", "--working-dir",
                  str(tmp_path)], ["run", str(spec), "-w", str(tmp_path / "ws")]):  # fmt: skip
        proc = _ccalib(args, _client_env(RAY_AUTH_MODE="tokn"))
        assert proc.returncode == 2, proc.stdout + proc.stderr
        assert "Invalid RAY_AUTH_MODE 'tokn': set it to 'token' or 'disabled'" in proc.stderr
    assert not (tmp_path / "ws").exists()
