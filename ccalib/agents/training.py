"""Train DQN-family agents deterministically and move them around as bytes.

``train`` builds the nominal env, constructs the SB3 model from a hyperparameter dict (see
``presets.resolve_hparams``), learns with one torch thread on the CPU, and captures SB3's
logger records in memory as the training curve. ``TrainedAgent`` wraps the model with the
batched Q-function adapter the calibrators and the evaluation engine use (docs/architecture.md#stable-public-interfaces).
"""

from __future__ import annotations

import contextlib
import io
import math
import random
import time
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, field
from typing import Any, cast

import gymnasium as gym
import numpy as np
import torch as th
from stable_baselines3 import DQN
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.logger import KVWriter, Logger
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm

from ccalib.agents.algorithms import ALGO_CLASSES
from ccalib.agents.presets import _check_algo, _check_env, validate_hparams
from ccalib.agents.randomise import Randomise, RandomisedShift, randomise_rng
from ccalib.agents.sb3zip import ZipData, read_data
from ccalib.agents.sb3zip import build_model as build_from_zip
from ccalib.envs.specs import check_physics

QFn = Callable[[np.ndarray], np.ndarray]
EnvFactory = Callable[[str, str], gym.Env]


class MemoryWriter(KVWriter):
    """SB3 logger output that keeps every numeric record: ``curve[key] = [(timestep, value)]``."""

    def __init__(self) -> None:
        self.curve: dict[str, list[tuple[int, float]]] = {}

    def write(
        self,
        key_values: dict[str, Any],
        key_excluded: dict[str, tuple[str, ...]],
        step: int = 0,
    ) -> None:
        for key, value in key_values.items():
            # Only scalars belong on a curve (SB3 may also log strings, videos, figures).
            if isinstance(value, bool) or not isinstance(value, int | float | np.number):
                continue
            self.curve.setdefault(key, []).append((int(step), float(value)))

    def close(self) -> None:
        """Nothing to release: the records live in ``self.curve``."""


@contextlib.contextmanager
def _isolated_global_state(threads: int = 1) -> Iterator[None]:
    """Run with ``threads`` torch threads and restore torch's thread count and the global
    ``random`` / numpy / torch RNG states afterwards.

    SB3's ``seed=`` calls ``set_random_seed``, which seeds those global generators (and its
    epsilon-greedy draws use ``np.random``); isolating them keeps a caller's RNGs untouched.
    """
    saved = (random.getstate(), np.random.get_state(), th.get_rng_state(), th.get_num_threads())
    th.set_num_threads(threads)
    try:
        yield
    finally:
        random.setstate(saved[0])
        np.random.set_state(saved[1])
        th.set_rng_state(saved[2])
        th.set_num_threads(saved[3])


def _default_env_factory(env_id: str, physics: str) -> gym.Env:
    """The nominal env: ``ccalib.envs.make_env`` when available, else ``gymnasium.make``.

    At nominal parameters both physics modes are the same dynamics, so the fallback is exact.
    """
    try:
        from ccalib.envs import make_env  # type: ignore[attr-defined]
    except ImportError:
        return gym.make(env_id)
    return make_env(env_id, physics=physics)


Q_CHUNK_ROWS = 65_536  # rows per forward pass in q_function


def _online_network(model: OffPolicyAlgorithm) -> tuple[th.nn.Module, th.nn.Sequential, bool]:
    """(online network, its head after the features extractor, whether it outputs quantiles)
    of a DQN (``q_net``, ``q_net.q_net``) or an sb3-contrib QR-DQN (``quantile_net``,
    ``quantile_net.quantile_net``: (B, n_quantiles, n_actions) outputs)."""
    quantile_net = getattr(model, "quantile_net", None)
    if quantile_net is not None:
        return quantile_net, quantile_net.quantile_net, True
    q_net = model.q_net  # type: ignore[attr-defined]  # a DQN
    return q_net, getattr(q_net, "q_net", th.nn.Sequential()), False


def q_function(model: OffPolicyAlgorithm, transposed: bool = False) -> QFn:
    """Batched Q adapter on the ONLINE network: (B, *obs_shape) or flattened (B, prod(obs_shape))
    float32 -> (B, n_actions) float32, ``obs_shape`` the env's observation shape: the model's
    observation space's shape, or with ``transposed`` the channel-last (H, W, C) of an env
    whose images SB3 transposed to the model's (C, H, W) (``VecTransposeImage``): those are
    transposed to (B, C, H, W) before the network, and (B, C, H, W) batches are taken as they
    are (as SB3's ``predict`` does).

    The thesis scores with the online Q (docs/semantics.md#q-used-in-scores). For QR-DQN the
    Q-value is the mean of the quantiles, Q(s, a) = (1/N) sum_i theta_i(s, a) (Dabney et al.
    2018), as sb3-contrib's ``predict`` takes it. Runs under ``torch.inference_mode``, at most
    ``Q_CHUNK_ROWS`` rows per forward pass.
    """
    net_shape = tuple(model.observation_space.shape or ())
    obs_shape = (*net_shape[1:], net_shape[0]) if transposed else net_shape
    net, _, quantiles = _online_network(model)
    device = model.device
    allowed = f"(B, {', '.join(map(str, obs_shape))})"
    if len(obs_shape) != 1:
        allowed += f" or (B, {math.prod(obs_shape)})"
    if transposed:
        allowed += f" or the network's (B, {', '.join(map(str, net_shape))})"

    def forward(rows: np.ndarray) -> np.ndarray:
        out = net(th.as_tensor(rows, device=device))
        return (out.mean(dim=1) if quantiles else out).cpu().numpy()

    def q_fn(obs: np.ndarray) -> np.ndarray:
        batch = np.asarray(obs, dtype=np.float32)
        if batch.ndim == 2 and batch.shape[1] == math.prod(obs_shape):
            batch = batch.reshape(len(batch), *obs_shape)  # the flattened observations
        if transposed and batch.shape[1:] == obs_shape:  # VecTransposeImage.transpose_image
            batch = batch.transpose(0, 3, 1, 2)
        if batch.ndim != 1 + len(net_shape) or batch.shape[1:] != net_shape:
            raise ValueError(f"obs has shape {batch.shape}; allowed: {allowed}")
        batch = _c_strided(batch)
        with th.inference_mode():
            if len(batch) <= Q_CHUNK_ROWS:
                return forward(batch)
            # bounded memory for million-transition calibrations: the hidden activations of
            # one forward pass grow with the batch
            return np.concatenate(
                [forward(batch[i : i + Q_CHUNK_ROWS]) for i in range(0, len(batch), Q_CHUNK_ROWS)]
            )

    return q_fn


def _c_strided(batch: np.ndarray) -> np.ndarray:
    """``batch``, or a copy of it with C strides when it has others (a transposed view, or a
    size-1 axis of odd stride): torch picks its convolution by the strides, and another one
    rounds differently."""
    strides, step = [], batch.itemsize
    for n in reversed(batch.shape):
        strides.append(step)
        step *= n
    return batch if batch.strides == tuple(reversed(strides)) else batch.copy(order="C")


def _numpy(param: th.Tensor) -> np.ndarray:
    return param.detach().cpu().numpy().copy()


def _linear_relu_pairs(mods: list[Any], what: str, net: th.nn.Module) -> list[tuple[Any, Any]]:
    """(weight, bias) arrays of ``mods``, Linear + ReLU pairs; ValueError otherwise."""
    ok = len(mods) % 2 == 0 and all(
        isinstance(lin, th.nn.Linear) and isinstance(act, th.nn.ReLU)
        for lin, act in zip(mods[::2], mods[1::2], strict=True)
    )
    if not ok:
        raise ValueError(
            f"features='embedding' needs {what} of Linear + ReLU layers, got {net}; use "
            "features='state'"
        )
    return [(_numpy(lin.weight), _numpy(lin.bias)) for lin in mods[::2]]


def _nature_cnn_layers(extractor: Any, net: th.nn.Module) -> list[tuple[Any, ...]]:
    """(weight (out, in, kh, kw), bias (out,), stride (sh, sw)) of each Conv2d of NatureCNN's
    ``cnn`` (Conv2d + ReLU pairs, then Flatten) and (weight, bias) of its ``linear`` (Linear
    + ReLU)."""
    mods: list[Any] = list(extractor.cnn)
    convs, pairs = mods[:-1], mods[-1:]
    ok = bool(convs) and len(convs) % 2 == 0 and isinstance(pairs[0], th.nn.Flatten)
    ok = ok and all(
        isinstance(conv, th.nn.Conv2d) and isinstance(act, th.nn.ReLU)
        and conv.padding in ((0, 0), 0) and conv.dilation == (1, 1) and conv.groups == 1
        and conv.bias is not None
        for conv, act in zip(convs[::2], convs[1::2], strict=True)
    )  # fmt: skip
    if not ok:
        raise ValueError(
            "features='embedding' needs NatureCNN's Conv2d + ReLU layers (no padding) and a "
            f"Flatten, got {net}; use features='state'"
        )
    layers: list[tuple[Any, ...]] = [
        (_numpy(conv.weight), _numpy(conv.bias), tuple(conv.stride)) for conv in convs[::2]
    ]
    return layers + _linear_relu_pairs(list(extractor.linear), "NatureCNN's linear", net)


def hidden_layers(model: OffPolicyAlgorithm, transposed: bool = False) -> list[tuple[Any, ...]]:
    """The hidden layers of the online Q-network (a DQN's ``q_net``, a QR-DQN's
    ``quantile_net``) as float32 arrays, for CC-NN's ``features="embedding"`` (thesis §6.2,
    :mod:`ccalib.calibration.embedding`); they take the flattened observation
    (B, prod(obs_shape)) in the env's layout (``transposed``: the channel-last (H, W, C) of
    an env whose images SB3 transposed to the model's (C, H, W), ``VecTransposeImage``).

    - SB3's MLP (a flattening feature extractor, Linear + ReLU pairs, a final Linear): the
      (weight (out, in), bias (out,)) of every hidden Linear layer; with ``transposed`` the
      first weight's columns are permuted to read the (H, W, C) flattening;
    - a CnnPolicy's NatureCNN: the image input (the env's shape, the permutation of its axes
      to (C, H, W)), its Conv2d layers (weight (out, in, kh, kw), bias (out,), stride (sh,
      sw)), its Linear layer and the head's hidden Linear layers (the tuples of
      :data:`ccalib.calibration.embedding.Layers`).

    An image the policy divides by 255 (``normalize_images``, SB3's ``preprocess_obs``) has
    that division in the first weight. ValueError for any other network.
    """
    from stable_baselines3.common.preprocessing import is_image_space
    from stable_baselines3.common.torch_layers import FlattenExtractor, NatureCNN

    net, head, _ = _online_network(model)
    extractor = getattr(net, "features_extractor", None)
    mods: list[Any] = list(head)
    if not mods or not isinstance(mods[-1], th.nn.Linear):
        raise ValueError(
            f"features='embedding' needs a Q-network ending in a Linear layer, got {net}"
        )
    shape = tuple(model.observation_space.shape or ())
    if transposed and len(shape) != 3:
        raise ValueError(f"transposed needs a (C, H, W) observation space, got {shape}")
    if isinstance(extractor, NatureCNN):
        head_layers = _linear_relu_pairs(mods[:-1], "a head", net)
        env_shape = (*shape[1:], shape[0]) if transposed else shape
        image = (env_shape, (2, 0, 1) if transposed else (0, 1, 2))
        layers: list[tuple[Any, ...]] = [image, *_nature_cnn_layers(extractor, net), *head_layers]
        first = 1
    elif isinstance(extractor, FlattenExtractor):
        layers = list(_linear_relu_pairs(mods[:-1], "an MLP Q-network", net))
        first = 0
        if layers and transposed:  # column (h, w, c) of the env's flattening is (c, h, w)'s
            order = np.arange(math.prod(shape)).reshape(shape).transpose(1, 2, 0).reshape(-1)
            layers[0] = (layers[0][0][:, order], layers[0][1])
    else:
        raise ValueError(
            "features='embedding' needs SB3's MLP or NatureCNN Q-network; this one's features "
            f"extractor is {type(extractor).__name__}; use features='state'"
        )
    if (
        len(layers) > first
        and model.policy.normalize_images
        and is_image_space(model.observation_space)
    ):  # SB3's preprocess_obs: obs / 255, linear in the first layer's input
        weight, *rest = layers[first]
        layers[first] = (weight / np.float32(255.0), *rest)
    return layers


@dataclass
class TrainedAgent:
    """A trained SB3 model with its provenance and training curve.

    ``curve[key]`` lists ``(timestep, value)`` for every SB3 logger key (``rollout/ep_rew_mean``,
    ``train/loss``, ``rollout/exploration_rate``, ``train/cql_penalty`` for CQL, ...).
    """

    model: DQN
    env_id: str
    algo: str
    seed: int | None
    hparams: dict[str, Any]
    curve: dict[str, list[tuple[int, float]]] = field(default_factory=dict)
    train_seconds: float = float("nan")

    def q_fn(self) -> QFn:
        """(B, obs_dim) float32 -> (B, n_actions) float32 Q-values of the online network."""
        return q_function(self.model)

    def act(self, obs: np.ndarray) -> np.ndarray:
        """Greedy batched actions: (B, obs_dim) -> (B,) int64 argmax_a Q(s, a)."""
        return self.q_fn()(obs).argmax(axis=1).astype(np.int64)

    def to_bytes(self) -> bytes:
        """The SB3 zip (weights, optimiser state, hyperparameters) as bytes."""
        buffer = io.BytesIO()
        self.model.save(buffer)
        return buffer.getvalue()

    @classmethod
    def from_bytes(
        cls,
        blob: bytes,
        env_id: str,
        algo: str,
        *,
        seed: int | None = None,
        hparams: Mapping[str, Any] | None = None,
        curve: dict[str, list[tuple[int, float]]] | None = None,
        train_seconds: float = float("nan"),
    ) -> TrainedAgent:
        """Load a ``to_bytes`` blob; checks it is an SB3 zip of ``algo`` with ``env_id``'s spaces.

        Raises ``ValueError`` saying what is wrong (not a zip, no model data, other algorithm,
        observation / action space mismatch, a needed field only a pickle). Nothing in the zip
        is unpickled: the model is rebuilt from the readable JSON of its ``data`` entry and the
        weights of ``policy.pth`` (:mod:`ccalib.agents.sb3zip`); the agent is frozen (no
        optimiser state).
        """
        _check_env(env_id)
        _check_algo(algo)
        if not isinstance(blob, bytes | bytearray):
            raise ValueError(f"blob is a {type(blob).__name__}; allowed: bytes")
        data = _read_model_data(bytes(blob), env_id)
        if data.algo != algo:
            raise ValueError(f"model blob is a {data.algo!r} model; expected algo={algo!r}")
        _check_spaces(data, env_id)
        with _isolated_global_state():
            model = cast(DQN, build_from_zip(bytes(blob), env_id, data))  # a ccalib algo: a DQN
        return cls(
            model=model,
            env_id=env_id,
            algo=algo,
            seed=seed,
            hparams=dict(hparams or {}),
            curve=dict(curve or {}),
            train_seconds=train_seconds,
        )


def _read_model_data(blob: bytes, name: str) -> ZipData:
    """The SB3 zip's readable class parameters (:func:`ccalib.agents.sb3zip.read_data`: no
    pickle is loaded), or a ``ValueError`` saying why there are none."""
    return read_data(blob, name)


_SPACES: dict[str, tuple[gym.Space, gym.Space]] = {}


def _env_spaces(env_id: str) -> tuple[gym.Space, gym.Space]:
    """(observation_space, action_space) of ``gymnasium.make(env_id)``, cached."""
    if env_id not in _SPACES:
        env = gym.make(env_id)
        _SPACES[env_id] = (env.observation_space, env.action_space)
        env.close()
    return _SPACES[env_id]


def _check_spaces(data: ZipData, env_id: str) -> None:
    """Raise ``ValueError`` if the stored spaces are not ``env_id``'s."""
    obs_space, act_space = _env_spaces(env_id)
    for name, stored, expected in (
        ("observation", data.observation_space, obs_space),
        ("action", data.action_space, act_space),
    ):
        if stored != expected:
            raise ValueError(
                f"model {name} space {stored} does not match {env_id!r}'s {name} space {expected}"
            )


def build_model(env: gym.Env, algo: str, seed: int, hparams: Mapping[str, Any]) -> DQN:
    """Construct the SB3 model of ``algo`` on ``env`` from validated ``hparams``, CPU, seeded."""
    hp = dict(hparams)
    kwargs: dict[str, Any] = {
        key: hp[key]
        for key in (
            "learning_rate",
            "batch_size",
            "buffer_size",
            "learning_starts",
            "gamma",
            "target_update_interval",
            "train_freq",
            "gradient_steps",
            "exploration_fraction",
            "exploration_final_eps",
            "exploration_initial_eps",
            "tau",
            "max_grad_norm",
        )
    }
    if algo == "cql":
        kwargs["cql_beta"] = hp["cql_beta"]
    return ALGO_CLASSES[algo](
        "MlpPolicy",
        env,
        policy_kwargs={"net_arch": list(hp["net_arch"])},
        seed=seed,
        device="cpu",
        verbose=0,
        **kwargs,
    )


def train(
    env_id: str,
    algo: str,
    seed: int,
    hparams: Mapping[str, Any],
    physics: str = "consistent",
    env_factory: EnvFactory | None = None,
    *,
    log_interval: int = 1,
    callback: BaseCallback | None = None,
    randomise: Randomise | None = None,
) -> TrainedAgent:
    """Train ``algo`` on the nominal ``env_id`` for ``hparams["total_timesteps"]`` steps.

    Deterministic for a seed on a given machine: one torch thread, CPU, SB3 ``seed`` (network
    init, exploration, replay sampling) and the env seeded through SB3's ``VecEnv.seed``.
    ``hparams`` must be a complete dict (``resolve_hparams``); ``env_factory(env_id, physics)``
    builds the env (default: ``ccalib.envs.make_env`` if present, else ``gymnasium.make``).
    SB3's logger dumps every ``log_interval`` episodes into the returned ``curve``; an SB3
    ``callback`` (e.g. progress or timing) is passed to ``learn`` and must not draw randomness.
    ``randomise``: domain randomisation (:mod:`ccalib.agents.randomise`), the parameter drawn
    per episode from a Generator seeded by ``seed``, set with ``physics``'s setter.
    """
    _check_env(env_id)
    _check_algo(algo)
    check_physics(physics)  # one of ccalib.envs.PHYSICS_MODES
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
        raise ValueError(f"seed={seed!r} is invalid; allowed: an integer >= 0")
    if isinstance(log_interval, bool) or not isinstance(log_interval, int) or log_interval < 1:
        raise ValueError(f"log_interval={log_interval!r} is invalid; allowed: an integer >= 1")
    hp = validate_hparams(hparams, algo)
    factory = env_factory if env_factory is not None else _default_env_factory
    env = factory(env_id, physics)
    if randomise is not None:
        env = RandomisedShift(env, env_id, randomise, randomise_rng(int(seed)), physics)

    writer = MemoryWriter()
    with _isolated_global_state():
        model = build_model(env, algo, int(seed), hp)
        model.set_logger(Logger(folder=None, output_formats=[writer]))
        start = time.perf_counter()
        model.learn(
            total_timesteps=hp["total_timesteps"], log_interval=log_interval, callback=callback
        )
        seconds = time.perf_counter() - start
        # Flush what was recorded after the last episode-end dump (e.g. the final train/loss).
        if model.logger.name_to_value:
            model.dump_logs()
    env.close()
    return TrainedAgent(
        model=model,
        env_id=env_id,
        algo=algo,
        seed=int(seed),
        hparams=hp,
        curve=writer.curve,
        train_seconds=seconds,
    )
