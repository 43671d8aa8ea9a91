"""Fixtures shared by every test: a Ray temp dir of each test's own (autouse), and the
``integration`` marker's longer timeout; and the library tests' fixtures."""

from __future__ import annotations

import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path

import pytest

from ccalib.envs import sim_lunarlander

# the per-test timeout (pyproject.toml, [tool.pytest.ini_options] timeout) is for unit
# tests; a test marked `integration` (it starts Ray, servers or experiments) gets this one
INTEGRATION_TIMEOUT_S = 900
# set in a Ray job's driver, or by a user's shell: each would point a test's Ray elsewhere
RAY_ENV = ("RAY_ADDRESS", "RAY_JOB_CONFIG_JSON_ENV_VAR", "RAY_API_SERVER_ADDRESS")


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """A test that uses the session's Ray (``ray_local``, directly or through a fixture such
    as ``tiny_run``) is an integration test; every integration test without a timeout of its
    own gets INTEGRATION_TIMEOUT_S.

    Under pytest-xdist (``make test`` runs ``-n 2 --dist loadgroup``) a session or module
    fixture is made once per worker that runs a test needing it: so an integration module's
    tests run together on one worker (its server, cluster or experiment is made once), the
    modules that read the session's tiny experiment on the same worker (it is run once), and
    these groups are handed out first, the tiny experiment's first (the longest work first
    keeps the last worker's tail short); every other test goes to whichever worker is free."""
    reads_tiny = {_module(item) for item in items if "tiny_run" in _fixtures(item)}
    for item in items:
        if "ray_local" in _fixtures(item):
            item.add_marker(pytest.mark.integration)
        if item.get_closest_marker("integration"):
            if not item.get_closest_marker("timeout"):
                item.add_marker(pytest.mark.timeout(INTEGRATION_TIMEOUT_S))
            module = _module(item)
            item.add_marker(pytest.mark.xdist_group("tiny_run" if module in reads_tiny else module))
    items.sort(
        key=lambda item: (
            item.get_closest_marker("integration") is None,
            _module(item) not in reads_tiny,
        )
    )


def _fixtures(item: pytest.Item) -> tuple[str, ...]:
    return tuple(getattr(item, "fixturenames", ()))


def _module(item: pytest.Item) -> str:
    return item.nodeid.split("::")[0]


def _short_temp_dir(prefix: str) -> Path:
    """A new folder directly under /tmp: Ray's socket paths under it must stay short (a Unix
    socket path has at most 107 bytes; pytest's tmp_path is too deep)."""
    return Path(tempfile.mkdtemp(prefix=prefix, dir="/tmp"))


@pytest.fixture(scope="session", autouse=True)
def session_ray_tmpdir() -> Iterator[Path]:
    """RAY_TMPDIR for the session's own Ray (``ray_local``, started before any test's
    fixture) and the module-scoped clusters; no RAY_ADDRESS: no Ray outside the tests'."""
    base = _short_temp_dir("ccalib-ray-s-")
    mp = pytest.MonkeyPatch()
    mp.setenv("RAY_TMPDIR", str(base))
    for name in RAY_ENV:
        mp.delenv(name, raising=False)
    try:
        yield base
    finally:
        mp.undo()
        shutil.rmtree(base, ignore_errors=True)


@pytest.fixture(autouse=True)
def ray_tmpdir(monkeypatch: pytest.MonkeyPatch, session_ray_tmpdir: Path) -> Iterator[Path]:
    """A Ray temp dir of the test's own, as RAY_TMPDIR (Ray's documented setting of its
    temp dir, ``$RAY_TMPDIR/ray``; ray.init and ``ray start`` default to it), inherited by
    the ``ccalib`` processes the test starts. So a cluster left running on the machine by
    ``ray start`` (its ``ray_current_cluster`` file in /tmp/ray), or by another test, is
    never found and joined by ``ccalib run`` (service.scheduler.running_local_cluster); a
    test that means to join one names that cluster's temp dir itself."""
    base = _short_temp_dir("ccalib-ray-")
    monkeypatch.setenv("RAY_TMPDIR", str(base))
    for name in RAY_ENV:
        monkeypatch.delenv(name, raising=False)
    try:
        yield base
    finally:
        shutil.rmtree(base, ignore_errors=True)


@pytest.fixture
def vector_envs(monkeypatch: pytest.MonkeyPatch) -> list[sim_lunarlander.LanderPool]:
    """Every pool of sub-envs the LunarLander simulator builds during the test, in order."""
    made: list[sim_lunarlander.LanderPool] = []

    class Recording(sim_lunarlander.LanderPool):
        def __init__(self, *args, **kwargs) -> None:
            super().__init__(*args, **kwargs)
            made.append(self)

    monkeypatch.setattr(sim_lunarlander, "LanderPool", Recording)
    return made
