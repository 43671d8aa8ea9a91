"""A plain torch Q-network as an agent: a factory named by import path and a weights file.

CleanRL-style code has no SB3 around its network: an ``nn.Module`` maps a (B, *obs_shape)
float32 batch to (B, n_actions) Q-values, and ``torch.save(q.state_dict(), "q.pt")`` keeps its
weights. ccalib takes such an agent as

- ``factory``: ``"package.module:name"``, a callable importable where the jobs run (installed
  or on ``PYTHONPATH``) returning the untrained module; it is called with the env's
  ``(observation_space, action_space)`` when it takes two arguments, with none otherwise;
- ``weights``: the state_dict file, read with ``torch.load(..., weights_only=True)`` (tensors
  only: a weights file cannot run code) and loaded strictly;
- ``gamma``: the discount it was trained with (the TD targets of calibration use it).

:func:`pack` checks all three (the factory imports and builds a module, the weights fit it,
a batch of the env's observations gives (B, n_actions) finite Q-values) and writes one
deterministic zip, the agent's bytes: ``qnet.json`` (format, factory, gamma, the spaces) and
``weights.pt`` (the file's bytes unchanged). Its sha256 is the agent's identity in every job
key. :func:`build` rebuilds the module from those bytes.

CC-NN's ``features: embedding`` needs the network's penultimate activations as Linear + ReLU
layers (:func:`mlp_layers`): a module that is, or holds as one attribute, an ``nn.Sequential``
of (optionally ``Flatten``,) Linear, ReLU, ..., Linear computing the whole forward.
"""

from __future__ import annotations

import importlib
import inspect
import io
import json
import math
import zipfile
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np
import torch as th

FORMAT = "ccalib-qnet/1"
# the same container holding an SB3 agent's online network as data (ccalib.agents.inference)
INFERENCE_FORMAT = "ccalib-sb3-qnet/1"
MANIFEST = "qnet.json"
WEIGHTS = "weights.pt"
_EPOCH = (1980, 1, 1, 0, 0, 0)  # a fixed zip timestamp: the same inputs give the same bytes


@dataclass(frozen=True)
class QNetInfo:
    """What a packed torch Q-network says about itself (``qnet.json``)."""

    factory: str
    gamma: float
    observation_space: gym.spaces.Box
    action_space: gym.spaces.Discrete


def packed_format(blob: bytes) -> str | None:
    """The ``format`` of a zip holding ``qnet.json`` and ``weights.pt`` (:func:`write_packed`:
    a torch Q-network of :func:`pack`, or an agent's inference weights of
    :mod:`ccalib.agents.inference`), or None for any other bytes."""
    try:
        with zipfile.ZipFile(io.BytesIO(blob)) as z:
            if MANIFEST not in z.namelist():
                return None
            manifest = json.loads(z.read(MANIFEST))
    except (zipfile.BadZipFile, OSError, ValueError, EOFError, RuntimeError):
        return None
    fmt = manifest.get("format") if isinstance(manifest, dict) else None
    return str(fmt) if fmt is not None else ""


def is_qnet(blob: bytes) -> bool:
    """True when ``blob`` is a zip written by :func:`pack` (or one that claims to be)."""
    fmt = packed_format(blob)
    return fmt is not None and fmt != INFERENCE_FORMAT


def write_packed(manifest: dict[str, Any], weights: bytes) -> bytes:
    """One deterministic zip (stored, fixed timestamps): ``qnet.json`` (``manifest`` as
    sorted JSON) and ``weights.pt`` (``weights``, a torch file); the same inputs give the
    same bytes."""
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w", compression=zipfile.ZIP_STORED) as z:
        for entry, data in (
            (MANIFEST, json.dumps(manifest, sort_keys=True).encode()),
            (WEIGHTS, weights),
        ):
            z.writestr(zipfile.ZipInfo(entry, date_time=_EPOCH), data)
    return buffer.getvalue()


def read_packed(blob: bytes, name: str, fmt: str) -> tuple[dict[str, Any], bytes]:
    """(``qnet.json`` parsed, ``weights.pt``'s bytes) of a :func:`write_packed` zip of format
    ``fmt``; ValueError naming ``name`` otherwise."""
    try:
        with zipfile.ZipFile(io.BytesIO(blob)) as z:
            manifest = json.loads(z.read(MANIFEST))
            weights = z.read(WEIGHTS)
    except (zipfile.BadZipFile, KeyError, OSError, ValueError, EOFError, RuntimeError) as exc:
        raise ValueError(f"{name} is not a packed Q-network ({fmt}): {exc}") from None
    if not isinstance(manifest, dict) or manifest.get("format") != fmt:
        found = manifest.get("format") if isinstance(manifest, dict) else None
        raise ValueError(f"{name} has format {found!r}; allowed: {fmt!r}")
    return manifest, weights


def _bounds(a: np.ndarray) -> Any:
    """One number when every entry is equal, else the nested list (JSON; inf as Infinity)."""
    flat = np.asarray(a, dtype=np.float64).ravel()
    return float(flat[0]) if flat.size and (flat == flat[0]).all() else a.tolist()


def _box_json(space: gym.spaces.Box) -> dict[str, Any]:
    return {"shape": list(space.shape), "dtype": str(space.dtype),
            "low": _bounds(space.low), "high": _bounds(space.high)}  # fmt: skip


def _box(data: dict[str, Any]) -> gym.spaces.Box:
    shape = tuple(int(n) for n in data["shape"])
    dtype = np.dtype(data["dtype"])
    low = np.broadcast_to(np.asarray(data["low"], dtype=dtype), shape)
    high = np.broadcast_to(np.asarray(data["high"], dtype=dtype), shape)
    return gym.spaces.Box(low=low.copy(), high=high.copy(), shape=shape, dtype=dtype)  # type: ignore[arg-type]


def import_factory(path: str) -> Callable[..., Any]:
    """The callable at ``"package.module:name"``; ValueError naming ``path`` and why not."""
    module_name, sep, attr = path.partition(":")
    if not sep or not module_name or not attr:
        raise ValueError(f"factory {path!r} is not an import path; allowed: 'package.module:name'")
    try:
        module = importlib.import_module(module_name)
    except Exception as exc:  # noqa: BLE001 — any failure to import is the factory's
        raise ValueError(
            f"factory {path!r} does not import: {type(exc).__name__}: {exc} (it must be "
            "installed or on PYTHONPATH where the jobs run)"
        ) from None
    target: Any = module
    for part in attr.split("."):
        target = getattr(target, part, None)
    if not callable(target):
        raise ValueError(f"factory {path!r}: {module_name} has no callable {attr!r}")
    return target


def _make_module(factory: str, obs_space: gym.Space, act_space: gym.Space) -> th.nn.Module:
    """``factory(observation_space, action_space)`` (or ``factory()``), checked to be a module."""
    make = import_factory(factory)
    try:
        takes_spaces = len(inspect.signature(make).parameters) >= 2
    except (TypeError, ValueError):  # a builtin without a signature
        takes_spaces = False
    try:
        module = make(obs_space, act_space) if takes_spaces else make()
    except Exception as exc:  # noqa: BLE001 — the user's factory failed
        raise ValueError(f"factory {factory!r} failed: {type(exc).__name__}: {exc}") from None
    if not isinstance(module, th.nn.Module):
        raise ValueError(
            f"factory {factory!r} returned a {type(module).__name__}; allowed: a torch.nn.Module"
        )
    return module


def _load_weights(module: th.nn.Module, weights: bytes, factory: str, name: str) -> None:
    """Load the state_dict in ``weights`` strictly; ValueError naming the file and the misfit."""
    try:
        state = th.load(io.BytesIO(weights), map_location="cpu", weights_only=True)
    except Exception as exc:  # noqa: BLE001 — not a torch file, or holds more than tensors
        raise ValueError(
            f"{name} is not a torch weights file readable with weights_only=True: "
            f"{type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}"
        ) from None
    if isinstance(state, th.nn.Module) or not isinstance(state, dict):
        raise ValueError(f"{name} holds a {type(state).__name__}; allowed: a state_dict")
    try:
        module.load_state_dict(state, strict=True)
    except RuntimeError as exc:
        detail = " ".join(str(exc).split())
        raise ValueError(
            f"{name} does not fit the network of factory {factory!r}: {detail}"
        ) from None


def q_function(
    module: th.nn.Module, obs_shape: tuple[int, ...]
) -> Callable[[np.ndarray], np.ndarray]:
    """(B, *obs_shape) or (B, prod(obs_shape)) float32 -> (B, n_actions) float32 Q-values of
    ``module`` under ``torch.inference_mode``."""
    size = int(np.prod(obs_shape))

    def q_fn(obs: np.ndarray) -> np.ndarray:
        batch = np.asarray(obs, dtype=np.float32)
        if batch.ndim == 2 and batch.shape[1] == size and len(obs_shape) != 1:
            batch = batch.reshape(len(batch), *obs_shape)
        if batch.shape[1:] != obs_shape:
            allowed = ", ".join(map(str, obs_shape))
            raise ValueError(f"obs has shape {batch.shape}; allowed: (B, {allowed}) or (B, {size})")
        with th.inference_mode():
            return module(th.as_tensor(batch)).float().cpu().numpy()

    return q_fn


def _check_forward(
    module: th.nn.Module, obs_space: gym.spaces.Box, n_actions: int, factory: str
) -> None:
    """ValueError unless a batch of 2 observations gives (2, n_actions) finite Q-values."""
    rng = np.random.default_rng(0)
    low = np.nan_to_num(obs_space.low.astype(np.float64), neginf=-1.0, posinf=1.0)
    high = np.nan_to_num(obs_space.high.astype(np.float64), neginf=-1.0, posinf=1.0)
    obs = rng.uniform(np.minimum(low, high), np.maximum(low, high), size=(2, *obs_space.shape))
    try:
        q = q_function(module, tuple(obs_space.shape))(obs.astype(np.float32))
    except Exception as exc:  # noqa: BLE001 — the network cannot take the env's observations
        raise ValueError(
            f"factory {factory!r}'s network fails on observations of shape "
            f"(B, {', '.join(map(str, obs_space.shape))}): {type(exc).__name__}: {exc}"
        ) from None
    if q.shape != (2, n_actions) or not np.isfinite(q).all():
        raise ValueError(
            f"factory {factory!r}'s network maps (2, {', '.join(map(str, obs_space.shape))}) "
            f"observations to {q.shape}; allowed: (2, {n_actions}) finite Q-values"
        )


def pack(
    factory: str,
    weights: bytes,
    gamma: float,
    observation_space: gym.Space,
    action_space: gym.Space,
    name: str = "weights",
) -> bytes:
    """The agent bytes of a torch Q-network (module docstring), after checking the factory,
    the weights and a forward pass on the env's spaces; ValueError naming what fails."""
    if not isinstance(observation_space, gym.spaces.Box):
        raise ValueError(f"observation space {observation_space}; allowed: a Box")
    if not isinstance(action_space, gym.spaces.Discrete):
        raise ValueError(f"action space {action_space}; allowed: Discrete")
    if not (isinstance(gamma, int | float) and 0.0 < float(gamma) <= 1.0 and math.isfinite(gamma)):
        raise ValueError(f"gamma={gamma!r}; allowed: a number in (0, 1]")
    module = _make_module(factory, observation_space, action_space)
    _load_weights(module, weights, factory, name)
    module.eval()
    _check_forward(module, observation_space, int(action_space.n), factory)
    manifest = {
        "format": FORMAT,
        "factory": factory,
        "gamma": float(gamma),
        "observation_space": _box_json(observation_space),
        "n_actions": int(action_space.n),
    }
    return write_packed(manifest, weights)


def _entries(blob: bytes, name: str) -> tuple[dict[str, Any], bytes]:
    return read_packed(blob, name, FORMAT)


def read_info(blob: bytes, name: str = "model") -> QNetInfo:
    """The :class:`QNetInfo` of packed bytes; ValueError naming ``name`` when unreadable."""
    manifest, _ = _entries(blob, name)
    return QNetInfo(
        factory=manifest["factory"],
        gamma=float(manifest["gamma"]),
        observation_space=_box(manifest["observation_space"]),
        action_space=gym.spaces.Discrete(int(manifest["n_actions"])),
    )


def build(blob: bytes, name: str = "model") -> tuple[th.nn.Module, QNetInfo]:
    """The module of packed bytes, weights loaded, in eval mode, and its :class:`QNetInfo`."""
    manifest, weights = _entries(blob, name)
    info = read_info(blob, name)
    module = _make_module(info.factory, info.observation_space, info.action_space)
    _load_weights(module, weights, info.factory, name)
    return module.eval(), info


def mlp_layers(
    module: th.nn.Module, obs_shape: tuple[int, ...]
) -> list[tuple[np.ndarray, np.ndarray]]:
    """(weight (out, in), bias (out,)) float32 arrays of the hidden Linear layers of an MLP
    Q-network: ``module`` itself or its one ``nn.Sequential`` attribute, laid out as
    [Flatten,] Linear, ReLU, ..., Linear, and computing ``module``'s whole forward on
    (B, *obs_shape) observations (checked on a batch). ValueError naming the module otherwise."""
    candidates = [module] if isinstance(module, th.nn.Sequential) else [
        m for m in module.children() if isinstance(m, th.nn.Sequential)
    ]  # fmt: skip
    seq = candidates[0] if len(candidates) == 1 else th.nn.Sequential()
    layers = list(seq)
    if layers and isinstance(layers[0], th.nn.Flatten):
        layers = layers[1:]
    hidden = layers[:-1]
    ok = bool(hidden) and isinstance(layers[-1], th.nn.Linear) and len(hidden) % 2 == 0
    ok = ok and all(
        isinstance(lin, th.nn.Linear) and isinstance(act, th.nn.ReLU)
        for lin, act in zip(hidden[::2], hidden[1::2], strict=True)
    )
    if ok:
        x = th.as_tensor(np.random.default_rng(0).normal(size=(4, *obs_shape)), dtype=th.float32)
        with th.inference_mode():
            ok = th.allclose(module(x), seq(x.reshape(4, -1)), atol=1e-5)
    if not ok:
        raise ValueError(
            "features='embedding' needs an MLP Q-network (an nn.Sequential of Linear + ReLU "
            f"layers ending in a Linear that computes the forward), got {type(module).__name__}: "
            f"{module}"
        )
    linears: list[th.nn.Linear] = hidden[::2]  # type: ignore[assignment]  # checked above
    return [
        (lin.weight.detach().cpu().numpy().astype(np.float32),
         lin.bias.detach().cpu().numpy().astype(np.float32))
        for lin in linears
    ]  # fmt: skip


# ---- an SB3 agent's inference weights (written by ccalib.agents.inference.pack) ----


def is_inference(blob: bytes) -> bool:
    """True when ``blob`` is an agent's inference weights (:mod:`ccalib.agents.inference`)."""
    return packed_format(bytes(blob)) == INFERENCE_FORMAT


def online_prefix(state: dict[str, th.Tensor]) -> str:
    """``q_net`` or ``quantile_net``: the online network's name in a policy's state_dict."""
    return "quantile_net" if any(k.startswith("quantile_net.") for k in state) else "q_net"


def inference_data(blob: bytes, name: str) -> dict[str, Any]:
    """The SB3 ``data`` fields of inference weights (read as an SB3 zip's ``data`` entry)."""
    manifest, _ = read_packed(bytes(blob), name, INFERENCE_FORMAT)
    data = manifest.get("data")
    if not isinstance(data, dict):
        raise ValueError(f"{name}: {MANIFEST} has no 'data' object")
    return data


def inference_weights(blob: bytes, name: str) -> dict[str, th.Tensor]:
    """The policy's ``state_dict`` of inference weights: the online network's tensors (read
    with ``weights_only=True``) and the target network's, a copy of them (it changes no
    Q-value). ValueError naming ``name`` for anything else in ``weights.pt``."""
    _, raw = read_packed(bytes(blob), name, INFERENCE_FORMAT)
    try:
        state = th.load(io.BytesIO(raw), map_location="cpu", weights_only=True)
    except Exception as exc:  # noqa: BLE001 — torch raises many kinds for a bad or unsafe file
        raise ValueError(
            f"{name}: {WEIGHTS} is not readable with weights_only=True: "
            f"{type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}"
        ) from None
    if not isinstance(state, dict) or not all(
        isinstance(k, str) and isinstance(v, th.Tensor) for k, v in state.items()
    ):
        raise ValueError(f"{name}: {WEIGHTS} is not a state_dict of tensors")
    prefix = online_prefix(state)
    if not state or not all(k.startswith(prefix + ".") for k in state):
        raise ValueError(
            f"{name}: {WEIGHTS} holds {sorted(state)[:3]}; allowed: the online network's "
            "tensors only (q_net.* or quantile_net.*)"
        )
    target = {prefix + "_target" + k[len(prefix) :]: v.clone() for k, v in state.items()}
    return {**state, **target}
