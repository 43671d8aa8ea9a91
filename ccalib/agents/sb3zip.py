"""A stable-baselines3 DQN or sb3-contrib QR-DQN zip read as data: its JSON fields and its
weights, never a pickle.

An SB3 zip (``stable_baselines3.common.save_util.save_to_zip_file``) holds a ``data`` entry
(JSON), ``policy.pth`` (the policy's ``state_dict``), ``policy.optimizer.pth`` and
``pytorch_variables.pth`` (torch files) and two text entries. In ``data`` every object JSON
cannot hold (a space, a schedule, a class, ``policy_kwargs`` with a class in it) is a dict with
``":serialized:"``, a base64 cloudpickle, and beside it the object's first-level attributes as
JSON or as their ``str()`` (``data_to_json``). SB3's own loader unpickles those: opening a model
file would run whatever code it carries. This module never does. It rebuilds what ccalib needs
from the readable fields only:

- ``observation_space``: a ``Box`` of any shape and dtype from ``dtype``, ``_shape`` (or
  ``shape``), ``low``, ``high`` (numpy's text of the arrays; a space compares with
  ``np.allclose``, as gymnasium's ``Box``). numpy summarises an array of more than 1,000
  values (``[[0 0 0 ... 0 0 0] ...]``): such a bound is rebuilt when every value shown is the
  same (an image's 0 and 255), the values not shown taken to be that one too;
- ``action_space``: a ``Discrete`` from ``n``, ``start``, ``dtype``;
- ``policy_class``: told by ``__module__`` and the class name in its ``__init__`` field, one of
  :data:`POLICIES`: SB3 DQN's ``MlpPolicy`` (``DQNPolicy``) and ``CnnPolicy``, sb3-contrib
  QR-DQN's ``MlpPolicy`` (``QRDQNPolicy``) and ``CnnPolicy``;
- ``policy_kwargs``: JSON, or the readable items beside the pickle (``net_arch``,
  ``n_quantiles``, and classes such as ``activation_fn`` by name from a fixed list of torch and
  SB3 classes);
- ``gamma``, ``ccalib_algo`` and the plain-number hyperparameters: JSON.

:func:`build_model` constructs the DQN of ``algo`` (or sb3-contrib's ``QRDQN``, imported only
for a QR-DQN zip) with those spaces and keyword arguments (no env) and loads ``policy.pth``
with ``torch.load(..., weights_only=True)``: the Q-values are those of SB3's ``load`` bit for
bit. The optimiser state is not loaded: a loaded agent is a frozen Q-function (calibration is
post hoc). Everything else in the zip (``lr_schedule``, ``_last_obs``, the replay buffer class,
...) is never read. A zip whose needed field exists only as a pickle is refused with a
``ValueError`` naming the entry and the field.
"""

from __future__ import annotations

import importlib
import io
import json
import math
import re
import zipfile
from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np
import torch as th
from stable_baselines3.common import torch_layers
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm

from ccalib.agents import torchnet
from ccalib.agents.algorithms import ALGO_CLASSES

SERIALIZED = ":serialized:"
DATA = "data"  # the zip entry of the class parameters (JSON)
WEIGHTS = "policy.pth"  # the zip entry of the policy's state_dict (torch)
QRDQN = "qrdqn"  # the algorithm name of sb3-contrib's QR-DQN (as rl-zoo3 spells it)
POLICIES: dict[tuple[str, str], tuple[str, str]] = {
    ("stable_baselines3.dqn.policies", "DQNPolicy"): ("dqn", "MlpPolicy"),
    ("stable_baselines3.dqn.policies", "CnnPolicy"): ("dqn", "CnnPolicy"),
    ("sb3_contrib.qrdqn.policies", "QRDQNPolicy"): (QRDQN, "MlpPolicy"),
    ("sb3_contrib.qrdqn.policies", "CnnPolicy"): (QRDQN, "CnnPolicy"),
}
"""(``__module__``, class) of a policy ccalib reads -> (algorithm family, SB3's policy alias);
the family "dqn" is SB3's DQN and ccalib's subclasses of it (told by ``ccalib_algo``)."""
SUPPORTED = (
    "supported: stable-baselines3 DQN zips (ccalib's Double DQN and CQL-DQN included) and "
    "sb3-contrib QR-DQN zips, with policy MlpPolicy or CnnPolicy"
)
# fields of data only an algorithm of SB3 or sb3-contrib writes, telling it in a refusal
ALGO_FIELDS = (("clip_range", "PPO"), ("cg_max_steps", "TRPO"), ("gae_lambda", "A2C"))
BOX_TYPES = ("gymnasium.spaces.box.Box", "gym.spaces.box.Box")
DISCRETE_TYPES = ("gymnasium.spaces.discrete.Discrete", "gym.spaces.discrete.Discrete")
MAX_OBS_SIZE = 2**22  # values in an observation (a 1024 x 1024 x 4 image): bounds the arrays built
# hyperparameters taken from the JSON when they are plain numbers: none changes a Q-value
NUMBERS = ("learning_rate", "learning_starts", "batch_size", "tau", "gradient_steps",
           "target_update_interval", "exploration_fraction", "exploration_initial_eps",
           "exploration_final_eps", "max_grad_norm", "cql_beta")  # fmt: skip
# policy_kwargs items that name a class: where the class may come from
CLASS_SOURCES: dict[str, tuple[str, ...]] = {
    "activation_fn": ("torch.nn.modules.activation",),
    "features_extractor_class": ("stable_baselines3.common.torch_layers",),
    "optimizer_class": ("torch.optim.",),
}
EXTRACTORS = (torch_layers.FlattenExtractor, torch_layers.NatureCNN)  # the ones ccalib rebuilds
PLAIN_KWARGS = ("net_arch", "n_quantiles", "normalize_images", "features_extractor_kwargs",
                "optimizer_kwargs")  # fmt: skip
_CLASS_TEXT = re.compile(r"<class '([A-Za-z_][\w.]*)\.([A-Za-z_]\w*)'>")


@dataclass(frozen=True)
class ZipData:
    """What ccalib reads of an SB3 zip's ``data`` entry, every value rebuilt from JSON.

    ``algo``: ``dqn`` (or ccalib's ``ddqn`` / ``cql``) or ``qrdqn``; ``policy``: SB3's alias of
    the policy class, ``MlpPolicy`` or ``CnnPolicy``."""

    algo: str
    gamma: float
    observation_space: gym.spaces.Box
    action_space: gym.spaces.Discrete
    policy_kwargs: dict[str, Any] = field(default_factory=dict)
    numbers: dict[str, float | int] = field(default_factory=dict)
    policy: str = "MlpPolicy"


def _unreadable(name: str, why: str) -> ValueError:
    return ValueError(f"model blob for {name!r} is not a readable stable-baselines3 zip ({why})")


def _pickle_only(name: str, key: str, needs: str) -> ValueError:
    return ValueError(
        f"{name}: zip entry {DATA!r} holds {key!r} only as a pickle ({SERIALIZED!r}), without "
        f"the readable fields {needs}; ccalib never unpickles a model file (a pickle can run "
        "any code)"
    )


def _archive(blob: bytes, name: str) -> zipfile.ZipFile:
    try:
        return zipfile.ZipFile(io.BytesIO(blob))
    except (zipfile.BadZipFile, OSError, ValueError) as e:
        raise _unreadable(name, f"not a zip: {e}") from None


def _entry(archive: zipfile.ZipFile, entry: str, name: str) -> bytes:
    try:
        return archive.read(entry)
    except KeyError:
        raise _unreadable(name, f"no {entry!r} entry") from None
    except (zipfile.BadZipFile, OSError, ValueError, EOFError, RuntimeError) as e:
        raise _unreadable(name, f"entry {entry!r}: {e}") from None


def read_json(blob: bytes, name: str) -> dict[str, Any]:
    """The zip's ``data`` entry as parsed JSON (nothing deserialised); of an agent's
    inference weights (:mod:`ccalib.agents.inference`), the fields they keep of it."""
    if torchnet.is_inference(blob):
        return torchnet.inference_data(blob, name)
    with _archive(blob, name) as archive:
        if DATA not in archive.namelist():
            raise ValueError(f"model blob for {name!r} has no model data (no {DATA!r} entry)")
        raw = _entry(archive, DATA, name)
    try:
        data = json.loads(raw.decode())
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        raise _unreadable(name, f"entry {DATA!r} is not JSON: {e}") from None
    if not isinstance(data, dict):
        raise _unreadable(name, f"entry {DATA!r} is a JSON {type(data).__name__}, not an object")
    return data


def _type_name(item: dict[str, Any]) -> str:
    """``"gymnasium.spaces.box.Box"`` of ``{":type:": "<class 'gymnasium.spaces.box.Box'>"}``."""
    match = _CLASS_TEXT.fullmatch(str(item.get(":type:", "")))
    return f"{match.group(1)}.{match.group(2)}" if match else str(item.get(":type:"))


def _array(text: Any, dtype: np.dtype, shape: tuple[int, ...], what: str, name: str) -> np.ndarray:
    """An array of ``shape`` from numpy's ``str()`` of it (SB3 writes an attribute JSON cannot
    hold so), or from numpy's summary of a constant one (``[0 0 0 ... 0 0 0]``)."""
    if isinstance(text, int | float) and not isinstance(text, bool):
        return np.full(shape, text, dtype=dtype)
    if not isinstance(text, str):
        raise ValueError(
            f"{name}: zip entry {DATA!r} field {what} is {str(text)[:60]!r}; allowed: the text "
            "of an array"
        )
    summarised = "..." in text
    arr = _values(text.replace("...", " "), dtype, what, name)
    if summarised:
        if arr.size == 0 or not np.all(arr == arr[0]):
            raise ValueError(
                f"{name}: zip entry {DATA!r} field {what} is {text[:60]!r}; allowed: the full "
                "text of the array, or numpy's summary (with '...') of a constant one (a "
                "summarised array of different values cannot be rebuilt)"
            )
        return np.full(shape, arr[0], dtype=dtype)
    if arr.size != math.prod(shape):
        raise ValueError(
            f"{name}: zip entry {DATA!r} field {what} has {arr.size} values; its shape "
            f"{shape} needs {math.prod(shape)}"
        )
    return arr.reshape(shape)


def _values(text: str, dtype: np.dtype, what: str, name: str) -> np.ndarray:
    """The (n,) values of ``dtype`` written in ``text`` (numbers, or True / False)."""
    tokens = text.replace("[", " ").replace("]", " ").replace(",", " ").split()
    try:
        if dtype.kind == "b":
            values: list[Any] = [{"True": True, "False": False}[t] for t in tokens]
        else:
            values = [float(t) for t in tokens]
        out = np.asarray(values, dtype=np.float64 if dtype.kind != "b" else bool)
        if dtype.kind in "iu" and not np.all(np.isfinite(out) & (out == np.round(out))):
            raise ValueError("not integers")
        return out.astype(dtype)
    except (KeyError, ValueError) as e:
        raise ValueError(f"{name}: zip entry {DATA!r} field {what} is not an array ({e})") from None


def _dtype(value: Any, what: str, name: str, kinds: str) -> np.dtype:
    try:
        dtype = np.dtype(str(value))
    except TypeError:
        dtype = None
    if dtype is None or dtype.kind not in kinds:
        raise ValueError(
            f"{name}: zip entry {DATA!r} field {what} is {value!r}; allowed: a numpy dtype name "
            f"of kind {', '.join(kinds)}"
        )
    return dtype


def _int(value: Any, what: str, name: str) -> int:
    """An integer written as JSON or as the text of a numpy integer (``"2"``)."""
    if isinstance(value, int) and not isinstance(value, bool):
        return value
    if isinstance(value, str) and re.fullmatch(r"-?\d+", value.strip()):
        return int(value)
    raise ValueError(f"{name}: zip entry {DATA!r} field {what} is {value!r}; allowed: an integer")


def box_space(item: Any, key: str, name: str) -> gym.spaces.Box:
    """The ``Box`` of ``data[key]`` from its readable fields."""
    if not isinstance(item, dict):
        raise ValueError(f"{name}: zip entry {DATA!r} field {key!r} is {item!r}; allowed: a Box")
    kind = _type_name(item)
    if SERIALIZED in item and item.keys() <= {":type:", SERIALIZED}:
        raise _pickle_only(name, key, "dtype, _shape, low and high")
    if kind not in BOX_TYPES:
        raise ValueError(
            f"{name}: zip entry {DATA!r} field {key!r} is a {kind}; allowed: a Box (of any shape)"
        )
    shape_field = "_shape" if "_shape" in item else "shape"
    if not {"dtype", "low", "high", shape_field} <= item.keys():
        raise _pickle_only(name, key, "dtype, _shape, low and high")
    shape = item[shape_field]
    if not isinstance(shape, list) or not all(isinstance(n, int) and n >= 0 for n in shape):
        raise ValueError(
            f"{name}: zip entry {DATA!r} field {key}.{shape_field} is {shape!r}; allowed: a "
            "list of sizes"
        )
    if math.prod(shape) > MAX_OBS_SIZE:
        raise ValueError(
            f"{name}: zip entry {DATA!r} field {key}.{shape_field} is {shape}, "
            f"{math.prod(shape)} values; allowed: at most {MAX_OBS_SIZE}"
        )
    dtype = _dtype(item["dtype"], f"{key}.dtype", name, "fiub")
    low = _array(item["low"], dtype, tuple(shape), f"{key}.low", name)
    high = _array(item["high"], dtype, tuple(shape), f"{key}.high", name)
    try:
        return gym.spaces.Box(low=low, high=high, shape=tuple(shape), dtype=dtype.type)
    except (ValueError, TypeError, AssertionError) as e:
        raise ValueError(
            f"{name}: zip entry {DATA!r} field {key!r} is not a valid Box ({e})"
        ) from None


def discrete_space(item: Any, key: str, name: str) -> gym.spaces.Discrete:
    """The ``Discrete`` of ``data[key]`` from its readable fields."""
    if not isinstance(item, dict):
        raise ValueError(f"{name}: zip entry {DATA!r} field {key!r} is {item!r}; allowed: Discrete")
    kind = _type_name(item)
    if SERIALIZED in item and item.keys() <= {":type:", SERIALIZED}:
        raise _pickle_only(name, key, "n (and start, dtype)")
    if kind not in DISCRETE_TYPES:
        raise ValueError(
            f"{name}: zip entry {DATA!r} field {key!r} is a {kind}; allowed: a Discrete (DQN's "
            "action space)"
        )
    if "n" not in item:
        raise _pickle_only(name, key, "n (and start, dtype)")
    n = _int(item["n"], f"{key}.n", name)
    start = _int(item.get("start", 0), f"{key}.start", name)
    dtype = _dtype(item.get("dtype", "int64"), f"{key}.dtype", name, "iu")
    if n < 1:
        raise ValueError(f"{name}: zip entry {DATA!r} field {key}.n is {n}; allowed: >= 1")
    return gym.spaces.Discrete(n, start=start, dtype=dtype.type)


def read_policy_class(item: Any, data: dict[str, Any], name: str) -> tuple[str, str]:
    """(algorithm family, SB3 policy alias) of ``data["policy_class"]`` (:data:`POLICIES`) from
    its readable fields; ValueError naming the zip's policy and algorithm otherwise."""
    if isinstance(item, str) and item in ("MlpPolicy", "DQNPolicy", "CnnPolicy"):
        return "dqn", "CnnPolicy" if item == "CnnPolicy" else "MlpPolicy"
    fields = item if isinstance(item, dict) else {}
    module = fields.get("__module__")
    init = re.match(r"<function (\w+)\.__init__", str(fields.get("__init__", "")))
    if module is None or init is None:
        if SERIALIZED in fields:
            raise _pickle_only(name, "policy_class", "__module__ and __init__")
        raise ValueError(f"{name}: zip entry {DATA!r} has no readable 'policy_class'")
    cls = init.group(1)
    if (module, cls) not in POLICIES:
        algo = _algorithm_of(str(module), data)
        raise ValueError(
            f"{name} is not a stable-baselines3 DQN model with an MLP policy or a CNN policy, "
            f"nor an sb3-contrib QR-DQN model: it {f'is a {algo} model with' if algo else 'has'}"
            f" policy {cls} of {module}; {SUPPORTED}"
        )
    return POLICIES[(module, cls)]


def _algorithm_of(module: str, data: dict[str, Any]) -> str | None:
    """The algorithm a policy's module names (``stable_baselines3.sac.policies``: SAC), or, for
    SB3's shared actor-critic policies, the one whose fields ``data`` has (PPO, A2C, ...)."""
    parts = module.split(".")  # e.g. stable_baselines3.sac.policies
    if (
        len(parts) == 3
        and parts[0] in ("stable_baselines3", "sb3_contrib")
        and parts[1] != "common"
    ):
        return parts[1].upper()
    return next((algo for key, algo in ALGO_FIELDS if key in data), None)


def _class_from_text(text: Any, key: str, name: str) -> type:
    """A class that ``policy_kwargs[key]`` names (``"<class 'torch.nn....Tanh'>"``), from
    :data:`CLASS_SOURCES` only: nothing is imported."""
    match = _CLASS_TEXT.fullmatch(str(text))
    sources = CLASS_SOURCES[key]
    if match is not None:
        module, cls_name = match.groups()
        if any(module == s or (s.endswith(".") and module.startswith(s)) for s in sources):
            owner = {"activation_fn": th.nn, "features_extractor_class": torch_layers,
                     "optimizer_class": th.optim}[key]  # fmt: skip
            found = getattr(owner, cls_name, None)
            if isinstance(found, type) and found.__module__ == module:
                return found
    raise ValueError(
        f"{name}: zip entry {DATA!r} field policy_kwargs.{key} is {text!r}; allowed: a class "
        f"of {' or '.join(s.rstrip('.') for s in sources)}, named in the readable field"
    )


def policy_kwargs(item: Any, name: str) -> dict[str, Any]:
    """``data["policy_kwargs"]`` from JSON, or from the readable items beside its pickle."""
    if item is None:
        return {}
    if not isinstance(item, dict):
        raise ValueError(
            f"{name}: zip entry {DATA!r} field policy_kwargs is {item!r}; allowed: a dict"
        )
    readable = {k: v for k, v in item.items() if k not in (":type:", SERIALIZED)}
    if SERIALIZED in item and not readable:
        raise _pickle_only(name, "policy_kwargs", "of its items (net_arch, ...)")
    out: dict[str, Any] = {}
    for key, value in readable.items():
        if key == "device":  # SB3's load drops it too
            continue
        if key in CLASS_SOURCES:
            out[key] = _class_from_text(value, key, name)
        elif key in PLAIN_KWARGS:
            out[key] = _plain_kwarg(key, value, name)
        else:
            raise ValueError(
                f"{name}: zip entry {DATA!r} field policy_kwargs.{key} is not one ccalib "
                f"rebuilds without unpickling; allowed: {', '.join((*PLAIN_KWARGS, *CLASS_SOURCES))}"
            )
    return out


def _plain_kwarg(key: str, value: Any, name: str) -> Any:
    ok = {
        "net_arch": isinstance(value, list) and all(_size(n) for n in value),
        "n_quantiles": _size(value),
        "normalize_images": isinstance(value, bool),
        "features_extractor_kwargs": isinstance(value, dict),
        "optimizer_kwargs": isinstance(value, dict),
    }[key]
    if not ok:
        allowed = {"net_arch": "a list of layer sizes", "n_quantiles": "an integer >= 1",
                   "normalize_images": "true or false"}  # fmt: skip
        raise ValueError(
            f"{name}: zip entry {DATA!r} field policy_kwargs.{key} is {value!r}; allowed: "
            f"{allowed.get(key, 'a JSON object')}"
        )
    return value


def _size(value: Any) -> bool:
    """Whether ``value`` is a JSON integer >= 1."""
    return isinstance(value, int) and not isinstance(value, bool) and value > 0


def _number(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)


def read_data(blob: bytes, name: str) -> ZipData:
    """The :class:`ZipData` of an SB3 DQN or sb3-contrib QR-DQN zip; ValueError naming
    ``name``, the zip entry and the field otherwise (not a zip, no ``data``, another algorithm
    or policy, a needed field only a pickle, a QR-DQN zip without sb3-contrib installed)."""
    data = read_json(bytes(blob), name)
    if "observation_space" not in data or "action_space" not in data:
        raise ValueError(
            f"model blob for {name!r} has no model data (observation/action spaces missing)"
        )
    family, policy = read_policy_class(data.get("policy_class"), data, name)
    gamma = data.get("gamma", 0.99)
    if not _number(gamma) or not 0 <= gamma <= 1:
        if isinstance(gamma, dict) and SERIALIZED in gamma:
            raise _pickle_only(name, "gamma", "(a number)")
        raise ValueError(
            f"{name}: zip entry {DATA!r} field gamma is {gamma!r}; allowed: a number in [0, 1]"
        )
    numbers = {k: data[k] for k in NUMBERS if _number(data.get(k))}
    return ZipData(
        algo=_algo(family, data, name),
        gamma=float(gamma),
        observation_space=box_space(data["observation_space"], "observation_space", name),
        action_space=discrete_space(data["action_space"], "action_space", name),
        policy_kwargs=policy_kwargs(data.get("policy_kwargs"), name),
        numbers=numbers,
        policy=policy,
    )


def _algo(family: str, data: dict[str, Any], name: str) -> str:
    """``qrdqn`` for a QR-DQN policy (sb3-contrib must be installed), else the DQN variant
    ``ccalib_algo`` names (``dqn`` for a plain SB3 DQN)."""
    if family == QRDQN:
        qrdqn_class(name)
        return QRDQN
    algo = data.get("ccalib_algo", "dqn")
    if algo not in ALGO_CLASSES:
        raise ValueError(
            f"{name}: zip entry {DATA!r} field ccalib_algo is {algo!r}; allowed: "
            f"{', '.join(ALGO_CLASSES)}"
        )
    return str(algo)


def qrdqn_class(name: str) -> type[OffPolicyAlgorithm]:
    """sb3-contrib's ``QRDQN``, imported on first use; ValueError saying what to install when
    sb3-contrib is missing."""
    try:
        contrib = importlib.import_module("sb3_contrib")
    except ImportError:
        raise ValueError(
            f"{name} is an sb3-contrib QR-DQN model: reading it needs the sb3-contrib package "
            "(pip install sb3-contrib)"
        ) from None
    cls: type[OffPolicyAlgorithm] = contrib.QRDQN
    return cls


def read_weights(blob: bytes, name: str) -> dict[str, th.Tensor]:
    """The policy's ``state_dict`` from ``policy.pth``, read with ``weights_only=True``; of an
    agent's inference weights, the online network's and a copy of it as the target's."""
    if torchnet.is_inference(bytes(blob)):
        return torchnet.inference_weights(bytes(blob), name)
    with _archive(bytes(blob), name) as archive:
        raw = _entry(archive, WEIGHTS, name)
    try:
        state = th.load(io.BytesIO(raw), map_location="cpu", weights_only=True)
    except Exception as e:  # noqa: BLE001 — torch raises many kinds for a bad or unsafe file
        raise _unreadable(name, f"entry {WEIGHTS!r}: {type(e).__name__}: {e}") from None
    if not isinstance(state, dict) or not all(
        isinstance(k, str) and isinstance(v, th.Tensor) for k, v in state.items()
    ):
        raise _unreadable(name, f"entry {WEIGHTS!r} is not a state_dict of tensors")
    return state


def _check_shapes(state: dict[str, th.Tensor], data: ZipData, name: str) -> None:
    """ValueError unless the layers of ``policy.pth`` have the sizes the ``data`` entry
    describes, checked before the network is built, so a zip cannot make ccalib allocate a
    network its weights do not have: the head's hidden layers ``net_arch`` (SB3's default: two
    of 64 after a flattening extractor, none after NatureCNN), its outputs (the actions, times
    ``n_quantiles`` for QR-DQN) and NatureCNN's last layer."""
    net = "quantile_net" if data.algo == QRDQN else "q_net"
    kwargs = data.policy_kwargs
    default = (
        torch_layers.NatureCNN if data.policy == "CnnPolicy" else torch_layers.FlattenExtractor
    )
    extractor = kwargs.get("features_extractor_class", default)
    if extractor not in EXTRACTORS:
        raise ValueError(
            f"{name}: zip entry {DATA!r} field policy_kwargs.features_extractor_class is "
            f"{extractor.__name__}; allowed: {', '.join(e.__name__ for e in EXTRACTORS)}"
        )
    cnn = extractor is torch_layers.NatureCNN
    found = re.compile(rf"{net}\.{net}\.(\d+)\.weight")
    layers = sorted((int(m.group(1)), v) for k, v in state.items() if (m := found.fullmatch(k)))
    sizes = [int(v.shape[0]) for _, v in layers if v.ndim == 2]
    net_arch = list(kwargs.get("net_arch", [] if cnn else [64, 64]))
    if sizes[:-1] != net_arch:
        raise ValueError(
            f"{name}: zip entry {WEIGHTS!r} has hidden layers {sizes[:-1]}, its {DATA!r} "
            f"entry says net_arch {net_arch}"
        )
    quantiles = int(kwargs.get("n_quantiles", 200)) if data.algo == QRDQN else 1
    outputs = int(data.action_space.n) * quantiles
    if sizes[-1:] != [outputs]:
        raise ValueError(
            f"{name}: zip entry {WEIGHTS!r} has outputs {sizes[-1:]}, its {DATA!r} entry says "
            f"{outputs} ({data.action_space.n} actions x {quantiles} quantiles)"
        )
    if cnn:
        _check_nature_cnn(state, data, net, name)


def _check_nature_cnn(state: dict[str, th.Tensor], data: ZipData, net: str, name: str) -> None:
    """ValueError unless NatureCNN's linear layer in ``policy.pth`` is (features_dim, the size
    of its three convolutions' output on the (C, H, W) observation)."""
    shape = tuple(data.observation_space.shape or ())
    height, width = shape[1:] if len(shape) == 3 else (0, 0)
    for kernel, stride in ((8, 4), (4, 2), (3, 1)):  # NatureCNN's convolutions, no padding
        height, width = (height - kernel) // stride + 1, (width - kernel) // stride + 1
        if min(height, width) < 1:
            raise ValueError(
                f"{name}: zip entry {DATA!r} field observation_space has shape {shape}; "
                "allowed for NatureCNN (CnnPolicy): (C, H, W) with H and W >= 36"
            )
    features_dim = data.policy_kwargs.get("features_extractor_kwargs", {}).get("features_dim", 512)
    want = (features_dim, 64 * height * width)
    weight = state.get(f"{net}.features_extractor.linear.0.weight")
    got = tuple(weight.shape) if weight is not None else None
    if got != want:
        raise ValueError(
            f"{name}: zip entry {WEIGHTS!r} has NatureCNN's linear layer {got}, its {DATA!r} "
            f"entry (observation shape {shape}, features_dim) says {want}"
        )


def build_model(blob: bytes, name: str, data: ZipData | None = None) -> OffPolicyAlgorithm:
    """The model of the zip's algorithm (a DQN, or sb3-contrib's QRDQN) with its weights, on
    the CPU, built from the readable fields and ``policy.pth`` only. Seeds nothing itself, but
    SB3 draws the initial weights (replaced) from torch's global RNG: call it under
    ``_isolated_global_state``."""
    data = data if data is not None else read_data(blob, name)
    state = read_weights(blob, name)
    _check_shapes(state, data, name)
    cls = qrdqn_class(name) if data.algo == QRDQN else ALGO_CLASSES[data.algo]
    numbers: dict[str, Any] = dict(data.numbers)
    if data.algo != "cql":
        numbers.pop("cql_beta", None)
    # no env, the network not built yet (as SB3's load does); a frozen Q-function: a
    # one-transition replay buffer
    model = cls(  # type: ignore[call-arg]  # every class here takes _init_setup_model
        data.policy, None, gamma=data.gamma, policy_kwargs=dict(data.policy_kwargs),  # type: ignore[arg-type]
        buffer_size=1, device="cpu", _init_setup_model=False, **numbers,
    )  # fmt: skip
    model.observation_space = data.observation_space
    model.action_space = data.action_space
    model.n_envs = 1
    try:
        model._setup_model()
        model.policy.load_state_dict(state, strict=True)
    except (RuntimeError, ValueError, TypeError, KeyError, AssertionError) as e:
        raise ValueError(
            f"{name}: zip entry {WEIGHTS!r} does not fit the network its {DATA!r} entry "
            f"describes ({str(e).splitlines()[0]})"
        ) from None
    return model
