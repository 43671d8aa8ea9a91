"""MLflow with users: a real ``mlflow server --app-name basic-auth`` on loopback (no default
permission, an admin whose password comes from the environment). Anonymous writes are refused;
``ccalib run`` without credentials stops in one line before anything is written; with a user's
credentials in ``MLFLOW_TRACKING_USERNAME`` / ``MLFLOW_TRACKING_PASSWORD`` it records its runs,
which another user may read only once an admin grants it."""

from __future__ import annotations

import json
import os
import secrets
import subprocess
import sys
import urllib.error
import urllib.request
from collections.abc import Iterator
from pathlib import Path

import pytest
import yaml
from procs import mlflow_http
from tiny_spec import SMALL_SPEC

pytestmark = pytest.mark.integration  # an MLflow server with users and ccalib run against it

ROOT = Path(__file__).resolve().parents[2]
MLFLOW = Path(sys.executable).with_name("mlflow")
ADMIN_PASSWORD = secrets.token_urlsafe(16)


@pytest.fixture
def auth_server(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Iterator[str]:
    """The URI of a fresh basic-auth tracking server: its own SQLite stores and config file."""
    root = tmp_path / "mlflow-auth"
    root.mkdir()
    config = root / "basic_auth.ini"
    config.write_text(
        "[mlflow]\ndefault_permission = NO_PERMISSIONS\n"
        f"database_uri = sqlite:///{root / 'basic_auth.db'}\nadmin_username = admin\n"
        "authorization_function = mlflow.server.auth:authenticate_request_basic_auth\n"
    )
    # the server's secrets in its environment, as documented (docs/deploy.md)
    monkeypatch.setenv("MLFLOW_AUTH_CONFIG_PATH", str(config))
    monkeypatch.setenv("MLFLOW_AUTH_ADMIN_PASSWORD", ADMIN_PASSWORD)
    monkeypatch.setenv("MLFLOW_FLASK_SERVER_SECRET_KEY", secrets.token_hex(16))
    for name in ("MLFLOW_TRACKING_USERNAME", "MLFLOW_TRACKING_PASSWORD", "MLFLOW_TRACKING_URI"):
        monkeypatch.delenv(name, raising=False)

    def cmd(port: int) -> list[str]:
        return [str(MLFLOW), "server", "--app-name", "basic-auth", "--backend-store-uri",
                f"sqlite:///{root / 'mlflow.db'}", "--default-artifact-root",
                (root / "art").as_uri(), "--host", "127.0.0.1", "--port", str(port),
                "--workers", "1"]  # fmt: skip

    with mlflow_http(cmd, root / "server.log") as uri:
        yield uri


def _create_experiment_anonymously(uri: str) -> int:
    request = urllib.request.Request(
        f"{uri}/api/2.0/mlflow/experiments/create", method="POST",
        data=json.dumps({"name": "anonymous"}).encode(),
        headers={"Content-Type": "application/json"},
    )  # fmt: skip
    try:
        with urllib.request.urlopen(request, timeout=10) as response:
            return int(response.status)
    except urllib.error.HTTPError as exc:
        return int(exc.code)


def test_a_basic_auth_server_refuses_strangers_and_records_a_users_run(
    auth_server: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from mlflow.exceptions import MlflowException
    from mlflow.server import get_app_client
    from mlflow.tracking import MlflowClient

    assert _create_experiment_anonymously(auth_server) == 401
    passwords = {"driver": secrets.token_urlsafe(12), "reader": secrets.token_urlsafe(12)}
    monkeypatch.setenv("MLFLOW_TRACKING_USERNAME", "admin")
    monkeypatch.setenv("MLFLOW_TRACKING_PASSWORD", ADMIN_PASSWORD)
    admin = get_app_client("basic-auth", tracking_uri=auth_server)
    for user, password in passwords.items():
        admin.create_user(user, password)

    spec = {**SMALL_SPEC, "name": "tiny-mlflow-auth"}
    spec_path = tmp_path / "spec.yaml"
    spec_path.write_text(yaml.safe_dump(spec))
    ws_root = tmp_path / "ws"
    run = [sys.executable, "-m", "service.cli", "run", str(spec_path), "-w", str(ws_root),
           "--mlflow", auth_server, "--num-cpus", "2", "--no-progress"]  # fmt: skip

    def ccalib(user: str | None, password: str | None) -> subprocess.CompletedProcess[str]:
        env = dict(os.environ)
        for name in ("MLFLOW_TRACKING_USERNAME", "MLFLOW_TRACKING_PASSWORD",
                     "MLFLOW_AUTH_ADMIN_PASSWORD"):  # fmt: skip
            env.pop(name, None)
        env["HOME"] = str(tmp_path)  # no ~/.mlflow/credentials of this machine's user
        if user is not None and password is not None:
            env |= {"MLFLOW_TRACKING_USERNAME": user, "MLFLOW_TRACKING_PASSWORD": password}
        return subprocess.run(run, capture_output=True, text=True, timeout=400, env=env,
                              cwd=ROOT)  # fmt: skip

    for user, password in ((None, None), ("driver", "not-the-password")):
        proc = ccalib(user, password)
        lines = proc.stderr.strip().splitlines()
        assert proc.returncode == 1 and len(lines) == 1, proc.stdout + proc.stderr
        assert lines[0].startswith(f"error: MLflow server {auth_server} refused"), lines
        assert "401" in lines[0] and "MLFLOW_TRACKING_USERNAME" in lines[0]
        assert "Traceback" not in proc.stderr and not ws_root.exists()  # nothing written

    proc = ccalib("driver", passwords["driver"])
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert passwords["driver"] not in proc.stdout + proc.stderr
    monkeypatch.setenv("MLFLOW_TRACKING_USERNAME", "driver")
    monkeypatch.setenv("MLFLOW_TRACKING_PASSWORD", passwords["driver"])
    client = MlflowClient(tracking_uri=auth_server)
    exp = client.get_experiment_by_name("tiny-mlflow-auth")
    assert exp is not None
    kinds = sorted(r.data.tags["ccalib.kind"] for r in client.search_runs([exp.experiment_id]))
    assert kinds == ["calibrate", "evaluate", "evaluate", "report", "train"]

    # another user sees nothing of it (no default permission) until an admin grants READ
    monkeypatch.setenv("MLFLOW_TRACKING_USERNAME", "reader")
    monkeypatch.setenv("MLFLOW_TRACKING_PASSWORD", passwords["reader"])
    with pytest.raises(MlflowException) as refused:
        client.get_experiment(exp.experiment_id)
    assert refused.value.error_code == "PERMISSION_DENIED"
    monkeypatch.setenv("MLFLOW_TRACKING_USERNAME", "admin")
    monkeypatch.setenv("MLFLOW_TRACKING_PASSWORD", ADMIN_PASSWORD)
    admin.grant_user_permission("reader", "experiment", exp.experiment_id, "READ")
    monkeypatch.setenv("MLFLOW_TRACKING_USERNAME", "reader")
    monkeypatch.setenv("MLFLOW_TRACKING_PASSWORD", passwords["reader"])
    assert client.get_experiment(exp.experiment_id).name == "tiny-mlflow-auth"
