"""docs/own-agent.md's examples, run as a user copies them: every ``bash`` block in page
order, in one fresh folder, with the venv at ``.venv``. The Hub example reads a Hugging Face
cache laid out from the page's own rl-zoo3 run (this machine is offline), with
``HF_HUB_OFFLINE=1``: the cache-only path the page describes."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
from zoo_files import hub_cache

ROOT = Path(__file__).resolve().parents[2]
PAGE = ROOT / "docs" / "own-agent.md"
_BLOCK = re.compile(r"^```bash\n(.*?)^```", re.DOTALL | re.MULTILINE)

pytestmark = [pytest.mark.slow, pytest.mark.integration]


def blocks() -> list[str]:
    return _BLOCK.findall(PAGE.read_text())


def test_the_page_has_an_example_per_source() -> None:
    text = "\n".join(blocks())
    for needle in ("calibrate my-dqn.zip", "calibrate my-qrdqn.zip", "calibrate logs/dqn/",
                   "calibrate hub:sb3/", "--factory my_q:make_q", "ccalib run my-agents.yaml"):  # fmt: skip
        assert needle in text, needle


def test_every_example_runs_as_written(tmp_path: Path) -> None:
    (tmp_path / ".venv").symlink_to(Path(sys.executable).parents[1])
    env = {**os.environ, "OMP_NUM_THREADS": "1", "HF_HUB_CACHE": str(tmp_path / "hf"),
           "HF_HUB_OFFLINE": "1"}  # fmt: skip
    env.pop("PYTHONPATH", None)
    for block in blocks():
        if "hub:sb3/dqn-CartPole-v1" in block:  # the page's rl-zoo3 run, as the Hub serves it
            run = tmp_path / "logs" / "dqn" / "CartPole-v1_1"
            hub_cache(tmp_path / "hf", "sb3/dqn-CartPole-v1", {
                "dqn-CartPole-v1.zip": run / "CartPole-v1.zip",
                "config.yml": run / "CartPole-v1" / "config.yml",
                "args.yml": run / "CartPole-v1" / "args.yml",
            })  # fmt: skip
        done = subprocess.run(["bash", "-euo", "pipefail", "-c", block], cwd=tmp_path, env=env,
                              capture_output=True, text=True, timeout=600)  # fmt: skip
        assert done.returncode == 0, (
            f"{block}\n--- stdout\n{done.stdout}\n--- stderr\n{done.stderr}"
        )
    for out in ("my-calibrated", "qrdqn-calibrated", "zoo-calibrated", "hub-calibrated",
                "torch-calibrated"):  # fmt: skip
        summary = json.loads((tmp_path / out / "summary.json").read_text())
        assert 0.0 <= summary["coverage"] <= 1.0 and (tmp_path / out / "policy").is_dir()
    zoo = json.loads((tmp_path / "zoo-calibrated" / "summary.json").read_text())
    hub = json.loads((tmp_path / "hub-calibrated" / "summary.json").read_text())
    assert zoo["model_sha256"] == hub["model_sha256"]  # one zip, one agent, from either source
