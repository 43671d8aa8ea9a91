"""``ccalib calibrate MODEL --env ID --out DIR``: calibrate a user's own agent, no experiment,
database or Ray needed.

``MODEL`` is an SB3 DQN or sb3-contrib QR-DQN zip, an rl-zoo3 run folder (its env is the one
it trained in: ``--env`` may be left out), ``hub:OWNER/NAME`` (a Hub repository pushed by
rl-zoo3, through the local cache when ``HF_HUB_OFFLINE=1``), or with ``--factory
pkg.mod:make_q --gamma G`` a torch state_dict file of a plain Q-network. The same sources as a
spec's ``agents.models`` (:class:`service.spec.imported.ModelSource`).

Observes the model greedily for ``--transitions`` steps in the nominal env, fits one method
with its spec defaults, and writes ``DIR/calibrator/`` (the calibrator's files) and
``DIR/policy/`` (an MLflow pyfunc model: ``mlflow.pyfunc.load_model("DIR/policy")``). Every
input is checked first: an unreadable model, an unknown env, mismatched spaces or a bad method
exit 2 and write nothing.
"""

from __future__ import annotations

import json
import shutil
import tempfile
from pathlib import Path
from typing import Annotated, Any

import typer

from service.cli.common import fail
from service.cli.console import out


def _source(model: str, factory: str | None, gamma: float | None) -> Any:
    """The :class:`ModelSource` ``MODEL`` (with ``--factory`` / ``--gamma``) names."""
    from service.spec.imported import ModelSource, TorchSource

    if factory is not None or gamma is not None:
        if factory is None or gamma is None:
            raise ValueError("--factory and --gamma go together (a torch Q-network's weights)")
        return ModelSource(torch=TorchSource(factory=factory, weights=model, gamma=gamma))
    if model.startswith("hub:"):
        return ModelSource(hub=model.removeprefix("hub:"))
    return ModelSource(zoo=model) if Path(model).is_dir() else ModelSource(path=model)


def _inputs(
    model: str, env: str | None, env_module: str | None, method: str, factory: str | None,
    gamma: float | None,
) -> tuple[Any, ...]:  # fmt: skip
    """(agent bytes, its ModelInfo, the env id, the env ref, the method model); exit 2 on bad
    input. An rl-zoo3 run or Hub repository without ``--env`` is calibrated in its own env."""
    from pydantic import ValidationError

    from ccalib.agents.imported import check_model_spaces, model_info
    from ccalib.agents.sources import read_hub, read_zoo
    from ccalib.envs.custom import env_ref, import_env_module
    from service.spec.imported import env_spaces, grid_checks, model_bytes
    from service.spec.methods import validate_method

    try:
        import_env_module(env_module)
        source = _source(model, factory, gamma)
        kwargs: dict[str, Any] = {}
        if env is None:
            if source.kind not in ("zoo", "hub"):
                raise ValueError("--env is required (the gymnasium env id the model acts in)")
            run = read_zoo(source.zoo) if source.zoo else read_hub(source.hub)
            env, kwargs = run.env, run.env_kwargs
        ref = env_ref(env, kwargs, env_module)
        blob = model_bytes(source, ref)
        info = model_info(blob, source.label)
        check_model_spaces(info, *env_spaces(ref), env)
    except ValidationError as exc:
        raise fail(f"invalid input: {exc.errors()[0]['msg']}", 2) from None
    except ValueError as exc:
        raise fail(f"invalid input: {exc}", 2) from None
    spec, errors = validate_method({"name": method})
    if spec is None:
        raise fail("invalid input: --method: " + "; ".join(m for _, m in errors), 2)
    for _, text in grid_checks([{"name": method}], info.observation_space):
        raise fail(f"invalid input: --method: {text}", 2)
    return blob, info, env, ref, spec


def calibrate(
    model: Annotated[
        str,
        typer.Argument(
            metavar="MODEL",
            help="An SB3 DQN / QR-DQN zip, an rl-zoo3 run folder, hub:OWNER/NAME, or with "
            "--factory a torch state_dict file",
        ),
    ],
    out_dir: Annotated[Path, typer.Option("--out", help="Folder to write (new or empty)")],
    env: Annotated[
        str | None,
        typer.Option(help="The gymnasium env id the model acts in (an rl-zoo3 run: its own)"),
    ] = None,
    env_module: Annotated[
        str | None, typer.Option(help="A module to import first (registers the env id)")
    ] = None,
    factory: Annotated[
        str | None,
        typer.Option(help="pkg.mod:make_q, the torch Q-network's factory (MODEL: its weights)"),
    ] = None,
    gamma: Annotated[
        float | None,
        typer.Option(min=0.0, max=1.0, help="With --factory: the discount it was trained with"),
    ] = None,
    transitions: Annotated[
        int, typer.Option(min=10, help="Nominal transitions observed (the calibration set)")
    ] = 10_000,
    method: Annotated[str, typer.Option(help="Calibration method (its spec defaults)")] = (
        "cc-disc"
    ),
    seed: Annotated[int, typer.Option(min=0, help="First reset seed of the episodes")] = 0,
) -> None:
    """Calibrate your own Q-learner: writes DIR/calibrator and the MLflow pyfunc model DIR/policy."""
    from service.tracking.policy import example_observations, save_calibrated_policy
    from workers.jobs import CalibratePayload
    from workers.tasks import run_calibrate

    if out_dir.exists() and (not out_dir.is_dir() or any(out_dir.iterdir())):
        raise fail(f"invalid input: --out {out_dir} exists and is not an empty folder", 2)
    blob, info, env, ref, spec = _inputs(model, env, env_module, method, factory, gamma)
    job = CalibratePayload(
        env=env, physics="consistent", agent=info.sha256, method=spec.name,
        params=spec.calibrator_params(), transitions=transitions, seed=seed, gamma=info.gamma,
        env_module=env_module or None,
        env_kwargs=None if isinstance(ref, str) or not ref.kwargs else dict(ref.kwargs),
    )  # fmt: skip  # the agent is the model file's sha256: no train job made it
    agent = {"bytes": blob, "env": env, "algo": info.algo, "seed": None,
             "hparams": {"gamma": info.gamma}}  # fmt: skip
    result = run_calibrate(job, agent)
    with tempfile.TemporaryDirectory() as d:  # the folder appears only when complete
        stage = Path(d) / "out"
        (stage / "calibrator").mkdir(parents=True)
        for name, data in result["files"].items():
            (stage / "calibrator" / name).write_bytes(data)
        (stage / "model.zip").write_bytes(blob)
        policy_info = {"env": env, "algo": info.algo, "method": spec.name,
                       "params": job.params, "loader": "sb3-dqn"}  # fmt: skip
        save_calibrated_policy(
            stage / "policy", stage / "model.zip", stage / "calibrator", policy_info,
            example_observations(ref),
        )  # fmt: skip
        settings = {k: v for k, v in job.keyed().items() if k != "agent"}
        summary = {"model_sha256": info.sha256, **settings, **result["summary"]}
        (stage / "summary.json").write_text(json.dumps(summary, indent=2, default=str))
        if out_dir.exists():
            out_dir.rmdir()
        shutil.copytree(stage, out_dir)
    coverage = result["summary"].get("coverage")
    out.print(f"calibrated {model} on {env} with {spec.name}: {result['n_transitions']} "
              f"transitions, nominal coverage {coverage:.3f}", markup=False, highlight=False)  # fmt: skip
    out.print(f"wrote {out_dir}/calibrator and {out_dir}/policy "
              f'(mlflow.pyfunc.load_model("{out_dir}/policy"))', markup=False, highlight=False)  # fmt: skip
