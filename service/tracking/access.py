"""Access to an MLflow tracking server with users (``mlflow server --app-name basic-auth``).

The MLflow client sends a user's credentials with every request when it finds them: the
variables ``MLFLOW_TRACKING_USERNAME`` and ``MLFLOW_TRACKING_PASSWORD``, else the file
``~/.mlflow/credentials`` (``[mlflow]`` with ``mlflow_tracking_username`` and
``mlflow_tracking_password``). ccalib passes nothing itself and shows no password: a server
that refuses the request (401: no or wrong credentials; 403: the user may not do this) ends
the command with one line naming the server (its URL masked), the user and what to do.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

from service.store.urls import shown_url

REFUSED = {"UNAUTHENTICATED": 401, "PERMISSION_DENIED": 403}
CREDENTIALS = (
    "give an MLflow user's credentials in MLFLOW_TRACKING_USERNAME and "
    "MLFLOW_TRACKING_PASSWORD, or in ~/.mlflow/credentials (mode 0600)"
)


class TrackingAccessError(PermissionError):
    """The MLflow tracking server refused ccalib's request: a one-line message."""


def is_server(uri: str) -> bool:
    return uri.startswith(("http://", "https://"))


def _user() -> str | None:
    from mlflow.utils.credentials import read_mlflow_creds

    return read_mlflow_creds().username or None


def refusal(uri: str, exc: BaseException) -> TrackingAccessError | None:
    """The one-line error for ``exc`` if it is the server refusing ccalib (401 or 403)."""
    from mlflow.exceptions import MlflowException

    if not isinstance(exc, MlflowException) or exc.error_code not in REFUSED:
        return None
    user = _user()
    if exc.error_code == "UNAUTHENTICATED":
        who = f"user {user!r} with the password given" if user else "no user (anonymous)"
        return TrackingAccessError(
            f"MLflow server {shown_url(uri)} refused {who} (401 not authenticated): {CREDENTIALS}"
        )
    return TrackingAccessError(
        f"MLflow server {shown_url(uri)} refused user {user!r} (403 permission denied): the "
        "user may not write this experiment; an admin grants it EDIT or MANAGE on the "
        "experiment, or the experiment is made by this user (docs/deploy.md)"
    )


def check_access(uri: str) -> None:
    """For a tracking server: one authenticated read now, so missing or wrong credentials stop
    the command before anything is written (TrackingAccessError, one line)."""
    if not is_server(uri):
        return
    from mlflow.tracking import MlflowClient

    try:
        MlflowClient(tracking_uri=uri).search_experiments(max_results=1)
    except Exception as exc:  # noqa: BLE001 — only a refusal is ours; the rest surfaces later
        error = refusal(uri, exc)
        if error is not None:
            raise error from None


@contextmanager
def refusals_as_errors(uri: str) -> Iterator[None]:
    """Inside: the server refusing a request (a user without write permission on an
    experiment, a password changed mid-run) becomes a TrackingAccessError."""
    try:
        yield
    except Exception as exc:
        error = refusal(uri, exc) if is_server(uri) else None
        if error is None:
            raise
        raise error from None
