"""Ray's token authentication as ccalib meets it: which token this machine holds, one-line
messages when a cluster refuses it, and the warning when Ray runs without it.

Ray (2.61) authenticates every gRPC call (GCS, raylets, workers) and every HTTP request to the
dashboard and Jobs API with one shared token, in its default mode ``RAY_AUTH_MODE=token``;
``RAY_AUTH_MODE=disabled`` turns it off. A client reads the token from, in this order, the
variable ``RAY_AUTH_TOKEN``, the file ``RAY_AUTH_TOKEN_PATH`` names, ``~/.ray/auth_token``
(``ray get-auth-token`` prints it; ``ray get-auth-token --generate`` creates one). ccalib never
reads, prints or stores the token: Ray's client sends it, ccalib only names where it came from.
"""

from __future__ import annotations

import os
import stat
from pathlib import Path

TOKEN_DOC = "docs/security.md#ray-token-authentication"
COPY_TOKEN = (
    "copy the cluster's token (`ray get-auth-token` on its head node) to ~/.ray/auth_token "
    "(mode 0600) on this machine, or to a file RAY_AUTH_TOKEN_PATH names"
)


class RayAuthError(ConnectionError):
    """A Ray cluster (or its Jobs API) refused this client, or the client has no token: the
    message is one line saying which and what to do."""


def token_auth_enabled() -> bool:
    """Whether this process's Ray uses token authentication (``RAY_AUTH_MODE``, read by Ray
    once per process; unset means ``token``)."""
    from ray._raylet import AuthenticationMode, get_authentication_mode

    return bool(get_authentication_mode() == AuthenticationMode.TOKEN)


def token_source() -> str:
    """Where Ray's client takes this machine's token from (no token value, only its source)."""
    if os.environ.get("RAY_AUTH_TOKEN"):
        return "the variable RAY_AUTH_TOKEN"
    if os.environ.get("RAY_AUTH_TOKEN_PATH"):
        return f"RAY_AUTH_TOKEN_PATH={os.environ['RAY_AUTH_TOKEN_PATH']}"
    return str(Path.home() / ".ray" / "auth_token")


def _token_file() -> Path | None:
    if os.environ.get("RAY_AUTH_TOKEN"):
        return None
    return Path(os.environ.get("RAY_AUTH_TOKEN_PATH") or Path.home() / ".ray" / "auth_token")


def has_token() -> bool:
    """Whether Ray finds a token on this machine (any of its three sources)."""
    from ray._raylet import AuthenticationTokenLoader

    loader = AuthenticationTokenLoader.instance()
    try:
        return bool(loader.has_token(ignore_auth_mode=True))
    except Exception:  # noqa: BLE001 — e.g. RAY_AUTH_TOKEN_PATH names a file that cannot be read
        return False


def check_client_token(target: str) -> None:
    """Before joining or submitting to ``target``: with token authentication on, a token must
    be there (RayAuthError otherwise, one line)."""
    if token_auth_enabled() and not has_token():
        raise RayAuthError(
            f"Ray cluster {target}: no Ray authentication token on this machine "
            f"({token_source()}, RAY_AUTH_TOKEN or RAY_AUTH_TOKEN_PATH): {COPY_TOKEN}"
        )


def refused(target: str, exc: BaseException) -> RayAuthError:
    """One line for Ray's ``AuthenticationError`` ``exc`` from ``target``: the token missing,
    wrong, or sent to a cluster without token authentication."""
    text = " ".join(str(exc).split())
    if not token_auth_enabled():
        return RayAuthError(
            f"Ray cluster {target} refused this client: it uses token authentication and this "
            f"machine has RAY_AUTH_MODE=disabled; unset RAY_AUTH_MODE and {COPY_TOKEN}"
        )
    if not has_token():
        return RayAuthError(
            f"Ray cluster {target}: no Ray authentication token on this machine "
            f"({token_source()}): {COPY_TOKEN}"
        )
    if "cluster has token authentication disabled" in text:  # a 401 although a token was sent
        return RayAuthError(
            f"Ray cluster {target} refused the token: it runs without token authentication "
            "(RAY_AUTH_MODE=disabled), so anyone who can reach it can run code on it; start "
            "it with token authentication, or set RAY_AUTH_MODE=disabled here to join it anyway"
        )
    return RayAuthError(
        f"Ray cluster {target} refused this machine's authentication token "
        f"({token_source()}): it is not the cluster's; {COPY_TOKEN}"
    )


def is_auth_error(exc: BaseException) -> bool:
    from ray.exceptions import AuthenticationError

    return isinstance(exc, AuthenticationError)


def disabled_warning(what: str) -> str | None:
    """ccalib's warning (for stderr, without the ``warning:`` prefix) when this process runs
    Ray without token authentication: ``what`` names the Ray it started or joined (a cluster
    that let a client without token authentication in has none either)."""
    if token_auth_enabled():
        return None
    return (
        f"Ray token authentication is disabled (RAY_AUTH_MODE=disabled) for {what}: anyone "
        "who can reach its ports can run arbitrary code on it; unset RAY_AUTH_MODE (Ray's "
        f"default is token) ({TOKEN_DOC})"
    )


def token_file_warning() -> str | None:
    """ccalib's warning when the token file Ray reads can be read by other users."""
    path = _token_file()
    if path is None or not token_auth_enabled():
        return None
    try:
        mode = path.stat().st_mode
    except OSError:
        return None
    if not mode & (stat.S_IRWXG | stat.S_IRWXO):
        return None
    return (
        f"the Ray authentication token file {path} can be read by other users (mode "
        f"{stat.S_IMODE(mode):04o}): whoever reads it can run code on the cluster; chmod 600 "
        f"{path} and rotate the token ({TOKEN_DOC})"
    )
