"""Where a user's SB3 agent comes from besides a zip file: an rl-zoo3 run folder or a Hugging
Face Hub repository, read as data.

rl-zoo3 (``python -m rl_zoo3.train --algo dqn --env ENV -f logs``) writes a run folder
``logs/dqn/ENV_N/`` holding ``ENV.zip`` (the model) and ``ENV/`` with ``config.yml`` (the
hyperparameters, wrappers and normalisation it trained with) and ``args.yml`` (the command's
arguments: ``algo``, ``env``, ``env_kwargs``). A Hub repository pushed by rl-zoo3 (the
``sb3/dqn-*`` models) holds ``ALGO-ENV.zip``, ``config.yml``, ``args.yml`` and
``env_kwargs.yml`` at its root. Both become a :class:`ZooRun`: the zip's bytes (the agent's
identity, as for a zip given directly) and the env it was trained in.

The YAML files are read with a safe loader that turns rl-zoo3's ``OrderedDict`` tags into
dicts and builds nothing else. An agent is evaluated in the env it was trained in: a run that
normalised observations (``normalize``: rl-zoo3 keeps the statistics as a pickle), stacked
frames or applied an ``env_wrapper`` is refused, naming the setting, since ccalib would act on
other observations than the network saw.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

ZOO_ALGOS = ("dqn", "qrdqn")
"""rl-zoo3 algorithms whose agents are Q-learners ccalib calibrates."""
UNSUPPORTED = ("normalize", "frame_stack", "env_wrapper")
"""``config.yml`` settings that change what the network observes; a run with one is refused."""
_ORDERED_DICT = "tag:yaml.org,2002:python/object/apply:collections.OrderedDict"


@dataclass(frozen=True)
class ZooRun:
    """An rl-zoo3 run (a folder or a Hub repository): ``blob`` the SB3 zip's bytes, ``env``
    the env id it trained in, ``env_kwargs`` its constructor keywords, ``algo`` rl-zoo3's
    algorithm name, ``source`` where it was read."""

    blob: bytes
    env: str
    algo: str
    source: str
    env_kwargs: dict[str, Any] = field(default_factory=dict)


class _ZooLoader(yaml.SafeLoader):
    """PyYAML's safe loader plus rl-zoo3's ``OrderedDict`` tag (a list of [key, value] pairs)."""


def _ordered_dict(loader: yaml.SafeLoader, node: yaml.Node) -> dict[Any, Any]:
    (pairs,) = loader.construct_sequence(node, deep=True)  # type: ignore[arg-type]
    return {key: value for key, value in pairs}


_ZooLoader.add_constructor(_ORDERED_DICT, _ordered_dict)


def read_yaml(text: str, name: str) -> dict[str, Any]:
    """A mapping from rl-zoo3's YAML ``text``; ValueError naming ``name`` when it is not YAML,
    not a mapping, or carries a Python tag other than ``OrderedDict`` (nothing is built)."""
    try:
        data = yaml.load(text, Loader=_ZooLoader)  # noqa: S506 — a safe loader, one tag added
    except yaml.YAMLError as exc:
        raise ValueError(f"{name} is not readable YAML: {exc}") from None
    if data is None:
        return {}
    if not isinstance(data, Mapping):
        raise ValueError(f"{name} holds a {type(data).__name__}; allowed: a mapping")
    return dict(data)


def _zoo_run(
    blob: bytes, config: dict[str, Any], args: dict[str, Any], env_kwargs: Any, source: str
) -> ZooRun:
    """The :class:`ZooRun` of one run's files; ValueError naming ``source`` and the setting
    when the algorithm is not a Q-learner or the run changed the observations."""
    algo = str(args.get("algo", "dqn")).lower()
    if algo not in ZOO_ALGOS:
        raise ValueError(
            f"{source} is an rl-zoo3 {algo!r} run; supported: {', '.join(ZOO_ALGOS)} "
            "(Q-learners: conformal calibration bounds Q-values)"
        )
    for name in UNSUPPORTED:
        if config.get(name):
            raise ValueError(
                f"{source} trained with {name}: {config[name]!r} in config.yml; supported: "
                "runs without normalize, frame_stack or env_wrapper (ccalib acts on the env's "
                "own observations)"
            )
    env = args.get("env")
    if not isinstance(env, str) or not env:
        raise ValueError(f"{source}: args.yml names no env")
    kwargs = env_kwargs if env_kwargs is not None else args.get("env_kwargs")
    if kwargs is not None and not isinstance(kwargs, Mapping):
        raise ValueError(f"{source}: env_kwargs is a {type(kwargs).__name__}; allowed: a mapping")
    return ZooRun(blob=blob, env=env, algo=algo, source=source, env_kwargs=dict(kwargs or {}))


def _read(path: Path, source: str) -> str:
    try:
        return path.read_text()
    except OSError as exc:
        raise ValueError(f"{source}: cannot read {path.name}: {exc.strerror}") from None


def read_zoo(folder: str | os.PathLike[str]) -> ZooRun:
    """The rl-zoo3 run in ``folder`` (``logs/ALGO/ENV_N``, holding ``ENV.zip`` and
    ``ENV/config.yml``); ValueError naming the folder and what is missing or unsupported."""
    root = Path(folder).expanduser()
    source = str(folder)
    if not root.is_dir():
        raise ValueError(
            f"{source} is not a folder; allowed: an rl-zoo3 run folder (logs/dqn/ENV_N)"
        )
    configs = sorted(root.glob("*/config.yml"))
    if len(configs) != 1:
        raise ValueError(
            f"{source} holds {len(configs)} ENV/config.yml files; allowed: exactly one "
            "(an rl-zoo3 run folder such as logs/dqn/CartPole-v1_1)"
        )
    env_dir = configs[0].parent
    if (env_dir / "vecnormalize.pkl").exists():
        raise ValueError(
            f"{source} trained with normalize (vecnormalize.pkl); supported: runs without "
            "normalize, frame_stack or env_wrapper (ccalib acts on the env's own observations)"
        )
    zips = [p for p in (root / f"{env_dir.name}.zip", root / "best_model.zip") if p.is_file()]
    if not zips:
        raise ValueError(f"{source} holds no {env_dir.name}.zip (nor best_model.zip)")
    config = read_yaml(_read(configs[0], source), f"{source}/{env_dir.name}/config.yml")
    args_file = env_dir / "args.yml"
    args = read_yaml(_read(args_file, source), str(args_file)) if args_file.exists() else {}
    args.setdefault("env", env_dir.name)
    kwargs_file = env_dir / "env_kwargs.yml"
    env_kwargs = (
        read_yaml(_read(kwargs_file, source), str(kwargs_file)) if kwargs_file.exists() else None
    )
    return _zoo_run(zips[0].read_bytes(), config, args, env_kwargs, source)


def read_hub(repo_id: str, filename: str | None = None, revision: str | None = None) -> ZooRun:
    """The rl-zoo3 run pushed to the Hub repository ``repo_id`` (e.g. ``sb3/dqn-CartPole-v1``):
    its zip (``filename``, default ``<repo name>.zip``), ``config.yml``, ``args.yml`` and
    ``env_kwargs.yml``, through ``huggingface_hub`` (its cache; ``HF_HUB_OFFLINE=1`` reads the
    cache only). ValueError naming the repository and file when one cannot be had."""
    if repo_id.count("/") != 1 or not all(repo_id.split("/")):
        raise ValueError(f"hub {repo_id!r} is not a repository id; allowed: OWNER/NAME")
    try:
        from huggingface_hub import hf_hub_download
        from huggingface_hub.errors import EntryNotFoundError
    except ImportError:
        raise ValueError("hub models need huggingface_hub: pip install huggingface_hub") from None
    source = f"hub:{repo_id}"
    name = filename or f"{repo_id.split('/')[1]}.zip"
    offline = os.environ.get("HF_HUB_OFFLINE", "").lower() in ("1", "true", "yes", "on")

    def fetch(file: str, required: bool) -> Path | None:
        """The local path of ``file`` (downloaded or cached); None for a missing optional one."""
        try:
            return Path(hf_hub_download(repo_id, file, revision=revision))
        except EntryNotFoundError as exc:  # absent from the repo, or from the offline cache
            if not required:
                return None
            error: Exception = exc
        except Exception as exc:  # noqa: BLE001 — no such repo, no network, ...
            error = exc
        where = " in the local cache (HF_HUB_OFFLINE is on)" if offline else ""
        raise ValueError(
            f"{source}: cannot get {file}{where}: {type(error).__name__}: {error}"
        ) from None

    blob_path = fetch(name, True)
    assert blob_path is not None
    texts = {f: fetch(f, f == "config.yml") for f in ("config.yml", "args.yml", "env_kwargs.yml")}
    config_path = texts["config.yml"]
    assert config_path is not None
    config = read_yaml(config_path.read_text(), f"{source}/config.yml")
    args_path, kwargs_path = texts["args.yml"], texts["env_kwargs.yml"]
    args = read_yaml(args_path.read_text(), f"{source}/args.yml") if args_path else {}
    env_kwargs = (
        read_yaml(kwargs_path.read_text(), f"{source}/env_kwargs.yml") if kwargs_path else None
    )
    if "env" not in args:  # rl-zoo3's repo names are ALGO-ENV
        algo, _, env = repo_id.split("/")[1].partition("-")
        args = {"algo": algo, "env": env, **args}
    return _zoo_run(blob_path.read_bytes(), config, args, env_kwargs, source)
