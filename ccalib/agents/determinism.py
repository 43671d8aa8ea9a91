"""Portable determinism: train with CPU kernels that every x86-64 machine runs the same way.

``determinism: machine`` (the default) trains in the calling process with whatever kernels
torch and MKL pick for its CPU (AVX-512, AVX2, ...): bitwise reproducible on that machine
only, since another kernel sums in another order. ``determinism: portable`` runs the job in a
fresh Python process started with :data:`PORTABLE_ENV` — ATen's generic kernels
(``ATEN_CPU_CAPABILITY=default``), MKL's conditional-numerical-reproducibility branch
``COMPATIBLE`` (SSE2 without approximate reciprocals; the one branch MKL documents for Intel
and non-Intel CPUs alike), static threading and one thread — with
``torch.use_deterministic_algorithms(True)``. Both knobs are read once, when torch loads, so
a process that already imported torch cannot switch: hence the subprocess.

The child protocol is pickle over stdin/stdout (``python -m ccalib.agents.determinism``):
only this module's own parent writes to it.
"""

from __future__ import annotations

import contextlib
import importlib
import os
import pickle
import subprocess
import sys
from collections.abc import Iterator
from typing import Any

__all__ = [
    "DETERMINISM_MODES",
    "PORTABLE_ENV",
    "check_determinism",
    "deterministic_torch",
    "is_portable_process",
    "run_portable",
]

DETERMINISM_MODES: tuple[str, ...] = ("machine", "portable")

# read by ATen and MKL when torch is imported; see the module docstring
PORTABLE_ENV: dict[str, str] = {
    "ATEN_CPU_CAPABILITY": "default",
    "MKL_CBWR": "COMPATIBLE",
    "MKL_DYNAMIC": "FALSE",
    "OMP_DYNAMIC": "FALSE",
    "MKL_NUM_THREADS": "1",
    "OMP_NUM_THREADS": "1",
}


def check_determinism(mode: str) -> None:
    """Raise ``ValueError`` unless ``mode`` is one of :data:`DETERMINISM_MODES`."""
    if mode not in DETERMINISM_MODES:
        raise ValueError(
            f"determinism={mode!r} is invalid; allowed: {', '.join(DETERMINISM_MODES)}"
        )


def is_portable_process() -> bool:
    """True if this process was started with :data:`PORTABLE_ENV` (and torch, if loaded,
    uses its generic kernels), so portable work can run here without a subprocess."""
    if any(os.environ.get(k) != v for k, v in PORTABLE_ENV.items()):
        return False
    torch = sys.modules.get("torch")
    return torch is None or torch.backends.cpu.get_cpu_capability() == "DEFAULT"


@contextlib.contextmanager
def deterministic_torch() -> Iterator[None]:
    """One torch thread and ``torch.use_deterministic_algorithms(True)``; both restored."""
    import torch

    saved = (torch.are_deterministic_algorithms_enabled(), torch.get_num_threads())
    torch.use_deterministic_algorithms(True)
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.use_deterministic_algorithms(saved[0])
        torch.set_num_threads(saved[1])


def _resolve(target: str) -> Any:
    """``"package.module:function"`` -> the function."""
    module, _, name = target.partition(":")
    if not module or not name:
        raise ValueError(f"target={target!r} is invalid; allowed: 'package.module:function'")
    return getattr(importlib.import_module(module), name)


def _call(target: str, args: tuple[Any, ...]) -> Any:
    with deterministic_torch():
        return _resolve(target)(*args)


def run_portable(target: str, *args: Any) -> Any:
    """``target(*args)`` (``target`` = ``"package.module:function"``, importable here) with
    portable kernels: in this process if :func:`is_portable_process`, else in a fresh
    ``python -m ccalib.agents.determinism`` child started with :data:`PORTABLE_ENV`.

    Arguments and result must pickle; an exception in the child is raised again here (a
    ``RuntimeError`` if the child died without a result).
    """
    _resolve(target)  # fail early, in the caller, on a bad target
    if is_portable_process():
        return _call(target, args)
    proc = subprocess.run(
        [sys.executable, "-m", "ccalib.agents.determinism"],
        input=pickle.dumps((target, args)),
        stdout=subprocess.PIPE,
        env={**os.environ, **PORTABLE_ENV},
        check=False,
    )
    if proc.returncode != 0 or not proc.stdout:
        raise RuntimeError(
            f"the portable-determinism process for {target} exited with code "
            f"{proc.returncode} and no result (its stderr above says why)"
        )
    ok, value = pickle.loads(proc.stdout)  # noqa: S301 - our own child's output
    if not ok:
        raise value
    return value


def _child() -> int:
    """The child's side: read ``(target, args)``, answer ``(ok, result or exception)``."""
    out = sys.stdout.buffer
    sys.stdout = sys.stderr  # keep library prints out of the result stream
    target, args = pickle.loads(sys.stdin.buffer.read())  # noqa: S301 - from our parent
    try:
        answer: tuple[bool, Any] = (True, _call(target, args))
    except Exception as exc:  # noqa: BLE001 - handed to the parent, which raises it
        answer = (False, exc)
    try:
        blob = pickle.dumps(answer)
    except Exception as exc:  # noqa: BLE001 - an unpicklable exception or result
        blob = pickle.dumps((False, RuntimeError(f"{type(exc).__name__}: {exc}; {answer[1]!r}")))
    out.write(blob)
    out.flush()
    return 0


if __name__ == "__main__":
    sys.exit(_child())
