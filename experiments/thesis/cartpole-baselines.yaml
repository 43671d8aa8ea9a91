# Thesis Fig. 5.3 / 5.8: DQN, Double DQN and CQL-DQN, each with and without calibration.
name: thesis-cartpole-baselines
env: CartPole-v1
agents: {algos: [dqn, ddqn, cql], seeds: 25, preset: thesis, nominal_episodes: 100}
calibration:
  transitions: 10000
  methods:
    - {name: cc-disc, alpha: 0.01, bins: 6, quantiles: [0.1, 0.9], min_calib: 50, max_calib: 500}
evaluation: {episodes: 250, shift: {param: length, values: thesis}}
report: {reps: 50000, level: 0.95, seed: 0}
