"""Quiet, readable output: third-party warnings and log lines go to the workspace's
log file, never to the terminal; a terminal shows progress bars with an ETA, a pipe plain lines.

The two end-to-end tests run the real ``ccalib run`` of the tiny spec in a fresh ``$HOME``, as
a new user would: Ray then also writes "Generated new authentication token" from its C++
core straight to file descriptor 2, which must land in the log file too.
"""

from __future__ import annotations

import io
import logging
import re
import shlex
import shutil
import subprocess
import sys
import time
import warnings
from pathlib import Path
from types import SimpleNamespace

import pytest
import yaml
from rich.console import Console
from tiny_spec import TINY_SPEC

from service.cli.logs import Messages, routed_output
from service.cli.progress import ProgressDisplay

pytestmark = pytest.mark.integration  # ccalib run in processes of its own (and on a terminal)

ROOT = Path(__file__).resolve().parents[2]
# what third-party output looks like; none of it may reach the terminal
FOREIGN = ("Warning", "warnings.warn", "INFO", "WARNING", "Started a local Ray instance",
           "authentication token", "mlflow.store", "worker.py", "alembic")  # fmt: skip
# every line `ccalib run` prints on a pipe
OWN_LINE = re.compile(
    r"^(Ray: |progress: |tiny: IQM|seeds kept: |ran \d+ jobs|results database: |MLflow store: "
    r"|report: |log: |[┏┃┡│└]|$)"
)


def _spec_file(tmp_path: Path) -> Path:
    path = tmp_path / "tiny.yaml"
    path.write_text(yaml.safe_dump(TINY_SPEC))
    return path


def _log_named_in(text: str) -> Path:
    found = re.findall(r"^log:\s+(\S+\.log)\s*$", text, re.M)
    assert len(found) == 1, text
    return Path(found[0])


def _assert_third_party_logged(log: Path, ws: Path) -> None:
    assert log.parent == ws / "logs" and log.is_file()
    text = log.read_text()
    assert "Started a local Ray instance" in text  # Ray's Python logger
    assert "Generated new authentication token" in text  # Ray's C++ core, on fd 2
    assert "mlflow" in text  # MLflow's logger (creating the tracking store's tables)


# ---- the routing itself (fast) ----

PROBE = """
import logging, os, subprocess, sys, warnings
from pathlib import Path
from rich.console import Console
from service.cli.logs import Messages, routed_output
out, err = Console(), Console(stderr=True)
with routed_output(Path(sys.argv[1]), (out, err)) as log:
    out.print("own stdout line")
    err.print("own stderr line")
    print("third-party print")
    sys.stderr.write("third-party stderr\\n")
    os.write(1, b"raw fd 1\\n")
    os.write(2, b"raw fd 2\\n")
    warnings.warn("probe warning", UserWarning)
    logging.getLogger("ray").info("ray info line")
    logging.getLogger("ccalib.probe").warning("own warning")
    subprocess.run(["sh", "-c", "echo child stdout; echo child stderr >&2"], check=True)
print(f"after: {log}")
try:
    with routed_output(Path(sys.argv[1]), (out, err)):
        raise RuntimeError("boom")
except RuntimeError:
    print("the terminal is back after an error", file=sys.stderr)
"""


def test_a_cli_process_keeps_only_its_own_lines_on_the_terminal(tmp_path: Path) -> None:
    proc = subprocess.run(
        [sys.executable, "-c", PROBE, str(tmp_path / "logs")],
        cwd=ROOT, capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    # the probe routes twice: the first log (names sort by time) is the one it printed
    log = min((tmp_path / "logs").glob("ccalib-*.log"))
    assert proc.stdout == f"own stdout line\nafter: {log}\n"
    assert proc.stderr == (
        f"own stderr line\nwarning: own warning\nlog: {log}\nthe terminal is back after an error\n"
    )
    text = log.read_text()
    for line in ("third-party print", "third-party stderr", "raw fd 1", "raw fd 2",
                 "UserWarning: probe warning", "INFO ray: ray info line",
                 "WARNING ccalib.probe: own warning", "child stdout", "child stderr",
                 "stopped on an error", "RuntimeError: boom"):  # fmt: skip
        assert line in text, text


def test_in_process_records_and_warnings_go_to_the_file_and_everything_is_put_back(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    root = logging.getLogger()
    before = (root.level, root.handlers[:], warnings.showwarning)
    err = Console(stderr=True, file=None)
    with routed_output(tmp_path / "logs", (err,)) as log:
        warnings.warn("in-process warning", UserWarning, stacklevel=1)
        logging.getLogger("mlflow.probe").info("mlflow info line")
        logging.getLogger("sqlalchemy.engine").info("SELECT 1")  # kept out: WARNING and up
    assert (root.level, root.handlers, warnings.showwarning) == before
    text = log.read_text()
    assert "in-process warning" in text and "mlflow info line" in text
    assert "SELECT 1" not in text
    assert "in-process warning" not in capsys.readouterr().err


def test_invalid_input_discards_the_log_file(tmp_path: Path) -> None:
    folder = tmp_path / "logs"
    with pytest.raises(KeyError), routed_output(folder, discard_on=(KeyError,)):
        raise KeyError("bad input")
    assert not folder.exists()
    with pytest.raises(ValueError), routed_output(folder, discard_on=(KeyError,)):
        raise ValueError("a runtime failure")
    assert "a runtime failure" in next(folder.glob("ccalib-*.log")).read_text()


def _summary(counts: dict[tuple[str, str], int]) -> SimpleNamespace:
    return SimpleNamespace(counts=counts)


def test_progress_on_a_terminal_shows_bars_per_kind_and_an_eta() -> None:
    buf = io.StringIO()
    console = Console(file=buf, force_terminal=True, width=120, color_system=None)
    counts = {("train", "running"): 2, ("calibrate", "pending"): 4, ("evaluate", "pending"): 6}
    errors = io.StringIO()
    messages = Messages(Console(file=errors))
    logging.getLogger("ccalib").addHandler(messages)
    try:
        with ProgressDisplay(console) as display:
            display.update(_summary(counts), {"train": 2})
            logging.getLogger("ccalib.probe").warning("a job was lost")  # above the bars
            counts = {**counts, ("train", "running"): 0, ("train", "done"): 2,
                  ("calibrate", "pending"): 2, ("calibrate", "running"): 1,
                      ("calibrate", "failed"): 1}  # fmt: skip
            display.update(_summary(counts), {"calibrate": 1})
            display.progress.refresh()  # type: ignore[union-attr]
            shown = buf.getvalue()
    finally:
        logging.getLogger("ccalib").removeHandler(messages)
    assert "warning: a job was lost" in shown and errors.getvalue() == ""
    assert messages.console.file is errors  # given back when the bars are gone
    assert "━" in shown and "all jobs" in shown
    assert re.search(r"train\s+━+\s+2/2 done", shown), shown
    assert "calibrate" in shown and "1 failed" in shown and "1 running" in shown
    assert re.search(r"\d:\d\d:\d\d elapsed, ETA \d:\d\d:\d\d", shown), shown


def test_progress_elsewhere_prints_one_plain_line_per_finished_job() -> None:
    buf = io.StringIO()
    console = Console(file=buf, width=200)
    with ProgressDisplay(console) as display:
        display.update(_summary({("train", "running"): 2}), {"train": 2})
        display.update(_summary({("train", "running"): 2}), {"train": 2})  # nothing new
        display.update(_summary({("train", "done"): 1, ("train", "running"): 1}), {"train": 1})
    lines = buf.getvalue().splitlines()
    assert lines[0] == "progress: 0 done, 2 to go (train 0/2, calibrate 0/0, evaluate 0/0)"
    assert lines[1].startswith("progress: 1 done, 1 to go (train 1/2,") and "ETA" in lines[1]
    assert len(lines) == 2


# ---- the real `ccalib run`, as a new user ----


def test_ccalib_run_on_a_pipe_prints_only_its_own_lines(tmp_path: Path) -> None:
    (tmp_path / "home").mkdir()
    ws = tmp_path / "ws"
    proc = subprocess.run(
        ["env", f"HOME={tmp_path / 'home'}", sys.executable, "-m", "service.cli", "run",
         str(_spec_file(tmp_path)), "--workspace", str(ws)],
        cwd=ROOT, capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert proc.stderr == ""
    for word in FOREIGN:
        assert word not in proc.stdout, (word, proc.stdout)
    strangers = [line for line in proc.stdout.splitlines() if not OWN_LINE.match(line)]
    assert not strangers, proc.stdout
    assert "progress: 12 done, 0 to go" in proc.stdout
    assert "results database: " in proc.stdout and "report: " in proc.stdout
    _assert_third_party_logged(_log_named_in(proc.stdout), ws)


def _tmux(sock: Path, *args: str) -> str:
    return subprocess.run(
        ["tmux", "-S", str(sock), *args], capture_output=True, text=True, timeout=30, check=True
    ).stdout


@pytest.mark.skipif(shutil.which("tmux") is None, reason="needs tmux for a real terminal")
def test_ccalib_run_on_a_terminal_shows_progress_bars_and_no_third_party_lines(
    tmp_path: Path,
) -> None:
    (tmp_path / "home").mkdir()
    ws, sock = tmp_path / "ws", tmp_path / "tmux.sock"
    # the pane's shell may export the size tmux starts with (80x24) before resizing it: unset
    # COLUMNS / LINES, so that rich asks the terminal
    cmd = shlex.join(["env", "-u", "COLUMNS", "-u", "LINES", f"HOME={tmp_path / 'home'}",
                      sys.executable, "-m", "service.cli", "run", str(_spec_file(tmp_path)),
                      "--workspace", str(ws)])  # fmt: skip
    script = f"cd {shlex.quote(str(ROOT))} && {cmd}; echo CCALIB-EXIT=$?; sleep 300"
    _tmux(sock, "new-session", "-d", "-x", "120", "-y", "40", script)
    frames: list[str] = []
    try:
        deadline = time.monotonic() + 480  # a condition: a quiet machine exits in under a minute
        while time.monotonic() < deadline:
            frames.append(_tmux(sock, "capture-pane", "-p", "-J"))
            if "CCALIB-EXIT=" in frames[-1]:
                break
            time.sleep(0.5)
    finally:
        subprocess.run(["tmux", "-S", str(sock), "kill-server"], capture_output=True, timeout=30)
    final = frames[-1]
    assert "CCALIB-EXIT=0" in final, final
    assert any(re.search(r"all jobs\s+━+.*elapsed, ETA \d:\d\d:\d\d", f) for f in frames), final
    assert re.search(r"evaluate\s+━+\s+6/6 done", final), final
    assert "progress: " not in final  # the bars, not the plain lines
    for word in FOREIGN:
        assert not any(word in f for f in frames), (word, final)
    _assert_third_party_logged(_log_named_in(final), ws)
