"""Pure-compute job functions run by Ray workers (docs/architecture.md#only-the-driver-writes).

Each takes the job's payload (plain JSON) and its inputs (bytes handed over through the Ray
object store) and returns plain data: bytes, arrays, dicts. Nothing here touches the SQL store
or MLflow — only the driver persists, so a worker crash can never leave half a row.
"""

from __future__ import annotations

import io
import time
from typing import Any

import numpy as np

NOMINAL_SEED_OFFSET = 1_000_003  # nominal screening episodes never share seeds with evaluation
COVERAGE_SEED_OFFSET = 2_000_003  # fresh transitions for the coverage check


def _one_thread() -> None:
    import torch

    torch.set_num_threads(1)


def _agent(model: dict[str, Any]) -> Any:
    from ccalib.agents import TrainedAgent

    return TrainedAgent.from_bytes(
        model["bytes"], model["env"], model["algo"], seed=model["seed"], hparams=model["hparams"]
    )


# ---- the three job kinds ----


def run_train(payload: dict[str, Any]) -> dict[str, Any]:
    """Train one agent and screen it on the nominal env (the seed filter's number).

    ``payload["determinism"] == "portable"`` (absent: ``machine``) trains and screens in a
    fresh process with portable CPU kernels (:mod:`ccalib.agents.determinism`). The result's
    ``environment`` is the training process's (:func:`ccalib.agents.environment.environment`).
    """
    from ccalib.agents.determinism import check_determinism, run_portable

    mode = payload.get("determinism", "machine")
    check_determinism(mode)
    if mode == "portable":
        return dict(run_portable("workers.tasks:train_and_screen", payload))
    return train_and_screen(payload)


def train_and_screen(payload: dict[str, Any]) -> dict[str, Any]:
    """:func:`run_train`'s work in this process, with this process's CPU kernels."""
    from ccalib.agents import train
    from ccalib.agents.environment import environment
    from ccalib.envs import SHIFTS, make_env
    from ccalib.evaluation import evaluate, greedy

    _one_thread()
    env_id, physics = payload["env"], payload["physics"]
    agent = train(
        env_id, payload["algo"], payload["seed"], payload["hparams"], physics=physics,
        env_factory=make_env,
    )  # fmt: skip
    shift = SHIFTS[env_id]
    nominal = evaluate(
        greedy(agent.q_fn()),
        env_id,
        param=shift.param,
        values=[shift.nominal],
        episodes=payload["nominal_episodes"],
        seed=NOMINAL_SEED_OFFSET + payload["seed"],
        physics=physics,
    )
    return {
        "model": agent.to_bytes(),
        "nominal_return": float(nominal.mean()),
        "curve": {k: [(int(s), float(v)) for s, v in pts] for k, pts in agent.curve.items()},
        "train_seconds": float(agent.train_seconds),
        "environment": environment(),
    }


def run_calibrate(payload: dict[str, Any], model: dict[str, Any]) -> dict[str, Any]:
    """Observe the agent in the nominal env and fit one calibrator."""
    from ccalib.calibration import collect_transitions, coverage
    from ccalib.calibration.registry import calibrator_to_files, make_calibrator

    _one_thread()
    agent = _agent(model)
    q_fn = agent.q_fn()
    transitions = collect_transitions(
        q_fn, payload["env"], payload["transitions"], payload["seed"], physics=payload["physics"]
    )
    calibrator = make_calibrator(payload["method"], payload["params"])
    start = time.perf_counter()
    calibrator.fit(transitions, q_fn, payload["gamma"])
    fit_seconds = time.perf_counter() - start
    # coverage on fresh nominal transitions (thesis §5.2.6): how often y >= Q - delta
    fresh = collect_transitions(
        q_fn, payload["env"], payload["transitions"], payload["seed"] + COVERAGE_SEED_OFFSET,
        physics=payload["physics"],
    )  # fmt: skip
    report = coverage(calibrator, fresh, q_fn, payload["gamma"])
    return {
        "files": calibrator_to_files(calibrator),
        "summary": {
            **calibrator.summary(),
            "coverage": report.overall,
            "coverage_n": report.n,
            "coverage_fallback_fraction": report.fallback_fraction,
        },
        "fit_seconds": fit_seconds,
        "n_transitions": len(transitions),
        "coverage": {
            "cell_visits": report.cell_visits,
            "cell_coverage": report.cell_coverage,
            "cell_n_calib": report.cell_n_calib,
            "cell_fallback": report.cell_fallback,
        },
    }


def run_evaluate(
    payload: dict[str, Any], model: dict[str, Any], calibrator: dict[str, Any] | None
) -> dict[str, Any]:
    """Evaluate one policy (the agent, calibrated or not) over the shift grid, paired episodes."""
    from ccalib.calibration.registry import calibrator_from_files
    from ccalib.evaluation import evaluate_q_policies

    _one_thread()
    agent = _agent(model)
    cal = None if calibrator is None else calibrator_from_files(calibrator["files"])
    result = evaluate_q_policies(
        agent.q_fn(),
        {"policy": cal},
        payload["env"],
        param=payload["param"],
        values=payload["values"],
        episodes=payload["episodes"],
        seed=payload["seed"],
        physics=payload["physics"],
        gamma=float(payload.get("gamma", agent.hparams.get("gamma", 0.99))),
    )["policy"]
    return {
        "returns": np.asarray(result.returns, dtype=np.float64),
        "lengths": np.asarray(result.lengths, dtype=np.int64),
        "action_change": np.asarray(result.action_change, dtype=np.float64),
        "fallback": np.asarray(result.fallback, dtype=np.float64),
    }


def arrays_to_npz(result: dict[str, Any]) -> bytes:
    """Plain arrays as one compressed npz file's bytes."""
    buf = io.BytesIO()
    np.savez_compressed(buf, **{k: np.asarray(v) for k, v in result.items()})
    return buf.getvalue()
