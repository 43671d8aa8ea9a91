"""Double DQN and CQL-DQN as small subclasses of stable-baselines3's ``DQN`` (thesis §3.1).

SB3's ``DQN.train`` fuses target, loss and optimiser step in one loop. ``ComposableDQN`` keeps
that loop (same sampling order, Huber loss, gradient clipping and logging, so with its default
methods it reproduces ``DQN`` bit for bit) but routes it through two small methods:

- ``compute_target(replay_data) -> (B, 1)``: the TD target, no gradients;
- ``compute_loss(q_values (B, A), actions (B, 1), target (B, 1)) -> (loss, extra logs)``.

``DoubleDQN`` overrides the first (van Hasselt et al. 2016, thesis §3.1.1), ``CQLDQN`` the
second (Kumar et al. 2020, CQL(H), thesis §3.1.2). Both save and load through SB3's zip like
``DQN``; each instance carries ``ccalib_algo`` in its saved data so a blob names its algorithm.
"""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np
import torch as th
from stable_baselines3 import DQN
from stable_baselines3.common.type_aliases import ReplayBufferSamples
from torch.nn import functional as F


class ComposableDQN(DQN):
    """SB3 ``DQN`` whose gradient step is split into ``compute_target`` and ``compute_loss``.

    With the default methods the updates equal ``DQN.train`` exactly (tested).
    """

    algo_id: ClassVar[str] = "dqn"

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        # Instance attribute, so SB3's save() writes it into the zip's data and a loader can
        # tell which algorithm produced a blob.
        self.ccalib_algo = self.algo_id

    def bootstrap(self, replay_data: ReplayBufferSamples, next_q: th.Tensor) -> th.Tensor:
        """y = r + (1 - d) * discount * next_q, all (B, 1); ``d`` excludes time-limit
        truncations (SB3's replay buffer ``handle_timeout_termination``), docs/semantics.md#td-target-and-truncation."""
        # n-step replay buffers carry per-sample discounts gamma**n; 1-step ones do not.
        discounts = replay_data.discounts if replay_data.discounts is not None else self.gamma
        return replay_data.rewards + (1 - replay_data.dones) * discounts * next_q

    def compute_target(self, replay_data: ReplayBufferSamples) -> th.Tensor:
        """DQN target r + gamma (1 - d) max_a' Q_target(s', a') (thesis §3.1.1, J^DQN); (B, 1)."""
        with th.no_grad():
            next_q = self.q_net_target(replay_data.next_observations).max(dim=1).values
            return self.bootstrap(replay_data, next_q.reshape(-1, 1))

    def compute_loss(
        self, q_values: th.Tensor, actions: th.Tensor, target: th.Tensor
    ) -> tuple[th.Tensor, dict[str, float]]:
        """Huber TD loss of Q(s, a_data) (B, 1) against ``target`` (B, 1); ``q_values`` (B, A)."""
        q_taken = th.gather(q_values, dim=1, index=actions.long())
        return F.smooth_l1_loss(q_taken, target), {}

    def train(self, gradient_steps: int, batch_size: int = 100) -> None:
        """SB3's ``DQN.train`` loop with the target and loss delegated (see class docstring)."""
        self.policy.set_training_mode(True)
        self._update_learning_rate(self.policy.optimizer)

        losses: list[float] = []
        extras: dict[str, list[float]] = {}
        for _ in range(gradient_steps):
            replay_data = self.replay_buffer.sample(batch_size, env=self._vec_normalize_env)  # type: ignore[union-attr]
            # Same order as SB3 (target first, then the online forward) so results match it.
            target = self.compute_target(replay_data)
            q_values = self.q_net(replay_data.observations)
            loss, extra = self.compute_loss(q_values, replay_data.actions, target)
            losses.append(loss.item())
            for key, value in extra.items():
                extras.setdefault(key, []).append(value)

            self.policy.optimizer.zero_grad()
            loss.backward()
            th.nn.utils.clip_grad_norm_(self.policy.parameters(), self.max_grad_norm)
            self.policy.optimizer.step()

        self._n_updates += gradient_steps
        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        self.logger.record("train/loss", np.mean(losses))
        for key, values in extras.items():
            self.logger.record(f"train/{key}", np.mean(values))


class DoubleDQN(ComposableDQN):
    """Double DQN: the online net selects a', the target net evaluates it (thesis §3.1.1)."""

    algo_id: ClassVar[str] = "ddqn"

    def compute_target(self, replay_data: ReplayBufferSamples) -> th.Tensor:
        """J^DDQN = r + gamma (1 - d) Q_target(s', argmax_a' Q_online(s', a')); (B, 1)."""
        with th.no_grad():
            next_obs = replay_data.next_observations
            best = self.q_net(next_obs).argmax(dim=1, keepdim=True)
            next_q = th.gather(self.q_net_target(next_obs), dim=1, index=best)
            return self.bootstrap(replay_data, next_q)


class CQLDQN(ComposableDQN):
    """CQL(H)-DQN: Huber TD loss + beta * (E_s logsumexp_a Q(s, .) - E Q(s, a_data)).

    Kumar et al. 2020, thesis §3.1.2 (L_H); ``cql_beta`` is thesis Table B.1's beta.
    """

    algo_id: ClassVar[str] = "cql"

    def __init__(self, *args: Any, cql_beta: float = 1.0, **kwargs: Any) -> None:
        # Set before super().__init__, which may build the model; saved with the zip's data.
        self.cql_beta = float(cql_beta)
        super().__init__(*args, **kwargs)

    @staticmethod
    def cql_penalty(q_values: th.Tensor, actions: th.Tensor) -> th.Tensor:
        """mean_s logsumexp_a Q(s, a) - mean_s Q(s, a_data); ``q_values`` (B, A), ``actions``
        (B, 1) -> scalar. Pushes down all actions' values, pushes up the data's (CQL(H))."""
        q_data = th.gather(q_values, dim=1, index=actions.long())
        return th.logsumexp(q_values, dim=1).mean() - q_data.mean()

    def compute_loss(
        self, q_values: th.Tensor, actions: th.Tensor, target: th.Tensor
    ) -> tuple[th.Tensor, dict[str, float]]:
        """Huber TD loss + ``cql_beta`` * ``cql_penalty``; logs both parts."""
        td_loss, _ = super().compute_loss(q_values, actions, target)
        penalty = self.cql_penalty(q_values, actions)
        loss = td_loss + self.cql_beta * penalty
        return loss, {"td_loss": td_loss.item(), "cql_penalty": penalty.item()}


ALGO_CLASSES: dict[str, type[DQN]] = {"dqn": DQN, "ddqn": DoubleDQN, "cql": CQLDQN}
"""algo id -> SB3 class; plain ``"dqn"`` is SB3's own ``DQN``, untouched."""
