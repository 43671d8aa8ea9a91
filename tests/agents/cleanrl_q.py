"""A CleanRL-style Q-network with no SB3 around it: the torch factory the tests hand ccalib
(``cleanrl_q:make_q``, importable with this folder on ``PYTHONPATH``), and a short DQN loop
that trains one, written the way CleanRL's ``dqn.py`` is (replay buffer, target network,
epsilon-greedy), so the weights are a real agent's."""

from __future__ import annotations

from pathlib import Path

import gymnasium as gym
import numpy as np
import torch
from torch import nn


class QNetwork(nn.Module):
    """CleanRL's DQN network: (B, obs_dim) -> (B, n_actions)."""

    def __init__(self, observation_space: gym.spaces.Box, action_space: gym.spaces.Discrete):
        super().__init__()
        self.network = nn.Sequential(
            nn.Linear(int(np.prod(observation_space.shape)), 64),
            nn.ReLU(),
            nn.Linear(64, 32),
            nn.ReLU(),
            nn.Linear(32, int(action_space.n)),
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.network(x)


def make_q(observation_space: gym.spaces.Box, action_space: gym.spaces.Discrete) -> QNetwork:
    """The factory ccalib calls with the env's spaces."""
    return QNetwork(observation_space, action_space)


class Wide(QNetwork):
    """Another layout (128 hidden units): weights of :class:`QNetwork` do not fit it."""

    def __init__(self, observation_space: gym.spaces.Box, action_space: gym.spaces.Discrete):
        super().__init__(observation_space, action_space)
        self.network[0] = nn.Linear(int(np.prod(observation_space.shape)), 128)
        self.network[2] = nn.Linear(128, 32)


def make_wide(observation_space: gym.spaces.Box, action_space: gym.spaces.Discrete) -> Wide:
    return Wide(observation_space, action_space)


def train(path: Path, env_id: str = "CartPole-v1", steps: int = 3_000, seed: int = 0,
          gamma: float = 0.99) -> Path:  # fmt: skip
    """Train a :class:`QNetwork` with a CleanRL-style DQN loop; save its state_dict at ``path``."""
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    env = gym.make(env_id)
    q, target = (
        make_q(env.observation_space, env.action_space),
        make_q(env.observation_space, env.action_space),
    )
    target.load_state_dict(q.state_dict())
    opt = torch.optim.Adam(q.parameters(), lr=2.5e-4)
    size = 5_000
    dim = int(np.prod(env.observation_space.shape))
    obs_b, next_b = np.zeros((size, dim), np.float32), np.zeros((size, dim), np.float32)
    act_b, rew_b, done_b = np.zeros(size, np.int64), np.zeros(size, np.float32), np.zeros(size)
    obs, _ = env.reset(seed=seed)
    for step in range(steps):
        eps = max(0.05, 1.0 - step / (0.5 * steps))
        if rng.random() < eps:
            action = int(rng.integers(env.action_space.n))
        else:
            with torch.no_grad():
                action = int(q(torch.as_tensor(obs[None], dtype=torch.float32)).argmax())
        next_obs, reward, term, trunc, _ = env.step(action)
        i = step % size
        obs_b[i], next_b[i], act_b[i], rew_b[i], done_b[i] = obs, next_obs, action, reward, term
        obs = next_obs if not (term or trunc) else env.reset()[0]
        if step >= 500 and step % 4 == 0:
            idx = rng.integers(min(step + 1, size), size=64)
            with torch.no_grad():
                nxt = target(torch.as_tensor(next_b[idx])).max(dim=1).values
                y = torch.as_tensor(rew_b[idx]) + gamma * nxt * (1 - torch.as_tensor(done_b[idx]))
            pred = q(torch.as_tensor(obs_b[idx])).gather(1, torch.as_tensor(act_b[idx])[:, None])
            loss = nn.functional.mse_loss(pred.squeeze(1), y.float())
            opt.zero_grad()
            loss.backward()
            opt.step()
        if step % 500 == 0:
            target.load_state_dict(q.state_dict())
    env.close()
    torch.save(q.state_dict(), path)
    return path
