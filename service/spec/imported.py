"""Bring your own agent and environment: the checks a spec with ``agents.models``, a gymnasium
env that is not one of the four, ``env_kwargs``, ``env_module`` or a keyword shift needs
beyond pydantic's, and the model files read once, before anything runs.

Every failure is a (field path, message) pair for :class:`service.spec.SpecError` (exit 2).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from pydantic import Field, model_validator

from ccalib.envs import ENV_IDS, EnvRef, check_gym_env, check_gym_shift, env_ref
from service.spec.methods import Strict

_Errors = list[tuple[str, str]]


class TorchSource(Strict):
    """A plain torch Q-network (:mod:`ccalib.agents.torchnet`)."""

    factory: str
    """``package.module:name``: a callable returning the untrained ``nn.Module`` (called with
    the env's observation and action spaces when it takes two arguments)."""
    weights: str
    """Its state_dict file (``torch.save(q.state_dict(), path)``), read with weights_only."""
    gamma: float = Field(gt=0, le=1)
    """The discount it was trained with."""


SOURCES = ("path", "uri", "zoo", "hub", "torch")
"""The keys of a model entry, one of which it gives."""


class ModelSource(Strict):
    """One model-provided agent, from exactly one of ``path``, ``uri``, ``zoo``, ``hub`` or
    ``torch``."""

    path: str | None = None
    """An SB3 DQN or sb3-contrib QR-DQN zip, relative to the current directory (or absolute)."""
    uri: str | None = None
    """An MLflow artefact URI (runs:/<id>/model, models:/<name>/<version>, ...) of one zip."""
    zoo: str | None = None
    """An rl-zoo3 run folder (``logs/dqn/ENV_N``): its zip, trained in this spec's env."""
    hub: str | None = None
    """A Hugging Face Hub repository pushed by rl-zoo3 (``sb3/dqn-CartPole-v1``), read through
    huggingface_hub and its cache (``HF_HUB_OFFLINE=1``: the cache only)."""
    filename: str | None = None
    """With ``hub``: the zip's file name in the repository (default ``<repo name>.zip``)."""
    revision: str | None = None
    """With ``hub``: a branch, tag or commit (default: the main branch)."""
    torch: TorchSource | None = None
    """A plain torch Q-network: ``{factory: pkg.mod:make_q, weights: q.pt, gamma: 0.99}``."""
    seed: int | None = Field(default=None, ge=0)
    """The agent's number in tables and reports (default: its position in the list)."""

    @model_validator(mode="after")
    def _one_source(self) -> ModelSource:
        given = [name for name in SOURCES if getattr(self, name) is not None]
        if len(given) != 1:
            raise ValueError(
                f"give exactly one of {', '.join(SOURCES)} (got {', '.join(given) or 'none'})"
            )
        if self.hub is None and (self.filename is not None or self.revision is not None):
            raise ValueError("filename and revision go with hub")
        return self

    @property
    def kind(self) -> str:
        """Which source this entry gives (one of :data:`SOURCES`)."""
        return next(name for name in SOURCES if getattr(self, name) is not None)

    @property
    def label(self) -> str:
        """The entry's source as a user wrote it (a path, a URI, ``hub:OWNER/NAME``, ...)."""
        if self.torch is not None:
            return f"{self.torch.weights} ({self.torch.factory})"
        return f"hub:{self.hub}" if self.hub is not None else str(getattr(self, self.kind))


@dataclass(frozen=True)
class ImportedModel:
    """One model file's bytes, read when the spec was: ``seed`` is its agent number."""

    source: str
    seed: int
    blob: bytes
    sha256: str
    algo: str
    gamma: float


def read_model_source(path: str | None, uri: str | None) -> bytes:
    """The bytes of a model file (``path``) or MLflow artefact (``uri``, e.g.
    ``runs:/<id>/model``, a zip or a folder holding one zip); ValueError if unreadable."""
    if path is not None:
        try:
            return Path(path).expanduser().read_bytes()
        except OSError as exc:
            raise ValueError(f"cannot read {path}: {exc.strerror}") from None
    import tempfile

    import mlflow.artifacts

    with tempfile.TemporaryDirectory() as d:
        try:
            local = Path(mlflow.artifacts.download_artifacts(artifact_uri=uri, dst_path=d))
        except Exception as exc:  # noqa: BLE001 — any MLflow failure: the URI is unusable
            raise ValueError(f"cannot download {uri}: {exc}") from None
        zips = [local] if local.is_file() else sorted(local.rglob("*.zip"))
        if len(zips) != 1:
            raise ValueError(f"{uri} holds {len(zips)} zip files; allowed: exactly one")
        return zips[0].read_bytes()


def env_spaces(env: EnvRef) -> tuple[Any, Any]:
    """(observation_space, action_space) of a built-in env id or a GymEnv."""
    from ccalib.agents.training import _env_spaces

    return _env_spaces(env) if isinstance(env, str) else check_gym_env(env)


def _check_trained_env(run: Any, env: EnvRef) -> None:
    """ValueError unless an rl-zoo3 run trained in ``env`` (same id and keywords)."""
    from ccalib.envs import env_name

    kwargs = {} if isinstance(env, str) else dict(env.kwargs)
    if run.env != env_name(env) or run.env_kwargs != kwargs:
        raise ValueError(
            f"{run.source} was trained in {run.env} with env_kwargs {run.env_kwargs}; this "
            f"experiment's env is {env_name(env)} with env_kwargs {kwargs}: an agent is "
            "evaluated in the env it was trained in"
        )


def model_bytes(entry: ModelSource, env: EnvRef) -> bytes:
    """The agent bytes of one model entry (the zip, or a packed torch Q-network), checked
    against ``env``; ValueError saying what is wrong."""
    from ccalib.agents.sources import read_hub, read_zoo
    from ccalib.agents.torchnet import is_qnet, pack

    if entry.torch is not None:
        weights = read_model_source(entry.torch.weights, None)
        return pack(entry.torch.factory, weights, entry.torch.gamma, *env_spaces(env),
                    name=entry.torch.weights)  # fmt: skip
    if entry.zoo is not None or entry.hub is not None:
        run = read_zoo(entry.zoo) if entry.zoo is not None else read_hub(
            entry.hub, entry.filename, entry.revision  # type: ignore[arg-type]
        )  # fmt: skip
        _check_trained_env(run, env)
        blob = run.blob
    else:
        blob = read_model_source(entry.path, entry.uri)
    if is_qnet(blob):  # it names a factory to import: code, which only a spec may name
        raise ValueError(
            f"{entry.label} is a packed torch Q-network; give it as torch: {{factory, weights, "
            "gamma}} (a model file never names code to import)"
        )
    return blob


def load_models(models: list[Any], env: EnvRef) -> tuple[list[ImportedModel], _Errors]:
    """Read and check every ``agents.models`` entry against ``env``'s spaces."""
    from ccalib.agents.imported import check_model_spaces, model_info

    out: list[ImportedModel] = []
    errors: _Errors = []
    spaces = None
    seen: dict[str, int] = {}  # sha256 -> the first entry giving it
    for i, m in enumerate(models):
        field = f"agents.models.{i}.{m.kind}"
        try:
            blob = model_bytes(m, env)
            info = model_info(blob, m.label)
            spaces = spaces or env_spaces(env)
            check_model_spaces(info, *spaces, env if isinstance(env, str) else env.id)
        except ValueError as exc:
            errors.append((field, str(exc)))
            continue
        twin = seen.setdefault(info.sha256, i)
        if twin != i:  # one agent counted twice would weigh twice in every statistic
            errors.append((field, f"{m.label} is the same model as agents.models.{twin} "
                           f"(sha256 {info.sha256[:12]}…); allowed: each agent once"))  # fmt: skip
            continue
        seed = i if m.seed is None else m.seed
        out.append(ImportedModel(m.label, seed, blob, info.sha256, info.algo, info.gamma))
    return out, errors


def custom_env_checks(
    data: dict[str, Any], env: str, shift: Any, values: list[float] | None
) -> _Errors:
    """The env of a bring-your-own spec (registered, makeable, Discrete actions, a Box
    observation of any shape) and its shift parameter (``shift.param`` an attribute, ``shift.kwarg`` a
    constructor keyword); ``values`` None when the grid is invalid by itself."""
    kwargs = data.get("env_kwargs") or {}
    module = data.get("env_module")
    kind = "kwarg" if shift is not None and shift.kwarg is not None else "attribute"
    ref = env_ref(env, kwargs, module, kind)
    if isinstance(ref, str):
        return []
    try:
        check_gym_env(ref)
    except ValueError as exc:
        text = str(exc)
        where = "env_module" if text.startswith("cannot import env_module") else "env"
        return [("env_kwargs" if "**env_kwargs" in text else where, text)]
    if shift is None:
        return []
    name = shift.kwarg if kind == "kwarg" else shift.param
    path = f"evaluation.shift.{kind if kind == 'kwarg' else 'param'}"
    if name is None:
        return [("evaluation.shift.param", f"required for {env}: the attribute of the "
                 "unwrapped env to shift (or give kwarg: a constructor keyword)")]  # fmt: skip
    if values is None:
        return []
    try:
        check_gym_shift(ref, name, values)
    except ValueError as exc:
        return [(path, str(exc))]
    return []


def grid_checks(methods: Any, obs_space: Any) -> _Errors:
    """CC-DISC methods whose grid over ``obs_space`` cannot be built: more cells than int64
    keys hold (a matrix or image observation has too many dimensions for a grid)."""
    from ccalib.calibration.discretise import n_grid_codes
    from service.spec.methods import validate_method

    dims = int(np.prod(obs_space.shape))
    errors: _Errors = []
    for i, config in enumerate(methods if isinstance(methods, list) else []):
        method = validate_method(config)[0] if isinstance(config, dict) else None
        if method is None or method.name != "cc-disc":
            continue
        params = method.calibrator_params()
        kind, bins = params.get("discretiser", "grid"), int(params.get("bins", 6))
        if kind == "tree":
            continue
        cells = n_grid_codes(kind, bins, dims, int(params.get("n_tilings", 4)))
        if cells >= np.iinfo(np.int64).max:
            errors.append((f"calibration.methods.{i}", (
                f"cc-disc's {kind} of {bins} bins over the observation of shape "
                f"{tuple(obs_space.shape)} ({dims} dimensions) has {bins}^{dims} cells, more "
                "than int64 keys hold; use cc-nn (features: embedding for images and large "
                "observations) or discretiser: tree"
            )))  # fmt: skip
    return errors


def is_builtin(env: str, data: dict[str, Any], shift: Any) -> bool:
    """True for the thesis path: a built-in env, no keywords, module or keyword shift."""
    kwarg = shift is not None and shift.kwarg is not None
    return (
        env in ENV_IDS and not data.get("env_kwargs") and not data.get("env_module") and not kwarg
    )


THRESHOLD_NEEDED = (
    "required for a model-provided agent or a gymnasium env without thesis numbers: keep an "
    "agent only if its mean greedy return on the nominal env is >= threshold"
)
R_MIN_NEEDED = (
    "required for a model-provided agent or a gymnasium env without thesis numbers: the "
    "return floor of the improvement ratio (a return every policy can reach, e.g. the "
    "random policy's mean)"
)


def byo_checks(data: Any, shift: Any, values: list[float] | None) -> _Errors:
    """Every check of a bring-your-own spec (``data`` the raw mapping; ``shift`` its
    ShiftSpec, None when invalid; ``values`` its resolved grid, None when invalid): models
    readable with the env's spaces, the env and its shift, a CC-DISC grid that fits the
    observation, threshold and r_min given, and no training fields beside ``models``."""
    env = data.get("env")
    agents = data.get("agents") if isinstance(data.get("agents"), dict) else {}
    evaluation = data.get("evaluation") if isinstance(data.get("evaluation"), dict) else {}
    models = agents.get("models")
    if not isinstance(env, str) or (models is None and is_builtin(env, data, shift)):
        return []
    errors = custom_env_checks(data, env, shift, values)
    if any(path.startswith("env") for path, _ in errors):
        return errors  # the env itself is unusable: nothing else can be checked
    calibration = data.get("calibration") if isinstance(data.get("calibration"), dict) else {}
    ref = env_ref(env, data.get("env_kwargs"), data.get("env_module"))
    errors += grid_checks(calibration.get("methods"), env_spaces(ref)[0])
    if agents.get("threshold") is None:
        errors.append(("agents.threshold", THRESHOLD_NEEDED))
    if evaluation.get("r_min") is None:
        errors.append(("evaluation.r_min", R_MIN_NEEDED))
    if shift is not None and shift.kwarg is not None and shift.param is not None:
        errors.append(("evaluation.shift", "give param (an attribute) or kwarg, not both"))
    if data.get("physics", "consistent") != "consistent" and not is_builtin(env, data, shift):
        errors.append(("physics", "a gymnasium env has one physics: consistent"))
    if evaluation.get("shift", {}).get("values", "thesis") == "thesis":
        errors.append(("evaluation.shift.values", f"required for {env} here: the shift grid"))
    if not isinstance(models, list) or errors:
        return errors
    for name in ("algos", "seeds", "preset", "overrides", "determinism"):
        if name in agents:
            errors.append((f"agents.{name}", "not used with agents.models (nothing is trained)"))
    try:
        sources = [ModelSource.model_validate(m) for m in models]
    except ValueError:
        return errors  # reported by pydantic
    return errors + load_models(sources, ref)[1]
