"""Processes the tests start: their own Ray clusters' processes, found by parentage (never by
name alone), and MLflow servers on loopback; :func:`wait_until`, the one way a test waits for
something to happen (a condition polled against a deadline, never a fixed sleep)."""

from __future__ import annotations

import contextlib
import os
import signal
import socket
import subprocess
import time
import urllib.request
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import TypeVar

T = TypeVar("T")


def wait_until(
    condition: Callable[[], T],
    timeout: float,
    what: str | Callable[[], str],
    interval: float = 0.05,
) -> T:
    """Poll ``condition`` until it returns something truthy, and return that; fail the test
    (AssertionError naming ``what``, or what ``what()`` says at that moment, e.g. a log's tail)
    once ``timeout`` seconds pass. ``condition`` may itself assert, e.g. that a process it
    waits on is still alive."""
    deadline = time.monotonic() + timeout
    while True:
        got = condition()
        if got:
            return got
        if time.monotonic() > deadline:
            said = what() if callable(what) else what
            raise AssertionError(f"not within {timeout:g} s: {said}")
        time.sleep(interval)


def descendants(pid: int) -> list[int]:
    """Every live descendant of ``pid`` (children first), read from /proc."""
    children: dict[int, list[int]] = {}
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                with open(f"/proc/{entry}/stat") as f:
                    ppid = int(f.read().rsplit(")", 1)[1].split()[1])
            except OSError:
                continue
            children.setdefault(ppid, []).append(int(entry))
    out, frontier = [], [pid]
    while frontier:
        frontier = [c for p in frontier for c in children.get(p, [])]
        out += frontier
    return out


def cmdline(pid: int) -> str:
    try:
        with open(f"/proc/{pid}/cmdline", "rb") as f:
            return f.read().replace(b"\0", b" ").decode(errors="replace")
    except OSError:
        return ""


def tasks_under(pid: int, prefix: str) -> list[int]:
    """Descendants of ``pid`` whose title starts with ``prefix`` (Ray names a worker process
    after the task it runs, e.g. ``ray::run_train``)."""
    return [p for p in descendants(pid) if cmdline(p).startswith(prefix)]


def free_port() -> int:
    """A TCP port free on 127.0.0.1 right now (nothing stops another process from taking it
    before the caller binds it: callers that start a server retry with another port when it
    reports the address in use, see :func:`mlflow_http`, ``PgServer.start``)."""
    return free_ports(1)[0]


def free_ports(n: int) -> list[int]:
    """``n`` distinct TCP ports free on 127.0.0.1 right now: all bound at once, so no two are
    the same port (one probe after another may hand out a port twice)."""
    with contextlib.ExitStack() as stack:
        socks = [stack.enter_context(socket.socket()) for _ in range(n)]
        for s in socks:
            s.bind(("127.0.0.1", 0))
        return [s.getsockname()[1] for s in socks]


def port_refuses(port: int, host: str = "127.0.0.1") -> bool:
    """Whether nothing accepts TCP connections on ``host:port`` now."""
    with socket.socket() as s:
        s.settimeout(2)
        return s.connect_ex((host, port)) != 0


ADDRESS_IN_USE = ("Address already in use", "address already in use", "Errno 98")


@contextlib.contextmanager
def mlflow_http(
    cmd_for: Callable[[int], list[str]], log: Path, timeout: float = 180, attempts: int = 3
) -> Iterator[str]:
    """Start an MLflow server or UI (``cmd_for(port)``, listening on 127.0.0.1:``port``, a
    free port) in a process group of its own, yield its base URL once ``/health`` answers
    (~15 s; more on a loaded machine), and always stop the whole group. When the server
    exits saying its port was taken meanwhile, it is started again on another port (up to
    ``attempts`` times). RuntimeError if it exits otherwise or stays silent. The server runs
    without MLflow's server jobs, as docs/deploy.md deploys it (ccalib uses none)."""
    from service.cli.app import JOB_EXECUTION

    env = {**os.environ, JOB_EXECUTION: "false"}
    for attempt in range(1, attempts + 1):
        port = free_port()
        cmd = cmd_for(port)
        with log.open("wb") as out:
            server = subprocess.Popen(
                cmd,
                stdout=out,
                stderr=subprocess.STDOUT,
                cwd=log.parent,
                env=env,
                start_new_session=True,
            )
        base = f"http://127.0.0.1:{port}"
        try:
            if _serves(base, server, timeout):
                yield base
                return
            said = log.read_text(errors="replace")
            if attempt == attempts or not any(m in said for m in ADDRESS_IN_USE):
                raise RuntimeError(f"{cmd[:3]} did not come up:\n{said[-3000:]}")
        finally:
            _stop_group(server)


def _serves(base: str, server: subprocess.Popen, timeout: float) -> bool:
    """Whether ``base``/health answers 200 before ``server`` exits or ``timeout`` passes."""
    deadline = time.monotonic() + timeout
    while server.poll() is None and time.monotonic() < deadline:
        try:
            with urllib.request.urlopen(f"{base}/health", timeout=2) as r:
                if r.status == 200:
                    return True
        except OSError:
            pass
        time.sleep(0.5)
    return False


def _stop_group(server: subprocess.Popen) -> None:
    with contextlib.suppress(ProcessLookupError):
        os.killpg(server.pid, signal.SIGTERM)
    try:
        server.wait(timeout=30)
    except subprocess.TimeoutExpired:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(server.pid, signal.SIGKILL)
        server.wait(timeout=30)
