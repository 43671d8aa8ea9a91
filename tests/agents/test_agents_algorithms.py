"""Double DQN target and CQL(H) penalty against hand computations; the shared train loop
against SB3's own DQN."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from scipy.special import logsumexp, softmax
from stable_baselines3 import DQN
from stable_baselines3.common.type_aliases import ReplayBufferSamples
from torch.nn import functional as F

from ccalib.agents import CQLDQN, ComposableDQN, DoubleDQN, build_model, resolve_hparams

SMALL = {"net_arch": [32, 32], "buffer_size": 1000, "batch_size": 32, "learning_starts": 50}


def numpy_q(state_dict: dict[str, th.Tensor], obs: np.ndarray) -> np.ndarray:
    """Independent float64 forward pass of SB3's MlpPolicy Q-net (Linear/ReLU stack)."""
    layers = sorted({k.rsplit(".", 1)[0] for k in state_dict}, key=lambda k: int(k.split(".")[-1]))
    x = obs.astype(np.float64)
    for i, name in enumerate(layers):
        w = state_dict[f"{name}.weight"].double().numpy()
        b = state_dict[f"{name}.bias"].double().numpy()
        x = x @ w.T + b
        if i < len(layers) - 1:
            x = np.maximum(x, 0.0)
    return x


def online_and_target(model: DQN) -> tuple[dict, dict]:
    return (
        {k: v.detach().clone() for k, v in model.q_net.q_net.state_dict().items()},
        {k: v.detach().clone() for k, v in model.q_net_target.q_net.state_dict().items()},
    )


def make(algo: str, seed: int = 0, env_id: str = "CartPole-v1", **over: object) -> DQN:
    hp = resolve_hparams(env_id, algo, overrides={**SMALL, **over})
    return build_model(gym.make(env_id), algo, seed, hp)


def hand_batch(rng: np.random.Generator, n: int = 64, obs_dim: int = 4, n_actions: int = 2):
    dones = (rng.random((n, 1)) < 0.25).astype(np.float32)
    return ReplayBufferSamples(
        observations=th.as_tensor(rng.normal(size=(n, obs_dim)), dtype=th.float32),
        actions=th.as_tensor(rng.integers(0, n_actions, size=(n, 1))),
        next_observations=th.as_tensor(rng.normal(size=(n, obs_dim)) * 2, dtype=th.float32),
        dones=th.as_tensor(dones),
        rewards=th.as_tensor(rng.normal(size=(n, 1)), dtype=th.float32),
    )


@pytest.fixture()
def ddqn_with_distinct_target() -> DoubleDQN:
    """A DoubleDQN whose target net holds another seed's weights, so the two nets disagree."""
    model = make("ddqn", seed=0)
    other = make("ddqn", seed=1)
    model.q_net_target.load_state_dict(other.q_net.state_dict())
    return model


def test_double_dqn_target_equals_equation(ddqn_with_distinct_target: DoubleDQN) -> None:
    model = ddqn_with_distinct_target
    batch = hand_batch(np.random.default_rng(3))
    online, target = online_and_target(model)
    next_obs = batch.next_observations.numpy()
    q_on, q_tg = numpy_q(online, next_obs), numpy_q(target, next_obs)
    r, d, g = batch.rewards.numpy()[:, 0], batch.dones.numpy()[:, 0], model.gamma
    a_star = q_on.argmax(axis=1)
    expected_ddqn = r + g * (1 - d) * q_tg[np.arange(len(r)), a_star]
    expected_dqn = r + g * (1 - d) * q_tg.max(axis=1)

    got_ddqn = model.compute_target(batch).numpy()[:, 0]
    got_dqn = ComposableDQN.compute_target(model, batch).numpy()[:, 0]
    np.testing.assert_allclose(got_ddqn, expected_ddqn, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(got_dqn, expected_dqn, rtol=1e-5, atol=1e-5)

    # Where the online argmax is not the target argmax (and s' is not terminal) DDQN's target
    # is strictly below DQN's by gamma * (max Q_tg - Q_tg[a*]); elsewhere they coincide.
    disagree = (a_star != q_tg.argmax(axis=1)) & (d == 0)
    assert disagree.sum() >= 5
    gap = g * (q_tg.max(axis=1) - q_tg[np.arange(len(r)), a_star])
    np.testing.assert_allclose(got_dqn - got_ddqn, np.where(d == 0, gap, 0.0), atol=1e-5)
    assert np.all(got_ddqn[disagree] < got_dqn[disagree])
    np.testing.assert_array_equal(got_ddqn[d == 1], r[d == 1])


def test_targets_use_n_step_discounts_when_present(ddqn_with_distinct_target: DoubleDQN) -> None:
    model = ddqn_with_distinct_target
    batch = hand_batch(np.random.default_rng(4))
    discounts = th.full_like(batch.rewards, 0.5)
    nstep = batch._replace(discounts=discounts)
    one = model.compute_target(batch) - batch.rewards
    half = model.compute_target(nstep) - batch.rewards
    th.testing.assert_close(half, one * (0.5 / model.gamma))


def test_cql_penalty_matches_direct_logsumexp() -> None:
    rng = np.random.default_rng(5)
    q = rng.normal(size=(50, 3)) * 4
    a = rng.integers(0, 3, size=(50, 1))
    q_t, a_t = th.as_tensor(q, dtype=th.float64), th.as_tensor(a)
    got = CQLDQN.cql_penalty(q_t, a_t).item()
    direct = (th.logsumexp(q_t, dim=1) - q_t[th.arange(50), a_t[:, 0]]).mean().item()
    scipy_value = float(np.mean(logsumexp(q, axis=1) - q[np.arange(50), a[:, 0]]))
    assert got == pytest.approx(direct, rel=1e-12)
    assert got == pytest.approx(scipy_value, rel=1e-12)
    assert got > 0  # logsumexp >= max >= Q(s, a_data)
    # Two equal actions: log 2 exactly.
    assert CQLDQN.cql_penalty(th.zeros(1, 2), th.zeros(1, 1, dtype=th.long)).item() == (
        pytest.approx(np.log(2.0))
    )


def test_cql_penalty_gradient_is_softmax_minus_data_indicator() -> None:
    rng = np.random.default_rng(6)
    q = th.tensor(rng.normal(size=(8, 4)), dtype=th.float64, requires_grad=True)
    a = th.as_tensor(rng.integers(0, 4, size=(8, 1)))
    CQLDQN.cql_penalty(q, a).backward()
    expected = (softmax(q.detach().numpy(), axis=1) - np.eye(4)[a[:, 0].numpy()]) / 8
    np.testing.assert_allclose(q.grad.numpy(), expected, rtol=1e-10, atol=1e-12)


def test_cql_loss_is_huber_plus_beta_penalty() -> None:
    model = make("cql", cql_beta=0.7)
    rng = np.random.default_rng(7)
    q = th.as_tensor(rng.normal(size=(16, 2)), dtype=th.float32)
    a = th.as_tensor(rng.integers(0, 2, size=(16, 1)))
    y = th.as_tensor(rng.normal(size=(16, 1)), dtype=th.float32)
    loss, logs = model.compute_loss(q, a, y)
    huber = F.smooth_l1_loss(q.gather(1, a), y)
    penalty = th.logsumexp(q, 1).mean() - q.gather(1, a).mean()
    th.testing.assert_close(loss, huber + 0.7 * penalty)
    assert logs == pytest.approx({"td_loss": huber.item(), "cql_penalty": penalty.item()})


def _weights(model: DQN) -> dict[str, th.Tensor]:
    return model.policy.state_dict()


@pytest.mark.parametrize("algo", ["dqn", "cql"])
def test_shared_train_loop_reproduces_sb3_dqn_exactly(algo: str) -> None:
    """ComposableDQN (and CQL with beta = 0) make exactly SB3 DQN's updates."""
    over = {"train_freq": 4, "gradient_steps": 2, "target_update_interval": 50}
    hp = resolve_hparams("CartPole-v1", algo, overrides={**SMALL, **over})
    if algo == "cql":
        hp["cql_beta"] = 0.0
    # Build and learn one after the other: SB3 seeds and draws from the global RNGs.
    ref = build_model(gym.make("CartPole-v1"), "dqn", 3, hp)
    ref.learn(400)
    ours = (
        build_model(gym.make("CartPole-v1"), "cql", 3, hp)
        if algo == "cql"
        else ComposableDQN(
            "MlpPolicy",
            gym.make("CartPole-v1"),
            policy_kwargs={"net_arch": [32, 32]},
            seed=3,
            device="cpu",
            **{k: hp[k] for k in hp if k not in ("net_arch", "total_timesteps")},
        )
    )
    assert type(ref) is DQN and isinstance(ours, ComposableDQN)
    ours.learn(400)
    assert ours._n_updates == ref._n_updates > 0
    for key, value in _weights(ref).items():
        assert th.equal(value, _weights(ours)[key]), key
