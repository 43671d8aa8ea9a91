"""Third-party output of a run goes to a log file in the workspace, never to the terminal.

``ccalib run`` / ``resume`` / ``sweep`` wrap their work in :func:`routed_output`. Inside it:

- Python warnings (``logging.captureWarnings``) and every log record (ray, mlflow, alembic,
  sqlalchemy, urllib3, ccalib's own ...) go to ``<workspace>/logs/ccalib-<time>-<pid>.log``;
  the stream handlers Ray and MLflow attach to their loggers are set aside meanwhile;
- in a CLI process (``sys.stdout`` / ``sys.stderr`` are file descriptors 1 and 2), fds 1 and 2
  themselves point at that file, so whatever writes to them directly lands there too: Ray's
  C++ core (e.g. "Generated new authentication token"), ``print`` in a library, Ray's
  processes started from here (they inherit the fds). ccalib's own consoles are pointed at
  the original stdout / stderr, so only ccalib's lines reach the terminal;
- ccalib's own warnings and errors (logger ``ccalib``) are printed on stderr as well
  (:class:`Messages`);
- a Ray started inside is shut down inside, so its teardown output lands in the file too.

Everything is put back on exit (in-process callers, e.g. tests, get their streams back).
"""

from __future__ import annotations

import logging
import os
import sys
import time
import warnings
from collections.abc import Iterator, Sequence
from contextlib import ExitStack, contextmanager, suppress
from pathlib import Path
from typing import IO, Any

from rich.console import Console

FORMAT = "%(asctime)s %(levelname)s %(name)s: %(message)s"
KEEP_LOGS = 20  # a workspace keeps the newest log files only
# loggers whose own stream handlers are set aside: their records reach the file via the root
TAKEN_OVER = ("ray", "mlflow", "alembic", "sqlalchemy", "urllib3", "huey", "filelock", "git")
# loggers kept at WARNING in the file (at INFO they log every SQL statement or HTTP request)
QUIET = ("alembic", "sqlalchemy", "urllib3", "matplotlib", "PIL", "asyncio", "filelock", "git")
OWN = "ccalib"


class Messages(logging.Handler):
    """ccalib's own warnings and errors, printed on a console (stderr; a live progress
    display points it at its own console for as long as it is shown)."""

    def __init__(self, console: Console, level: int = logging.WARNING) -> None:
        super().__init__(level)
        self.console = console

    def emit(self, record: logging.LogRecord) -> None:
        try:
            text = f"{record.levelname.lower()}: {record.getMessage()}"
            self.console.print(text, markup=False, highlight=False, soft_wrap=True)
        except Exception:  # noqa: BLE001 — a logging handler never raises
            self.handleError(record)


def new_log_path(folder: Path) -> Path:
    """A fresh log file name in ``folder``: ``ccalib-<YYYYmmdd-HHMMSS>-<pid>.log``."""
    return folder / f"ccalib-{time.strftime('%Y%m%d-%H%M%S')}-{os.getpid()}.log"


def prune_logs(folder: Path, keep: int = KEEP_LOGS) -> None:
    """Delete all but the ``keep`` newest ``ccalib-*.log`` files of ``folder``."""
    logs = sorted(folder.glob("ccalib-*.log"), key=lambda p: p.stat().st_mtime, reverse=True)
    for old in logs[keep:]:
        old.unlink(missing_ok=True)


@contextmanager
def routed_output(
    folder: Path,
    consoles: Sequence[Console] = (),
    discard_on: tuple[type[BaseException], ...] = (),
) -> Iterator[Path]:
    """Route third-party output to a new log file in ``folder`` (see the module docstring);
    ``consoles`` (ccalib's stdout and stderr consoles) keep writing to the terminal, and the
    first one with ``stderr=True`` prints ccalib's own warnings and errors. Yields the log
    file's path (named on stderr too if an error ends the block); an exception of a
    ``discard_on`` type (invalid input: nothing is written) deletes it again."""
    made = [p for p in (folder, *folder.parents) if not p.exists()]  # deepest first
    folder.mkdir(parents=True, exist_ok=True)
    prune_logs(folder, KEEP_LOGS - 1)
    path = new_log_path(folder)
    ray_was_up = _ray_running()
    try:
        with ExitStack() as stack:
            stack.enter_context(_logging_to(path))
            stack.enter_context(_fds_to(path, consoles))
            err = next((c for c in consoles if c.stderr), None)
            if err is not None:
                stack.enter_context(_own_messages(err))
            try:
                yield path
            except Exception as exc:
                logging.getLogger(OWN).info("stopped on an error", exc_info=True)
                if err is not None and not isinstance(exc, discard_on):
                    err.print(f"log: {path}", markup=False, highlight=False, soft_wrap=True)
                raise
            finally:
                if not ray_was_up and _ray_running():
                    sys.modules["ray"].shutdown()
    except discard_on:
        path.unlink(missing_ok=True)
        for made_here in made:  # the folders made for the log (the workspace too), if empty
            if any(made_here.iterdir()):
                break
            made_here.rmdir()
        raise


def _ray_running() -> bool:
    ray = sys.modules.get("ray")
    return bool(ray is not None and ray.is_initialized())


@contextmanager
def _logging_to(path: Path) -> Iterator[None]:
    """Every log record (INFO and up) and Python warning to ``path``, for the block."""
    handler = logging.FileHandler(path, encoding="utf-8")
    handler.setFormatter(logging.Formatter(FORMAT))
    root = logging.getLogger()
    saved: list[tuple[logging.Logger, list[logging.Handler], bool, int]] = []
    for name in dict.fromkeys(TAKEN_OVER + QUIET):
        logger = logging.getLogger(name)
        saved.append((logger, logger.handlers[:], logger.propagate, logger.level))
        if name in TAKEN_OVER:
            logger.handlers = [h for h in logger.handlers if isinstance(h, logging.FileHandler)]
            logger.propagate = True
        if name in QUIET and logger.level < logging.WARNING:
            logger.setLevel(logging.WARNING)
    root_level = root.level
    root.addHandler(handler)
    root.setLevel(min(root_level or logging.INFO, logging.INFO))
    # MLflow imported from here on leaves its loggers to the root (it reads this at import)
    env_set = "mlflow" not in sys.modules and "MLFLOW_CONFIGURE_LOGGING" not in os.environ
    if env_set:
        os.environ["MLFLOW_CONFIGURE_LOGGING"] = "false"
    capturing = warnings.showwarning is getattr(logging, "_showwarning", None)
    logging.captureWarnings(True)
    try:
        yield
    finally:
        if not capturing:
            logging.captureWarnings(False)
        if env_set:
            os.environ.pop("MLFLOW_CONFIGURE_LOGGING", None)
        root.removeHandler(handler)
        root.setLevel(root_level)
        for logger, handlers, propagate, level in saved:
            logger.handlers, logger.propagate = handlers, propagate
            logger.setLevel(level)
        handler.close()


@contextmanager
def _own_messages(console: Console) -> Iterator[None]:
    """ccalib's own warnings and errors on ``console`` too, for the block."""
    handler = Messages(console)
    logging.getLogger(OWN).addHandler(handler)
    try:
        yield
    finally:
        logging.getLogger(OWN).removeHandler(handler)


def _std_fds() -> bool:
    """Whether sys.stdout and sys.stderr write to fds 1 and 2 (a CLI process, not a test's
    captured streams)."""
    try:
        return sys.stdout.fileno() == 1 and sys.stderr.fileno() == 2
    except (AttributeError, ValueError, OSError):
        return False


@contextmanager
def _fds_to(path: Path, consoles: Sequence[Console]) -> Iterator[None]:
    """Fds 1 and 2 to ``path`` for the block (in a CLI process only); ``consoles`` write to
    the original stdout / stderr meanwhile."""
    if not _std_fds():
        yield
        return
    for stream in (sys.stdout, sys.stderr):
        stream.flush()
    saved = {fd: os.dup(fd) for fd in (1, 2)}
    terminals: dict[int, IO[str]] = {
        fd: open(  # noqa: SIM115 — closed in the finally below
            saved[fd], "w", buffering=1, encoding=stream.encoding or "utf-8",
            errors="replace", closefd=False,
        )
        for fd, stream in ((1, sys.stdout), (2, sys.stderr))
    }  # fmt: skip
    before: list[tuple[Console, Any]] = [(c, getattr(c, "_file", None)) for c in consoles]
    for console in consoles:
        console.file = terminals[2 if console.stderr else 1]
    log_fd = os.open(path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
    os.dup2(log_fd, 1)
    os.dup2(log_fd, 2)
    os.close(log_fd)
    try:
        yield
    finally:
        for stream in (sys.stdout, sys.stderr, *terminals.values()):
            with suppress(OSError, ValueError):
                stream.flush()
        for fd, copy in saved.items():
            os.dup2(copy, fd)
        for console, file in before:
            console.file = file  # None: the console follows sys.stdout / sys.stderr again
        for fd, stream in terminals.items():
            stream.close()
            os.close(saved[fd])
