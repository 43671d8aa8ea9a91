"""Paired, batched evaluation (docs/architecture.md#stable-public-interfaces, docs/semantics.md#paired-evaluation-episodes; thesis §5.1.3, §5.3.5)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

import ccalib.evaluation
from ccalib.calibration.base import AdaptiveCalibrator, Calibrator
from ccalib.envs import EpisodeSim, make_env, make_sim, thesis_grid
from ccalib.evaluation import evaluate, evaluate_q_policies, greedy, paired_seeds

torch.set_num_threads(1)


def balance(obs: np.ndarray) -> np.ndarray:
    """CartPole heuristic: push toward where the pole is falling."""
    return (obs[:, 2] + 0.5 * obs[:, 3] > 0).astype(np.int64)


def make_q_fn(obs_dim: int, n_actions: int, seed: int = 0):
    """A small torch MLP with fixed random weights as a Q-function."""
    torch.manual_seed(seed)
    net = torch.nn.Sequential(
        torch.nn.Linear(obs_dim, 16), torch.nn.Tanh(), torch.nn.Linear(16, n_actions)
    ).double()

    def q_fn(obs: np.ndarray) -> np.ndarray:
        with torch.no_grad():
            return net(torch.as_tensor(obs, dtype=torch.float64)).numpy()

    return q_fn


class HalfPlaneCalibrator:
    """A fixed calibrator: offset +1 on action 0 where x > 0 (the 'calibrated' region),
    fallback offset 0 elsewhere."""

    n_actions = 2

    def offsets_with_fallback(self, obs):
        fb = np.repeat((obs[:, 0] <= 0)[:, None], 2, axis=1)
        off = np.zeros((obs.shape[0], 2))
        off[:, 0] = np.where(fb[:, 0], 0.0, 1.0)
        return off, fb

    def offsets(self, obs):
        return self.offsets_with_fallback(obs)[0]


class OnlineQuantile:
    """A per-group online offset, delta <- delta + eta (1[y < Q - delta] - alpha)."""

    n_actions = 2

    def __init__(self):
        self.calls = []

    def offsets(self, obs):
        return np.zeros((obs.shape[0], 2))

    def offsets_with_fallback(self, obs):
        return self.offsets(obs), np.zeros((obs.shape[0], 2), dtype=bool)

    def start(self, n_groups):
        self.n_groups = n_groups
        return np.zeros(n_groups)

    def online_offsets(self, state, obs, groups):
        off = np.zeros((obs.shape[0], 2))
        off[:, 1] = state[groups]
        return off, np.zeros_like(off, dtype=bool)

    def update(self, state, obs, actions, q_taken, targets, groups):
        self.calls.append((obs.copy(), actions.copy(), q_taken.copy(), targets.copy(), groups))
        np.add.at(state, groups, 0.05 * ((targets < q_taken - state[groups]) - 0.1))


def test_protocols_are_recognised():
    assert isinstance(HalfPlaneCalibrator(), Calibrator)
    assert not isinstance(HalfPlaneCalibrator(), AdaptiveCalibrator)
    assert isinstance(OnlineQuantile(), AdaptiveCalibrator)


def test_evaluate_shape_cap_and_gymnasium_agreement():
    grid = np.array([0.5, 2.5])
    r = evaluate(balance, "CartPole-v1", "length", grid, episodes=4, seed=3)
    assert r.shape == (2, 4) and r.max() <= 500 and r.min() >= 1
    assert (r[0] == 500).all()  # the heuristic solves the nominal pole
    # episode i at value v is a plain gymnasium episode from seed paired_seeds(seed)[v*E + i]
    seeds = paired_seeds(3, 2, 4)
    for v, length in enumerate(grid):
        for i in range(4):
            env = make_env("CartPole-v1", length=float(length))
            obs, _ = env.reset(seed=int(seeds[v * 4 + i]))
            total, done = 0.0, False
            while not done:
                obs, rew, te, tr, _ = env.step(int(balance(obs[None])[0]))
                total += rew
                done = te or tr
            assert total == r[v, i]


def test_pairing_and_determinism():
    q_fn = make_q_fn(4, 2)
    grid = thesis_grid("CartPole-v1")[:4]
    a = evaluate(greedy(q_fn), "CartPole-v1", "length", grid, 6, seed=0)
    b = evaluate(greedy(q_fn), "CartPole-v1", "length", grid, 6, seed=0)
    c = evaluate(greedy(q_fn), "CartPole-v1", "length", grid, 6, seed=1)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)
    res = evaluate_q_policies(q_fn, {"x": None, "y": None}, "CartPole-v1", "length", grid, 6, 0)
    np.testing.assert_array_equal(res["x"].returns, res["y"].returns)
    np.testing.assert_array_equal(res["x"].returns, a)  # same engine, same pairing
    assert (res["x"].action_change == 0).all() and (res["x"].fallback == 0).all()
    assert (res["x"].lengths == a).all()  # CartPole: return == length


def test_seeds_differ_across_episodes_and_values():
    s = paired_seeds(0, 3, 5)
    assert s.shape == (15,) and np.unique(s).size == 15
    np.testing.assert_array_equal(s, paired_seeds(0, 3, 5))


def test_calibrated_policy_statistics_match_an_independent_count():
    q_fn = make_q_fn(4, 2, seed=1)
    cal = HalfPlaneCalibrator()
    grid = np.array([0.5, 1.5])
    res = evaluate_q_policies(q_fn, {"u": None, "c": cal}, "CartPole-v1", "length", grid, 5, 7)
    # independent count: run the calibrated greedy policy alone and record every decision
    seen = []

    def recording(obs):
        a = greedy(q_fn, cal)(obs)
        seen.append((obs, a != q_fn(obs).argmax(axis=1), cal.offsets_with_fallback(obs)[1]))
        return a

    r = evaluate(recording, "CartPole-v1", "length", grid, 5, 7)
    np.testing.assert_array_equal(res["c"].returns, r)
    changed = np.concatenate([s[1] for s in seen])
    fallback = np.concatenate([s[2] for s in seen])
    lengths = res["c"].lengths
    assert changed.size == lengths.sum()
    # pooled over shift values the fractions agree with the recorded decisions
    w = lengths.sum(axis=1)
    assert np.dot(res["c"].action_change, w) == pytest.approx(changed.sum())
    assert np.dot(res["c"].fallback, w) * 2 == pytest.approx(fallback.sum())
    assert 0 < res["c"].fallback.mean() < 1 and res["c"].action_change.max() > 0


def test_adaptive_calibrator_gets_groups_and_td_targets():
    base = make_q_fn(4, 2, seed=2)
    inputs = []

    def q_fn(obs):
        inputs.append(obs.copy())
        return base(obs)

    cal = OnlineQuantile()
    grid = np.array([0.3, 0.9, 2.1])
    res = evaluate_q_policies(q_fn, {"a": cal}, "CartPole-v1", "length", grid, 3, 0, gamma=0.9)
    assert cal.n_groups == 3 and res["a"].returns.shape == (3, 3)
    assert sum(c[0].shape[0] for c in cal.calls) == res["a"].lengths.sum()
    # q_fn calls alternate: acting pass on s, TD pass on s' (same rows)
    assert len(inputs) == 2 * len(cal.calls)
    n_terminal = 0
    for k, (obs, actions, q_taken, targets, groups) in enumerate(cal.calls):
        np.testing.assert_array_equal(inputs[2 * k], obs)
        q = base(obs)
        np.testing.assert_array_equal(q_taken, q[np.arange(len(actions)), actions])
        assert set(np.unique(groups)) <= {0, 1, 2}
        bootstrap = 1.0 + 0.9 * base(inputs[2 * k + 1]).max(axis=1)
        terminal = targets == 1.0
        np.testing.assert_allclose(targets[~terminal], bootstrap[~terminal], rtol=0, atol=1e-12)
        n_terminal += terminal.sum()
    # CartPole: y = r = 1 exactly at the terminations (lengths < 500), bootstrap elsewhere
    assert n_terminal == (res["a"].lengths < 500).sum()


def test_lunarlander_evaluation_few_episodes():
    q_fn = make_q_fn(8, 4)
    res = evaluate_q_policies(q_fn, {"u": None}, "LunarLander-v3", "gravity", [-12.0, -3.0], 2, 0)
    r = res["u"].returns
    assert r.shape == (2, 2) and np.isfinite(r).all()
    assert (res["u"].lengths >= 1).all() and (res["u"].lengths <= 1000).all()
    np.testing.assert_array_equal(
        r, evaluate(greedy(q_fn), "LunarLander-v3", "gravity", [-12.0, -3.0], 2, 0)
    )


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"param": "mass"}, "param='mass'"),
        ({"values": []}, "non-empty"),
        ({"values": [0.5, -1.0]}, "length=-1.0"),
        ({"episodes": 0}, "episodes=0"),
        ({"env_id": "Pong-v5"}, "env_id"),
        ({"physics": "fast"}, "physics"),
    ],
)
def test_evaluate_bad_input(kwargs, match):
    args = {"env_id": "CartPole-v1", "param": "length", "values": [0.5], "episodes": 2, "seed": 0}
    args.update(kwargs)
    with pytest.raises(ValueError, match=match):
        evaluate(balance, **args)


def test_bad_policy_and_q_fn_outputs():
    with pytest.raises(ValueError, match="integer array"):
        evaluate(lambda o: o[:, 0], "CartPole-v1", "length", [0.5], 2, 0)
    with pytest.raises(ValueError, match="q_fn must return"):
        evaluate_q_policies(lambda o: o, {"u": None}, "CartPole-v1", "length", [0.5], 2, 0)
    with pytest.raises(ValueError, match="calibrators is empty"):
        evaluate_q_policies(make_q_fn(4, 2), {}, "CartPole-v1", "length", [0.5], 2, 0)


@pytest.fixture
def started(monkeypatch: pytest.MonkeyPatch) -> list[tuple[EpisodeSim, list[int]]]:
    """(sim, close-call log) of every simulator ccalib.evaluation makes during the test."""
    made: list[tuple[EpisodeSim, list[int]]] = []

    def recording_make_sim(env_id: str, physics: str = "consistent") -> EpisodeSim:
        sim, calls = make_sim(env_id, physics), []
        close = sim.close

        def counted_close() -> None:
            calls.append(1)
            close()

        sim.close = counted_close  # type: ignore[method-assign]
        made.append((sim, calls))
        return sim

    monkeypatch.setattr(ccalib.evaluation, "make_sim", recording_make_sim)
    return made


def test_lunarlander_evaluations_close_their_vector_envs(vector_envs):
    q_fn = make_q_fn(8, 4)
    evaluate(greedy(q_fn), "LunarLander-v3", "gravity", [-12.0], 1, 0)
    evaluate_q_policies(q_fn, {"u": None, "v": None}, "LunarLander-v3", "gravity", [-3.0], 1, 0)
    assert len(vector_envs) == 3 and all(v.closed for v in vector_envs)


def test_lunarlander_evaluation_closes_on_policy_error(vector_envs):
    def failing(obs: np.ndarray) -> np.ndarray:
        raise RuntimeError("policy failed")

    with pytest.raises(RuntimeError, match="policy failed"):
        evaluate(failing, "LunarLander-v3", "gravity", [-12.0], 1, 0)
    assert len(vector_envs) == 1 and vector_envs[0].closed


def test_every_started_sim_is_closed_once(started):
    evaluate(balance, "CartPole-v1", "length", [0.5, 1.0], 2, 0)
    cals = {"u": None, "h": HalfPlaneCalibrator(), "a": OnlineQuantile()}
    evaluate_q_policies(make_q_fn(4, 2), cals, "CartPole-v1", "length", [0.5], 2, 0)
    assert len(started) == 4 and all(calls == [1] for _, calls in started)


def test_sims_are_closed_when_evaluation_fails(started):
    n_calls = 0

    def q_fn(obs: np.ndarray) -> np.ndarray:
        nonlocal n_calls
        n_calls += 1
        if n_calls == 3:
            raise RuntimeError("q_fn failed")
        return np.zeros((obs.shape[0], 2))

    with pytest.raises(RuntimeError, match="q_fn failed"):
        evaluate_q_policies(q_fn, {"u": None, "v": None}, "CartPole-v1", "length", [0.5], 2, 0)
    with pytest.raises(ValueError, match="integer array"):
        evaluate(lambda o: o[:, 0], "CartPole-v1", "length", [0.5], 2, 0)
    assert len(started) == 3 and all(calls == [1] for _, calls in started)
