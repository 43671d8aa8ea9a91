"""Portable determinism and the recorded environment (ccalib.agents.determinism, .environment).

The kernel test trains one tiny agent in fresh processes under several CPU-kernel settings
(``ATEN_CPU_CAPABILITY`` unset / ``avx2`` / ``default``, ``MKL_CBWR``) and compares the trained
Q-network's weights bitwise: with ``determinism: portable`` they must be equal whatever the
setting; with ``machine`` they follow the setting (printed, not asserted: it depends on the CPU).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from ccalib.agents.determinism import (
    PORTABLE_ENV,
    check_determinism,
    is_portable_process,
    run_portable,
)
from ccalib.agents.environment import ENVIRONMENT_FIELDS, environment, environment_label

ROOT = Path(__file__).resolve().parents[2]
KERNEL_VARS = ("ATEN_CPU_CAPABILITY", "MKL_CBWR", *PORTABLE_ENV)
# ambient settings a worker may start with: the CPU's best kernels, AVX2, generic ATen + AVX2 MKL
SETTINGS: dict[str, dict[str, str]] = {
    "unset": {},
    "avx2": {"ATEN_CPU_CAPABILITY": "avx2"},
    "default+mkl-avx2": {"ATEN_CPU_CAPABILITY": "default", "MKL_CBWR": "AVX2"},
}

# one tiny train job (a few hundred steps, a 32x32 net) run through workers.tasks.run_train
_SCRIPT = """
import hashlib, json, sys
from ccalib.agents import TrainedAgent, resolve_hparams
from workers.tasks import run_train

hp = resolve_hparams("CartPole-v1", "dqn", overrides={
    "total_timesteps": 400, "learning_starts": 100, "train_freq": 16, "gradient_steps": 8,
    "batch_size": 32, "net_arch": [32, 32]})
out = []
for mode in sys.argv[1:]:
    payload = {"env": "CartPole-v1", "physics": "consistent", "algo": "dqn", "seed": 3,
               "hparams": hp, "nominal_episodes": 2, "determinism": mode}
    result = run_train(payload)
    agent = TrainedAgent.from_bytes(result["model"], "CartPole-v1", "dqn")
    h = hashlib.sha256()
    for name, tensor in sorted(agent.model.policy.state_dict().items()):
        h.update(name.encode() + tensor.numpy().tobytes())
    out.append({"mode": mode, "weights": h.hexdigest(), "nominal_return": result["nominal_return"],
                "environment": result["environment"]})
print(json.dumps(out))
"""


def _train_under(setting: dict[str, str], *modes: str) -> list[dict]:
    """Run the tiny train job(s) in a fresh process whose kernel variables are ``setting``."""
    env = {k: v for k, v in os.environ.items() if k not in KERNEL_VARS}
    env.update(setting)
    proc = subprocess.run(
        [sys.executable, "-c", _SCRIPT, *modes],
        env=env, cwd=ROOT, capture_output=True, text=True, timeout=600, check=False,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-3000:]
    return json.loads(proc.stdout.strip().splitlines()[-1])


def test_portable_training_is_bitwise_equal_under_every_kernel_setting() -> None:
    # "machine" twice in one process: the same setting gives the same weights
    runs = {name: _train_under(setting, "machine", "machine", "portable")
            for name, setting in SETTINGS.items()}  # fmt: skip
    machine = {n: (r[0]["environment"]["torch_cpu_capability"], r[0]["weights"][:12])
               for n, r in runs.items()}  # fmt: skip
    print("machine determinism (setting: capability, weights):", machine)
    for first, second, _ in runs.values():
        assert first["weights"] == second["weights"]
    portable = {n: r[2] for n, r in runs.items()}
    assert len({r["weights"] for r in portable.values()}) == 1, portable
    assert len({r["nominal_return"] for r in portable.values()}) == 1
    for r in portable.values():  # the portable child reports the kernels it really used
        assert r["environment"]["torch_cpu_capability"] == "DEFAULT"
        assert r["environment"]["mkl_cbwr"] == "COMPATIBLE"
        assert r["environment"]["torch_threads"] == "1"


def test_environment_has_every_field_as_text() -> None:
    import numpy as np
    import torch

    env = environment()
    assert tuple(env) == ENVIRONMENT_FIELDS
    assert all(isinstance(v, str) for v in env.values())
    assert env["torch"] == torch.__version__ and env["numpy"] == np.__version__
    assert env["torch_cpu_capability"] == torch.backends.cpu.get_cpu_capability()
    assert env["torch_threads"] == str(torch.get_num_threads())
    json.dumps(env)  # a JSON column and MLflow params take it as is


def test_environment_label_names_versions_and_kernels() -> None:
    env = environment()
    label = environment_label(env)
    assert f"torch {env['torch']}" in label and env["torch_cpu_capability"] in label
    assert environment_label(None) == "not recorded"


def test_determinism_modes_are_checked() -> None:
    check_determinism("machine")
    check_determinism("portable")
    with pytest.raises(ValueError, match="allowed: machine, portable"):
        check_determinism("fast")


def test_run_portable_raises_the_childs_exception_and_checks_the_target() -> None:
    assert not is_portable_process() or os.environ.get("ATEN_CPU_CAPABILITY") == "default"
    with pytest.raises(ValueError, match="unknown env|NoSuchEnv"):
        run_portable("ccalib.agents.presets:resolve_hparams", "NoSuchEnv-v0", "dqn")
    with pytest.raises(ValueError, match="package.module:function"):
        run_portable("ccalib.agents.presets")
    assert run_portable("os:getenv", "MKL_CBWR") == "COMPATIBLE"
