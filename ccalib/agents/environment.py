"""The software and CPU a result was computed with: one flat ``{name: text}`` dict per process.

Two agents trained from the same spec and seed are bitwise equal only if the versions below
and the CPU kernels torch and MKL dispatched to agree (docs/architecture.md, README
"Reproducibility across machines"). ``environment()`` records them; it is cheap (no
benchmark, no subprocess) and cached, since none of it changes inside a process.
"""

from __future__ import annotations

import functools
import os
import platform
import re
from importlib import metadata

__all__ = ["ENVIRONMENT_FIELDS", "environment", "environment_label"]

# the fields environment() returns, in the order reports show them
ENVIRONMENT_FIELDS: tuple[str, ...] = (
    "python",
    "torch",
    "stable_baselines3",
    "gymnasium",
    "numpy",
    "torch_cpu_capability",
    "torch_blas",
    "mkl",
    "mkl_cbwr",
    "aten_cpu_capability",
    "torch_threads",
    "numpy_blas",
    "system",
    "machine",
    "processor",
)


def _version(dist: str) -> str:
    try:
        return metadata.version(dist)
    except metadata.PackageNotFoundError:
        return "absent"


def _torch_build(config: str) -> tuple[str, str]:
    """(BLAS backend, MKL version) from ``torch.__config__.show()``'s text; "" if not named."""
    blas = re.search(r"BLAS_INFO=([^,\s]+)", config)
    mkl = re.search(r"Math Kernel Library Version ([^\s-]+)", config)
    return (blas.group(1) if blas else ""), (mkl.group(1) if mkl else "")


def _numpy_blas() -> str:
    """numpy's BLAS as "name version" (numpy >= 2's build configuration), or ""."""
    import numpy as np

    try:
        blas = np.show_config(mode="dicts")["Build Dependencies"]["blas"]  # type: ignore[index]
    except (TypeError, KeyError, AttributeError):
        return ""
    return f"{blas.get('name', '')} {blas.get('version', '')}".strip()


def _processor() -> str:
    """The CPU model: ``platform.processor()``, else /proc/cpuinfo's "model name" (Linux)."""
    name = platform.processor()
    if name and name != platform.machine():
        return name
    try:
        with open("/proc/cpuinfo", encoding="utf-8", errors="replace") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return name


def environment() -> dict[str, str]:
    """This process's library versions, torch CPU capability and BLAS, and the CPU.

    ``torch_cpu_capability`` is the ATen kernel set in use (``DEFAULT``, ``AVX2``,
    ``AVX512``); ``mkl_cbwr`` and ``aten_cpu_capability`` are the environment variables that
    chose the MKL branch and the ATen kernels ("unset" when not set); ``torch_threads`` is
    torch's intra-op thread count now.
    """
    import torch

    return {**_static(), "torch_threads": str(torch.get_num_threads())}


@functools.cache
def _static() -> dict[str, str]:
    """Everything of :func:`environment` fixed for the process's lifetime."""
    import torch

    blas, mkl = _torch_build(torch.__config__.show())
    env = {
        "python": platform.python_version(),
        "torch": torch.__version__,
        "stable_baselines3": _version("stable-baselines3"),
        "gymnasium": _version("gymnasium"),
        "numpy": _version("numpy"),
        "torch_cpu_capability": torch.backends.cpu.get_cpu_capability(),
        "torch_blas": blas,
        "mkl": mkl if torch.backends.mkl.is_available() else "",
        "mkl_cbwr": os.environ.get("MKL_CBWR", "unset"),
        "aten_cpu_capability": os.environ.get("ATEN_CPU_CAPABILITY", "unset"),
        "torch_threads": "",
        "numpy_blas": _numpy_blas(),
        "system": platform.system(),
        "machine": platform.machine(),
        "processor": _processor(),
    }
    return {k: env[k] for k in ENVIRONMENT_FIELDS}


def environment_label(env: dict[str, str] | None) -> str:
    """One short line naming what decides the numbers: versions, kernels, CPU."""
    if not env:
        return "not recorded"
    parts = [
        f"torch {env.get('torch', '?')}",
        f"SB3 {env.get('stable_baselines3', '?')}",
        f"gymnasium {env.get('gymnasium', '?')}",
        f"numpy {env.get('numpy', '?')}",
        f"kernels {env.get('torch_cpu_capability', '?')}",
        f"MKL_CBWR {env.get('mkl_cbwr', '?')}",
        f"{env.get('machine', '?')} {env.get('processor', '')}".strip(),
    ]
    return ", ".join(parts)
