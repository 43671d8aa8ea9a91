"""Pure-compute job functions run by Ray workers (docs/architecture.md#only-the-driver-writes).

Each takes the job's payload (plain JSON) and its inputs (bytes handed over through the Ray
object store) and returns plain data: bytes, arrays, dicts. Nothing here touches the SQL store
or MLflow — only the driver persists, so a worker crash can never leave half a row.
"""

from __future__ import annotations

import io
from typing import Any

import numpy as np

from ccalib.seeds import (  # the seed offsets of a job's episode streams (re-exported here)
    AUTO_FALLBACK_SEED_OFFSET,
    BOUNDS_SEED_OFFSET,
    COVERAGE_SEED_OFFSET,
    NOMINAL_SEED_OFFSET,
)
from workers.jobs import CalibratePayload, EvaluatePayload, TrainPayload

__all__ = [
    "AUTO_FALLBACK_SEED_OFFSET",
    "BOUNDS_SEED_OFFSET",
    "COVERAGE_SEED_OFFSET",
    "NOMINAL_SEED_OFFSET",
    "arrays_to_npz",
    "grid_chunks",
    "merge_chunks",
    "run_calibrate",
    "run_evaluate",
    "run_train",
    "screen_imported",
    "train_and_screen",
]


def _one_thread() -> None:
    import torch

    torch.set_num_threads(1)


def _env(payload: TrainPayload | CalibratePayload | EvaluatePayload, shift: bool = False) -> Any:
    """The payload's env: a built-in id, or a :class:`ccalib.envs.GymEnv` when the payload
    has ``env_kwargs``, ``env_module`` or (an evaluation's, with ``shift``) ``shift_kind``."""
    from ccalib.envs import env_ref

    kind = payload.shift_kind if shift and isinstance(payload, EvaluatePayload) else "attribute"
    return env_ref(payload.env, payload.env_kwargs, payload.env_module, kind)


def _agent(model: dict[str, Any], env: Any = None) -> Any:
    """The agent of ``model``: ccalib's loader for one of ccalib's algorithms on a built-in
    env; the imported-agent loader (any SB3 DQN or QR-DQN zip, a torch Q-network) for another
    algorithm or a :class:`ccalib.envs.GymEnv` (``env``)."""
    from ccalib.agents import TrainedAgent
    from ccalib.agents.algorithms import ALGO_CLASSES

    if (env is not None and not isinstance(env, str)) or model["algo"] not in ALGO_CLASSES:
        return _imported(model["bytes"], env)
    return TrainedAgent.from_bytes(
        model["bytes"], model["env"], model["algo"], seed=model["seed"], hparams=model["hparams"]
    )


def _imported(blob: bytes, env: Any) -> Any:
    """The imported agent of ``blob`` for ``env``. A channel-first image model takes the
    channel-last images SB3 transposed for it (:func:`ccalib.agents.imported.load_imported`,
    from the bytes alone), unless the env's own space is the model's: a channel-first env,
    which SB3 did not transpose (the space of a gymnasium env is read only then)."""
    from ccalib.agents.imported import load_imported
    from ccalib.envs import check_gym_env

    agent = load_imported(blob)
    if agent.transposed and env is not None and not isinstance(env, str):
        agent = agent.for_env(check_gym_env(env)[0])
    return agent


def _nominal_return(q_fn: Any, env: Any, payload: TrainPayload) -> float:
    """Mean greedy return over the nominal screening episodes (the seed filter's number)."""
    from ccalib.evaluation import evaluate, greedy
    from ccalib.fit import nominal_setting

    param, value = nominal_setting(env)
    returns = evaluate(
        greedy(q_fn),
        env,
        param=param,
        values=[value],
        episodes=payload.nominal_episodes,
        seed=NOMINAL_SEED_OFFSET + payload.seed,
        physics=payload.physics,
    )
    return float(returns.mean())


# ---- the three job kinds ----


def run_train(
    payload: TrainPayload | dict[str, Any], model_bytes: bytes | None = None
) -> dict[str, Any]:
    """Train one agent and screen it on the nominal env (the seed filter's number).

    ``payload.determinism == "portable"`` (default ``machine``) trains and screens in a
    fresh process with portable CPU kernels (:mod:`ccalib.agents.determinism`). The result's
    ``environment`` is the training process's (:func:`ccalib.agents.environment.environment`).
    A payload with a ``model`` (``{"sha256": ...}``) is a model-provided agent: ``model_bytes``
    are screened instead of trained (:func:`screen_imported`).
    """
    from ccalib.agents.determinism import check_determinism, run_portable

    job = TrainPayload.of(payload)
    if job.model is not None:
        return screen_imported(job, model_bytes)
    check_determinism(job.determinism)
    if job.determinism == "portable":  # a fresh process: the payload travels as its JSON
        return dict(run_portable("workers.tasks:train_and_screen", job.keyed()))
    return train_and_screen(job)


def train_and_screen(payload: TrainPayload | dict[str, Any]) -> dict[str, Any]:
    """:func:`run_train`'s work in this process, with this process's CPU kernels."""
    from ccalib.agents import train
    from ccalib.agents.environment import environment
    from ccalib.agents.randomise import Randomise
    from ccalib.envs import make_env

    _one_thread()
    job = TrainPayload.of(payload)
    randomise = None if job.randomise is None else Randomise(**job.randomise)
    agent = train(
        job.env, job.algo, job.seed, job.hparams, physics=job.physics,
        env_factory=make_env, randomise=randomise,
    )  # fmt: skip  # the nominal screening below stays at the nominal value
    return {
        "model": agent.to_bytes(),
        "nominal_return": _nominal_return(agent.q_fn(), job.env, job),
        "curve": {k: [(int(s), float(v)) for s, v in pts] for k, pts in agent.curve.items()},
        "train_seconds": float(agent.train_seconds),
        "environment": environment(),
    }


def screen_imported(payload: TrainPayload, model_bytes: bytes | None) -> dict[str, Any]:
    """A model-provided agent: check its bytes are the payload's (``model.sha256``) and screen
    it on the nominal env; the result has a training's shape (no curve, zero seconds)."""
    from ccalib.agents.environment import environment
    from ccalib.agents.imported import sha256

    _one_thread()
    want = (payload.model or {}).get("sha256")
    if model_bytes is None or sha256(model_bytes) != want:
        raise ValueError(f"model bytes do not have the sha256 {want}")
    return {
        "model": model_bytes,
        "nominal_return": _nominal_return(
            _imported(model_bytes, _env(payload)).q_fn(), _env(payload), payload
        ),
        "curve": {},
        "train_seconds": 0.0,
        "environment": environment(),
    }


def run_calibrate(
    payload: CalibratePayload | dict[str, Any], model: dict[str, Any]
) -> dict[str, Any]:
    """Observe the agent in the nominal env and fit one calibrator
    (:func:`ccalib.fit.fit_calibrator`: bound states, embedding, ``fallback: auto`` and the
    coverage check included)."""
    from ccalib.calibration.registry import calibrator_to_files, make_calibrator
    from ccalib.fit import fit_calibrator

    _one_thread()
    job = CalibratePayload.of(payload)
    env = _env(job)
    result = fit_calibrator(
        make_calibrator(job.method, job.params),
        _agent(model, env),
        env,
        n_transitions=job.transitions,
        seed=job.seed,
        gamma=job.gamma,
        physics=job.physics,
    )
    report = result.coverage
    return {
        "files": calibrator_to_files(result.calibrator),
        "summary": result.summary(),
        "fit_seconds": result.fit_seconds,
        "n_transitions": result.n_transitions,
        "coverage": {
            "cell_visits": report.cell_visits,
            "cell_coverage": report.cell_coverage,
            "cell_n_calib": report.cell_n_calib,
            "cell_fallback": report.cell_fallback,
        },
    }


def run_evaluate(
    payload: EvaluatePayload | dict[str, Any],
    model: dict[str, Any],
    calibrator: dict[str, Any] | None,
    grid_index: list[int] | None = None,
) -> dict[str, Any]:
    """Evaluate one policy (the agent, calibrated or not) over the shift grid, paired episodes.

    ``grid_index``: only these indices of ``payload.values`` (one chunk of the job, with
    the full grid's episode seeds); :func:`merge_chunks` of all chunks is the whole job's result.
    """
    from ccalib.calibration.registry import calibrator_from_files
    from ccalib.evaluation import evaluate_q_policies

    _one_thread()
    job = EvaluatePayload.of(payload)
    env = _env(job, shift=True)
    agent = _agent(model, env)
    cal = None if calibrator is None else calibrator_from_files(calibrator["files"])
    values = job.values
    result = evaluate_q_policies(
        agent.q_fn(),
        {"policy": cal},
        env,
        param=job.param,
        values=values if grid_index is None else [values[i] for i in grid_index],
        episodes=job.episodes,
        seed=job.seed,
        physics=job.physics,
        gamma=float(agent.hparams.get("gamma", 0.99) if job.gamma is None else job.gamma),
        grid_index=grid_index,
    )["policy"]
    return {
        "returns": np.asarray(result.returns, dtype=np.float64),
        "lengths": np.asarray(result.lengths, dtype=np.int64),
        "action_change": np.asarray(result.action_change, dtype=np.float64),
        "fallback": np.asarray(result.fallback, dtype=np.float64),
    }


EVALUATION_ARRAYS = ("returns", "lengths", "action_change", "fallback")  # axis 0: shift value


def grid_chunks(n_values: int, chunks: int) -> list[list[int]]:
    """``0..n_values-1`` in ``min(chunks, n_values)`` contiguous, near-equal runs."""
    if n_values < 1 or chunks < 1:
        raise ValueError(f"n_values={n_values} and chunks={chunks} must be positive")
    return [c.tolist() for c in np.array_split(np.arange(n_values), min(chunks, n_values))]


def merge_chunks(*parts: dict[str, Any]) -> dict[str, Any]:
    """One evaluation result from its chunks' (in grid order): arrays concatenated along the
    shift values. The Ray node is the first chunk's; no single worker process ran it all, so
    ``_worker_pid`` is left out (the job's row gets none: the cost model's sign of a split job)."""
    merged: dict[str, Any] = {k: np.concatenate([p[k] for p in parts]) for k in EVALUATION_ARRAYS}
    if "_node_id" in parts[0]:
        merged["_node_id"] = parts[0]["_node_id"]
    if len(parts) == 1 and "_worker_pid" in parts[0]:
        merged["_worker_pid"] = parts[0]["_worker_pid"]
    return merged


def arrays_to_npz(result: dict[str, Any]) -> bytes:
    """Plain arrays as one compressed npz file's bytes."""
    buf = io.BytesIO()
    np.savez_compressed(buf, **{k: np.asarray(v) for k, v in result.items()})
    return buf.getvalue()
