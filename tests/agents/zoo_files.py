"""Files of other frameworks, made with their real tools: an rl-zoo3 run trained by its CLI,
and a Hugging Face Hub cache laid out as huggingface_hub lays it out (this machine is
offline, so the tests serve Hub models from such a cache with ``HF_HUB_OFFLINE=1``)."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

COMMIT = "0123456789abcdef0123456789abcdef01234567"  # the cached snapshot's commit id


def train_zoo(folder: Path, algo: str = "dqn") -> Path:
    """``python -m rl_zoo3.train`` with a tiny budget; the run folder it writes."""
    cmd = [sys.executable, "-m", "rl_zoo3.train", "--algo", algo, "--env", "CartPole-v1", "-n", "600",
           "-f", str(folder), "--seed", "0", "--eval-freq", "-1",
           "-params", "learning_starts:100", "train_freq:4", "gradient_steps:1"]  # fmt: skip
    folder.mkdir(parents=True, exist_ok=True)
    env = {"OMP_NUM_THREADS": "1", "PATH": "/usr/bin:/bin", "HOME": str(folder)}
    subprocess.run(cmd, check=True, capture_output=True, timeout=300, env=env, cwd=folder)
    (run,) = sorted((folder / algo).iterdir())
    return run


def hub_cache(cache: Path, repo: str, files: dict[str, Path]) -> Path:
    """A huggingface_hub cache holding ``files`` as the main branch of model ``repo``."""
    root = cache / f"models--{repo.replace('/', '--')}"
    snapshot = root / "snapshots" / COMMIT
    snapshot.mkdir(parents=True)
    (root / "refs").mkdir()
    (root / "refs" / "main").write_text(COMMIT)
    for name, src in files.items():
        shutil.copy(src, snapshot / name)
    return cache
